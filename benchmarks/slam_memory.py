"""Long-flight behaviour of the SLAM back end (§4.1.2-4.1.3): flat cost, bounded working memory,
loop-closure precision and recall against the simulator's exact ground truth.

Run: .venv/bin/python benchmarks/slam_memory.py [--minutes 30] [--scene room] [--set key=value ...]

Flies the scene's survey loop again and again (same headings every lap, so every lap revisits the last)
for ``--minutes`` of simulated time through the whole pipeline (odometry, nodes, memory, loop closure,
pose graph, OctoMap insertion) and prints, at 1, 10 and 30 minutes (or the minutes reached): working- and
long-term-memory sizes, the median per-frame and per-node times over the preceding minute, and the
memory part (node add + loop closure + optimisation) whose cost depends on working memory.

Loop closures are scored against ground truth: an accepted loop is *correct* when its transform agrees
with the true relative pose within 0.1 m and 3 deg. A node *should close* when an older node outside
short-term memory lies within 0.5 m and 20 deg of it (true poses); recall = nodes that should close and
had a loop accepted / nodes that should close. The final map rebuild is skipped (it is not per-frame).
"""

from __future__ import annotations

import argparse
import logging
import statistics
import time

import numpy as np

from skyscout.config import load_settings
from skyscout.geometry import invert_T
from skyscout.slam.backend import SlamBackend
from skyscout.slam.pnp import rotation_deg
from skyscout.sources.frames import SimFrames
from skyscout.tools.fly import default_waypoints

log = logging.getLogger("bench")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--minutes", type=float, default=30.0)
    ap.add_argument("--scene", default="room")
    ap.add_argument("--set", action="append", default=[], dest="overrides")
    args = ap.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s")
    for name in ("skyscout.flight", "skyscout.slam", "OpenGL"):
        logging.getLogger(name).setLevel(logging.WARNING)
    settings = load_settings(None, args.overrides)
    seconds = 60.0 * args.minutes
    probe = SimFrames(args.scene, settings)
    lap = default_waypoints(probe.scene)[1:]  # the survey without its first point, flown in laps
    wps = np.concatenate([lap] * int(np.ceil(seconds / 40.0)))
    src = SimFrames(args.scene, settings, wps, max_time_s=seconds)
    slam = SlamBackend(settings.slam)
    rows: list[tuple[float, float, bool, float, int, int]] = []  # t, frame ms, node?, memory ms, WM, LTM
    gt_at: dict[int, np.ndarray] = {}
    accepted: list[tuple[int, int, np.ndarray]] = []
    t_wall = time.perf_counter()

    def consume(frame, T_true) -> bool:
        if slam.stats.frames == 0:
            slam.start_at(T_true)
        t0 = time.perf_counter()
        step = slam.update(frame)
        ms = 1e3 * (time.perf_counter() - t0)
        mem_ms = slam.stats.memory_ms[-1] if step.node_id is not None else 0.0
        rows.append((frame.t, ms, step.node_id is not None, mem_ms, len(slam.memory.wm_ids),
                     len(slam.memory.ltm_ids)))
        if step.node_id is not None:
            gt_at[step.node_id] = T_true
            if step.loop is not None and step.loop.accepted:
                accepted.append((step.loop.candidate_id, step.node_id, step.loop.link.T_from_to))
        if len(rows) % 1800 == 0:
            log.info("t=%.0f s sim, %.0f s wall, WM %d, LTM %d", frame.t, time.perf_counter() - t_wall,
                     rows[-1][4], rows[-1][5])
        return True

    src.run(consume)
    wall = time.perf_counter() - t_wall
    R = np.array(rows)
    log.info("%d frames, %d nodes in %.0f s wall (%.1f min simulated)", len(R), slam.stats.nodes, wall, R[-1, 0] / 60)
    log.info("%8s %6s %6s %12s %12s %12s %12s", "minute", "WM", "LTM", "frame ms p50", "frame ms p95",
             "node ms p50", "memory ms p50")
    for minute in sorted({1.0, 10.0, 30.0, float(np.floor(R[-1, 0] / 60))}):
        win = (R[:, 0] > 60 * (minute - 1)) & (R[:, 0] <= 60 * minute)
        if minute < 1 or not win.any():
            continue
        nodes = win & (R[:, 2] > 0)
        last = np.flatnonzero(win)[-1]
        log.info("%8.0f %6d %6d %12.1f %12.1f %12.1f %12.1f", minute, R[last, 4], R[last, 5],
                 np.median(R[win, 1]), np.percentile(R[win, 1], 95),
                 np.median(R[nodes, 1]) if nodes.any() else float("nan"),
                 np.median(R[nodes, 3]) if nodes.any() else float("nan"))
    # loop closures against the truth
    correct = 0
    for cand, query, T_cq in accepted:
        T_true = invert_T(gt_at[cand]) @ gt_at[query]
        D = invert_T(T_true) @ T_cq
        correct += bool(np.linalg.norm(D[:3, 3]) < 0.1 and rotation_deg(D[:3, :3]) < 3.0)
    ids = sorted(gt_at)
    stm = settings.slam.memory.stm_size
    P = np.array([gt_at[i][:3, 3] for i in ids])
    should, closed = 0, 0
    closed_ids = {q for _, q, _ in accepted}
    for k, i in enumerate(ids):
        older = np.arange(max(0, k - stm))
        if older.size == 0:
            continue
        near = np.linalg.norm(P[older] - P[k], axis=1) < 0.5
        ok = [j for j in older[near] if rotation_deg(gt_at[ids[j]][:3, :3].T @ gt_at[i][:3, :3]) < 20.0]
        if ok:
            should += 1
            closed += i in closed_ids
    s = slam.stats
    log.info("loop closures: %d verified, %d accepted, %d correct -> precision %.3f; recall %d/%d = %.3f",
             s.hypotheses_verified, len(accepted), correct, correct / max(len(accepted), 1), closed, should,
             closed / max(should, 1))
    log.info("rejections: %s", s.rejections)
    log.info("map update per node: median %.1f ms; optimisation median %.1f ms over %d", statistics.median(
        s.map_update_ms), statistics.median(s.optimisation_ms) if s.optimisation_ms else float("nan"),
        s.optimisations)
    slam.close()


if __name__ == "__main__":
    main()
