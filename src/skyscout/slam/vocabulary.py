"""Incremental visual vocabulary of binary ORB words with an inverted index and TF-IDF scoring (§4.1.3).

RTAB-Map builds its bag-of-words incrementally: each new node's descriptors are quantised to their nearest
word; a descriptor whose nearest word is farther than ``word_max_hamming`` bits becomes a new word. Words
are never renumbered (ids are stable for the whole run and on disk). Only *indexed* nodes (the short-term
and working memories, §4.1.2) are in the inverted index; a word referenced by no indexed node is inactive
and skipped by the nearest-word search (RTAB-Map moves such words to LTM with their nodes), so the cost of
a query follows the size of the working memory, not of the whole run.

Similarity of a query to an indexed node: cosine of their TF-IDF vectors, tf = count / node size,
idf = log(1 + N / df) with N indexed nodes and df the indexed nodes that contain the word (the smoothed
form keeps a score when only a few nodes are indexed; a word in every node still weighs least, log 2).
"""

from __future__ import annotations

import logging
from collections.abc import Iterable
from dataclasses import dataclass

import numba
import numpy as np

from skyscout.errors import InputError

log = logging.getLogger(__name__)

DESC_BYTES = 32  # ORB: 256 bits


@dataclass(frozen=True)
class Bag:
    """A node's bag of words: ``words`` (U,) unique word ids (int64, sorted), ``counts`` (U,) occurrences."""

    words: np.ndarray
    counts: np.ndarray

    @staticmethod
    def of(word_ids: np.ndarray) -> Bag:
        w, c = np.unique(np.asarray(word_ids, dtype=np.int64), return_counts=True)
        return Bag(w, c.astype(np.int64))


