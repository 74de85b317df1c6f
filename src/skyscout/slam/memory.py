"""Memory management of the SLAM back end after RTAB-Map (dissertation §4.1.2).

The map is a graph of *nodes* (key frames: pose ``T_world_camera``, features, their visual words, a compact
depth cloud) joined by *links* (odometry and loop closures, each with ``T_from_to`` and a 6x6 information
matrix). Nodes live in one of three memories:

- short-term memory (STM): the ``stm_size`` newest nodes; never searched for loop closure (they look like
  the current frame anyway);
- working memory (WM): searched for loop closure and optimised; bounded: after an update slower than
  ``time_budget_ms`` (and whenever WM exceeds ``wm_max_nodes``) the least useful WM nodes move to LTM;
- long-term memory (LTM): an SQLite database on disk (also holds every link and the vocabulary), out of the
  search and the optimisation, so the cost per frame stays nearly constant. Neighbours of a loop-closure
  hypothesis are *retrieved* from LTM back into WM.

Usefulness of a WM node (lowest first to LTM, then oldest first)::

    usefulness = weight + rare_weight * (fraction of the node's distinct words that are rare)

``weight`` is RTAB-Map's: when a new node is similar to the previous one (TF-IDF cosine >= ``
rehearsal_similarity``, RTAB-Map's rehearsal) the new node takes the previous node's weight + 1 and the
previous one drops to 0 (both are kept: each carries geometry for the map); a loop-closure revisit adds 1
(``mark_revisited``). A word is *rare* when at most ``rare_df`` indexed (STM+WM) nodes contain it. With the
default ``rare_weight`` = 1 the weight decides and the rare-word fraction (in [0, 1]) breaks ties within
one weight ("the fewest rare words go first").

The database is created new (never over an existing file) or reopened with ``Memory.open``, which first
checks it read-only (SQLite quick_check + schema) and raises ``InputError`` naming the file if it is missing
or not a skyscout memory; a rejected file is never written. ``close`` writes STM and WM to the database with
the memory each node was in, so a reopened run continues where it stopped.
"""

from __future__ import annotations

import logging
import sqlite3
from collections.abc import Iterable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Literal

import numpy as np

from skyscout.errors import InputError, SkyscoutError
from skyscout.slam.config import MemoryConfig
from skyscout.slam.features import Features
from skyscout.slam.vocabulary import DESC_BYTES, Vocabulary

log = logging.getLogger(__name__)

FORMAT = "skyscout-memory"
VERSION = "1"
LinkKind = Literal["odometry", "loop"]

_SCHEMA = """
CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE nodes (
    id INTEGER PRIMARY KEY, t REAL NOT NULL, pose BLOB NOT NULL, weight INTEGER NOT NULL, path_m REAL NOT NULL,
    memory TEXT NOT NULL, n_features INTEGER NOT NULL, uv BLOB NOT NULL, xyz_c BLOB NOT NULL, desc BLOB NOT NULL,
    words BLOB NOT NULL, n_cloud INTEGER NOT NULL, cloud BLOB NOT NULL);
CREATE TABLE links (
    from_id INTEGER NOT NULL, to_id INTEGER NOT NULL, kind TEXT NOT NULL, T BLOB NOT NULL, information BLOB NOT NULL,
    PRIMARY KEY (from_id, to_id, kind));
CREATE TABLE words (id INTEGER PRIMARY KEY, desc BLOB NOT NULL);
"""
_TABLES = {"meta", "nodes", "links", "words"}


class MemoryStateError(SkyscoutError):
    """The memory was used inconsistently (unknown node, node not in RAM, closed database)."""


@dataclass
class Node:
    """A key frame of the map graph.

    ``T_world_camera`` (4, 4) float64 (camera optical frame -> world ENU); ``features`` uv (N, 2) pixels,
    xyz_c (N, 3) camera-frame points (m), desc (N, 32) uint8; ``word_ids`` (N,) int64 word of each feature;
    ``cloud`` (M, 3) float32 compact depth cloud in the camera frame (m, as supplied); ``weight`` RTAB-Map's
    node weight; ``path_m`` odometry path length from the first node (for the loop-closure jump bound).
    """

    id: int
    t: float
    T_world_camera: np.ndarray
    features: Features
    word_ids: np.ndarray
    cloud: np.ndarray
    weight: int = 0
    path_m: float = 0.0


