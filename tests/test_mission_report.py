"""The mission report (report/mission.py) and the optional Rerun log (report/rerun_log.py)."""

from __future__ import annotations

import base64
import json
import re
from pathlib import Path

import numpy as np
import pytest

from skyscout.errors import InputError
from skyscout.messages import CameraIntrinsics
from skyscout.report.mission import (
    load_mission,
    metrics_rows,
    phase_spans,
    write_mission_report,
)
from skyscout.report.rerun_log import RERUN_AVAILABLE, RerunLogger, open_rerun
from skyscout.slam.mapping import CellState, OccupancyGrid2D, save_map_server

BLOCKS = ("slam", "fusion", "height", "frontiers", "selection", "vff", "stop", "grid")


def _room_grid(origin: tuple[float, float], size_m: float = 4.0, res: float = 0.1, unknown_half: bool = False
               ) -> OccupancyGrid2D:
    n = round(size_m / res)
    data = np.full((n, n), CellState.FREE, dtype=np.int8)
    data[0, :] = data[-1, :] = data[:, 0] = data[:, -1] = CellState.OCCUPIED
    data[n // 2, : n // 3] = CellState.OCCUPIED  # an inner wall
    if unknown_half:
        data[:, 2 * n // 3:] = CellState.UNKNOWN
    return OccupancyGrid2D(data, origin, res)


def make_run(run_dir: Path, duration_s: float = 20.0, rate_hz: float = 10.0, scene: str = "room",
             **metric_overrides: object) -> Path:
    """A synthetic exploration run folder following the runner's contract."""
    run_dir.mkdir(parents=True, exist_ok=True)
    metrics = {
        "scene": scene, "seed": 7, "estimator": "full", "height_block": True,
        "exploration_time_s": 97.25, "complete": True, "completeness": 0.973, "similarity": 0.412,
        "crashed": False, "rmse_cm": {"x": 3.21, "y": 2.5, "z": 1.75},
        "rmse_deg": {"roll": 0.33, "pitch": 0.44, "yaw": 0.81}, "height_error_cm": None,
        "block_ms": {"slam": 12.5, "fusion": 0.047, "vff": 0.31, "frontiers": 1.9},
        "peak_rss_mb": 612.3, "cpu_percent": 87.5, "flight_time_s": duration_s, "wall_time_s": 41.0,
        "odometry_losses": 0, "stalls": 2, "reactive_stops": 1, "frontiers_chosen": 3,
    }
    metrics.update(metric_overrides)
    (run_dir / "metrics.json").write_text(json.dumps(metrics))

    t = np.arange(0.0, duration_s, 1.0 / rate_hz)
    x, y = 2.0 + 1.2 * np.cos(0.3 * t), 2.0 + 1.2 * np.sin(0.3 * t)
    lines = ["t,x_true,y_true,z_true,yaw_true,x_est,y_est,z_est,yaw_est"]
    for k, tk in enumerate(t):
        est = "" if tk < 2.0 else f"{x[k] + 0.02:.4f},{y[k] - 0.01:.4f},1.0,{0.3 * tk:.4f}"
        lines.append(f"{tk:.3f},{x[k]:.4f},{y[k]:.4f},1.0,{0.3 * tk:.4f}," + (est or ",,,"))
    (run_dir / "trajectory.csv").write_text("\n".join(lines) + "\n")

    goals = [{"t": 12.0, "goal_xy": [3.0, 1.0], "quadrant": 4, "outcome": "reached", "reason": "arrived"},
             {"t": 3.0, "goal_xy": [1.0, 3.0], "quadrant": 2, "outcome": "reached", "reason": "arrived"},
             {"t": 16.0, "goal_xy": [3.2, 3.1], "quadrant": 1, "outcome": "abandoned", "reason": "unreachable"}]
    (run_dir / "goals.jsonl").write_text("\n".join(json.dumps(g) for g in goals) + "\n")

    wp = ["t,x,y,z,yaw,status"] + [f"{3.0 * k:.1f},{1 + 0.3 * k:.2f},{1 + 0.2 * k:.2f},1.0,0.0,sent" for k in range(6)]
    (run_dir / "waypoints.csv").write_text("\n".join(wp) + "\n")

    rng = np.random.default_rng(0)
    base = {"slam": 12.0, "fusion": 0.05, "height": 0.4, "frontiers": 2.0, "selection": 0.2, "vff": 0.3,
            "stop": 0.1, "grid": 1.5}
    rows = ["t,block,ms"]
    for tk in t:
        for b in BLOCKS:
            rows.append(f"{tk:.3f},{b},{base[b] * rng.lognormal(0.0, 0.3):.4f}")
    (run_dir / "timings.csv").write_text("\n".join(rows) + "\n")

    save_map_server(_room_grid((0.0, 0.0), unknown_half=True), run_dir / "map")
    save_map_server(_room_grid((-0.5, -0.5), size_m=5.0), run_dir / "groundtruth_map")

    phases = [("takeoff", 0.0), ("spin", 2.0), ("explore", 4.0), ("return", 0.8 * duration_s),
              ("land", 0.9 * duration_s), ("done", duration_s)]
    ev = [{"t": tp, "event": "phase", "phase": p} for p, tp in phases]
    ev += [{"t": 6.5, "event": "stall", "goal": 2}, {"t": 9.0, "event": "reactive_stop"}]
    (run_dir / "events.jsonl").write_text("\n".join(json.dumps(e) for e in sorted(ev, key=lambda e: e["t"])) + "\n")
    return run_dir


def _pngs(text: str) -> list[bytes]:
    return [base64.b64decode(m) for m in re.findall(r'src="data:image/png;base64,([A-Za-z0-9+/=]+)"', text)]


def test_report_has_metrics_and_embedded_figures(tmp_path: Path) -> None:
    run = make_run(tmp_path / "run")
    out = write_mission_report(run)
    assert out == run / "report.html"
    text = out.read_text()
    assert text.startswith("<!DOCTYPE html>") and text.rstrip().endswith("</html>")
    pngs = _pngs(text)
    assert len(pngs) == 4  # maps, path, timings, phases
    assert all(p.startswith(b"\x89PNG\r\n\x1a\n") and len(p) > 2000 for p in pngs)
    # no external assets
    assert "http://" not in text and "https://" not in text and "<link" not in text and "<script" not in text
    assert "not available" not in text
    # metric values and the dissertation's anchors beside them
    for value in ("97.2", "164.8", "complete: yes (97.3 %)", "20/30 runs", "never crashed", "3.21", "16.8",
                  "9.1", "4.6", "0.81", "2.77", "30 ms", "2 ms", "0.047", "0.310", "612.3", "87.5", "0.412"):
        assert value in text, value
    # the timing table lists every block with median / p95 / max
    for b in BLOCKS:
        assert f"<td>{b}</td>" in text
    assert "p95 [ms]" in text
    # goals numbered in time order: the goal at t=3 is number 1
    assert re.search(r"<td>1</td><td>3\.0</td><td>\(1\.00, 3\.00\)</td>", text)
    # phases with durations
    assert "<td>explore</td><td>4.00</td><td>16.00</td><td>12.00</td>" in text


def test_metrics_rows_by_scene() -> None:
    room = {r[0]: r for r in metrics_rows({"scene": "room", "exploration_time_s": 130.0,
                                           "rmse_cm": {"x": 4.0}, "rmse_deg": {"yaw": 2.0}})}
    assert room["exploration time [s]"][1:] == ("130.0", "164.8", "&le; 120", "no")
    assert room["pose RMSE x [cm]"][1:] == ("4.00", "16.8", "&le; 5", "yes")
    assert room["pose RMSE yaw [deg]"][1:] == ("2.00", "2.77", "&le; 1", "no")
    assert room["pose RMSE y [cm]"][1] == "n/a"  # missing in metrics
    lshape = {r[0]: r for r in metrics_rows({"scene": "L-shape", "exploration_time_s": 500.0, "complete": False,
                                             "rmse_cm": {"x": 4.0}})}
    assert lshape["exploration time [s]"][1:] == ("500.0", "889.2", "&le; 600", "yes")
    assert lshape["complete map (&ge; 95 %)"][1:3] == ("complete: no", "28/30 runs")
    assert lshape["pose RMSE x [cm]"][2] == "n/a"  # only the room's RMSE is published
    other = {r[0]: r for r in metrics_rows({"scene": "warehouse", "crashed": True, "loop_closures": 4,
                                            "notes": "<b>", "nested": {"a": 1}})}
    assert other["loop_closures"][1] == "4" and other["notes"][1] == "&lt;b&gt;" and "nested" not in other
    assert other["exploration time [s]"][1:4] == ("n/a", "n/a", "n/a")
    assert other["crashed"][1] == "yes" and other["crashed"][4] == "no"


def test_optional_files_missing_say_not_available(tmp_path: Path) -> None:
    run = make_run(tmp_path / "run")
    for name in ("trajectory.csv", "goals.jsonl", "waypoints.csv", "timings.csv", "map.yaml", "map.pgm",
                 "groundtruth_map.yaml", "groundtruth_map.pgm", "events.jsonl"):
        (run / name).unlink()
    text = write_mission_report(run).read_text()
    assert text.count("not available") >= 4
    for name in ("timings.csv", "events.jsonl", "map.yaml", "trajectory.csv"):
        assert name in text
    assert _pngs(text) == []
    assert "97.2" in text  # the metrics table is still there


def test_partial_and_malformed_files(tmp_path: Path) -> None:
    run = make_run(tmp_path / "run", scene="lshape", exploration_time_s=None, rmse_cm=None, block_ms={})
    (run / "map.yaml").unlink()                      # final map gone: the ground truth is the background
    (run / "timings.csv").write_text("t,block,ms\n")  # header only
    (run / "goals.jsonl").write_text('{"t": 1.0, "goal_xy": [1, 1], "outcome": "reached"}\nnot json\n[1]\n')
    (run / "events.jsonl").write_text('{"t": 0.0, "event": "start"}\n')  # no phase events
    with (run / "trajectory.csv").open("a") as fh:
        fh.write("garbage,row\n1e9,x,y,z,w,,,,\n")
    (run / "waypoints.csv").write_text("t,x,y\n1,2,3\n")  # wrong header
    text = write_mission_report(run).read_text()
    assert len(_pngs(text)) == 2  # maps (ground truth only), path
    assert "final map: not available (map.yaml: file missing)" in text
    assert "timings.csv has no rows" in text
    assert "no phase events" in text
    assert "waypoints: not available" in text
    assert "889.2" in text and "28/30 runs" in text
    data = load_mission(run)
    assert data.goals is not None and len(data.goals) == 1
    assert data.trajectory is not None and np.nanmax(data.trajectory["t"]) < 100


def test_missing_metrics_is_an_input_error(tmp_path: Path) -> None:
    run = make_run(tmp_path / "run")
    (run / "metrics.json").unlink()
    with pytest.raises(InputError, match="metrics.json"):
        write_mission_report(run)
    (run / "metrics.json").write_text("{not json")
    with pytest.raises(InputError, match="metrics.json"):
        write_mission_report(run)
    assert not (run / "report.html").exists()


def test_phase_spans() -> None:
    ev = [{"t": 5.0, "event": "phase", "phase": "explore"}, {"t": 0.0, "event": "phase", "phase": "takeoff"},
          {"t": 3.0, "event": "stall"}, {"t": "bad", "event": "phase", "phase": "x"}]
    assert phase_spans(ev, 9.0) == [("takeoff", 0.0, 5.0), ("explore", 5.0, 9.0)]
    assert phase_spans(ev + [{"t": 8.0, "event": "phase", "phase": "done"}], 9.0)[-1] == ("done", 8.0, 8.0)


def test_a_long_flight_renders_all_four_figures(tmp_path: Path) -> None:
    """A 10-minute flight: trajectory at 30 Hz, 8 blocks timed at 30 Hz (144 000 timing rows). (Its time is
    not asserted: tests never assert wall-clock times; it took ~2 s on the development machine.)"""
    run = make_run(tmp_path / "run", duration_s=600.0, rate_hz=30.0)
    text = write_mission_report(run).read_text()
    assert len(_pngs(text)) == 4


@pytest.mark.skipif(not RERUN_AVAILABLE, reason="rerun-sdk (viz extra) not installed")
def test_rerun_log_writes_rrd(tmp_path: Path) -> None:
    path = tmp_path / "flight.rrd"
    logger = open_rerun(path)
    assert isinstance(logger, RerunLogger)
    K = CameraIntrinsics(width=32, height=24, fx=30.0, fy=30.0, cx=16.0, cy=12.0)
    rng = np.random.default_rng(1)
    with logger:
        for k in range(3):
            t = 0.1 * k
            T = np.eye(4)
            T[:3, 3] = [0.1 * k, 0.0, 1.0]
            rgb = rng.integers(0, 255, (24, 32, 3), dtype=np.uint8)
            depth = rng.uniform(0.5, 3.0, (24, 32)).astype(np.float32)
            logger.log_frame(t, rgb, depth, T, K)
            logger.log_map(t, rng.uniform(-2, 2, (50, 3)))
            logger.log_paths(t, rng.normal(size=(k + 2, 3)), np.vstack([np.full(3, np.nan), np.ones((k + 2, 3))]))
            logger.log_frontiers(t, np.array([[1.0, 2.0], [0.5, -1.0]]), rng.uniform(-2, 2, (20, 2)))
            logger.log_force(t, np.array([0.1 * k, 0.0, 1.0]), np.array([0.3, -0.1, 0.0]))
        logger.log_frame(0.4, None, np.ones((24, 32), np.float32), np.eye(4), K.K)  # depth only, a bare K
        with pytest.raises(InputError):
            logger.log_map(0.5, np.zeros((4, 2)))
    logger.close()  # idempotent
    assert path.is_file() and path.stat().st_size > 1000
    with pytest.raises(InputError):
        logger.log_force(1.0, np.zeros(3), np.zeros(3))


def test_open_rerun_without_sdk(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
                                ) -> None:
    import skyscout.report.rerun_log as rl

    monkeypatch.setattr(rl, "rr", None)
    with caplog.at_level("WARNING"):
        assert rl.open_rerun(tmp_path / "x.rrd") is None
    assert "rerun-sdk is not installed" in caplog.text
    assert not (tmp_path / "x.rrd").exists()
