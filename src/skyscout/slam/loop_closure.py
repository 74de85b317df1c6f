"""Loop-closure detection and geometric verification after RTAB-Map (dissertation §4.1.3).

For a new node (already added to the ``Memory``, so it is in STM):

1. hypotheses: TF-IDF cosine similarity of its visual words against every WM node (STM, which holds the
   newest nodes and the query itself, is never searched), best first;
2. retrieval (§4.1.2): LTM neighbours of the best hypothesis (score >= ``retrieval_threshold``) come back
   into WM, so the place can be recognised in the next frames;
3. verification of the hypotheses >= ``loop_threshold`` (at most ``max_verified``, best first): the query's
   ORB descriptors are matched to the candidate's (nearest + ratio test, one-to-one) and the SAME PnP RANSAC
   as the odometry (``pnp.estimate_pose``) estimates the query camera in the candidate camera frame from the
   candidate's 3-D points; then
   - rule V1 (inliers): at least ``min_inliers`` PnP inliers whose 3-D points also agree after the transform
     (|T p_query - p_candidate| < ``max_point_error_m`` + ``point_error_ratio`` * depth), and that count
     / matches >= ``min_inlier_ratio``;
   - rule V2 (map consistency, ``check_prior``): the pose the loop implies for the query,
     T_world_candidate @ T_candidate_query, may differ from the query's current (odometry) pose by at most
     ``max_jump_m`` + ``drift_ratio`` * L in translation and ``max_jump_deg`` + ``drift_deg_per_m`` * L in
     rotation, L = the odometry path the query's pose has drifted over: the path between the two nodes, or
     the path since the last accepted loop closure when that is shorter (the map was corrected there, so a
     long flight does not widen the bound to metres and let a far look-alike through).
   Repeating textures (perceptual aliasing) pass step 1 but fail V1 (the matched points are not related by
   one rigid transform) or V2 (a rigid but far-away look-alike).
   - rule V3 (confirmation, ``confirm_within_nodes`` > 0; after ORB-SLAM's requirement of consecutive
     consistent keyframes): the first loop that passes V1 and V2 waits ("pending"); it is accepted only when a
     loop of one of the next ``confirm_within_nodes`` query nodes implies the same correction: its implied
     query pose agrees with the pending one's carried over by the odometry between the two queries, within
     ``confirm_max_m`` / ``confirm_max_deg``. A right place with a poor PnP pose (few or clustered inliers)
     passes V1 and V2 but is rarely repeated by the next node; true revisits come in runs.
4. the accepted hypothesis becomes a loop link candidate -> query with ``T_from_to`` = T_candidate_query
   (with V3, the confirmed pending link is added too), and the candidate's weight grows (revisit).
"""

from __future__ import annotations

import enum
import logging
import time
from dataclasses import dataclass, field

import cv2
import numpy as np

from skyscout.geometry import invert_T
from skyscout.messages import CameraIntrinsics
from skyscout.slam.config import LoopClosureConfig, OdometryConfig
from skyscout.slam.features import Features, hamming
from skyscout.slam.memory import Link, Memory, information_matrix
from skyscout.slam.pnp import estimate_pose, rotation_deg

log = logging.getLogger(__name__)


class Rejection(str, enum.Enum):
    """Why a loop hypothesis was rejected; the values are the keys of ``SlamStats.rejections``."""

    TOO_FEW_MATCHES = "too few matches"
    PNP_FAILED = "PnP failed"
    TOO_FEW_INLIERS = "too few consistent inliers"
    POSE_JUMP = "pose jump (map prior)"  # rule V2
    UNCONFIRMED = "unconfirmed (disagrees with the pending loop)"  # rule V3


@dataclass(frozen=True)
class Verification:
    """Geometric verification of a query against a candidate: ``T_candidate_query`` (4, 4) or None,
    ``matches`` descriptor matches, ``inliers`` PnP + 3-D consistent inliers; ``rejection`` None when
    accepted, with ``reason`` its details for the log."""

    T_candidate_query: np.ndarray | None
    matches: int
    inliers: int
    reason: str = ""
    rejection: Rejection | None = None

    @property
    def ok(self) -> bool:
        return self.T_candidate_query is not None and self.rejection is None

    def rejected(self, rejection: Rejection, reason: str) -> Verification:
        """This verification, rejected for ``rejection`` (the pose dropped)."""
        return Verification(None, self.matches, self.inliers, reason, rejection)


