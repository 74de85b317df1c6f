"""The campaign report: Tables 2-5 as mean ± std over the runs beside the dissertation, and the figures.

``aggregate(spec, results)`` turns the per-run results into the tables' numbers (also what ``--json``
prints); ``write_report(out, spec, results, summary)`` writes ``report.md`` (figures as PNG files in
``figures/``) and a self-contained ``report.html`` (the same figures embedded).

Tables (dissertation numbering, §5.2): 2 the height tests; 3 exploration (time, completeness counts
>= 95 %, similarity, crashes); 4 pose RMSE of the full estimator; 5 the exploration with and without the
height block. Published values come from ``experiments.height_tests.DISSERTATION_TABLE2`` and
``report.mission.DISSERTATION`` / ``BLOCK_ANCHORS``; where the project has none (Table 5) the column says so.
Figures reuse the run folders: height traces from ``trace.csv`` (``report.height.plot_height_run``), the
best and worst maps beside ground truth and their paths from the explore run folders
(``report.mission.figure_maps`` / ``figure_path``), per-block compute times from ``metrics.json``.
"""

from __future__ import annotations

import base64
import datetime as dt
import html
import logging
import math
import statistics
from collections.abc import Callable
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from skyscout.campaign.spec import CampaignSpec, Experiment
from skyscout.experiments.height_tests import DISSERTATION_TABLE2, HEIGHT_TESTS
from skyscout.report import lookup
from skyscout.runs import atomic_write

log = logging.getLogger(__name__)

NA = "n/a"
_MPL = tuple(int(p) for p in __import__("matplotlib").__version__.split(".")[:2] if p.isdigit())


def _stat(values: list[Any]) -> dict[str, Any]:
    """mean, std (population, as the height-test tool), n over the finite values."""
    v = [float(x) for x in values if isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)]
    if not v:
        return {"mean": None, "std": None, "n": 0}
    return {"mean": float(np.mean(v)), "std": float(np.std(v)), "n": len(v)}


def _by_experiment(spec: CampaignSpec, results: list[dict[str, Any]]) -> list[tuple[Experiment, list, list]]:
    """(experiment, ok results, failed results) in spec order."""
    out = []
    for exp in spec.experiments:
        mine = [r for r in results if r.get("experiment") == exp.ident]
        out.append((exp, [r for r in mine if r.get("status") == "ok"], [r for r in mine if r.get("status") != "ok"]))
    return out


def scene_name(scene: str | None) -> str:
    """A built-in scene's name as it is ('doors-1.2'); a scene file's stem ('flat' for 'scenes/flat.yaml')."""
    text = str(scene or "")
    return Path(text).stem if text.endswith((".yaml", ".yml")) else text


def _scene_key(scene: str | None) -> str | None:
    """'room' / 'lshape' for the dissertation's scenes (also as scene files named so), else None."""
    s = scene_name(scene).lower().replace("-", "").replace("_", "")
    return next((k for k in ("room", "lshape") if s.startswith(k)), None)