@dataclass(frozen=True)
class Link:
    """An edge ``from_id`` -> ``to_id``: ``T_from_to`` (4, 4) maps the ``to`` camera into the ``from`` camera;
    ``information`` (6, 6) in GTSAM's Pose3 tangent order (rotation rad, then translation m)."""

    kind: LinkKind
    from_id: int
    to_id: int
    T_from_to: np.ndarray
    information: np.ndarray = field(default_factory=lambda: np.eye(6))


def information_matrix(sigma_rot_rad: float, sigma_trans_m: float) -> np.ndarray:
    """(6, 6) diagonal information, GTSAM tangent order (rx, ry, rz, tx, ty, tz)."""
    return np.diag([sigma_rot_rad**-2] * 3 + [sigma_trans_m**-2] * 3)


def _blob(a: np.ndarray, dtype: type) -> bytes:
    return np.ascontiguousarray(a, dtype=dtype).tobytes()


def _uri(path: Path, mode: str) -> str:
    return f"{path.resolve().as_uri()}?mode={mode}"


def _check_database(path: Path) -> None:
    """Read-only check that ``path`` is an intact skyscout memory; InputError naming the file otherwise."""
    if not path.is_file():
        raise InputError(f"memory database {path} does not exist")
    try:
        con = sqlite3.connect(_uri(path, "ro"), uri=True)
        try:
            check = con.execute("PRAGMA quick_check").fetchone()
            if check is None or check[0] != "ok":
                raise InputError(f"memory database {path} is corrupted (quick_check: {check})")
            tables = {r[0] for r in con.execute("SELECT name FROM sqlite_master WHERE type='table'")}
            if not _TABLES <= tables:
                raise InputError(f"{path} is not a skyscout memory database (tables {sorted(tables)})")
            meta = dict(con.execute("SELECT key, value FROM meta").fetchall())
        finally:
            con.close()
    except sqlite3.Error as exc:
        raise InputError(f"memory database {path} cannot be read: {exc}") from exc
    if meta.get("format") != FORMAT or meta.get("version") != VERSION:
        raise InputError(f"{path} is not a skyscout memory database v{VERSION} (meta {meta})")


