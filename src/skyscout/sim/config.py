"""Configuration of the simulator: physics rate, the RGB-D camera, rangefinder, IMU, vehicle and the
drifting odometry (``sim.*``)."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from skyscout.configbase import ConfigBlock as _Block


class CameraConfig(_Block):
    """RGB-D camera like the Intel RealSense D435i (datasheet rev. 009, depth module D430)."""

    rate_hz: float = Field(30.0, gt=0, le=90)
    width: Literal[640, 320] = 640
    height: Literal[480, 240] = 480
    fovy_deg: float = Field(58.0, gt=10, lt=120)  # D435 depth vertical FOV 58 deg
    min_depth_m: float = Field(0.28, ge=0.05)  # D435 minimum Z at 848x480
    max_depth_m: float = Field(8.0, gt=0.5, le=20.0)
    baseline_m: float = Field(0.050, gt=0)  # D435 stereo baseline 50 mm
    subpixel: float = Field(0.08, ge=0)  # stereo subpixel RMS: sigma_z = z^2 * subpixel / (f * b)
    enabled: bool = True
    # fault injection, for the odometry-loss handling: the colour image goes black for blackout_s (lights
    # out; the IR depth still works) at Poisson onsets, blackouts_per_min on average (0: never)
    blackouts_per_min: float = Field(0.0, ge=0.0)
    blackout_s: float = Field(0.3, gt=0.0)


class RangefinderConfig(_Block):
    """Downward time-of-flight rangefinder like the ST VL53L1X (datasheet DS12385 rev. 15)."""

    rate_hz: float = Field(50.0, gt=0, le=100)  # VL53L1X up to 50 Hz in short mode
    max_range_m: float = Field(4.0, gt=0.1, le=10.0)  # long-distance mode, dark target
    min_range_m: float = Field(0.04, ge=0.0)
    noise_std_m: float = Field(0.003, ge=0.0)  # "a few mm" ranging standard deviation


class ImuConfig(_Block):
    """IMU noise, defaults from the ADIS16448 values of the EuRoC MAV dataset (Burri et al. 2016)."""

    rate_hz: float = Field(200.0, gt=0, le=2000)
    gyro_noise_density: float = Field(1.6968e-4, ge=0)  # rad/s/sqrt(Hz)
    gyro_random_walk: float = Field(1.9393e-5, ge=0)  # rad/s^2/sqrt(Hz)
    accel_noise_density: float = Field(2.0e-3, ge=0)  # m/s^2/sqrt(Hz)
    accel_random_walk: float = Field(3.0e-3, ge=0)  # m/s^3/sqrt(Hz)


class VehicleConfig(_Block):
    """An Iris-like quadrotor (3DR Iris+: 1.28-1.5 kg, 550 mm motor-to-motor)."""

    mass_kg: float = Field(1.5, gt=0.1, le=10)
    arm_length_m: float = Field(0.275, gt=0.05, le=1.0)
    inertia_kg_m2: tuple[float, float, float] = (0.029, 0.029, 0.055)
    max_thrust_per_motor_n: float = Field(9.0, gt=0)
    motor_time_constant_s: float = Field(0.03, gt=0, le=0.5)
    yaw_moment_per_thrust_m: float = Field(0.016, gt=0)  # rotor drag torque / thrust
    linear_drag_n_s_m: float = Field(0.25, ge=0)
    hard_landing_speed_m_s: float = Field(1.5, gt=0)


class DriftingOdometryConfig(_Block):
    """The simulator's drifting odometry (ground truth + random walk); RTAB-Map F2M drifts ~1-2 % indoors."""

    drift_m_per_sqrt_s: float = Field(0.003, ge=0)
    yaw_drift_rad_per_sqrt_s: float = Field(0.0005, ge=0)
    noise_m: float = Field(0.002, ge=0)


class SimConfig(_Block):
    """The MuJoCo simulator: physics rate, sensors, vehicle."""

    physics_rate_hz: float = Field(600.0, gt=50, le=5000)
    camera: CameraConfig = CameraConfig()
    rangefinder: RangefinderConfig = RangefinderConfig()
    imu: ImuConfig = ImuConfig()
    vehicle: VehicleConfig = VehicleConfig()
    odometry: DriftingOdometryConfig = DriftingOdometryConfig()
    gl_backend: Literal["egl", "osmesa"] = "egl"
