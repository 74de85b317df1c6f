"""Vision loss in hover on real ArduCopter SITL, through skyscout's own MAVLink path.

You bring the SITL binary (built by hand from ArduPilot's sources; skyscout ships none) and ArduPilot's
``Tools/autotest/default_params/copter.parm``. The script, for each height source asked for:

1. starts SITL in a fresh folder with its own physics (``--model quad``), its MAVLink ports as clients of
   ours on 127.0.0.1, and stops at once if SITL listens on anything but loopback (upstream SITL binds its
   RC input to 0.0.0.0:5501: run the script in a private network namespace then, as its error says);
2. runs ``skyscout autopilot-setup --apply`` (the product command) for that height source, reboots SITL and
   reads the parameters back with ``autopilot-setup`` (all must then say ``change: false``);
3. session 1 on this boot: ``set_origin`` only (it sets the EKF origin), then closes;
4. session 2 on the same boot: ``set_origin`` again (ArduPilot no longer echoes an origin once set),
   readiness, arm, take off to ``--altitude`` (1 m), hover, then a vision blackout of ``--blackout`` s (no pose
   sent), while the true state is read from SITL's SIM_STATE on a second link;
5. prints what ArduPilot did: the seconds to readiness, the failsafe's time after the last pose, the modes,
   the peak true altitude above the take-off point, the horizontal drift, whether it landed and disarmed.

``--scenario land`` stops the poses 0.5 s after LAND is commanded instead (a vehicle still climbing 20 m
above its take-off altitude is disarmed by force and reported).

The poses sent are SITL's true pose (a perfect camera), stamped at 40 Hz, as ``skyscout fly``'s relay sends.

    .venv/bin/python benchmarks/sitl_vision_loss.py --sitl-binary PATH/arducopter \
        --defaults PATH/copter.parm --height-source baro --height-source external_nav
    # an upstream SITL (RC input on 0.0.0.0:5501): in a private network namespace, as root
    unshare -n sh -c 'ip link set lo up && .venv/bin/python benchmarks/sitl_vision_loss.py ...'

"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

from skyscout.autopilot.config import MavlinkConfig  # noqa: E402
from skyscout.autopilot.mavlink import MavlinkAutopilot  # noqa: E402
from skyscout.autopilot.mavlink_frames import T_enu_flu_of  # noqa: E402
from skyscout.geometry import make_T, quat_wxyz_to_matrix  # noqa: E402
from skyscout.messages import PoseEstimate  # noqa: E402

log = logging.getLogger("sitl_vision_loss")
EARTH_R = 6378137.0


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def listening_sockets(pid: int) -> list[str]:
    """``ss`` lines of the sockets process ``pid`` listens on (TCP) or is bound to (UDP)."""
    out = subprocess.run(["ss", "-Htulnp"], capture_output=True, text=True).stdout.splitlines()
    return [line for line in out if f"pid={pid}," in line]


class Truth:
    """SITL's true state (SIM_STATE) on a link of its own, as ENU/FLU relative to the first sample."""

    def __init__(self, url: str) -> None:
        self.conn = mavutil.mavlink_connection(url, source_system=250, source_component=190)
        self.lock = threading.Lock()
        self.T: np.ndarray | None = None
        self.origin: tuple[float, float, float] | None = None
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._loop, daemon=True)
        self.thread.start()

    def _loop(self) -> None:
        next_req = 0.0
        while not self._stop.is_set():
            if time.monotonic() > next_req:
                next_req = time.monotonic() + 2.0
                self.conn.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                                mavutil.mavlink.MAVLINK_MSG_ID_SIM_STATE, 20000, 0, 0, 0, 0, 0)
            m = self.conn.recv_match(type="SIM_STATE", blocking=True, timeout=0.1)
            if m is None:
                continue
            lat, lon, alt = m.lat_int * 1e-7, m.lon_int * 1e-7, m.alt
            if self.origin is None:
                self.origin = (lat, lon, alt)
            lat0, lon0, alt0 = self.origin
            n = math.radians(lat - lat0) * EARTH_R
            e = math.radians(lon - lon0) * EARTH_R * math.cos(math.radians(lat0))
            T_ned_frd = make_T(quat_wxyz_to_matrix(np.array([m.q1, m.q2, m.q3, m.q4])), [n, e, -(alt - alt0)])
            with self.lock:
                self.T = T_enu_flu_of(T_ned_frd)

    def pose(self) -> np.ndarray | None:
        with self.lock:
            return None if self.T is None else self.T.copy()

    def close(self) -> None:
        self._stop.set()
        self.thread.join(2.0)
        self.conn.close()


