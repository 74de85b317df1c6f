"""Experiment campaigns: spec parsing, the local pool and Dask runners, failures, resume, report."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
import yaml

from skyscout.campaign.runner import ResultStore, expand, run_campaign, seed_view
from skyscout.campaign.spec import dissertation_preset, load_spec, parse_spec, with_overrides
from skyscout.errors import ConfigError

from test_mission import SMALL_ROOM  # the 5 x 4 m room with one crate

# a pillar 0.15 m from the spawn: run_explore raises SceneError (no room for the rotors on the climb)
NO_TAKEOFF = dict(SMALL_ROOM, name="no-takeoff", boxes=[{"centre": [1.45, 2.0, 1.0], "size": [0.2, 1.0, 2.0]}])
# short runs: a coarser physics step and slower sensors (the height course is still flown whole)
SHORT_HEIGHT = {"sim.physics_rate_hz": 100, "sim.imu.rate_hz": 100, "sim.camera.rate_hz": 20,
                "sim.rangefinder.rate_hz": 20}
SHORT_EXPLORE = {"sim.physics_rate_hz": 200, "sim.camera.rate_hz": 10, "mission.camera_rate_hz": 10}


def _write_scenes(folder: Path) -> None:
    (folder / "small.yaml").write_text(yaml.safe_dump(SMALL_ROOM))
    (folder / "no_takeoff.yaml").write_text(yaml.safe_dump(NO_TAKEOFF))


def tiny_spec(folder: Path, failing: bool = True) -> Path:
    """2 experiments x 2 short runs, and (``failing``) one run that raises and one that times out."""
    _write_scenes(folder)
    exps: list[dict[str, Any]] = [
        {"kind": "height-test", "test": 5, "runs": 2, "seed": 1, "overrides": SHORT_HEIGHT},
        {"kind": "explore", "scene": "small.yaml", "estimator": "groundtruth", "runs": 2, "max_time_s": 1.5,
         "mission_report": False, "overrides": SHORT_EXPLORE},
    ]
    if failing:
        exps += [
            {"kind": "explore", "name": "raises", "scene": "no_takeoff.yaml", "estimator": "groundtruth",
             "seeds": [7], "max_time_s": 2.0, "mission_report": False},
            {"kind": "height-test", "name": "times-out", "test": 1, "seeds": [3], "timeout_s": 1.0,
             "overrides": SHORT_HEIGHT},
        ]
    path = folder / "tiny.yaml"
    path.write_text(yaml.safe_dump({"name": "tiny", "experiments": exps}))
    return path


@pytest.fixture(scope="module")
def local_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Any]]:
    folder = tmp_path_factory.mktemp("local")
    spec = load_spec(tiny_spec(folder))
    summary = run_campaign(spec, folder / "out", workers=2, tty=False)
    return folder / "out", summary


def _ids(folder: Path) -> tuple[str, str]:
    """The experiment ids of the tiny spec's height test and explore (they carry a hash of the overrides)."""
    spec = load_spec(tiny_spec(folder))
    return spec.experiments[0].ident, spec.experiments[1].ident


@pytest.mark.slow
def test_local_pool_runs_every_run_and_writes_results_and_report(local_run: tuple[Path, dict[str, Any]]) -> None:
    out, summary = local_run
    H, E = _ids(out.parent)
    assert H.startswith("height-test5-") and E.startswith("explore-small-groundtruth-1.5s-")
    assert summary["runs"] == {"total": 6, "ran": 6, "skipped": 0, "ok": 4, "failed": 2}
    results = {r["run_id"]: r for r in ResultStore(out).all()}
    ok = {k for k, r in results.items() if r["status"] == "ok"}
    assert ok == {f"{H}--seed0001", f"{H}--seed0002", f"{E}--seed0000", f"{E}--seed0001"}
    for k in ok:
        m = results[k]["metrics"]
        assert m["seed"] == results[k]["seed"] and not m["crashed"]
    h = results[f"{H}--seed0001"]["metrics"]
    assert 0 < h["error_cm_mean"] < 5 and h["samples"] > 100
    assert (out / "runs" / f"{H}--seed0001" / "trace.csv").is_file()
    e = results[f"{E}--seed0000"]["metrics"]
    assert 0 < e["completeness"] < 1 and (Path(e["run_dir"]) / "metrics.json").is_file()
    t2 = summary["tables"]["table2"][0]
    assert t2["test"] == 5 and t2["ok"] == 2 and t2["dissertation"]["error_cm"] == 7.4
    assert t2["error_cm"]["n"] == 2 and t2["error_cm"]["mean"] == pytest.approx(
        (results[f"{H}--seed0001"]["metrics"]["error_cm_mean"]
         + results[f"{H}--seed0002"]["metrics"]["error_cm_mean"]) / 2)
    t3 = {r["experiment"]: r for r in summary["tables"]["table3"]}
    assert t3[E]["ok"] == 2 and t3["raises"]["failed"] == 1
    md, page = (out / "report.md").read_text(), (out / "report.html").read_text()
    for text in (md, page):
        assert "Table 2" in text and "Table 3" in text and "Failed runs" in text and "raises--seed0007" in text
    assert "data:image/png;base64" in page
    assert (out / "figures" / f"height-{H}.png").is_file()
    assert (out / "figures" / f"map-{E}-best.png").is_file()


