"""One campaign run, executed where a worker is (a local pool process or a Dask worker).

``execute(task)`` never raises for a failure of the run itself: an exception or a timeout becomes a result
with ``status: "failed"`` and the error, so one bad run cannot stop the campaign. The run's own files go to
``task.run_dir`` (wiped first: a run killed in flight left a partial folder there), its log to
``run.log`` in it.
"""

from __future__ import annotations

import contextlib
import ctypes
import datetime as dt
import logging
import os
import shutil
import signal
import socket
import sys
import threading
import time
import traceback
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from skyscout import __version__
from skyscout.config import Settings, load_settings
from skyscout.runs import json_safe

log = logging.getLogger(__name__)

_ISOLATED = False  # True in a local pool process: one run at a time, so stdout/stderr can be redirected


@dataclass(frozen=True)
class RunTask:
    """Everything a worker needs for one run; picklable, immutable."""

    run_id: str
    experiment: str
    kind: str
    seed: int
    params: tuple[tuple[str, Any], ...]  # kind-specific: test/mode/baseline or scene/estimator/use_height/...
    overrides: tuple[str, ...]  # dotted key=value, campaign's then experiment's
    timeout_s: float | None
    run_dir: str  # this run's own folder (artefacts, run.log)
    spec_hash: str  # of everything that changes the result: a finished run is reused only if it matches

    @property
    def param(self) -> dict[str, Any]:
        return dict(self.params)


class RunTimeout(BaseException):
    """Raised inside a run when its wall-clock limit is over (a BaseException so no ``except Exception`` in
    the flown code swallows it; it never leaves ``execute``)."""


def _height_test(task: RunTask, settings: Settings, run_dir: Path) -> dict[str, Any]:
    from skyscout.experiments.height_tests import HEIGHT_TESTS, run_height_flight, summarize

    p = task.param
    height = settings.height.model_copy(update={"mode": p["mode"], "baseline": p["baseline"]})
    run = run_height_flight(HEIGHT_TESTS[p["test"]], task.seed, settings, height)
    row = summarize(p["test"], [run], p["mode"], p["baseline"])
    np.savetxt(run_dir / "trace.csv",
               np.column_stack([run.t, run.height_est_m, run.height_true_m, run.range_m, run.accepted]),
               header="t height_est_m height_true_m range_m accepted", fmt="%.6f")
    row.update(seed=task.seed, samples=len(run.t), takeoff_end_t=run.takeoff_end_t, stats=run.stats,
               crashed=bool(run.crashed), run_dir=str(run_dir))
    return row


def _explore(task: RunTask, settings: Settings, run_dir: Path) -> dict[str, Any]:
    from skyscout.tools.explore import run_explore

    p = task.param
    return run_explore(p["scene"], settings, estimator=p["estimator"], use_height=p["use_height"],
                       max_time_s=p["max_time_s"], report=p["mission_report"],
                       autopilot=p.get("autopilot", "sim"))  # ardupilot: SITL from $SKYSCOUT_SITL_BINARY


#: experiment kind -> the function flying one run of it (the spec's ``kind`` is one of these)
KINDS: dict[str, Callable[[RunTask, Settings, Path], dict[str, Any]]] = {
    "height-test": _height_test,
    "explore": _explore,
}


@contextlib.contextmanager
def _deadline(seconds: float | None) -> Iterator[None]:
    """Raise ``RunTimeout`` in this thread after ``seconds`` of wall time (SIGALRM on the main thread,
    an asynchronous exception on any other, e.g. a Dask worker thread)."""
    if not seconds:
        yield
        return
    if threading.current_thread() is threading.main_thread():
        def on_alarm(signum: int, frame: Any) -> None:
            raise RunTimeout(f"timed out after {seconds:g} s")

        old = signal.signal(signal.SIGALRM, on_alarm)
        signal.setitimer(signal.ITIMER_REAL, seconds)
        try:
            yield
        finally:
            signal.setitimer(signal.ITIMER_REAL, 0.0)
            signal.signal(signal.SIGALRM, old)
        return
    tid, done = threading.get_ident(), threading.Event()

    def fire() -> None:
        if not done.is_set():
            ctypes.pythonapi.PyThreadState_SetAsyncExc(ctypes.c_ulong(tid), ctypes.py_object(RunTimeout))

    timer = threading.Timer(seconds, fire)
    timer.daemon = True
    timer.start()
    try:
        yield
    finally:
        done.set()
        timer.cancel()


