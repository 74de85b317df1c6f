"""Expand a campaign spec into runs and execute them: a local process pool, or a Dask cluster.

Output folder::

    OUT/spec.yaml                 the resolved spec of the last invocation
    OUT/results/<run_id>.json     one result per finished run (ok or failed), written atomically
    OUT/runs/<run_id>/            the run's own files (explore run folder, height trace, run.log)
    OUT/report.html, report.md    the aggregated tables and figures (see report.py)

Run ids and seeds are deterministic (the experiment's id plus the seed), so running the same spec again
skips every run whose result file exists with the same spec hash and runs only the rest; killing the
campaign loses at most the runs in flight.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import logging
import multiprocessing
import os
import time
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path
from typing import Any

from skyscout.campaign.progress import CampaignProgress
from skyscout.campaign.spec import CampaignSpec, Experiment, experiment_overrides, spec_to_yaml
from skyscout.campaign.worker import RunTask, execute, init_pool_worker
from skyscout.errors import ConfigError, InputError
from skyscout.runs import atomic_write

log = logging.getLogger(__name__)

#: metrics keys that depend on the machine (wall clock, memory), not on the seed
MACHINE_KEYS = frozenset({
    "time_ground_ms", "time_height_ms", "time_sample_ms", "time_sample_p99_ms", "block_ms", "block_ms_p95",
    "peak_rss_mb", "cpu_percent", "wall_time_s", "post_flight_s", "run_dir", "cores",
})


def _params(exp: Experiment) -> tuple[tuple[str, Any], ...]:
    if exp.kind == "height-test":
        return (("test", exp.test), ("mode", exp.mode), ("baseline", exp.baseline))
    params: tuple[tuple[str, Any], ...] = (("scene", exp.scene), ("estimator", exp.estimator),
                                           ("use_height", exp.use_height), ("max_time_s", exp.max_time_s),
                                           ("mission_report", exp.mission_report))
    # only when not the default: the simulated-controller runs keep their hashes (finished runs still resume)
    return params if exp.autopilot == "sim" else (*params, ("autopilot", exp.autopilot))


def expand(spec: CampaignSpec, out: Path) -> list[RunTask]:
    """Every run of the spec, in spec order, with its deterministic id, seed and folder."""
    tasks: list[RunTask] = []
    for exp in spec.experiments:
        overrides = tuple(experiment_overrides(spec, exp))
        params = _params(exp)
        for seed in exp.seed_list:
            run_id = f"{exp.ident}--seed{seed:04d}"
            blob = json.dumps({"kind": exp.kind, "params": params, "overrides": overrides, "seed": seed},
                              sort_keys=True, default=str)
            tasks.append(RunTask(run_id=run_id, experiment=exp.ident, kind=exp.kind, seed=seed, params=params,
                                 overrides=overrides, timeout_s=exp.timeout_s, run_dir=str(out / "runs" / run_id),
                                 spec_hash=hashlib.sha256(blob.encode()).hexdigest()[:16]))
    return tasks


class ResultStore:
    """``OUT/results/<run_id>.json``: one file per finished run, each written whole or not at all."""

    def __init__(self, out: Path) -> None:
        self.dir = Path(out) / "results"
        self.dir.mkdir(parents=True, exist_ok=True)

    def path(self, run_id: str) -> Path:
        return self.dir / f"{run_id}.json"

    def load(self, run_id: str) -> dict[str, Any] | None:
        """The stored result, or ``None`` if absent or unreadable (then the run is done again)."""
        p = self.path(run_id)
        try:
            obj = json.loads(p.read_text())
        except FileNotFoundError:
            return None
        except (OSError, ValueError) as exc:
            log.warning("result %s unreadable, the run is done again: %s", p, exc)
            return None
        return obj if isinstance(obj, dict) else None

    def write(self, result: dict[str, Any]) -> Path:
        p = self.path(result["run_id"])
        atomic_write(p, json.dumps(result, indent=1, allow_nan=False) + "\n")
        return p

    def all(self) -> list[dict[str, Any]]:
        out = []
        for p in sorted(self.dir.glob("*.json")):
            r = self.load(p.stem)
            if r is not None:
                out.append(r)
        return out


def pending(tasks: list[RunTask], store: ResultStore, retry_failed: bool = False) -> list[RunTask]:
    """The runs still to do: no result, a result of another spec (hash), or (with ``retry_failed``) failed."""
    todo = []
    for t in tasks:
        r = store.load(t.run_id)
        if r is None or r.get("spec_hash") != t.spec_hash:
            if r is not None:
                log.info("run %s: its stored result is of another spec, done again", t.run_id)
            todo.append(t)
        elif retry_failed and r.get("status") != "ok":
            todo.append(t)
    return todo


def _failed(task: RunTask, error: str) -> dict[str, Any]:
    """The result of a run whose worker itself died (the run could not report)."""
    return {"run_id": task.run_id, "experiment": task.experiment, "kind": task.kind, "seed": task.seed,
            "params": task.param, "overrides": list(task.overrides), "spec_hash": task.spec_hash,
            "status": "failed", "error": error, "traceback": None, "metrics": None, "run_dir": task.run_dir,
            "wall_s": None, "started_utc": None, "finished_utc": None, "host": None, "pid": None}


OnResult = Callable[[dict[str, Any]], None]


def _kill_pool(pool: ProcessPoolExecutor) -> None:
    """Stop the runs in flight now (Ctrl-C): terminate the pool's processes, cancel the queue."""
    for proc in list(getattr(pool, "_processes", {}).values()):  # no public API for this
        proc.terminate()
    pool.shutdown(wait=False, cancel_futures=True)


