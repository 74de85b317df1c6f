"""The simulator: one MuJoCo physics loop with sensors at their own rates.

Not a god object: the scene compiler (scene.py), the vehicle (vehicle.py), the sensors (sensors.py) and
crash detection (crash.py) each live in their own module; this file only schedules them.
"""

from __future__ import annotations

import math
import time

import mujoco
import numpy as np

from skyscout.errors import SimulationError
from skyscout.geometry import make_T, quat_wxyz_to_matrix
from skyscout.messages import GroundTruth, Message
from skyscout.rig import RigConfig
from skyscout.sim.config import SimConfig
from skyscout.sim.crash import Crash, CrashDetector
from skyscout.sim.gl import create_gl_context
from skyscout.sim.scene import Scene, scene_to_mjcf
from skyscout.sim.sensors import Imu, Rangefinder, RgbdCamera
from skyscout.sim.vehicle import VEHICLE_BODY, vehicle_fragments


def steps_per_sample(physics_rate_hz: float, rate_hz: float, name: str) -> int:
    """Physics steps between two samples of a sensor; rejects rates that do not divide the physics rate."""
    ratio = physics_rate_hz / rate_hz
    n = round(ratio)
    if n < 1 or abs(ratio - n) > 1e-9:
        raise SimulationError(
            f"{name} rate {rate_hz:g} Hz is not an integer divisor of the physics rate {physics_rate_hz:g} Hz"
        )
    return n


def build_model(scene: Scene, sim: SimConfig, seed: int, rig: RigConfig | None = None) -> mujoco.MjModel:
    """Compile scene + vehicle into a MuJoCo model with the configured physics step."""
    frags = vehicle_fragments(sim, rig or RigConfig(), (scene.spawn.x, scene.spawn.y),
                              math.radians(scene.spawn.yaw_deg))
    xml, assets = scene_to_mjcf(scene, seed, **frags)
    try:
        model = mujoco.MjModel.from_xml_string(xml, assets)
    except ValueError as exc:
        raise SimulationError(f"scene '{scene.name}' does not compile: {exc}") from exc
    model.opt.timestep = 1.0 / sim.physics_rate_hz
    model.opt.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    return model


class Simulator:
    """Steps physics at ``physics_rate_hz`` and returns the sensor messages due at each step.

    ``render=False`` skips the camera (height tests, fast checks); everything else is unchanged.
    Randomness: one child stream of ``seed`` per sensor, so a run is reproducible bit for bit.
    """

    def __init__(self, scene: Scene, sim: SimConfig, seed: int, render: bool = True, profile: bool = False,
                 rig: RigConfig | None = None) -> None:
        self.scene, self.config = scene, sim
        self.model = build_model(scene, sim, seed, rig)
        self.data = mujoco.MjData(self.model)
        imu_rng, range_rng, cam_rng = (np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(3))
        rate = sim.physics_rate_hz
        self.dt = 1.0 / rate
        self._imu_every = steps_per_sample(rate, sim.imu.rate_hz, "IMU")
        self._range_every = steps_per_sample(rate, sim.rangefinder.rate_hz, "rangefinder")
        self._cam_every = steps_per_sample(rate, sim.camera.rate_hz, "camera")
        self.imu = Imu(self.model, sim.imu, imu_rng)
        self.rangefinder = Rangefinder(self.model, sim.rangefinder, range_rng)
        self.camera: RgbdCamera | None = None
        if render and sim.camera.enabled:
            gl = create_gl_context(sim.camera.width, sim.camera.height, sim.gl_backend)
            self.camera = RgbdCamera(self.model, sim.camera, cam_rng, gl)
        self._body = self.model.body(VEHICLE_BODY).id
        self._drag = sim.vehicle.linear_drag_n_s_m
        self.crash_detector = CrashDetector(self.model, sim.vehicle.hard_landing_speed_m_s)
        self.step_index = 0
        #: wall-clock seconds per mj_step and per camera frame, kept only when profiling (benchmarks)
        self.timings: dict[str, list[float]] | None = {"physics": [], "render": []} if profile else None
        mujoco.mj_forward(self.model, self.data)

    @property
    def t(self) -> float:
        """Simulation time, s (exact multiple of the physics step)."""
        return self.step_index * self.dt

    @property
    def crash(self) -> Crash | None:
        return self.crash_detector.crash

    def step(self, motor_thrusts_n: np.ndarray) -> list[Message]:
        """Advance one physics step with the commanded rotor thrusts (4,), N; return the messages now due."""
        d = self.data
        d.ctrl[:4] = motor_thrusts_n
        d.xfrc_applied[self._body, :3] = -self._drag * d.qvel[:3]  # linear airframe drag, world frame
        if self.timings is None:
            mujoco.mj_step(self.model, d)
        else:
            t0 = time.perf_counter()
            mujoco.mj_step(self.model, d)
            self.timings["physics"].append(time.perf_counter() - t0)
        self.step_index += 1
        t = self.t
        self.crash_detector.check(d, t)
        out: list[Message] = []
        k = self.step_index
        cam_due = self.camera is not None and k % self._cam_every == 0
        if cam_due or k % self._range_every == 0:
            # mj_step leaves body/camera poses at the pre-integration state; render and ray-cast at time t
            mujoco.mj_kinematics(self.model, d)
            mujoco.mj_camlight(self.model, d)
        if k % self._imu_every == 0:
            out.append(self.imu.sample(d, t))
        if k % self._range_every == 0:
            out.append(self.rangefinder.sample(d, t))
        if cam_due:
            assert self.camera is not None  # cam_due says so
            t0 = time.perf_counter()
            out.append(self.camera.sample(d, t))
            if self.timings is not None:
                self.timings["render"].append(time.perf_counter() - t0)
        return out

    def ground_truth(self) -> GroundTruth:
        """Exact pose ``T_world_body`` and world-frame velocity now."""
        d = self.data
        T = make_T(quat_wxyz_to_matrix(d.qpos[3:7]), d.qpos[:3])
        return GroundTruth(self.t, T, d.qvel[:3].copy())

    def close(self) -> None:
        if self.camera is not None:
            self.camera.close()
            self.camera = None