@dataclass(frozen=True)
class LoopResult:
    """One ``detect`` call: the hypotheses [(id, score)] best first, the accepted loop (``candidate_id``,
    ``link``) or None, the earlier pending loop it ``confirmed`` (rule V3) or None, ``pending_id`` the
    candidate of a loop left waiting for confirmation, every verification tried {id: Verification}, nodes
    retrieved from LTM, timings (s)."""

    query_id: int
    hypotheses: list[tuple[int, float]]
    candidate_id: int | None = None
    link: Link | None = None
    verifications: dict[int, Verification] = field(default_factory=dict)
    retrieved: list[int] = field(default_factory=list)
    time_query_s: float = 0.0
    time_verify_s: float = 0.0
    confirmed: Link | None = None
    pending_id: int | None = None

    @property
    def accepted(self) -> bool:
        return self.link is not None

    @property
    def links(self) -> tuple[Link, ...]:
        """The loop links this call added to the memory (0, 1, or 2 with a confirmed pending loop)."""
        return tuple(lk for lk in (self.confirmed, self.link) if lk is not None)


@dataclass(frozen=True)
class PendingLoop:
    """A loop that passed V1 and V2 and waits for rule V3: its link and the query pose it implies
    (``T_world_query`` = T_world_candidate @ T_candidate_query)."""

    link: Link
    T_world_query: np.ndarray


def match_descriptors(query: np.ndarray, train: np.ndarray, max_hamming: int, ratio: float
                      ) -> tuple[np.ndarray, np.ndarray]:
    """Nearest-neighbour matches of (N, 32) uint8 ``query`` rows to ``train`` rows with a ratio test and one
    match per train row (lowest distance wins). Returns (query indices, train indices), both (K,) int64."""
    if query.shape[0] == 0 or train.shape[0] < 2:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    knn = cv2.BFMatcher(cv2.NORM_HAMMING).knnMatch(np.ascontiguousarray(query), np.ascontiguousarray(train), k=2)
    q = np.array([m[0].queryIdx for m in knn if len(m) == 2], np.int64)
    t = np.array([m[0].trainIdx for m in knn if len(m) == 2], np.int64)
    d1 = np.array([m[0].distance for m in knn if len(m) == 2])
    d2 = np.array([m[1].distance for m in knn if len(m) == 2])
    keep = (d1 <= max_hamming) & (d1 < ratio * d2)
    q, t, d1 = q[keep], t[keep], d1[keep]
    order = np.lexsort((d1, t))
    q, t = q[order], t[order]
    first = np.concatenate([[True], t[1:] != t[:-1]]) if t.size else np.zeros(0, bool)
    return q[first], t[first]


def _consistent(query: Features, candidate: Features, qi: np.ndarray, ti: np.ndarray, T: np.ndarray,
                config: LoopClosureConfig) -> np.ndarray:
    """Mask over the pairs (qi, ti): the query point mapped by T_candidate_query lands on the candidate's."""
    p_q = query.xyz_c[qi] @ T[:3, :3].T + T[:3, 3]
    p_c = candidate.xyz_c[ti]
    return np.linalg.norm(p_q - p_c, axis=1) < config.max_point_error_m + config.point_error_ratio * p_c[:, 2]


def guided_matches(query: Features, candidate: Features, T_candidate_query: np.ndarray, K: CameraIntrinsics,
                   window_px: float, max_hamming: int) -> tuple[np.ndarray, np.ndarray]:
    """Candidate points projected into the query image with ``T_candidate_query``; each query feature takes
    the lowest-Hamming candidate within ``window_px`` (one-to-one). Returns (query idx, candidate idx)."""
    T_qc = invert_T(T_candidate_query)
    P = candidate.xyz_c @ T_qc[:3, :3].T + T_qc[:3, 3]
    front = P[:, 2] > 1e-3
    uv = np.column_stack([K.fx * P[:, 0] / np.where(front, P[:, 2], 1.0) + K.cx,
                          K.fy * P[:, 1] / np.where(front, P[:, 2], 1.0) + K.cy])
    d2 = ((query.uv[:, None, :] - uv[None, :, :]) ** 2).sum(axis=2)  # (N, M)
    near = (d2 <= window_px**2) & front[None, :]
    qi, ti = np.nonzero(near)
    if qi.size == 0:
        return qi, ti
    ham = hamming(query.desc[qi], candidate.desc[ti])
    ok = ham <= max_hamming
    qi, ti, ham = qi[ok], ti[ok], ham[ok]
    for by_query in (True, False):  # best per query feature, then best per candidate point
        key = qi if by_query else ti
        order = np.lexsort((ham, key))
        qi, ti, ham = qi[order], ti[order], ham[order]
        key = qi if by_query else ti
        first = np.concatenate([[True], key[1:] != key[:-1]])
        qi, ti, ham = qi[first], ti[first], ham[first]
    return qi.astype(np.int64), ti.astype(np.int64)