def aggregate(spec: CampaignSpec, results: list[dict[str, Any]]) -> dict[str, Any]:
    """The numbers of Tables 2-5, block times and failures from the per-run results."""
    from skyscout.report.mission import DISSERTATION

    t2, t3, t4, t5, blocks, failures = [], [], [], [], [], []
    for exp, ok, bad in _by_experiment(spec, results):
        failures += [{"run_id": r["run_id"], "error": r.get("error")} for r in bad]
        ms = [r["metrics"] for r in ok]
        base = {"experiment": exp.ident, "runs": len(exp.seed_list), "ok": len(ok), "failed": len(bad),
                "crashed": sum(bool(m.get("crashed")) for m in ms)}
        if exp.kind == "height-test":
            assert exp.test is not None  # the spec requires it for a height test
            t2.append({**base, "test": exp.test, "title": HEIGHT_TESTS[exp.test].title, "mode": exp.mode,
                       "baseline": exp.baseline,
                       **{k: _stat([m.get(src) for m in ms]) for k, src in (
                           ("error_cm", "error_cm_mean"), ("distance_cm", "distance_cm_mean"),
                           ("angle_deg", "angle_deg"), ("time_ground_ms", "time_ground_ms"),
                           ("time_height_ms", "time_height_ms"), ("time_sample_ms", "time_sample_ms"),
                           ("takeoff_max_error_m", "takeoff_max_error_m"))},
                       "rejected": sum(int(m.get("rejected") or 0) for m in ms),
                       "dissertation": DISSERTATION_TABLE2[exp.test]})
            blocks.append({"experiment": exp.ident, "test": exp.test, "blocks": {
                "ground plane": _stat([m.get("time_ground_ms") for m in ms]),
                "height (rest)": _stat([m.get("time_height_ms") for m in ms]),
                "height sample (whole)": _stat([m.get("time_sample_ms") for m in ms])}})
            continue
        key = _scene_key(exp.scene)
        diss = DISSERTATION.get(key or "", {})
        row3 = {**base, "scene": scene_name(exp.scene), "estimator": exp.estimator, "height_block": exp.use_height,
                "exploration_time_s": _stat([m.get("exploration_time_s") for m in ms]),
                "explored": sum(m.get("exploration_time_s") is not None for m in ms),
                "complete": sum(bool(m.get("complete")) for m in ms),
                "completeness": _stat([m.get("completeness") for m in ms]),
                "similarity": _stat([m.get("similarity") for m in ms]),
                "returned_home": sum(bool(m.get("returned_home")) for m in ms),
                "dissertation": {"exploration_time_s": diss.get("exploration_time_s"),
                                 "complete_runs": diss.get("complete_runs")}}
        t3.append(row3)
        if exp.estimator == "full":
            t4.append({**base, "scene": row3["scene"], "height_block": exp.use_height,
                       "rmse_cm": {a: _stat([lookup(m, "rmse_cm", a) for m in ms]) for a in "xyz"},
                       "rmse_deg": {a: _stat([lookup(m, "rmse_deg", a) for m in ms]) for a in ("roll", "pitch", "yaw")},
                       "dissertation": {"rmse_cm": diss.get("rmse_cm"), "rmse_deg": diss.get("rmse_deg")}})
            t5.append({**base, "scene": row3["scene"], "height_block": exp.use_height,
                       "rmse_z_cm": _stat([lookup(m, "rmse_cm", "z") for m in ms]),
                       "height_error_cm": _stat([m.get("height_error_cm") for m in ms]),
                       "exploration_time_s": row3["exploration_time_s"], "complete": row3["complete"],
                       "dissertation": None})
        names = sorted({b for m in ms for b in (m.get("block_ms") or {})})
        blocks.append({"experiment": exp.ident, "blocks": {b: _stat([lookup(m, "block_ms", b) for m in ms])
                                                           for b in names}})
    return {"table2": t2, "table3": t3, "table4": t4, "table5": t5, "block_ms": blocks, "failures": failures}


# ------------------------------------------------------------------------------------------ formatting


def pm(s: dict[str, Any] | None, fmt: str = "{:.2f}") -> str:
    """'mean ± std (n)' or n/a."""
    if not s or s.get("mean") is None:
        return NA
    return f"{fmt.format(s['mean'])} ± {fmt.format(s['std'])}"


def _v(x: Any, fmt: str = "{:g}") -> str:
    return NA if x is None else (fmt.format(x) if isinstance(x, (int, float)) else str(x))


