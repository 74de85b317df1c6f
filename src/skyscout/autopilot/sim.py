"""A simulated flight controller that behaves like ArduPilot Copter on external navigation.

It sees only its IMU and the vision poses it is sent; it estimates its own state (estimator.py), runs a
cascaded controller (control.py), and lands where it believes it is when vision stops for longer than
``vision_timeout_s`` (ArduPilot's EKF failsafe).
"""

from __future__ import annotations

import math

import numpy as np

from skyscout.autopilot.base import Autopilot, AutopilotEvent, AutopilotState, FlightMode
from skyscout.autopilot.config import AutopilotConfig
from skyscout.autopilot.control import CascadedController
from skyscout.autopilot.estimator import GRAVITY_M_S2, NavEstimator
from skyscout.errors import AutopilotError
from skyscout.messages import ImuSample, PoseEstimate
from skyscout.sim.config import VehicleConfig

IDLE_THRUST_FRACTION = 0.05  # motors spin at idle when armed on the ground
# ArduCopter's land detector (land_detector.cpp): throttle low, descent rate below 1 m/s and the earth-frame
# acceleration, low-passed at 1 Hz, below 1 m/s^2, all for LAND_DETECTOR_TRIGGER_SEC = 1 s
LAND_DETECT_S = 1.0
LAND_MAX_DESCENT_M_S = 1.0
LAND_ACCEL_MAX_M_S2 = 1.0
LAND_ACCEL_LPF_HZ = 1.0