@pytest.mark.slow
def test_a_run_that_raises_or_times_out_is_failed_with_its_error_and_the_rest_finish(
        local_run: tuple[Path, dict[str, Any]]) -> None:
    out, _ = local_run
    H, _ = _ids(out.parent)
    store = ResultStore(out)
    raised = store.load("raises--seed0007")
    assert raised["status"] == "failed" and "SceneError" in raised["error"] and "cannot take off" in raised["error"]
    assert "cannot take off" in (out / "runs" / "raises--seed0007" / "run.log").read_text()
    timed = store.load("times-out--seed0003")
    assert timed["status"] == "failed" and timed["error"].startswith("timeout") and timed["metrics"] is None
    assert not (out / "runs" / "times-out--seed0003" / "trace.csv").exists()  # stopped before the flight ended
    assert store.load(f"{H}--seed0002")["status"] == "ok"


@pytest.mark.slow
def test_dask_local_cluster_gives_the_same_results_for_the_same_seeds(
        local_run: tuple[Path, dict[str, Any]], tmp_path: Path) -> None:
    from dask.distributed import LocalCluster

    out_local, _ = local_run
    spec = load_spec(tiny_spec(tmp_path))
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=False, dashboard_address=":0") as cluster:
        summary = run_campaign(spec, tmp_path / "out", scheduler=cluster.scheduler_address, tty=False)
    assert summary["executor"].startswith("dask:") and summary["runs"]["ok"] == 4
    local = seed_view(ResultStore(out_local).all())
    dask = seed_view(ResultStore(tmp_path / "out").all())
    assert local.keys() == dask.keys() and len(local) == 6
    for run_id in local:
        if run_id.startswith("times-out"):  # timing out depends on the wall clock, not the seed
            assert dask[run_id][0] == "failed"
            continue
        assert dask[run_id] == local[run_id], run_id
    # a different seed changes the flight: the comparison above can fail
    H, _ = _ids(tmp_path)
    assert local[f"{H}--seed0001"] != local[f"{H}--seed0002"]


