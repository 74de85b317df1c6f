"""The simulator benchmark: real-time factor with camera, rangefinder, IMU and the controller in the loop."""

from __future__ import annotations

import math
import statistics
import time
from typing import Any

import numpy as np

from skyscout.config import Settings
from skyscout.flight import SimFlight
from skyscout.sim.scene import load_scene


def _one_run(scene_name: str, settings: Settings, seconds: float) -> dict[str, float]:
    scene = load_scene(scene_name)
    flight = SimFlight(scene, settings, render=True, profile=True)
    ap = flight.autopilot
    spawn = np.array([scene.spawn.x, scene.spawn.y, 1.0])
    try:
        wall0 = time.perf_counter()
        phase = 0
        while flight.t < seconds:
            flight.step()
            if phase == 0 and flight.t > 0.5:
                ap.arm()
                ap.takeoff(1.0)
                phase = 1
            elif phase == 1 and flight.t > 4.0:  # turn on the spot so the camera sees a changing view
                ap.goto(spawn, math.radians(scene.spawn.yaw_deg) + math.pi)
                phase = 2
        wall = time.perf_counter() - wall0
    finally:
        flight.close()
    timings = flight.sim.timings
    assert timings is not None  # the benchmark's simulator times its blocks
    return {
        "realtime_factor": flight.t / wall,
        "render_ms": 1e3 * statistics.median(timings["render"]),
        "physics_us": 1e6 * statistics.median(timings["physics"]),
        "crashed": flight.sim.crash is not None,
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
