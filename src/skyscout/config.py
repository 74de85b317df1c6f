"""Configuration: one small pydantic model per block, nested in one ``Settings``.

Loaded from a YAML profile with dotted overrides (``sim.camera.rate_hz=15``). Unknown keys and
out-of-range values raise ``ConfigError`` naming the key. Every run folder gets the resolved YAML.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import Field, ValidationError

from skyscout.configbase import ConfigBlock as _Block
from skyscout.errors import ConfigError
from skyscout.explore.config import ExploreConfig
from skyscout.fusion.config import FusionConfig
from skyscout.hardware_config import HardwareConfig
from skyscout.height.config import HeightConfig
from skyscout.planning.config import PlanningConfig
from skyscout.slam.backend_config import LoopClosureConfig, MemoryConfig, PoseGraphConfig
from skyscout.slam.config import MapConfig, NodeConfig, OdometryConfig


class CameraConfig(_Block):
    """RGB-D camera like the Intel RealSense D435i (datasheet rev. 009, depth module D430)."""

    rate_hz: float = Field(30.0, gt=0, le=90)
    width: Literal[640, 320] = 640
    height: Literal[480, 240] = 480
    fovy_deg: float = Field(58.0, gt=10, lt=120)  # D435 depth vertical FOV 58 deg
    mount_offset_m: tuple[float, float, float] = (0.10, 0.0, 0.0)  # §5.2: 10 cm ahead of the CoG
    min_depth_m: float = Field(0.28, ge=0.05)  # D435 minimum Z at 848x480
    max_depth_m: float = Field(8.0, gt=0.5, le=20.0)
    baseline_m: float = Field(0.050, gt=0)  # D435 stereo baseline 50 mm
    subpixel: float = Field(0.08, ge=0)  # stereo subpixel RMS: sigma_z = z^2 * subpixel / (f * b)
    enabled: bool = True
    # fault injection, for the odometry-loss handling: the colour image goes black for blackout_s (lights
    # out; the IR depth still works) at Poisson onsets, blackouts_per_min on average (0: never)
    blackouts_per_min: float = Field(0.0, ge=0.0)
    blackout_s: float = Field(0.3, gt=0.0)


class RangefinderConfig(_Block):
    """Downward time-of-flight rangefinder like the ST VL53L1X (datasheet DS12385 rev. 15)."""

    rate_hz: float = Field(50.0, gt=0, le=100)  # VL53L1X up to 50 Hz in short mode
    max_range_m: float = Field(4.0, gt=0.1, le=10.0)  # long-distance mode, dark target
    min_range_m: float = Field(0.04, ge=0.0)
    noise_std_m: float = Field(0.003, ge=0.0)  # "a few mm" ranging standard deviation
    mount_offset_m: tuple[float, float, float] = (0.0, 0.0, -0.05)


class ImuConfig(_Block):
    """IMU noise, defaults from the ADIS16448 values of the EuRoC MAV dataset (Burri et al. 2016)."""

    rate_hz: float = Field(200.0, gt=0, le=2000)
    gyro_noise_density: float = Field(1.6968e-4, ge=0)  # rad/s/sqrt(Hz)
    gyro_random_walk: float = Field(1.9393e-5, ge=0)  # rad/s^2/sqrt(Hz)
    accel_noise_density: float = Field(2.0e-3, ge=0)  # m/s^2/sqrt(Hz)
    accel_random_walk: float = Field(3.0e-3, ge=0)  # m/s^3/sqrt(Hz)


class VehicleConfig(_Block):
    """An Iris-like quadrotor (3DR Iris+: 1.28-1.5 kg, 550 mm motor-to-motor)."""

    mass_kg: float = Field(1.5, gt=0.1, le=10)
    arm_length_m: float = Field(0.275, gt=0.05, le=1.0)
    inertia_kg_m2: tuple[float, float, float] = (0.029, 0.029, 0.055)
    max_thrust_per_motor_n: float = Field(9.0, gt=0)
    motor_time_constant_s: float = Field(0.03, gt=0, le=0.5)
    yaw_moment_per_thrust_m: float = Field(0.016, gt=0)  # rotor drag torque / thrust
    linear_drag_n_s_m: float = Field(0.25, ge=0)
    hard_landing_speed_m_s: float = Field(1.5, gt=0)


class DriftingOdometryConfig(_Block):
    """The simulator's drifting odometry (ground truth + random walk); RTAB-Map F2M drifts ~1-2 % indoors."""

    drift_m_per_sqrt_s: float = Field(0.003, ge=0)
    yaw_drift_rad_per_sqrt_s: float = Field(0.0005, ge=0)
    noise_m: float = Field(0.002, ge=0)


