"""Trajectory error metrics (pure numpy): ATE, RPE, per-axis RMSE, tracked ratio.

Definitions follow Sturm et al. 2012 (TUM RGB-D benchmark) and the dissertation "UAV Navigation in
GNSS-denied Environments" §5 (Table 4: per-axis RMSE of x, y, z, roll, pitch, yaw). Poses are
``T_world_camera`` (N, 4, 4); trajectories are TUM files ``t tx ty tz qx qy qz qw``.
"""

from __future__ import annotations

import logging
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from skyscout.errors import InputError
from skyscout.geometry import (
    invert_T,
    make_T,
    matrix_to_euler,
    matrix_to_quat_wxyz,
    quat_wxyz_to_matrix,
    wrap_angle,
)

log = logging.getLogger(__name__)


def read_tum(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Read a TUM trajectory -> times (N,) and poses (N, 4, 4). Comments/malformed rows skipped (logged)."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"trajectory file not found: {path}")
    rows = []
    bad = 0
    for line in path.read_text().splitlines():
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.replace(",", " ").split()
        try:
            vals = [float(p) for p in parts[:8]]
        except ValueError:
            bad += 1
            continue
        if len(vals) != 8 or not np.all(np.isfinite(vals)) or np.linalg.norm(vals[4:8]) < 1e-9:
            bad += 1
            continue
        rows.append(vals)
    if bad:
        log.warning("%s: %d malformed rows skipped", path, bad)
    if not rows:
        return np.zeros(0), np.zeros((0, 4, 4))
    a = np.array(rows)
    qx, qy, qz, qw = a[:, 4], a[:, 5], a[:, 6], a[:, 7]
    R = quat_wxyz_to_matrix(np.stack([qw, qx, qy, qz], axis=1))
    return a[:, 0], make_T(R, a[:, 1:4])


def tum_lines(t: np.ndarray, T: np.ndarray) -> str:
    """TUM text for times (N,) and poses (N, 4, 4)."""
    q = matrix_to_quat_wxyz(np.asarray(T)[:, :3, :3]) if len(t) else np.zeros((0, 4))
    out = []
    for ti, Ti, (w, x, y, z) in zip(t, T, q, strict=False):
        p = Ti[:3, 3]
        out.append(f"{ti:.6f} {p[0]:.9f} {p[1]:.9f} {p[2]:.9f} {x:.9f} {y:.9f} {z:.9f} {w:.9f}\n")
    return "".join(out)


def write_tum(path: str | Path, t: np.ndarray, T: np.ndarray) -> None:
    """Write a TUM trajectory (through a temporary file and a rename)."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(tum_lines(t, T))
    tmp.replace(path)


def associate(
    t_a: np.ndarray, t_b: np.ndarray, max_dt_s: float
) -> tuple[np.ndarray, np.ndarray]:
    """One-to-one nearest-timestamp association of stamps (any order) ``t_a`` (N,) to ``t_b`` (M,).

    Greedy in order of increasing |dt| (as TUM's associate.py). Returns index arrays (K,), (K,) sorted by
    ``t_a`` index, with |t_a[i] - t_b[j]| <= max_dt_s.
    """
    t_a = np.asarray(t_a, dtype=np.float64)
    t_b = np.asarray(t_b, dtype=np.float64)
    if t_a.size == 0 or t_b.size == 0:
        return np.zeros(0, int), np.zeros(0, int)
    order_b = np.argsort(t_b, kind="stable")
    sb = t_b[order_b]
    pos = np.searchsorted(sb, t_a)
    # candidate pairs: the neighbours either side of each a (the nearest b is always among them)
    cand_i, cand_j = [], []
    for off in (-1, 0, 1):
        j = np.clip(pos + off, 0, sb.size - 1)
        cand_i.append(np.arange(t_a.size))
        cand_j.append(j)
    ci = np.concatenate(cand_i)
    cj = np.concatenate(cand_j)
    dt = np.abs(t_a[ci] - sb[cj])
    keep = dt <= max_dt_s
    ci, cj, dt = ci[keep], cj[keep], dt[keep]
    order = np.argsort(dt, kind="stable")
    used_a = np.zeros(t_a.size, bool)
    used_b = np.zeros(t_b.size, bool)
    ia, ib = [], []
    for k in order:
        i, j = ci[k], cj[k]
        if used_a[i] or used_b[j]:
            continue
        used_a[i] = used_b[j] = True
        ia.append(i)
        ib.append(order_b[j])
    ia_arr = np.array(ia, dtype=int)
    ib_arr = np.array(ib, dtype=int)
    s = np.argsort(ia_arr, kind="stable")
    return ia_arr[s], ib_arr[s]


def associate_times(t_est: np.ndarray, t_ref: np.ndarray, max_dt_s: float = 0.02) -> tuple[np.ndarray, np.ndarray]:
    """One-to-one nearest-time pairs: index arrays (K,) into ``t_est`` and ``t_ref``."""
    return associate(t_est, t_ref, max_dt_s)


def umeyama_se3(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """Rigid (no scale) least-squares transform T (4, 4) minimising sum |T src_i - dst_i|^2 (Umeyama 1991).

    ``src``, ``dst``: (N, 3) corresponding points, N >= 3 not collinear for a unique rotation.
    """
    src = np.asarray(src, dtype=np.float64)
    dst = np.asarray(dst, dtype=np.float64)
    mu_s, mu_d = src.mean(0), dst.mean(0)
    C = (dst - mu_d).T @ (src - mu_s) / src.shape[0]
    U, _, Vt = np.linalg.svd(C)
    S = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        S[2, 2] = -1.0
    R = U @ S @ Vt
    return make_T(R, mu_d - R @ mu_s)


def _rot_angle(R: np.ndarray) -> np.ndarray:
    c = (np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0
    return np.arccos(np.clip(c, -1.0, 1.0))


@dataclass
class TrajectoryMetrics:
    """Errors of an estimate against a reference after SE(3) alignment (m, deg, per-second rates)."""

    ate_rmse_m: float
    ate_mean_m: float
    ate_median_m: float
    ate_max_m: float
    rpe_trans_m_s: float  # RMSE of the relative translation error over delta_s, divided by delta_s
    rpe_rot_deg_s: float
    rmse_x_m: float
    rmse_y_m: float
    rmse_z_m: float
    rmse_roll_deg: float
    rmse_pitch_deg: float
    rmse_yaw_deg: float
    tracked_ratio: float
    n_matched: int
    T_ref_est: list  # 4x4 alignment as nested lists
    # "positions" (Umeyama on the positions, as evo), or "poses" with why: a path too short or too straight to
    # pin the rotation about its own direction is aligned on the full poses (``align_poses``)
    alignment: str = "positions"

    def as_dict(self) -> dict:
        return asdict(self)


def align_poses(T_est: np.ndarray, T_ref: np.ndarray) -> np.ndarray:
    """T (4, 4) aligning estimated poses (N, 4, 4) to reference ones on their rotations and positions: R is the
    rotation nearest to the mean of R_ref_i R_est_i^T (chordal mean), t the mean of p_ref_i - R p_est_i.
    Unlike ``umeyama_se3`` it is defined for a straight or short path."""
    M = np.einsum("nij,nkj->ik", T_ref[:, :3, :3], T_est[:, :3, :3])  # sum of R_ref R_est^T
    U, _, Vt = np.linalg.svd(M)
    S = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        S[2, 2] = -1.0
    R = U @ S @ Vt
    return make_T(R, (T_ref[:, :3, 3] - T_est[:, :3, 3] @ R.T).mean(0))


def ate(T_est: np.ndarray, T_ref: np.ndarray, align: bool = True) -> tuple[float, np.ndarray, np.ndarray]:
    """ATE RMSE (m) of matched poses (N, 4, 4); returns (rmse, per-pose errors (N,), T_ref_est (4, 4))."""
    p_e, p_r = T_est[:, :3, 3], T_ref[:, :3, 3]
    A = umeyama_se3(p_e, p_r) if align else np.eye(4)
    err = np.linalg.norm(p_e @ A[:3, :3].T + A[:3, 3] - p_r, axis=1)
    return float(np.sqrt(np.mean(err**2))), err, A


def rpe(t: np.ndarray, T_est: np.ndarray, T_ref: np.ndarray, delta_s: float = 1.0) -> tuple[float, float]:
    """RPE over pairs ``delta_s`` apart: (translation RMSE m/s, rotation RMSE deg/s); NaN when none.

    For each i, j is the first pose with t_j >= t_i + delta_s (pairs with t_j - t_i > 1.5 delta_s dropped);
    E = (T_ref_i^-1 T_ref_j)^-1 (T_est_i^-1 T_est_j); errors divided by the actual t_j - t_i.
    """
    t = np.asarray(t, dtype=np.float64)
    j = np.searchsorted(t, t + delta_s - 1e-9)
    i = np.arange(t.size)
    ok = j < t.size
    i, j = i[ok], j[ok]
    dt = t[j] - t[i]
    keep = dt <= 1.5 * delta_s
    i, j, dt = i[keep], j[keep], dt[keep]
    if i.size == 0:
        return float("nan"), float("nan")
    d_ref = invert_T(T_ref[i]) @ T_ref[j]
    d_est = invert_T(T_est[i]) @ T_est[j]
    E = invert_T(d_ref) @ d_est
    tr = np.linalg.norm(E[:, :3, 3], axis=1) / dt
    rot = np.degrees(_rot_angle(E[:, :3, :3])) / dt
    return float(np.sqrt(np.mean(tr**2))), float(np.sqrt(np.mean(rot**2)))


def evaluate(
    t_est: np.ndarray,
    T_est: np.ndarray,
    t_ref: np.ndarray,
    T_ref: np.ndarray,
    max_dt_s: float = 0.02,
    delta_s: float = 1.0,
    n_frames: int | None = None,
    min_spread_m: float = 0.05,
) -> TrajectoryMetrics:
    """All metrics of an estimate (times (N,), poses (N, 4, 4)) against a reference (M,), (M, 4, 4).

    ``n_frames``: the number of frames the estimator was fed (for the tracked ratio; defaults to the
    number of reference poses). Per-axis RMSE is of the aligned estimate's x, y, z and of the roll, pitch,
    yaw (R = Rz Ry Rx) of the error rotation R_ref^T R_est, as in the dissertation's Table 4. Give body (FLU)
    poses for the angles to mean roll/pitch/yaw of a vehicle (``optical_to_body`` for camera poses).

    The alignment is Umeyama's on the positions unless the estimated path's RMS spread across its main
    direction is below ``min_spread_m``: then the positions leave the rotation about that direction free (a
    30-frame run gave ATE 0.4 mm with 41 deg of "yaw error"), and the poses are aligned on their rotations
    too (``align_poses``); ``alignment`` says which and why.
    """
    ie, ir = associate_times(t_est, t_ref, max_dt_s)
    if ie.size < 3:
        raise InputError(f"only {ie.size} estimate poses match the reference in time (need >= 3)")
    Te, Tr, tm = T_est[ie], T_ref[ir], np.asarray(t_ref)[ir]
    p = Te[:, :3, 3]
    spread = np.linalg.svd(p - p.mean(0), compute_uv=False) / np.sqrt(len(p))  # RMS extent per principal axis
    if spread[1] >= min_spread_m:
        rmse, err, A = ate(Te, Tr)
        alignment = "positions"
    else:
        A = align_poses(Te, Tr)
        err = np.linalg.norm(Te[:, :3, 3] @ A[:3, :3].T + A[:3, 3] - Tr[:, :3, 3], axis=1)
        rmse = float(np.sqrt(np.mean(err**2)))
        alignment = (f"poses: the path's spread across its main direction ({spread[1]:.3f} m) is below "
                     f"{min_spread_m:g} m, too little to pin the rotation")
    Ta = A @ Te
    dp = Ta[:, :3, 3] - Tr[:, :3, 3]
    # roll/pitch/yaw of the error rotation R_ref^T R_est (the error in the reference's own frame): equal to the
    # Euler-angle differences for small tilts, and well defined where absolute Euler angles are not (pitch ~90 deg)
    E = np.einsum("nji,njk->nik", Tr[:, :3, :3], Ta[:, :3, :3])
    de = np.degrees(np.abs(wrap_angle(matrix_to_euler(E))))
    order = np.argsort(tm, kind="stable")
    rpe_t, rpe_r = rpe(tm[order], Te[order], Tr[order], delta_s)
    n = n_frames if n_frames is not None else len(t_ref)
    return TrajectoryMetrics(
        ate_rmse_m=rmse,
        ate_mean_m=float(err.mean()),
        ate_median_m=float(np.median(err)),
        ate_max_m=float(err.max()),
        rpe_trans_m_s=rpe_t,
        rpe_rot_deg_s=rpe_r,
        rmse_x_m=float(np.sqrt(np.mean(dp[:, 0] ** 2))),
        rmse_y_m=float(np.sqrt(np.mean(dp[:, 1] ** 2))),
        rmse_z_m=float(np.sqrt(np.mean(dp[:, 2] ** 2))),
        rmse_roll_deg=float(np.sqrt(np.mean(de[:, 0] ** 2))),
        rmse_pitch_deg=float(np.sqrt(np.mean(de[:, 1] ** 2))),
        rmse_yaw_deg=float(np.sqrt(np.mean(de[:, 2] ** 2))),
        tracked_ratio=tracked_ratio(len(t_est), n),
        n_matched=int(ie.size),
        T_ref_est=A.tolist(),
        alignment=alignment,
    )


def optical_to_body(T_world_camera: np.ndarray) -> np.ndarray:
    """(..., 4, 4) camera optical-frame poses -> the same poses with FLU axes (x forward, y left, z up).

    Positions are unchanged (a pure change of axes), so ATE and RPE translation are unaffected.
    """
    from skyscout.geometry import R_BODY_OPTICAL

    out = np.array(T_world_camera, dtype=np.float64, copy=True)
    out[..., :3, :3] = out[..., :3, :3] @ R_BODY_OPTICAL.T
    return out


def tracked_ratio(n_tracked: int, n_frames: int) -> float:
    """Fraction of input frames that produced a pose (0 when no frames)."""
    return float(n_tracked) / n_frames if n_frames > 0 else 0.0