class Camera:
    """Sends the true pose through the autopilot at 40 Hz until ``running`` is cleared."""

    def __init__(self, ap: MavlinkAutopilot, truth: Truth) -> None:
        self.ap, self.truth = ap, truth
        self.running = threading.Event()
        self.running.set()
        self.last_sent = None
        self._stop = threading.Event()
        self.t0 = time.monotonic()
        self.thread = threading.Thread(target=self._loop, daemon=True)
        self.thread.start()

    def _loop(self) -> None:
        while not self._stop.is_set():
            T = self.truth.pose()
            if T is not None and self.running.is_set():
                self.ap.send_vision_pose(PoseEstimate(time.monotonic() - self.t0, T, 1.0))
                self.last_sent = time.monotonic()
            self._stop.wait(0.025)

    def close(self) -> None:
        self._stop.set()
        self.thread.join(2.0)


def start_sitl(binary: Path, defaults: Path, folder: Path, ports: list[int]) -> subprocess.Popen:
    """SITL with its MAVLink serial ports as UDP clients of ours on 127.0.0.1 (it listens on none of them)."""
    args = [str(binary), "--model", "quad", "--speedup", "1", "--defaults", str(defaults), "-I0"]
    for k, port in enumerate(ports):
        args += [f"--serial{k}", f"udpclient:127.0.0.1:{port}"]
    log.info("SITL: %s", " ".join(args))
    return subprocess.Popen(args, cwd=folder, stdout=open(folder / "sitl.out", "w"), stderr=subprocess.STDOUT)


def reboot(url: str) -> None:
    c = mavutil.mavlink_connection(url, source_system=250, source_component=190)
    c.wait_heartbeat(timeout=10)
    for _ in range(3):
        c.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 0, 1, 0, 0, 0, 0, 0, 0)
        time.sleep(0.3)
    c.close()


def setup(url: str, source: str, apply: bool) -> dict:
    cmd = [str(Path(sys.executable).with_name("skyscout")), "autopilot-setup", "--connect", url, "--json",
           "--set", f"hardware.mavlink.position_source_z={source}", "--set", "rig.camera.position_m=[0,0,0]"]
    res = subprocess.run(cmd + (["--apply"] if apply else []), capture_output=True, text=True, timeout=120)
    if res.returncode != 0:
        raise RuntimeError(f"autopilot-setup failed: {res.stderr[-2000:]}")
    return json.loads(res.stdout.strip().splitlines()[-1])