def verify(query: Features, candidate: Features, K: CameraIntrinsics, config: LoopClosureConfig,
           odometry_config: OdometryConfig) -> Verification:
    """Rule V1: PnP RANSAC (the odometry's ``estimate_pose``) of the query camera against the candidate's
    camera-frame points (``candidate.xyz_c``), matched by descriptor; then the 3-D agreement of the inliers;
    then (if the first pass is promising) a guided pass re-matching within ``guided_window_px`` of the
    candidate's points projected with the first pose, and PnP again seeded with it.

    ``K``: intrinsics of the query image (its ``uv``). Returns T_candidate_query (query camera -> candidate
    camera) when at least ``min_inliers`` consistent inliers remain (and >= ``min_inlier_ratio`` of the
    matches of the pass that produced them).
    """
    c = config
    qi, ti = match_descriptors(query.desc, candidate.desc, c.match_max_hamming, c.match_ratio)
    n = int(qi.size)
    if n < min(c.min_inliers, c.guided_min_inliers):
        return Verification(None, n, 0, f"{n} matches < {min(c.min_inliers, c.guided_min_inliers)}",
                            Rejection.TOO_FEW_MATCHES)
    est = estimate_pose(candidate.xyz_c[ti], query.uv[qi], query.xyz_c[qi, 2], K, odometry_config, None)
    if est.T_world_camera is None:
        return Verification(None, n, 0, "PnP failed", Rejection.PNP_FAILED)
    T, inl = est.T_world_camera, est.inliers
    good = int(np.count_nonzero(_consistent(query, candidate, qi[inl], ti[inl], T, c)))
    if c.guided_window_px > 0 and good >= c.guided_min_inliers:
        gq, gt = guided_matches(query, candidate, T, K, c.guided_window_px, c.match_max_hamming)
        if gq.size > n:
            est2 = estimate_pose(candidate.xyz_c[gt], query.uv[gq], query.xyz_c[gq, 2], K, odometry_config, T)
            if est2.T_world_camera is not None:
                good2 = int(np.count_nonzero(_consistent(query, candidate, gq[est2.inliers], gt[est2.inliers],
                                                         est2.T_world_camera, c)))
                if good2 > good:
                    T, inl, good, n = est2.T_world_camera, est2.inliers, good2, int(gq.size)
    if good < c.min_inliers or good < c.min_inlier_ratio * n:
        return Verification(None, n, good, f"{good} consistent inliers of {n} matches (PnP {inl.size})",
                            Rejection.TOO_FEW_INLIERS)
    return Verification(T, n, good)


