"""The odometry runner: the simulator's camera stream with exact ground truth, the CLI, evo agreement."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from skyscout.config import Settings, load_settings
from skyscout.geometry import invert_T, make_T
from skyscout.metrics.trajectory import read_tum
from skyscout.rig import T_body_camera
from skyscout.sim.scene import load_scene
from skyscout.sim.world import Simulator, steps_per_sample
from skyscout.tools.odometry import summarize, track_simulation

from conftest import SkyscoutCli

JSON_KEYS = {"frames", "tracked_ratio", "ate_rmse_m", "rpe_trans_m_per_s", "rpe_rot_deg_per_s", "rmse_axes", "fps",
             "resets"}




def test_camera_groundtruth_is_the_pose_that_was_rendered() -> None:
    """T_world_body @ T_body_camera equals MuJoCo's own camera pose at the instant of every rendered frame."""
    settings = Settings()
    sim = Simulator(load_scene("room"), settings.sim, seed=0, render=True)
    try:
        every = steps_per_sample(settings.sim.physics_rate_hz, settings.sim.camera.rate_hz, "camera")
        cam = sim.model.camera("rgbd").id
        flip = np.diag([1.0, -1.0, -1.0])  # MuJoCo camera (x right, y up, looks along -z) -> optical
        T_bc = T_body_camera(settings.rig)
        thrust = np.full(4, 0.3 * 9.81 * settings.sim.vehicle.mass_kg)  # not enough to hover: it tilts and falls
        thrust[0] *= 1.05
        checked = 0
        for k in range(1, 6 * every + 1):
            msgs = sim.step(thrust)
            if k % every == 0:
                assert any(type(m).__name__ == "RgbdFrame" for m in msgs)
                T_mj = make_T(sim.data.cam_xmat[cam].reshape(3, 3) @ flip, sim.data.cam_xpos[cam])
                T_gt = sim.ground_truth().T_world_body @ T_bc
                D = invert_T(T_mj) @ T_gt
                assert np.linalg.norm(D[:3, 3]) < 1e-9 and np.allclose(D[:3, :3], np.eye(3), atol=1e-9)
                checked += 1
        assert checked == 6
    finally:
        sim.close()


@pytest.fixture(scope="module")
def ten_second_flight() -> dict:
    settings = load_settings(None, ["run.seed=2"])
    wps = np.array([[1.5, 3.75, 1.0], [3.2, 2.3, 1.0]])  # room: take off and fly 2.2 m past the tables
    track = track_simulation("room", settings, None, waypoints=wps, max_time_s=10.0)
    return {"track": track, "summary": summarize(track)}


@pytest.mark.slow
def test_simulated_10_s_flight_is_tracked_under_1_cm(ten_second_flight: dict) -> None:
    s, track = ten_second_flight["summary"], ten_second_flight["track"]
    assert s["frames"] == 300  # 10 s at 30 Hz
    assert s["tracked_ratio"] == 1.0 and s["resets"] == 0
    assert s["ate_rmse_m"] < 0.01
    assert s["rmse_axes"]["yaw_deg"] < 1.0
    # the odometry starts at the true first pose, so even unaligned its drift stays under 2 % of the path
    est = np.array([r.pose for r in track.results])
    gt = np.array(track.gt_poses)
    path_m = np.linalg.norm(np.diff(gt[:, :3, 3], axis=0), axis=1).sum()
    assert path_m > 2.0, "the flight must actually move the camera"
    assert np.linalg.norm(est[:, :3, 3] - gt[:, :3, 3], axis=1).max() < 0.02 * path_m


