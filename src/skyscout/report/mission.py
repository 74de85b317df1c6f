"""The exploration mission report: one self-contained ``report.html`` per run folder (§5.1).

``write_mission_report(run_dir)`` reads the files the exploration runner (``skyscout explore``) leaves in
a run folder and writes ``run_dir/report.html``: every figure is a PNG embedded as base64, there are no
external assets, so the file can be mailed or archived on its own.

Sections (dissertation figure numbers in brackets):

(a) the final 2-D map beside the ground-truth map, same world extent, three-valued colours;
(b) the flown path, true and estimated, over the final map with the chosen frontier goals numbered in
    order and the waypoints (Figures 35-36);
(c) the per-block compute time over the flight (Figure 31) and a median / p95 / max table;
(d) the §5.1 metrics beside the dissertation's published values and our targets;
(e) the mission phases timeline.

Input files (all but ``metrics.json`` optional; a missing or unreadable optional file turns its section
into "not available", it never aborts the report):

``metrics.json`` (required), ``trajectory.csv`` (t, x/y/z/yaw true and estimated; estimate cells may be
empty), ``goals.jsonl``, ``waypoints.csv``, ``timings.csv`` (t, block, ms), ``map.yaml`` + ``.pgm`` and
``groundtruth_map.yaml`` + ``.pgm`` (ROS map_server), ``events.jsonl`` (``phase`` events carry ``phase``).
"""

from __future__ import annotations

import base64
import datetime as dt
import html
import io
import json
import logging
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.colors import ListedColormap
from matplotlib.patches import Patch

from skyscout.errors import InputError
from skyscout.report import lookup
from skyscout.runs import atomic_write
from skyscout.slam.mapping import CellState, OccupancyGrid2D, load_map_server

log = logging.getLogger(__name__)

__all__ = ["MissionData", "load_mission", "metrics_rows", "write_mission_report"]

REPORT_NAME = "report.html"
NOT_AVAILABLE = "not available"

# §5.1 of the dissertation (published values) and skyscout's targets (docs/design.md).
DISSERTATION: dict[str, dict[str, Any]] = {
    "room": {"exploration_time_s": 164.8, "complete_runs": "20/30 runs",
             "rmse_cm": {"x": 16.8, "y": 9.1, "z": 4.6}, "rmse_deg": {"yaw": 2.77}},
    "lshape": {"exploration_time_s": 889.2, "complete_runs": "28/30 runs"},
}
TARGETS: dict[str, dict[str, float]] = {"exploration_time_s": {"room": 120.0, "lshape": 600.0},
           "rmse_cm": {"x": 5.0, "y": 5.0, "z": 3.0}, "rmse_deg": {"yaw": 1.0}}
# block name in block_ms -> (label, dissertation value, target ms)
BLOCK_ANCHORS: dict[str, tuple[str, str, float | None]] = {
    "vff": ("VFF planner", "30 ms", 1.0),
    "fusion": ("data fusion", "2 ms", 0.2),
    "frontiers": ("WFD frontiers", '"fast"', 5.0),
}

_MAP_CMAP = ListedColormap([(0.78, 0.78, 0.78), (1.0, 1.0, 1.0), (0.0, 0.0, 0.0)])  # unknown, free, occupied
_PHASE_COLOURS = {"takeoff": "tab:green", "spin": "tab:purple", "explore": "tab:blue", "return": "tab:orange",
                  "land": "tab:red", "done": "tab:gray"}
_GOAL_COLOURS = ("tab:purple", "gold", "tab:brown", "tab:pink", "tab:olive", "tab:cyan", "tab:gray")
_TRAJ_COLUMNS = ("t", "x_true", "y_true", "z_true", "yaw_true", "x_est", "y_est", "z_est", "yaw_est")
_WAYPOINT_COLUMNS = ("t", "x", "y", "z", "yaw")
_MAX_TABLE_ROWS = 400
_MPL_VERSION = tuple(int(p) for p in matplotlib.__version__.split(".")[:2] if p.isdigit())


# --------------------------------------------------------------------------------------------- input


@dataclass
class MissionData:
    """Everything read from one run folder; ``None`` for an optional file that is absent or unreadable
    (the reason is in ``missing``)."""

    run_dir: Path
    metrics: dict[str, Any]
    trajectory: dict[str, np.ndarray] | None = None   # column name -> (N,) float, NaN for empty cells
    goals: list[dict[str, Any]] | None = None
    waypoints: dict[str, Any] | None = None           # t/x/y/z/yaw -> (N,) float, "status" -> list[str]
    timings: dict[str, tuple[np.ndarray, np.ndarray]] | None = None  # block -> (t, ms), in file order
    grid: OccupancyGrid2D | None = None
    groundtruth: OccupancyGrid2D | None = None
    events: list[dict[str, Any]] | None = None
    missing: dict[str, str] = field(default_factory=dict)  # file name -> why it is not available


