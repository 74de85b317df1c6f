import math

import numpy as np
import pytest

from skyscout import geometry as g


def random_rotations(n: int, seed: int = 0) -> np.ndarray:
    q = np.random.default_rng(seed).standard_normal((n, 4))
    return g.quat_wxyz_to_matrix(q)


def test_quaternion_matrix_roundtrip_and_orthonormality():
    R = random_rotations(200)
    assert np.allclose(R @ np.swapaxes(R, -1, -2), np.eye(3), atol=1e-12)
    assert np.allclose(np.linalg.det(R), 1.0)
    q = g.matrix_to_quat_wxyz(R)
    assert np.all(q[:, 0] >= 0)
    assert np.allclose(g.quat_wxyz_to_matrix(q), R, atol=1e-12)


def test_known_quaternion():
    # 90 deg about z: x -> y
    q = np.array([np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4)])
    assert np.allclose(g.quat_wxyz_to_matrix(q) @ [1, 0, 0], [0, 1, 0])


def test_euler_roundtrip_and_eqs_6_8_agree():
    rng = np.random.default_rng(1)
    rpy = np.column_stack([rng.uniform(-3, 3, 100), rng.uniform(-1.5, 1.5, 100), rng.uniform(-3, 3, 100)])
    R = g.euler_to_matrix(rpy[:, 0], rpy[:, 1], rpy[:, 2])
    assert np.allclose(g.matrix_to_euler(R), rpy, atol=1e-9)
    assert np.allclose(g.quat_wxyz_to_euler(g.matrix_to_quat_wxyz(R)), rpy, atol=1e-9)


def test_transforms_invert_and_compose():
    R = random_rotations(5, seed=3)
    t = np.random.default_rng(3).standard_normal((5, 3))
    T = g.make_T(R, t)
    assert np.allclose(T @ g.invert_T(T), np.eye(4), atol=1e-12)
    p = np.array([0.3, -1.0, 2.0])
    assert np.allclose(g.transform_points(T[0], p), R[0] @ p + t[0])


def test_wrap_angle():
    assert g.wrap_angle(3 * np.pi) == pytest.approx(-np.pi)
    assert np.allclose(g.wrap_angle(np.array([0.1, -7.0])), [0.1, -7.0 + 2 * np.pi])


def test_wrap_angle_including_pi_keeps_plus_pi_and_is_the_fusion_filters_former_wrap_bit_for_bit():
    assert g.wrap_angle(math.pi, include_pi=True) == math.pi and g.wrap_angle(math.pi) == -math.pi
    assert g.wrap_angle(-math.pi, include_pi=True) == math.pi
    assert g.wrap_angle(3 * math.pi, include_pi=True) == pytest.approx(math.pi)
    a = np.random.default_rng(5).uniform(-20.0, 20.0, 1000)
    former = math.pi - np.remainder(math.pi - a, 2.0 * math.pi)  # fusion.kalman's wrap before the merge
    assert np.array_equal(g.wrap_angle(a, include_pi=True), former)
    assert all(g.wrap_angle(float(x), include_pi=True) == math.pi - (math.pi - float(x)) % (2.0 * math.pi)
               for x in a[:50])
    assert np.all((former > -math.pi) & (former <= math.pi))


def test_camera_optical_frame_sits_at_the_rig_mount_looking_forward():
    from skyscout.rig import MountConfig, RigConfig, T_body_camera

    T = T_body_camera(RigConfig(camera=MountConfig(position_m=(0.10, 0.0, 0.05))))
    assert np.array_equal(T[:3, 3], [0.10, 0.0, 0.05]) and np.array_equal(T[:3, :3], g.R_BODY_OPTICAL)
    assert np.allclose(T @ [0.0, 0.0, 2.0, 1.0], [2.10, 0.0, 0.05, 1.0])  # 2 m along the optical axis


def test_yaw_of_a_pose_is_its_heading():
    for yaw in (0.0, 0.5, -2.0, math.pi - 1e-9):
        T = np.eye(4)
        T[:3, :3] = g.euler_to_matrix(0.2, -0.1, yaw)
        assert g.yaw_of(T) == pytest.approx(yaw, abs=1e-9)


def test_enu_ned_is_an_involution_with_known_values():
    v = np.array([1.0, 2.0, 3.0])
    assert np.allclose(g.enu_to_ned(v), [2.0, 1.0, -3.0])
    assert np.allclose(g.ned_to_enu(g.enu_to_ned(v)), v)


def test_optical_frame_axes():
    # optical z (forward) is body x, optical x (right) is body -y, optical y (down) is body -z
    assert np.allclose(g.R_BODY_OPTICAL @ [0, 0, 1], [1, 0, 0])
    assert np.allclose(g.R_BODY_OPTICAL @ [1, 0, 0], [0, -1, 0])
    assert np.allclose(g.R_BODY_OPTICAL @ [0, 1, 0], [0, 0, -1])


def test_cross3_matches_numpy():
    rng = np.random.default_rng(4)
    for a, b in rng.standard_normal((20, 2, 3)):
        assert np.allclose(g.cross3(a, b), np.cross(a, b))
