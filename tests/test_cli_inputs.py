"""What a new user hits first: inputs named through runs/latest, empty run folders, strict JSON, bad ranges."""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np
import pytest

from skyscout.cli.options import emit, resolve_input
from skyscout.config import load_settings
from skyscout.messages import CameraIntrinsics, ImuSample, RgbdFrame
from skyscout.runs import RunFolder, json_safe
from skyscout.sources.rosbag import BagWriter

from conftest import SkyscoutCli


def _strict(text: str) -> object:
    """json.loads that refuses NaN and Infinity, as strict parsers (JavaScript, jq) do."""
    def refuse(name: str) -> None:
        raise ValueError(f"non-standard JSON constant {name}")

    return json.loads(text, parse_constant=refuse)


def _recorded_run(root: Path, frames: bool = True) -> Path:
    """root/runs/fly-1/bag (a few textured frames and IMU samples) and root/runs/latest -> fly-1, as
    `sim fly --record` leaves them."""
    run = root / "runs" / "fly-1"
    run.mkdir(parents=True)
    rng = np.random.default_rng(0)
    intr = CameraIntrinsics(160, 120, 120.0, 120.0, 79.5, 59.5)
    with BagWriter(run / "bag") as writer:
        for k in range(6):
            t = 0.1 * (k + 1)
            writer.write(ImuSample(t, [0.0, 0.0, 0.0], [0.0, 0.0, 9.81]))
            if frames:
                rgb = rng.integers(0, 256, (120, 160, 3), dtype=np.uint8)
                writer.write(RgbdFrame(t, rgb, np.full((120, 160), 2.0, np.float32), intr))
    os.symlink("fly-1", root / "runs" / "latest")
    return run


def test_an_input_named_through_runs_latest_is_resolved_before_the_command_moves_it(tmp_path) -> None:
    run = _recorded_run(tmp_path)
    latest = tmp_path / "runs" / "latest"
    assert resolve_input(str(latest)) == str(run.resolve())
    assert resolve_input(f"replay:{latest}") == f"replay:{run.resolve()}"
    assert resolve_input("sim:room") == "sim:room" and resolve_input("no/such/bag") == "no/such/bag"


@pytest.mark.parametrize("command", [["replay", "runs/latest"], ["map", "runs/latest", "--max-frames", "4"]])
def test_replay_and_map_of_runs_latest_read_the_recorded_run(tmp_path, skyscout_cli: SkyscoutCli,
                                                             command: list[str]) -> None:
    run = _recorded_run(tmp_path)
    res = skyscout_cli(*command, "--json", cwd=tmp_path, timeout=300)
    assert res.returncode == 0, res.stderr[-800:]
    out = _strict(res.stdout.strip().splitlines()[-1])
    assert isinstance(out, dict) and out["frames"] >= 4
    if command[0] == "replay":
        assert Path(out["bag"]).resolve() == (run / "bag").resolve()
    assert (tmp_path / "runs" / "latest").resolve().name.startswith(command[0])  # now the new run


def test_a_failed_replay_records_why_in_its_folder(tmp_path, skyscout_cli: SkyscoutCli) -> None:
    _recorded_run(tmp_path, frames=False)
    res = skyscout_cli("replay", "runs/latest", cwd=tmp_path, timeout=300)
    assert res.returncode == 2 and "no RGB-D frames" in res.stderr
    events = (tmp_path / "runs" / "latest" / "events.jsonl").read_text().splitlines()
    last = json.loads(events[-1])
    assert last["event"] == "error" and "no RGB-D frames" in last["detail"]


@pytest.mark.parametrize("args", [["explore", "--max-time", "-5"], ["sim", "fly", "--max-time", "0"],
                                  ["map", "no/such/folder"], ["odometry", "sim:room", "--max-time", "-1"]])
def test_a_pointless_command_is_one_line_exit_2_and_makes_no_run_folder(tmp_path, skyscout_cli: SkyscoutCli,
                                                                       args: list[str]) -> None:
    res = skyscout_cli(*args, cwd=tmp_path, timeout=120)
    errors = [line for line in res.stderr.splitlines() if line.startswith("skyscout: error")]
    assert res.returncode == 2 and len(errors) == 1, res.stderr[-500:]
    assert not (tmp_path / "runs").exists()


def test_json_output_never_holds_nan_or_infinity(tmp_path, capsys) -> None:
    result = {"rpe": math.nan, "best": math.inf, "nested": {"v": [1.0, -math.inf, np.float32(2.5)]},
              "arr": np.array([1.0, np.nan])}
    emit(result, True)
    printed = _strict(capsys.readouterr().out)
    assert printed == {"rpe": None, "best": None, "nested": {"v": [1.0, None, 2.5]}, "arr": [1.0, None]}
    run = RunFolder(tmp_path / "runs", "t", load_settings(None, []))
    path = run.write_json("summary.json", result)
    run.close()
    assert _strict(path.read_text()) == printed
    assert json_safe((1, math.nan)) == [1, None]