def _float(v: str) -> float:
    v = v.strip()
    return float(v) if v else math.nan


def _read_csv_columns(path: Path, numeric: tuple[str, ...], text: tuple[str, ...] = ()) -> dict[str, Any]:
    """A header CSV -> columns; ``numeric`` columns as float arrays (empty -> NaN), ``text`` as str lists.

    Malformed rows (wrong field count, unparsable numbers) are skipped with one warning."""
    lines = path.read_text().splitlines()
    if not lines:
        raise InputError(f"{path.name} is empty")
    header = [h.strip() for h in lines[0].split(",")]
    absent = [c for c in numeric + text if c not in header]
    if absent:
        raise InputError(f"{path.name}: header lacks {', '.join(absent)}")
    ni = [header.index(c) for c in numeric]
    ti = [header.index(c) for c in text]
    body = [line for line in lines[1:] if line.strip()]
    n = len(header)
    try:  # fast path: one split of the whole text, columns through NumPy's C string-to-float conversion
        if not all(line.count(",") == n - 1 for line in body):
            raise ValueError("ragged rows")
        table = np.array(",".join(body).split(",") if body else [], dtype=str).reshape(len(body), n)
        out: dict[str, Any] = {}
        for c, i in zip(numeric, ni, strict=True):
            col = np.char.strip(table[:, i])
            col[col == ""] = "nan"
            out[c] = col.astype(np.float64)
        for c, i in zip(text, ti, strict=True):
            out[c] = np.char.strip(table[:, i]).tolist()
        bad = 0
    except ValueError:  # a ragged row or an unparsable number: row by row, skipping the bad rows
        fields = [line.split(",") for line in body]
        good = [f for f in fields if len(f) == n]
        bad = len(fields) - len(good)
        rows: list[list[float]] = []
        texts: list[list[str]] = []
        for parts in good:
            try:
                rows.append([_float(parts[i]) for i in ni])
            except ValueError:
                bad += 1
                continue
            texts.append([parts[i].strip() for i in ti])
        arr = np.asarray(rows, dtype=np.float64).reshape(-1, len(numeric))
        out = {c: arr[:, k] for k, c in enumerate(numeric)}
        for k, c in enumerate(text):
            out[c] = [r[k] for r in texts]
    if bad:
        log.warning("%s: skipped %d malformed rows", path.name, bad)
    return out


def _read_jsonl(path: Path) -> list[dict[str, Any]]:
    out: list[dict[str, Any]] = []
    bad = 0
    for line in path.read_text().splitlines():
        if not line.strip():
            continue
        try:
            obj = json.loads(line)
        except json.JSONDecodeError:
            bad += 1
            continue
        if isinstance(obj, dict):
            out.append(obj)
        else:
            bad += 1
    if bad:
        log.warning("%s: skipped %d malformed lines", path.name, bad)
    return out


