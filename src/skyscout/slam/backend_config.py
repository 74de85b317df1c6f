"""Configuration of the SLAM back end: memory management (§4.1.2), loop closure (§4.1.3), pose graph (§4.1.4).

Names follow RTAB-Map's parameters where one exists (``Mem/STMSize``, ``Rtabmap/TimeThr``,
``Rtabmap/MemoryThr``, ``Mem/RehearsalSimilarity``, ``Rtabmap/MaxRetrieved``, ``Rtabmap/LoopThr``,
``Vis/MinInliers``, ``Optimizer/Iterations``) so values can be compared; see docs/slam_backend.md.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from skyscout.configbase import ConfigBlock as _Block


class MemoryConfig(_Block):
    """STM / WM / LTM memory management (§4.1.2)."""

    stm_size: int = Field(10, ge=1)  # Mem/STMSize: newest nodes, never searched for loop closure
    # Rtabmap/TimeThr (RTAB-Map's default is 700 ms for its whole update): here the time of the memory part
    # (node add + loop closure + optimisation, the cost that grows with WM), measured 39 ms at 82 WM nodes and
    # 193 ms at 363 without a bound (benchmarks/slam_memory.py), so 50 ms keeps WM near 100 nodes
    time_budget_ms: float = Field(50.0, gt=0.0)
    wm_max_nodes: int = Field(0, ge=0)  # Rtabmap/MemoryThr: WM node cap (0 = no cap; deterministic for tests)
    # nodes moved to LTM per over-budget update: at least this many, and one more than the update brought
    # into WM (promoted from STM + retrieved from LTM), so WM shrinks while over budget (a fixed 3 let WM grow
    # to 670 nodes in 21 minutes; a fixed 6 drained it to 1 on the loaded machine: benchmarks/slam_memory.py)
    transfer_count: int = Field(2, ge=1)
    min_wm_nodes: int = Field(30, ge=0)  # no time-based transfer below this (loop closure needs candidates)
    max_retrieved: int = Field(2, ge=0)  # Rtabmap/MaxRetrieved: LTM -> WM nodes per retrieval
    retrieval_depth: int = Field(1, ge=1)  # graph hops around a hypothesis searched for LTM neighbours
    rehearsal_similarity: float = Field(0.6, ge=0.0, le=1.0)  # Mem/RehearsalSimilarity: consecutive merge
    rare_df: int = Field(1, ge=1)  # a word is "rare" when at most this many indexed nodes contain it
    rare_weight: float = Field(1.0, ge=0.0)  # usefulness = weight + rare_weight * rare-word fraction
    # SQLite PRAGMA synchronous of the LTM file (RTAB-Map DbSqlite3/Synchronous = 0 = off). The rollback
    # journal stays on disk, so a crash of the process never corrupts the file; "off" only risks the last
    # commits on a power cut / OS crash. "full" costs one fsync (~8 ms here) per update.
    db_synchronous: Literal["off", "normal", "full"] = "off"


class LoopClosureConfig(_Block):
    """Visual vocabulary, loop hypotheses and their geometric verification (§4.1.3)."""

    # --- incremental vocabulary of ORB words
    word_max_hamming: int = Field(40, ge=0, le=256)  # nearest word farther than this -> new word
    # --- hypotheses (TF-IDF cosine similarity over WM nodes, STM excluded)
    loop_threshold: float = Field(0.08, gt=0.0, le=1.0)  # Rtabmap/LoopThr role (our cosine; docs/slam_backend.md)
    retrieval_threshold: float = Field(0.04, ge=0.0, le=1.0)  # best hypothesis above this -> retrieve neighbours
    max_verified: int = Field(3, ge=1)  # hypotheses verified per query, best first
    # --- geometric verification: descriptor matches -> the odometry's PnP RANSAC (pnp.estimate_pose)
    match_max_hamming: int = Field(64, ge=1, le=256)
    match_ratio: float = Field(0.8, gt=0.0, le=1.0)  # best < ratio * second best (Lowe / Vis/CorNNDR)
    # Vis/MinInliers (RTAB-Map: 20); 30: a 22-inlier loop near a wall moved a room mission 10 cm / 3.4 deg
    min_inliers: int = Field(30, ge=4)
    min_inlier_ratio: float = Field(0.2, ge=0.0, le=1.0)  # inliers / matches
    max_point_error_m: float = Field(0.05, gt=0.0)  # 3-D check: |T p_query - p_candidate| of an inlier ...
    point_error_ratio: float = Field(0.02, ge=0.0)  # ... below max_point_error_m + ratio * depth
    # guided pass (RTAB-Map Vis/CorGuessWinSize): when the first pass has >= guided_min_inliers consistent
    # inliers, the candidate's points are projected with that pose and re-matched within the window
    guided_window_px: float = Field(8.0, ge=0.0)  # 0 = no guided pass
    guided_min_inliers: int = Field(8, ge=4)
    # --- consistency with the map (the query node's current pose = odometry prior)
    check_prior: bool = True
    max_jump_m: float = Field(0.2, gt=0.0)  # allowed pose jump = max_jump_m + drift_ratio * path length
    # 1 % of the path and 2 deg + 0.02 deg/m: >= 3x the drift of the missions' gyro-aided odometry (room and
    # L-shape: <= 8 cm and <= 1 deg over 50-100 m) and of the images alone (<= 1.8 deg). 0.5 m + 3 % and
    # 15 deg + 2 deg/m let a look-alike 84 cm / 6.4 deg away through after 47 m without a loop (room seed 7,
    # docs/mission.md); 10 % had let a 1.4 m one through after ~10 m
    drift_ratio: float = Field(0.01, ge=0.0)
    max_jump_deg: float = Field(2.0, gt=0.0)  # allowed rotation jump = max_jump_deg + drift_deg_per_m * path
    drift_deg_per_m: float = Field(0.02, ge=0.0)
    # --- rule V3 (confirmation, after ORB-SLAM's consecutive-keyframe check): a loop that passed V1 and V2
    # waits until a loop of one of the next ``confirm_within_nodes`` nodes implies the same correction (the
    # two implied poses agree, after the odometry between the two queries, within confirm_max_m /
    # confirm_max_deg); then both links are added. 0 = accept at once. L-shape seed 1 (docs/mission.md): 3 of
    # 58 accepted loops were the right place with a poor PnP pose (1.4-1.6 deg / 4 cm off), each alone,
    # while the true ones came in runs of consecutive nodes agreeing to <= 0.3 deg
    confirm_within_nodes: int = Field(3, ge=0)
    confirm_max_m: float = Field(0.03, gt=0.0)
    confirm_max_deg: float = Field(0.5, gt=0.0)
    # --- loop-link information (GTSAM tangent order: rotation rad, then translation m)
    sigma_rot_rad: float = Field(0.01, gt=0.0)
    sigma_trans_m: float = Field(0.02, gt=0.0)


class PoseGraphConfig(_Block):
    """GTSAM pose graph (§4.1.4)."""

    prior_sigma_rot_rad: float = Field(1e-4, gt=0.0)  # Pose3 prior on the first (lowest id) node
    prior_sigma_trans_m: float = Field(1e-4, gt=0.0)
    anchor_sigma_rot_rad: float = Field(1e-6, gt=0.0)  # LTM nodes linked to WM nodes: held (almost) fixed
    anchor_sigma_trans_m: float = Field(1e-6, gt=0.0)
    robust_kernel: Literal["cauchy", "huber", "none"] = "cauchy"  # on loop links only
    kernel_width: float = Field(5.0, gt=0.0)  # whitened residual (sigmas); 1-3 ignores true loops after drift
    max_iterations: int = Field(100, ge=1)  # Optimizer/Iterations
    relative_error_tol: float = Field(1e-6, gt=0.0)