def run(binary: Path, defaults: Path, source: str, blackout_s: float, hover_s: float, scenario: str,
        altitude_m: float = 1.0) -> dict:
    folder = Path(tempfile.mkdtemp(prefix=f"sitl-{source}-"))
    ports = [free_port() for _ in range(3)]
    urls = [f"udpin:127.0.0.1:{p}" for p in ports]
    proc = start_sitl(binary, defaults, folder, ports)
    out: dict = {"height_source": source, "scenario": scenario, "folder": str(folder)}
    try:
        time.sleep(3.0)
        out["listening"] = listening_sockets(proc.pid)
        # ``ss -Htulnp``: Netid State Recv-Q Send-Q Local Peer Process; the local address must be loopback
        exposed = [line for line in out["listening"] if not line.split()[4].startswith(("127.", "[::1]:"))]
        ifaces = {line.split(":")[0].strip() for line in Path("/proc/net/dev").read_text().splitlines()[2:]}
        private = ifaces <= {"lo"}  # a network namespace with loopback only (/proc/net/dev is per namespace)
        out["private_network_namespace"] = private
        if exposed and not private:  # upstream SITL binds its RC input to 0.0.0.0:5501 (no option for it)
            raise RuntimeError("SITL listens beyond loopback: " + "; ".join(exposed) + ". Run this script inside "
                               "a private network namespace (e.g. `unshare -n sh -c 'ip link set lo up && "
                               "python benchmarks/sitl_vision_loss.py ...'`) or use a SITL whose RC input binds "
                               "127.0.0.1")
        applied = setup(urls[0], source, apply=True)
        out["setup_changed"] = applied["changed"]
        reboot(urls[0])
        time.sleep(8.0)
        back = setup(urls[0], source, apply=False)
        out["after_reboot_still_to_change"] = [r["name"] for r in back["parameters"] if r["change"]]
        cfg = MavlinkConfig(connection=urls[0], position_source_z=source,
                            ready_timeout_s=90.0, land_timeout_s=60.0)
        truth = Truth(urls[1])
        with MavlinkAutopilot(cfg, camera_position_m=(0.0, 0.0, 0.0)) as first:  # session 1: sets the origin
            t0 = time.monotonic()
            first.set_origin()
            out["session1_origin_s"] = round(time.monotonic() - t0, 2)
        with MavlinkAutopilot(cfg) as ap:  # session 2, same boot: the origin exists, ArduPilot stays silent
            cam = Camera(ap, truth)
            t0 = time.monotonic()
            ap.set_origin()
            out["session2_origin_s"] = round(time.monotonic() - t0, 2)
            ap.wait_ready()
            out["ready_after_poses_s"] = round(time.monotonic() - t0, 1)
            out["telemetry_requests"] = ap.stats.telemetry_requests
            ap.arm()
            ap.takeoff(altitude_m)
            deadline = time.monotonic() + 30
            while not ap.at_target(0.2) and time.monotonic() < deadline:
                time.sleep(0.1)
            out["takeoff_reached"] = ap.at_target(0.2)
            out["mode_after_takeoff"] = ap.state().mode.value
            time.sleep(hover_s)
            T = truth.pose()
            z0, xy0 = float(T[2, 3]), T[:2, 3].copy()
            if scenario == "land":  # the poses stop just after LAND was commanded (the fly-away)
                ap.land()
                time.sleep(0.5)
            cam.running.clear()  # the blackout
            t_loss = time.monotonic()
            peak, modes, failsafe_s = z0, [], None
            while time.monotonic() - t_loss < max(blackout_s, 60.0):
                T = truth.pose()
                peak = max(peak, float(T[2, 3]))
                m = ap.mode_name
                if not modes or modes[-1][1] != m:
                    modes.append((round(time.monotonic() - t_loss, 1), m))
                if failsafe_s is None and m == "LAND" and scenario == "hover":
                    failsafe_s = time.monotonic() - t_loss
                if not ap.armed:
                    break
                if time.monotonic() - t_loss >= blackout_s and failsafe_s is None and scenario == "hover":
                    break  # no failsafe within the blackout
                if float(T[2, 3]) > z0 + 20.0:
                    log.error("climbing away (%.1f m): disarming by force", float(T[2, 3]))
                    ap.command(mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196)
                    out["forced_disarm"] = True
                    break
                time.sleep(0.05)
            T = truth.pose()
            out.update(takeoff_altitude_m=round(z0, 2), peak_altitude_m=round(peak, 2),
                       peak_above_takeoff_m=round(peak - z0, 2), modes=modes,
                       failsafe_land_after_s=None if failsafe_s is None else round(failsafe_s, 1),
                       landed_and_disarmed=not ap.armed, final_altitude_m=round(float(T[2, 3]), 2),
                       drift_m=round(float(np.linalg.norm(T[:2, 3] - xy0)), 2),
                       statustexts=[e.detail for e in ap.event_log if e.kind == "statustext"][-12:],
                       ekf_failsafes=ap.stats.ekf_failsafes)
            cam.close()
        truth.close()
    finally:
        proc.terminate()
        try:
            proc.wait(5)
        except subprocess.TimeoutExpired:
            proc.kill()
    shutil.rmtree(folder / "logs", ignore_errors=True)
    return out


def main() -> None:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--sitl-binary", type=Path, default=os.environ.get("SKYSCOUT_SITL_BINARY"))
    p.add_argument("--defaults", type=Path, required=True, help="ArduPilot's copter.parm")
    p.add_argument("--height-source", action="append", choices=["baro", "rangefinder", "external_nav"])
    p.add_argument("--blackout", type=float, default=10.0)
    p.add_argument("--hover", type=float, default=5.0)
    p.add_argument("--altitude", type=float, default=1.0, help="take-off altitude, m")
    p.add_argument("--scenario", choices=["hover", "land"], default="hover",
                   help="the poses stop in hover, or just after LAND is commanded")
    a = p.parse_args()
    if a.sitl_binary is None or not Path(a.sitl_binary).is_file():
        p.error("give --sitl-binary PATH (or SKYSCOUT_SITL_BINARY)")
    results = [run(a.sitl_binary, a.defaults, s, a.blackout, a.hover, a.scenario, a.altitude)
               for s in (a.height_source or ["baro"])]
    print(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