@numba.njit(cache=True, nogil=True)
def _nearest_rows(q: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Exact nearest row of ``w`` (K, 4) uint64 for each row of ``q`` (N, 4) uint64 by Hamming distance:
    (N,) first row index of the minimum, (N,) distance. SWAR popcount, which LLVM turns into POPCNT."""
    n, k = q.shape[0], w.shape[0]
    arg = np.full(n, -1, np.int64)
    best = np.full(n, 257, np.int64)
    m1, m2, m4 = np.uint64(0x5555555555555555), np.uint64(0x3333333333333333), np.uint64(0x0F0F0F0F0F0F0F0F)
    h01, one, two, four, s56 = np.uint64(0x0101010101010101), np.uint64(1), np.uint64(2), np.uint64(4), np.uint64(56)
    for i in range(n):
        b, bj = 257, -1
        for j in range(k):
            d = 0
            for c in range(4):
                v = q[i, c] ^ w[j, c]
                v = v - ((v >> one) & m1)
                v = (v & m2) + ((v >> two) & m2)
                v = (v + (v >> four)) & m4
                d += int((v * h01) >> s56)
            if d < b:
                b, bj = d, j
        arg[i], best[i] = bj, b
    return arg, best


def _check_desc(desc: np.ndarray) -> np.ndarray:
    d = np.asarray(desc)
    if d.ndim != 2 or d.shape[1] != DESC_BYTES or d.dtype != np.uint8:
        raise InputError(f"descriptors must be (N, {DESC_BYTES}) uint8, got {d.shape} {d.dtype}")
    return np.ascontiguousarray(d)


class Vocabulary:
    """Binary words (W, 32) uint8, document frequencies over indexed nodes, and the nodes' bags.

    ``add(node_id, desc)`` quantises (creating words as needed) and indexes a node; ``index`` re-indexes a
    node whose word ids are known (retrieval from LTM); ``remove`` takes a node out of the index (transfer to
    LTM); ``similarity`` scores a query against the indexed nodes.
    """

    def __init__(self, word_max_hamming: int = 40, words: np.ndarray | None = None) -> None:
        self.word_max_hamming = int(word_max_hamming)
        w = np.zeros((0, DESC_BYTES), np.uint8) if words is None else _check_desc(words)
        self._words = np.zeros((max(1024, 2 * w.shape[0]), DESC_BYTES), np.uint8)
        self._words[: w.shape[0]] = w
        self._n_words = int(w.shape[0])
        self._df = np.zeros(self._words.shape[0], np.int64)  # indexed nodes containing each word
        self._bags: dict[int, Bag] = {}
        _nearest_rows(np.zeros((1, 4), np.uint64), np.zeros((1, 4), np.uint64))  # compile (or load) now, not mid-flight

    # ------------------------------------------------------------------ words
    def __len__(self) -> int:
        return self._n_words

    @property
    def words(self) -> np.ndarray:
        """(W, 32) uint8 word descriptors; row i is word id i (a view; do not modify)."""
        return self._words[: self._n_words]

    @property
    def n_indexed(self) -> int:
        return len(self._bags)

    def bag(self, node_id: int) -> Bag:
        return self._bags[node_id]

    def df(self, word_ids: np.ndarray) -> np.ndarray:
        """(K,) document frequencies of ``word_ids`` over the indexed nodes."""
        return self._df[np.asarray(word_ids, dtype=np.int64)]

    def idf(self, word_ids: np.ndarray) -> np.ndarray:
        """(K,) inverse document frequencies log(1 + N / df); 0 for words no indexed node contains."""
        df = self.df(word_ids).astype(np.float64)
        n = max(self.n_indexed, 1)
        return np.where(df > 0, np.log1p(n / np.maximum(df, 1.0)), 0.0)

    def _grow(self, need: int) -> None:
        if need <= self._words.shape[0]:
            return
        cap = max(need, 2 * self._words.shape[0])
        words = np.zeros((cap, DESC_BYTES), np.uint8)
        words[: self._n_words] = self._words[: self._n_words]
        df = np.zeros(cap, np.int64)
        df[: self._n_words] = self._df[: self._n_words]
        self._words, self._df = words, df

    def nearest(self, desc: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Nearest *active* word (referenced by an indexed node) of each descriptor.

        ``desc`` (N, 32) uint8 -> (word ids (N,) int64, -1 if no active word; Hamming distances (N,) int64).
        Exact brute force, O(N x active words), the lowest word id on ties (as OpenCV's BFMatcher, which it
        replaced: 3.7x faster side by side, 600 x 20000 descriptors, the same matches).
        """
        d = _check_desc(desc)
        ids = np.full(d.shape[0], -1, np.int64)
        dist = np.full(d.shape[0], 257, np.int64)
        active = np.flatnonzero(self._df[: self._n_words] > 0)
        if active.size == 0 or d.shape[0] == 0:
            return ids, dist
        rows, h = _nearest_rows(d.view(np.uint64), np.ascontiguousarray(self._words[active]).view(np.uint64))
        return active[rows], h

    def quantize(self, desc: np.ndarray) -> np.ndarray:
        """Word id of each descriptor (N,) int64, creating a word for each descriptor farther than
        ``word_max_hamming`` from every active word. Existing ids never change."""
        d = _check_desc(desc)
        ids, dist = self.nearest(d)
        new = (ids < 0) | (dist > self.word_max_hamming)
        n_new = int(new.sum())
        if n_new:
            self._grow(self._n_words + n_new)
            self._words[self._n_words: self._n_words + n_new] = d[new]
            ids[new] = np.arange(self._n_words, self._n_words + n_new)
            self._n_words += n_new
        return ids

    # ------------------------------------------------------------------ index
    def add(self, node_id: int, desc: np.ndarray) -> np.ndarray:
        """Quantise ``desc`` (N, 32) and index the node; returns its word ids (N,) int64 aligned with ``desc``."""
        ids = self.quantize(desc)
        self.index(node_id, ids)
        return ids

    def index(self, node_id: int, word_ids: np.ndarray) -> None:
        """Put a node with known word ids (N,) into the inverted index."""
        if node_id in self._bags:
            raise InputError(f"node {node_id} is already indexed")
        bag = Bag.of(word_ids)
        if bag.words.size and bag.words[-1] >= self._n_words:
            raise InputError(f"node {node_id} references word {bag.words[-1]} beyond the vocabulary ({self._n_words})")
        self._bags[node_id] = bag
        self._df[bag.words] += 1

    def remove(self, node_id: int) -> None:
        """Take a node out of the inverted index (its words stay in the vocabulary)."""
        bag = self._bags.pop(node_id)
        self._df[bag.words] -= 1

    # ------------------------------------------------------------------ scoring
    def similarity(self, word_ids: np.ndarray, only: Iterable[int] | None = None,
                   exclude: Iterable[int] = ()) -> dict[int, float]:
        """Cosine similarity in [0, 1] of TF-IDF vectors between a query (word ids (N,)) and the indexed nodes
        (all, or those in ``only``), except ``exclude``. Nodes sharing no word are absent (score 0)."""
        q = Bag.of(word_ids)
        q = Bag(q.words[q.words < self._n_words], q.counts[q.words < self._n_words])
        ex = set(exclude)
        pool = self._bags.items() if only is None else ((i, self._bags[i]) for i in only if i in self._bags)
        cand = [(nid, b) for nid, b in pool if nid not in ex]
        if not cand or q.words.size == 0:
            return {}
        n = max(self.n_indexed, 1)
        idf_all = np.zeros(self._n_words)
        df = self._df[: self._n_words]
        pos = df > 0
        idf_all[pos] = np.log1p(n / df[pos])
        qw = np.zeros(self._n_words)
        qw[q.words] = q.counts / q.counts.sum() * idf_all[q.words]
        q_norm = float(np.linalg.norm(qw[q.words]))
        node_ids = np.array([nid for nid, _ in cand], np.int64)
        sizes = np.array([b.words.size for _, b in cand], np.int64)
        words = np.concatenate([b.words for _, b in cand])
        counts = np.concatenate([b.counts for _, b in cand]).astype(np.float64)
        owner = np.repeat(np.arange(len(cand)), sizes)
        totals = np.bincount(owner, weights=counts, minlength=len(cand))
        v = counts / totals[owner] * idf_all[words]
        norms = np.sqrt(np.bincount(owner, weights=v * v, minlength=len(cand)))
        dots = np.bincount(owner, weights=v * qw[words], minlength=len(cand))
        ok = (dots > 0) & (norms > 0) & (q_norm > 0)
        scores = np.zeros(len(cand))
        scores[ok] = dots[ok] / (norms[ok] * q_norm)
        return {int(node_ids[i]): float(min(scores[i], 1.0)) for i in np.flatnonzero(scores > 0)}
