"""The ``skyscout`` command: parse, load config, call a runner, print. No algorithm lives here.

One module per command group (``sim``, ``data``, ``mission``, ``hardware``, ``campaign``); the options they
share are in ``options``. This module only assembles the app, in one explicit list, and maps failures to exit
codes.
"""

from __future__ import annotations

import sys
from typing import Annotated

import typer
from typer.exceptions import TyperException

from skyscout import __version__
from skyscout.cli import campaign, data, hardware, mission, sim
from skyscout.cli.options import configure_logging
from skyscout.errors import SkyscoutError

__all__ = ["app", "main"]

app = typer.Typer(help="skyscout: GNSS-free indoor quadrotor autonomy.", no_args_is_help=True, add_completion=False)
app.add_typer(sim.app, name="sim")
for _name, _command in (("height-test", data.height_test), ("height-log", data.height_log),
                        ("odometry", data.odometry), ("map", data.map_), ("explore", mission.explore),
                        ("autopilot-setup", hardware.autopilot_setup), ("replay", hardware.replay),
                        ("fly", hardware.fly), ("campaign", campaign.campaign)):
    app.command(_name)(_command)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"skyscout {__version__}")
        raise typer.Exit()


@app.callback()
def _main(
    version: Annotated[
        bool, typer.Option("--version", callback=_version, is_eager=True, help="Show the version and exit.")
    ] = False,
    verbose: Annotated[bool, typer.Option("--verbose", "-v", help="Debug logging.")] = False,
) -> None:
    configure_logging(verbose)


def main() -> None:
    """Entry point: known failures become one line on stderr and exit code 2."""
    try:
        rv = app(standalone_mode=False)  # without standalone mode, typer.Exit(n) comes back as a return value
    except SkyscoutError as exc:
        typer.echo(f"skyscout: error: {exc}", err=True)
        sys.exit(2)
    except typer.Exit as exc:
        sys.exit(exc.exit_code)
    except typer.Abort:
        typer.echo("aborted", err=True)
        sys.exit(130)
    except TyperException as exc:  # usage errors (unknown option, bad value): click's exit code 2
        show = getattr(exc, "show", None)
        if show is not None:
            show()
        else:
            typer.echo(f"skyscout: error: {exc}", err=True)
        sys.exit(getattr(exc, "exit_code", 2) or 2)
    if isinstance(rv, int) and rv:
        sys.exit(rv)
