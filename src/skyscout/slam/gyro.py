"""Rotation between camera frames from the IMU's gyro, for the odometry's motion prior (§4.1.1 step 3).

The rates arrive in the camera frame (``omega_camera`` = R_camera_body @ gyro_body, rad/s) at the IMU's rate;
sample i holds its rate over (t_{i-1}, t_i] (zero-order hold, as an IMU averages over its period), the last
one beyond its time. ``rotation(t0, t1)`` is the body-fixed increment R_c0_c1 = prod Exp((omega_i - bias) dt_i),
so R_world_camera(t1) = R_world_camera(t0) @ rotation(t0, t1).
"""

from __future__ import annotations

import logging

import numpy as np

from skyscout.geometry import so3_exp

log = logging.getLogger(__name__)


class GyroIntegrator:
    """Buffer of camera-frame rates; ``rotation(t0, t1)`` integrates them minus the current ``bias`` (3,)."""

    def __init__(self, max_gap_s: float = 0.05) -> None:
        self.max_gap_s = float(max_gap_s)
        self.bias = np.zeros(3)  # rad/s, camera frame
        self._t: list[float] = []
        self._w: list[np.ndarray] = []
        self.skipped = 0  # non-finite or out-of-order samples dropped

    def __len__(self) -> int:
        return len(self._t)

    def add(self, t: float, omega_camera: np.ndarray) -> None:
        w = np.asarray(omega_camera, dtype=np.float64).reshape(-1)
        if w.shape != (3,) or not np.all(np.isfinite(w)) or not np.isfinite(t) or (self._t and t <= self._t[-1]):
            self.skipped += 1
            if self.skipped in (1, 10, 100, 1000):
                log.warning("gyro: %d samples skipped (non-finite, wrong shape or not after the last)", self.skipped)
            return
        self._t.append(float(t))
        self._w.append(w)

    def rotation(self, t0: float, t1: float) -> np.ndarray | None:
        """R_c0_c1 (3, 3) over [t0, t1], or None when the rates do not cover it within ``max_gap_s``."""
        if not self._t or t1 < t0:
            return None
        ts = np.asarray(self._t)
        if ts[0] > t0 + self.max_gap_s or ts[-1] < t1 - self.max_gap_s:
            return None
        inside = ts[(ts > t0) & (ts < t1)]
        edges = np.concatenate([[t0], inside, [t1]])
        if np.max(np.diff(edges)) > self.max_gap_s:
            return None
        W = np.asarray(self._w)
        lo = np.maximum(np.concatenate([[-np.inf], ts[:-1]]), t0)  # sample i holds over (t_{i-1}, t_i]
        hi = np.minimum(ts, t1)
        dt = np.maximum(hi - lo, 0.0)
        R = np.eye(3)
        for i in np.flatnonzero(dt > 0):
            R = R @ so3_exp((W[i] - self.bias) * dt[i])
        tail = t1 - max(ts[-1], t0)  # beyond the last sample: its rate holds
        if tail > 0:
            R = R @ so3_exp((W[-1] - self.bias) * tail)
        return R

    def drop_before(self, t: float) -> None:
        """Forget samples no later interval starting at ``t`` needs (keeps the last one at or before ``t``)."""
        k = int(np.searchsorted(self._t, t, side="right")) - 1
        if k > 0:
            del self._t[:k]
            del self._w[:k]
