"""The ``skyscout`` command: parse, load config, call a runner, print. No algorithm lives here."""

from __future__ import annotations

import json
import logging
import sys
from pathlib import Path
from typing import Annotated, Any, Optional

import typer
from typer.exceptions import TyperException

from skyscout import __version__
from skyscout.errors import SkyscoutError

log = logging.getLogger("skyscout")

app = typer.Typer(help="skyscout: GNSS-free indoor quadrotor autonomy.", no_args_is_help=True, add_completion=False)
sim_app = typer.Typer(help="The built-in MuJoCo simulator.", no_args_is_help=True)
app.add_typer(sim_app, name="sim")

ConfigOpt = Annotated[Optional[Path], typer.Option("--config", help="YAML profile to load.")]
SetOpt = Annotated[Optional[list[str]], typer.Option("--set", help="Dotted override, e.g. sim.camera.rate_hz=15.")]
JsonOpt = Annotated[bool, typer.Option("--json", help="Print one JSON object on stdout.")]
SeedOpt = Annotated[Optional[int], typer.Option("--seed", help="Random seed (default: run.seed).")]
# the RGB-D sources of `odometry` and `map`
SourceArg = Annotated[str, typer.Argument(help="A TUM RGB-D folder, a bag (or a run folder with bag/), or sim:<scene>.")]
MaxFramesOpt = Annotated[Optional[int], typer.Option("--max-frames", min=1, help="Stop after N frames.")]
SimTimeOpt = Annotated[float, typer.Option("--max-time", help="sim:<scene>: simulated seconds at most.")]
SimWaypointsOpt = Annotated[
    Optional[str], typer.Option("--waypoints", help="sim:<scene>: 'x,y,z;x,y,z;...' to fly (default: the survey).")
]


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
    logging.basicConfig(
        level=logging.DEBUG if verbose else logging.INFO,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
        stream=sys.stderr,
    )


def _settings(config: Path | None, overrides: list[str] | None, seed: int | None):
    from skyscout.config import load_settings

    extra = list(overrides or [])
    if seed is not None:
        extra.append(f"run.seed={seed}")
    return load_settings(config, extra)


def _emit(result: dict[str, Any], as_json: bool) -> None:
    if as_json:
        typer.echo(json.dumps(result))
    else:
        width = max((len(k) for k in result), default=0)
        for key, value in result.items():
            typer.echo(f"{key:>{width}}: {value}")


@sim_app.command("fly")
def sim_fly(
    scene: Annotated[str, typer.Option(help="Built-in scene name or a scene YAML file.")] = "room",
    waypoints: Annotated[
        Optional[str], typer.Option(help="'x,y,z;x,y,z;...' in metres (default: the scene's survey path).")
    ] = None,
    record: Annotated[bool, typer.Option("--record", help="Write the sensor streams as a ROS 2 bag (MCAP).")] = False,
    name: Annotated[str, typer.Option(help="Run folder name prefix.")] = "fly",
    max_time: Annotated[float, typer.Option("--max-time", help="Simulated seconds before giving up.")] = 600.0,
    config: ConfigOpt = None,
    set_: SetOpt = None,
    seed: SeedOpt = None,
    as_json: JsonOpt = False,
) -> None:
    """Scripted waypoint flight whose vision poses are the simulator's ground truth; writes a run folder."""
    from skyscout.tools.fly import run_scripted_flight

    settings = _settings(config, set_, seed)
    result = run_scripted_flight(scene, settings, waypoints, record=record or settings.run.record, name=name, max_time_s=max_time)
    _emit(result, as_json)
    if result["crashed"]:
        raise typer.Exit(1)


@sim_app.command("bench")
def sim_bench(
    seconds: Annotated[float, typer.Option(help="Simulated seconds per repetition.")] = 10.0,
    repeats: Annotated[int, typer.Option(help="Repetitions (the median is reported).")] = 3,
    scene: Annotated[str, typer.Option(help="Scene to fly in.")] = "room",
    config: ConfigOpt = None,
    set_: SetOpt = None,
    as_json: JsonOpt = False,
) -> None:
    """Real-time factor of physics + RGB-D + rangefinder + IMU with the controller in the loop."""
    from skyscout.tools.bench import simulator_benchmark

    settings = _settings(config, set_, None)
    _emit(simulator_benchmark(scene, settings, seconds, repeats), as_json)


@sim_app.command("scenes")
def sim_scenes(as_json: JsonOpt = False) -> None:
    """List the built-in scenes."""
    from skyscout.sim.scene import builtin_scenes

    names = builtin_scenes()
    if as_json:
        typer.echo(json.dumps({"scenes": names}))
    else:
        for n in names:
            typer.echo(n)


