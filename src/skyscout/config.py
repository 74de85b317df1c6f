"""Configuration: ``Settings`` nests every block's config (each beside its block, ``<package>/config.py``),
plus the mission's and the runners'.

Loaded from a YAML profile with dotted overrides (``sim.camera.rate_hz=15``). Unknown keys and
out-of-range values raise ``ConfigError`` naming the key. Every run folder gets the resolved YAML.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import Field, ValidationError

from skyscout.autopilot.config import AutopilotConfig, MavlinkConfig
from skyscout.configbase import ConfigBlock as _Block
from skyscout.errors import ConfigError
from skyscout.explore.config import ExploreConfig
from skyscout.fusion.config import FusionConfig
from skyscout.height.config import HeightConfig
from skyscout.planning.config import PlanningConfig
from skyscout.rig import RigConfig
from skyscout.sim.config import SimConfig
from skyscout.slam.config import SlamConfig
from skyscout.sources.config import RealsenseConfig, ReplayTopicsConfig, UartConfig


class FlyLiveConfig(_Block):
    """``skyscout fly``: the live runner (``hardware.fly.*``)."""

    rangefinder: Literal["uart", "autopilot", "none"] = "uart"  # where the live range comes from
    hover_s: float = Field(10.0, ge=0.0)  # --mission hover: hold this long at the take-off altitude
    replay_speed: float = Field(1.0, gt=0.0, le=20.0)  # replay:BAG sources are paced at this x real time
    # the fused state is sent at hardware.mavlink.rate_hz carried forward to the present; older than this
    # (the stack has fallen behind its sensors) it is stale and not sent
    max_pose_age_s: float = Field(0.25, gt=0.0, le=2.0)
    mission_rate_hz: float = Field(20.0, gt=0.0, le=200.0)
    max_time_s: float = Field(900.0, gt=0.0)

class SitlConfig(_Block):
    """ArduPilot SITL on the simulator's physics (``--autopilot ardupilot``, ``hardware.sitl.*``)."""

    # SITL paces its frames to the wall clock times this; lock-step holds it to the loop's pace anyway, so a
    # high value lets the loop run as fast as it can (SITL's own timeouts are on its simulated clock)
    speedup: float = Field(20.0, gt=0.0, le=1000.0)
    # SITL's physics frame rate (SIM_RATE_HZ, given as --rate: a defaults file sets it too late for the first
    # frames): the simulator's physics runs at this rate in an ArduPilot run (replaces sim.physics_rate_hz).
    # 1200 Hz is three frames per ArduCopter 400 Hz loop; at 600 Hz (1.5 frames per loop) the room mission's
    # odometry reset six times and its map was 47 % complete (seed 0), at 1200 Hz it stayed >= 99 %
    rate_hz: int = Field(1200, ge=400, le=5000)


class HardwareConfig(_Block):
    """The hardware path's settings (``hardware.*``)."""

    mavlink: MavlinkConfig = MavlinkConfig()
    uart: UartConfig = UartConfig()
    realsense: RealsenseConfig = RealsenseConfig()
    replay: ReplayTopicsConfig = ReplayTopicsConfig()
    fly: FlyLiveConfig = FlyLiveConfig()
    sitl: SitlConfig = SitlConfig()


class RunConfig(_Block):
    """Where and how runs are written."""

    runs_dir: Path = Path("runs")
    seed: int = Field(0, ge=0)
    record: bool = False


class MissionConfig(_Block):
    """The exploration mission of §5.2.2: take off, turn 360 deg, explore, return home, land."""

    takeoff_altitude_m: float = Field(1.0, ge=0.3, le=5.0)
    speed_m_s: float = Field(1.0, gt=0.0, le=5.0)  # the horizontal speed limit given to the autopilot
    # the RGB-D rate during the mission (replaces sim.camera.rate_hz): 15 Hz (a D435 mode) halves rendering
    # and SLAM, so a room mission runs about as fast as real time on this machine; the odometry tracks at
    # 1 m/s and 45 deg/s either way (docs/mission.md has both rates measured)
    camera_rate_hz: float = Field(15.0, gt=0.0, le=90.0)
    spin: bool = True  # the initial 360 deg turn to see the surroundings
    replan_period_s: float = Field(1.0, gt=0.0)  # 2-D map projection + frontier detection
    planner_rate_hz: float = Field(10.0, gt=0.0)  # VFF waypoints sent to the autopilot
    goal_reached_m: float = Field(0.5, gt=0.0)
    goal_timeout_s: float = Field(40.0, gt=0.0)  # a goal not reached in this time is marked unreachable
    home_tolerance_m: float = Field(0.3, gt=0.0)
    closer_look_m: float = Field(2.0, ge=0.0)  # how far from such a frontier's goal the look may be (0: off)
    stop_hold_s: float = Field(1.0, ge=0.0)  # after a reactive stop: hold this long, then a new route
    stops_per_goal: int = Field(3, ge=1)  # reactive stops on the way to one goal before it is given up
    # after a stop's hold: turn in place to face the new route first when it lies more than this off the
    # camera axis, so the camera (and the stop's corridor) looks where the vehicle goes; at most turn_max_s
    turn_first_deg: float = Field(20.0, gt=0.0, le=180.0)
    turn_max_s: float = Field(5.0, gt=0.0)
    # odometry lost longer than this: "land" at the last known position (the dissertation), or "continue"
    # if the odometry recovers (re-initialised, reset counter +1) before max_lost_s
    on_odometry_loss: Literal["land", "continue"] = "continue"
    max_lost_s: float = Field(2.0, gt=0.0)
    # flaky tracking: this many losses starting within flaky_window_s count as one long loss however short
    # each was (hold where the vehicle is, or land under "land"); the mission goes on once the odometry has
    # tracked for flaky_steady_s in a row, the goal it was flying to deferred for a later retry
    flaky_losses: int = Field(3, ge=2)
    flaky_window_s: float = Field(5.0, gt=0.0)
    flaky_steady_s: float = Field(1.5, gt=0.0)


