"""Loop-closure hypotheses and geometric verification against known geometry (§4.1.3)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from skyscout.geometry import euler_to_matrix, invert_T, make_T
from skyscout.messages import CameraIntrinsics
from skyscout.slam.config import LoopClosureConfig, MemoryConfig, OdometryConfig
from skyscout.slam.features import Features
from skyscout.slam.loop_closure import LoopClosureDetector, Rejection, verify
from skyscout.slam.memory import Memory
from skyscout.slam.pnp import rotation_deg

K = CameraIntrinsics(320, 240, 277.0, 277.0, 160.0, 120.0)
T_WA = make_T(euler_to_matrix(0.02, -0.05, 0.3), np.array([1.0, 2.0, 1.2]))
T_AB = make_T(euler_to_matrix(0.05, 0.15, -0.08), np.array([0.25, -0.05, 0.15]))  # B seen from A
T_WB = T_WA @ T_AB
# the rules V1 / V2 on one loop at a time: without the confirmation of rule V3 (tested on its own below)
IMMEDIATE = {"confirm_within_nodes": 0}


def _project(T_world_camera: np.ndarray, P_w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    Pc = (P_w - T_world_camera[:3, 3]) @ T_world_camera[:3, :3]
    uv = np.column_stack([K.fx * Pc[:, 0] / Pc[:, 2] + K.cx, K.fy * Pc[:, 1] / Pc[:, 2] + K.cy])
    return uv, Pc


def _flip(rng: np.random.Generator, d: np.ndarray, bits: int) -> np.ndarray:
    b = np.unpackbits(d, axis=1)
    idx = np.argsort(rng.random(b.shape), axis=1)[:, :bits]
    np.put_along_axis(b, idx, 1 - np.take_along_axis(b, idx, axis=1), axis=1)
    return np.packbits(b, axis=1)


@pytest.fixture(scope="module")
def scene() -> tuple[Features, Features]:
    """300 points seen by camera A and camera B (exact pixels and depths; B's ORB re-observed: 8 bits flip)."""
    rng = np.random.default_rng(0)
    Pa = np.column_stack([rng.uniform(-1.5, 1.5, 600), rng.uniform(-1.0, 1.0, 600), rng.uniform(2.0, 5.0, 600)])
    P_w = Pa @ T_WA[:3, :3].T + T_WA[:3, 3]
    uva, Pca = _project(T_WA, P_w)
    uvb, Pcb = _project(T_WB, P_w)
    inside = np.all((uva > 16) & (uva < [304, 224]) & (uvb > 16) & (uvb < [304, 224]), axis=1) & (Pcb[:, 2] > 0.3)
    idx = np.flatnonzero(inside)[:300]
    assert idx.size == 300
    desc = rng.integers(0, 256, (300, 32), dtype=np.uint8)
    fa = Features(uva[idx], Pca[idx], desc)
    fb = Features(uvb[idx], Pcb[idx], _flip(rng, desc, 8))
    return fa, fb


def _filler(rng: np.random.Generator) -> Features:
    n = 200
    return Features(rng.uniform(20, 300, (n, 2)), np.column_stack([rng.uniform(-1, 1, (n, 2)), rng.uniform(1, 4, n)]),
                    rng.integers(0, 256, (n, 32), dtype=np.uint8))


def _memory_with(fa: Features, query: Features, T_query: np.ndarray) -> tuple[Memory, LoopClosureDetector, int]:
    """Node 1 = A; two unrelated nodes; the query last (STM = the two newest)."""
    rng = np.random.default_rng(1)
    mem = Memory(MemoryConfig(stm_size=2))
    mem.add(0.0, T_WA, fa)
    for i, s in enumerate((0.3, 0.6)):
        T = T_WA.copy()
        T[:3, 3] = (1 - s) * T_WA[:3, 3] + s * T_query[:3, 3]
        mem.add(1.0 + i, T, _filler(rng))
    q = mem.add(3.0, T_query, query)
    return mem, LoopClosureDetector(mem, LoopClosureConfig(**IMMEDIATE), OdometryConfig()), q.id


def test_true_loop_recovers_the_relative_pose(scene: tuple[Features, Features]) -> None:
    fa, fb = scene
    drift = make_T(euler_to_matrix(0.0, 0.0, 0.03), np.array([0.06, -0.04, 0.02]))  # odometry error
    mem, lc, qid = _memory_with(fa, fb, T_WB @ drift)
    assert mem.stm_ids == [3, 4] and mem.wm_ids == [1, 2]
    res = lc.detect(qid, K)
    assert res.hypotheses[0][0] == 1 and res.hypotheses[0][1] > 0.5
    assert res.accepted and res.candidate_id == 1
    T = res.link.T_from_to
    E = invert_T(T_AB) @ T
    assert np.linalg.norm(E[:3, 3]) < 1e-3 and rotation_deg(E[:3, :3]) < 0.1
    assert res.verifications[1].inliers >= 250
    assert mem.links("loop")[0].from_id == 1 and mem.links("loop")[0].to_id == qid
    assert mem.node(1).weight == 1  # revisited


def test_shuffled_geometry_is_rejected(scene: tuple[Features, Features]) -> None:
    """Perceptual aliasing: the same texture (descriptors) on a different 3-D layout."""
    fa, fb = scene
    perm = np.random.default_rng(2).permutation(len(fb))
    wrong = Features(fb.uv[perm], fb.xyz_c[perm], fb.desc)  # each descriptor now sits on another point
    mem, lc, qid = _memory_with(fa, wrong, T_WB)
    res = lc.detect(qid, K)
    assert res.hypotheses[0][0] == 1 and res.hypotheses[0][1] > 0.5  # words say "same place" ...
    assert not res.accepted and not mem.links("loop")  # ... geometry says no
    v = res.verifications[1]
    assert v.T_candidate_query is None and v.inliers < LoopClosureConfig().min_inliers


def test_same_image_different_depth_is_rejected(scene: tuple[Features, Features]) -> None:
    """The same picture (pixels and descriptors) of a flat poster 3 m away: PnP on the pixels alone finds
    the true pose, the 3-D check of rule V1 rejects it."""
    fa, fb = scene
    z = np.full(len(fb), 3.0)
    flat = np.column_stack([(fb.uv[:, 0] - K.cx) / K.fx * z, (fb.uv[:, 1] - K.cy) / K.fy * z, z])
    cfg = OdometryConfig(refine_depth_weight=0.0)  # pixels only, so PnP itself cannot see the difference
    v = verify(Features(fb.uv, flat, fb.desc), fa, K, LoopClosureConfig(), cfg)
    assert not v.ok and v.rejection is Rejection.TOO_FEW_INLIERS and "consistent inliers" in v.reason
    ok = verify(fb, fa, K, LoopClosureConfig(), cfg)
    assert ok.ok and np.linalg.norm(ok.T_candidate_query[:3, 3] - T_AB[:3, 3]) < 1e-3


def test_pose_jump_against_odometry_prior_is_rejected(scene: tuple[Features, Features]) -> None:
    """Rule V2: geometry verified, but the odometry puts the query 3 m away after ~3 m of travel."""
    fa, fb = scene
    far = T_WB.copy()
    far[:3, 3] += [3.0, 0.0, 0.0]
    mem, lc, qid = _memory_with(fa, fb, far)
    res = lc.detect(qid, K)
    assert not res.accepted and res.verifications[1].rejection is Rejection.POSE_JUMP
    lc_off = LoopClosureDetector(mem, LoopClosureConfig(check_prior=False, **IMMEDIATE), OdometryConfig())
    assert lc_off.detect(qid, K).accepted


def test_jump_bound_counts_drift_since_the_last_loop_not_since_take_off(scene: tuple[Features, Features]) -> None:
    """After 40 m of flight a true loop is accepted; 2 m later the same place is seen with the query 0.4 m
    off. The path since take-off (~42 m) would allow 0.62 m; the drift since the last loop (~2 m) allows
    0.22 m (0.2 m + 1 % of the path)."""
    fa, fb = scene
    rng = np.random.default_rng(4)
    mem = Memory(MemoryConfig(stm_size=2))
    mem.add(0.0, T_WA, fa)
    for i in range(8):  # back and forth: 8 x 5 m of odometry path
        T = T_WA.copy()
        T[:3, 3] += [5.0 if i % 2 == 0 else 0.0, 0.0, 0.0]
        mem.add(1.0 + i, T, _filler(rng))
    lc = LoopClosureDetector(mem, LoopClosureConfig(**IMMEDIATE), OdometryConfig())
    q1 = mem.add(10.0, T_WB, fb)
    assert lc.detect(q1.id, K).accepted  # a true loop: the map is corrected here
    for i in range(2):
        mem.add(11.0 + i, T_WB @ make_T(np.eye(3), np.array([0.5 * (i + 1), 0.0, 0.0])), _filler(rng))
    off = T_WB.copy()
    off[:3, 3] += [0.4, 0.0, 0.0]
    q2 = mem.add(13.0, off, fb)
    assert q2.path_m - mem.node(1).path_m > 40.0
    res = lc.detect(q2.id, K)
    assert not res.accepted and res.verifications[1].rejection is Rejection.POSE_JUMP
    fresh = LoopClosureDetector(mem, LoopClosureConfig(**IMMEDIATE), OdometryConfig())  # no loop yet: whole path counts
    assert fresh.detect(q2.id, K).accepted


def _revisits(fa: Features, fb: Features, query_poses: list[np.ndarray | None],
              config: LoopClosureConfig | None = None) -> tuple[Memory, LoopClosureDetector, list]:
    """Node 1 = A, two fillers, then one node per entry: B's view at that (odometry) pose, or a filler for
    None; ``detect`` on each. Returns the memory, the detector (default config: rule V3 on) and the results."""
    rng = np.random.default_rng(5)
    mem = Memory(MemoryConfig(stm_size=2))
    mem.add(0.0, T_WA, fa)
    for i in range(2):
        mem.add(1.0 + i, T_WA @ make_T(np.eye(3), np.array([0.3 * (i + 1), 0.0, 0.0])), _filler(rng))
    lc = LoopClosureDetector(mem, config or LoopClosureConfig(), OdometryConfig())
    results = []
    for i, T in enumerate(query_poses):
        n = mem.add(3.0 + i, T_WB if T is None else T, _filler(rng) if T is None else fb)
        results.append(lc.detect(n.id, K))
    return mem, lc, results


def test_a_loop_is_accepted_once_the_next_node_confirms_it(scene: tuple[Features, Features]) -> None:
    """Rule V3: the first verified loop waits; the next node (hovering: the same view, the same odometry
    pose) implies the same correction, and both links are added, each true to the known geometry."""
    fa, fb = scene
    drift = make_T(euler_to_matrix(0.0, 0.0, 0.01), np.array([0.05, -0.03, 0.0]))
    mem, lc, (r1, r2) = _revisits(fa, fb, [T_WB @ drift, T_WB @ drift])
    assert not r1.accepted and r1.pending_id == 1 and r1.verifications[1].ok and not r1.links
    assert r2.accepted and r2.confirmed is not None and r2.confirmed.to_id == r1.query_id
    assert [(lk.from_id, lk.to_id) for lk in r2.links] == [(1, r1.query_id), (1, r2.query_id)]
    assert len(mem.links("loop")) == 2 and lc.pending is None and lc.unconfirmed == 0
    for lk in r2.links:
        E = invert_T(T_AB) @ lk.T_from_to
        assert np.linalg.norm(E[:3, 3]) < 1e-3 and rotation_deg(E[:3, :3]) < 0.1
    assert mem.node(1).weight == 2  # revisited twice


def test_a_loop_the_next_node_contradicts_is_not_accepted(scene: tuple[Features, Features]) -> None:
    """Rule V3: the odometry says the second node turned 1.5 deg, yet its image is the first one's, so the
    two loops imply corrections 1.5 deg apart (> confirm_max_deg): neither is accepted; the newer one waits."""
    fa, fb = scene
    turned = T_WB @ make_T(euler_to_matrix(0.0, math.radians(1.5), 0.0), np.zeros(3))
    mem, lc, (r1, r2) = _revisits(fa, fb, [T_WB, turned])
    assert r1.pending_id == 1 and not r2.accepted and not mem.links("loop")
    assert r2.verifications[1].rejection is Rejection.UNCONFIRMED and "pending loop" in r2.verifications[1].reason
    assert r2.pending_id == 1 and lc.pending is not None and lc.pending.link.to_id == r2.query_id
    assert lc.unconfirmed == 1


def test_a_pending_loop_expires_after_the_window(scene: tuple[Features, Features]) -> None:
    """Rule V3: no loop in the next ``confirm_within_nodes`` (3) nodes: the pending loop expires, and a later
    revisit waits afresh instead of confirming it; with a window of 4 the same revisit confirms it."""
    fa, fb = scene
    poses = [T_WB, None, None, None, T_WB]
    mem, lc, res = _revisits(fa, fb, poses)
    assert res[0].pending_id == 1 and not any(r.accepted for r in res) and not mem.links("loop")
    assert lc.unconfirmed == 1 and lc.pending.link.to_id == res[4].query_id
    assert res[4].pending_id in (1, res[0].query_id)  # A, or the first query (now in WM: the same view)
    mem4, lc4, res4 = _revisits(fa, fb, poses, LoopClosureConfig(confirm_within_nodes=4))
    assert res4[4].accepted and len(mem4.links("loop")) == 2 and lc4.unconfirmed == 0


def test_retrieval_of_ltm_neighbours(scene: tuple[Features, Features]) -> None:
    """A candidate in WM whose graph neighbours were moved to LTM: they come back into WM."""
    fa, fb = scene
    rng = np.random.default_rng(3)
    mem = Memory(MemoryConfig(stm_size=2, wm_max_nodes=3, max_retrieved=2))
    mem.add(0.0, T_WA @ make_T(np.eye(3), np.array([-0.1, 0, 0])), _filler(rng))  # 1
    mem.add(1.0, T_WA, fa)  # 2
    for i in range(6):  # 3..8
        mem.add(2.0 + i, T_WA, _filler(rng))
        mem.end_update()
    mem.retrieve([2])  # the candidate is back in WM, its neighbours 1 and 3 are in LTM
    mem.end_update()
    assert 2 in mem.wm_ids and {1, 3} <= set(mem.ltm_ids)
    q = mem.add(9.0, T_WB, fb)
    res = LoopClosureDetector(mem, LoopClosureConfig(**IMMEDIATE), OdometryConfig()).detect(q.id, K)
    assert res.accepted and res.candidate_id == 2
    assert sorted(res.retrieved) == [1, 3] and {1, 3} <= set(mem.wm_ids)


def test_rendered_room_loop_and_look_alikes() -> None:
    """Simulator frames of the room (repeating wall textures): a revisit 11 cm / 3.4 deg away is verified to
    the truth; views of other walls (same textures) are not accepted."""
    import math

    import mujoco

    from skyscout.config import Settings
    from skyscout.errors import SimulationError
    from skyscout.sim.scene import load_scene
    from skyscout.sim.world import Simulator
    from skyscout.slam.features import FeatureExtractor

    try:
        sim = Simulator(load_scene("room"), Settings().sim, seed=0, render=True)
    except SimulationError as exc:  # no OpenGL here
        pytest.skip(str(exc))
    cam = sim.model.camera("rgbd").id
    extractor = FeatureExtractor(OdometryConfig())

    def shot(x: float, y: float, yaw: float, z: float = 1.2) -> tuple[Features, np.ndarray]:
        d = sim.data
        d.qpos[:3] = [x, y, z]
        d.qpos[3:7] = [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]
        d.qvel[:] = 0.0
        mujoco.mj_forward(sim.model, d)
        feats = extractor.extract(sim.camera.sample(d, 0.0))
        # MuJoCo camera: x right, y up, z backward -> optical: x right, y down, z forward
        return feats, make_T(d.cam_xmat[cam].reshape(3, 3) @ np.diag([1.0, -1.0, -1.0]), d.cam_xpos[cam].copy())

    try:
        views = {"A": shot(4.0, 3.75, 0.0), "C": shot(8.0, 3.75, math.pi), "D": shot(6.0, 2.0, math.pi / 2),
                 "E": shot(6.0, 5.5, -math.pi / 2), "B": shot(4.1, 3.8, 0.06, 1.22)}
        Kr = sim.camera.intrinsics
    finally:
        sim.close()
    mem = Memory(MemoryConfig(stm_size=1))
    ids = {name: mem.add(float(i), T, f, link_previous=False).id for i, (name, (f, T)) in enumerate(views.items())}
    lc = LoopClosureDetector(mem, LoopClosureConfig(check_prior=False, **IMMEDIATE), OdometryConfig())
    res = lc.detect(ids["B"], Kr)
    assert res.accepted and res.candidate_id == ids["A"], res
    E = invert_T(invert_T(views["A"][1]) @ views["B"][1]) @ res.link.T_from_to
    assert np.linalg.norm(E[:3, 3]) < 0.01 and rotation_deg(E[:3, :3]) < 0.5
    cfg = LoopClosureConfig()
    for a, b in [("C", "D"), ("C", "E"), ("D", "E"), ("B", "C"), ("B", "D"), ("B", "E")]:
        v = verify(views[a][0], views[b][0], Kr, cfg, OdometryConfig())
        assert not v.ok, (a, b, v)
