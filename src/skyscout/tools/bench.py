"""The simulator benchmark: real-time factor with camera, rangefinder, IMU and the controller in the loop."""

from __future__ import annotations

import math
import statistics
import time
from typing import Any

import numpy as np

from skyscout.autopilot.sim import SimAutopilot
from skyscout.config import Settings
from skyscout.messages import ImuSample, PoseEstimate
from skyscout.sim.scene import load_scene
from skyscout.sim.world import Simulator, steps_per_sample


def _one_run(scene_name: str, settings: Settings, seconds: float) -> dict[str, float]:
    scene = load_scene(scene_name)
    sim = Simulator(scene, settings.sim, settings.run.seed, render=True, profile=True)
    ap = SimAutopilot(settings.autopilot, settings.sim.vehicle)
    vision_every = steps_per_sample(settings.sim.physics_rate_hz, settings.sim.camera.rate_hz, "vision")
    spawn = np.array([scene.spawn.x, scene.spawn.y])
    try:
        wall0 = time.perf_counter()
        phase = 0
        while sim.t < seconds:
            msgs = sim.step(ap.motors_n)
            if sim.step_index % vision_every == 0:
                gt = sim.ground_truth()
                ap.send_vision_pose(PoseEstimate(gt.t, gt.T_world_body))
            for m in msgs:
                if isinstance(m, ImuSample):
                    ap.on_imu(m)
            if phase == 0 and sim.t > 0.5:
                ap.arm()
                ap.takeoff(1.0)
                phase = 1
            elif phase == 1 and sim.t > 4.0:  # a slow circle so the camera sees a changing view
                ap.goto(np.array([spawn[0], spawn[1], 1.0]), math.radians(scene.spawn.yaw_deg) + math.pi)
                phase = 2
        wall = time.perf_counter() - wall0
    finally:
        sim.close()
    return {
        "realtime_factor": sim.t / wall,
        "render_ms": 1e3 * statistics.median(sim.timings["render"]),
        "physics_us": 1e6 * statistics.median(sim.timings["physics"]),
        "crashed": sim.crash is not None,
    }


def simulator_benchmark(scene_name: str, settings: Settings, seconds: float, repeats: int) -> dict[str, Any]:
    """Median over ``repeats`` runs of ``seconds`` simulated seconds each."""
    runs = [_one_run(scene_name, settings, seconds) for _ in range(max(1, repeats))]
    return {
        "realtime_factor": round(statistics.median(r["realtime_factor"] for r in runs), 2),
        "render_ms": round(statistics.median(r["render_ms"] for r in runs), 2),
        "physics_us": round(statistics.median(r["physics_us"] for r in runs), 1),
        "repeats": len(runs),
        "sim_seconds": seconds,
        "physics_rate_hz": settings.sim.physics_rate_hz,
        "camera": f"{settings.sim.camera.width}x{settings.sim.camera.height}@{settings.sim.camera.rate_hz:g}Hz",
        "any_crash": any(r["crashed"] for r in runs),
    }