class StackConfig(_Block):
    """The onboard stack's own settings (``stack.*``): how it reacts to map corrections, and the groundtruth
    estimator's map insertion."""

    # a loop-closure correction larger than this is a pose jump: the planner's grid is rebuilt from the
    # corrected nodes (at most every grid_rebuild_interval_s) and the height block restarts its floor plane
    # (the fusion has its own, finer threshold: fusion.reset_on_correction_m)
    correction_m: float = Field(0.05, gt=0.0)
    correction_deg: float = Field(2.0, gt=0.0)
    grid_rebuild_interval_s: float = Field(10.0, ge=0.0)
    node_distance_m: float = Field(0.3, gt=0.0)  # groundtruth estimator: map insertion spacing ...
    node_interval_s: float = Field(1.0, gt=0.0)  # ... or period


class Settings(_Block):
    """All of skyscout's configuration."""

    rig: RigConfig = RigConfig()
    sim: SimConfig = SimConfig()
    autopilot: AutopilotConfig = AutopilotConfig()
    height: HeightConfig = HeightConfig()
    slam: SlamConfig = SlamConfig()
    fusion: FusionConfig = FusionConfig()
    explore: ExploreConfig = ExploreConfig()
    planning: PlanningConfig = PlanningConfig()
    stack: StackConfig = StackConfig()
    mission: MissionConfig = MissionConfig()
    hardware: HardwareConfig = HardwareConfig()
    run: RunConfig = RunConfig()


def _parse_value(text: str) -> Any:
    return yaml.safe_load(text) if text.strip() else text


def _set_dotted(tree: dict[str, Any], key: str, value: Any) -> None:
    parts = key.split(".")
    node = tree
    for part in parts[:-1]:
        child = node.setdefault(part, {})
        if not isinstance(child, dict):
            raise ConfigError(f"config key '{key}': '{part}' is not a section")
        node = child
    node[parts[-1]] = value


def _format_validation(err: ValidationError) -> str:
    first = err.errors()[0]
    key = ".".join(str(p) for p in first["loc"])
    kind = first["type"]
    if kind == "extra_forbidden":
        return f"unknown config key '{key}'"
    return f"config key '{key}': {first['msg']}"


def load_settings(path: Path | None = None, overrides: list[str] | None = None) -> Settings:
    """Settings from an optional YAML profile plus ``key=value`` dotted overrides."""
    tree: dict[str, Any] = {}
    if path is not None:
        try:
            loaded = yaml.safe_load(Path(path).read_text())
        except FileNotFoundError as exc:
            raise ConfigError(f"config file not found: {path}") from exc
        except yaml.YAMLError as exc:
            raise ConfigError(f"config file {path} is not valid YAML: {exc}") from exc
        if loaded is not None and not isinstance(loaded, dict):
            raise ConfigError(f"config file {path} must hold a mapping at its top level")
        tree = loaded or {}
    for item in overrides or []:
        if "=" not in item:
            raise ConfigError(f"override '{item}' must look like key=value")
        key, value = item.split("=", 1)
        _set_dotted(tree, key.strip(), _parse_value(value))
    try:
        return Settings.model_validate(tree)
    except ValidationError as exc:
        raise ConfigError(_format_validation(exc)) from None


def settings_to_yaml(settings: Settings) -> str:
    """The resolved configuration as YAML (round-trips through ``load_settings``)."""
    return yaml.safe_dump(settings.model_dump(mode="json"), sort_keys=False)
