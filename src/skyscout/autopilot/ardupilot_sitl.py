"""ArduPilot SITL as the simulator's flight controller: MuJoCo is SITL's physics (``--model JSON``).

``SitlSource`` is the loop's sensor source (skyscout.loop): each SITL servo frame sets the MuJoCo vehicle's
motors (``sitl_json.motor_thrusts_n``), steps the physics once, answers SITL with the vehicle's state and
yields the step's sensor messages; SITL and MuJoCo advance in lock-step. ``MavlinkVisionLink`` sends the
NavStack's pose as ODOMETRY through the same ``MavlinkAutopilot`` that flies a real vehicle, whose waits
step the physics (its ``idle`` hook is ``SitlSource.pump``) so a blocking command never stalls SITL.

``SitlProcess`` starts the SITL binary as a child with the package's parameter file (``sitl_copter.parm``
plus the external-navigation set of ``autopilot-setup``) and stops it on every exit path. SITL binds some UDP
sockets to all interfaces (its RC input, its JSON socket) with no option against it, so the run first moves
this process into a private network namespace that has only loopback (``private_network``): nothing SITL or
skyscout opens there can be reached from outside.
"""

from __future__ import annotations

import ctypes
import errno
import fcntl
import logging
import os
import signal
import socket
import struct
import subprocess
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from skyscout.autopilot.params import ardupilot_parameters
from skyscout.autopilot.sitl_json import JsonPhysicsServer, motor_thrusts_n, physics_state
from skyscout.errors import AutopilotError, InputError
from skyscout.loop import SensorStep
from skyscout.messages import GroundTruth, PoseEstimate, RangeSample, RgbdFrame
from skyscout.sim.scene import Scene
from skyscout.sim.world import Simulator

if TYPE_CHECKING:
    from skyscout.config import Settings

log = logging.getLogger(__name__)

SITL_BINARY_ENV = "SKYSCOUT_SITL_BINARY"
_CLONE_NEWNET = 0x40000000
_CLONE_NEWUSER = 0x10000000
_SIOCGIFFLAGS, _SIOCSIFFLAGS, _IFF_UP = 0x8913, 0x8914, 0x1


# --- the private network -----------------------------------------------------------------------------------


def private_network() -> None:
    """Move this process (its calling thread and every thread and child started later) into a new network
    namespace with only loopback, and bring loopback up. As root directly; otherwise through a user namespace.
    AutopilotError when the kernel refuses both (say how to allow it)."""
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.unshare(_CLONE_NEWNET) != 0:
        err = ctypes.get_errno()
        uid, gid = os.getuid(), os.getgid()
        if err != errno.EPERM or libc.unshare(_CLONE_NEWUSER | _CLONE_NEWNET) != 0:
            raise AutopilotError("cannot make a private network namespace for SITL (unshare: "
                                 f"{os.strerror(ctypes.get_errno() or err)}): run as root, or allow unprivileged "
                                 "user namespaces (sysctl kernel.unprivileged_userns_clone=1)")
        Path("/proc/self/setgroups").write_text("deny")
        Path("/proc/self/uid_map").write_text(f"0 {uid} 1")
        Path("/proc/self/gid_map").write_text(f"0 {gid} 1")
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        req = struct.pack("16sH", b"lo", 0)
        flags = struct.unpack("16sH", fcntl.ioctl(s.fileno(), _SIOCGIFFLAGS, req)[:18])[1]
        fcntl.ioctl(s.fileno(), _SIOCSIFFLAGS, struct.pack("16sH", b"lo", flags | _IFF_UP))


def network_interfaces() -> list[str]:
    """The network interfaces of this process's namespace (``/proc/net/dev``)."""
    lines = Path("/proc/net/dev").read_text().splitlines()[2:]
    return sorted(line.split(":")[0].strip() for line in lines)


