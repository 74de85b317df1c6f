"""Simulated sensors: IMU, downward rangefinder, RGB-D camera. Noise models cite their datasheets in config."""

from __future__ import annotations

import math

import mujoco
import numpy as np

from skyscout.messages import CameraIntrinsics, ImuSample, RangeSample, RangeStatus, RgbdFrame
from skyscout.sim.config import CameraConfig, ImuConfig, RangefinderConfig
from skyscout.sim.vehicle import VEHICLE_BODY, VEHICLE_GEOM_GROUP


class Imu:
    """Gyro + accelerometer at the body origin with white noise and bias random walk (continuous-time densities)."""

    def __init__(self, model: mujoco.MjModel, cfg: ImuConfig, rng: np.random.Generator) -> None:
        self._cfg, self._rng = cfg, rng
        self._gyro_adr = model.sensor_adr[model.sensor("imu_gyro").id]
        self._accel_adr = model.sensor_adr[model.sensor("imu_accel").id]
        self._dt = 1.0 / cfg.rate_hz
        self.gyro_bias = np.zeros(3)
        self.accel_bias = np.zeros(3)

    def true_values(self, data: mujoco.MjData) -> tuple[np.ndarray, np.ndarray]:
        """The exact rates (rad/s) and specific force (m/s^2), body FLU, without noise or bias (what SITL's
        own IMU simulation starts from)."""
        return (data.sensordata[self._gyro_adr:self._gyro_adr + 3].copy(),
                data.sensordata[self._accel_adr:self._accel_adr + 3].copy())

    def sample(self, data: mujoco.MjData, t: float) -> ImuSample:
        c, rng, sq = self._cfg, self._rng, math.sqrt(self._dt)
        self.gyro_bias += c.gyro_random_walk * sq * rng.standard_normal(3)
        self.accel_bias += c.accel_random_walk * sq * rng.standard_normal(3)
        gyro = data.sensordata[self._gyro_adr : self._gyro_adr + 3]
        accel = data.sensordata[self._accel_adr : self._accel_adr + 3]
        # discrete white-noise sigma = density * sqrt(rate)
        gyro_n = gyro + self.gyro_bias + c.gyro_noise_density / sq * rng.standard_normal(3)
        accel_n = accel + self.accel_bias + c.accel_noise_density / sq * rng.standard_normal(3)
        return ImuSample(t, gyro_n, accel_n)


class Rangefinder:
    """Downward time-of-flight ranging along the sensor's -z axis: slant range when the vehicle tilts."""

    def __init__(self, model: mujoco.MjModel, cfg: RangefinderConfig, rng: np.random.Generator) -> None:
        self._cfg, self._rng, self._model = cfg, rng, model
        self._site = model.site("rangefinder").id
        self._body = model.body(VEHICLE_BODY).id
        # every geom group but the vehicle's own
        self._groups = np.array([0 if g == VEHICLE_GEOM_GROUP else 1 for g in range(6)], dtype=np.uint8)
        self._geomid = np.zeros(1, dtype=np.int32)

    def true_range_m(self, data: mujoco.MjData) -> float:
        """Exact distance to the first surface along the beam, or +inf."""
        origin = data.site_xpos[self._site]
        direction = -data.site_xmat[self._site].reshape(3, 3)[:, 2]
        dist = mujoco.mj_ray(self._model, data, origin, direction, self._groups, 1, self._body, self._geomid)
        return math.inf if dist < 0 else float(dist)

    def sample(self, data: mujoco.MjData, t: float) -> RangeSample:
        c = self._cfg
        r = self.true_range_m(data)
        if r > c.max_range_m:
            return RangeSample(t, math.inf, RangeStatus.NO_TARGET, c.min_range_m, c.max_range_m)
        r_noisy = max(r + c.noise_std_m * float(self._rng.standard_normal()), 0.0)
        return RangeSample(t, r_noisy, RangeStatus.VALID, c.min_range_m, c.max_range_m)


def intrinsics_for(cfg: CameraConfig) -> CameraIntrinsics:
    """Pinhole intrinsics of MuJoCo's camera (square pixels, vertical field of view ``fovy_deg``)."""
    f = 0.5 * cfg.height / math.tan(math.radians(cfg.fovy_deg) / 2)
    return CameraIntrinsics(cfg.width, cfg.height, f, f, (cfg.width - 1) / 2, (cfg.height - 1) / 2)


def _cheaper_texture_filtering(ctx: mujoco.MjrContext) -> None:
    """Bilinear within the nearest mip level instead of trilinear: -2.2 ms a 640x480 frame on one core
    (llvmpipe), no loss of GFTT corners (benchmarks/sim_realtime.py, tests/test_scene.py)."""
    from OpenGL import GL  # PyOpenGL ships with mujoco; imported late, after the GL platform is chosen

    for tex in ctx.texture[: ctx.ntexture]:
        GL.glBindTexture(GL.GL_TEXTURE_2D, int(tex))
        GL.glTexParameteri(GL.GL_TEXTURE_2D, GL.GL_TEXTURE_MIN_FILTER, GL.GL_LINEAR_MIPMAP_NEAREST)
    GL.glBindTexture(GL.GL_TEXTURE_2D, 0)


