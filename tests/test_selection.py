"""Viterbi against brute force; captured sentences; fall-back; baselines."""

from __future__ import annotations

import itertools
import logging

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from vss_core.graph.selection import (
    SelectionGraph,
    candidates,
    greedy_tiles,
    path_log_prob,
    random_units,
    viterbi,
)
from vss_core.graph.units import make_units


@st.composite
def graphs(draw):
    n_units = draw(st.integers(2, 7))
    seed = draw(st.integers(0, 2**31))
    rng = np.random.default_rng(seed)
    prob = rng.random((n_units, n_units)).astype(np.float32)
    prob[rng.random((n_units, n_units)) < 0.3] = 0.0  # pruned edges
    length = draw(st.integers(1, 5))
    cands = [np.unique(rng.integers(0, n_units, size=draw(st.integers(1, 4))))
             for _ in range(length)]
    if draw(st.booleans()):  # candidates in any order (not only sorted runs)
        cands = [rng.permutation(c) for c in cands]
    return prob, cands


@settings(max_examples=200, deadline=None)
@given(graphs())
def test_viterbi_equals_brute_force(g):
    prob, cands = g
    path, score = viterbi(prob, cands)
    best = max(path_log_prob(prob, list(p)) for p in itertools.product(*cands))
    assert np.isclose(score, best, rtol=1e-12, atol=1e-9)
    assert np.isclose(path_log_prob(prob, path), best, rtol=1e-12, atol=1e-9)
    assert all(u in c for u, c in zip(path, cands))


def corpus_units():
    """Two sessions; session b says 'sil p æ t s sil', session a other things."""
    sess = [{"name": "a", "frame_start": 0, "n_frames": 40},
            {"name": "b", "frame_start": 40, "n_frames": 40}]
    rows = []
    for name, phones in (("a", ["sil", "t", "æ", "p", "ɪ", "n", "sil"]),
                         ("b", ["sil", "p", "æ", "t", "s", "sil"])):
        edges = np.linspace(0, 1.5, len(phones) + 1)
        rows += [(name, a, b, p) for a, b, p in zip(edges[:-1], edges[1:], phones)]
    s, a, b, p = zip(*rows)
    return make_units(sess, np.array(s), np.array(a), np.array(b), np.array(p), 25.0)


def graph_for(units, seed=0):
    rng = np.random.default_rng(seed)
    n = len(units)
    prob = (rng.random((n, n)) * 0.8).astype(np.float32)
    for i in range(n - 1):
        if units.session[i] == units.session[i + 1]:
            prob[i, i + 1] = 1.0  # playing on
    return prob


def test_captured_sentence_selects_its_own_units():
    u = corpus_units()
    prob = graph_for(u)
    target = ["sil", "p", "æ", "t", "s", "sil"]
    cands = candidates(target, u)
    path, score = viterbi(prob, cands.units)
    # session b's units, contiguous (session a's labels end 0.1 s before its last frame:
    # that gap is a silence unit of its own, unit 7, so b's units start at 8)
    assert u.interval[7] == -1 and u.cls[7] == "sil"
    assert path == list(range(8, 14))
    assert score == 0.0  # all joins are playing on


def test_missing_class_falls_back_to_viseme(caplog):
    u = corpus_units()
    prob = graph_for(u)
    with caplog.at_level(logging.WARNING):
        cands = candidates(["sil", "m", "æ", "θ", "sil"], u)  # no m, no θ in the corpus
    assert [(t, w) for t, w, _ in cands.substitutions] == [(1, "m"), (3, "θ/ð")]
    assert "substituted" in caplog.text and "m -> p/b" in caplog.text
    assert set(u.cls[cands.units[1]]) == {"p/b"}  # bilabial viseme
    path, _ = viterbi(prob, cands.units)
    assert len(path) == 5


def test_greedy_prefers_long_tiles_and_random_is_seeded():
    u = corpus_units()
    prob = graph_for(u)
    cands = candidates(["sil", "p", "æ", "t", "s", "sil"], u).units
    assert greedy_tiles(prob, cands, u) == list(range(8, 14))
    r1, r2 = random_units(cands, 3), random_units(cands, 3)
    assert r1 == r2 and all(x in c for x, c in zip(r1, cands))


@settings(max_examples=100, deadline=None)
@given(graphs(), st.integers(0, 2**31))
def test_viterbi_with_target_costs_equals_brute_force(g, seed):
    prob, cands = g
    rng = np.random.default_rng(seed)
    costs = [rng.random(len(c)) * 3 for c in cands]
    cost_of = [dict(zip(c.tolist(), k)) for c, k in zip(cands, costs)]
    path, score = viterbi(prob, cands, costs=costs)

    def total(p):
        return path_log_prob(prob, list(p)) - sum(cost_of[t][u] for t, u in enumerate(p))

    best = max(total(p) for p in itertools.product(*cands))
    assert np.isclose(score, best, rtol=1e-9, atol=1e-9)
    assert np.isclose(total(path), best, rtol=1e-9, atol=1e-9)


def test_selection_graph_equals_plain_viterbi():
    u = corpus_units()
    prob = graph_for(u, seed=4)
    sg = SelectionGraph(prob, u)
    for target in (["sil", "t", "ɪ", "n", "sil"], ["p", "æ", "p", "æ", "t", "s"]):
        cands = candidates(target, u).units
        path, score = sg.viterbi(cands)
        ref_path, ref_score = viterbi(prob, cands)
        assert np.isclose(score, ref_score) and path_log_prob(prob, path) == \
            path_log_prob(prob, ref_path)
        assert all(p in c for p, c in zip(path, cands))
        costs = [np.linspace(0, 2, len(c)) for c in cands]
        path, score = sg.viterbi(cands, costs)
        ref_path, ref_score = viterbi(prob, cands, costs=costs)
        assert np.isclose(score, ref_score)


def test_a_nan_target_cost_never_wins():
    """A NaN cost loses every comparison, as it did in the compiled kernel."""
    prob = np.full((4, 4), 0.5, np.float32)
    path, score = viterbi(prob, [np.array([0, 1]), np.array([2, 3])],
                          costs=[np.array([np.nan, 0.0]), np.array([0.0, 0.0])])
    assert path == [1, 2] and np.isclose(score, np.log(np.float32(0.5)))
    path, _ = viterbi(prob, [np.array([0, 1])], costs=[np.array([np.nan, 1.0])])
    assert path == [1]
