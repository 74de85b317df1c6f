"""CLI commands for experiment campaigns: campaign (issue 8); registered by ``skyscout.cli``."""

from __future__ import annotations

import typer


def register(app: typer.Typer) -> None:
    """Add this module's commands to the ``skyscout`` app."""
