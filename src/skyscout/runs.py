"""Run folders: ``runs/<name>-<UTC time>/`` with the resolved config, ground truth and an event log.

Files are written so an interrupted run still leaves a readable folder: whole files go through a
temporary file and ``os.replace``; logs are append-only and flushed line by line.
"""

from __future__ import annotations

import datetime as dt
import json
import math
import os
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from skyscout.config import Settings, settings_to_yaml
from skyscout.geometry import matrix_to_quat_wxyz


def atomic_write(path: Path, data: bytes | str) -> None:
    """Write a whole file so readers see either the old or the new content, never half."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "wb") as fh:
        fh.write(data.encode() if isinstance(data, str) else data)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def tum_line(t: float, T_world_body: np.ndarray) -> str:
    """One TUM trajectory line ``t tx ty tz qx qy qz qw``."""
    w, x, y, z = matrix_to_quat_wxyz(T_world_body[:3, :3])
    p = T_world_body[:3, 3]
    return f"{t:.6f} {p[0]:.9f} {p[1]:.9f} {p[2]:.9f} {x:.9f} {y:.9f} {z:.9f} {w:.9f}\n"


class AppendLog:
    """An append-only text log flushed after every line."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._fh: TextIO = open(path, "a", buffering=1)

    def write(self, line: str) -> None:
        self._fh.write(line)

    def close(self) -> None:
        self._fh.close()


def json_safe(obj: Any) -> Any:
    """NaN / inf -> None, NumPy scalars and arrays -> Python, tuples -> lists: what every JSON skyscout writes
    or prints goes through, so strict parsers read it (one convention: a missing figure is null)."""
    if isinstance(obj, dict):
        return {str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return json_safe(obj.tolist())
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


class RunFolder:
    """One run's output folder; ``latest`` in the runs directory points at the newest."""

    def __init__(self, runs_dir: Path, name: str, settings: Settings, now: dt.datetime | None = None) -> None:
        stamp = (now or dt.datetime.now(dt.timezone.utc)).strftime("%Y%m%dT%H%M%SZ")
        runs_dir = Path(runs_dir)
        runs_dir.mkdir(parents=True, exist_ok=True)
        path = runs_dir / f"{name}-{stamp}"
        suffix = 1
        while True:  # mkdir is the atomic test: two runs started in the same second get -1, -2, ...
            try:
                path.mkdir()
                break
            except FileExistsError:
                path = runs_dir / f"{name}-{stamp}-{suffix}"
                suffix += 1
        self.path = path
        atomic_write(path / "config.yaml", settings_to_yaml(settings))
        self.groundtruth = AppendLog(path / "groundtruth.tum")
        self.events = AppendLog(path / "events.jsonl")
        self._link_latest(runs_dir)

    def _link_latest(self, runs_dir: Path) -> None:
        link = runs_dir / "latest"
        tmp = runs_dir / f".latest.{os.getpid()}.{self.path.name}.tmp"  # per process: runs may start together
        if tmp.is_symlink() or tmp.exists():
            tmp.unlink()
        tmp.symlink_to(self.path.name)
        os.replace(tmp, link)

    def event(self, t: float, kind: str, **fields: Any) -> None:
        """Append one event (take-off, crash, mode change, warning) to ``events.jsonl``."""
        self.events.write(json.dumps({"t": round(t, 6), "event": kind, **fields}) + "\n")

    def pose(self, t: float, T_world_body: np.ndarray) -> None:
        self.groundtruth.write(tum_line(t, T_world_body))

    def write_json(self, name: str, obj: Any) -> Path:
        """``obj`` as strict JSON (NaN and infinities as null: ``json_safe``)."""
        path = self.path / name
        atomic_write(path, json.dumps(json_safe(obj), indent=2, allow_nan=False) + "\n")
        return path

    def close(self) -> None:
        self.groundtruth.close()
        self.events.close()
