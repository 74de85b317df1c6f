"""The simulator stepped by ArduPilot SITL's frames (autopilot/ardupilot_sitl.py), against a fake of SITL's side,
and the private network SITL runs in. A real SITL is not built here (docs/hardware.md has the runs)."""

from __future__ import annotations

import json
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest

from skyscout.autopilot.ardupilot_sitl import SitlSource, parameter_file, sitl_binary
from skyscout.autopilot.sitl_json import JsonPhysicsServer, ServoFrame, servo_packet
from skyscout.config import load_settings
from skyscout.errors import AutopilotError, InputError
from skyscout.messages import ImuSample
from skyscout.sim.scene import load_scene
from skyscout.sim.vehicle import rest_height_m


class _Sitl(threading.Thread):
    """SITL's side in lock-step: frame n, then wait for its reply, then frame n + 1; ``pwm(n)`` per frame."""

    def __init__(self, port: int, frames: int, pwm, rate_hz: int = 1200) -> None:
        super().__init__(daemon=True)
        import socket

        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.settimeout(5.0)
        self.port, self.frames, self.pwm, self.rate_hz = port, frames, pwm, rate_hz
        self.replies: list[dict] = []

    def run(self) -> None:
        for n in range(self.frames):
            self.sock.sendto(servo_packet(ServoFrame(self.rate_hz, n, self.pwm(n))), ("127.0.0.1", self.port))
            try:
                text = self.sock.recvfrom(4096)[0].decode()
            except TimeoutError:
                return
            self.replies.append(json.loads(text))
        self.sock.close()


def _source(tmp_path: Path, frames: int, pwm, rate_hz: int = 1200, **kw):
    settings = load_settings(None, ["sim.physics_rate_hz=1200", f"run.runs_dir={tmp_path}"])
    server = JsonPhysicsServer(port=0)
    sitl = _Sitl(server.port, frames, pwm, rate_hz)
    source = SitlSource(load_scene("room"), settings, server, max_time_s=max(frames, 1) / 1200.0, render=False, **kw)
    sitl.start()
    return source, sitl, server


def _fly(tmp_path, frames: int, pwm, rate_hz: int = 1200) -> tuple[list, _Sitl]:
    """Every step of a fake-SITL run of ``frames`` frames, and the fake (with the replies it read)."""
    source, sitl, server = _source(tmp_path, frames, pwm, rate_hz)
    try:
        steps = list(source)
        sitl.join(5.0)
    finally:
        source.close()
        server.close()
    return steps, sitl


def test_at_rest_sitl_is_told_the_vehicle_stands_on_the_floor_and_each_frame_is_one_physics_step(tmp_path) -> None:
    steps, sitl = _fly(tmp_path, 600, lambda n: (1000,) * 16)  # motors off for 0.5 s
    assert len(steps) == 600 == len(sitl.replies) and [s.index for s in steps] == list(range(1, 601))
    assert sum(isinstance(m, ImuSample) for s in steps for m in s.messages) == 100  # 200 Hz for 0.5 s
    last = sitl.replies[-1]
    assert last["timestamp"] == pytest.approx(0.5, abs=1e-9)
    np.testing.assert_allclose(last["imu"]["accel_body"], [0.0, 0.0, -9.81], atol=0.05)  # specific force, FRD
    np.testing.assert_allclose(last["imu"]["gyro"], [0.0, 0.0, 0.0], atol=1e-3)
    np.testing.assert_allclose(last["position"], [0.0, 0.0, -rest_height_m()], atol=0.01)  # from home, NED
    np.testing.assert_allclose(last["velocity"], [0.0, 0.0, 0.0], atol=0.01)
    assert last["rng_1"] == pytest.approx(rest_height_m() - 0.05, abs=0.01)  # the rangefinder is 5 cm lower


def test_full_thrust_climbs_and_the_ccw_motors_yaw_the_vehicle_clockwise(tmp_path) -> None:
    """ArduPilot's BF_X_REV outputs 1 and 4 are the CCW props: more thrust there turns the body clockwise
    seen from above (positive yaw rate about FRD z), as ArduPilot's mixer expects."""
    _, sitl = _fly(tmp_path, 600, lambda n: (1750, 1700, 1700, 1750) + (1000,) * 12)
    last = sitl.replies[-1]
    assert last["position"][2] < -rest_height_m() - 0.05 and last["velocity"][2] < -0.2  # up is -down
    assert last["imu"]["gyro"][2] > 0.05


def test_a_silent_sitl_is_a_clear_error(tmp_path) -> None:
    source, sitl, server = _source(tmp_path, 0, lambda n: (1000,) * 16, frame_timeout_s=0.3)
    try:
        with pytest.raises(AutopilotError, match="no physics frame for 0.3 s"):
            list(source)
    finally:
        source.close()
        server.close()


def test_frames_that_announce_another_rate_still_step_the_physics_once_and_stamp_its_time(tmp_path) -> None:
    """SITL announces 1200 Hz until SIM_RATE_HZ takes over; its clock follows the reply's timestamps."""
    steps, sitl = _fly(tmp_path, 12, lambda n: (1000,) * 16, rate_hz=400)
    assert len(steps) == 12 and [r["timestamp"] for r in sitl.replies] == pytest.approx([k / 1200 for k in
                                                                                         range(1, 13)], abs=1e-6)