def tables(agg: dict[str, Any]) -> list[tuple[str, list[str], list[list[str]], str]]:
    """(title, header, rows, note) of every table, cells already formatted as text."""
    out = []
    rows = []
    for r in agg["table2"]:
        d = r["dissertation"]
        rows.append([f"{r['test']}: {r['title']}", r["mode"], r["baseline"], f"{r['ok']}/{r['runs']}",
                     pm(r["error_cm"]), f"{d['error_cm']}", pm(r["distance_cm"]), f"~{d['distance_cm']}",
                     pm(r["angle_deg"]), f"~{d['angle_deg']}", pm(r["time_ground_ms"], "{:.3f}"),
                     f"{1000 * d['time_ground_s']:.0f}", pm(r["time_height_ms"], "{:.3f}"),
                     pm(r["takeoff_max_error_m"], "{:.3f}"), str(r["rejected"]), str(r["crashed"])])
    if rows:
        out.append(("Table 2: height tests (§5.2.1)",
                    ["test", "mode", "plane", "runs ok", "error [cm]", "diss.", "plane distance [cm]", "diss.",
                     "plane angle [deg]", "diss.", "ground plane update [ms]", "diss. [ms]", "height, rest [ms]",
                     "take-off max error [m]", "rejected samples", "crashed"],
                    rows, ("mean ± std over the runs (per-run mean absolute error; final plane vs the floor; "
                          "per-run median compute times).")))
    rows = []
    for r in agg["table3"]:
        d = r["dissertation"]
        rows.append([r["scene"], r["estimator"], "yes" if r["height_block"] else "no", f"{r['ok']}/{r['runs']}",
                     pm(r["exploration_time_s"], "{:.1f}"), _v(d.get("exploration_time_s")),
                     f"{r['explored']}/{r['ok']}", f"{r['complete']}/{r['ok']}", _v(d.get("complete_runs")),
                     pm(r["completeness"], "{:.3f}"), pm(r["similarity"], "{:.3f}"), str(r["crashed"]),
                     str(r["returned_home"])])
    if rows:
        out.append(("Table 3: exploration (§5.2.2)",
                    ["scene", "estimator", "height block", "runs ok", "exploration time [s]", "diss. [s]",
                     "finished exploring", "complete (>= 95 %)", "diss.", "completeness", "similarity ψ [m]",
                     "crashes", "returned home"],
                    rows, ("exploration time over the runs that finished exploring; the dissertation never "
                          "crashed.")))
    rows = []
    for r in agg["table4"]:
        d = r["dissertation"]
        rows.append([r["scene"], "yes" if r["height_block"] else "no", f"{r['ok']}/{r['runs']}",
                     *[f"{pm(r['rmse_cm'][a])} ({_v(lookup(d, 'rmse_cm', a))})" for a in "xyz"],
                     *[f"{pm(r['rmse_deg'][a])} ({_v(lookup(d, 'rmse_deg', a))})" for a in ("roll", "pitch", "yaw")]])
    if rows:
        out.append(("Table 4: pose RMSE of the full estimator (dissertation in brackets)",
                    ["scene", "height block", "runs ok", "x [cm]", "y [cm]", "z [cm]", "roll [deg]",
                     "pitch [deg]", "yaw [deg]"],
                    rows, "the dissertation published pose RMSE for the room only."))
    rows = []
    for r in agg["table5"]:
        rows.append([r["scene"], "yes" if r["height_block"] else "no", f"{r['ok']}/{r['runs']}", pm(r["rmse_z_cm"]),
                     pm(r["height_error_cm"]), pm(r["exploration_time_s"], "{:.1f}"), f"{r['complete']}/{r['ok']}",
                     str(r["crashed"]), NA])
    if rows:
        out.append(("Table 5: with and without the height block",
                    ["scene", "height block", "runs ok", "RMSE z [cm]", "height error [cm]", "exploration time [s]",
                     "complete", "crashes", "dissertation"],
                    rows, "the project's sources hold no published Table 5 values, so none are shown."))
    from skyscout.report.mission import BLOCK_ANCHORS

    rows = []
    for b in agg["block_ms"]:
        anchors = dict(BLOCK_ANCHORS)
        if b.get("test") is not None:  # the height block: the <= 2 ms per rangefinder sample of docs/design.md
            ground_ms = 1000 * DISSERTATION_TABLE2[b["test"]]["time_ground_s"]
            anchors.update({"ground plane": ("", f"{ground_ms:.0f} ms per update", None),
                            "height sample (whole)": ("", NA, 2.0)})
        for name, s in b["blocks"].items():
            anchor = anchors.get(name)
            rows.append([b["experiment"], name, pm(s, "{:.3f}"), str(s["n"]), anchor[1] if anchor else NA,
                         f"<= {anchor[2]:g}" if anchor and anchor[2] is not None else NA])
    if rows:
        out.append(("Compute time per block", ["experiment", "block", "per-run median [ms]", "runs",
                                               "dissertation", "target [ms]"],
                    rows, "mean ± std over the runs of each run's median."))
    if agg["failures"]:
        out.append(("Failed runs", ["run", "error"], [[f["run_id"], str(f["error"])] for f in agg["failures"]],
                    ("a failed run raised or timed out; its error is in OUT/results/<run>.json and its log in "
                    "OUT/runs/<run>/run.log. Run again with --retry-failed to retry them.")))
    return out


# ------------------------------------------------------------------------------------------ figures


def _explore_dir(result: dict[str, Any]) -> Path | None:
    d = lookup(result, "metrics", "run_dir")
    return Path(d) if d and (Path(d) / "metrics.json").is_file() else None