class SimConfig(_Block):
    """The MuJoCo simulator: physics rate, sensors, vehicle."""

    physics_rate_hz: float = Field(600.0, gt=50, le=5000)
    camera: CameraConfig = CameraConfig()
    rangefinder: RangefinderConfig = RangefinderConfig()
    imu: ImuConfig = ImuConfig()
    vehicle: VehicleConfig = VehicleConfig()
    odometry: DriftingOdometryConfig = DriftingOdometryConfig()
    gl_backend: Literal["egl", "osmesa"] = "egl"


class AutopilotConfig(_Block):
    """The simulated flight controller (ArduPilot Copter on external navigation)."""

    max_speed_m_s: float = Field(0.5, gt=0, le=10)  # WPNAV_SPEED-like horizontal limit
    max_climb_m_s: float = Field(0.5, gt=0, le=5)
    max_yaw_rate_deg_s: float = Field(45.0, gt=0, le=360)
    # land after this long without vision (ArduPilot's EKF falls back and lands after ~7 s; 3 s here, so
    # a mission can hold through a short odometry loss and continue, mission.max_lost_s = 2 s)
    vision_timeout_s: float = Field(3.0, gt=0, le=30)
    takeoff_speed_m_s: float = Field(0.5, gt=0, le=5)
    land_speed_m_s: float = Field(0.4, gt=0, le=5)
    waypoint_radius_m: float = Field(0.1, gt=0)
    pos_gain: float = Field(1.0, gt=0)
    vel_gain: float = Field(2.5, gt=0)
    vel_integral_gain: float = Field(0.8, ge=0)
    att_gain: float = Field(6.0, gt=0)  # rad/s per rad
    rate_gain: float = Field(18.0, gt=0)  # 1/s
    max_tilt_deg: float = Field(25.0, gt=1, le=60)
    vision_noise_m: float = Field(0.01, gt=0)


class RunConfig(_Block):
    """Where and how runs are written."""

    runs_dir: Path = Path("runs")
    seed: int = Field(0, ge=0)
    record: bool = False


class SlamConfig(_Block):
    """Visual SLAM (§4.1): F2M odometry, nodes, memory, loop closure, pose graph, global map."""

    odometry: OdometryConfig = OdometryConfig()
    nodes: NodeConfig = NodeConfig()
    memory: MemoryConfig = MemoryConfig()
    loop_closure: LoopClosureConfig = LoopClosureConfig()
    pose_graph: PoseGraphConfig = PoseGraphConfig()
    mapping: MapConfig = MapConfig()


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
    route_clearance_m: float = Field(0.55, gt=0.0)  # preferred clearance of routes (> the stop corridor)
    # the least clearance a route may keep (a doorway): more than this to every obstacle, a gap passing when
    # wider than twice it, 0.9 m (planning.vff.vehicle_radius_m 0.35 + 0.10 m): on the true geometry 1.0 m doors
    # pass, 0.9 m ones do not. A frontier with no such route is first looked at from the nearest routable
    # cell (closer_look_m), then reported unreachable (docs/planning.md "Doorways")
    route_min_clearance_m: float = Field(0.45, gt=0.0)
    # the planner's grid narrows a gap by about a cell (depth noise and pose error spill jamb points into its
    # edge cells: tests/test_projected_grid.py); routes on it give that back (a mapped 1.0 m door is 18-19 cells,
    # a 0.9 m one 16-17; an 18-cell gap passes, a 17-cell one does not)
    grid_erosion_m: float = Field(0.05, ge=0.0)
    # a route cell with less than route_clearance_m costs this many steps: routes keep the preferred clearance
    # except where the map has no room (one door on the way no longer brings the whole route to the minimum)
    route_narrow_cost: int = Field(4, ge=1)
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

    sim: SimConfig = SimConfig()
    autopilot: AutopilotConfig = AutopilotConfig()
    height: HeightConfig = HeightConfig()
    slam: SlamConfig = SlamConfig()
    fusion: FusionConfig = FusionConfig()
    explore: ExploreConfig = ExploreConfig()
    planning: PlanningConfig = PlanningConfig()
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
