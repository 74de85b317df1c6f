"""The hardware path: ``autopilot-setup``, ``replay``, ``fly`` (a real vehicle over MAVLink)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any, Optional

import typer

from skyscout.cli.options import ConfigOpt, JsonOpt, SetOpt, emit, resolve_input, settings_from

ConnectOpt = Annotated[Optional[str], typer.Option(
    "--connect", help="pymavlink connection: tcp:HOST:PORT, udpin:HOST:PORT, udpout:HOST:PORT, /dev/ttyACM0 "
                      "(default: hardware.mavlink.connection).")]
TopicsOpt = Annotated[Optional[list[str]], typer.Option(
    "--topics", help="Topic override KIND=/topic (KIND: color_image, depth_image, camera_info, rangefinder, imu, "
                     "groundtruth_odom); repeatable.")]


def _with_connect(settings: Any, connect: str | None) -> Any:
    """``settings`` with ``hardware.mavlink.connection`` replaced by ``--connect`` (when given)."""
    if connect is None:
        return settings
    hw = settings.hardware
    return settings.model_copy(update={"hardware": hw.model_copy(
        update={"mavlink": hw.mavlink.model_copy(update={"connection": connect})})})


def autopilot_setup(
    connect: ConnectOpt = None,
    apply: Annotated[bool, typer.Option("--apply", help="Write the differing parameters (PARAM_SET, verified).")]
    = False,
    config: ConfigOpt = None,
    set_: SetOpt = None,
    as_json: JsonOpt = False,
) -> None:
    """ArduPilot parameters for GPS-free flight on external navigation: print, or --apply them."""
    from skyscout.autopilot.mavlink_setup import run_autopilot_setup

    settings = _with_connect(settings_from(config, set_, None), connect)
    result = run_autopilot_setup(settings.hardware.mavlink, apply=apply,
                                 camera_position_m=settings.rig.camera.position_m)
    if as_json:
        emit(result, True)
        return
    typer.echo(f"{'parameter':<16} {'wanted':>8} {'vehicle':>8}  change  reboot  why")
    for r in result["parameters"]:
        prev = "?" if r["previous"] is None else f"{r['previous']:g}"
        change = r["name"] in result["changed"] or (r["change"] and not result["applied"])
        typer.echo(f"{r['name']:<16} {r['value']:>8g} {prev:>8}  {'yes' if change else '-':<6}  "
                   f"{'yes' if r['reboot'] else '-':<6}  {r['reason']}")
    typer.echo(f"applied: {result['applied']}  changed: {', '.join(result['changed']) or '-'}"
               f"  reboot required: {result['reboot_required']}")
    typer.echo(f"PX4: {result['px4']}")


def replay(
    bag: Annotated[Path, typer.Argument(help="A ROS 2 bag folder, a ROS 1 .bag file, or a run folder with bag/.")],
    topics: TopicsOpt = None,
    max_time: Annotated[Optional[float], typer.Option("--max-time", help="Stop after this many bag seconds.")]
    = None,
    config: ConfigOpt = None,
    set_: SetOpt = None,
    as_json: JsonOpt = False,
) -> None:
    """Run the estimation stack (NavStack) on a recorded bag; writes a run folder like a flight's."""
    from skyscout.tools.replay import parse_topic_overrides, run_replay

    settings = settings_from(config, set_, None)
    bag = Path(resolve_input(str(bag)))  # before the run folder moves runs/latest
    emit(run_replay(bag, settings, parse_topic_overrides(topics, settings), max_time_s=max_time), as_json)


def fly(
    connect: ConnectOpt = None,
    source: Annotated[str, typer.Option("--source", help="'realsense' (live, or realsense:FILE.bag) or "
                                                         "'replay:BAG'.")] = "realsense",
    mission: Annotated[str, typer.Option("--mission", help="'explore' (§5.2.2) or 'hover'.")] = "hover",
    config: ConfigOpt = None,
    set_: SetOpt = None,
    as_json: JsonOpt = False,
) -> None:
    """Fly a real vehicle over MAVLink: NavStack on live/replayed sensors -> external navigation + mission."""
    from skyscout.errors import InputError
    from skyscout.tools.fly_live import run_fly_live

    if mission not in ("explore", "hover"):
        raise InputError(f"--mission must be 'explore' or 'hover', not '{mission}'")
    settings = _with_connect(settings_from(config, set_, None), connect)
    result = run_fly_live(settings, resolve_input(source), mission)  # runs/latest resolved first
    emit(result, as_json)
    if not result.get("landed", False) or result.get("error"):
        raise typer.Exit(1)
