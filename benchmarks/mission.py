"""The exploration mission (§5.2.2) over several seeds: Tables 3-4 figures, stall frequency, per-block time.

Run: .venv/bin/python benchmarks/mission.py [--scene room | --scene doors-1.2,doors-1.0 | --scene doorways]
     [--runs 3] [--seed 0] [--estimator full] [--no-height] [--max-time 420] [--cpu N] [--set key=value ...]
     [--json-out FILE]

Each run is one ``skyscout explore`` (a subprocess, so runs do not share memory or JIT state); its
``metrics.json`` is read back. Printed: one row per run (exploration time, completeness, crash, fused-pose
RMSE, VFF stalls and escapes, reactive stops, the mission loop's and the whole command's wall time against
the flight time), then the medians of the per-block compute
times beside the dissertation's figures (VFF 30 ms, fusion 2 ms) and our targets (VFF <= 1 ms, fusion <=
0.2 ms, WFD <= 5 ms). ``--cpu N`` pins every run to CPU N (the one-core target: the whole command, start
to report.html, within the flight time). The machine is shared: the load average is printed before and after.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

log = logging.getLogger("bench")

DISSERTATION = {  # §5.2.2, Tables 3-4 (room / L-shape)
    "room": {"exploration_time_s": 164.8, "complete_runs": "20/30", "rmse_cm": "16.8 / 9.1 / 4.6", "yaw_deg": 2.77},
    "lshape": {"exploration_time_s": 889.2, "complete_runs": "28/30", "rmse_cm": "-", "yaw_deg": None},
}
TARGET = {"room": 120.0, "lshape": 600.0}


def run_once(scene: str, seed: int, estimator: str, no_height: bool, max_time: float, overrides: list[str],
             runs_dir: Path, cpu: int | None = None) -> dict:
    """One mission as a subprocess; its metrics (``crashed`` etc.) plus ``whole_s``, the subprocess's wall
    time from start to exit, or ``{"error": ...}``. ``cpu``: pin the subprocess to that CPU."""
    cmd = [sys.executable, "-m", "skyscout", "explore", "--scene", scene, "--seed", str(seed), "--estimator",
           estimator, "--max-time", str(max_time), "--json", "--set", f"run.runs_dir={runs_dir}"]
    if no_height:
        cmd.append("--no-height")
    for o in overrides:
        cmd += ["--set", o]
    pin = None if cpu is None else (lambda: os.sched_setaffinity(0, {cpu}))
    t0 = time.perf_counter()
    r = subprocess.run(cmd, check=False, capture_output=True, text=True, preexec_fn=pin)
    whole_s = time.perf_counter() - t0
    if r.returncode not in (0, 1) or not r.stdout.strip():
        error = r.stderr.strip().splitlines()[-1] if r.stderr.strip() else f"exit {r.returncode}"
        return {"seed": seed, "error": error}
    return json.loads(r.stdout) | {"whole_s": whole_s}


def _fmt(v, nd: int = 1) -> str:
    return "-" if v is None else f"{v:.{nd}f}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scene", default="room")
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0, help="first seed; runs use seed, seed+1, ...")
    ap.add_argument("--estimator", default="full", choices=["full", "groundtruth"])
    ap.add_argument("--no-height", action="store_true")
    ap.add_argument("--max-time", type=float, default=420.0)
    ap.add_argument("--cpu", type=int, help="pin every run to this CPU (e.g. 0)")
    ap.add_argument("--set", action="append", default=[], dest="overrides")
    ap.add_argument("--json-out", type=Path)
    a = ap.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(message)s", stream=sys.stdout)
    scenes = [s for s in a.scene.split(",") if s]
    if a.scene == "doorways":
        scenes = DOORWAYS
    everything = {}
    for scene in scenes:
        everything[scene] = _bench_scene(a, scene)
    if a.json_out:
        a.json_out.write_text(json.dumps({"args": vars(a) | {"json_out": str(a.json_out)}, "scenes": everything},
                                         indent=1, default=str))


#: the doorway layouts of docs/planning.md "Doorways" (``--scene doorways``)
DOORWAYS = ["doors-1.2", "doors-1.0", "doors-0.9", "doors-1.5", "door-corridor-end", "door-room-corner",
            "doors-in-a-row"]


def _bench_scene(a: argparse.Namespace, scene: str) -> dict:
    """``a.runs`` missions in ``scene`` and their tables; returns the load and the runs' metrics."""
    load0 = os.getloadavg()
    results = []
    with tempfile.TemporaryDirectory(prefix="skyscout-bench-") as tmp:
        for k in range(a.runs):
            m = run_once(scene, a.seed + k, a.estimator, a.no_height, a.max_time, a.overrides, Path(tmp), a.cpu)
            results.append(m)
            log.info("run %d/%d seed %d: %s", k + 1, a.runs, a.seed + k,
                     m.get("error") or f"explored in {_fmt(m.get('exploration_time_s'))} s, "
                                       f"completeness {100 * m['completeness']:.1f} %, crashed {m['crashed']}")
    load1 = os.getloadavg()
    ok = [m for m in results if "error" not in m]
    log.info("")
    log.info("%s, estimator %s%s, %d runs%s, load %.1f -> %.1f", scene, a.estimator,
             " (no height block)" if a.no_height else "", a.runs, "" if a.cpu is None else f", pinned to CPU {a.cpu}",
             load0[0], load1[0])
    log.info("| seed | explored s | complete % | crashed | rmse x/y/z cm | yaw deg | stalls/escapes | stops "
             "| loop / post-flight / whole / flight s | whole / flight |")
    log.info("|---|---|---|---|---|---|---|---|---|---|")
    for m in ok:
        r, d = m["rmse_cm"], m["rmse_deg"]
        log.info("| %d | %s | %.1f | %s | %s / %s / %s | %s | %d / %d | %d | %.1f / %.1f / %.1f / %.1f | %.2f |",
                 m["seed"], _fmt(m["exploration_time_s"]), 100 * m["completeness"], m["crashed"], _fmt(r["x"]),
                 _fmt(r["y"]), _fmt(r["z"]), _fmt(d["yaw"], 2), m["stalls"], m["escapes"], m["reactive_stops"],
                 m["wall_time_s"], m["post_flight_s"], m["whole_s"], m["flight_time_s"],
                 m["whole_s"] / m["flight_time_s"])
    for m in results:
        if "error" in m:
            log.info("| %d | failed: %s |", m["seed"], m["error"])
    if ok:
        times = [m["exploration_time_s"] for m in ok if m["exploration_time_s"] is not None]
        complete = sum(1 for m in ok if m["completeness"] >= 0.95 and not m["crashed"])
        ref = DISSERTATION.get(scene, {})
        log.info("")
        log.info("| figure | ours | dissertation | target |")
        log.info("|---|---|---|---|")
        log.info("| exploration time (median) | %s s | %s s | <= %s s |",
                 _fmt(statistics.median(times)) if times else "-", ref.get("exploration_time_s", "-"),
                 TARGET.get(scene, "-"))
        log.info("| complete (>= 95 %%) and no crash | %d/%d | %s | all |", complete, len(ok),
                 ref.get("complete_runs", "-"))
        log.info("| crashes | %d/%d | 0 | 0 |", sum(m["crashed"] for m in ok), len(ok))
        log.info("| exploration complete (no frontier abandoned) | %d/%d | - | all |",
                 sum(bool(m.get("exploration_complete")) for m in ok), len(ok))
        log.info("| frontiers left unreachable (median) | %s | - | - |",
                 statistics.median(len(m.get("frontiers_unreachable") or []) for m in ok))
        log.info("| reactive stops per flight minute | %.2f | - | <= the built-in room's |",
                 60 * sum(m["reactive_stops"] for m in ok) / sum(m["flight_time_s"] for m in ok))
        stalls = sum(m["stalls"] for m in ok)
        flight = sum(m["flight_time_s"] for m in ok)
        log.info("| VFF stalls (escapes) per flight minute | %.2f (%.2f) | - | - |", 60 * stalls / flight,
                 60 * sum(m["escapes"] for m in ok) / flight)
        for key, unit in (("x", "cm"), ("y", "cm"), ("z", "cm")):
            vals = [m["rmse_cm"][key] for m in ok if m["rmse_cm"][key] is not None]
            log.info("| RMSE %s (median) | %s %s | %s | <= %s |", key, _fmt(statistics.median(vals)) if vals else "-",
                     unit, ref.get("rmse_cm", "-"), 3 if key == "z" else 5)
        yaws = [m["rmse_deg"]["yaw"] for m in ok if m["rmse_deg"]["yaw"] is not None]
        log.info("| RMSE yaw (median) | %s deg | %s | <= 1 |", _fmt(statistics.median(yaws), 2) if yaws else "-",
                 ref.get("yaw_deg", "-"))
        ratio = [m["wall_time_s"] / m["flight_time_s"] for m in ok]
        whole = [m["whole_s"] / m["flight_time_s"] for m in ok]
        log.info("| mission loop wall / flight time (median) | %.2f | - | - |", statistics.median(ratio))
        log.info("| whole command wall / flight time (median, max) | %.2f, %.2f | - | <= 1 on one core (--cpu) |",
                 statistics.median(whole), max(whole))
        log.info("")
        log.info("| block | median of run medians ms | dissertation | target |")
        log.info("|---|---|---|---|")
        refs = {"vff": ("30", "<= 1"), "fusion": ("2", "<= 0.2"), "frontiers": ("fast", "<= 5 (20x20 m grid)")}
        for block in sorted({b for m in ok for b in m["block_ms"]}):
            vals = [m["block_ms"][block] for m in ok if block in m["block_ms"]]
            d, t = refs.get(block, ("-", "-"))
            log.info("| %s | %.3f | %s | %s |", block, statistics.median(vals), d, t)
    return {"load": [load0, load1], "runs": results}


if __name__ == "__main__":
    main()
