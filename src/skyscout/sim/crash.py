"""Crash detection: contact with anything but the floor, a hard landing, or tipping over."""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from skyscout.sim.vehicle import VEHICLE_BODY

TIP_OVER_COS = np.cos(np.radians(60.0))


@dataclass(frozen=True)
class Crash:
    t: float
    reason: str
    position_m: tuple[float, float, float]


class CrashDetector:
    """Watches MuJoCo contacts each physics step; the first crash is latched."""

    def __init__(self, model: mujoco.MjModel, hard_landing_speed_m_s: float) -> None:
        body = model.body(VEHICLE_BODY).id
        self._model = model
        self._vehicle_geoms = {g for g in range(model.ngeom) if model.geom_bodyid[g] == body}
        self._floor = model.geom("floor").id
        self._hard = hard_landing_speed_m_s
        self._on_floor = True  # spawned landed
        self.crash: Crash | None = None

    def check(self, data: mujoco.MjData, t: float) -> Crash | None:
        if self.crash is not None:
            return self.crash
        touching_floor = False
        for i in range(data.ncon):
            c = data.contact[i]
            g1, g2 = int(c.geom1), int(c.geom2)
            ours1, ours2 = g1 in self._vehicle_geoms, g2 in self._vehicle_geoms
            if ours1 == ours2:
                continue
            other = g2 if ours1 else g1
            if other != self._floor:
                name = mujoco.mj_id2name(self._model, mujoco.mjtObj.mjOBJ_GEOM, other) or f"geom {other}"
                return self._latch(data, t, f"collision with {name}")
            touching_floor = True
        if touching_floor:
            vz = float(data.qvel[2])
            if not self._on_floor and vz < -self._hard:
                return self._latch(data, t, f"hard landing at {-vz:.2f} m/s")
            # body z axis of the free joint's orientation: R[2, 2] from the quaternion
            w, x, y, z = data.qpos[3:7]
            if 1 - 2 * (x * x + y * y) < TIP_OVER_COS:
                return self._latch(data, t, "tipped over")
        self._on_floor = touching_floor
        return None

    def _latch(self, data: mujoco.MjData, t: float, reason: str) -> Crash:
        p = data.qpos[:3]
        self.crash = Crash(t, reason, (float(p[0]), float(p[1]), float(p[2])))
        return self.crash
