"""Incremental ORB vocabulary, inverted index and TF-IDF similarity (§4.1.3)."""

from __future__ import annotations

import numpy as np
import pytest

from skyscout.errors import InputError
from skyscout.slam.vocabulary import Vocabulary


def _desc(rng: np.random.Generator, n: int) -> np.ndarray:
    return rng.integers(0, 256, (n, 32), dtype=np.uint8)


def _flip(rng: np.random.Generator, d: np.ndarray, bits: int) -> np.ndarray:
    """Flip ``bits`` random bits of every row (a re-observed corner)."""
    out = np.unpackbits(d, axis=1)
    for row in out:
        idx = rng.choice(256, bits, replace=False)
        row[idx] ^= 1
    return np.packbits(out, axis=1)


def test_identical_set_scores_highest_and_disjoint_zero() -> None:
    rng = np.random.default_rng(0)
    voc = Vocabulary(word_max_hamming=40)
    sets = [_desc(rng, 100) for _ in range(6)]
    for i, d in enumerate(sets):
        voc.add(i, d)
    assert len(voc) == 600  # random descriptors are ~128 bits apart: every one is a new word
    # the same descriptors, re-observed with 10 flipped bits, map to the same words
    query = voc.quantize(_flip(rng, sets[3], 10))
    assert len(voc) == 600
    s = voc.similarity(query)
    assert max(s, key=s.get) == 3
    assert s[3] == pytest.approx(1.0)
    assert all(v < 1e-9 for k, v in s.items() if k != 3)  # disjoint sets: absent or 0
    assert voc.similarity(voc.quantize(_desc(rng, 50))) == {}  # new words only: nothing shared
    # half shared: in between
    half = voc.quantize(np.concatenate([sets[1][:50], _desc(rng, 50)]))
    assert 0.3 < voc.similarity(half)[1] < 0.9


def test_idf_lower_for_words_in_every_node() -> None:
    rng = np.random.default_rng(1)
    voc = Vocabulary()
    common = _desc(rng, 20)
    for i in range(5):
        voc.add(i, np.concatenate([common, _desc(rng, 30)]))
    w_common = voc.quantize(common)
    w_rare = voc.bag(2).words[~np.isin(voc.bag(2).words, w_common)]
    assert np.all(voc.df(w_common) == 5) and np.all(voc.df(w_rare) == 1)
    assert voc.idf(w_common).max() < voc.idf(w_rare).min()
    assert voc.idf(w_common)[0] == pytest.approx(np.log(2.0))
    # a query made of common words only scores every node equally and low; rare words single one node out
    s_common = voc.similarity(w_common)
    assert len(s_common) == 5 and np.ptp(list(s_common.values())) < 1e-12
    s = voc.similarity(np.concatenate([w_common, w_rare]))
    assert max(s, key=s.get) == 2 and s[2] > 2 * max(v for k, v in s.items() if k != 2)


def test_incremental_add_keeps_word_ids_and_remove_index() -> None:
    rng = np.random.default_rng(2)
    voc = Vocabulary()
    d0 = _desc(rng, 80)
    ids0 = voc.add(0, d0)
    words0 = voc.words.copy()
    for i in range(1, 40):  # grows past the initial capacity (1024 words)
        voc.add(i, _desc(rng, 60))
    assert len(voc) == 80 + 39 * 60
    assert np.array_equal(voc.words[:80], words0)
    assert np.array_equal(voc.quantize(d0), ids0)
    # out of the index: its words are inactive (not matched, not scored) but keep their ids
    voc.remove(0)
    assert 0 not in voc.similarity(ids0)
    assert np.all(voc.df(ids0) == 0)
    voc.index(0, ids0)
    assert voc.similarity(ids0)[0] == pytest.approx(1.0)
    with pytest.raises(InputError):
        voc.index(0, ids0)
    with pytest.raises(InputError):
        voc.add(99, np.zeros((3, 16), np.uint8))


def test_nearest_is_the_exact_hamming_minimum_over_active_words_lowest_id_on_ties() -> None:
    rng = np.random.default_rng(3)
    voc = Vocabulary(word_max_hamming=40)
    base = _desc(rng, 300)
    voc.add(0, base)
    voc.add(1, _desc(rng, 200))
    voc.remove(1)  # its words are inactive now
    words = voc.words
    # queries near some words, plus exact duplicates of word rows (distance 0) and random ones
    q = np.concatenate([_flip(rng, base[:50], 12), base[50:60], _desc(rng, 40)])
    ids, dist = voc.nearest(q)
    active = np.arange(300)  # node 0's words (ids 0..299) are the only active ones
    ref = np.bitwise_count(q[:, None, :] ^ words[active][None, :, :]).sum(axis=2)
    np.testing.assert_array_equal(dist, ref.min(axis=1))
    np.testing.assert_array_equal(ids, active[ref.argmin(axis=1)])  # argmin: the first minimum
    assert np.all(dist[50:60] == 0) and np.all(ids[50:60] == np.arange(50, 60))
    # a tie: two identical words, the lower id wins
    voc2 = Vocabulary(word_max_hamming=0)
    voc2.add(0, np.concatenate([base[:1], base[:1]]))  # one batch: both copies become words 0 and 1
    assert len(voc2) == 2
    np.testing.assert_array_equal(voc2.nearest(base[:1]), ([0], [0]))
    assert voc.nearest(np.zeros((0, 32), np.uint8))[0].shape == (0,)
