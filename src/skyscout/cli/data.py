"""Commands over recorded or simulated data: ``odometry``, ``map``, ``height-test``, ``height-log``."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any, Optional

import typer

from skyscout.cli.options import ConfigOpt, JsonOpt, SeedOpt, SetOpt, emit, resolve_input, settings_from

# the RGB-D sources of `odometry` and `map`
SourceArg = Annotated[
    str, typer.Argument(help="A TUM RGB-D folder, a bag (or a run folder with bag/), or sim:<scene>.")
]
MaxFramesOpt = Annotated[Optional[int], typer.Option("--max-frames", min=1, help="Stop after N frames.")]
SimTimeOpt = Annotated[float, typer.Option("--max-time", help="sim:<scene>: simulated seconds at most.")]
SimWaypointsOpt = Annotated[
    Optional[str], typer.Option("--waypoints", help="sim:<scene>: 'x,y,z;x,y,z;...' to fly (default: the survey).")
]


def _run_rgbd(runner: Callable[..., dict[str, Any]], path: str, max_frames: int | None, max_time: float,
              waypoints: str | None, config: Path | None, set_: list[str] | None, seed: int | None,
              as_json: bool) -> None:
    """``odometry`` and ``map``: the same source options, one runner each."""
    from skyscout.flight import parse_waypoints

    settings = settings_from(config, set_, seed)
    wps = parse_waypoints(waypoints) if waypoints else None
    path = resolve_input(path)  # before the run folder moves runs/latest
    emit(runner(path, settings, max_frames=max_frames, max_time_s=max_time, waypoints_m=wps), as_json)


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
    from skyscout.tools.odometry import run_odometry

    _run_rgbd(run_odometry, path, max_frames, max_time, waypoints, config, set_, seed, as_json)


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
    from skyscout.tools.mapping import run_map

    _run_rgbd(run_map, path, max_frames, max_time, waypoints, config, set_, seed, as_json)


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
    settings = settings_from(config, set_, None)
    result = run_height_tests(
        parse_tests(test), runs, seed, settings, mode, ["hough"] + ([baseline] if baseline else []), workers
    )
    if as_json:  # one JSON document: {"run_dir": ..., "tests": [one object per test and plane estimator]}
        typer.echo(json.dumps({"run_dir": result["run_dir"], "tests": result["results"]}))
    else:
        typer.echo(result["table"])
        typer.echo(f"run folder: {result['run_dir']}")


def height_log(
    path: Annotated[Path, typer.Argument(help="An ArduPilot CTUN csv (SonAlt, BarAlt), e.g. *_ctun.csv.")],
    as_json: JsonOpt = False,
) -> None:
    """Run the height estimator on a real sonar log (no IMU: constant-velocity process) and count rejections."""
    from skyscout.sources.ardupilot_log import run_height_on_log

    r = run_height_on_log(path)
    emit(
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
