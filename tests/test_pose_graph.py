"""GTSAM pose graph of odometry and loop links with a robust kernel on loops (§4.1.4)."""

from __future__ import annotations

import numpy as np
import pytest

from skyscout.geometry import euler_to_matrix, invert_T, make_T
from skyscout.slam.config import MemoryConfig, PoseGraphConfig
from skyscout.slam.features import Features
from skyscout.slam.memory import Link, Memory, information_matrix
from skyscout.slam.pose_graph import PoseGraph

ODO_INFO = information_matrix(0.02, 0.05)
LOOP_INFO = information_matrix(0.01, 0.02)


def _square() -> list[np.ndarray]:
    """8 poses around a 4 x 4 m square (2 m apart, turning 90 deg at the corners) and a 9th back at the start."""
    out, T = [], make_T(euler_to_matrix(0.0, 0.0, 0.2), np.array([1.0, -0.5, 1.5]))
    step = make_T(np.eye(3), np.array([2.0, 0.0, 0.0]))
    turn = make_T(euler_to_matrix(0.0, 0.0, np.pi / 2), np.zeros(3))
    for i in range(9):
        out.append(T.copy())
        T = T @ step
        if i % 2 == 1:
            T = T @ turn
    return out


def _drifted(truth: list[np.ndarray], seed: int = 0) -> tuple[dict[int, np.ndarray], list[Link]]:
    """Odometry with a 3 deg/step yaw bias and 3 cm noise, integrated from the true first pose."""
    rng = np.random.default_rng(seed)
    poses, links = {0: truth[0].copy()}, []
    for i in range(1, len(truth)):
        rel = invert_T(truth[i - 1]) @ truth[i]
        err = make_T(euler_to_matrix(*rng.normal(0, 0.005, 2), np.radians(3.0)), rng.normal(0, 0.03, 3))
        meas = rel @ err
        links.append(Link("odometry", i - 1, i, meas, ODO_INFO))
        poses[i] = poses[i - 1] @ meas
    return poses, links


def _ate(poses: dict[int, np.ndarray], truth: list[np.ndarray]) -> float:
    d = np.array([poses[i][:3, 3] - truth[i][:3, 3] for i in range(len(truth))])
    return float(np.sqrt((d**2).sum(axis=1).mean()))


def test_loop_link_corrects_drift_and_outlier_is_contained() -> None:
    truth = _square()
    assert np.linalg.norm(truth[8][:3, 3] - truth[0][:3, 3]) < 1e-9
    poses, odo = _drifted(truth)
    loop = Link("loop", 0, 8, invert_T(truth[0]) @ truth[8], LOOP_INFO)
    ate_odo = _ate(poses, truth)
    res = PoseGraph().optimize(poses, odo + [loop])
    ate_opt = _ate(res.poses, truth)
    assert ate_odo > 0.5  # 24 deg of yaw drift over 16 m
    assert ate_opt < 0.15 and ate_opt < 0.25 * ate_odo, (ate_odo, ate_opt)
    assert res.error_final < 0.5 * res.error_initial and res.iterations >= 1 and res.time_s < 1.0
    assert np.allclose(res.poses[0], truth[0], atol=1e-3)  # the prior holds the first node
    # a wrong loop (2 and 6, opposite corners, claimed to be the same place) with the same confidence
    outlier = Link("loop", 2, 6, np.eye(4), LOOP_INFO)
    robust = PoseGraph(PoseGraphConfig(robust_kernel="cauchy")).optimize(poses, odo + [loop, outlier])
    plain = PoseGraph(PoseGraphConfig(robust_kernel="none")).optimize(poses, odo + [loop, outlier])
    ate_robust, ate_plain = _ate(robust.poses, truth), _ate(plain.poses, truth)
    assert ate_robust < 0.2 and ate_robust < 0.35 * ate_odo, (ate_robust, ate_odo)
    assert ate_plain > 2 * ate_robust, (ate_plain, ate_robust)  # without the kernel the outlier wrecks it
    huber = PoseGraph(PoseGraphConfig(robust_kernel="huber")).optimize(poses, odo + [loop, outlier])
    assert _ate(huber.poses, truth) < ate_plain


def test_anchors_fixed_and_free_components_get_a_prior() -> None:
    truth = _square()
    poses, odo = _drifted(truth, seed=1)
    # nodes 0-1 "in LTM": anchors at their true poses; node 2..8 optimised; a loop to anchor 0
    anchors = {0: truth[0], 1: truth[1]}
    free = {i: poses[i] for i in range(2, 9)}
    lone = {20: make_T(np.eye(3), np.array([5.0, 5.0, 5.0]))}  # no link at all: kept where it is
    res = PoseGraph().optimize({**free, **lone}, odo + [Link("loop", 0, 8, np.eye(4), LOOP_INFO)], anchors)
    assert set(res.poses) == set(free) | {20}
    assert np.allclose(res.poses[20], lone[20], atol=1e-6)
    assert _ate({**anchors, **res.poses}, truth) < 0.5 * _ate(poses, truth)


def test_optimize_memory_writes_back() -> None:
    truth = _square()
    poses, _ = _drifted(truth, seed=2)
    rng = np.random.default_rng(0)
    mem = Memory(MemoryConfig(stm_size=3))
    for i in range(9):
        f = Features(rng.uniform(0, 300, (30, 2)), rng.uniform(1, 3, (30, 3)), rng.integers(0, 256, (30, 32), np.uint8))
        mem.add(float(i), poses[i], f, information=ODO_INFO)
    mem.add_link(Link("loop", 1, 9, invert_T(truth[0]) @ truth[8], LOOP_INFO))  # memory ids start at 1
    before = _ate({i - 1: p for i, p in mem.poses().items()}, truth)
    res = PoseGraph().optimize_memory(mem)
    after = _ate({i - 1: p for i, p in mem.poses().items()}, truth)
    assert len(res.poses) == 9 and after < 0.25 * before
    assert mem.node(5).T_world_camera == pytest.approx(res.poses[5])
