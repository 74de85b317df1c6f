"""Discrete process noise of the constant-acceleration models (fusion eq. 9, height eq. 1)."""

from __future__ import annotations

import numpy as np


def white_jerk_q(dt: float) -> np.ndarray:
    """(3, 3) process noise of (position, velocity, acceleration) over ``dt`` for continuous white jerk of unit
    PSD: the integral of Phi(s) b b' Phi(s)' over [0, dt], b = (0, 0, 1). Scale by the PSD (m^2/s^5)."""
    d2 = dt * dt
    d3 = d2 * dt
    return np.array(
        [[d3 * d2 / 20.0, d2 * d2 / 8.0, d3 / 6.0], [d2 * d2 / 8.0, d3 / 3.0, d2 / 2.0], [d3 / 6.0, d2 / 2.0, dt]]
    )
