"""CLI commands for the hardware path: autopilot-setup, fly, replay (issue 7); registered by ``skyscout.cli``."""

from __future__ import annotations

import typer


def register(app: typer.Typer) -> None:
    """Add this module's commands to the ``skyscout`` app."""
