"""A vision blackout in hover with ArduPilot flying the MuJoCo vehicle (SITL on skyscout's JSON physics).

The vehicle arms, takes off to 1 m on external navigation (the true pose as ODOMETRY: a perfect camera), hovers;
``--after`` seconds into the hover the poses stop for ``--blackout`` seconds, then come back. Printed: what
ArduPilot did (modes, failsafes, STATUSTEXTs), the peak altitude, the horizontal drift during the blackout,
whether it ended landed, and the loop's wall time per simulated second.

    .venv/bin/python benchmarks/sitl_json_blackout.py --sitl-binary PATH/arducopter [--blackout 10] [--json]

Needs an ArduCopter SITL binary built by hand (never part of skyscout; docs/hardware.md) and the right to make a
private network namespace (root, or unprivileged user namespaces).
"""

from __future__ import annotations

import argparse
import json
import logging
import tempfile
import time
from pathlib import Path

import numpy as np

from skyscout.autopilot.ardupilot_sitl import start_sitl_flight
from skyscout.config import load_settings
from skyscout.loop import EverySteps, SensorStep, run_loop
from skyscout.messages import PoseEstimate
from skyscout.runs import RunFolder
from skyscout.sim.scene import load_scene
from skyscout.stack import NavStack
from skyscout.tools.fly_live import HoverMission, ReadyGate

log = logging.getLogger("sitl_json_blackout")


class _Track:
    """Truth at 50 Hz, and the hover's start (for the blackout window)."""

    def __init__(self, gate: ReadyGate) -> None:
        self.gate, self.rows = gate, []

    def on_frame(self, step, frame, out) -> None:  # no camera in this run
        pass

    def on_step(self, step: SensorStep, pose) -> None:
        if step.index % 24 == 0 and step.groundtruth is not None:
            self.rows.append((step.t, *step.groundtruth.T_world_body[:3, 3]))


def main() -> None:
    ap_ = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap_.add_argument("--sitl-binary", type=Path, default=None)
    ap_.add_argument("--blackout", type=float, default=10.0, help="seconds without poses")
    ap_.add_argument("--after", type=float, default=5.0, help="seconds into the hover when the poses stop")
    ap_.add_argument("--max-time", type=float, default=120.0)
    ap_.add_argument("--json", action="store_true")
    args = ap_.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    folder = Path(tempfile.mkdtemp(prefix="sitl-blackout-"))
    settings = load_settings(None, ["sim.physics_rate_hz=1200", "sim.camera.rate_hz=30", f"run.runs_dir={folder}"])
    scene = load_scene("room")
    run = RunFolder(settings.run.runs_dir, "sitl-blackout", settings)
    stack = NavStack(settings, estimator="groundtruth")
    window: dict[str, float] = {}

    def vision(step: SensorStep) -> PoseEstimate | None:
        hover = gate.mission.phase.value == "hover" if gate.mission is not None else False
        if hover and "start" not in window:
            window["start"] = step.t + args.after
            window["end"] = window["start"] + args.blackout
        if "start" in window and window["start"] <= step.t < window["end"]:
            return None  # the blackout: nothing sent
        return PoseEstimate(step.t, step.groundtruth.T_world_body) if step.groundtruth is not None else None

    sf = start_sitl_flight(scene, settings, run.path, args.max_time, args.sitl_binary, vision, render=False)
    gate = ReadyGate(sf.autopilot, stack, settings, "hover", run, relative_clock=False,
                     make_mission=lambda: HoverMission(sf.autopilot, 1.0, args.after + args.blackout + 30.0))
    track = _Track(gate)
    wall0 = time.perf_counter()
    try:
        end = run_loop(sf.source, stack, link=sf.link, mission=gate, schedule=EverySteps(12), recorder=track)
        landed = not sf.autopilot.state().armed
    finally:
        events = list(sf.autopilot.event_log)
        sf.close()
    wall_s = time.perf_counter() - wall0
    rows = np.array(track.rows)
    t, xyz = rows[:, 0], rows[:, 1:]
    inside = (t >= window.get("start", np.inf)) & (t < window.get("end", -np.inf))
    start_xy = xyz[np.argmax(t >= window["start"]), :2] if "start" in window else xyz[0, :2]
    out = {
        "blackout_s": args.blackout,
        "blackout_window_s": [round(window.get("start", float("nan")), 2), round(window.get("end", float("nan")), 2)],
        "loop_end": end.reason,
        "peak_altitude_m": round(float(xyz[:, 2].max()), 3),
        "drift_during_blackout_m": round(float(np.linalg.norm(xyz[inside, :2] - start_xy, axis=1).max()), 3)
        if inside.any() else None,
        "landed": landed,
        "landed_at_s": next((round(e.t, 2) for e in events if e.kind == "disarmed"), None),
        "modes": [(round(e.t, 2), e.detail) for e in events if e.kind == "mode"],
        "failsafes": [(round(e.t, 2), e.detail) for e in events if "failsafe" in (e.kind + e.detail).lower()],
        "statustexts": [(round(e.t, 2), e.detail) for e in events if e.kind == "statustext"][-15:],
        "flight_time_s": round(float(t[-1]), 2),
        "wall_s_per_flight_s": round(wall_s / float(t[-1]), 3),
        "run_dir": str(run.path),
    }
    run.close()
    print(json.dumps(out, indent=None if args.json else 2))


if __name__ == "__main__":
    main()
