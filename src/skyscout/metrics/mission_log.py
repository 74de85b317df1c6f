"""The mission's pose record, with named columns, and the pose errors of Table 4 over it (§5.2.2).

One row per record tick (10 Hz in the simulator): the true body pose, the fused pose the autopilot was sent
(``est``) and the last SLAM body pose given to the fusion (``slam``), in the world frame (ENU, metres,
radians). A missing value is NaN (no fused pose before the filter starts, no SLAM pose before the first).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from skyscout.errors import InputError
from skyscout.geometry import wrap_angle

__all__ = ["MISSION_COLUMNS", "MissionLog", "pose_rmse"]

MISSION_COLUMNS: tuple[str, ...] = (
    "t",
    "x_true", "y_true", "z_true", "yaw_true",
    "x_est", "y_est", "z_est", "yaw_est",
    "roll_true", "pitch_true", "roll_est", "pitch_est",
    "x_slam", "y_slam", "z_slam", "yaw_slam",
)
_INDEX = {name: i for i, name in enumerate(MISSION_COLUMNS)}


class MissionLog:
    """Rows of ``MISSION_COLUMNS``, appended by name; read back by name as (N,) or (N, k) arrays."""

    columns = MISSION_COLUMNS

    def __init__(self) -> None:
        self._rows: list[list[float]] = []
        self._array: np.ndarray | None = None

    def append(self, **values: float) -> None:
        """One row; columns not given are NaN, an unknown column is an InputError."""
        unknown = set(values) - set(_INDEX)
        if unknown:
            raise InputError(f"unknown mission log column(s) {sorted(unknown)}; known: {', '.join(MISSION_COLUMNS)}")
        self._rows.append([float(values.get(name, math.nan)) for name in MISSION_COLUMNS])
        self._array = None

    def __len__(self) -> int:
        return len(self._rows)

    def array(self) -> np.ndarray:
        """(N, len(MISSION_COLUMNS)) float64, columns in ``MISSION_COLUMNS`` order."""
        if self._array is None:
            self._array = np.asarray(self._rows, dtype=np.float64).reshape(-1, len(MISSION_COLUMNS))
        return self._array

    def column(self, *names: str) -> np.ndarray:
        """(N,) for one name, (N, k) for k names."""
        try:
            idx = [_INDEX[n] for n in names]
        except KeyError as exc:
            raise InputError(f"unknown mission log column {exc.args[0]!r}") from None
        a = self.array()[:, idx]
        return a[:, 0] if len(names) == 1 else a

    def rows(self, names: Sequence[str]) -> np.ndarray:
        """(N, k) of ``names`` (as ``column``, always 2-D)."""
        return self.column(*names).reshape(len(self), len(names))


def pose_rmse(log: MissionLog, min_height_m: float = 0.3
              ) -> tuple[dict[str, float | None], dict[str, float | None]]:
    """Table 4: per-axis RMSE of the fused pose against the truth, in cm (x, y, z) and degrees (roll, pitch,
    yaw), over the rows flown above ``min_height_m`` with a fused pose; None where no such row exists."""
    rmse_cm: dict[str, float | None] = {"x": None, "y": None, "z": None}
    rmse_deg: dict[str, float | None] = {"roll": None, "pitch": None, "yaw": None}
    if len(log) == 0:
        return rmse_cm, rmse_deg
    flying = (log.column("z_true") > min_height_m) & np.isfinite(log.column("x_est"))
    if not flying.any():
        return rmse_cm, rmse_deg
    err = log.rows(("x_est", "y_est", "z_est"))[flying] - log.rows(("x_true", "y_true", "z_true"))[flying]
    rmse_cm = {k: float(100 * np.sqrt(np.mean(err[:, i] ** 2))) for i, k in enumerate("xyz")}
    est = log.rows(("roll_est", "pitch_est", "yaw_est"))[flying]
    true = log.rows(("roll_true", "pitch_true", "yaw_true"))[flying]
    ang = np.degrees(np.abs(wrap_angle(est - true)))
    rmse_deg = {k: float(np.sqrt(np.nanmean(ang[:, i] ** 2))) if np.isfinite(ang[:, i]).any() else None
                for i, k in enumerate(("roll", "pitch", "yaw"))}
    return rmse_cm, rmse_deg
