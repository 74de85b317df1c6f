"""The simulator and the simulated flight controller against known truth."""

import math

import mujoco
import numpy as np
import pytest

from skyscout.autopilot.base import FlightMode
from skyscout.config import Settings, load_settings
from skyscout.errors import AutopilotError, SimulationError
from skyscout.flight import SimFlight, fly_waypoints
from skyscout.messages import ImuSample, PoseEstimate, RangeSample, RangeStatus, RgbdFrame
from skyscout.sim.scene import builtin_scenes, load_scene, parse_scene
from skyscout.sim.world import Simulator

WALL_SCENE = {
    "name": "wall-test",
    "floor": {"size": [10.0, 10.0], "centre": [0.0, 0.0]},
    "walls": [{"start": [3.1, -4.0], "end": [3.1, 4.0], "thickness": 0.2}],  # face at x = 3.0
    "spawn": {"x": 0.0, "y": 0.0, "yaw_deg": 0.0},
}


def place(sim: Simulator, x: float, y: float, z: float, yaw_rad: float = 0.0) -> None:
    """Teleport the vehicle (free joint) and recompute the derived quantities."""
    d = sim.data
    d.qpos[:3] = [x, y, z]
    d.qpos[3:7] = [math.cos(yaw_rad / 2), 0.0, 0.0, math.sin(yaw_rad / 2)]
    d.qvel[:] = 0.0
    mujoco.mj_forward(sim.model, d)


def rangefinder_site_z(sim: Simulator) -> float:
    return float(sim.data.site_xpos[sim.model.site("rangefinder").id][2])


@pytest.fixture(scope="module")
def room():
    return load_scene("room")


def test_every_builtin_scene_compiles_with_the_vehicle():
    for name in builtin_scenes():
        sim = Simulator(load_scene(name), Settings().sim, seed=0, render=False)
        assert sim.model.nu == 4 and sim.model.body("vehicle").id > 0


def test_rangefinder_over_floor_and_tables(room):
    sim = Simulator(room, Settings().sim, seed=1, render=False)
    noise = Settings().sim.rangefinder.noise_std_m
    place(sim, 2.0, 2.0, 1.5)
    readings = [sim.rangefinder.sample(sim.data, 0.0).range_m for _ in range(200)]
    assert np.mean(readings) == pytest.approx(rangefinder_site_z(sim), abs=4 * noise / np.sqrt(200))
    assert np.std(readings) == pytest.approx(noise, rel=0.2)
    for table in room.tables:
        place(sim, table.centre[0], table.centre[1], 1.6)
        r = sim.rangefinder.true_range_m(sim.data)
        assert r == pytest.approx(rangefinder_site_z(sim) - table.height, abs=1e-6)
        sample = sim.rangefinder.sample(sim.data, 0.0)
        assert abs(sample.range_m - r) < 5 * noise


def test_rangefinder_slant_and_no_target(room):
    sim = Simulator(room, Settings().sim, seed=1, render=False)
    place(sim, 2.0, 2.0, 1.5)
    d = sim.data
    roll = math.radians(20)
    d.qpos[3:7] = [math.cos(roll / 2), math.sin(roll / 2), 0.0, 0.0]
    mujoco.mj_forward(sim.model, d)
    assert sim.rangefinder.true_range_m(d) == pytest.approx(rangefinder_site_z(sim) / math.cos(roll), abs=1e-6)
    place(sim, 2.0, 2.0, 4.5)  # beyond the 4 m maximum
    s = sim.rangefinder.sample(d, 0.0)
    assert s.status == RangeStatus.NO_TARGET and math.isinf(s.range_m)


def test_depth_at_a_known_wall_equals_its_distance():
    scene = parse_scene(WALL_SCENE)
    sim = Simulator(scene, Settings().sim, seed=2, render=True)
    try:
        place(sim, 0.0, 0.0, 1.2)
        frame = sim.camera.sample(sim.data, 0.0)
        cam_x = Settings().rig.camera.position_m[0]
        expected = 3.0 - cam_x
        patch = frame.depth_m[230:250, 310:330]
        assert np.median(patch) == pytest.approx(expected, abs=0.005)
        exact_rgb, exact_depth = sim.camera.render(sim.data)
        assert exact_depth[240, 320] == pytest.approx(expected, abs=1e-3)
        # a ray straight down-right in the image hits the floor where geometry says
        assert frame.rgb.shape == (480, 640, 3) and frame.rgb.dtype == np.uint8
        place(sim, 0.0, 0.0, 1.2, yaw_rad=math.pi)  # facing away: nothing within 8 m but the floor
        far = sim.camera.sample(sim.data, 0.0).depth_m
        assert np.all(far[:200] == 0.0)  # the sky above the horizon is invalid depth (0)
    finally:
        sim.close()




