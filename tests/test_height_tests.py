"""The five height tests (§5.2.1) end to end: simulated flights with exact ground truth."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from skyscout.config import Settings
from skyscout.errors import InputError
from skyscout.experiments.height_tests import HEIGHT_TESTS, course_scene, densify, parse_tests, run_height_flight

KEYS = {
    "test", "runs", "mode", "time_ground_ms", "time_height_ms", "error_cm_mean", "error_cm_std",
    "distance_cm_mean", "distance_cm_std", "angle_deg", "takeoff_max_error_m", "rejected",
}  # fmt: skip


@pytest.mark.slow
def test_height_test_cli_runs_two_runs_of_the_first_and_last_test_and_its_json_has_every_key(tmp_path):
    # tests 1 (flat floor) and 5 (tables under the path); test 4 flies below, all five in the 30-run experiment
    env = dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
    r = subprocess.run(
        [sys.executable, "-m", "skyscout", "height-test", "--test", "1,5", "--runs", "2", "--workers", "2", "--json"],
        cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600,
    )
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    rows = out["tests"]
    assert [row["test"] for row in rows] == [1, 5]
    for row in rows:
        assert KEYS <= row.keys()
        assert row["runs"] == 2 and row["crashed"] == 0
        assert row["takeoff_max_error_m"] < 0.1  # the dissertation's take-off transient was up to 1 m
        assert row["error_cm_mean"] < 3.0
        assert row["angle_deg"] < 1.0
    assert rows[0]["rejected"] == 0  # no objects under the path
    assert rows[1]["rejected"] > 20  # the tables are seen and rejected
    run = tmp_path / out["run_dir"]
    assert (run / "table2.txt").is_file() and (run / "test5_hough_seed0.png").is_file()


@pytest.mark.slow
def test_objects_under_the_path_are_rejected_and_do_not_bend_the_height():
    run = run_height_flight(HEIGHT_TESTS[3], 1, Settings(), Settings().height)
    over_table = ~run.accepted
    assert over_table.sum() > 50
    # while over a table the range is about 1 m shorter, yet the estimate follows the floor height
    assert np.median(run.height_true_m[over_table] - run.range_m[over_table]) > 0.7
    assert np.max(run.abs_error_m[over_table]) < 0.03


def test_the_zigzag_is_30_m_and_tables_can_be_removed():
    with_tables, without = course_scene(True), course_scene(False)
    assert len(with_tables.tables) == 2 and len(without.tables) == 0
    xy, s = densify(with_tables.path("zigzag"))
    assert s[-1] == pytest.approx(30.0, abs=0.1)
    assert np.allclose(xy[0], [0.0, 0.0])


def test_test_selection():
    assert parse_tests("all") == [1, 2, 3, 4, 5]
    assert parse_tests("1,5") == [1, 5]
    with pytest.raises(InputError, match="unknown height test 6"):
        parse_tests("6")
    with pytest.raises(InputError, match="--test must be"):
        parse_tests("x")