def listening_sockets() -> list[str]:
    """``proto address:port`` of every listening TCP socket and bound UDP socket in this namespace."""
    out = []
    for proto in ("tcp", "udp", "tcp6", "udp6"):
        path = Path("/proc/net") / proto
        if not path.exists():
            continue
        for line in path.read_text().splitlines()[1:]:
            f = line.split()
            if proto.startswith("tcp") and f[3] != "0A":  # 0A: LISTEN
                continue
            host, port = f[1].split(":")
            if len(host) == 8:
                addr = socket.inet_ntop(socket.AF_INET, bytes.fromhex(host)[::-1])
            else:
                addr = socket.inet_ntop(socket.AF_INET6, b"".join(bytes.fromhex(host[i:i + 8])[::-1]
                                                                  for i in range(0, 32, 8)))
            out.append(f"{proto} {addr}:{int(port, 16)}")
    return sorted(set(out))


# --- the SITL process --------------------------------------------------------------------------------------


def sitl_binary(path: str | Path | None) -> Path:
    """The SITL binary: ``path``, else $SKYSCOUT_SITL_BINARY; InputError when missing or not executable."""
    given = path or os.environ.get(SITL_BINARY_ENV)
    if not given:
        raise InputError(f"--autopilot ardupilot needs the SITL binary: give --sitl-binary PATH or set "
                         f"{SITL_BINARY_ENV} (ArduCopter built for the sitl board, e.g. build/sitl/bin/arducopter)")
    p = Path(given).expanduser()
    if not p.is_file() or not os.access(p, os.X_OK):
        raise InputError(f"SITL binary {p}: no such executable file")
    return p


def parameter_file(folder: Path, physics_rate_hz: float, camera_position_m: tuple[float, float, float],
                   position_source_z: str) -> Path:
    """The run's SITL defaults: the package's ``sitl_copter.parm``, SIM_RATE_HZ = the physics rate, and the
    external-navigation parameters ``autopilot-setup`` writes on a real vehicle."""
    base = resources.files("skyscout.autopilot").joinpath("sitl_copter.parm").read_text()
    lines = [base.rstrip(), f"SIM_RATE_HZ {int(round(physics_rate_hz))}"]
    for p in ardupilot_parameters("ODOMETRY", camera_position_m, position_source_z):  # type: ignore[arg-type]
        lines.append(f"{p.name} {p.value:g}")
    path = folder / "sitl.parm"
    path.write_text("\n".join(lines) + "\n")
    return path


def _die_with_parent() -> None:
    """In the child before exec: killed when skyscout dies, even by SIGKILL (prctl PR_SET_PDEATHSIG)."""
    ctypes.CDLL(None).prctl(1, signal.SIGKILL)  # SIGKILL: SITL ignores SIGTERM


class SitlProcess:
    """ArduCopter SITL as a child process on the JSON physics backend, its MAVLink serial0 a UDP client of
    ``mavlink_port`` on loopback; its output goes to ``folder/sitl.log``."""

    def __init__(self, binary: Path, folder: Path, params: Path, physics_port: int, mavlink_port: int,
                 speedup: float, rate_hz: int) -> None:
        params, folder = params.resolve(), folder.resolve()
        self.binary = binary
        folder.mkdir(parents=True, exist_ok=True)
        self.log_path = folder / "sitl.log"
        cmd = [str(binary), "--model", "JSON:127.0.0.1", "--sim-address", "127.0.0.1",
               "--sim-port-out", str(physics_port), "--speedup", f"{speedup:g}", "--defaults", str(params),
               "--rate", str(rate_hz),
               "-I0", "-w", "--serial0", f"udpclient:127.0.0.1:{mavlink_port}", "--home", "51.4779,-0.0015,0,0"]
        self._log = open(self.log_path, "wb")  # noqa: SIM115 - closed in stop()
        try:
            self.proc = subprocess.Popen(cmd, cwd=folder, stdout=self._log, stderr=subprocess.STDOUT,
                                         stdin=subprocess.DEVNULL, preexec_fn=_die_with_parent)
        except OSError as exc:
            self._log.close()
            raise InputError(f"cannot start SITL {binary}: {exc}") from None
        log.info("SITL started (pid %d): %s", self.proc.pid, " ".join(cmd))

    def check(self) -> None:
        """AutopilotError naming SITL's last output when it has exited."""
        code = self.proc.poll()
        if code is not None:
            tail = self.log_path.read_text(errors="replace")[-600:].strip().replace("\n", " | ")
            raise AutopilotError(f"SITL ({self.binary}) exited with code {code}"
                                 + (f": {tail}" if tail else " and printed nothing")
                                 + ": is it ArduCopter built for the sitl board (build/sitl/bin/arducopter)?")

    def stop(self) -> None:
        if self.proc.poll() is None:  # SITL keeps nothing worth a graceful stop (it ignored SIGTERM for > 5 s)
            self.proc.terminate()
            try:
                self.proc.wait(0.5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5.0)
        self._log.close()


