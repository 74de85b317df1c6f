"""``skyscout height-test``: the five height tests of §5.2.1, run folder with Table 2 and Figures 28-29."""

from __future__ import annotations

import logging
from concurrent.futures import ProcessPoolExecutor
from typing import Any

import numpy as np

from skyscout.config import Settings
from skyscout.experiments.height_tests import HEIGHT_TESTS, HeightRun, run_height_flight, summarize
from skyscout.report.height import plot_height_run, table2_text
from skyscout.runs import RunFolder, atomic_write

log = logging.getLogger(__name__)


def _one(args: tuple[int, int, Settings, str, str]) -> HeightRun:
    test, seed, settings, mode, baseline = args
    height = settings.height.model_copy(update={"mode": mode, "baseline": baseline})
    return run_height_flight(HEIGHT_TESTS[test], seed, settings, height)


def run_height_tests(
    tests: list[int], runs: int, seed: int, settings: Settings, mode: str, baselines: list[str], workers: int = 1
) -> dict[str, Any]:
    """Run every (test, baseline) ``runs`` times with seeds ``seed .. seed+runs-1``; write a run folder."""
    folder = RunFolder(settings.run.runs_dir, "height-test", settings)
    jobs = [(t, seed + k, settings, mode, b) for b in baselines for t in tests for k in range(runs)]
    folder.event(0.0, "start", tests=tests, runs=runs, seed=seed, mode=mode, baselines=baselines)
    if workers > 1:
        with ProcessPoolExecutor(max_workers=workers) as pool:
            results = list(pool.map(_one, jobs))
    else:
        results = [_one(j) for j in jobs]
    rows = []
    for b in baselines:
        for t in tests:
            mine = [r for (job, r) in zip(jobs, results, strict=True) if job[0] == t and job[4] == b]
            rows.append(summarize(t, mine, mode, b))
            first = mine[0]
            plot_height_run(
                folder.path / f"test{t}_{b}_seed{first.seed}.png",
                first.t, first.height_est_m, first.height_true_m, first.range_m, first.accepted,
                f"height test {t} ({HEIGHT_TESTS[t].title}), {mode} mode, {b}, seed {first.seed}",
            )
            np.savetxt(
                folder.path / f"test{t}_{b}_seed{first.seed}.csv",
                np.column_stack([first.t, first.height_est_m, first.height_true_m, first.range_m, first.accepted]),
                header="t height_est_m height_true_m range_m accepted", fmt="%.6f",
            )
            for r in mine:
                folder.event(r.t[-1] if len(r.t) else 0.0, "run", test=t, baseline=b, seed=r.seed,
                             crashed=r.crashed, stats=r.stats)
    text = table2_text(rows)
    atomic_write(folder.path / "table2.txt", text + "\n")
    folder.write_json("height_tests.json", rows)
    folder.close()
    log.info("run folder: %s", folder.path)
    return {"run_dir": str(folder.path), "table": text, "results": rows}