class RgbdCamera:
    """Colour and depth in one OpenGL pass (mjr_render + mjr_readPixels), no shadows, no anti-aliasing."""

    def __init__(self, model: mujoco.MjModel, cfg: CameraConfig, rng: np.random.Generator, gl_context) -> None:
        self._cfg, self._rng, self._model = cfg, rng, model
        self.intrinsics = intrinsics_for(cfg)
        w, h = cfg.width, cfg.height
        model.vis.global_.offwidth = max(model.vis.global_.offwidth, w)
        model.vis.global_.offheight = max(model.vis.global_.offheight, h)
        self._gl = gl_context
        self._gl.make_current()
        self._ctx = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_100)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._ctx)
        self._ctx.readDepthMap = mujoco.mjtDepthMap.mjDEPTH_ZEROFAR  # reversed Z: precise far away
        _cheaper_texture_filtering(self._ctx)
        self._scene = mujoco.MjvScene(model, maxgeom=2000)
        self._opt = mujoco.MjvOption()
        self._opt.geomgroup[VEHICLE_GEOM_GROUP] = 0  # the camera does not see its own airframe
        self._cam = mujoco.MjvCamera()
        self._cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._cam.fixedcamid = model.camera("rgbd").id
        self._rect = mujoco.MjrRect(0, 0, w, h)
        self._rgb = np.empty((h, w, 3), np.uint8)
        self._zbuf = np.empty((h, w), np.float32)
        extent = model.stat.extent
        near, far = model.vis.map.znear * extent, model.vis.map.zfar * extent
        # reversed-Z projection (as mujoco.Renderer undoes it): z = d / (buffer + c)
        c = -(far + near) / (far - near)
        d = -(2.0 * far * near) / (far - near)
        self._c, self._d = np.float32(-0.5 * c - 0.5), np.float32(-0.5 * d)
        self._depth = np.empty((h, w), np.float32)
        # a seeded pool of unit normals; each frame reads a random window of it (a fresh 640x480 draw costs
        # ~5 ms, a window ~0.1 ms; windows of different frames overlap with negligible probability)
        self._noise_pool = rng.standard_normal(8 * w * h, dtype=np.float32)
        self._blackout_until = -np.inf
        self._next_blackout = self._blackout_onset(0.0)
        self.blackouts = 0  # injected so far

    def _blackout_onset(self, t: float) -> float:
        rate_hz = self._cfg.blackouts_per_min / 60.0
        return t + float(self._rng.exponential(1.0 / rate_hz)) if rate_hz > 0 else np.inf

    def render(self, data: mujoco.MjData) -> tuple[np.ndarray, np.ndarray]:
        """Exact (rgb (H, W, 3) uint8, depth (H, W) float32 m along the optical axis), top row first.

        The arrays are views of internal buffers, valid until the next call.
        """
        self._gl.make_current()
        mujoco.mjv_updateScene(self._model, data, self._opt, None, self._cam, mujoco.mjtCatBit.mjCAT_ALL, self._scene)
        mujoco.mjr_render(self._rect, self._scene, self._ctx)
        mujoco.mjr_readPixels(self._rgb, self._zbuf, self._rect, self._ctx)
        np.add(self._zbuf, self._c, out=self._depth)
        np.divide(self._d, self._depth, out=self._depth)
        return self._rgb[::-1], self._depth[::-1]  # OpenGL rows start at the bottom; views of our buffers

    def sample(self, data: mujoco.MjData, t: float) -> RgbdFrame:
        c = self._cfg
        rgb, depth = self.render(data)
        n = depth.size
        start = int(self._rng.integers(0, self._noise_pool.size - n))
        noisy = np.multiply(depth, depth)
        # stereo depth noise grows with z^2: sigma = z^2 * subpixel / (f * baseline)
        noisy *= self._noise_pool[start : start + n].reshape(depth.shape)
        noisy *= np.float32(c.subpixel / (self.intrinsics.fy * c.baseline_m))
        noisy += depth
        noisy[(depth < c.min_depth_m) | (depth > c.max_depth_m)] = 0.0
        if t >= self._next_blackout:  # injected fault: lights out from now for blackout_s
            self._blackout_until = t + c.blackout_s - 1e-9  # frames in [t, t + blackout_s)
            self._next_blackout = self._blackout_onset(self._blackout_until)
            self.blackouts += 1
        if t < self._blackout_until:
            rgb = np.zeros_like(rgb)
        return RgbdFrame(t, rgb, noisy, self.intrinsics)

    def close(self) -> None:
        self._ctx.free()
