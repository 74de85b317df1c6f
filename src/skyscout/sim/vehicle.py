"""The simulated quadrotor: its MJCF fragments and its motor mixer.

An Iris-like X quadrotor (VehicleConfig). Rotor thrust acts along body +z at four sites; each rotor's
drag torque is ``yaw_moment_per_thrust_m`` times its thrust, alternating in sign. Motor lag is MuJoCo's
first-order actuator filter (time constant ``motor_time_constant_s``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from skyscout.rig import RigConfig
from skyscout.sim.config import SimConfig, VehicleConfig

VEHICLE_BODY = "vehicle"
VEHICLE_GEOM_GROUP = 3
#: rotor layout (ArduPilot X frame order 1..4: front-right, rear-left, front-left, rear-right) and spin sign
ROTOR_XY_SIGNS = np.array([[1.0, -1.0], [-1.0, 1.0], [1.0, 1.0], [-1.0, -1.0]])
ROTOR_SPIN = np.array([1.0, 1.0, -1.0, -1.0])  # +1: reaction torque about +z (CW-spinning prop)
HULL_HALF_M = (0.16, 0.16, 0.04)
LEG_LENGTH_M = 0.08


def rotor_positions_m(vehicle: VehicleConfig) -> np.ndarray:
    """(4, 3) rotor positions in the body FLU frame."""
    d = vehicle.arm_length_m / np.sqrt(2.0)
    return np.column_stack([ROTOR_XY_SIGNS * d, np.zeros(4)])


def rest_height_m() -> float:
    """Height of the body origin (centre of gravity) above the floor when landed."""
    return HULL_HALF_M[2] + LEG_LENGTH_M


def vehicle_fragments(sim: SimConfig, rig: RigConfig, spawn_xy_m: tuple[float, float],
                      spawn_yaw_rad: float) -> dict[str, str]:
    """MJCF fragments ``vehicle_body``, ``vehicle_actuators``, ``vehicle_sensors`` for ``scene_to_mjcf``."""
    v, cam = sim.vehicle, sim.camera
    z0 = rest_height_m() + 0.002
    qw, qz = np.cos(spawn_yaw_rad / 2), np.sin(spawn_yaw_rad / 2)
    ixx, iyy, izz = v.inertia_kg_m2
    hx, hy, hz = HULL_HALF_M
    rotors = rotor_positions_m(v)
    grp = VEHICLE_GEOM_GROUP
    prop_r = 0.12
    parts = [
        f'<body name="{VEHICLE_BODY}" pos="{spawn_xy_m[0]} {spawn_xy_m[1]} {z0}" quat="{qw} 0 0 {qz}">',
        '<freejoint name="vehicle_free"/>',
        f'<inertial pos="0 0 0" mass="{v.mass_kg}" diaginertia="{ixx} {iyy} {izz}"/>',
        f'<geom name="vehicle_hull" type="box" size="{hx} {hy} {hz}" group="{grp}" mass="0" rgba="0.2 0.2 0.2 1"/>',
    ]
    for i, (x, y, _) in enumerate(rotors):
        parts.append(
            f'<geom name="vehicle_arm{i}" type="capsule" fromto="0 0 0 {x:.4f} {y:.4f} 0" size="0.012" '
            f'group="{grp}" mass="0" rgba="0.3 0.3 0.3 1"/>'
        )
        parts.append(
            f'<geom name="vehicle_prop{i}" type="cylinder" pos="{x:.4f} {y:.4f} 0.03" size="{prop_r} 0.005" '
            f'group="{grp}" mass="0" rgba="0.6 0.6 0.6 0.5"/>'
        )
        parts.append(f'<site name="rotor{i}" pos="{x:.4f} {y:.4f} 0.03" size="0.01"/>')
    for i, (sx, sy) in enumerate(ROTOR_XY_SIGNS):
        parts.append(
            f'<geom name="vehicle_leg{i}" type="box" pos="{sx * 0.1} {sy * 0.1} {-hz - LEG_LENGTH_M / 2}" '
            f'size="0.01 0.01 {LEG_LENGTH_M / 2}" group="{grp}" mass="0" rgba="0.1 0.1 0.1 1"/>'
        )
    cx, cy, cz = rig.camera.position_m
    # MuJoCo cameras look along their -z with +y up: xyaxes puts camera x on body -y, camera y on body +z
    parts.append(f'<camera name="rgbd" pos="{cx} {cy} {cz}" xyaxes="0 -1 0 0 0 1" fovy="{cam.fovy_deg}"/>')
    rx, ry, rz = rig.rangefinder.position_m
    parts.append(f'<site name="rangefinder" pos="{rx} {ry} {rz}" size="0.005"/>')
    ix, iy, iz = rig.imu.position_m
    parts.append(f'<site name="imu" pos="{ix} {iy} {iz}" size="0.005"/>')
    parts.append("</body>")
    km = v.yaw_moment_per_thrust_m
    acts = [
        f'<general name="motor{i}" site="rotor{i}" gear="0 0 1 0 0 {ROTOR_SPIN[i] * km}" dyntype="filter" '
        f'dynprm="{v.motor_time_constant_s}" ctrllimited="true" ctrlrange="0 {v.max_thrust_per_motor_n}"/>'
        for i in range(4)
    ]
    sensors = ['<gyro name="imu_gyro" site="imu"/>', '<accelerometer name="imu_accel" site="imu"/>']
    return {"vehicle_body": "".join(parts), "vehicle_actuators": "".join(acts), "vehicle_sensors": "".join(sensors)}


@dataclass(frozen=True)
class Mixer:
    """Maps collective thrust (N) and body torques (N m) to four rotor thrusts (N)."""

    allocation: np.ndarray  # (4, 4): [thrust, tau_x, tau_y, tau_z] = allocation @ rotor_thrusts
    inverse: np.ndarray
    max_thrust_n: float

    @classmethod
    def for_vehicle(cls, vehicle: VehicleConfig) -> "Mixer":
        r = rotor_positions_m(vehicle)
        A = np.vstack([np.ones(4), r[:, 1], -r[:, 0], ROTOR_SPIN * vehicle.yaw_moment_per_thrust_m])
        return cls(A, np.linalg.inv(A), vehicle.max_thrust_per_motor_n)

    def mix(self, thrust_n: float, torque_nm: np.ndarray) -> np.ndarray:
        """(4,) rotor thrusts, saturated to [0, max]; yaw torque is scaled down first (as ArduPilot does)."""
        f = self.inverse @ np.array([thrust_n, torque_nm[0], torque_nm[1], 0.0])
        yaw_per_unit = self.inverse[:, 3]  # rotor thrust change per N m of yaw torque
        headroom = max(0.0, min(f.min(), self.max_thrust_n - f.max()))
        limit = headroom / max(np.abs(yaw_per_unit).max(), 1e-12)
        f = f + yaw_per_unit * float(np.clip(torque_nm[2], -limit, limit))
        return np.clip(f, 0.0, self.max_thrust_n)
