"""STM / WM / LTM memory management with the SQLite long-term memory (§4.1.2)."""

from __future__ import annotations

import sqlite3
from pathlib import Path

import numpy as np
import pytest

from skyscout.errors import InputError
from skyscout.geometry import make_T
from skyscout.slam.config import MemoryConfig
from skyscout.slam.features import Features
from skyscout.slam.memory import Link, Memory, Node


def _features(rng: np.random.Generator, n: int, texture: np.ndarray | None = None) -> Features:
    desc = rng.integers(0, 256, (n, 32), dtype=np.uint8)
    if texture is not None:  # a repeated texture: some descriptors shared by many nodes
        desc[: texture.shape[0]] = texture
    uv = rng.uniform(0, 320, (n, 2))
    xyz = np.column_stack([rng.uniform(-1, 1, (n, 2)), rng.uniform(0.5, 4, n)])
    return Features(uv, xyz, desc)


def _pose(i: int) -> np.ndarray:
    a = 0.05 * i
    R = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    return make_T(R, np.array([0.1 * i, 0.02 * i, 1.0]))


def _same_node(a: Node, b: Node) -> None:
    assert (a.id, a.t, a.weight, a.path_m) == (b.id, b.t, b.weight, b.path_m)
    for x, y in [(a.T_world_camera, b.T_world_camera), (a.features.uv, b.features.uv),
                 (a.features.xyz_c, b.features.xyz_c), (a.features.desc, b.features.desc),
                 (a.word_ids, b.word_ids), (a.cloud, b.cloud)]:
        assert x.dtype == y.dtype and np.array_equal(x, y)


def _snapshot(mem: Memory) -> dict[int, Node]:
    """Deep copies of the STM/WM nodes (to compare after a round trip)."""
    out = {}
    for i in mem.stm_ids + mem.wm_ids:
        n = mem.node(i)
        f = n.features
        out[i] = Node(n.id, n.t, n.T_world_camera.copy(), Features(f.uv.copy(), f.xyz_c.copy(), f.desc.copy()),
                      n.word_ids.copy(), n.cloud.copy(), n.weight, n.path_m)
    return out


def _run(mem: Memory, n: int, seed: int = 0) -> dict[int, Node]:
    rng = np.random.default_rng(seed)
    texture = rng.integers(0, 256, (10, 32), dtype=np.uint8)
    made = {}
    for i in range(n):
        feats = _features(rng, 40, texture if i % 3 == 0 else None)
        cloud = rng.normal(size=(int(rng.integers(0, 50)), 3)).astype(np.float32)
        node = mem.add(float(i), _pose(i), feats, cloud)
        made[node.id] = node
        if i % 25 == 24:  # a loop link now and then (the older end may already be in LTM)
            mem.add_link(Link("loop", node.id - 20, node.id, np.eye(4), 7.0 * np.eye(6)))
        mem.end_update(processing_ms=10.0)
        assert len(mem.wm_ids) <= mem.config.wm_max_nodes
        assert len(mem.stm_ids) <= mem.config.stm_size
    return made