# --- the loop's parts --------------------------------------------------------------------------------------


class SitlSource:
    """The simulator stepped by SITL's frames, as a ``SensorSource``: one step per frame until ``max_time_s``;
    it stops after a crash. ``pump`` steps one frame while the loop waits for the autopilot (kept, yielded
    next). ``frame_timeout_s`` without a frame (wall clock) is an AutopilotError."""

    def __init__(self, scene: Scene, settings: Settings, server: JsonPhysicsServer, max_time_s: float, *,
                 render: bool = True, thrust_expo: float = 0.0, frame_timeout_s: float = 10.0,
                 check: Callable[[], None] | None = None, truth_every: int = 1) -> None:
        self.settings = settings
        self.sim = Simulator(scene, settings.sim, settings.run.seed, render=render, rig=settings.rig)
        self.server, self.max_time_s = server, max_time_s
        self.thrust_expo, self.frame_timeout_s = thrust_expo, frame_timeout_s
        self._check = check
        self.truth_every = max(1, truth_every)  # steps with the truth as a record (the vision link's rate)
        self.home_enu_m = np.array([scene.spawn.x, scene.spawn.y, 0.0])  # SITL's home: the take-off point
        self._pending: deque[SensorStep] = deque()
        self._gt: GroundTruth | None = None
        self._rate_noted = False
        self._range_m: float | None = None
        self.pumped = 0

    @property
    def t(self) -> float:
        return self.sim.t

    def _frame(self, timeout_s: float) -> SensorStep | None:
        frame = self.server.receive(timeout_s)
        if frame is None:
            return None
        rate = self.settings.sim.physics_rate_hz
        if abs(frame.frame_rate_hz - rate) > 0.5 and not self._rate_noted:
            # SITL's clock follows the reply's timestamps (SIM_JSON: deltat), so its frames are one physics step
            # whatever they say; SITL reports its built-in 1200 Hz for a while before SIM_RATE_HZ takes over
            self._rate_noted = True
            log.info("SITL frames say %d Hz; the physics steps at %g Hz (SITL's clock follows the physics time)",
                     frame.frame_rate_hz, rate)
        v = self.settings.sim.vehicle
        sim = self.sim
        msgs = sim.step(motor_thrusts_n(frame.pwm_us, v.max_thrust_per_motor_n, self.thrust_expo))
        d = sim.data
        gyro, accel = sim.imu.true_values(d)
        if self._range_m is None or any(isinstance(m, RangeSample) for m in msgs):
            self._range_m = sim.rangefinder.true_range_m(d)  # at the rangefinder's own rate, held between
        self.server.reply(physics_state(sim.t, d.qpos[:3], d.qpos[3:7], d.qvel[:3], gyro, accel,
                                             self.home_enu_m, self._range_m))
        # the truth as a record only where it is used: camera frames (the take-off pose, the groundtruth
        # estimator) and vision steps; ``truth()`` makes it on demand otherwise
        self._gt = None
        if sim.step_index % self.truth_every == 0 or any(isinstance(m, RgbdFrame) for m in msgs):
            self._gt = sim.ground_truth()
        return SensorStep(sim.t, sim.step_index, tuple(msgs), self._gt)

    def pump(self) -> None:
        """One physics frame if SITL sent one within 2 ms (MavlinkAutopilot's idle hook)."""
        step = self._frame(0.002)
        if step is not None:
            self._pending.append(step)
            self.pumped += 1
        elif self._check is not None:
            self._check()

    def __iter__(self) -> Iterator[SensorStep]:
        while self.sim.t < self.max_time_s:
            if self._pending:
                yield self._pending.popleft()
                continue
            step = self._frame(self.frame_timeout_s)
            if step is None:
                if self._check is not None:
                    self._check()
                raise AutopilotError(f"SITL sent no physics frame for {self.frame_timeout_s:g} s")
            yield step

    def truth(self) -> GroundTruth:
        if self._gt is None or self._gt.t != self.sim.t:
            self._gt = self.sim.ground_truth()
        return self._gt

    @property
    def stopped(self) -> str | None:
        crash = self.sim.crash
        return None if crash is None else f"crash: {crash.reason}"

    def close(self) -> None:
        self.sim.close()