@pytest.mark.slow
def test_cli_json_keys_tum_files_and_evo_agreement(tmp_path: Path, skyscout_cli: SkyscoutCli) -> None:
    r = skyscout_cli("odometry", "sim:room", "--max-frames", "60", "--json", "--set", f"run.runs_dir={tmp_path}",
                 cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert JSON_KEYS <= out.keys()
    assert out["frames"] == 60 and out["tracked_ratio"] == 1.0
    assert set(out["rmse_axes"]) == {"x_m", "y_m", "z_m", "roll_deg", "pitch_deg", "yaw_deg"}
    run = Path(out["run_dir"])
    t_est, T_est = read_tum(run / "estimate.tum")
    t_gt, _ = read_tum(run / "groundtruth_camera.tum")
    assert t_est.size == 60 and t_gt.size == 60
    assert (run / "frames.csv").read_text().count("\n") == 61
    evo_ape = shutil.which("evo_ape", path=str(Path(sys.executable).parent)) or shutil.which("evo_ape")
    if evo_ape is None:
        pytest.skip("evo not installed (GPL: dev/bench extra only)")
    res = subprocess.run([evo_ape, "tum", str(run / "groundtruth_camera.tum"), str(run / "estimate.tum"), "-a",
                          "--no_warnings", "--save_results", str(tmp_path / "ape.zip")],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    import zipfile

    with zipfile.ZipFile(tmp_path / "ape.zip") as z:
        stats = json.loads(z.read("stats.json"))
    # evo aligns on the positions (Umeyama); so does skyscout unless the path is too short or straight to pin
    # the rotation (this 2 s take-off is), when it aligns on the full poses: compare evo with the former
    from skyscout.metrics.trajectory import associate_times, ate

    _, T_gt = read_tum(run / "groundtruth_camera.tum")
    ie, ig = associate_times(t_est, t_gt, 0.02)
    umeyama_rmse = ate(T_est[ie], T_gt[ig])[0]
    assert stats["rmse"] == pytest.approx(umeyama_rmse, abs=1e-6)
    if out["alignment"] == "positions":
        assert stats["rmse"] == pytest.approx(out["ate_rmse_m"], abs=1e-6)
    else:  # least squares on the positions cannot be beaten by any other alignment
        assert out["alignment"].startswith("poses") and out["ate_rmse_m"] >= umeyama_rmse - 1e-9


@pytest.mark.parametrize(
    "args, message",
    [
        (["odometry", "/no/such/folder"], "no such file or folder"),
        (["odometry", "sim:nosuch"], "unknown scene 'nosuch'"),
        (["odometry", "."], "neither a TUM RGB-D folder"),
        (["odometry", "sim:room", "--max-frames", "0"], "Invalid value"),
    ],
)
def test_odometry_bad_input_exit_2(tmp_path: Path, args: list[str], message: str, skyscout_cli: SkyscoutCli) -> None:
    r = skyscout_cli(*args, cwd=tmp_path)
    assert r.returncode == 2, r.stderr
    assert message in r.stderr and "Traceback" not in r.stderr


def test_recorded_bag_is_a_source_with_camera_groundtruth(tmp_path: Path) -> None:
    """A 2.5 s flight recorded as a bag replays through the odometry: every frame tracked, sub-cm ATE."""
    from skyscout.flight import fly_waypoints
    from skyscout.sources.rosbag import BagWriter
    from skyscout.tools.fly import recorder
    from skyscout.tools.odometry import track

    settings = load_settings(None, ["run.seed=5"])  # 640x480: ~2 MB a frame, 75 frames
    with BagWriter(tmp_path / "run" / "bag") as writer:
        fly_waypoints(load_scene("room"), settings, np.array([[2.0, 3.0, 0.8]]), render=True,
                      on_messages=recorder(writer.write), max_time_s=2.5)
    out = track(str(tmp_path / "run"), settings)  # a run folder with bag/
    s = summarize(out)
    assert s["source"]["kind"] == "bag" and s["frames"] == 75
    assert s["tracked_ratio"] == 1.0 and s["ate_rmse_m"] < 0.01
    # the bag's ground truth is the body pose at >= 50 Hz: the camera's is derived with the mount offset
    assert len(out.gt_times) >= 125
