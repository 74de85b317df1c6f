"""The command line: exit codes, JSON output, run folders, recording."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from skyscout.config import load_settings
from skyscout.flight import fly_waypoints
from skyscout.messages import GroundTruth, ImuSample, RangeSample, RgbdFrame
from skyscout.sim.scene import load_scene
from skyscout.sources.rosbag import BagWriter, read_bag
from skyscout.tools.fly import recorder

from conftest import SkyscoutCli


def test_version_and_help(tmp_path, skyscout_cli: SkyscoutCli):
    r = skyscout_cli("--version", cwd=tmp_path)
    assert r.returncode == 0 and r.stdout.startswith("skyscout 0.")
    for cmd in (["--help"], ["sim", "--help"], ["sim", "fly", "--help"], ["sim", "bench", "--help"]):
        r = skyscout_cli(*cmd, cwd=tmp_path)
        assert r.returncode == 0 and "Usage" in r.stdout, cmd


@pytest.mark.slow
def test_sim_fly_json_writes_a_run_folder(tmp_path, skyscout_cli: SkyscoutCli):
    r = skyscout_cli("sim", "fly", "--scene", "room", "--waypoints", "2.5,3.75,1.0", "--seed", "3", "--json",
                     cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)  # one JSON object, logs on stderr
    assert out["waypoints_reached"] == 1 and out["landed"] and not out["crashed"]
    run = tmp_path / out["run_dir"]
    assert (tmp_path / "runs" / "latest").resolve() == run.resolve()
    for name in ("config.yaml", "groundtruth.tum", "events.jsonl", "summary.json", "trajectory.png"):
        assert (run / name).is_file(), name
    cfg = yaml.safe_load((run / "config.yaml").read_text())
    assert cfg["run"]["seed"] == 3
    events = [json.loads(line) for line in (run / "events.jsonl").read_text().splitlines()]
    kinds = [e["event"] for e in events]
    assert kinds[0] == "start" and "takeoff" in kinds and "waypoint" in kinds
    gt = np.loadtxt(run / "groundtruth.tum")
    assert gt.shape[1] == 8 and np.all(np.diff(gt[:, 0]) > 0)
    assert np.linalg.norm(gt[:, 4:], axis=1) == pytest.approx(1.0)


@pytest.mark.parametrize(
    "args, message",
    [
        (["sim", "fly", "--scene", "nosuch"], "unknown scene 'nosuch'"),
        (["sim", "fly", "--waypoints", "1,2;3,4,5"], "waypoint 1 '1,2' must have three numbers"),
        (["sim", "fly", "--waypoints", "a,b,c"], "not numeric"),
        (["sim", "fly", "--set", "sim.camera.ratehz=15"], "unknown config key 'sim.camera.ratehz'"),
        (["sim", "fly", "--set", "sim.camera.rate_hz=-3"], "sim.camera.rate_hz"),
        (["sim", "fly", "--bogus-flag"], "No such option"),
    ],
)
def test_bad_input_gives_one_line_and_exit_code_2(tmp_path, args, message, skyscout_cli: SkyscoutCli):
    r = skyscout_cli(*args, cwd=tmp_path)
    assert r.returncode == 2, r.stderr
    assert message in r.stderr
    assert "Traceback" not in r.stderr


def test_scene_file_with_negative_wall_is_refused(tmp_path, skyscout_cli: SkyscoutCli):
    bad = tmp_path / "bad.yaml"
    bad.write_text(
        "name: bad\nfloor: {size: [5, 5]}\nwalls:\n  - {start: [0, 0], end: [3, 0], thickness: -0.2}\n"
        "spawn: {x: 1, y: 1}\n"
    )
    r = skyscout_cli("sim", "fly", "--scene", str(bad), cwd=tmp_path)
    assert r.returncode == 2
    assert "walls[0].thickness" in r.stderr and "Traceback" not in r.stderr


def test_recorded_bag_reads_back_with_the_same_messages(tmp_path):
    settings = load_settings(None, ["sim.camera.width=320", "sim.camera.height=240", "run.seed=11"])
    sent = []
    with BagWriter(tmp_path / "bag") as writer:
        tee = recorder(lambda m: (sent.append(m), writer.write(m)))
        fly_waypoints(load_scene("room"), settings, np.array([[1.5, 3.75, 0.6]]), render=True, on_messages=tee,
                      max_time_s=3)
    back = list(read_bag(tmp_path / "bag"))
    kinds = {k: sum(isinstance(m, k) for m in sent) for k in (ImuSample, RangeSample, RgbdFrame, GroundTruth)}
    assert kinds[RgbdFrame] == 90 and kinds[ImuSample] == 600
    assert len(back) == len(sent)
    key = lambda m: (m.t, type(m).__name__)  # noqa: E731
    for a, b in zip(sorted(sent, key=key), sorted(back, key=key), strict=True):
        assert type(a) is type(b) and abs(a.t - b.t) < 1e-9
        if isinstance(a, RgbdFrame):
            assert np.array_equal(a.rgb, b.rgb) and np.array_equal(a.depth_m, b.depth_m)
            assert a.intrinsics == b.intrinsics
        elif isinstance(a, ImuSample):
            assert np.array_equal(a.accel_m_s2, b.accel_m_s2) and np.array_equal(a.gyro_rad_s, b.gyro_rad_s)
        elif isinstance(a, RangeSample):
            assert a.status == b.status and a.range_m == pytest.approx(b.range_m, rel=1e-7)
        else:
            assert np.allclose(a.T_world_body, b.T_world_body, atol=1e-12)


@pytest.mark.slow
def test_a_crashed_flight_exits_1_with_its_summary(tmp_path):
    """A flight into the wall: the summary says crashed and the exit code says so too (scripts check it)."""
    import json

    r = subprocess.run([sys.executable, "-m", "skyscout", "sim", "fly", "--scene", "room", "--waypoints",
                        "-0.15,3.75,1", "--set", f"run.runs_dir={tmp_path}", "--json"],  # in the wall's body
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 1, r.stderr[-2000:]
    s = json.loads(r.stdout)
    assert s["crashed"] and "collision" in s["crash_reason"]


def test_run_folders_created_in_the_same_second_from_two_processes_do_not_collide(tmp_path):
    """Two runs started at once (campaign workers, a user's two shells) each get their own folder."""
    import datetime as dt
    from concurrent.futures import ProcessPoolExecutor

    now = dt.datetime(2026, 1, 1, 12, 0, 0, tzinfo=dt.timezone.utc)
    with ProcessPoolExecutor(4) as pool:
        paths = list(pool.map(_make_run_folder, [(tmp_path, now)] * 8))
    assert len(set(paths)) == 8 and all(Path(p).is_dir() for p in paths)


def _make_run_folder(args) -> str:
    from skyscout.config import Settings
    from skyscout.runs import RunFolder

    runs_dir, now = args
    run = RunFolder(runs_dir, "explore", Settings(), now=now)
    run.close()
    return str(run.path)


def test_text_output_aligns_every_key_however_long(capsys) -> None:
    """The key: value lines of a command's text output line their colons up, long keys included."""
    from skyscout.cli.options import emit as _emit

    _emit({"crashed": False, "loop_closures_unconfirmed": 3, "rmse_cm": {"x": 1.0}}, as_json=False)
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == 3 and len({line.index(":") for line in lines}) == 1
    assert lines[1] == "loop_closures_unconfirmed: 3"