def test_wm_bounded_and_ltm_round_trip(tmp_path: Path) -> None:
    cfg = MemoryConfig(stm_size=5, wm_max_nodes=30, max_retrieved=3)
    db = tmp_path / "ltm.db"
    mem = Memory(cfg, db)
    made = _run(mem, 300)
    assert len(mem.wm_ids) == 30 and len(mem.stm_ids) == 5 and len(mem.ltm_ids) == 265
    assert mem.vocabulary.n_indexed == 35  # only STM + WM are indexed
    # transferred nodes are rows of the SQLite file, marked ltm
    con = sqlite3.connect(f"file:{db}?mode=ro", uri=True)
    rows = dict(con.execute("SELECT id, memory FROM nodes").fetchall())
    con.close()
    assert {i for i, m in rows.items() if m == "ltm"} == set(mem.ltm_ids)
    # retrieval brings a node's LTM neighbours back with identical data
    target = mem.ltm_ids[len(mem.ltm_ids) // 2]
    assert mem.in_ltm(target) and not mem.in_ltm(mem.wm_ids[0])
    _same_node(mem.peek(target), made[target])  # read without retrieving
    assert mem.in_ltm(target) and target not in mem.wm_ids
    got = mem.retrieve_neighbours(target, depth=1, max_count=3)  # the node itself (in LTM) first
    assert got[0] == target and set(got[1:]) == mem.neighbours(target) and len(got) == 3
    oldest = mem.ltm_ids[0]
    back = mem.retrieve([got[0], oldest])  # already in WM: skipped
    assert back == [oldest]
    for i in got + back:
        assert i in mem.wm_ids
        _same_node(mem.node(i), made[i])
    # an over-budget update transfers, the retrieved (protected) nodes go last
    before = set(mem.wm_ids)
    out = mem.end_update(processing_ms=cfg.time_budget_ms + 1)
    expected = len(before) - cfg.wm_max_nodes  # the cap; the time budget part is bounded by min_wm_nodes
    assert len(out) == expected and not set(out) & set(got + back)
    snap, links, ltm = _snapshot(mem), mem.links(), mem.ltm_ids
    stm, wm, poses = mem.stm_ids, mem.wm_ids, mem.poses()
    n_words = len(mem.vocabulary)
    mem.close()
    # reopen: same memories, nodes, links and vocabulary
    mem2 = Memory.open(db, cfg)
    assert (mem2.stm_ids, mem2.wm_ids, mem2.ltm_ids) == (stm, wm, ltm)
    assert len(mem2.vocabulary) == n_words
    for i, n in snap.items():
        _same_node(mem2.node(i), n)

    def key(lk):
        return lk.from_id, lk.to_id, lk.kind

    assert sorted(map(key, mem2.links())) == sorted(map(key, links))
    by = {key(lk): lk for lk in links}
    for lk in mem2.links():
        assert np.array_equal(lk.T_from_to, by[key(lk)].T_from_to)
        assert np.array_equal(lk.information, by[key(lk)].information)
    assert all(np.array_equal(mem2.poses()[i], poses[i]) for i in poses)
    assert mem2.retrieve(ltm[10:12]) == ltm[10:12]  # LTM rows survive the reopen unchanged
    for i in ltm[10:12]:
        _same_node(mem2.node(i), made[i])
    # the run continues: new ids, odometry link from the last node, same words found again
    last = mem2.last_id
    node = mem2.add(1000.0, _pose(301), Features(snap[last].features.uv, snap[last].features.xyz_c,
                                                 snap[last].features.desc))
    assert node.id == last + 1 and np.array_equal(node.word_ids, snap[last].word_ids)
    assert any(lk.from_id == last and lk.to_id == node.id for lk in mem2.links("odometry"))
    mem2.close()


def test_time_budget_transfers_and_usefulness() -> None:
    cfg = MemoryConfig(stm_size=2, time_budget_ms=50.0, transfer_count=2, rehearsal_similarity=0.5, min_wm_nodes=0)
    mem = Memory(cfg)
    rng = np.random.default_rng(3)
    f = _features(rng, 40)
    for i in range(8):  # nodes 1-4 distinct, 5-8 the same place (rehearsal: weight moves to the newest)
        mem.add(float(i), _pose(i), f if i >= 4 else _features(rng, 40))
        assert mem.end_update(processing_ms=1.0) == []  # under budget: no transfer, no cap
    assert [mem.node(i).weight for i in range(5, 9)] == [0, 0, 0, 3]
    assert mem.wm_ids == [1, 2, 3, 4, 5, 6] and mem.stm_ids == [7, 8]
    use = mem.usefulness()
    assert all(use[i] == pytest.approx(1.0) for i in (1, 2, 3, 4))  # all words rare, weight 0
    assert all(use[i] == pytest.approx(0.0) for i in (5, 6))  # no rare word: its words are in 5-8
    mem.mark_revisited(2)
    assert mem.usefulness()[2] == pytest.approx(2.0)
    assert mem.end_update(processing_ms=51.0) == [5, 6]  # least useful, oldest first
    assert mem.end_update(processing_ms=51.0) == [1, 3]
    assert mem.wm_ids == [2, 4] and mem.ltm_ids == [1, 3, 5, 6]
    # an update that brought k nodes into WM transfers k + 1 when over budget; never below min_wm_nodes
    mem.add(8.0, _pose(8), _features(rng, 40))  # node 9 in STM, node 7 promoted into WM
    assert len(mem.end_update(processing_ms=51.0)) == 2
    floor = Memory(MemoryConfig(stm_size=1, time_budget_ms=1.0, min_wm_nodes=3))
    for i in range(10):
        floor.add(float(i), _pose(i), _features(rng, 40))
        floor.end_update(processing_ms=100.0)
        assert len(floor.wm_ids) <= 3 or i < 3
    assert len(floor.wm_ids) == 3


def test_corrupted_or_missing_file_is_input_error_and_untouched(tmp_path: Path) -> None:
    missing = tmp_path / "none.db"
    with pytest.raises(InputError, match="none.db"):
        Memory.open(missing)
    assert not missing.exists()
    bad = tmp_path / "bad.db"
    data = np.random.default_rng(4).integers(0, 256, 8192, dtype=np.uint8).tobytes()
    bad.write_bytes(data)
    with pytest.raises(InputError, match="bad.db"):
        Memory.open(bad)
    with pytest.raises(InputError, match="bad.db"):
        Memory(MemoryConfig(), bad)  # never created over an existing file
    assert bad.read_bytes() == data
    # a real SQLite file that is not ours, and a truncated memory
    other = tmp_path / "other.db"
    con = sqlite3.connect(other)
    con.execute("CREATE TABLE x (a)")
    con.commit()
    con.close()
    before = other.read_bytes()
    with pytest.raises(InputError, match="other.db"):
        Memory.open(other)
    assert other.read_bytes() == before
    good = tmp_path / "good.db"
    mem = Memory(MemoryConfig(stm_size=1, wm_max_nodes=2), good)
    for i in range(6):
        mem.add(float(i), _pose(i), _features(np.random.default_rng(i), 30))
    mem.end_update()
    mem.close()
    cut = tmp_path / "cut.db"
    raw = good.read_bytes()
    cut.write_bytes(raw[: len(raw) // 2])
    with pytest.raises(InputError, match="cut.db"):
        Memory.open(cut)
    assert cut.read_bytes() == raw[: len(raw) // 2]