class Memory:
    """STM / WM / LTM graph memory (§4.1.2). ``path`` None keeps the LTM in an in-RAM SQLite database.

    Per key frame: ``add`` (-> Node, in STM; odometry link to the previous node), the loop closure searches
    ``wm_ids`` and may ``add_link`` / ``mark_revisited`` / ``retrieve_neighbours``, then ``end_update`` with
    the update's processing time moves nodes to LTM if over budget.
    """

    def __init__(self, config: MemoryConfig | None = None, path: str | Path | None = None,
                 word_max_hamming: int = 40, odometry_information: np.ndarray | None = None) -> None:
        self.config = config or MemoryConfig()
        self.path = None if path is None else Path(path)
        self.odometry_information = (information_matrix(0.01, 0.02) if odometry_information is None
                                     else np.asarray(odometry_information, float))
        self.vocabulary = Vocabulary(word_max_hamming)
        self._nodes: dict[int, Node] = {}  # STM + WM, in RAM
        self._stm: list[int] = []  # oldest first
        self._wm: dict[int, None] = {}  # ordered set
        self._ltm: set[int] = set()
        self._ltm_pose: dict[int, np.ndarray] = {}
        self._links: dict[tuple[int, int, str], Link] = {}
        self._adj: dict[int, set[int]] = {}
        self._protected: set[int] = set()
        self._entered = 0  # nodes that entered WM (from STM or LTM) since the last end_update
        self._next_id = 1
        self._last_id: int | None = None
        self._last_path_m = 0.0
        self._words_saved = 0
        if self.path is None:
            self._db = sqlite3.connect(":memory:")
        else:
            if self.path.exists():
                raise InputError(f"memory database {self.path} already exists; reopen it with Memory.open")
            try:
                self._db = sqlite3.connect(_uri(self.path, "rwc"), uri=True)
            except sqlite3.Error as exc:
                raise InputError(f"cannot create memory database {self.path}: {exc}") from exc
        self._pragmas()
        self._db.executescript(_SCHEMA)
        self._db.executemany("INSERT INTO meta VALUES (?, ?)",
                             [("format", FORMAT), ("version", VERSION), ("word_max_hamming", str(word_max_hamming))])
        self._db.commit()

    # ------------------------------------------------------------------ open / close
    @classmethod
    def open(cls, path: str | Path, config: MemoryConfig | None = None) -> Memory:
        """Reopen a run's database: STM, WM and LTM as they were at ``close``. InputError naming the file if it
        is missing or not an intact skyscout memory; the file is only opened for writing after the check."""
        path = Path(path)
        _check_database(path)
        self = cls.__new__(cls)
        self.config = config or MemoryConfig()
        self.path = path
        self._db = sqlite3.connect(_uri(path, "rw"), uri=True)
        self._pragmas()
        try:
            self._load()
        except (sqlite3.Error, ValueError, KeyError) as exc:
            self._db.close()
            raise InputError(f"memory database {path} is inconsistent: {exc}") from exc
        return self

    def _pragmas(self) -> None:
        self._db.execute(f"PRAGMA synchronous = {self.config.db_synchronous.upper()}")

    def _load(self) -> None:
        db = self._db
        meta = dict(db.execute("SELECT key, value FROM meta").fetchall())
        words = [r[0] for r in db.execute("SELECT desc FROM words ORDER BY id")]
        w = np.frombuffer(b"".join(words), np.uint8).reshape(-1, DESC_BYTES) if words else None
        self.vocabulary = Vocabulary(int(meta["word_max_hamming"]), w)
        self._words_saved = len(self.vocabulary)
        info = meta.get("odometry_information")
        self.odometry_information = (np.frombuffer(bytes.fromhex(info), np.float64).reshape(6, 6).copy()
                                     if info else information_matrix(0.01, 0.02))
        self._nodes, self._stm, self._wm, self._ltm, self._ltm_pose = {}, [], {}, set(), {}
        self._links, self._adj, self._protected = {}, {}, set()
        self._entered = 0
        for row in db.execute("SELECT id, memory, pose FROM nodes ORDER BY id"):
            nid, mem = int(row[0]), row[1]
            if mem == "ltm":
                self._ltm.add(nid)
                self._ltm_pose[nid] = np.frombuffer(row[2], np.float64).reshape(4, 4).copy()
            else:
                node = self._read_node(nid)
                self._nodes[nid] = node
                self.vocabulary.index(nid, node.word_ids)
                if mem == "stm":
                    self._stm.append(nid)
                else:
                    self._wm[nid] = None
        for fr, to, kind, T, inf in db.execute("SELECT from_id, to_id, kind, T, information FROM links"):
            link = Link(kind, int(fr), int(to), np.frombuffer(T, np.float64).reshape(4, 4).copy(),
                        np.frombuffer(inf, np.float64).reshape(6, 6).copy())
            self._put_link(link)
        self._next_id = int(meta.get("next_id", "1"))
        last = meta.get("last_id")
        self._last_id = int(last) if last else None
        self._last_path_m = float(meta.get("last_path_m", "0"))

    def flush(self) -> None:
        """Write STM and WM nodes (with the memory they are in), new words and the counters to the database."""
        self._save_words()
        for nid, node in self._nodes.items():
            self._write_node(node, "stm" if nid in self._stm else "wm")
        meta = {"next_id": str(self._next_id), "last_id": "" if self._last_id is None else str(self._last_id),
                "last_path_m": repr(self._last_path_m),
                "odometry_information": self.odometry_information.tobytes().hex()}
        self._db.executemany("INSERT OR REPLACE INTO meta VALUES (?, ?)", list(meta.items()))
        self._db.commit()

    def close(self) -> None:
        """Flush and close the database (the object is unusable afterwards)."""
        self.flush()
        self._db.close()

    # ------------------------------------------------------------------ queries
    @property
    def stm_ids(self) -> list[int]:
        return list(self._stm)

    @property
    def wm_ids(self) -> list[int]:
        """Nodes searched for loop closure (WM without STM), ascending ids."""
        return sorted(self._wm)

    @property
    def ltm_ids(self) -> list[int]:
        return sorted(self._ltm)

    @property
    def last_id(self) -> int | None:
        return self._last_id

    def __contains__(self, node_id: int) -> bool:
        return node_id in self._nodes or node_id in self._ltm

    def node(self, node_id: int) -> Node:
        """A node in STM or WM (LTM nodes must be retrieved first)."""
        try:
            return self._nodes[node_id]
        except KeyError:
            where = "in LTM (retrieve it first)" if node_id in self._ltm else "unknown"
            raise MemoryStateError(f"node {node_id} is {where}") from None

    def in_ltm(self, node_id: int) -> bool:
        return node_id in self._ltm

    def peek(self, node_id: int) -> Node:
        """A node from STM/WM (the live object) or, for an LTM node, a copy read from SQLite without
        retrieving it (it stays in LTM, out of the search and the optimisation): e.g. to rebuild the map."""
        if node_id in self._nodes:
            return self._nodes[node_id]
        if node_id in self._ltm:
            return self._read_node(node_id)
        raise MemoryStateError(f"node {node_id} is unknown")

    def links(self, kind: LinkKind | None = None) -> list[Link]:
        return [lk for lk in self._links.values() if kind is None or lk.kind == kind]

    def neighbours(self, node_id: int) -> set[int]:
        return set(self._adj.get(node_id, ()))

    def poses(self) -> dict[int, np.ndarray]:
        """{id: T_world_camera (4, 4)} of every node (STM, WM and LTM)."""
        out = {nid: n.T_world_camera for nid, n in self._nodes.items()}
        out.update(self._ltm_pose)
        return dict(sorted(out.items()))

    def graph(self) -> tuple[dict[int, np.ndarray], list[Link], dict[int, np.ndarray]]:
        """The optimisation problem of §4.1.4: poses of STM+WM nodes, links touching them, and the poses of
        LTM nodes at the other end of such links (anchors: held fixed)."""
        poses = {nid: n.T_world_camera for nid, n in self._nodes.items()}
        links = [lk for lk in self._links.values() if lk.from_id in poses or lk.to_id in poses]
        anchors = {i: self._ltm_pose[i] for lk in links for i in (lk.from_id, lk.to_id) if i in self._ltm}
        return poses, links, anchors

    def set_poses(self, poses: dict[int, np.ndarray]) -> None:
        """Write corrected poses (e.g. from the pose graph) back into STM/WM nodes (LTM ones are ignored)."""
        for nid, T in poses.items():
            if nid in self._nodes:
                self._nodes[nid].T_world_camera = np.array(T, dtype=np.float64)

    def usefulness(self, node_ids: Iterable[int] | None = None) -> dict[int, float]:
        """{id: weight + rare_weight * rare-word fraction} of indexed nodes (default: WM)."""
        ids = list(self._wm) if node_ids is None else list(node_ids)
        if not ids:
            return {}
        voc = self.vocabulary
        bags = [voc.bag(i) for i in ids]
        sizes = np.array([b.words.size for b in bags])
        words = np.concatenate([b.words for b in bags]) if bags else np.zeros(0, np.int64)
        owner = np.repeat(np.arange(len(ids)), sizes)
        rare = np.bincount(owner, weights=(voc.df(words) <= self.config.rare_df).astype(float), minlength=len(ids))
        frac = rare / np.maximum(sizes, 1)
        return {i: float(self._nodes[i].weight + self.config.rare_weight * f) for i, f in zip(ids, frac, strict=True)}

    # ------------------------------------------------------------------ updates
    def add(self, t: float, T_world_camera: np.ndarray, features: Features, cloud: np.ndarray | None = None,
            link_previous: bool = True, information: np.ndarray | None = None) -> Node:
        """A new key frame into STM: quantise its descriptors, odometry link from the previous node
        (``T_prev_new`` from the two poses, ``information`` (6, 6) or the default), rehearsal weight update.

        ``T_world_camera`` (4, 4); ``cloud`` (M, 3) float32 camera-frame points (None = empty).
        """
        T = np.array(T_world_camera, dtype=np.float64)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise InputError(f"T_world_camera must be a finite (4, 4) matrix, got shape {T.shape}")
        cl = np.zeros((0, 3), np.float32) if cloud is None else np.ascontiguousarray(cloud, dtype=np.float32)
        if cl.ndim != 2 or cl.shape[1] != 3:
            raise InputError(f"cloud must be (M, 3), got {cl.shape}")
        nid = self._next_id
        self._next_id += 1
        words = self.vocabulary.add(nid, features.desc)
        prev = self._nodes.get(self._last_id) if self._last_id is not None else None
        path = self._last_path_m
        if prev is not None:
            path += float(np.linalg.norm(T[:3, 3] - prev.T_world_camera[:3, 3]))
        node = Node(nid, float(t), T, features, words, cl, 0, path)
        self._nodes[nid] = node
        self._stm.append(nid)
        if prev is not None and link_previous:
            self.add_link(Link("odometry", prev.id, nid, np.linalg.inv(prev.T_world_camera) @ T,
                               self.odometry_information if information is None else np.asarray(information, float)))
        if prev is not None and self.config.rehearsal_similarity < 1.0:  # §4.1.2 rehearsal (RTAB-Map weight)
            s = self.vocabulary.similarity(words, only=[prev.id]).get(prev.id, 0.0)
            if s >= self.config.rehearsal_similarity:
                node.weight = prev.weight + 1
                prev.weight = 0
        self._last_id, self._last_path_m = nid, path
        while len(self._stm) > self.config.stm_size:
            self._wm[self._stm.pop(0)] = None
            self._entered += 1
        return node

    def add_link(self, link: Link) -> None:
        """Add (or replace) a link; both nodes must exist. Written to the database (committed by
        ``end_update`` / ``flush``)."""
        for i in (link.from_id, link.to_id):
            if i not in self:
                raise MemoryStateError(f"link {link.kind} {link.from_id}->{link.to_id}: node {i} unknown")
        link = replace(link, T_from_to=np.array(link.T_from_to, float), information=np.array(link.information, float))
        self._put_link(link)
        self._db.execute("INSERT OR REPLACE INTO links VALUES (?, ?, ?, ?, ?)",
                         (link.from_id, link.to_id, link.kind, _blob(link.T_from_to, np.float64),
                          _blob(link.information, np.float64)))

    def _put_link(self, link: Link) -> None:
        self._links[(link.from_id, link.to_id, link.kind)] = link
        self._adj.setdefault(link.from_id, set()).add(link.to_id)
        self._adj.setdefault(link.to_id, set()).add(link.from_id)

    def mark_revisited(self, node_id: int) -> None:
        """A loop closure revisited this node: weight + 1 (§4.1.2)."""
        self.node(node_id).weight += 1

    def end_update(self, processing_ms: float | None = None) -> list[int]:
        """Close an update: if ``processing_ms`` > ``time_budget_ms`` move ``transfer_count`` WM nodes to LTM,
        and always enough to keep WM <= ``wm_max_nodes`` (if set). Lowest usefulness first, then oldest;
        nodes retrieved during this update go last. Returns the transferred ids."""
        c = self.config
        n = 0
        if processing_ms is not None and processing_ms > c.time_budget_ms and len(self._wm) > c.min_wm_nodes:
            # more than this update brought in (promoted from STM + retrieved), so WM shrinks while over budget
            n = min(max(c.transfer_count, self._entered + 1), len(self._wm) - c.min_wm_nodes)
        self._entered = 0
        if c.wm_max_nodes:
            n = max(n, len(self._wm) - c.wm_max_nodes)
        n = min(n, len(self._wm))
        out: list[int] = []
        if n > 0:
            use = self.usefulness()
            order = sorted(self._wm, key=lambda i: (i in self._protected, use[i], i))
            out = order[:n]
            self._transfer(out)
        self._protected.clear()
        self._db.commit()  # one transaction per update (links added, nodes transferred)
        return out

    def _transfer(self, ids: list[int]) -> None:
        """WM -> LTM (§4.1.2): write to SQLite, out of the vocabulary index and RAM."""
        self._save_words()
        for nid in ids:
            node = self._nodes.pop(nid)
            self._write_node(node, "ltm")
            self.vocabulary.remove(nid)
            del self._wm[nid]
            self._ltm.add(nid)
            self._ltm_pose[nid] = node.T_world_camera.copy()
        log.debug("transferred %d nodes to LTM (WM %d, LTM %d)", len(ids), len(self._wm), len(self._ltm))

    def retrieve(self, node_ids: Iterable[int]) -> list[int]:
        """LTM -> WM (§4.1.2): load the given LTM nodes back (same data), index them; returns the loaded ids."""
        out = []
        for nid in node_ids:
            if nid not in self._ltm:
                continue
            node = self._read_node(nid)
            self._ltm.discard(nid)
            self._ltm_pose.pop(nid, None)
            self._nodes[nid] = node
            self.vocabulary.index(nid, node.word_ids)
            self._wm[nid] = None
            self._entered += 1
            self._protected.add(nid)
            out.append(nid)
        if out:
            log.debug("retrieved %s from LTM", out)
        return out

    def retrieve_neighbours(self, node_id: int, depth: int | None = None, max_count: int | None = None) -> list[int]:
        """Retrieve LTM nodes within ``depth`` links of ``node_id`` (breadth first, nearest and then newest
        first), at most ``max_count`` (defaults: ``retrieval_depth``, ``max_retrieved``)."""
        depth = self.config.retrieval_depth if depth is None else depth
        max_count = self.config.max_retrieved if max_count is None else max_count
        if max_count <= 0:
            return []
        seen, frontier, wanted = {node_id}, [node_id], []
        if node_id in self._ltm:
            wanted.append(node_id)
        for _ in range(depth):
            nxt = []
            for i in frontier:
                for j in sorted(self._adj.get(i, ()), reverse=True):
                    if j not in seen:
                        seen.add(j)
                        nxt.append(j)
                        if j in self._ltm:
                            wanted.append(j)
            frontier = nxt
        return self.retrieve(wanted[:max_count])

    # ------------------------------------------------------------------ SQLite rows
    def _save_words(self) -> None:
        w = self.vocabulary.words
        if w.shape[0] > self._words_saved:
            rows = [(i, w[i].tobytes()) for i in range(self._words_saved, w.shape[0])]
            self._db.executemany("INSERT OR REPLACE INTO words VALUES (?, ?)", rows)
            self._words_saved = w.shape[0]

    def _write_node(self, node: Node, memory: str) -> None:
        f = node.features
        self._db.execute(
            "INSERT OR REPLACE INTO nodes VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
            (node.id, node.t, _blob(node.T_world_camera, np.float64), int(node.weight), float(node.path_m), memory,
             len(f), _blob(f.uv, np.float64), _blob(f.xyz_c, np.float64), _blob(f.desc, np.uint8),
             _blob(node.word_ids, np.int64), int(node.cloud.shape[0]), _blob(node.cloud, np.float32)))

    def _read_node(self, nid: int) -> Node:
        row = self._db.execute("SELECT t, pose, weight, path_m, n_features, uv, xyz_c, desc, words, n_cloud, cloud "
                               "FROM nodes WHERE id = ?", (nid,)).fetchone()
        if row is None:
            raise MemoryStateError(f"node {nid} is not in the database {self.path or ':memory:'}")
        t, pose, weight, path_m, n, uv, xyz, desc, words, m, cloud = row

        def arr(b: bytes, dtype: type, shape: tuple[int, ...]) -> np.ndarray:
            return np.frombuffer(b, dtype).reshape(shape).copy()

        feats = Features(arr(uv, np.float64, (n, 2)), arr(xyz, np.float64, (n, 3)),
                         arr(desc, np.uint8, (n, DESC_BYTES)))
        return Node(nid, float(t), arr(pose, np.float64, (4, 4)), feats, arr(words, np.int64, (n,)),
                    arr(cloud, np.float32, (m, 3)), int(weight), float(path_m))