@app.command("height-test")
def height_test(
    test: Annotated[str, typer.Option("--test", help="1-5, a list like 1,3, or 'all'.")] = "all",
    runs: Annotated[int, typer.Option(min=1, max=1000, help="Seeded runs per test.")] = 30,
    seed: Annotated[int, typer.Option(min=0, help="First seed (runs use seed .. seed+runs-1).")] = 0,
    mode: Annotated[str, typer.Option(help="'default' (ours) or 'paper' (the dissertation's method).")] = "default",
    baseline: Annotated[
        Optional[str], typer.Option(help="'ransac': also run a RANSAC plane fit on the same flights.")
    ] = None,
    workers: Annotated[int, typer.Option(min=1, max=64, help="Parallel processes.")] = 1,
    config: ConfigOpt = None,
    set_: SetOpt = None,
    as_json: JsonOpt = False,
) -> None:
    """The five height tests of §5.2.1 (Table 2, Figures 28-29) on the height-course scene."""
    from skyscout.errors import InputError
    from skyscout.experiments.height_tests import parse_tests
    from skyscout.tools.height_test import run_height_tests

    if mode not in ("default", "paper"):
        raise InputError(f"--mode must be 'default' or 'paper', not '{mode}'")
    if baseline not in (None, "ransac"):
        raise InputError(f"--baseline must be 'ransac', not '{baseline}'")
    settings = _settings(config, set_, None)
    result = run_height_tests(
        parse_tests(test), runs, seed, settings, mode, ["hough"] + ([baseline] if baseline else []), workers
    )
    if as_json:  # one JSON document: {"run_dir": ..., "tests": [one object per test and plane estimator]}
        typer.echo(json.dumps({"run_dir": result["run_dir"], "tests": result["results"]}))
    else:
        typer.echo(result["table"])
        typer.echo(f"run folder: {result['run_dir']}")


@app.command("height-log")
def height_log(
    path: Annotated[Path, typer.Argument(help="An ArduPilot CTUN csv (SonAlt, BarAlt), e.g. *_ctun.csv.")],
    as_json: JsonOpt = False,
) -> None:
    """Run the height estimator on a real sonar log (no IMU: constant-velocity process) and count rejections."""
    from skyscout.sources.ardupilot_log import run_height_on_log

    r = run_height_on_log(path)
    _emit(
        {
            "log": str(r.path),
            "readings": r.readings,
            "accepted": r.accepted,
            "rejected": r.rejected,
            "malformed_rows": r.malformed_rows,
            "height_m_min": round(float(r.height_m.min()), 3) if len(r.height_m) else None,
            "height_m_max": round(float(r.height_m.max()), 3) if len(r.height_m) else None,
        },
        as_json,
    )


@app.command("odometry")
def odometry(
    path: SourceArg,
    max_frames: MaxFramesOpt = None,
    max_time: SimTimeOpt = 600.0,
    waypoints: SimWaypointsOpt = None,
    config: ConfigOpt = None,
    set_: SetOpt = None,
    seed: SeedOpt = None,
    as_json: JsonOpt = False,
) -> None:
    """F2M RGB-D odometry (§4.1.1): ATE, RPE, per-axis RMSE, tracked ratio, fps; TUM files in a run folder."""
    from skyscout.flight import parse_waypoints
    from skyscout.tools.odometry import run_odometry

    settings = _settings(config, set_, seed)
    wps = parse_waypoints(waypoints) if waypoints else None
    _emit(run_odometry(path, settings, max_frames=max_frames, max_time_s=max_time, waypoints_m=wps), as_json)


@app.command("map")
def map_(
    path: SourceArg,
    max_frames: MaxFramesOpt = None,
    max_time: SimTimeOpt = 600.0,
    waypoints: SimWaypointsOpt = None,
    config: ConfigOpt = None,
    set_: SetOpt = None,
    seed: SeedOpt = None,
    as_json: JsonOpt = False,
) -> None:
    """Visual SLAM (§4.1): odometry, memory, loop closure, pose graph; OctoMap (.bt) and 2-D map_server grid."""
    from skyscout.flight import parse_waypoints
    from skyscout.tools.mapping import run_map

    settings = _settings(config, set_, seed)
    wps = parse_waypoints(waypoints) if waypoints else None
    _emit(run_map(path, settings, max_frames=max_frames, max_time_s=max_time, waypoints_m=wps), as_json)


@app.command("explore")
def explore(
    scene: Annotated[str, typer.Option(help="Built-in scene (room, lshape) or a scene YAML file.")] = "room",
    estimator: Annotated[str, typer.Option(help="'full': the whole estimation stack; 'groundtruth': true poses "
                                                "to the planner (exploration alone).")] = "full",
    no_height: Annotated[bool, typer.Option("--no-height", help="Without the height block (Table 5).")] = False,
    max_time: Annotated[float, typer.Option("--max-time", help="Simulated seconds before giving up.")] = 600.0,
    rerun: Annotated[Optional[Path], typer.Option("--rerun", help="Also log the flight to FILE.rrd (viz extra).")] = None,
    config: ConfigOpt = None,
    set_: SetOpt = None,
    seed: SeedOpt = None,
    as_json: JsonOpt = False,
) -> None:
    """The autonomous exploration mission (§5.2.2): take off, turn, explore, return, land; report.html."""
    from skyscout.errors import InputError
    from skyscout.tools.explore import run_explore

    if estimator not in ("full", "groundtruth"):
        raise InputError(f"--estimator must be 'full' or 'groundtruth', not '{estimator}'")
    settings = _settings(config, set_, seed)
    result = run_explore(scene, settings, estimator=estimator, use_height=not no_height, max_time_s=max_time,
                         rerun_path=rerun)
    _emit(result, as_json)
    if result["crashed"]:
        raise typer.Exit(1)


def _register_subcommands() -> None:
    """Commands defined beside their runners (hardware path, campaigns) add themselves to ``app``."""
    from skyscout import cli_campaign, cli_hardware

    cli_hardware.register(app)
    cli_campaign.register(app)


_register_subcommands()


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


if __name__ == "__main__":
    main()