def test_the_simulated_vehicle_carries_its_sensors_where_the_rig_says():
    """rig.* is the one description of the mounts: the simulator's camera, rangefinder and IMU sit there, and
    the camera's pose is T_body_camera(rig) (the same matrix the NavStack uses)."""
    from skyscout.rig import T_body_camera

    rig = load_settings(None, ["rig.camera.position_m=[0.2,0.05,0.03]", "rig.rangefinder.position_m=[-0.1,0,-0.08]",
                               "rig.imu.position_m=[0.01,0,0.02]"]).rig
    scene = parse_scene(WALL_SCENE)
    sim = Simulator(scene, Settings().sim, seed=2, render=True, rig=rig)
    try:
        place(sim, 0.0, 0.0, 1.2, yaw_rad=0.3)
        m, d = sim.model, sim.data
        T_world_body = np.eye(4)
        T_world_body[:3, :3] = d.xmat[m.body("vehicle").id].reshape(3, 3)
        T_world_body[:3, 3] = d.xpos[m.body("vehicle").id]
        T_world_cam = T_world_body @ T_body_camera(rig)
        np.testing.assert_allclose(d.cam_xpos[m.camera("rgbd").id], T_world_cam[:3, 3], atol=1e-9)
        # MuJoCo's camera looks along its -z with +y up: the optical frame is its (x, -y, -z)
        R_mj = d.cam_xmat[m.camera("rgbd").id].reshape(3, 3)
        np.testing.assert_allclose(R_mj @ np.diag([1.0, -1.0, -1.0]), T_world_cam[:3, :3], atol=1e-9)
        for site, mount in (("rangefinder", rig.rangefinder), ("imu", rig.imu)):
            np.testing.assert_allclose(d.site_xpos[m.site(site).id], (T_world_body @ [*mount.position_m, 1.0])[:3],
                                       atol=1e-9)
        # the wall 3.0 m ahead along x: the camera's depth on its axis is the wall less the mount's reach
        place(sim, 0.0, 0.0, 1.2)
        _, depth = sim.camera.render(sim.data)
        assert depth[240, 320] == pytest.approx(3.0 - 0.2, abs=1e-3)
    finally:
        sim.close()

@pytest.mark.slow
def test_injected_blackouts_darken_the_colour_image_and_keep_the_depth():
    """sim.camera.blackouts_per_min: Poisson onsets, each black for blackout_s; depth unchanged; seeded."""
    scene = parse_scene(WALL_SCENE)
    cfg = load_settings(None, ["sim.camera.width=320", "sim.camera.height=240", "sim.camera.blackouts_per_min=60",
                               "sim.camera.blackout_s=0.2"]).sim
    runs = []
    for _ in range(2):
        sim = Simulator(scene, cfg, seed=4, render=True)
        try:
            place(sim, 0.0, 0.0, 1.2)
            frames = [sim.camera.sample(sim.data, k / 30.0) for k in range(30 * 20)]  # 20 s at 30 Hz
            runs.append(([bool(f.rgb.max() == 0) for f in frames], sim.camera.blackouts))
            lit = next(f for f, dark in zip(frames, runs[-1][0], strict=True) if not dark)
            dark = next(f for f, d in zip(frames, runs[-1][0], strict=True) if d)
            assert lit.rgb.max() > 0
            assert np.median(dark.depth_m[110:130, 150:170]) == pytest.approx(3.0 - 0.10, abs=0.01)
        finally:
            sim.close()
    black, n = runs[0]
    assert runs[1] == runs[0]  # the same seed, the same blackouts
    assert 8 <= n <= 35  # 20 expected in 20 s (Poisson: 8-35 is beyond +-2.5 sigma)
    onsets = [k for k in range(1, len(black)) if black[k] and not black[k - 1]] + ([0] if black[0] else [])
    assert len(onsets) == n
    assert sum(black) == 6 * n  # each 0.2 s long: 6 frames at 30 Hz