_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS",
                "NUMBA_NUM_THREADS")


@contextlib.contextmanager
def _threads_per_worker(n: int) -> Iterator[None]:
    """Pool processes inherit the environment: cap each one's BLAS / OpenMP / Numba threads at ``n`` (as
    Dask's nanny does) so that W workers do not each start a thread per core; a user's own setting wins."""
    old = {k: os.environ.get(k) for k in _THREAD_VARS}
    for k in _THREAD_VARS:
        os.environ.setdefault(k, str(n))
    try:
        yield
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def run_local(tasks: list[RunTask], workers: int, on_result: OnResult) -> None:
    """Execute ``tasks`` in a local process pool; ``on_result`` gets each result as it arrives.

    A pool process that dies (segfault, out of memory) breaks the pool: its runs are queued again once in a
    new pool, then recorded as failed."""
    queue, attempts = list(tasks), {t.run_id: 0 for t in tasks}
    ctx = multiprocessing.get_context("spawn")  # no fork of a process with threads (progress bar, logging)
    while queue:
        retry: list[RunTask] = []
        n = max(1, min(workers, len(queue)))
        pool = ProcessPoolExecutor(max_workers=n, mp_context=ctx, initializer=init_pool_worker,
                                   initargs=(os.getpid(),))
        try:
            with _threads_per_worker(max(1, (os.cpu_count() or 1) // n)):  # processes start on submit
                futures: dict[Future, RunTask] = {pool.submit(execute, t): t for t in queue}
            live = set(futures)
            while live:
                finished, live = wait(live, return_when=FIRST_COMPLETED)
                for fut in finished:
                    task = futures[fut]
                    try:
                        on_result(fut.result())
                    except BrokenProcessPool as exc:
                        attempts[task.run_id] += 1
                        if attempts[task.run_id] < 2:
                            retry.append(task)
                        else:
                            on_result(_failed(task, f"worker process died: {exc}"))
        except BaseException:
            _kill_pool(pool)
            raise
        pool.shutdown(wait=True)
        queue = retry


def run_dask(tasks: list[RunTask], scheduler: str, on_result: OnResult) -> None:
    """Execute ``tasks`` on the Dask cluster at ``scheduler`` (``tcp://host:port``).

    The workers need skyscout installed and, for the run folders, the campaign's output folder on a shared
    file system; the results themselves come back to this process, which writes them."""
    try:
        from dask.distributed import Client, as_completed
    except ImportError as exc:
        raise ConfigError("--scheduler needs Dask distributed: pip install 'skyscout[cluster]'") from exc
    try:
        client = Client(scheduler, timeout="20s")
    except (OSError, TimeoutError) as exc:
        raise InputError(f"cannot reach the Dask scheduler at {scheduler}: {exc}") from None
    futures: dict[Any, RunTask] = {}
    try:
        futures = {client.submit(execute, t, key=f"skyscout-run-{t.run_id}-{t.spec_hash}", pure=False): t
                   for t in tasks}
        for fut in as_completed(list(futures)):
            task = futures[fut]
            try:
                result = fut.result()
            except Exception as exc:  # noqa: BLE001 - the worker died (KilledWorker) or the task was lost
                result = _failed(task, f"{type(exc).__name__}: {exc}")
            on_result(result)
            fut.release()
    except BaseException:
        client.cancel(list(futures))
        raise
    finally:
        client.close()


@contextlib.contextmanager
def _exclusive(out: Path) -> Iterator[None]:
    """One campaign process per output folder (two would fly the same runs); released when it exits."""
    with open(out / ".campaign.lock", "w") as fh:
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise InputError(f"another campaign is running in {out}") from None
        yield


def run_campaign(spec: CampaignSpec, out: Path, *, workers: int | None = None, scheduler: str | None = None,
                 retry_failed: bool = False, report: bool = True, tty: bool | None = None) -> dict[str, Any]:
    """Run every missing run of ``spec`` into ``out``; write the report; return the aggregated numbers."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    with _exclusive(out):
        return _run_campaign(spec, out, workers, scheduler, retry_failed, report, tty)


def _run_campaign(spec: CampaignSpec, out: Path, workers: int | None, scheduler: str | None, retry_failed: bool,
                  report: bool, tty: bool | None) -> dict[str, Any]:
    atomic_write(out / "spec.yaml", spec_to_yaml(spec))
    tasks = expand(spec, out)
    store = ResultStore(out)
    todo = pending(tasks, store, retry_failed)
    workers = workers or os.cpu_count() or 1
    log.info("campaign %s: %d runs, %d to do, %s", spec.name, len(tasks), len(todo),
             f"Dask scheduler {scheduler}" if scheduler else f"{min(workers, max(len(todo), 1))} local workers")
    progress = CampaignProgress(len(todo), len(tasks) - len(todo), tty=tty)

    def on_result(result: dict[str, Any]) -> None:
        store.write(result)
        progress.finished(result)

    t0 = time.perf_counter()
    try:
        if todo and scheduler:
            run_dask(todo, scheduler, on_result)
        elif todo:
            run_local(todo, workers, on_result)
    finally:
        progress.close()
    wall_s = time.perf_counter() - t0
    results = [r for r in (store.load(t.run_id) for t in tasks) if r is not None]
    summary: dict[str, Any] = {
        "campaign": spec.name, "out": str(out),
        "runs": {"total": len(tasks), "ran": len(todo), "skipped": len(tasks) - len(todo),
                 "ok": sum(r["status"] == "ok" for r in results),
                 "failed": sum(r["status"] != "ok" for r in results)},
        "wall_s": round(wall_s, 2),
        "executor": f"dask:{scheduler}" if scheduler else f"local:{workers}",
    }
    from skyscout.campaign.report import aggregate, write_report

    summary["tables"] = aggregate(spec, results)
    if report:
        summary.update(write_report(out, spec, results, summary))
    atomic_write(out / "summary.json", json.dumps(summary, indent=1, allow_nan=False) + "\n")
    return summary


def seed_view(results: Iterable[dict[str, Any]]) -> dict[str, Any]:
    """run id -> (status, metrics without the machine-dependent keys): equal for equal seeds anywhere."""
    def strip(m: Any) -> Any:
        return None if m is None else {k: v for k, v in m.items() if k not in MACHINE_KEYS}
    return {r["run_id"]: (r["status"], strip(r["metrics"])) for r in results}
