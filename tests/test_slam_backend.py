"""The whole visual SLAM (§4.1) on a simulated loop flight with exact ground truth, through ``skyscout map``."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from skyscout.slam.backend import SlamBackend
from skyscout.slam.config import SlamConfig
from skyscout.slam.mapping import CellState, OccupancyMap3D, load_map_server
from skyscout.slam.memory import Memory
from skyscout.sources.tum import TumRgbdReader

KITCHEN = Path(__file__).resolve().parents[2] / "shared" / "data" / "7scenes-redkitchen"

# room: a triangle of the survey path flown 1.7 times with the same headings, so lap 2 revisits lap 1
LOOP = "3.2,2.3,1;3.6,4.7,1;1.5,3.75,1;3.2,2.3,1;3.6,4.7,1"
MAP_KEYS = {"nodes", "loop_closures", "ate_rmse_m_odometry", "ate_rmse_m_optimised", "similarity", "completeness",
            "map_update_ms"}


@pytest.fixture(scope="module")
def loop_run(tmp_path_factory: pytest.TempPathFactory) -> dict:
    cwd = tmp_path_factory.mktemp("map")
    env = dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
    r = subprocess.run([sys.executable, "-m", "skyscout", "map", "sim:room", "--waypoints", LOOP, "--json",
                        "--set", "slam.mapping.pixel_stride=8", "--set", f"run.runs_dir={cwd}"],
                       cwd=cwd, env=env, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    return json.loads(r.stdout)


@pytest.mark.slow
def test_loop_flight_closes_its_loop_and_optimisation_lowers_the_ate(loop_run: dict) -> None:
    s = loop_run
    assert MAP_KEYS <= s.keys()
    assert s["frames"] > 900 and s["tracked_ratio"] == 1.0
    assert s["loop_closures"]["accepted"] >= 3
    assert s["ate_rmse_m_optimised"] < 0.8 * s["ate_rmse_m_odometry"]
    assert s["ate_rmse_m_optimised"] < 0.02
    # the 2-D map against the ground-truth slice: eqs. 17-18 finite, most of what it calls occupied is real
    assert 0 < s["similarity"] < 20 and s["grid_false_occupied"] < 0.1
    assert 0.2 < s["completeness"] <= 1.0


@pytest.mark.slow
def test_run_folder_maps_round_trip(loop_run: dict) -> None:
    run = Path(loop_run["run_dir"])
    for name in ("map.bt", "map.pgm", "map.yaml", "map.png", "memory.db", "nodes_odometry.tum",
                 "nodes_optimised.tum", "estimate.tum", "loops.jsonl", "summary.json"):
        assert (run / name).is_file(), name
    octo = OccupancyMap3D.load_bt(run / "map.bt")
    assert len(octo.occupied_centres()) == loop_run["occupied_voxels"]  # .bt is pruned; the voxel set is not
    grid = load_map_server(run / "map.yaml")
    assert (grid.data == CellState.OCCUPIED).any() and (grid.data == CellState.FREE).any()
    loops = [json.loads(line) for line in (run / "loops.jsonl").read_text().splitlines()]
    assert sum(lp["accepted"] for lp in loops) == loop_run["loop_closures"]["accepted"]


@pytest.mark.slow
def test_memory_of_the_run_reopens(loop_run: dict) -> None:
    mem = Memory.open(Path(loop_run["run_dir"]) / "memory.db")
    try:
        assert len(mem.poses()) == loop_run["nodes"]
        assert len(mem.links("loop")) == loop_run["loop_closures"]["accepted"]
        T = np.array(list(mem.poses().values()))
        assert np.all(np.isfinite(T))
    finally:
        mem.close()


def _voxels(m: OccupancyMap3D) -> tuple[set, set]:
    """Occupied and free voxels at the finest resolution, as integer key tuples."""
    centres, sizes, occupied = m.leaves()
    res = m.resolution_m
    from skyscout.slam.mapping import _expand_leaves

    def keys(pts: np.ndarray) -> set:
        return set(map(tuple, np.floor(pts / res).astype(np.int64)))
    return (keys(_expand_leaves(centres[occupied], sizes[occupied], res)),
            keys(_expand_leaves(centres[~occupied], sizes[~occupied], res)))


def test_map_assembled_on_request_is_the_tree_of_per_node_insertion() -> None:
    """``slam.nodes.map_assembly``: deferring the ray casting to the next request changes no voxel."""
    if not (KITCHEN / "rgb.txt").is_file():
        pytest.skip(f"real data absent: {KITCHEN} (see shared/data/README.md)")
    frames = list(TumRgbdReader(KITCHEN, max_frames=120))[::2]
    backends = {}
    for mode in ("per_node", "on_request"):
        cfg = SlamConfig.model_validate({"nodes": {"map_assembly": mode, "max_interval_s": 0.3},
                                         "mapping": {"pixel_stride": 8}})
        b = SlamBackend(cfg)
        half = None
        for i, f in enumerate(frames):
            b.update(f)
            if i == len(frames) // 2:
                before = (b.stats.nodes, b.map.clouds_inserted)
                half = (before, _voxels(b.current_map()), b.map.clouds_inserted)
        backends[mode] = (b, half)
    (per, per_half), (req, req_half) = backends["per_node"], backends["on_request"]
    assert per.stats.nodes == req.stats.nodes >= 6
    n_half = per_half[0][0]
    assert per_half[0] == (n_half, n_half) and req_half[0] == (n_half, 0)  # on request: nothing cast yet ...
    assert req_half[2] == n_half and req_half[1] == per_half[1]  # ... then the same tree, voxel for voxel
    assert req.map.clouds_inserted == n_half < per.stats.nodes  # nothing cast after the request until asked
    final_per, final_req = _voxels(per.current_map()), _voxels(req.current_map())
    assert req.map.clouds_inserted == per.map.clouds_inserted == per.stats.nodes
    assert final_req == final_per and len(final_req[0]) > 1000
    # the final map: re-assembled by the compiled pass when poses moved (stale, as after an optimisation), or
    # the tree made maximum likelihood in place; either way the same voxels and the same .bt bytes
    req._map_stale = True
    req.finish()
    per.finish()
    assert _voxels(req.map) == _voxels(per.map) == final_per
    assert req.map.tree.writeBinary() == per.map.tree.writeBinary()