@pytest.mark.slow
def test_the_readmes_first_flight_example_lands_without_a_crash(tmp_path, skyscout_cli: SkyscoutCli) -> None:
    """The README's `sim fly --waypoints ...` line, as written there (seed 3): it used to land on the table."""
    readme = (Path(__file__).parents[1] / "README.md").read_text()
    line = next(x for x in readme.splitlines() if x.startswith("skyscout sim fly --scene room --waypoints"))
    waypoints = line.split('"')[1]
    res = skyscout_cli("sim", "fly", "--scene", "room", "--waypoints", waypoints, "--seed", "3", "--json",
                       cwd=tmp_path, timeout=300)
    assert res.returncode == 0, res.stderr[-500:]
    out = _strict(res.stdout.strip().splitlines()[-1])
    assert isinstance(out, dict) and not out["crashed"] and out["landed"] and out["waypoints_reached"] == 2


@pytest.mark.parametrize("make, why", [(lambda p: p.mkdir(), "is a folder"),
                                       (lambda p: p.write_bytes(bytes(range(256)) * 4), "is not text")])
def test_a_scene_that_is_a_folder_or_binary_is_one_line_naming_the_problem(tmp_path, make, why) -> None:
    from skyscout.errors import SceneError
    from skyscout.sim.scene import load_scene

    target = tmp_path / "scene.yaml"
    make(target)
    with pytest.raises(SceneError, match=why):
        load_scene(target)


def test_a_campaign_spec_naming_a_scene_that_does_not_load_fails_before_anything_runs(tmp_path) -> None:
    from skyscout.campaign.spec import parse_spec
    from skyscout.errors import ConfigError

    for scene, why in (("roomm", "unknown scene 'roomm'"), ("missing.yaml", "scene file not found")):
        with pytest.raises(ConfigError, match=rf"experiments\[1\]\.scene': .*{why}"):
            parse_spec({"experiments": [{"kind": "explore", "scene": "room", "runs": 1},
                                        {"kind": "explore", "scene": scene, "runs": 1}]}, tmp_path)


@pytest.mark.parametrize("args, why", [(["sim", "fly", "--waypoints", "100,100,1"], "outside scene 'room'"),
                                       (["sim", "fly", "--waypoints", "2,2,1;3,3,5"], "above the walls"),
                                       (["sim", "bench", "--repeats", "0"], "repeats")])
def test_out_of_range_arguments_are_refused(tmp_path, skyscout_cli: SkyscoutCli, args: list[str], why: str) -> None:
    res = skyscout_cli(*args, cwd=tmp_path, timeout=120)
    assert res.returncode == 2 and why in res.stderr, res.stderr[-500:]
    assert not (tmp_path / "runs").exists()


@pytest.mark.slow
def test_ctrl_c_during_explore_keeps_the_partial_run_and_says_where(tmp_path) -> None:
    import signal
    import subprocess
    import sys
    import time

    env = dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
    proc = subprocess.Popen([sys.executable, "-m", "skyscout", "explore", "--scene", "room", "--estimator",
                             "groundtruth"], cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    try:
        deadline = time.monotonic() + 240
        events = tmp_path / "runs" / "latest" / "events.jsonl"
        while time.monotonic() < deadline:  # until the mission explores
            if events.exists() and '"phase": "explore"' in events.read_text():
                break
            time.sleep(0.5)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=240)
    finally:
        proc.kill()
    assert proc.returncode == 130 and "aborted: interrupted at t = " in err, err[-800:]
    run = (tmp_path / "runs" / "latest").resolve()
    metrics = _strict((run / "metrics.json").read_text())
    assert isinstance(metrics, dict) and metrics["interrupted_at_s"] > 0 and (run / "map.bt").stat().st_size > 0
    assert str(run.name) in err and '"event": "interrupted"' in (run / "events.jsonl").read_text()


@pytest.mark.parametrize("layout", ["file", "folder"])
def test_a_random_file_named_as_a_bag_is_one_line_saying_it_is_not_a_bag(tmp_path, layout: str) -> None:
    from skyscout.errors import InputError
    from skyscout.sources.rosbag import BagReader, BagTopics

    noise = np.random.default_rng(1).integers(0, 256, 4000, dtype=np.uint8).tobytes()
    if layout == "file":
        target = tmp_path / "random.bag"
        target.write_bytes(noise)
    else:
        target = tmp_path / "bag"
        target.mkdir()
        (target / "metadata.yaml").write_bytes(noise)
    with pytest.raises(InputError, match="is it a bag"):
        BagReader(target, BagTopics())


def test_a_normal_start_logs_no_warning_for_imu_before_the_first_pose(caplog) -> None:
    """Every run feeds IMU samples before the first pose: the fusion counts them, it does not warn."""
    import logging

    from skyscout.fusion.config import FusionConfig
    from skyscout.fusion.kalman import FusionKalman

    fusion = FusionKalman(FusionConfig())
    with caplog.at_level(logging.INFO):
        for k in range(5):
            fusion.update_imu(ImuSample(0.005 * (k + 1), [0.0, 0.0, 0.0], [0.0, 0.0, 9.81]))
    assert fusion.stats.uninitialised == 5
    assert not [r for r in caplog.records if r.levelno >= logging.WARNING]


def test_the_cli_keeps_pyopengls_accelerate_notice_out_of_the_log() -> None:
    import logging

    from skyscout.cli.options import configure_logging

    configure_logging(False)
    assert logging.getLogger("OpenGL.acceleratesupport").getEffectiveLevel() >= logging.WARNING
