"""Configuration of visual SLAM: the RGB-D Frame-to-Map odometry (§4.1.1, Figure 13), the nodes, memory
management (§4.1.2), loop closure (§4.1.3), the pose graph (§4.1.4) and the maps.

Names follow RTAB-Map's parameters where one exists (``OdomF2M/MaxSize``, ``Odom/KeyFrameThr``,
``Vis/MinInliers``, ``Vis/PnPReprojError``, ``GFTT/MinDistance``, ``Mem/STMSize``, ``Rtabmap/TimeThr``,
``Rtabmap/MemoryThr``, ``Mem/RehearsalSimilarity``, ``Rtabmap/MaxRetrieved``, ``Rtabmap/LoopThr``,
``Optimizer/Iterations``) so values can be compared; see docs/slam_backend.md.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from skyscout.configbase import ConfigBlock as _Block


class OdometryConfig(_Block):
    """F2M odometry: features, matching window, PnP, key frames, feature map, loss."""

    # --- features: GFTT corners on valid depth, ORB descriptors (RTAB-Map Vis/FeatureType GFTT/ORB)
    max_features: int = Field(600, ge=20, le=5000)  # Vis/MaxFeatures (RTAB-Map default 1000)
    gftt_quality: float = Field(0.005, gt=0.0, lt=1.0)  # GFTT/QualityLevel
    gftt_min_distance_px: float = Field(7.0, ge=1.0)  # GFTT/MinDistance
    gftt_block_size: int = Field(3, ge=3, le=31)
    min_depth_m: float = Field(0.3, ge=0.0)
    # Vis/MaxDepth (0 = inf in RTAB-Map). 6 m: far features pin the rotation, but the simulated D435's depth
    # sigma (z^2 law) reaches 13 cm there and 24 cm at 8 m. 60 s room survey at 15 Hz, seeds 0 / 1: ATE
    # 2.4 / 2.5 cm at 4 m, 1.3 / 1.8 at 6 m, 2.5 / 5.3 at 8 m; at 4 m an L-shape mission lost track in a turn.
    # Redkitchen's Kinect depth ends near 4 m: its ATE is the same (docs/mission.md)
    max_depth_m: float = Field(6.0, gt=0.0)
    subpixel: bool = True  # cv2.cornerSubPix on the GFTT corners
    depth_edge_ratio: float = Field(0.03, gt=0.0)  # reject corners where the 3x3 depth range > ratio * depth ...
    depth_edge_quadratic: float = Field(0.0, ge=0.0)  # ... + quadratic * depth^2 (stereo noise grows as z^2)

    # --- matching against the projected feature map (Vis/CorGuessWinSize)
    window_px: float = Field(20.0, gt=0.0)  # radius around the constant-velocity prediction
    wide_window_px: float = Field(80.0, gt=0.0)  # retry radius when the narrow window finds too few
    max_hamming: int = Field(64, ge=1, le=256)
    ratio_test: float = Field(0.9, gt=0.0, le=1.0)  # best < ratio * second best (within the window)

    # --- PnP RANSAC + refinement
    pnp_reproj_error_px: float = Field(2.0, gt=0.0)  # Vis/PnPReprojError
    pnp_iterations: int = Field(100, ge=1)  # Vis/PnPIterations
    pnp_confidence: float = Field(0.999, gt=0.0, lt=1.0)
    pnp_solver: Literal["iterative", "ap3p", "epnp", "sqpnp"] = "ap3p"  # minimal solver inside RANSAC
    refine_lm: bool = True
    refine_depth_weight: float = Field(1.0, ge=0.0)  # 0: PnP only; >0: Gauss-Newton adding the frame's depth

    # --- local bundle adjustment (OdomF2M/BundleAdjustment) over the key frames of the feature map
    bundle_adjustment: bool = False  # implemented; measured no ATE gain on redkitchen (docs/odometry.md)
    ba_keyframes: int = Field(5, ge=2, le=50)
    ba_max_nfev: int = Field(10, ge=1, le=200)
    ba_huber_px: float = Field(2.0, gt=0.0)  # Huber threshold of the BA and of the RGB-D pose refinement
    ba_depth_weight: float = Field(1.0, ge=0.0)  # weight of the depth residual (in units of its sigma)
    # the depth noise model that scales the depth residuals of the refinement and the BA: "kinect" =
    # 1.2 mm + 1.9 mm (z - 0.4)^2 (Nguyen et al. 2012, the 7-Scenes / TUM sensors); "stereo" = an active
    # stereo camera like the D435, z^2 * stereo_subpixel / (f_y * stereo_baseline_m), 2.3x the Kinect's at 4 m
    depth_noise: Literal["kinect", "stereo"] = "kinect"
    stereo_baseline_m: float = Field(0.050, gt=0.0)
    stereo_subpixel: float = Field(0.08, gt=0.0)

    # --- gyro aiding, used only when body rates are given (``RgbdOdometry.add_gyro``; the mission and the
    # replay forward the IMU): the rotation integrated from the gyro since the last frame predicts the pose and
    # enters the RGB-D refinement as a rotation prior of ``gyro_prior_sigma_deg`` (in the units where a 1 px
    # reprojection error has sigma 1; ~0.006 deg is what 300 inliers give at f = 600 px), so a fast turn
    # with few or distant features cannot rotate the pose and the map points made from it; on long time
    # scales the images still decide (complementary filter). A slow integrator (``gyro_bias_gain`` per
    # frame) estimates the gyro bias from the difference between what the images alone say and the gyro.
    gyro_aiding: bool = True
    gyro_prior_sigma_deg: float = Field(0.0025, gt=0.0)
    # 0.0002: at 0.002 the estimate wandered 1-1.7 mrad/s on the images' noise (a simulated gyro with no bias),
    # a 0.1 deg/s yaw drift; L-shape seeds 1 / 3: y RMSE 9.5 / 6.6 -> 2.9 / 1.8 cm (docs/mission.md)
    gyro_bias_gain: float = Field(0.0002, ge=0.0, le=1.0)
    gyro_max_gap_s: float = Field(0.05, gt=0.0)  # rates older or sparser than this: no gyro for the frame

    # --- quality / loss (Vis/MinInliers); a lost frame yields no pose
    min_inliers: int = Field(20, ge=4)
    min_inlier_ratio: float = Field(0.15, ge=0.0, le=1.0)
    max_translation_m: float = Field(0.3, gt=0.0)  # per-frame jump from the prediction that is refused
    max_rotation_deg: float = Field(20.0, gt=0.0)
    # after a lost frame the feature map is kept and up to this many frames in a row are tracked against it
    # at the prediction (gyro rotation, constant-velocity translation over the elapsed time) before a new
    # map is started at that prediction (RTAB-Map's Odom/ResetCountdown; 0: re-initialise at the next
    # frame). A recovery against the kept map is no reset: the pose does not jump and the map stays whole.
    # 8 (0.53 s at the mission's 15 Hz): with 0.3 s blackouts (5 frames) 4 reset every time (docs/mission.md)
    reset_after_lost_frames: int = Field(8, ge=0)

    # --- key frames and the feature map
    keyframe_min_inliers: int = Field(150, ge=4)  # new key frame when inliers fall below ...
    keyframe_ratio: float = Field(0.3, ge=0.0, le=1.0)  # ... or inliers / features below (Odom/KeyFrameThr)
    map_max_points: int = Field(3000, ge=100)  # OdomF2M/MaxSize
    average_points: bool = False  # matched points: running mean over key frames (RTAB-Map keeps the first)
    map_keyframes: int = Field(10, ge=1)  # points not seen in the last N key frames are dropped
    # the same two when the gyro aids the odometry (rates given): its tight prior leaves the images little say
    # in the yaw, which they can only hold against the gyro's bias with points that live longer than the
    # mission's turns (a key frame every few frames at 45 deg/s). L-shape seed 0: 92.2 -> 99.2 % strict, yaw
    # RMSE 0.88 -> 0.40 deg; on images alone (redkitchen) 6000 points made the ATE 4.44 -> 5.20 cm, so the
    # image-only sizes stay (docs/odometry.md, step 6)
    map_keyframes_gyro: int = Field(30, ge=1)
    map_max_points_gyro: int = Field(6000, ge=100)


class MapConfig(_Block):
    """Global map assembling (§4.1.5). Probabilities default to OctoMap's own defaults."""

    resolution_m: float = Field(0.05, gt=0.0, le=1.0)  # OctoMap leaf size (RTAB-Map Grid/CellSize 0.05)
    cloud_voxel_m: float = Field(0.05, ge=0.0)  # node cloud voxel downsample (0 = off)
    pixel_stride: int = Field(4, ge=1, le=64)  # depth pixels taken every n rows/cols (Grid/DepthDecimation)
    min_range_m: float = Field(0.3, ge=0.0)  # depth below is invalid (sensor minimum)
    max_range_m: float = Field(4.0, gt=0.0)  # points farther (Euclidean) are dropped; rays are cut here
    # the planner's 2-D grid (slam.grid2d, what the frontiers come from) takes only points this close to
    # the camera: a place counts as explored once the vehicle has been near enough to map its surfaces
    # densely, not when a 4 m ray has grazed it
    grid_range_m: float = Field(3.0, gt=0.0)
    # ... and decides each cell per node (docs/planning.md "Doorways"): an obstacle where its end points in
    # the band are >= grid_hit_fraction x the rays crossing it within the height span of those points (0: any
    # end point), free otherwise, with up to grid_misses_per_node misses: a 1.0 m door maps 19 cells wide
    # (any end point: 18), a table top seen at grazing angles stays an obstacle (tested)
    grid_hit_fraction: float = Field(0.5, ge=0.0)
    grid_misses_per_node: int = Field(1, ge=1)
    prob_hit: float = Field(0.7, gt=0.5, lt=1.0)  # OctoMap default
    prob_miss: float = Field(0.4, gt=0.0, lt=0.5)  # OctoMap default
    clamping_min: float = Field(0.1192, gt=0.0, lt=0.5)  # OctoMap default
    clamping_max: float = Field(0.971, gt=0.5, lt=1.0)  # OctoMap default
    occupancy_threshold: float = Field(0.5, gt=0.0, lt=1.0)  # OctoMap default
    # 2-D projection band (§4.4, 2.5-D assumption): obstacles between these heights block the vehicle;
    # the floor (z = 0) stays out of the band.
    z_min_m: float = Field(0.25)
    z_max_m: float = Field(2.0)
    # the final map's compiled assembly (slam.assembly) holds a dense box of 8 bytes per voxel; a bigger
    # map (over 25 M voxels, 200 MB: e.g. 25 x 25 x 2 m at 5 cm) is inserted through OctoMap instead
    assembly_max_voxels: int = Field(25_000_000, ge=0)

    @model_validator(mode="after")
    def _ordered(self) -> MapConfig:
        if not self.z_max_m > self.z_min_m:
            raise ValueError(f"z_max_m ({self.z_max_m}) must be > z_min_m ({self.z_min_m})")
        if not self.max_range_m > self.min_range_m:
            raise ValueError(f"max_range_m ({self.max_range_m}) must be > min_range_m ({self.min_range_m})")
        if not self.clamping_min < self.occupancy_threshold < self.clamping_max:
            raise ValueError("need clamping_min < occupancy_threshold < clamping_max")
        return self