class SimAutopilot:
    """Implements the Autopilot Protocol; the runner calls ``on_imu`` for every IMU sample."""

    def __init__(self, config: AutopilotConfig, vehicle: VehicleConfig) -> None:
        self.cfg, self.vehicle = config, vehicle
        # accel process noise is inflated over the sensor's: it also absorbs tilt error times g
        self.estimator = NavEstimator(accel_noise=0.2, accel_bias_walk=0.01, vision_noise_m=config.vision_noise_m)
        self.controller = CascadedController(config, vehicle)
        self.mode = FlightMode.DISARMED
        self.target_m: np.ndarray | None = None
        self.yaw_target_rad = 0.0
        self._t = 0.0
        self._last_t: float | None = None
        self._land_timer = 0.0
        self._land_acc_lpf = np.zeros(3)
        self._land_thrust_lpf = 1.0  # rotor thrust / hover thrust, low-passed like the acceleration
        self._events: list[AutopilotEvent] = []
        self._hover_thrust_n = vehicle.mass_kg * GRAVITY_M_S2
        self.motors_n = np.zeros(4)

    # --- the Autopilot Protocol -------------------------------------------------------------
    def arm(self) -> None:
        if not self.estimator.initialised or self._vision_age() > self.cfg.vision_timeout_s:
            raise AutopilotError("arming refused: no external navigation (send vision poses first)")
        self._set_mode(FlightMode.ARMED, "armed")

    def takeoff(self, altitude_m: float) -> None:
        if self.mode != FlightMode.ARMED:
            raise AutopilotError(f"take-off refused in mode {self.mode.value}: arm first")
        p = self.estimator.position_m
        self.target_m = np.array([p[0], p[1], p[2] + altitude_m])
        self.yaw_target_rad = self.estimator.yaw_rad
        self.controller.reset(self.yaw_target_rad)
        self._set_mode(FlightMode.TAKEOFF, f"take-off to {altitude_m:.2f} m")

    def goto(self, position_m: np.ndarray, yaw_rad: float) -> None:
        if self.mode not in (FlightMode.TAKEOFF, FlightMode.GUIDED):
            raise AutopilotError(f"position target refused in mode {self.mode.value}")
        target = np.asarray(position_m, dtype=np.float64)
        if target.shape != (3,) or not np.all(np.isfinite(target)) or not math.isfinite(yaw_rad):
            raise AutopilotError(f"invalid position target {position_m!r}, yaw {yaw_rad!r}")
        self.target_m = target.copy()
        self.yaw_target_rad = float(yaw_rad)
        if self.mode != FlightMode.GUIDED:
            self._set_mode(FlightMode.GUIDED, "guided")

    def land(self) -> None:
        if self.mode in (FlightMode.TAKEOFF, FlightMode.GUIDED):
            self._begin_land("land commanded")

    def send_vision_pose(self, pose: PoseEstimate) -> None:
        if not np.all(np.isfinite(pose.T_world_body)):
            self._event("vision_rejected", "non-finite pose")
            return
        self.estimator.update_vision(pose)

    def drain_events(self) -> list[AutopilotEvent]:
        """Events since the last call (cheap: the runner calls it every step)."""
        if not self._events:
            return []
        events, self._events = self._events, []
        return events

    def state(self) -> AutopilotState:
        events = tuple(self.drain_events())
        return AutopilotState(
            t=self._t,
            mode=self.mode,
            armed=self.mode != FlightMode.DISARMED,
            position_m=self.estimator.position_m,
            velocity_m_s=self.estimator.velocity_m_s,
            yaw_rad=self.estimator.yaw_rad,
            target_m=None if self.target_m is None else self.target_m.copy(),
            vision_age_s=self._vision_age(),
            events=events,
        )

    # --- the control loop ---------------------------------------------------------------------
    def on_imu(self, imu: ImuSample) -> np.ndarray:
        """Estimate, check failsafes, control; returns the (4,) rotor thrusts to hold until the next sample."""
        dt = 0.0 if self._last_t is None else imu.t - self._last_t
        self._last_t, self._t = imu.t, imu.t
        self.estimator.predict(imu)
        if self.mode in (FlightMode.DISARMED,):
            self.motors_n = np.zeros(4)
            return self.motors_n
        if self.mode == FlightMode.ARMED:
            self.motors_n = np.full(4, IDLE_THRUST_FRACTION * self.vehicle.max_thrust_per_motor_n)
            return self.motors_n
        if self._vision_age() > self.cfg.vision_timeout_s and self.mode != FlightMode.LAND:
            self._begin_land(f"vision lost for {self._vision_age():.1f} s: EKF failsafe, landing")
        est = self.estimator
        assert self.target_m is not None  # take-off sets it before any flying mode
        if self.mode == FlightMode.LAND:
            v_cmd = self.controller.velocity_command(est.position_m, self.target_m)
            v_cmd[2] = -self.cfg.land_speed_m_s
        else:
            v_cmd = self.controller.velocity_command(est.position_m, self.target_m)
        if self.mode == FlightMode.TAKEOFF:
            v_cmd[2] = min(v_cmd[2], self.cfg.takeoff_speed_m_s)
        if dt > 0:
            self.motors_n = self.controller.update(
                dt, est.velocity_m_s, est.R_world_body, est.omega_body, v_cmd, self.yaw_target_rad
            )
        if self.mode == FlightMode.LAND:
            self._detect_landing(dt)
        return self.motors_n

    def at_target(self, radius_m: float | None = None) -> bool:
        """True when the estimate is within the waypoint radius of the target and nearly still."""
        if self.target_m is None:
            return False
        r = self.cfg.waypoint_radius_m if radius_m is None else radius_m
        est = self.estimator
        return bool(np.linalg.norm(est.position_m - self.target_m) < r and np.linalg.norm(est.velocity_m_s) < 0.15)

    # --- internals ----------------------------------------------------------------------------
    def _vision_age(self) -> float:
        return self._t - self.estimator.last_vision_t

    def _begin_land(self, why: str) -> None:
        p = self.estimator.position_m
        self.target_m = np.array([p[0], p[1], p[2]])
        self._land_timer = 0.0
        self._land_acc_lpf = np.zeros(3)
        self._land_thrust_lpf = 1.0
        self._set_mode(FlightMode.LAND, why)

    def _detect_landing(self, dt: float) -> None:
        # ArduPilot's land detector: descent commanded, throttle below hover, not accelerating, not falling
        # fast, for a while. The IMU, not the position estimate, says the vehicle stopped: on the ground an
        # external-navigation z that jitters by 10-30 cm (the rangefinder below its range) kept a 0.1 m/s
        # velocity test from ever passing (a room mission never disarmed and took off again, docs/mission.md)
        a = dt / (dt + 1.0 / (2.0 * np.pi * LAND_ACCEL_LPF_HZ)) if dt > 0 else 0.0
        self._land_acc_lpf = self._land_acc_lpf + a * (self.estimator.acc_world - self._land_acc_lpf)
        self._land_thrust_lpf += a * (self.controller.last_thrust_n / self._hover_thrust_n - self._land_thrust_lpf)
        stationary = float(np.linalg.norm(self._land_acc_lpf)) < LAND_ACCEL_MAX_M_S2
        slow = abs(self.estimator.velocity_m_s[2]) < LAND_MAX_DESCENT_M_S
        low = self._land_thrust_lpf < 0.9  # filtered too: in a steady descent it stays near 1 (hover)
        self._land_timer = self._land_timer + dt if (stationary and slow and low) else 0.0
        if self._land_timer >= LAND_DETECT_S:
            self.motors_n = np.zeros(4)
            self._set_mode(FlightMode.DISARMED, "landed, disarmed")

    def _set_mode(self, mode: FlightMode, detail: str) -> None:
        self.mode = mode
        self._event("mode", f"{mode.value}: {detail}")

    def _event(self, kind: str, detail: str) -> None:
        self._events.append(AutopilotEvent(self._t, kind, detail))


def _is_an_autopilot(ap: SimAutopilot) -> Autopilot:
    """For mypy: SimAutopilot implements the Autopilot Protocol (a missing or mistyped method fails `make lint`)."""
    return ap
