"""Pose-graph optimisation of the working memory in GTSAM (dissertation §4.1.4).

Variables: ``T_world_camera`` of the STM + WM nodes (gtsam.Pose3, key = node id). Factors:

- ``BetweenFactorPose3`` per odometry link (Gaussian, the link's 6x6 information);
- ``BetweenFactorPose3`` per loop link, with a robust kernel (``gtsam.noiseModel.Robust``, Cauchy by default,
  Huber optional) so an accepted wrong loop cannot drag the graph;
- gauge: LTM nodes at the other end of a link (``anchors``) enter as variables held by a very tight prior
  (they are not optimised: LTM is out of the optimisation, §4.1.2); each connected component with no
  anchor gets a ``PriorFactorPose3`` on its first (lowest id) node at its current pose;
- links whose ends are neither optimised nor anchors are left out.

Levenberg-Marquardt; the result holds the corrected poses of the optimised nodes (anchors excluded), the
optimisation time (s, wall clock of ``optimize``) and the graph error before/after.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import gtsam
import numpy as np

from skyscout.errors import SkyscoutError
from skyscout.slam.config import PoseGraphConfig
from skyscout.slam.memory import Link, Memory

log = logging.getLogger(__name__)


class PoseGraphError(SkyscoutError):
    """The pose graph could not be optimised (GTSAM failure, e.g. an indeterminate system)."""


@dataclass(frozen=True)
class PoseGraphResult:
    """``poses`` {node id: T_world_camera (4, 4)} of the optimised nodes; ``time_s`` optimisation time;
    ``iterations`` LM iterations; ``error_initial`` / ``error_final`` GTSAM graph error (0.5 * sum of
    squared whitened residuals, robust-weighted)."""

    poses: dict[int, np.ndarray]
    time_s: float
    iterations: int
    error_initial: float
    error_final: float


def _components(ids: Iterable[int], links: Iterable[Link]) -> dict[int, int]:
    parent = {i: i for i in ids}

    def find(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    for lk in links:
        a, b = find(lk.from_id), find(lk.to_id)
        if a != b:
            parent[max(a, b)] = min(a, b)
    return {i: find(i) for i in parent}


class PoseGraph:
    """``optimize(poses, links, anchors)`` -> ``PoseGraphResult`` (§4.1.4)."""

    def __init__(self, config: PoseGraphConfig | None = None) -> None:
        self.config = config or PoseGraphConfig()

    def _loop_noise(self, information: np.ndarray) -> gtsam.noiseModel.Base:
        c = self.config
        base = gtsam.noiseModel.Gaussian.Information(information)
        if c.robust_kernel == "none":
            return base
        est = (gtsam.noiseModel.mEstimator.Cauchy.Create(c.kernel_width) if c.robust_kernel == "cauchy"
               else gtsam.noiseModel.mEstimator.Huber.Create(c.kernel_width))
        return gtsam.noiseModel.Robust.Create(est, base)

    def optimize(self, poses: Mapping[int, np.ndarray], links: Iterable[Link],
                 anchors: Mapping[int, np.ndarray] | None = None) -> PoseGraphResult:
        """Optimise ``poses`` {id: T_world_camera (4, 4)} under ``links``; ``anchors`` {id: T} held fixed."""
        c = self.config
        t0 = time.perf_counter()
        anchors = {k: v for k, v in (anchors or {}).items() if k not in poses}
        known = set(poses) | set(anchors)
        used = [lk for lk in links if lk.from_id in known and lk.to_id in known and lk.from_id != lk.to_id
                and (lk.from_id in poses or lk.to_id in poses)]
        graph = gtsam.NonlinearFactorGraph()
        initial = gtsam.Values()
        for k, T in {**poses, **anchors}.items():
            initial.insert(k, gtsam.Pose3(np.asarray(T, dtype=np.float64)))
        for lk in used:
            noise = (self._loop_noise(lk.information) if lk.kind == "loop"
                     else gtsam.noiseModel.Gaussian.Information(lk.information))
            graph.add(gtsam.BetweenFactorPose3(lk.from_id, lk.to_id, gtsam.Pose3(lk.T_from_to), noise))
        anchor_noise = gtsam.noiseModel.Diagonal.Sigmas(np.array([c.anchor_sigma_rot_rad] * 3
                                                                 + [c.anchor_sigma_trans_m] * 3))
        prior_noise = gtsam.noiseModel.Diagonal.Sigmas(np.array([c.prior_sigma_rot_rad] * 3
                                                                + [c.prior_sigma_trans_m] * 3))
        for k, T in anchors.items():
            graph.add(gtsam.PriorFactorPose3(k, gtsam.Pose3(np.asarray(T, float)), anchor_noise))
        comp = _components(known, used)
        anchored = {comp[k] for k in anchors}
        first: dict[int, int] = {}
        for k in sorted(poses):
            r = comp[k]
            if r not in anchored and r not in first:
                first[r] = k
        for k in first.values():  # §4.1.4: Pose3 prior on the first node of each free component
            graph.add(gtsam.PriorFactorPose3(k, gtsam.Pose3(np.asarray(poses[k], float)), prior_noise))
        params = gtsam.LevenbergMarquardtParams()
        params.setMaxIterations(c.max_iterations)
        params.setRelativeErrorTol(c.relative_error_tol)
        try:
            err0 = graph.error(initial)
            opt = gtsam.LevenbergMarquardtOptimizer(graph, initial, params)
            result = opt.optimize()
        except RuntimeError as exc:
            raise PoseGraphError(f"pose graph optimisation failed: {exc}") from exc
        out = {k: result.atPose3(k).matrix() for k in poses}
        dt = time.perf_counter() - t0
        log.debug("pose graph: %d poses, %d links, %d anchors, error %.3g -> %.3g in %d it, %.1f ms", len(poses),
                  len(used), len(anchors), err0, graph.error(result), opt.iterations(), 1e3 * dt)
        return PoseGraphResult(out, dt, int(opt.iterations()), float(err0), float(graph.error(result)))

    def optimize_memory(self, memory: Memory, write_back: bool = True) -> PoseGraphResult:
        """Optimise the memory's STM + WM graph (LTM anchors fixed); optionally write the poses back."""
        poses, links, anchors = memory.graph()
        res = self.optimize(poses, links, anchors)
        if write_back:
            memory.set_poses(res.poses)
        return res