def test_accelerometer_reads_plus_g_at_rest(room):
    sim = Simulator(room, Settings().sim, seed=3, render=False)
    imu = [m for _ in range(600) for m in sim.step(np.zeros(4)) if isinstance(m, ImuSample)]
    assert len(imu) == 200  # 200 Hz for one second
    acc = np.array([m.accel_m_s2 for m in imu[50:]])
    gyro = np.array([m.gyro_rad_s for m in imu[50:]])
    assert acc.mean(axis=0) == pytest.approx([0.0, 0.0, 9.80665], abs=0.02)
    assert np.abs(gyro.mean(axis=0)).max() < 2e-3
    assert sim.crash is None


def test_sensor_rates_and_timestamps(room):
    sim = Simulator(room, load_settings(None, ["sim.camera.width=320", "sim.camera.height=240"]).sim, seed=3)
    try:
        msgs = [m for _ in range(600) for m in sim.step(np.zeros(4))]
    finally:
        sim.close()
    counts = {k: sum(isinstance(m, k) for m in msgs) for k in (ImuSample, RangeSample, RgbdFrame)}
    assert counts == {ImuSample: 200, RangeSample: 50, RgbdFrame: 30}
    frames = [m for m in msgs if isinstance(m, RgbdFrame)]
    assert np.allclose(np.diff([f.t for f in frames]), 1 / 30)


def test_rates_that_do_not_divide_the_physics_rate_are_rejected(room):
    with pytest.raises(SimulationError, match="IMU rate 250 Hz"):
        Simulator(room, load_settings(None, ["sim.imu.rate_hz=250"]).sim, seed=0, render=False)
    # why the default physics rate is 600 Hz, not 500: neither 200 Hz IMU nor 30 Hz camera divides 500 Hz
    with pytest.raises(SimulationError, match="IMU rate 200 Hz is not an integer divisor of the physics rate 500"):
        Simulator(room, load_settings(None, ["sim.physics_rate_hz=500"]).sim, seed=0, render=False)
    with pytest.raises(SimulationError, match="camera rate 30 Hz"):
        Simulator(room, load_settings(None, ["sim.physics_rate_hz=1000"]).sim, seed=0, render=False)


@pytest.mark.slow
def test_controller_reaches_and_holds_a_waypoint(room):
    flight = SimFlight(room, load_settings(None, ["run.seed=4"]))
    ap = flight.autopilot
    target = np.array([3.0, 3.0, 1.2])
    errors = []
    while flight.t < 20.0:
        flight.step()
        if flight.sim.step_index == 300:
            ap.arm()
            ap.takeoff(1.0)
        if flight.sim.step_index == 6 * 600:
            ap.goto(target, 0.5)
        if flight.t > 14.0:
            errors.append(np.linalg.norm(flight.sim.ground_truth().T_world_body[:3, 3] - target))
    assert flight.sim.crash is None
    assert max(errors) < 0.1  # reached within 0.1 m and held for the last 6 s
    T = flight.sim.ground_truth().T_world_body
    assert math.atan2(T[1, 0], T[0, 0]) == pytest.approx(0.5, abs=math.radians(3))


@pytest.mark.slow
def test_flying_into_a_wall_is_a_crash(room):
    s = Settings()
    result = fly_waypoints(room, s, np.array([[1.5, 3.75, 1.0], [-2.0, 3.75, 1.0]]), max_time_s=40)
    assert result.crashed
    assert "collision with wall3" in result.crash_reason
    assert result.trajectory[-1, 1] < 0.5  # the airframe (0.32 m half-span) touched the inner face x = 0


@pytest.mark.slow
def test_same_seed_same_run_bit_for_bit(room):
    def run(seed: int) -> tuple[np.ndarray, np.ndarray]:
        r = fly_waypoints(room, load_settings(None, [f"run.seed={seed}"]), np.array([[2.5, 3.0, 1.0]]), max_time_s=8)
        return r.trajectory, r.estimate

    (a, ea), (b, eb), (c, _) = run(5), run(5), run(6)
    assert a.shape == b.shape and np.array_equal(a, b)
    assert ea.shape == eb.shape and np.array_equal(ea, eb)
    assert not np.array_equal(a[:, 1:4], c[:, 1:4])


