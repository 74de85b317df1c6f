"""The visual SLAM pipeline after RTAB-Map (dissertation §4.1, Figures 10 and 13-16).

``SlamBackend.update(frame)`` per RGB-D frame: the F2M odometry (§4.1.1) gives a pose; every so often
(``NodeConfig``) that pose becomes a node of the map graph with its features and a compact depth cloud
(§4.1.2, short-term memory); the node is compared with working memory for a loop closure and verified
geometrically (§4.1.3); an accepted loop triggers the GTSAM pose-graph optimisation (§4.1.4), whose
correction is applied to every later odometry pose (``T_map_odom``) and to the global map (§4.1.5);
finally working memory is kept within its time budget (§4.1.2).

Frames: the odometry's own frame ``odom`` and the corrected ``map`` frame; both are world frames of
camera optical poses ``T_*_camera`` (4, 4). Before the first loop closure they coincide.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from skyscout.geometry import invert_T
from skyscout.messages import CameraIntrinsics, RgbdFrame
from skyscout.slam.config import SlamConfig
from skyscout.slam.loop_closure import LoopClosureDetector, LoopResult
from skyscout.slam.mapping import OccupancyGrid2D, OccupancyMap3D, depth_cloud, project_grid
from skyscout.slam.memory import Memory, information_matrix
from skyscout.slam.odometry import OdometryResult, RgbdOdometry
from skyscout.slam.pnp import rotation_deg
from skyscout.slam.pose_graph import PoseGraph, PoseGraphResult

log = logging.getLogger(__name__)

@dataclass(frozen=True)
class SlamStep:
    """One frame's outcome: ``pose`` T_map_camera (None when the odometry lost the frame), the node added
    (if any), the loop-closure result on that node, whether the graph was optimised, timings (ms)."""

    t: float
    odometry: OdometryResult
    pose: np.ndarray | None
    node_id: int | None = None
    loop: LoopResult | None = None
    optimised: PoseGraphResult | None = None
    transferred: tuple[int, ...] = ()
    update_ms: float = 0.0
    map_ms: float = 0.0


@dataclass
class SlamStats:
    """Counters over a run (loop closures found = verified hypotheses; accepted = links added)."""

    frames: int = 0
    nodes: int = 0
    hypotheses_verified: int = 0
    loops_accepted: int = 0  # loop links added (a confirmation adds the pending link too, rule V3)
    loops_rejected: int = 0
    loops_pending: int = 0  # loops left waiting for confirmation (rule V3)
    optimisations: int = 0
    optimisation_ms: list[float] = field(default_factory=list)
    map_update_ms: list[float] = field(default_factory=list)  # per node: cloud (+ OctoMap insertion if per_node)
    map_rebuild_ms: list[float] = field(default_factory=list)
    node_update_ms: list[float] = field(default_factory=list)  # whole update of frames that added a node
    memory_ms: list[float] = field(default_factory=list)  # per node: memory + loop closure + optimisation
    wm_size: list[int] = field(default_factory=list)  # working memory after each node
    rejections: dict[str, int] = field(default_factory=dict)


class SlamBackend:
    """Odometry -> nodes -> memory -> loop closure -> pose graph -> global map (§4.1)."""

    def __init__(self, config: SlamConfig | None = None, intrinsics: CameraIntrinsics | None = None,
                 memory_path: str | Path | None = None) -> None:
        self.config = c = config or SlamConfig()
        self.odometry = RgbdOdometry(c.odometry, intrinsics)
        self.memory = Memory(c.memory, memory_path, word_max_hamming=c.loop_closure.word_max_hamming)
        self.loops = LoopClosureDetector(self.memory, c.loop_closure, c.odometry)
        self.graph = PoseGraph(c.pose_graph)
        self.map = OccupancyMap3D(c.mapping)
        self.T_map_odom = np.eye(4)
        self.stats = SlamStats()
        self.node_odometry: dict[int, tuple[float, np.ndarray]] = {}  # node id -> (t, T_odom_camera) as tracked
        self._last_node: tuple[float, np.ndarray] | None = None  # (t, T_odom_camera) of the last node
        self._reset_since_node = False
        self._map_stale = False
        self._unmapped: list[int] = []  # nodes whose clouds are not in the OctoMap yet (map_assembly on_request)

    def start_at(self, T_world_camera: np.ndarray) -> None:
        """The first frame's pose (before any frame), e.g. the known take-off pose."""
        self.odometry.start_at(T_world_camera)

    # ------------------------------------------------------------------ the step
    def update(self, frame: RgbdFrame) -> SlamStep:
        t0 = time.perf_counter()
        self.stats.frames += 1
        odo = self.odometry.update(frame)  # §4.1.1 F2M odometry; a lost frame yields no pose
        if odo.pose is None:
            return SlamStep(frame.t, odo, None)
        self._reset_since_node |= odo.reset
        T_map = self.T_map_odom @ odo.pose  # the odometry in the corrected map frame
        if not self._node_due(frame.t, odo.pose):
            return SlamStep(frame.t, odo, T_map, update_ms=1e3 * (time.perf_counter() - t0))
        K = self.odometry.intrinsics or frame.intrinsics
        m = self.config.mapping
        t_map0 = time.perf_counter()
        cloud = depth_cloud(frame.depth_m, K, m.pixel_stride, m.max_range_m, m.min_range_m, m.cloud_voxel_m)
        map_ms = 1e3 * (time.perf_counter() - t_map0)
        t_mem0 = time.perf_counter()
        feats = self.odometry.last_features
        assert feats is not None  # the odometry has just run on this frame
        node = self.memory.add(frame.t, T_map, feats, cloud,  # §4.1.2 new node in STM
                               information=self._link_information())
        self.node_odometry[node.id] = (frame.t, odo.pose.copy())
        self._last_node, self._reset_since_node = (frame.t, odo.pose.copy()), False
        loop = self.loops.detect(node.id, K)  # §4.1.3 hypotheses over WM, PnP verification
        self._count(loop)
        optimised = None
        if loop.accepted:
            optimised = self.graph.optimize_memory(self.memory)  # §4.1.4 pose graph, poses written back
            self.stats.optimisations += 1
            self.stats.optimisation_ms.append(1e3 * optimised.time_s)
            self.T_map_odom = optimised.poses[node.id] @ invert_T(odo.pose)  # later odometry follows
            T_map = optimised.poses[node.id]
            self._map_stale = True
        memory_ms = 1e3 * (time.perf_counter() - t_mem0)  # the part whose cost grows with working memory
        t_map1 = time.perf_counter()
        self._unmapped.append(node.id)
        if self._map_stale and self.config.nodes.rebuild_map_on_loop:
            self.rebuild_map()  # §4.1.5 re-assembled from the corrected poses now (else: when next asked)
        elif self.config.nodes.map_assembly == "per_node":
            self._insert_unmapped()  # §4.1.5 ray-cast insertion now (else: when the map is next asked for)
        map_ms += 1e3 * (time.perf_counter() - t_map1)
        update_ms = 1e3 * (time.perf_counter() - t0)
        transferred = self.memory.end_update(memory_ms)  # §4.1.2 WM -> LTM when over the time budget
        s = self.stats
        s.nodes += 1
        s.map_update_ms.append(map_ms)
        s.node_update_ms.append(update_ms)
        s.memory_ms.append(memory_ms)
        s.wm_size.append(len(self.memory.wm_ids))
        return SlamStep(frame.t, odo, T_map, node.id, loop, optimised, tuple(transferred), update_ms, map_ms)

    # ------------------------------------------------------------------ helpers
    def _node_due(self, t: float, T_odom: np.ndarray) -> bool:
        if self._last_node is None or self._reset_since_node:
            return True
        c = self.config.nodes
        t_last, T_last = self._last_node
        D = invert_T(T_last) @ T_odom
        return (float(np.linalg.norm(D[:3, 3])) >= c.min_distance_m or rotation_deg(D[:3, :3]) >= c.min_rotation_deg
                or t - t_last >= c.max_interval_s)

    def _link_information(self) -> np.ndarray | None:
        if not self._reset_since_node:
            return None  # the memory's default odometry information
        c = self.config.nodes
        return information_matrix(c.reset_sigma_rot_rad, c.reset_sigma_trans_m)

    def _count(self, loop: LoopResult) -> None:
        s = self.stats
        for v in loop.verifications.values():
            s.hypotheses_verified += 1
            if not v.ok:
                s.loops_rejected += 1
                key = v.rejection.value if v.rejection is not None else "other"
                s.rejections[key] = s.rejections.get(key, 0) + 1
        s.loops_accepted += len(loop.links)
        s.loops_pending += int(loop.pending_id is not None)

    def node_clouds(self) -> Iterator[tuple[np.ndarray, np.ndarray]]:
        """(T_map_camera, (N, 3) camera cloud) of every node, including those in long-term memory."""
        mem = self.memory
        for nid, T in mem.poses().items():
            yield T, mem.peek(nid).cloud  # LTM nodes are read from SQLite without being retrieved

    def rebuild_map(self, max_likelihood: bool = False) -> None:
        """Re-assemble the OctoMap from every node's cloud at its current (optimised) pose (§4.1.5).

        ``max_likelihood``: the final map, assembled in one compiled pass and left maximum-likelihood
        (``OccupancyMap3D.rebuild_max_likelihood``)."""
        t0 = time.perf_counter()
        if max_likelihood:
            self.map.rebuild_max_likelihood(self.node_clouds())
        else:
            self.map.rebuild(self.node_clouds())
        self.stats.map_rebuild_ms.append(1e3 * (time.perf_counter() - t0))
        self._map_stale = False
        self._unmapped.clear()

    def _insert_unmapped(self) -> None:
        """Ray-cast the clouds of the nodes not yet in the map, in node order, at their current poses."""
        mem = self.memory
        nodes = (mem.peek(nid) for nid in self._unmapped if nid in mem)  # LTM nodes: read, not retrieved
        self.map.insert_nodes((node.T_world_camera, node.cloud) for node in nodes)
        self._unmapped.clear()

    def finish(self) -> None:
        """Bring the map up to date with the final poses (a rebuild only when poses changed since), as the
        maximum-likelihood, pruned tree that map.bt stores: the voxel states are those of the log-odds map."""
        if self._map_stale:
            self.rebuild_map(max_likelihood=True)
        else:
            self.current_map()
            self.map.to_max_likelihood()

    def current_map(self, rebuild: bool = True) -> OccupancyMap3D:
        """The OctoMap at the current (optimised) poses: re-assembled first if a loop closure moved them.

        ``rebuild=False`` only adds the nodes made since the last call (at their current poses) and leaves
        older ones where they were inserted: a cheap live view (e.g. for the Rerun log)."""
        if self._map_stale and rebuild:
            self.rebuild_map()
        elif self._unmapped:
            self._insert_unmapped()
        return self.map

    def grid(self) -> OccupancyGrid2D:
        """The 2-D three-valued grid over the flight-height band (§4.1.5 / §4.4), at the current poses."""
        return project_grid(self.current_map())

    def close(self) -> None:
        self.memory.close()
