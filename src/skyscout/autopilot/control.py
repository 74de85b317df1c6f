"""Cascaded multirotor control, as ArduPilot Copter: position -> velocity -> attitude -> rate -> mixer."""

from __future__ import annotations

import math

import numpy as np

from skyscout.autopilot.config import AutopilotConfig
from skyscout.autopilot.estimator import GRAVITY_M_S2
from skyscout.geometry import cross3, wrap_angle
from skyscout.sim.config import VehicleConfig
from skyscout.sim.vehicle import Mixer


def _vee(M: np.ndarray) -> np.ndarray:
    return np.array([M[2, 1], M[0, 2], M[1, 0]])


class CascadedController:
    """Computes rotor thrusts from the estimated state and a position (or climb-rate) target."""

    def __init__(self, cfg: AutopilotConfig, vehicle: VehicleConfig) -> None:
        self.cfg, self.vehicle = cfg, vehicle
        self.mixer = Mixer.for_vehicle(vehicle)
        self.J = np.diag(vehicle.inertia_kg_m2)
        self.vel_integral = np.zeros(3)
        self.yaw_setpoint_rad: float | None = None
        self.last_thrust_n = 0.0
        self._max_horizontal_acc = GRAVITY_M_S2 * math.tan(math.radians(cfg.max_tilt_deg))

    def reset(self, yaw_rad: float) -> None:
        self.vel_integral[:] = 0.0
        self.yaw_setpoint_rad = yaw_rad

    def velocity_command(self, position_m: np.ndarray, target_m: np.ndarray) -> np.ndarray:
        """Position loop (P) with horizontal speed and climb-rate limits."""
        v = self.cfg.pos_gain * (target_m - position_m)
        h = math.hypot(v[0], v[1])
        if h > self.cfg.max_speed_m_s:
            v[:2] *= self.cfg.max_speed_m_s / h
        v[2] = float(np.clip(v[2], -self.cfg.max_climb_m_s, self.cfg.max_climb_m_s))
        return v

    def update(
        self,
        dt: float,
        velocity_m_s: np.ndarray,
        R_world_body: np.ndarray,
        omega_body: np.ndarray,
        velocity_cmd: np.ndarray,
        yaw_target_rad: float,
    ) -> np.ndarray:
        """(4,) rotor thrusts, N, for one control period."""
        c, m = self.cfg, self.vehicle.mass_kg
        # velocity loop (PI) -> desired acceleration, tilt-limited
        err = velocity_cmd - velocity_m_s
        self.vel_integral = np.clip(self.vel_integral + err * dt, -2.0, 2.0)
        acc = c.vel_gain * err + c.vel_integral_gain * self.vel_integral
        h = math.hypot(acc[0], acc[1])
        if h > self._max_horizontal_acc:
            acc[:2] *= self._max_horizontal_acc / h
        force = m * (acc + np.array([0.0, 0.0, GRAVITY_M_S2])) + self.vehicle.linear_drag_n_s_m * velocity_m_s
        force[2] = max(force[2], 0.1 * m * GRAVITY_M_S2)
        # yaw setpoint moves towards the target no faster than the yaw-rate limit
        if self.yaw_setpoint_rad is None:
            self.yaw_setpoint_rad = yaw_target_rad
        step = math.radians(c.max_yaw_rate_deg_s) * dt
        dyaw = float(wrap_angle(yaw_target_rad - self.yaw_setpoint_rad))
        self.yaw_setpoint_rad += float(np.clip(dyaw, -step, step))
        # desired attitude from thrust direction and yaw (Lee et al. 2010)
        z_d = force / np.linalg.norm(force)
        x_c = np.array([math.cos(self.yaw_setpoint_rad), math.sin(self.yaw_setpoint_rad), 0.0])
        y_d = cross3(z_d, x_c)
        y_d /= np.linalg.norm(y_d)
        R_d = np.column_stack([cross3(y_d, z_d), y_d, z_d])
        e_R = 0.5 * _vee(R_d.T @ R_world_body - R_world_body.T @ R_d)
        omega_cmd = -c.att_gain * e_R
        omega_cmd[:2] = np.clip(omega_cmd[:2], -3.0, 3.0)
        yaw_rate_max = math.radians(c.max_yaw_rate_deg_s)
        omega_cmd[2] = float(np.clip(omega_cmd[2], -yaw_rate_max, yaw_rate_max))
        torque = self.J @ (c.rate_gain * (omega_cmd - omega_body)) + cross3(omega_body, self.J @ omega_body)
        thrust = float(force @ R_world_body[:, 2])
        self.last_thrust_n = thrust
        return self.mixer.mix(thrust, torque)