def _height_figure(fig_dir: Path, exp: Experiment, ok: list[dict[str, Any]]) -> tuple[str, Path] | None:
    from skyscout.report.height import plot_height_run

    runs = [r for r in ok if (Path(r["run_dir"]) / "trace.csv").is_file() and r["metrics"].get("error_cm_mean")
            is not None]
    if not runs:
        return None
    runs.sort(key=lambda r: r["metrics"]["error_cm_mean"])
    assert exp.test is not None  # the spec requires it for a height test
    r = runs[len(runs) // 2]  # the median run
    a = np.loadtxt(Path(r["run_dir"]) / "trace.csv", ndmin=2)
    if not len(a):
        return None
    path = fig_dir / f"height-{exp.ident}.png"
    plot_height_run(path, a[:, 0], a[:, 1], a[:, 2], a[:, 3], a[:, 4].astype(bool),
                    f"height test {exp.test} ({HEIGHT_TESTS[exp.test].title}), median run: seed {r['seed']}")
    return f"Height trace, {exp.ident}: the median-error run (seed {r['seed']}) of {len(runs)}", path


def _b64_png(path: Path, b64: str) -> Path:
    path.write_bytes(base64.b64decode(b64))
    return path


def _map_figures(fig_dir: Path, exp: Experiment, ok: list[dict[str, Any]]) -> list[tuple[str, Path]]:
    from skyscout.report.mission import figure_maps, figure_path, load_mission

    runs = [r for r in ok if _explore_dir(r) is not None and r["metrics"].get("completeness") is not None]
    if not runs:
        return []
    runs.sort(key=lambda r: r["metrics"]["completeness"])
    picks = [("best", runs[-1])] + ([("worst", runs[0])] if len(runs) > 1 else [])
    out = []
    for label, r in picks:
        run_dir = _explore_dir(r)
        assert run_dir is not None  # runs keeps only those with one
        data = load_mission(run_dir)
        c = 100 * r["metrics"]["completeness"]
        if data.grid is not None or data.groundtruth is not None:
            out.append((f"{exp.ident}: {label} map (seed {r['seed']}, {c:.1f} % complete) beside the ground truth",
                        _b64_png(fig_dir / f"map-{exp.ident}-{label}.png", figure_maps(data))))
        if data.trajectory is not None:
            out.append((f"{exp.ident}: {label} run's path (seed {r['seed']})",
                        _b64_png(fig_dir / f"path-{exp.ident}-{label}.png", figure_path(data))))
    return out


def _blocks_figure(fig_dir: Path, spec: CampaignSpec, results: list[dict[str, Any]]) -> tuple[str, Path] | None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    series: dict[str, list[float]] = {}
    for r in results:
        if r.get("status") != "ok":
            continue
        m = r["metrics"]
        pairs = (m.get("block_ms") or {}).items() if r["kind"] == "explore" else \
            (("ground plane", m.get("time_ground_ms")), ("height (rest)", m.get("time_height_ms")))
        for name, v in pairs:
            if isinstance(v, (int, float)) and v > 0:
                series.setdefault(name, []).append(float(v))
    if not series:
        return None
    names = sorted(series, key=lambda n: statistics.median(series[n]))
    fig, ax = plt.subplots(figsize=(8, 0.45 * len(names) + 1.5), dpi=100)
    horizontal = {"orientation": "horizontal"} if _MPL >= (3, 10) else {"vert": False}
    ax.boxplot([series[n] for n in names], **horizontal)
    ax.set_yticks(range(1, len(names) + 1), names)
    ax.set_xscale("log")
    ax.set_xlabel("per-run median compute time [ms] (log)")
    ax.set_title("compute time per block over the campaign's runs")
    fig.tight_layout()
    path = fig_dir / "blocks.png"
    fig.savefig(path)
    plt.close(fig)
    return "Per-block compute time: each run's median, over all runs", path


def _times_figure(
    fig_dir: Path, agg_rows: list[dict[str, Any]], results: list[dict[str, Any]]
) -> tuple[str, Path] | None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    data = []
    for row in agg_rows:
        ts = [r["metrics"].get("exploration_time_s") for r in results if r.get("experiment") == row["experiment"]
              and r.get("status") == "ok"]
        data.append((row, [t for t in ts if t is not None]))
    if not any(ts for _, ts in data):
        return None
    fig, ax = plt.subplots(figsize=(8, 0.6 * len(data) + 1.5), dpi=100)
    for i, (row, ts) in enumerate(data):
        ax.plot(ts, np.full(len(ts), i), "o", alpha=0.6, color="tab:blue", label="our runs" if i == 0 else None)
        d = row["dissertation"].get("exploration_time_s")
        if d:
            ax.plot([d], [i], "|", ms=22, mew=2.5, color="tab:red", label="dissertation" if i == 0 else None)
    ax.set_yticks(range(len(data)), [row["experiment"] for row, _ in data])
    ax.set_xlabel("exploration time [s]")
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    path = fig_dir / "exploration-times.png"
    fig.savefig(path)
    plt.close(fig)
    return "Exploration time of every run that finished exploring", path


def figures(
    out: Path, spec: CampaignSpec, results: list[dict[str, Any]], agg: dict[str, Any]
) -> list[tuple[str, Path]]:
    """Write the report's figures into ``out/figures``; (caption, path) each. A figure that fails is logged
    and left out: the report never dies on one plot."""
    fig_dir = out / "figures"
    fig_dir.mkdir(exist_ok=True)
    jobs: list[Callable[[], Any]] = []
    for exp, ok, _ in _by_experiment(spec, results):
        if exp.kind == "height-test":
            jobs.append(partial(_height_figure, fig_dir, exp, ok))
        else:
            jobs.append(partial(_map_figures, fig_dir, exp, ok))
    jobs.append(lambda: _times_figure(fig_dir, agg["table3"], results))
    jobs.append(lambda: _blocks_figure(fig_dir, spec, results))
    out_figs: list[tuple[str, Path]] = []
    for job in jobs:
        try:
            got = job()
        except Exception:  # a report must not die on one odd figure; the traceback goes to the log
            log.warning("campaign report: a figure failed", exc_info=True)
            continue
        if isinstance(got, tuple):
            out_figs.append(got)
        elif got:
            out_figs.extend(got)
    return out_figs


# ------------------------------------------------------------------------------------------ documents


def _md_table(head: list[str], rows: list[list[str]]) -> str:
    esc = [[c.replace("|", "\\|") for c in r] for r in rows]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    return "\n".join(lines + ["| " + " | ".join(r) + " |" for r in esc])


def _html_table(head: list[str], rows: list[list[str]]) -> str:
    th = "".join(f"<th>{html.escape(h)}</th>" for h in head)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in r) + "</tr>" for r in rows)
    return f"<table><thead><tr>{th}</tr></thead><tbody>{body}</tbody></table>"