class LoopClosureDetector:
    """``detect(node_id, K)`` on a node already in ``memory`` (§4.1.3); adds the loop link to the memory."""

    def __init__(self, memory: Memory, config: LoopClosureConfig | None = None,
                 odometry_config: OdometryConfig | None = None) -> None:
        self.memory = memory
        self.config = config or LoopClosureConfig()
        self.odometry_config = odometry_config or OdometryConfig()
        c = self.config
        self.information = information_matrix(c.sigma_rot_rad, c.sigma_trans_m)
        self._last_loop_path_m: float | None = None  # query path length at the last accepted loop
        self.pending: PendingLoop | None = None  # rule V3: the loop waiting for confirmation
        self.unconfirmed = 0  # pending loops that expired without a confirming loop

    def hypotheses(self, node_id: int) -> list[tuple[int, float]]:
        """[(WM node id, similarity)] best first (ties: newest first); STM never searched."""
        node = self.memory.node(node_id)
        scores = self.memory.vocabulary.similarity(node.word_ids, only=self.memory.wm_ids, exclude=(node_id,))
        return sorted(scores.items(), key=lambda kv: (-kv[1], -kv[0]))

    def check_prior(self, query_id: int, candidate_id: int, T_candidate_query: np.ndarray) -> str:
        """Rule V2: '' if the loop's implied query pose is within the drift bound of its current pose."""
        c = self.config
        q, k = self.memory.node(query_id), self.memory.node(candidate_id)
        implied = k.T_world_camera @ T_candidate_query
        jump = invert_T(q.T_world_camera) @ implied
        path = abs(q.path_m - k.path_m)
        if self._last_loop_path_m is not None:  # drift since the last correction, not since take-off
            path = min(path, max(q.path_m - self._last_loop_path_m, 0.0))
        dt, dr = float(np.linalg.norm(jump[:3, 3])), rotation_deg(jump[:3, :3])
        bound_t, bound_r = c.max_jump_m + c.drift_ratio * path, c.max_jump_deg + c.drift_deg_per_m * path
        if dt > bound_t or dr > bound_r:
            return f"pose jump {dt:.2f} m / {dr:.1f} deg > {bound_t:.2f} m / {bound_r:.1f} deg"
        return ""

    def disagreement(self, pending: PendingLoop, query_id: int, T_world_query: np.ndarray) -> str:
        """Rule V3: '' if a new loop's implied query pose agrees with the pending loop's, carried over by the
        odometry (current poses) from the pending query to this one; else the reason."""
        c = self.config
        T_a = self.memory.peek(pending.link.to_id).T_world_camera
        T_b = self.memory.node(query_id).T_world_camera
        predicted = pending.T_world_query @ invert_T(T_a) @ T_b
        E = invert_T(predicted) @ T_world_query
        dt, dr = float(np.linalg.norm(E[:3, 3])), rotation_deg(E[:3, :3])
        if dt > c.confirm_max_m or dr > c.confirm_max_deg:
            return (f"disagrees with the pending loop {pending.link.from_id}->{pending.link.to_id} by "
                    f"{dt:.3f} m / {dr:.2f} deg > {c.confirm_max_m:.3f} m / {c.confirm_max_deg:.2f} deg")
        return ""

    def _live_pending(self, node_id: int) -> PendingLoop | None:
        """The pending loop if its query is within ``confirm_within_nodes`` of ``node_id`` (else it expires)."""
        p = self.pending
        if p is not None and (node_id - p.link.to_id > self.config.confirm_within_nodes
                              or p.link.from_id not in self.memory or p.link.to_id not in self.memory):
            self.pending, p = None, None
            self.unconfirmed += 1
        return p

    def detect(self, node_id: int, K: CameraIntrinsics) -> LoopResult:
        """Hypotheses, retrieval around the best, verification (V1-V3); accepted loop links go to memory."""
        c = self.config
        t0 = time.perf_counter()
        hyps = self.hypotheses(node_id)
        t_query = time.perf_counter() - t0
        retrieved: list[int] = []
        if hyps and hyps[0][1] >= c.retrieval_threshold:
            retrieved = self.memory.retrieve_neighbours(hyps[0][0])
        query = self.memory.node(node_id)
        verifications: dict[int, Verification] = {}
        confirm = c.confirm_within_nodes > 0
        pending = self._live_pending(node_id) if confirm else None
        waiting: PendingLoop | None = None  # the first verified loop, should none be confirmed
        t1 = time.perf_counter()

        def result(**kw: object) -> LoopResult:
            return LoopResult(node_id, hyps, verifications=verifications, retrieved=retrieved, time_query_s=t_query,
                              time_verify_s=time.perf_counter() - t1, **kw)  # type: ignore[arg-type]

        for cand_id, score in hyps[: c.max_verified]:
            if score < c.loop_threshold:
                break
            v = verify(query.features, self.memory.node(cand_id).features, K, c, self.odometry_config)
            if v.ok and c.check_prior:  # rule V2
                assert v.T_candidate_query is not None  # ok says so
                reason = self.check_prior(node_id, cand_id, v.T_candidate_query)
                if reason:
                    v = v.rejected(Rejection.POSE_JUMP, reason)
            link = None if not v.ok or v.T_candidate_query is None else Link(  # ok implies a pose
                "loop", cand_id, node_id, v.T_candidate_query, self.information)
            if link is not None and confirm:  # rule V3
                T_wq = self.memory.node(cand_id).T_world_camera @ v.T_candidate_query
                if pending is None:
                    verifications[cand_id] = v
                    self.pending = PendingLoop(link, T_wq)
                    log.debug("loop %d->%d (score %.3f) pending confirmation", cand_id, node_id, score)
                    return result(pending_id=cand_id)
                reason = self.disagreement(pending, node_id, T_wq)
                if reason:
                    waiting = waiting or PendingLoop(link, T_wq)
                    v, link = v.rejected(Rejection.UNCONFIRMED, reason), None
            verifications[cand_id] = v
            if link is None:
                log.debug("loop %d->%d (score %.3f) rejected: %s", cand_id, node_id, score, v.reason)
                continue
            for lk in (() if pending is None else (pending.link,)) + (link,):
                self.memory.add_link(lk)
                if not self.memory.in_ltm(lk.from_id):
                    self.memory.mark_revisited(lk.from_id)
            self.pending = None
            self._last_loop_path_m = query.path_m
            retrieved += [i for i in self.memory.retrieve_neighbours(cand_id) if i not in retrieved]
            log.info("loop closure %d -> %d: score %.3f, %d inliers of %d%s", cand_id, node_id, score, v.inliers,
                     v.matches, "" if pending is None else
                     f" (confirms {pending.link.from_id} -> {pending.link.to_id})")
            return result(candidate_id=cand_id, link=link, confirmed=None if pending is None else pending.link)
        if waiting is not None:  # the newest unconfirmed loop waits in turn; the older one is dropped
            self.pending = waiting
            self.unconfirmed += 1
            return result(pending_id=waiting.link.from_id)
        return result()