def test_the_parameter_file_sets_the_frame_the_rate_and_external_navigation(tmp_path) -> None:
    settings = load_settings(None, ["rig.camera.position_m=[0.12,0,0.02]"])
    text = parameter_file(tmp_path, 1200.0, settings.rig.camera.position_m, "baro").read_text()
    values = dict(line.split() for line in text.splitlines() if line and not line.startswith("#"))
    assert values["FRAME_CLASS"] == "1" and values["FRAME_TYPE"] == "18" and values["SIM_RATE_HZ"] == "1200"
    assert values["EK3_SRC1_POSXY"] == "6" and values["EK3_SRC1_YAW"] == "6" and values["EK3_SRC1_POSZ"] == "1"
    assert values["VISO_POS_X"] == "0.12" and values["VISO_POS_Z"] == "-0.02" and values["GPS1_TYPE"] == "0"


def test_a_missing_sitl_binary_is_a_one_line_error_before_any_run_folder(tmp_path, skyscout_cli,
                                                                           monkeypatch) -> None:
    monkeypatch.delenv("SKYSCOUT_SITL_BINARY", raising=False)
    with pytest.raises(InputError, match="SKYSCOUT_SITL_BINARY"):
        sitl_binary(None)
    (tmp_path / "not-executable").write_text("")
    with pytest.raises(InputError, match="no such executable"):
        sitl_binary(tmp_path / "not-executable")
    res = skyscout_cli("explore", "--autopilot", "ardupilot", "--sitl-binary", str(tmp_path / "arducopter"),
                       "--set", f"run.runs_dir={tmp_path / 'runs'}")
    errors = [line for line in res.stderr.splitlines() if line.startswith("skyscout: error")]
    assert res.returncode == 2 and len(errors) == 1 and "no such executable" in errors[0]
    assert not (tmp_path / "runs").exists()


PRIVATE = """
import json, socket
from skyscout.autopilot.ardupilot_sitl import listening_sockets, network_interfaces, private_network
private_network()
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM); s.bind(("0.0.0.0", 0))
t = socket.socket(); t.bind(("0.0.0.0", 0)); t.listen()
print(json.dumps({"interfaces": network_interfaces(), "listening": listening_sockets(),
                  "port": s.getsockname()[1]}))
"""


def test_sitl_runs_in_a_private_network_with_loopback_only() -> None:
    """What SITL binds to 0.0.0.0 there (its RC input, its JSON socket, serial ports) exists only in a
    namespace whose one interface is loopback: listed, and unreachable from the host's network."""
    res = subprocess.run([sys.executable, "-c", PRIVATE], capture_output=True, text=True, timeout=60)
    if res.returncode != 0 and "cannot make a private network namespace" in res.stderr:
        pytest.skip("this kernel refuses network namespaces to this user")
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout)
    assert out["interfaces"] == ["lo"]
    assert f"udp 0.0.0.0:{out['port']}" in out["listening"]
    assert any(s.startswith("tcp 0.0.0.0:") for s in out["listening"])
    host = subprocess.run(["cat", "/proc/net/udp"], capture_output=True, text=True).stdout
    assert f":{out['port']:04X} " not in host  # not bound in the host's namespace


def test_a_campaign_experiment_can_fly_with_ardupilot_under_its_own_id(tmp_path) -> None:
    from skyscout.campaign.runner import expand
    from skyscout.campaign.spec import parse_spec

    spec = parse_spec({"experiments": [{"kind": "explore", "scene": "room", "runs": 1},
                                       {"kind": "explore", "scene": "room", "runs": 1, "autopilot": "ardupilot"}]})
    sim, ardupilot = expand(spec, tmp_path)
    assert sim.run_id == "explore-room-full--seed0000" and "autopilot" not in dict(sim.params)
    assert ardupilot.run_id == "explore-room-full-ardupilot--seed0000"
    assert dict(ardupilot.params)["autopilot"] == "ardupilot" and ardupilot.spec_hash != sim.spec_hash


def test_a_binary_that_is_not_sitl_is_a_one_line_error_recorded_in_the_run_folder(tmp_path, skyscout_cli) -> None:
    res = skyscout_cli("explore", "--autopilot", "ardupilot", "--sitl-binary", "/bin/true",
                       "--set", f"run.runs_dir={tmp_path / 'runs'}", timeout=120)
    if "cannot make a private network namespace" in res.stderr:
        pytest.skip("this kernel refuses network namespaces to this user")
    errors = [line for line in res.stderr.splitlines() if line.startswith("skyscout: error")]
    assert res.returncode == 2 and len(errors) == 1 and "exited with code 0" in errors[0], res.stderr[-500:]
    events = [json.loads(line) for line in (tmp_path / "runs" / "latest" / "events.jsonl").read_text().splitlines()]
    assert events[-1]["event"] == "error" and "sitl board" in events[-1]["detail"]
