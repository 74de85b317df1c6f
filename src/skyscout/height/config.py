"""Configuration of the height-estimation block (§4.2): ground-plane Hough / RANSAC and the height filter.

Two modes (``HeightConfig.mode``):

* ``paper`` reproduces the dissertation's §4.2 as written: theta 0-360 deg x phi 0-180 deg in 1 deg bins,
  rho -1..3 m in 0.1 m bins (2,592,000 cells), 4-cell sliding-window peak search every 200 ms, the point
  (x, y, z - range), the height z - z_plane(x, y), no take-off prior, no carry-over across rejected samples.
  ``HeightConfig.effective()`` substitutes these values whatever the other fields say.
* ``default`` uses the fields below; each place where it differs from the paper is one field, so the
  differences can be switched off one by one (``benchmarks/height_hough.py --ablation``, docs/height.md).
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from skyscout.configbase import ConfigBlock as _Block


class HoughConfig(_Block):
    """The 3-D Hough accumulator of §4.2.2 (Hesse normal form, eq. 3)."""

    # "sphere": theta 0-360 x phi 0-180 as in §4.2.2 (every plane is counted twice);
    # "cone": a regular grid of unit normals (n_x, n_y) within cone_deg of vertical (floors are near level)
    normals: Literal["sphere", "cone"] = "cone"
    cone_deg: float = Field(15.0, gt=0.0, le=60.0)
    angle_step_deg: float = Field(1.0, gt=0.05, le=10.0)  # §4.2.2: 1 deg
    rho_min_m: float = -1.0  # §4.2.2: rho from -1 m ...
    rho_max_m: float = 3.0  # ... to 3 m
    rho_step_m: float = Field(0.05, gt=0.001, le=1.0)  # §4.2.2: 0.1 m; finer here, refined by least squares
    window_cells: int = Field(4, ge=1, le=16)  # §4.2.2: sliding window of 4 cells (along every axis)


class RansacConfig(_Block):
    """The RANSAC baseline (Fischler & Bolles 1981) on the same points."""

    iterations: int = Field(100, ge=1, le=100_000)  # P(all-outlier triples) = (1 - 0.7^3)^100 ~ 1e-18
    inlier_threshold_m: float = Field(0.03, gt=0.0)
    max_points: int = Field(1000, ge=3)  # random subset per fit: bounds the cost on long flights
    # candidate planes steeper than this are not floors (the Hough's cone_deg): without it a straight
    # flight line, which lies in a whole pencil of planes, can give a vertical "floor"
    max_tilt_deg: float = Field(15.0, gt=0.0, le=90.0)
    seed: int = Field(0, ge=0)


class HeightKalmanConfig(_Block):
    """The 3-state height filter of §4.2.1 (z, z-dot, z-ddot; constant-acceleration model, eq. 1)."""

    # "imu": eq. 1 driven by the IMU's vertical acceleration; "constant_velocity": no IMU (recorded logs)
    process: Literal["imu", "constant_velocity"] = "imu"
    accel_std_m_s2: float = Field(0.1, gt=0.0)  # per IMU sample: datasheet white noise is ~0.03, vibration more
    jerk_psd_m2_s5: float = Field(1.0, gt=0.0)  # eq. 1 process noise: z-ddot between IMU samples / without IMU
    cv_accel_psd_m2_s3: float = Field(0.5, gt=0.0)  # constant-velocity model: white acceleration
    range_std_m: float = Field(0.003, gt=0.0)  # VL53L1X "a few mm" (sim.rangefinder.noise_std_m)
    odometry_std_m: float = Field(0.01, gt=0.0)  # vertical odometry noise (autopilot.vision_noise_m)
    odometry_bias_tau_s: float = Field(1.0, gt=0.0)  # odometry-vs-rangefinder offset tracking time constant
    initial_velocity_std_m_s: float = Field(0.5, gt=0.0)
    gravity_m_s2: float = Field(9.80665, gt=9.0, lt=10.5)  # standard gravity (MuJoCo's default is 9.81)


class HeightConfig(_Block):
    """Height above the floor from a downward rangefinder, odometry and IMU (§4.2, §5.2.1)."""

    mode: Literal["default", "paper"] = "default"
    baseline: Literal["hough", "ransac"] = "hough"  # the plane estimator; RANSAC is the comparison baseline
    reject_above_plane_m: float = Field(0.3, gt=0.0)  # §4.2.2: points > 0.3 m above the plane are objects
    max_range_m: float = Field(4.0, gt=0.1, le=10.0)  # VL53L1X long-distance mode (datasheet DS12385)
    min_range_m: float = Field(0.04, ge=0.0)  # VL53L1X minimum ranging distance 4 cm
    plane_period_s: float = Field(0.0, ge=0.0)  # 0: re-estimate the plane with every sample (paper: 0.2 s)
    max_points: int = Field(20_000, ge=0)  # sliding window of points (0 = keep all, as the paper)
    # --- default-mode differences from the paper (each measured in docs/height.md) ---
    # the filter's observation: "beam" = the range projected through the beam direction onto the plane
    # normal (needs only the plane's orientation); "plane" = z_drone - z_plane(x_drone, y_drone), eq. 3
    # solved for z at the drone (§4.2.2 as written: odometry z and the plane's quantised rho)
    observation: Literal["beam", "plane"] = "beam"
    tilt_correction: bool = True  # the point is p + R (offset + (0, 0, -range)), not (x, y, z - range)
    interpolate_pose: bool = True  # odometry position interpolated to the rangefinder sample time
    takeoff_prior: bool = True  # level floor at the points' median z until the points spread out
    takeoff_spread_m: float = Field(0.5, gt=0.0)  # §5.2.1 fix: 2-sigma horizontal spread that ends the prior
    refine: bool = True  # least-squares fit of the inliers near the peak plane (sub-bin accuracy)
    refine_band_m: float = Field(0.15, gt=0.0)  # first inlier band around the Hough plane
    refine_tight_band_m: float = Field(0.03, gt=0.0)  # second band around the first fit (>= 3 sigma)
    prior_tilt_std_deg: float = Field(2.0, gt=0.0)  # level-floor prior on the fitted slopes
    odometry_carry: bool = True  # §5.2.1 fix: odometry height above the plane carries rejected samples
    # the 3-state filter has no accelerometer bias: a bias b leaves a standing error ~ b / bandwidth^2,
    # largest while only the (noisier) odometry holds the estimate. Its corrections to z-dot average
    # -b per second, so their slow mean is subtracted from the IMU input (0 = off)
    accel_bias_tau_s: float = Field(10.0, ge=0.0)
    innovation_gate_sigma: float = Field(4.0, ge=0.0)  # reject samples this far from the prediction (0 = off)
    gate_reset_samples: int = Field(25, ge=1)  # this many gated in a row, odometry not agreeing: restart
    hough: HoughConfig = HoughConfig()
    ransac: RansacConfig = RansacConfig()
    kalman: HeightKalmanConfig = HeightKalmanConfig()

    def effective(self) -> HeightConfig:
        """The configuration the estimator runs: ``self``, or the dissertation's values in ``paper`` mode."""
        if self.mode == "default":
            return self
        paper_hough = HoughConfig(
            normals="sphere", angle_step_deg=1.0, rho_min_m=-1.0, rho_max_m=3.0, rho_step_m=0.1, window_cells=4
        )
        return self.model_copy(
            update=dict(
                observation="plane",
                plane_period_s=0.2,  # §4.2.2: 165-205 ms per ground-plane update, run every 200 ms
                max_points=0,
                tilt_correction=False,
                interpolate_pose=False,
                takeoff_prior=False,
                refine=False,
                odometry_carry=False,
                innovation_gate_sigma=0.0,
                accel_bias_tau_s=0.0,
                hough=paper_hough,
            )
        )
