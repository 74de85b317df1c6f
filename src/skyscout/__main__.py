"""``python -m skyscout``: the ``skyscout`` command."""

from skyscout.cli import main

main()
