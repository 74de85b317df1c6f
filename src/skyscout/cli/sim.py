"""``skyscout sim ...``: the built-in MuJoCo simulator (scripted flight, real-time factor, scene list)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Literal, Optional, cast

import typer

from skyscout.cli.options import ConfigOpt, JsonOpt, SeedOpt, SetOpt, emit, settings_from

app = typer.Typer(help="The built-in MuJoCo simulator.", no_args_is_help=True)


@app.command("fly")
def sim_fly(
    scene: Annotated[str, typer.Option(help="Built-in scene name or a scene YAML file.")] = "room",
    waypoints: Annotated[
        Optional[str], typer.Option(help="'x,y,z;x,y,z;...' in metres (default: the scene's survey path).")
    ] = None,
    record: Annotated[bool, typer.Option("--record", help="Write the sensor streams as a ROS 2 bag (MCAP).")] = False,
    name: Annotated[str, typer.Option(help="Run folder name prefix.")] = "fly",
    max_time: Annotated[float, typer.Option("--max-time", help="Simulated seconds before giving up.")] = 600.0,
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
    """Scripted waypoint flight whose vision poses are the simulator's ground truth; writes a run folder."""
    from skyscout.errors import InputError
    from skyscout.tools.fly import run_scripted_flight

    if autopilot not in ("sim", "ardupilot"):
        raise InputError(f"--autopilot must be 'sim' or 'ardupilot', not '{autopilot}'")
    settings = settings_from(config, set_, seed)
    result = run_scripted_flight(scene, settings, waypoints, record=record or settings.run.record, name=name,
                                 max_time_s=max_time, autopilot=cast(Literal["sim", "ardupilot"], autopilot),
                                 sitl_binary=sitl_binary)
    emit(result, as_json)
    if result["crashed"]:
        raise typer.Exit(1)


@app.command("bench")
def sim_bench(
    seconds: Annotated[float, typer.Option(help="Simulated seconds per repetition.")] = 10.0,
    repeats: Annotated[int, typer.Option(min=1, help="Repetitions (the median is reported).")] = 3,
    scene: Annotated[str, typer.Option(help="Scene to fly in.")] = "room",
    config: ConfigOpt = None,
    set_: SetOpt = None,
    as_json: JsonOpt = False,
) -> None:
    """Real-time factor of physics + RGB-D + rangefinder + IMU with the controller in the loop."""
    from skyscout.tools.bench import simulator_benchmark

    emit(simulator_benchmark(scene, settings_from(config, set_, None), seconds, repeats), as_json)


@app.command("scenes")
def sim_scenes(as_json: JsonOpt = False) -> None:
    """List the built-in scenes."""
    from skyscout.sim.scene import builtin_scenes

    names = builtin_scenes()
    if as_json:
        typer.echo(json.dumps({"scenes": names}))
    else:
        for n in names:
            typer.echo(n)