class _ThreadFilter(logging.Filter):
    def __init__(self, thread: int) -> None:
        super().__init__()
        self.thread = thread

    def filter(self, record: logging.LogRecord) -> bool:
        return record.thread == self.thread


@contextlib.contextmanager
def _run_log(path: Path) -> Iterator[None]:
    """This thread's log records (and, in a pool process, stdout/stderr) go to ``path``."""
    handler = logging.FileHandler(path)
    handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
    handler.addFilter(_ThreadFilter(threading.get_ident()))
    sky = logging.getLogger("skyscout")
    old_level = sky.level
    if sky.getEffectiveLevel() > logging.INFO:
        sky.setLevel(logging.INFO)
    logging.getLogger().addHandler(handler)
    try:
        if _ISOLATED:
            with open(path, "a", buffering=1) as fh, contextlib.redirect_stdout(fh), contextlib.redirect_stderr(fh):
                yield
        else:
            yield
    finally:
        logging.getLogger().removeHandler(handler)
        handler.close()
        sky.setLevel(old_level)


def _now() -> str:
    return dt.datetime.now(dt.UTC).isoformat(timespec="seconds")


def execute(task: RunTask) -> dict[str, Any]:
    """Fly one run; its result (``status`` ok | failed, ``metrics`` or ``error``) as a JSON-able dict."""
    started, t0 = _now(), time.perf_counter()
    run_dir = Path(task.run_dir)
    if run_dir.exists():
        shutil.rmtree(run_dir)
    run_dir.mkdir(parents=True)
    status, error, tb, metrics = "ok", None, None, None
    with _run_log(run_dir / "run.log"):
        try:
            settings = load_settings(None, [*task.overrides, f"run.seed={task.seed}", f"run.runs_dir={run_dir}"])
            with _deadline(task.timeout_s):
                metrics = KINDS[task.kind](task, settings, run_dir)
        except RunTimeout:
            status, error = "failed", f"timeout: over {task.timeout_s:g} s of wall time"
        except Exception as exc:  # noqa: BLE001 - the run's failure is its result; the campaign goes on
            status, error = "failed", f"{type(exc).__name__}: {exc}"
            tb = traceback.format_exc(limit=8)
            logging.getLogger("skyscout").error("run %s failed:\n%s", task.run_id, tb)
    return json_safe({
        "run_id": task.run_id, "experiment": task.experiment, "kind": task.kind, "seed": task.seed,
        "params": task.param, "overrides": list(task.overrides), "spec_hash": task.spec_hash,
        "status": status, "error": error, "traceback": tb, "metrics": metrics, "run_dir": str(run_dir),
        "wall_s": round(time.perf_counter() - t0, 3), "started_utc": started, "finished_utc": _now(),
        "host": socket.gethostname(), "pid": os.getpid(), "skyscout_version": __version__,
    })


def init_pool_worker(parent_pid: int) -> None:
    """Initializer of a local pool process: die with the parent (Linux), log only into the run logs."""
    global _ISOLATED
    _ISOLATED = True
    if sys.platform.startswith("linux"):
        with contextlib.suppress(OSError, AttributeError):
            libc = ctypes.CDLL("libc.so.6", use_errno=True)
            libc.prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG: a killed campaign leaves no orphan flights
        if os.getppid() != parent_pid:  # the parent died before prctl took effect
            os._exit(1)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle
    root = logging.getLogger()
    for h in list(root.handlers):
        root.removeHandler(h)
    root.addHandler(logging.NullHandler())
    root.setLevel(logging.INFO)