def _read_timings(path: Path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    cols = _read_csv_columns(path, ("t", "ms"), ("block",))
    t, ms, blocks = cols["t"], cols["ms"], np.asarray(cols["block"], dtype=str)
    out: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    if len(blocks) == 0:
        return out
    names, inverse = np.unique(blocks, return_inverse=True)
    for k, name in enumerate(names):
        sel = inverse == k
        out[str(name)] = (t[sel], ms[sel])
    return out


def _read_trajectory(path: Path) -> dict[str, np.ndarray]:
    cols = _read_csv_columns(path, _TRAJ_COLUMNS)
    order = np.argsort(cols["t"], kind="stable")
    return {k: v[order] for k, v in cols.items()}


def load_mission(run_dir: Path) -> MissionData:
    """Read a run folder. ``metrics.json`` must exist and hold a JSON object (else ``InputError``)."""
    run_dir = Path(run_dir)
    mpath = run_dir / "metrics.json"
    if not mpath.is_file():
        raise InputError(f"mission report: {mpath} not found (is {run_dir} an exploration run folder?)")
    try:
        metrics = json.loads(mpath.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"mission report: cannot read {mpath}: {exc}") from exc
    if not isinstance(metrics, dict):
        raise InputError(f"mission report: {mpath} must hold a JSON object, got {type(metrics).__name__}")
    data = MissionData(run_dir=run_dir, metrics=metrics)

    readers: list[tuple[str, str, Callable[[Path], Any]]] = [
        ("trajectory", "trajectory.csv", _read_trajectory),
        ("goals", "goals.jsonl", _read_jsonl),
        ("waypoints", "waypoints.csv", lambda p: _read_csv_columns(p, _WAYPOINT_COLUMNS, ("status",))),
        ("timings", "timings.csv", _read_timings),
        ("grid", "map.yaml", load_map_server),
        ("groundtruth", "groundtruth_map.yaml", load_map_server),
        ("events", "events.jsonl", _read_jsonl),
    ]
    for attr, name, reader in readers:
        path = run_dir / name
        if not path.is_file():
            data.missing[name] = "file missing"
            continue
        try:
            setattr(data, attr, reader(path))
        except (OSError, UnicodeDecodeError, ValueError, InputError) as exc:
            log.warning("mission report: %s unreadable, its section is left out: %s", path, exc)
            data.missing[name] = f"unreadable: {exc}"
    return data


# ------------------------------------------------------------------------------------------ figures


def _png(fig: plt.Figure) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", bbox_inches="tight", pad_inches=0.08)
    plt.close(fig)
    return base64.b64encode(buf.getvalue()).decode("ascii")


def _img(b64: str, alt: str) -> str:
    return f'<img alt="{html.escape(alt)}" src="data:image/png;base64,{b64}">'


def _grid_extent(g: OccupancyGrid2D) -> tuple[float, float, float, float]:
    h, w = g.shape
    x0, y0 = g.origin_xy_m
    return (x0, x0 + w * g.resolution_m, y0, y0 + h * g.resolution_m)


def _draw_grid(ax: plt.Axes, g: OccupancyGrid2D) -> None:
    idx = np.zeros(g.shape, dtype=np.uint8)
    idx[g.data == CellState.FREE] = 1
    idx[g.data == CellState.OCCUPIED] = 2
    ax.imshow(idx, cmap=_MAP_CMAP, vmin=0, vmax=2, origin="lower", extent=_grid_extent(g),
              interpolation="nearest")


def _union_extent(grids: list[OccupancyGrid2D]) -> tuple[float, float, float, float]:
    ex = np.array([_grid_extent(g) for g in grids])
    return (float(ex[:, 0].min()), float(ex[:, 1].max()), float(ex[:, 2].min()), float(ex[:, 3].max()))


_MAP_LEGEND = [Patch(facecolor=_MAP_CMAP(0), edgecolor="k", lw=0.5, label="unknown"),
               Patch(facecolor=_MAP_CMAP(1), edgecolor="k", lw=0.5, label="free"),
               Patch(facecolor=_MAP_CMAP(2), edgecolor="k", lw=0.5, label="occupied")]


def figure_maps(data: MissionData) -> str:
    """(a) final map | ground truth, shared world extent."""
    panels = [(g, title) for g, title in ((data.grid, "final map"), (data.groundtruth, "ground truth at flight height"))
              if g is not None]
    ext = _union_extent([g for g, _ in panels])
    fig, axes = plt.subplots(1, len(panels), figsize=(5.5 * len(panels), 5.5), dpi=100, squeeze=False,
                             sharex=True, sharey=True)
    for ax, (g, title) in zip(axes[0], panels, strict=True):
        _draw_grid(ax, g)
        c = g.counts()
        ax.set_title(f"{title}\n{g.shape[1]}x{g.shape[0]} cells at {100 * g.resolution_m:.0f} cm, "
                     f"{c['occupied']} occupied / {c['free']} free", fontsize=9)
        ax.set_xlim(ext[0], ext[1])
        ax.set_ylim(ext[2], ext[3])
        ax.set_aspect("equal")
        ax.set_xlabel("x [m] (ENU)")
    axes[0][0].set_ylabel("y [m]")
    axes[0][-1].legend(handles=_MAP_LEGEND, loc="upper right", fontsize=8, framealpha=0.85)
    fig.tight_layout()
    return _png(fig)


def _goal_xy(goal: dict[str, Any]) -> tuple[float, float] | None:
    xy = goal.get("goal_xy")
    try:
        x, y = float(xy[0]), float(xy[1])  # type: ignore[index]
    except (TypeError, ValueError, IndexError, KeyError):
        return None
    return (x, y) if math.isfinite(x) and math.isfinite(y) else None


def _sorted_goals(goals: list[dict[str, Any]]) -> list[dict[str, Any]]:
    def key(g: dict[str, Any]) -> float:
        try:
            return float(g.get("t", math.inf))
        except (TypeError, ValueError):
            return math.inf
    return sorted(goals, key=key)


def figure_path(data: MissionData) -> str:
    """(b) true and estimated path over the final map, numbered goals, waypoints (Figures 35-36)."""
    fig, ax = plt.subplots(figsize=(7.5, 7.5), dpi=100)
    background = data.grid if data.grid is not None else data.groundtruth
    if background is not None:
        _draw_grid(ax, background)
    tr = data.trajectory
    if tr is not None and len(tr["t"]):
        ax.plot(tr["x_true"], tr["y_true"], "-", color="tab:blue", lw=1.4, label="ground truth")
        if np.isfinite(tr["x_est"]).any():
            ax.plot(tr["x_est"], tr["y_est"], "--", color="tab:orange", lw=1.0, label="estimate")
        ax.plot(tr["x_true"][0], tr["y_true"][0], "^", color="tab:green", ms=10, mec="k", label="take-off")
    wp = data.waypoints
    if wp is not None and len(wp["t"]):
        ax.plot(wp["x"], wp["y"], ".", color="tab:red", ms=4, alpha=0.7, label="waypoints")
    if data.goals:
        outcomes: dict[str, str] = {}
        palette = _GOAL_COLOURS
        for n, goal in enumerate(_sorted_goals(data.goals), start=1):
            xy = _goal_xy(goal)
            if xy is None:
                continue
            outcome = str(goal.get("outcome", "?"))
            first = outcome not in outcomes
            colour = outcomes.setdefault(outcome, palette[len(outcomes) % len(palette)])
            ax.plot(*xy, "*", color=colour, ms=13, mec="k", mew=0.6, label=f"goal: {outcome}" if first else None)
            ax.annotate(str(n), xy, xytext=(5, 5), textcoords="offset points", fontsize=9, fontweight="bold",
                        color="k", bbox={"boxstyle": "round,pad=0.15", "fc": "white", "ec": colour, "alpha": 0.85})
    ax.set_xlabel("x [m] (ENU)")
    ax.set_ylabel("y [m]")
    ax.set_aspect("equal")
    ax.set_title("flown path, frontier goals in order and waypoints", fontsize=10)
    handles, _ = ax.get_legend_handles_labels()
    if handles:
        ax.legend(loc="best", fontsize=8, framealpha=0.85)
    fig.tight_layout()
    return _png(fig)


def _binned(t: np.ndarray, ms: np.ndarray, bins: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per time bin: centre, median, max (NaN where empty) — keeps a 10-minute flight's plot light."""
    idx = np.clip(np.searchsorted(bins, t, side="right") - 1, 0, len(bins) - 2)
    order = np.argsort(idx, kind="stable")
    idx_s, ms_s = idx[order], ms[order]
    starts = np.searchsorted(idx_s, np.arange(len(bins) - 1))
    ends = np.searchsorted(idx_s, np.arange(len(bins) - 1), side="right")
    med = np.full(len(bins) - 1, np.nan)
    mx = np.full(len(bins) - 1, np.nan)
    for k in np.flatnonzero(ends > starts):
        chunk = ms_s[starts[k]:ends[k]]
        med[k] = np.median(chunk)
        mx[k] = chunk.max()
    return 0.5 * (bins[:-1] + bins[1:]), med, mx


def timing_stats(timings: dict[str, tuple[np.ndarray, np.ndarray]]) -> list[dict[str, Any]]:
    """Per block: calls, median, p95, max, mean (ms), sorted by median, slowest first."""
    rows = []
    for block, (_, ms) in timings.items():
        ms = ms[np.isfinite(ms)]
        if not len(ms):
            continue
        rows.append({"block": block, "calls": len(ms), "median": float(np.median(ms)),
                     "p95": float(np.percentile(ms, 95)), "max": float(ms.max()), "mean": float(ms.mean())})
    return sorted(rows, key=lambda r: -r["median"])


def figure_timings(timings: dict[str, tuple[np.ndarray, np.ndarray]], stats: list[dict[str, Any]]) -> str:
    """(c) Figure 31: compute time per block over the flight (binned median, max) and a box plot."""
    blocks = [r["block"] for r in stats]
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(12, 4.8), dpi=100, gridspec_kw={"width_ratios": [2.2, 1]})
    all_t = np.concatenate([timings[b][0] for b in blocks])
    all_t = all_t[np.isfinite(all_t)]
    t0, t1 = (float(all_t.min()), float(all_t.max())) if len(all_t) else (0.0, 1.0)
    bins = np.linspace(t0, t1 if t1 > t0 else t0 + 1.0, 201)
    cycle = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    positive = []
    for k, b in enumerate(blocks):
        t, ms = timings[b]
        ok = np.isfinite(t) & np.isfinite(ms)
        centre, med, mx = _binned(t[ok], ms[ok], bins)
        colour = cycle[k % len(cycle)]
        ax1.plot(centre, med, "-", color=colour, lw=1.3, label=b)
        ax1.plot(centre, mx, "-", color=colour, lw=0.5, alpha=0.45)
        positive.append(ms[ok][ms[ok] > 0])
    ax1.set_xlabel("time [s]")
    ax1.set_ylabel("compute time [ms]  (thick: median per bin, thin: max)")
    if any(len(p) for p in positive):
        ax1.set_yscale("log")
    ax1.legend(loc="upper right", fontsize=7, ncol=2, framealpha=0.85)
    ax1.set_title("compute time per block over the flight (Figure 31)", fontsize=10)
    data = [p if len(p) else np.array([np.nan]) for p in positive]
    horizontal = {"orientation": "horizontal"} if _MPL_VERSION >= (3, 10) else {"vert": False}
    ax2.boxplot(data, showfliers=False, whis=(5, 95), **horizontal)
    ax2.set_yticks(range(1, len(blocks) + 1), blocks, fontsize=8)
    if any(len(p) for p in positive):
        ax2.set_xscale("log")
    ax2.invert_yaxis()
    ax2.set_xlabel("compute time [ms] (box: quartiles, whiskers: p5-p95)")
    fig.tight_layout()
    return _png(fig)


def phase_spans(events: list[dict[str, Any]], t_end: float | None) -> list[tuple[str, float, float]]:
    """``phase`` events -> (phase, start, end); a phase ends where the next begins, the last at ``t_end``
    (the end of the flight; for the last phase ``done`` the span is zero-length)."""
    marks: list[tuple[float, str]] = []
    for e in events:
        if e.get("event") != "phase":
            continue
        try:
            marks.append((float(e["t"]), str(e.get("phase", "?"))))
        except (KeyError, TypeError, ValueError):
            continue
    marks.sort(key=lambda m: m[0])
    spans = []
    for k, (t, phase) in enumerate(marks):
        if k + 1 < len(marks):
            end = marks[k + 1][0]
        elif phase == "done" or t_end is None:
            end = t
        else:
            end = max(t, t_end)
        spans.append((phase, t, end))
    return spans


def figure_phases(spans: list[tuple[str, float, float]], others: list[tuple[float, str]]) -> str:
    """(e) the mission phases as coloured bars, other events as ticks below."""
    fig, ax = plt.subplots(figsize=(12, 2.4 if others else 1.8), dpi=100)
    for phase, t0, t1 in spans:
        colour = _PHASE_COLOURS.get(phase, "tab:olive")
        width = max(t1 - t0, 1e-9)
        ax.broken_barh([(t0, width)], (1.0, 0.8), facecolors=colour, edgecolor="k", lw=0.5)
        if t1 <= t0:  # an instant (``done``): a line, the label beside it
            ax.axvline(t0, ymin=0.5, color=colour, lw=2)
            ax.text(t0, 1.4, f" {phase}", ha="left", va="center", fontsize=8)
        else:
            ax.text(t0 + width / 2, 1.4, phase, ha="center", va="center", fontsize=8, clip_on=True,
                    color="white" if phase in ("explore", "spin", "land") else "k")
    names = sorted({n for _, n in others})
    cycle = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for k, name in enumerate(names):
        ts = [t for t, n in others if n == name]
        ax.plot(ts, np.full(len(ts), 0.5), "|", ms=14, mew=1.5, color=cycle[k % len(cycle)], label=name)
    ax.set_ylim(0, 2)
    ax.set_yticks([0.5, 1.4] if others else [1.4], ["events", "phase"] if others else ["phase"])
    ax.set_xlabel("time [s]")
    if names:
        ax.legend(loc="center left", bbox_to_anchor=(1.005, 0.5), fontsize=7, framealpha=0.85)
    fig.tight_layout()
    return _png(fig)


# ------------------------------------------------------------------------------------------ tables


def _num(v: Any, fmt: str = "{:.1f}") -> str:
    if v is None or isinstance(v, bool):
        return "n/a" if v is None else ("yes" if v else "no")
    try:
        f = float(v)
    except (TypeError, ValueError):
        return html.escape(str(v))
    return fmt.format(f) if math.isfinite(f) else "n/a"


def _scene_key(scene: Any) -> str | None:
    s = str(scene or "").lower().replace("-", "").replace("_", "").replace(" ", "")
    if s.startswith("room"):
        return "room"
    if s.startswith("lshape"):
        return "lshape"
    return None


def _meets(value: Any, target: float | None) -> str:
    try:
        v = float(value)
    except (TypeError, ValueError):
        return "—"
    if target is None or not math.isfinite(v):
        return "—"
    return "yes" if v <= target else "no"


def metrics_rows(metrics: dict[str, Any]) -> list[tuple[str, str, str, str, str]]:
    """(metric, this run, dissertation, target, meets target) rows of the §5.1 table, already formatted."""
    scene = _scene_key(metrics.get("scene"))
    diss = DISSERTATION.get(scene or "", {})
    rows: list[tuple[str, str, str, str, str]] = []

    t_target = TARGETS["exploration_time_s"].get(scene or "")
    rows.append(("exploration time [s]", _num(metrics.get("exploration_time_s")),
                 _num(diss.get("exploration_time_s")), f"&le; {t_target:.0f}" if t_target else "n/a",
                 _meets(metrics.get("exploration_time_s"), t_target)))

    complete = metrics.get("complete")
    comp = metrics.get("completeness")
    comp_s = f" ({100 * comp:.1f} %)" if isinstance(comp, (int, float)) and math.isfinite(comp) else ""
    complete_s = ("yes" if complete else "no") if isinstance(complete, bool) else "n/a"
    rows.append(("complete map (&ge; 95 %)", f"complete: {complete_s}{comp_s}", diss.get("complete_runs", "n/a"),
                 "30/30 runs", complete_s if isinstance(complete, bool) else "—"))
    rows.append(("map similarity &psi; [m] (eqs. 17-18)", _num(metrics.get("similarity"), "{:.3f}"), "n/a", "n/a",
                 "—"))
    crashed = metrics.get("crashed")
    crashed_s = ("yes" if crashed else "no") if isinstance(crashed, bool) else "n/a"
    rows.append(("crashed", crashed_s, "never crashed", "0 crashes",
                 ("no" if crashed else "yes") if isinstance(crashed, bool) else "—"))

    for axis in ("x", "y", "z"):
        tgt = TARGETS["rmse_cm"][axis]
        v = lookup(metrics, "rmse_cm", axis)
        rows.append((f"pose RMSE {axis} [cm]", _num(v, "{:.2f}"), _num(lookup(diss, "rmse_cm", axis), "{:.1f}"),
                     f"&le; {tgt:g}", _meets(v, tgt)))
    for axis in ("roll", "pitch", "yaw"):
        tgt_deg = TARGETS["rmse_deg"].get(axis)
        v = lookup(metrics, "rmse_deg", axis)
        rows.append((f"pose RMSE {axis} [deg]", _num(v, "{:.2f}"), _num(lookup(diss, "rmse_deg", axis), "{:.2f}"),
                     f"&le; {tgt_deg:g}" if tgt_deg else "n/a", _meets(v, tgt_deg)))
    rows.append(("height error [cm]", _num(metrics.get("height_error_cm"), "{:.2f}"), "n/a", "n/a", "—"))

    raw_ms = metrics.get("block_ms")
    block_ms: dict[str, Any] = raw_ms if isinstance(raw_ms, dict) else {}
    for block, (label, d_val, anchor_ms) in BLOCK_ANCHORS.items():
        v = block_ms.get(block)
        rows.append((f"{label} compute, median [ms]", _num(v, "{:.3f}"), d_val, f"&le; {anchor_ms:g}",
                     _meets(v, anchor_ms)))
    for block in sorted(set(block_ms) - set(BLOCK_ANCHORS)):
        rows.append((f"{html.escape(str(block))} compute, median [ms]", _num(block_ms[block], "{:.3f}"),
                     "n/a", "n/a", "—"))

    rows.append(("peak memory (RSS) [MB]", _num(metrics.get("peak_rss_mb")), "n/a", "n/a", "—"))
    rows.append(("CPU [%]", _num(metrics.get("cpu_percent")), "n/a", "n/a", "—"))
    rows.append(("flight time [s]", _num(metrics.get("flight_time_s")), "n/a", "n/a", "—"))
    rows.append(("wall time [s]", _num(metrics.get("wall_time_s")), "n/a", "n/a", "—"))
    for key, label in (("odometry_losses", "odometry losses"), ("stalls", "VFF stalls"),
                       ("reactive_stops", "reactive stops"), ("frontiers_chosen", "frontier goals chosen")):
        rows.append((label, _num(metrics.get(key), "{:.0f}"), "n/a", "n/a", "—"))
    ec = metrics.get("exploration_complete")
    if isinstance(ec, bool):  # the mission's own verdict: were frontiers abandoned?
        rows.append(("exploration complete (no frontier abandoned)", "yes" if ec else "no", "n/a", "yes",
                     "yes" if ec else "no"))
    for key, label in (("frontiers_abandoned", "abandoned frontier"), ("frontiers_unreachable",
                                                                        "unreachable frontier")):
        for f in metrics.get(key) or []:
            where = f"({f['goal_xy'][0]:.2f}, {f['goal_xy'][1]:.2f}), {f.get('size_m', 0):.2f} m"
            rows.append((label, html.escape(where), "n/a", "n/a", html.escape(str(f.get("why", "")))))
    for key in sorted(set(metrics) - _KNOWN_METRICS):  # whatever else the runner recorded, as is
        v = metrics[key]
        if v is None or isinstance(v, (bool, int, float, str)):
            shown = _num(v, "{:.4g}") if not isinstance(v, str) else html.escape(v)
            rows.append((html.escape(str(key)), shown, "n/a", "n/a", "—"))
    return rows


_KNOWN_METRICS = {"scene", "seed", "estimator", "height_block", "exploration_time_s", "complete", "completeness",
                  "similarity", "crashed", "rmse_cm", "rmse_deg", "height_error_cm", "block_ms", "peak_rss_mb",
                  "cpu_percent", "flight_time_s", "wall_time_s", "odometry_losses", "stalls", "reactive_stops",
                  "frontiers_chosen", "exploration_complete", "frontiers_abandoned", "frontiers_unreachable"}


def _table(head: list[str], rows: Sequence[Sequence[str]]) -> str:
    th = "".join(f"<th>{h}</th>" for h in head)
    body = "".join("<tr>" + "".join(f"<td>{c}</td>" for c in r) + "</tr>" for r in rows)
    return f'<table><thead><tr>{th}</tr></thead><tbody>{body}</tbody></table>'


def _na(what: str, data: MissionData, files: tuple[str, ...]) -> str:
    why = "; ".join(f"{html.escape(f)}: {html.escape(data.missing[f])}" for f in files if f in data.missing)
    return f'<p class="na">{html.escape(what)}: {NOT_AVAILABLE}{f" ({why})" if why else ""}.</p>'


# ------------------------------------------------------------------------------------------ report

_CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Helvetica,Arial,sans-serif;margin:1.5em auto;max-width:1250px;
color:#222;padding:0 1em}
h1{font-size:1.5em;margin-bottom:.2em}h2{font-size:1.15em;border-bottom:1px solid #ccc;margin-top:1.8em}
table{border-collapse:collapse;margin:.6em 0;font-size:.9em}th,td{border:1px solid #ccc;padding:.25em .6em;
text-align:left}th{background:#f0f0f0}td.r{text-align:right}tbody tr:nth-child(even){background:#fafafa}
img{max-width:100%;height:auto;border:1px solid #eee}.na{color:#a33;font-style:italic}.meta{color:#555}
"""


def _section(title: str, body: Callable[[], str]) -> str:
    """One section; an unexpected failure while drawing it is logged and reported, not raised."""
    try:
        content = body()
    except Exception as exc:  # a report must not die on one odd figure; the traceback goes to the log
        log.warning("mission report: section %r failed", title, exc_info=True)
        content = f'<p class="na">{html.escape(title)}: {NOT_AVAILABLE} (error: {html.escape(str(exc))}).</p>'
    return f"<h2>{html.escape(title)}</h2>\n{content}\n"


def _maps_body(data: MissionData) -> str:
    if data.grid is None and data.groundtruth is None:
        return _na("maps", data, ("map.yaml", "groundtruth_map.yaml"))
    out = _img(figure_maps(data), "final map and ground-truth map")
    if data.grid is None:
        out += _na("final map", data, ("map.yaml",))
    if data.groundtruth is None:
        out += _na("ground-truth map", data, ("groundtruth_map.yaml",))
    return out


def _path_body(data: MissionData) -> str:
    if data.trajectory is None and not data.goals and data.waypoints is None:
        return _na("flown path, goals and waypoints", data, ("trajectory.csv", "goals.jsonl", "waypoints.csv"))
    out = _img(figure_path(data), "flown path over the final map")
    for attr, name, what in (("trajectory", "trajectory.csv", "trajectory"), ("goals", "goals.jsonl", "goals"),
                             ("waypoints", "waypoints.csv", "waypoints"), ("grid", "map.yaml", "final map")):
        if getattr(data, attr) is None:
            out += _na(what, data, (name,))
    if data.goals:
        rows = []
        for n, g in enumerate(_sorted_goals(data.goals)[:_MAX_TABLE_ROWS], start=1):
            xy = _goal_xy(g)
            rows.append([str(n), _num(g.get("t")), f"({xy[0]:.2f}, {xy[1]:.2f})" if xy else "n/a",
                         html.escape(str(g.get("quadrant", "n/a"))), html.escape(str(g.get("outcome", ""))),
                         html.escape(str(g.get("reason", "")))])
        out += "<h3>frontier goals</h3>" + _table(["#", "t [s]", "goal (x, y) [m]", "quadrant", "outcome", "reason"],
                                                   rows)
        if len(data.goals) > _MAX_TABLE_ROWS:
            out += f"<p>... {len(data.goals) - _MAX_TABLE_ROWS} more goals not listed.</p>"
    elif data.goals is not None:
        out += "<p>no frontier goal was chosen.</p>"
    return out


def _timings_body(data: MissionData) -> str:
    if not data.timings:
        return _na("per-block compute time", data, ("timings.csv",)) if data.timings is None else \
            '<p class="na">per-block compute time: not available (timings.csv has no rows).</p>'
    stats = timing_stats(data.timings)
    if not stats:
        return '<p class="na">per-block compute time: not available (no finite timings).</p>'
    rows = [[html.escape(r["block"]), str(r["calls"]), f'{r["median"]:.3f}',
             f'{r["p95"]:.3f}', f'{r["max"]:.3f}', f'{r["mean"]:.3f}'] for r in stats]
    return (_img(figure_timings(data.timings, stats), "compute time per block") +
            _table(["block", "calls", "median [ms]", "p95 [ms]", "max [ms]", "mean [ms]"], rows))


def _metrics_body(data: MissionData) -> str:
    scene = _scene_key(data.metrics.get("scene"))
    note = ("" if scene else "<p>The dissertation's published values are for the room and L-shape scenes only; "
            "this scene has none.</p>")
    if scene == "lshape":
        note = "<p>The dissertation published pose RMSE for the room scene only.</p>"
    return note + _table(["metric", "this run", "dissertation (§5.1)", "skyscout target", "meets target"],
                         metrics_rows(data.metrics))


def _flight_end(data: MissionData) -> float | None:
    if data.trajectory is not None and len(data.trajectory["t"]):
        return float(np.nanmax(data.trajectory["t"]))
    v = data.metrics.get("flight_time_s")
    return float(v) if isinstance(v, (int, float)) and math.isfinite(v) else None


def _phases_body(data: MissionData) -> str:
    if data.events is None:
        return _na("mission phases", data, ("events.jsonl",))
    spans = phase_spans(data.events, _flight_end(data))
    if not spans:
        return '<p class="na">mission phases: not available (events.jsonl has no phase events).</p>'
    others: list[tuple[float, str]] = []
    for e in data.events:
        if e.get("event") in (None, "phase"):
            continue
        try:
            others.append((float(e["t"]), str(e["event"])))
        except (KeyError, TypeError, ValueError):
            continue
    rows = [[html.escape(p), f"{t0:.2f}", f"{t1:.2f}", f"{t1 - t0:.2f}"] for p, t0, t1 in spans]
    counts: dict[str, int] = {}
    for _, n in others:
        counts[n] = counts.get(n, 0) + 1
    out = _img(figure_phases(spans, others), "mission phases") + \
        _table(["phase", "start [s]", "end [s]", "duration [s]"], rows)
    if counts:
        out += _table(["event", "count"], [[html.escape(k), str(v)] for k, v in sorted(counts.items())])
    return out


def render_mission_report(data: MissionData) -> str:
    """The whole HTML document as a string."""
    m = data.metrics
    title = f"skyscout exploration: {m.get('scene', '?')} (seed {m.get('seed', '?')})"
    meta = (f"scene <b>{html.escape(str(m.get('scene', 'n/a')))}</b>, seed {html.escape(str(m.get('seed', 'n/a')))}, "
            f"estimator {html.escape(str(m.get('estimator', 'n/a')))}, height block "
            f"{_num(m.get('height_block')) if isinstance(m.get('height_block'), bool) else 'n/a'}; "
            f"run folder <code>{html.escape(str(data.run_dir))}</code>; written "
            f"{dt.datetime.now(dt.UTC).strftime('%Y-%m-%d %H:%M UTC')}")
    parts = [
        "<!DOCTYPE html>", '<html lang="en"><head><meta charset="utf-8">',
        f"<title>{html.escape(title)}</title><style>{_CSS}</style></head><body>",
        f"<h1>{html.escape(title)}</h1>", f'<p class="meta">{meta}</p>',
        _section("Metrics (§5.1)", lambda: _metrics_body(data)),
        _section("Final map and ground truth", lambda: _maps_body(data)),
        _section("Flown path, frontier goals and waypoints (Figures 35-36)", lambda: _path_body(data)),
        _section("Compute time per block (Figure 31)", lambda: _timings_body(data)),
        _section("Mission phases", lambda: _phases_body(data)),
        "</body></html>\n",
    ]
    return "\n".join(parts)


def write_mission_report(run_dir: Path) -> Path:
    """Write ``run_dir/report.html`` (self-contained) and return its path.

    Raises ``InputError`` when ``metrics.json`` is missing or unreadable; every other file is optional."""
    run_dir = Path(run_dir)
    data = load_mission(run_dir)
    out = run_dir / REPORT_NAME
    atomic_write(out, render_mission_report(data))
    log.info("mission report written to %s (%s)", out,
             "all inputs present" if not data.missing else "not available: " + ", ".join(sorted(data.missing)))
    return out
