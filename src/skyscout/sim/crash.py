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
        self._is_vehicle = np.asarray(model.geom_bodyid) == body  # (ngeom,) geom belongs to the vehicle
        self._floor = model.geom("floor").id
        self._hard = hard_landing_speed_m_s
        self._on_floor = True  # spawned landed
        self.crash: Crash | None = None

    def check(self, data: mujoco.MjData, t: float) -> Crash | None:
        if self.crash is not None:
            return self.crash
        n = data.ncon
        touching_floor = False
        if n:  # vectorised over the contacts (every physics step, up to 1200 a second)
            g1, g2 = np.asarray(data.contact.geom1[:n]), np.asarray(data.contact.geom2[:n])
            ours1, ours2 = self._is_vehicle[g1], self._is_vehicle[g2]
            mixed = ours1 != ours2  # the vehicle against something else
            if mixed.any():
                other = np.where(ours1, g2, g1)[mixed]
                hit = other[other != self._floor]
                if hit.size:  # the first such contact, as MuJoCo lists them
                    g = int(hit[0])
                    name = mujoco.mj_id2name(self._model, mujoco.mjtObj.mjOBJ_GEOM, g) or f"geom {g}"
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