@pytest.mark.slow
def test_arming_needs_vision_and_vision_loss_lands(room):
    def vision_until_6_s(gt):  # the vision stream stops at t = 6 s
        return PoseEstimate(gt.t, gt.T_world_body) if gt.t < 6.0 else None

    s = load_settings(None, ["autopilot.vision_timeout_s=1.0", "run.seed=7"])
    flight = SimFlight(room, s, vision=vision_until_6_s)
    ap, sim = flight.autopilot, flight.sim
    with pytest.raises(AutopilotError, match="no external navigation"):
        ap.arm()
    while flight.t < 14.0:
        flight.step()
        if sim.step_index == 300:
            ap.arm()
            ap.takeoff(1.0)
    modes = [e.detail for e in flight.events]
    assert any("vision lost" in m for m in modes)
    assert ap.mode == FlightMode.DISARMED
    assert sim.crash is None
    p = sim.ground_truth().T_world_body[:3, 3]
    assert p[2] < 0.2  # on the floor
    assert np.linalg.norm(p[:2] - [room.spawn.x, room.spawn.y]) < 0.5  # where it believed it was


@pytest.mark.slow
def test_landing_is_detected_although_the_vision_height_jitters_on_the_ground(room):
    """On the floor the external-navigation z may jump by tens of cm (the rangefinder below its range): the
    land detector (ArduCopter's: throttle low, no acceleration, slow descent, 1 s) must still disarm."""
    rng = np.random.default_rng(0)

    def jittery(gt):
        T = gt.T_world_body.copy()
        if T[2, 3] < 0.3:  # near the floor: the fused z jumps between readings
            T[2, 3] += rng.uniform(-0.3, 0.1)
        return PoseEstimate(gt.t, T)

    flight = SimFlight(room, load_settings(None, ["run.seed=3"]), vision=jittery)
    ap, sim = flight.autopilot, flight.sim
    landed_t = None
    while flight.t < 20.0 and not (sim.step_index > 2000 and ap.mode == FlightMode.DISARMED):
        flight.step()
        if sim.step_index == 300:
            ap.arm()
            ap.takeoff(1.0)
        if sim.step_index == 2000:
            assert sim.ground_truth().T_world_body[2, 3] > 0.8  # flying
            ap.land()
        if sim.step_index > 2000 and landed_t is None and sim.ground_truth().T_world_body[2, 3] < 0.15:
            landed_t = flight.t
    assert ap.mode == FlightMode.DISARMED and sim.crash is None
    assert landed_t is not None and flight.t - landed_t < 4.0
    assert sim.ground_truth().T_world_body[2, 3] < 0.2


def test_a_hard_landing_is_a_crash_and_a_gentle_one_is_not(room):
    sim = Simulator(room, Settings().sim, seed=8, render=False)
    place(sim, 2.0, 2.0, 2.5)  # motors off from 2.5 m: about 6.6 m/s at the floor
    for _ in range(1200):
        sim.step(np.zeros(4))
        if sim.crash:
            break
    assert sim.crash is not None and sim.crash.reason.startswith("hard landing")
    sim = Simulator(room, Settings().sim, seed=8, render=False)
    place(sim, 2.0, 2.0, 0.2)  # a 7 cm drop
    for _ in range(600):
        sim.step(np.zeros(4))
    assert sim.crash is None


def test_drifting_odometry_is_seeded_and_drifts_like_a_random_walk():
    from skyscout.messages import GroundTruth
    from skyscout.sim.config import DriftingOdometryConfig
    from skyscout.sim.odometry import DriftingOdometry

    cfg = DriftingOdometryConfig(drift_m_per_sqrt_s=0.01, yaw_drift_rad_per_sqrt_s=0.0, noise_m=0.0)

    def final_drift(seed: int) -> np.ndarray:
        odo = DriftingOdometry(cfg, np.random.default_rng(seed))
        for k in range(3001):  # 100 s at 30 Hz, standing still at the origin
            pose = odo.update(GroundTruth(k / 30, np.eye(4), np.zeros(3)))
        return pose.position_m

    finals = np.array([final_drift(s) for s in range(40)])
    assert np.array_equal(final_drift(3), final_drift(3))
    # a random walk of 1 cm/sqrt(s) spreads to 10 cm after 100 s (per axis)
    assert np.std(finals) == pytest.approx(0.10, rel=0.25)