@pytest.mark.slow
def test_killed_campaign_resumes_and_runs_only_the_missing_runs(tmp_path: Path) -> None:
    _write_scenes(tmp_path)
    spec = tmp_path / "resume.yaml"
    spec.write_text(yaml.safe_dump({"experiments": [
        {"kind": "explore", "scene": "small.yaml", "estimator": "groundtruth", "runs": 3, "max_time_s": 1.0,
         "mission_report": False, "overrides": SHORT_EXPLORE}]}))
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "skyscout", "campaign", str(spec), "--workers", "1", "--out", str(out),
           "--json"]
    env = dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
    first = subprocess.Popen(cmd, cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    results = out / "results"
    deadline = time.monotonic() + 120
    while not (results.is_dir() and any(results.glob("*.json"))):
        assert first.poll() is None, first.communicate()[1][-2000:]
        assert time.monotonic() < deadline, "no result within 120 s"
        time.sleep(0.05)
    first.send_signal(signal.SIGKILL)
    first.communicate()
    done_before = {p.stem: p.stat().st_mtime_ns for p in results.glob("*.json")}
    assert 1 <= len(done_before) < 3
    second = subprocess.run(cmd, check=False, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    assert second.returncode == 0, second.stderr[-3000:]
    summary = json.loads(second.stdout)
    assert summary["runs"]["ran"] == 3 - len(done_before) and summary["runs"]["skipped"] == len(done_before)
    assert summary["runs"]["ok"] == 3
    for run_id, mtime in done_before.items():  # finished runs were not flown again
        assert (results / f"{run_id}.json").stat().st_mtime_ns == mtime
    assert not list(results.glob(".*.tmp"))


def test_smallest_spec_from_the_issue_parses() -> None:
    spec = parse_spec(yaml.safe_load("experiments:\n  - kind: height-test\n    test: 3\n    runs: 2\n    seed: 1\n"))
    tasks = expand(spec, Path("out"))
    assert [(t.run_id, t.seed) for t in tasks] == [("height-test3--seed0001", 1), ("height-test3--seed0002", 2)]
    assert tasks == expand(spec, Path("out"))  # deterministic ids, seeds and hashes


@pytest.mark.parametrize("exp, field", [
    ({"kind": "height-test", "test": 3, "runs": 0}, "experiments[0].runs"),
    ({"kind": "height-test", "test": 3, "runs": "two"}, "experiments[0].runs"),
    ({"kind": "height-test", "runs": 2}, "experiments[0].test"),
    ({"kind": "height-test", "test": 9, "runs": 2}, "experiments[0].test"),
    ({"kind": "explore", "runs": 2}, "experiments[0].scene"),
    ({"kind": "flyby", "runs": 2}, "experiments[0].kind"),
    ({"kind": "height-test", "test": 3, "runs": 2, "colour": "red"}, "experiments[0].colour"),
    ({"kind": "height-test", "test": 3, "runs": 3, "seeds": [1, 2]}, "experiments[0].runs"),
    ({"kind": "height-test", "test": 3, "runs": 2, "overrides": {"sim.camera.rate_hz": -1}},
     "experiments[0].overrides"),
])
def test_malformed_spec_names_the_bad_field(exp: dict[str, Any], field: str) -> None:
    with pytest.raises(ConfigError) as err:
        parse_spec({"experiments": [exp]})
    assert field in str(err.value)


def test_malformed_spec_file_gives_one_line_and_exit_2(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("experiments:\n  - kind: height-test\n    test: 3\n    runs: -4\n")
    r = subprocess.run([sys.executable, "-m", "skyscout", "campaign", str(bad)], check=False, cwd=tmp_path,
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "experiments[0].runs" in r.stderr and "Traceback" not in r.stderr


def test_dissertation_preset_is_the_issue_matrix() -> None:
    spec = dissertation_preset()
    tasks = expand(spec, Path("out"))
    assert len(tasks) == 5 * 30 + 3 * 30 and len({t.run_id for t in tasks}) == len(tasks)
    heights = [e for e in spec.experiments if e.kind == "height-test"]
    assert sorted(e.test for e in heights) == [1, 2, 3, 4, 5] and all(len(e.seed_list) == 30 for e in heights)
    explores = [(e.scene, e.estimator, e.use_height) for e in spec.experiments if e.kind == "explore"]
    assert explores == [("room", "full", True), ("lshape", "full", True), ("lshape", "full", False)]


def test_campaign_wide_overrides_change_the_spec_hash_not_the_run_ids() -> None:
    spec = parse_spec({"experiments": [{"kind": "height-test", "test": 3, "runs": 2, "seed": 1}]})
    before, after = expand(spec, Path("out")), expand(with_overrides(spec, ["sim.camera.rate_hz=15"]), Path("out"))
    assert [t.run_id for t in before] == [t.run_id for t in after]
    assert all(a.spec_hash != b.spec_hash for a, b in zip(before, after, strict=True))
    assert all("sim.camera.rate_hz=15" in t.overrides for t in after)
    with pytest.raises(ConfigError, match="overrides"):
        with_overrides(spec, ["sim.camera.rate_hz=-1"])


def test_the_documented_mission_campaign_spec_expands_to_its_26_runs(tmp_path: Path) -> None:
    """benchmarks/campaigns/missions.yaml (docs/mission.md) stays a valid spec with the runs it documents."""
    spec = load_spec(Path(__file__).resolve().parents[1] / "benchmarks" / "campaigns" / "missions.yaml")
    tasks = expand(spec, tmp_path)
    names = sorted({t.run_id.split("--seed")[0] for t in tasks})
    assert len(tasks) == 26 and names == ["lshape-full", "room-blackouts", "room-full", "room-groundtruth",
                                          "room-noheight"]
    assert sum(t.run_id.startswith("room-full") for t in tasks) == 10
    assert sum(t.run_id.startswith("lshape-full") for t in tasks) == 8


def test_the_fresh_seed_campaign_spec_never_repeats_a_seed_of_the_documented_one(tmp_path: Path) -> None:
    """benchmarks/campaigns/missions_more_seeds.yaml: 18 full-estimator runs on seeds missions.yaml never flies."""
    root = Path(__file__).resolve().parents[1] / "benchmarks" / "campaigns"
    fresh = expand(load_spec(root / "missions_more_seeds.yaml"), tmp_path / "a")
    known = expand(load_spec(root / "missions.yaml"), tmp_path / "b")
    assert len(fresh) == 18 and not {t.run_id for t in fresh} & {t.run_id for t in known}
    assert {t.run_id.split("--seed")[0] for t in fresh} == {"room-full", "lshape-full"}


def test_the_doorway_campaign_spec_flies_every_doorway_layout(tmp_path: Path) -> None:
    """benchmarks/campaigns/doorways.yaml (docs/planning.md "Doorways"): 19 runs over the seven built-in layouts."""
    from skyscout.sim.scene import builtin_scenes

    spec = load_spec(Path(__file__).resolve().parents[1] / "benchmarks" / "campaigns" / "doorways.yaml")
    tasks = expand(spec, tmp_path)
    names = {t.run_id.split("--seed")[0] for t in tasks}
    assert len(tasks) == 19 and names == {s for s in builtin_scenes() if s.startswith("door")}
    assert sum(t.run_id.startswith("doors-1.2--") for t in tasks) == 5
    assert sum(t.run_id.startswith("doors-1.0--") for t in tasks) == 5


@pytest.mark.parametrize("scene, name", [("doors-1.2", "doors-1.2"), ("room", "room"),
                                         ("scenes/flat.v2.yaml", "flat.v2"), ("/a/lshape.yml", "lshape")])
def test_the_report_names_a_built_in_scene_as_it_is_and_a_scene_file_by_its_stem(scene: str, name: str) -> None:
    from skyscout.campaign.report import scene_name

    assert scene_name(scene) == name  # 'doors-1.2' was reported as 'doors-1' (a file stem)