_CSS = ("body{font-family:system-ui,Helvetica,Arial,sans-serif;margin:1.5em auto;max-width:1300px;color:#222;"
        "padding:0 1em}h2{font-size:1.1em;border-bottom:1px solid #ccc;margin-top:1.6em}table{border-collapse:"
        "collapse;font-size:.85em}th,td{border:1px solid #ccc;padding:.2em .5em}th{background:#f0f0f0}"
        "img{max-width:100%;border:1px solid #eee}.note{color:#555;font-size:.9em}")


def write_report(
    out: Path, spec: CampaignSpec, results: list[dict[str, Any]], summary: dict[str, Any]
) -> dict[str, str]:
    """``report.md`` and ``report.html`` in ``out``; their paths."""
    out = Path(out)
    agg = summary.get("tables") or aggregate(spec, results)
    tabs = tables(agg)
    figs = figures(out, spec, results, agg)
    runs = summary.get("runs", {})
    stamp = dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M UTC")
    head = (f"campaign {spec.name}: {runs.get('ok', 0)} runs ok, {runs.get('failed', 0)} failed of "
            f"{runs.get('total', 0)}; this invocation ran {runs.get('ran', 0)} in {summary.get('wall_s', 0):.0f} s "
            f"on {summary.get('executor', '?')}; written {stamp}")
    md = [f"# Campaign report: {spec.name}", "", head, ""]
    hx = ["<!DOCTYPE html>", '<html lang="en"><head><meta charset="utf-8">',
          f"<title>campaign {html.escape(spec.name)}</title><style>{_CSS}</style></head><body>",
          f"<h1>Campaign report: {html.escape(spec.name)}</h1>", f'<p class="note">{html.escape(head)}</p>']
    for title, header, rows, note in tabs:
        md += [f"## {title}", "", _md_table(header, rows), "", f"_{note}_", ""]
        hx += [f"<h2>{html.escape(title)}</h2>", _html_table(header, rows), f'<p class="note">{html.escape(note)}</p>']
    if figs:
        md += ["## Figures", ""]
        hx += ["<h2>Figures</h2>"]
    for caption, path in figs:
        rel = path.relative_to(out).as_posix()
        md += [f"![{caption}]({rel})", "", f"_{caption}_", ""]
        b64 = base64.b64encode(path.read_bytes()).decode("ascii")
        hx += [(f"<figure><img alt=\"{html.escape(caption)}\" src=\"data:image/png;base64,{b64}\">"
               f"<figcaption>{html.escape(caption)}</figcaption></figure>")]
    hx.append("</body></html>\n")
    atomic_write(out / "report.md", "\n".join(md) + "\n")
    atomic_write(out / "report.html", "\n".join(hx))
    log.info("campaign report: %s", out / "report.html")
    return {"report_html": str(out / "report.html"), "report_md": str(out / "report.md")}
