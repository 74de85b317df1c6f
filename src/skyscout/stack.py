"""NavStack: the onboard pipeline of the dissertation's Figure 11, and the only place that knows its order.

Estimation side (per message): IMU -> height block (§4.2) and fusion (§4.3); rangefinder -> height block ->
fusion; RGB-D frame -> visual SLAM (§4.1) -> fusion and height block; the same frame -> reactive stop
(§4.5). Planning side (called by the mission): the SLAM map -> 2-D grid -> frontiers (§4.4); goals ->
reachability and the virtual force field (§4.5) -> waypoints.

With ``estimator="groundtruth"`` the SLAM and fusion are bypassed: the planner is given true poses and the
map is built from the depth frames at the true camera poses (to test exploration alone). Blocks never read a
clock; the stack times each block call (``timings``) because the report shows compute time per block.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Literal

import numpy as np

from skyscout.config import Settings
from skyscout.errors import InputError
from skyscout.explore.frontiers import FrontierDetector, FrontierResult, NoFreeCell
from skyscout.fusion.kalman import FusedState, FusionKalman
from skyscout.geometry import invert_T, yaw_of
from skyscout.height.estimator import HeightEstimate, HeightEstimator
from skyscout.messages import ImuSample, PoseEstimate, RangeSample, RgbdFrame
from skyscout.planning.reachability import ObstacleIndex, ReachabilityChecker
from skyscout.planning.route import RouteCheck, grid_route
from skyscout.planning.safety import ReactiveStop, StopDecision
from skyscout.planning.vff import VffPlanner, VffStep
from skyscout.rig import T_body_camera
from skyscout.slam.backend import SlamBackend
from skyscout.slam.grid2d import ProjectedGrid
from skyscout.slam.mapping import OccupancyGrid2D, OccupancyMap3D, depth_cloud
from skyscout.slam.pnp import rotation_deg

if TYPE_CHECKING:
    from skyscout.mission import MissionStack

log = logging.getLogger(__name__)

Estimator = Literal["full", "groundtruth"]


@dataclass(frozen=True)
class PlanningPose:
    """The pose the mission plans from: world ENU position (3,) and yaw (rad); position None before the
    fusion starts."""

    position_m: np.ndarray | None
    yaw_rad: float


@dataclass(frozen=True)
class FrameOutput:
    """What one RGB-D frame produced: the SLAM body pose (None when lost or not estimated) and the stop."""

    vision: PoseEstimate | None
    lost: bool
    stop: StopDecision


class NavStack:
    """Height (§4.2), visual SLAM (§4.1), fusion (§4.3), frontiers (§4.4), local planning and safety (§4.5)."""

    def __init__(self, settings: Settings, *, estimator: Estimator = "full", use_height: bool = True) -> None:
        self.settings = settings
        self.estimator = estimator
        self.use_height = use_height
        self.T_body_camera = T_body_camera(settings.rig)
        self._T_camera_body = invert_T(self.T_body_camera)
        self.slam = SlamBackend(settings.slam) if estimator == "full" else None
        self._map = OccupancyMap3D(settings.slam.mapping) if estimator == "groundtruth" else None
        self.height = HeightEstimator(settings.height, settings.rig.rangefinder.position_m) if use_height else None
        self.fusion = FusionKalman(settings.fusion)
        self.frontiers = FrontierDetector(settings.explore)
        self.reachability = ReachabilityChecker(settings.planning.reachability)
        self.vff = VffPlanner(settings.planning.vff)
        self.stop = ReactiveStop(settings.planning.stop)
        self.motion_path_m: np.ndarray | None = None  # (K, 3) world path about to be flown (the stop's corridor)
        self.timings: list[tuple[float, str, float]] = []  # (t, block, ms)
        self.last_height: HeightEstimate | None = None
        self.last_frontiers: FrontierResult | None = None  # the last WFD result (for logging)
        self.last_vff: VffStep | None = None  # the last planner step (for logging)
        self.last_vision: PoseEstimate | None = None  # the last SLAM pose sent to the fusion
        self.lost = False  # the latest RGB-D frame gave no SLAM pose
        self._t = 0.0
        self._last_insert: tuple[float, np.ndarray] | None = None
        self.grid: OccupancyGrid2D | None = None
        self.projected = ProjectedGrid(settings.slam.mapping)  # the planner's 2-D grid, updated per node
        self._grid_stale = False
        self._next_rebuild_t = -np.inf
        self.pose_jumps = 0  # loop-closure corrections larger than stack.correction_m / correction_deg
        self._T_map_odom_seen = np.eye(4)
        self.fusion_resets = 0  # corrections larger than fusion.reset_on_correction_m / _deg
        self._T_map_odom_fused = np.eye(4)

    def _on_correction(self) -> None:
        """After a pose-graph optimisation: a pose jump for the fusion (MAVLink reset semantics) when the
        correction moved the pose beyond a centimetre (a smaller one is absorbed as an observation); a grid
        rebuild when it moved the map beyond stack.correction_m / correction_deg."""
        assert self.slam is not None  # corrections come from the SLAM back end
        T = self.slam.T_map_odom

        def moved(ref: np.ndarray, m: float, deg: float) -> bool:
            D = invert_T(ref) @ T
            return float(np.linalg.norm(D[:3, 3])) > m or rotation_deg(D[:3, :3]) > deg

        f, c = self.settings.fusion, self.settings.stack
        if moved(self._T_map_odom_fused, f.reset_on_correction_m, f.reset_on_correction_deg):
            self.fusion_resets += 1
            self._T_map_odom_fused = T.copy()
        if moved(self._T_map_odom_seen, c.correction_m, c.correction_deg):
            self.pose_jumps += 1
            self._T_map_odom_seen = T.copy()
            self._grid_stale = True

    @contextmanager
    def timed(self, block: str) -> Iterator[None]:
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.timings.append((self._t, block, 1e3 * (time.perf_counter() - t0)))

    # ------------------------------------------------------------------ estimation side
    def on_message(self, msg: object, T_world_body_true: np.ndarray | None = None) -> FrameOutput | None:
        """Dispatch one sensor message in arrival order: IMU, rangefinder or RGB-D frame (its output);
        other messages (ground truth, ...) are ignored. ``T_world_body_true`` as for ``on_frame``."""
        if isinstance(msg, ImuSample):
            self.on_imu(msg)
        elif isinstance(msg, RangeSample):
            self.on_range(msg)
        elif isinstance(msg, RgbdFrame):
            return self.on_frame(msg, T_world_body_true)
        return None

    def on_imu(self, imu: ImuSample) -> None:
        self._t = imu.t
        if self.estimator != "full":
            return
        if self.slam is not None:  # §4.1.1 the odometry's rotation prior, rates in the camera frame
            self.slam.odometry.add_gyro(imu.t, self._T_camera_body[:3, :3] @ imu.gyro_rad_s)
        if self.height is not None:
            with self.timed("height"):
                self.height.update_imu(imu)  # §4.2 vertical acceleration for the height filter
        with self.timed("fusion"):
            self.fusion.update_imu(imu)  # §4.3 eq. 11: rates and accelerations

    def on_range(self, sample: RangeSample) -> None:
        self._t = sample.t
        if self.estimator != "full" or self.height is None:
            return
        with self.timed("height"):
            h = self.height.update_range(sample)  # §4.2 Hough ground plane + height Kalman filter
        if h is not None:
            self.last_height = h
            if h.accepted and self.fusion.initialised:
                with self.timed("fusion"):
                    self.fusion.update_height_estimate(h)  # §4.3: the height estimate as an observation

    def on_frame(self, frame: RgbdFrame, T_world_body_true: np.ndarray | None = None) -> FrameOutput:
        """SLAM -> fusion + height (full) or map insertion at the true pose (groundtruth); reactive stop."""
        self._t = frame.t
        vision: PoseEstimate | None = None
        lost = False
        if self.slam is not None:
            if self.slam.stats.frames == 0:  # the known take-off pose; without one the world is the take-off pose
                T_start = np.eye(4) if T_world_body_true is None else T_world_body_true
                self.slam.start_at(T_start @ self.T_body_camera)
            with self.timed("slam"):
                step = self.slam.update(frame)  # §4.1 odometry, memory, loop closure, graph, map
            if step.node_id is not None:
                with self.timed("grid"):
                    node = self.slam.memory.node(step.node_id)
                    self.projected.insert_node(node.T_world_camera, node.cloud)
                if step.optimised is not None:
                    self._on_correction()
            if step.pose is None:
                lost = True  # a lost frame is never sent as a pose
            else:
                o = step.odometry
                # a loop-closure correction that moves the pose is a reset for the fusion (MAVLink semantics)
                vision = PoseEstimate(frame.t, step.pose @ self._T_camera_body, o.quality,
                                      o.reset_counter + self.fusion_resets)
                self.last_vision = vision
                with self.timed("fusion"):
                    self.fusion.update_pose(vision)  # §4.3 eq. 11: position + Euler angles (eqs. 6-8)
                if self.height is not None:  # its floor plane restarts only on odometry resets and large jumps
                    with self.timed("height"):
                        self.height.update_odometry(replace(vision, reset_counter=o.reset_counter + self.pose_jumps))
        elif T_world_body_true is not None:
            with self.timed("mapping"):
                self._insert_true(frame, T_world_body_true @ self.T_body_camera)
        with self.timed("stop"):
            stop = self.stop.update(frame, self._path_in_camera(frame.t, T_world_body_true, vision))  # §4.5
        self.lost = lost
        return FrameOutput(vision, lost, stop)

    def set_motion_path(self, path_world_m: np.ndarray | None) -> None:
        """The path the vehicle is about to fly, (K >= 2, 3) world ENU from its position on (None: not moving
        along a path); the reactive stop's corridor follows it (``planning.stop.corridor = "path"``)."""
        self.motion_path_m = None if path_world_m is None else np.asarray(path_world_m, dtype=np.float64)

    def _path_in_camera(self, t: float, T_world_body_true: np.ndarray | None,
                        vision: PoseEstimate | None) -> np.ndarray | None:
        """``motion_path_m`` in the camera frame of this frame's pose (the SLAM's, else the fused prediction,
        or the truth in groundtruth mode); None without a path or a pose."""
        path = self.motion_path_m
        if path is None or self.settings.planning.stop.corridor != "path":
            return None
        if self.estimator == "groundtruth":
            T_world_body = T_world_body_true
        elif vision is not None:
            T_world_body = vision.T_world_body
        elif self.fusion.initialised:
            T_world_body = self.fusion.pose_estimate(max(t, self.fusion.t)).T_world_body
        else:
            return None
        if T_world_body is None:
            return None
        T = T_world_body @ self.T_body_camera
        return (path - T[:3, 3]) @ T[:3, :3]  # R^T (p - t), row-wise

    def _insert_true(self, frame: RgbdFrame, T_world_camera: np.ndarray) -> None:
        c, m = self.settings.stack, self.settings.slam.mapping
        if self._last_insert is not None:
            t_last, T_last = self._last_insert
            D = invert_T(T_last) @ T_world_camera
            if (np.linalg.norm(D[:3, 3]) < c.node_distance_m and rotation_deg(D[:3, :3]) < 15.0
                    and frame.t - t_last < c.node_interval_s):
                return
        cloud = depth_cloud(frame.depth_m, frame.intrinsics, m.pixel_stride, m.max_range_m, m.min_range_m,
                            m.cloud_voxel_m)
        assert self._map is not None  # groundtruth mode keeps its own map
        self._map.insert_node(T_world_camera, cloud)
        self.projected.insert_node(T_world_camera, cloud)
        self._last_insert = (frame.t, T_world_camera.copy())

    def fused_state(self, t: float) -> FusedState | None:
        """The fused state carried forward to ``t`` (never back before the filter's last update), None before
        the filter starts: the pose the mission plans from with the full estimator."""
        if not self.fusion.initialised:
            return None
        return self.fusion.predict(max(t, self.fusion.t))

    def planning_pose(self, t: float, T_world_body_true: np.ndarray | None = None) -> PlanningPose:
        """The pose the mission plans from at ``t``: the fused state carried forward (full estimator), or the
        truth ``T_world_body_true`` (4, 4) in the groundtruth mode, where it is required."""
        if self.estimator == "groundtruth":
            if T_world_body_true is None:
                raise InputError("the groundtruth estimator plans from the true pose: the source has none")
            T = T_world_body_true
            return PlanningPose(T[:3, 3].copy(), yaw_of(T))
        fs = self.fused_state(t)
        if fs is None:
            return PlanningPose(None, 0.0)
        return PlanningPose(np.array(fs.position_m), float(fs.euler_rad[2]))

    def pose_for_autopilot(self, t: float) -> PoseEstimate | None:
        """The fused pose for the autopilot's external-navigation input: None before the first pose and
        while the SLAM's latest frame is lost (never a pose the odometry did not give; the autopilot coasts
        and, after its own vision timeout, lands - as ``skyscout fly`` does on hardware)."""
        if self.estimator != "full" or not self.fusion.initialised or self.lost:
            return None
        with self.timed("fusion"):
            return self.fusion.pose_estimate(max(t, self.fusion.t))

    # ------------------------------------------------------------------ planning side
    @property
    def map3d(self) -> OccupancyMap3D:
        """The 3-D map used for planning (new nodes at corrected poses; a full rebuild only at the end)."""
        if self.slam is not None:
            return self.slam.current_map(rebuild=False)
        assert self._map is not None  # groundtruth mode
        return self._map

    def update_map(self) -> OccupancyGrid2D | None:
        """The planner's snapshot: the 2-D grid (§4.4) and the obstacle index for reachability and VFF (§4.5).

        Obstacles are the occupied cells of the band, as columns at the flight altitude (2.5-D, §4.4)."""
        with self.timed("grid"):
            if self._grid_stale and self.slam is not None and self._t >= self._next_rebuild_t:
                self.projected.rebuild(self.slam.node_clouds())  # after a loop closure: corrected poses
                self._grid_stale = False
                self._next_rebuild_t = self._t + self.settings.stack.grid_rebuild_interval_s
            self.grid = self.projected.grid()
            if self.grid is None:
                return None
            xy = self.projected.occupied_xy()
            z = np.full((len(xy), 1), self.settings.mission.takeoff_altitude_m)
            index = ObstacleIndex(np.hstack([xy, z]))
        self.reachability.update(index)
        self.vff.set_obstacles(index)
        return self.grid

    def detect_frontiers(self, position_m: np.ndarray) -> FrontierResult | None:
        if self.grid is None:
            return None
        with self.timed("frontiers"):
            out = self.frontiers.update(self.grid, position_m[:2])  # §4.4 WFD
        if isinstance(out, NoFreeCell):  # no known free cell under the vehicle yet: look again later
            log.debug("no frontier detection: %s", out.reason)
            return None
        self.last_frontiers = out
        return out

    def is_reachable(self, goal_xy_m: np.ndarray, z_m: float) -> bool:
        with self.timed("reachability"):
            return self.reachability.is_reachable(np.array([goal_xy_m[0], goal_xy_m[1], z_m]))  # §4.5

    def route(self, start_xy_m: np.ndarray, goal_xy_m: np.ndarray) -> np.ndarray | None:
        """(K, 2) sub-goals from ``start_xy_m`` to ``goal_xy_m`` (world, m) through known free space on the
        planner's grid: clear of the reactive-stop corridor where there is room, the least clearance only
        where there is not (a door: docs/planning.md "Doorways"); None without a grid or a route."""
        if self.grid is None:
            return None
        r = self.settings.planning.route
        with self.timed("route"):
            return grid_route(self.grid, start_xy_m, goal_xy_m, r.min_clearance_m, erosion_m=r.grid_erosion_m,
                              preferred_clearance_m=r.clearance_m, narrow_cost=r.narrow_cost)

    def route_check(self, start_xy_m: np.ndarray) -> RouteCheck | None:
        """Which goals a route with the least clearance reaches from ``start_xy_m`` (one wavefront for many
        questions, the same open cells as ``route``'s narrowest class); None without a grid."""
        if self.grid is None:
            return None
        r = self.settings.planning.route
        with self.timed("route"):
            return RouteCheck(self.grid, start_xy_m, r.min_clearance_m, r.grid_erosion_m)

    def plan(self, position_m: np.ndarray, goal_m: np.ndarray) -> VffStep:
        with self.timed("vff"):
            self.last_vff = self.vff.step(position_m, goal_m)  # §4.5 eqs. 12-15
            return self.last_vff

    def finish(self) -> OccupancyMap3D:
        """The final map, maximum likelihood as map.bt stores it (re-assembled from the optimised poses in
        full mode)."""
        if self.slam is not None:
            self.slam.finish()
        else:
            assert self._map is not None  # groundtruth mode
            self._map.to_max_likelihood()
        return self.map3d

    def close(self) -> None:
        if self.slam is not None:
            self.slam.close()


def _is_a_mission_stack(stack: NavStack) -> MissionStack:
    """For mypy: NavStack implements what the mission asks of it (``mission.MissionStack``)."""
    return stack