class MavlinkVisionLink:
    """The vision link to ArduPilot: on every ``every``-th step (the camera rate) ``vision(step)`` (the
    NavStack's pose, or the truth for the groundtruth estimator; None is never sent) as ODOMETRY."""

    def __init__(self, autopilot: object, every: int, vision: Callable[[SensorStep], PoseEstimate | None]) -> None:
        self.ap, self.every, self.vision = autopilot, every, vision

    def send(self, step: SensorStep, stack: object) -> None:
        if step.index % self.every:
            return
        pose = self.vision(step)
        if pose is not None:
            self.ap.send_vision_pose(pose)  # type: ignore[attr-defined]


@dataclass
class SitlFlight:
    """A running SITL flight: the loop's source and vision link, the MavlinkAutopilot the mission commands."""

    source: SitlSource
    link: MavlinkVisionLink
    autopilot: Any  # MavlinkAutopilot
    process: SitlProcess
    server: JsonPhysicsServer
    interfaces: list[str]
    listening: list[str] | None = None

    def close(self) -> None:
        """Stop everything (the listening sockets are noted first: SITL's and skyscout's, for the metrics)."""
        self.listening = listening_sockets()
        self.autopilot.close()
        self.process.stop()
        self.source.close()
        self.server.close()

    def metrics(self) -> dict[str, Any]:
        """What an ArduPilot run adds to metrics.json."""
        st = self.autopilot.stats
        texts = [e.detail for e in self.autopilot.event_log if e.kind == "statustext"]
        return {"autopilot": "ardupilot", "ekf_failsafes": st.ekf_failsafes,
                "ekf_lane_switches": sum("lane switch" in t.lower() for t in texts),
                "statustexts": st.statustexts, "vision_losses": st.vision_losses, "link_losses": st.link_losses,
                "sitl_frames": self.server.frames, "sitl_frames_resent": self.server.resent,
                "sitl_restarts": self.server.restarts, "frames_stepped_while_waiting": self.source.pumped,
                "network_interfaces": self.interfaces, "listening_sockets": self.listening}


def start_sitl_flight(scene: Scene, settings: Settings, folder: Path, max_time_s: float, binary: Path | None,
                      vision: Callable[[SensorStep], PoseEstimate | None], *, render: bool = True) -> SitlFlight:
    """Private network, the physics server, SITL (``binary`` or $SKYSCOUT_SITL_BINARY) with the run's parameter
    file in ``folder``, the simulator stepped by SITL, the MAVLink link connected and the EKF origin set.
    ``settings.sim.physics_rate_hz`` must be SITL's frame rate (``hardware.sitl.rate_hz``)."""
    from skyscout.autopilot.mavlink import MavlinkAutopilot

    path = sitl_binary(binary)
    private_network()  # SITL binds sockets to all interfaces: give it (and us) loopback only
    server = JsonPhysicsServer(port=0)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        mav_port = probe.getsockname()[1]
    hw = settings.hardware
    params = parameter_file(folder, settings.sim.physics_rate_hz, settings.rig.camera.position_m,
                            hw.mavlink.position_source_z)
    rate = int(round(settings.sim.physics_rate_hz))
    proc = SitlProcess(path, folder / "sitl", params, server.port, mav_port, hw.sitl.speedup, rate)
    every = max(1, round(settings.sim.physics_rate_hz / settings.sim.camera.rate_hz))
    source = SitlSource(scene, settings, server, max_time_s, render=render, check=proc.check, truth_every=every)
    mav_cfg = hw.mavlink.model_copy(update={"connection": f"udpin:127.0.0.1:{mav_port}"})
    try:
        ap = MavlinkAutopilot(mav_cfg, clock=lambda: source.t, camera_position_m=settings.rig.camera.position_m,
                              idle=source.pump)
        ap.set_origin()
    except BaseException:
        proc.stop()
        source.close()
        server.close()
        raise
    return SitlFlight(source, MavlinkVisionLink(ap, every, vision), ap, proc, server, network_interfaces())
