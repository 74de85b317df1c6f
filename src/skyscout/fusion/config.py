"""Configuration of the data-fusion block (§4.3): the 18-state linear Kalman filter of eq. 5.

Noise figures are per sample (standard deviations); process noise is continuous white jerk per axis
(linear axes: m^2/s^5, angular axes: rad^2/s^5), integrated over each prediction interval.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from skyscout.configbase import ConfigBlock as _Block


class FusionConfig(_Block):
    """The 18-state filter (position, velocity, acceleration; roll, pitch, yaw, their rates and accelerations)."""

    # --- process model (eqs. 9-10): constant acceleration per axis, white jerk ---
    jerk_psd_m2_s5: float = Field(50.0, gt=0.0)  # x, y, z: how fast the acceleration may change
    angular_jerk_psd_rad2_s5: float = Field(200.0, gt=0.0)  # roll, pitch, yaw
    # --- observations (eq. 11) ---
    vision_position_std_m: float = Field(0.01, gt=0.0)  # per axis; PoseEstimate.covariance overrides it
    vision_angle_std_deg: float = Field(0.5, gt=0.0)  # roll, pitch, yaw from eqs. 6-8
    height_std_m: float = Field(0.003, gt=0.0)  # when a height observation carries no variance
    # z authority: while the height block delivers (an accepted height within height_holdover_s), the vision
    # pose observes x, y, roll, pitch, yaw only: visual z drifts and two z sources beyond each other's gate
    # would re-initialise the filter back and forth. True: vision z is used as well.
    vision_z_with_height: bool = False
    height_holdover_s: float = Field(0.5, gt=0.0)
    # the world z of a height estimate: "takeoff_floor" = the floor's z under the take-off point + height
    # (a level floor, as indoors; the SLAM frame's z drift does not enter); "plane" = the height block's floor
    # plane (estimated in the SLAM frame, so it inherits that frame's drift) at the current (x, y)
    height_reference: Literal["takeoff_floor", "plane"] = "takeoff_floor"
    gyro_std_rad_s: float = Field(0.005, gt=0.0)  # white noise per IMU sample (body axes, isotropic)
    # white noise + vibration + what eq. 5 has no state for: accelerometer bias (random walk) and gravity
    # leaking through a SLAM attitude tilted against it. 0.1 (the white noise alone) let a 0.2 m/s^2 bias and
    # a 1 deg tilt pull the pose metres off vision (tests/test_fusion.py); 1.0 keeps it within 1 cm
    accel_std_m_s2: float = Field(1.0, gt=0.0)
    # "euler_rates": body rates -> Euler rates through the kinematic matrix at the estimated roll, pitch;
    # "small_angle": Euler rates = body rates (the matrix is the identity at level attitude)
    gyro_model: Literal["euler_rates", "small_angle"] = "euler_rates"
    use_gyro: bool = True
    use_accel: bool = True
    gravity_m_s2: float = Field(9.80665, gt=9.0, lt=10.5)
    # --- innovation gate (Mahalanobis distance, chi-square with one degree of freedom per dimension) ---
    gate_probability: float = Field(0.9999, gt=0.5, lt=1.0)  # 0.9999: 3 dof -> d^2 > 21.1 is rejected
    gate_vision: bool = True
    gate_height: bool = True
    gate_imu: bool = True
    # this many rejections of one kind in a row (no accepted one between): the source is believed and the
    # observed components are re-initialised to it (a loop-closure jump the odometry did not flag)
    gate_recover_count: int = Field(15, ge=1)
    # a pose-graph correction that moves the SLAM pose more than this is sent as an odometry reset (the
    # filter jumps to it, velocity kept) instead of an observation the gate would reject for half a second
    reset_on_correction_m: float = Field(0.01, gt=0.0)
    reset_on_correction_deg: float = Field(0.5, gt=0.0)
    # --- initial state (first PoseEstimate, or ``initialise`` without covariances) ---
    initial_velocity_std_m_s: float = Field(0.5, gt=0.0)
    initial_accel_std_m_s2: float = Field(2.0, gt=0.0)
    initial_rate_std_rad_s: float = Field(0.5, gt=0.0)
    initial_angular_accel_std_rad_s2: float = Field(5.0, gt=0.0)
    min_cos_pitch: float = Field(0.05, gt=0.0, lt=1.0)  # |cos pitch| floor in the gyro model (gimbal lock)
