"""``skyscout explore``: the autonomous exploration mission in the simulator (§5.2.2)."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated, Literal, Optional, cast

import typer

from skyscout.cli.options import ConfigOpt, JsonOpt, SeedOpt, SetOpt, emit, settings_from


def explore(
    scene: Annotated[str, typer.Option(help="Built-in scene (room, lshape) or a scene YAML file.")] = "room",
    estimator: Annotated[str, typer.Option(help="'full': the whole estimation stack; 'groundtruth': true poses "
                                                "to the planner (exploration alone).")] = "full",
    no_height: Annotated[bool, typer.Option("--no-height", help="Without the height block (Table 5).")] = False,
    max_time: Annotated[float, typer.Option("--max-time", help="Simulated seconds before giving up.")] = 600.0,
    rerun: Annotated[
        Optional[Path], typer.Option("--rerun", help="Also log the flight to FILE.rrd (viz extra).")
    ] = None,
    autopilot: Annotated[str, typer.Option(help="'sim': the simulated flight controller; 'ardupilot': ArduPilot "
                                                "SITL on the simulator's physics (docs/hardware.md).")] = "sim",
    sitl_binary: Annotated[Optional[Path], typer.Option(
        "--sitl-binary", help="ArduCopter SITL binary for --autopilot ardupilot (else $SKYSCOUT_SITL_BINARY).")]
    = None,
    config: ConfigOpt = None,
    set_: SetOpt = None,
    seed: SeedOpt = None,
    as_json: JsonOpt = False,
) -> None:
    """The autonomous exploration mission (§5.2.2): take off, turn, explore, return, land; report.html."""
    from skyscout.errors import InputError
    from skyscout.tools.explore import Estimator, RunInterrupted, run_explore

    if estimator not in ("full", "groundtruth"):
        raise InputError(f"--estimator must be 'full' or 'groundtruth', not '{estimator}'")
    if autopilot not in ("sim", "ardupilot"):
        raise InputError(f"--autopilot must be 'sim' or 'ardupilot', not '{autopilot}'")
    settings = settings_from(config, set_, seed)
    try:
        result = run_explore(scene, settings, estimator=cast(Estimator, estimator), use_height=not no_height,
                             max_time_s=max_time, rerun_path=rerun,
                             autopilot=cast(Literal["sim", "ardupilot"], autopilot), sitl_binary=sitl_binary)
    except RunInterrupted as exc:
        typer.echo(f"aborted: {exc} (simulated); the partial run (map, metrics.json with interrupted_at_s, "
                   f"report.html) is kept in {exc.run_dir}", err=True)
        sys.exit(130)  # not typer.Exit: skyscout.cli.main drops the code typer returns in non-standalone mode
    emit(result, as_json)
    if result["crashed"]:
        raise typer.Exit(1)