class NodeConfig(_Block):
    """When the odometry's pose becomes a node of the map graph (RTAB-Map's detection rate, Rtabmap/DetectionRate)."""

    min_distance_m: float = Field(0.3, ge=0.0)  # a new node after this much motion ...
    min_rotation_deg: float = Field(15.0, ge=0.0)  # ... or this much rotation ...
    max_interval_s: float = Field(2.0, gt=0.0)  # ... or this long without one
    # an odometry link across an odometry reset carries almost no information (the motion model bridged it)
    reset_sigma_trans_m: float = Field(1.0, gt=0.0)
    reset_sigma_rot_rad: float = Field(0.5, gt=0.0)
    # re-assemble the OctoMap right after each optimisation (seconds on long runs); False: when next asked for
    rebuild_map_on_loop: bool = False
    # "on_request": a node's cloud is ray-cast into the OctoMap when the map is next asked for (current_map,
    # grid, finish), in node order at the node's pose then - the same tree as "per_node", which inserts each
    # node as it is made (~60 ms per node on the room). The mission plans on its own 2-D grid and re-assembles
    # the OctoMap after its loop closures anyway, so per-node insertion was thrown away (docs/mission.md).
    map_assembly: Literal["per_node", "on_request"] = "on_request"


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


class SlamConfig(_Block):
    """Visual SLAM (§4.1): F2M odometry, nodes, memory, loop closure, pose graph, global map."""

    odometry: OdometryConfig = OdometryConfig()
    nodes: NodeConfig = NodeConfig()
    memory: MemoryConfig = MemoryConfig()
    loop_closure: LoopClosureConfig = LoopClosureConfig()
    pose_graph: PoseGraphConfig = PoseGraphConfig()
    mapping: MapConfig = MapConfig()
