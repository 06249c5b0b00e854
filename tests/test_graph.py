"""Units and the unit graph against brute force on small data."""

from __future__ import annotations

import numpy as np

from vss_core.graph.edges import best_stitches, build_graph, phonotactic_pairs
from vss_core.graph.units import make_units
from vss_core.params import GraphParams

SESSIONS = [{"name": "a", "frame_start": 0, "n_frames": 30},
            {"name": "b", "frame_start": 30, "n_frames": 20}]
# (session, start, end, phone) in seconds at 25 fps
INTERVALS = [("a", 0.0, 0.2, "sil"), ("a", 0.2, 0.36, "p"), ("a", 0.36, 0.6, "æ"),
             ("a", 0.6, 0.8, "t"), ("a", 0.8, 1.2, "sil"),
             ("b", 0.0, 0.16, "sil"), ("b", 0.16, 0.32, "b"), ("b", 0.32, 0.56, "ɪ"),
             ("b", 0.56, 0.8, "d")]


def units():
    s, a, b, p = zip(*INTERVALS)
    return make_units(SESSIONS, np.array(s), np.array(a), np.array(b), np.array(p), 25.0)


def test_units_centre_to_centre():
    u = units()
    assert len(u) == 9
    assert list(u.cls) == ["sil", "p/b", "æ", "t/d", "sil", "sil", "p/b", "ɪ", "t/d"]
    # centres: round(mid * 25): a: .1->2(.5 rounds to 2), .28->7, .48->12, .7->18 (17.5), 1.0->25
    assert list(u.centre[:5]) == [2, 7, 12, 18, 25]
    assert u.start[0] == 0 and u.end[4] == 29  # session edges
    for k in range(4):  # offset of k and onset of k + 1 share frames
        assert u.end[k] == u.centre[k + 1] and u.start[k + 1] == u.centre[k]
    assert u.start[5] == 30  # no unit spans two sessions
    assert set(u.session[:5]) == {0} and set(u.session[5:]) == {1}


def brute(p, u, i, j, gap=-1):
    best, arg = -1.0, None
    masked = u.session[i] == u.session[j] and j != i + 1
    for a in range(u.centre[i], u.end[i] + 1):
        for b in range(u.start[j], u.centre[j] + 1):
            if masked and abs(b - a - 1) <= gap:
                continue
            if p[a, b] > best:
                best, arg = p[a, b], (a, b)
    return max(best, 0.0), arg


def test_best_stitches_equal_brute_force():
    u = units()
    p = np.random.default_rng(0).random((50, 50)).astype(np.float32)
    for gap in (-1, 0, 2):
        prob, a, b = best_stitches(p, 0, u, range(len(u)), continuation_frames=gap)
        for i in range(len(u)):
            for j in range(len(u)):
                best, arg = brute(p, u, i, j, gap)
                assert prob[i, j] == best
                if arg is not None:
                    assert (a[i, j], b[i, j]) == arg


def test_graph_play_on_and_pruning():
    u = units()
    p = np.random.default_rng(1).random((50, 50)).astype(np.float32) * 0.5
    g = build_graph(p, u, GraphParams(min_prob=0.3, block_units=4), num_workers=2)
    for i in (0, 1, 2, 3, 5, 6, 7):  # consecutive units of one session: playing on
        assert g.prob[i, i + 1] == 1.0
        assert g.stitch_to[i, i + 1] == g.stitch_from[i, i + 1] + 1
    assert g.prob[4, 5] < 1.0  # across sessions: no playing on
    # edges between two units of one class keep their real weight (t/d -> t/d, p/b ->
    # p/b across sessions); a unit is never joined to itself
    for i, j in ((3, 8), (1, 6), (8, 3)):
        best, _ = brute(p, u, i, j, 2)
        assert g.prob[i, j] == (best if best >= 0.3 else 0.0)
    assert g.prob[3, 8] > 0 or g.prob[1, 6] > 0
    assert not np.diag(g.prob).any()
    assert (g.prob[(g.prob > 0) & (g.prob < 1)] >= 0.3).all()
    c = g.counts
    assert c["ordered_pairs"] == 81
    assert c["edges"] >= c["after_threshold"] >= c["after_phonotactics"] >= \
        c["after_self"] >= c["play_on"] == 7
    half = build_graph(p, u, GraphParams(min_prob=0.3, block_units=4,
                                         within_class_weight=0.5), num_workers=2)
    same = (u.cls[:, None] == u.cls[None, :]) & ~np.eye(len(u), dtype=bool)
    np.testing.assert_array_equal(half.prob[same], g.prob[same] * np.float32(0.5))
    np.testing.assert_array_equal(half.prob[~same], g.prob[~same])


def test_phonotactics_from_cmudict():
    pairs = phonotactic_pairs()
    assert ("s/z", "t/d") in pairs  # "stop"
    assert ("sil", "ŋ") in pairs  # silence next to anything
    assert ("ŋ", "h") in pairs  # across words: "sing here"
    assert ("h", "ŋ") not in pairs  # h never precedes ng in English


def test_the_graph_holds_stitches_as_byte_offsets_equal_to_brute_force():
    """The built graph keeps every pair's stitch frames as offsets into the units, a byte
    each (6 bytes a pair with the weight, in the graph and in what a task sends back),
    and they are the brute-force best stitch frames (playing on: the next frame)."""
    from vss_core.graph.edges import _rows_task

    u = units()
    n = len(u)
    p = np.random.default_rng(2).random((50, 50)).astype(np.float32)
    params = GraphParams(min_prob=0.0, block_units=4, continuation_frames=2)
    g = build_graph(p, u, params, num_workers=2)
    assert g.stitches.from_off.dtype == np.int8 and g.stitches.to_off.dtype == np.int8
    assert g.stitches.nbytes == 2 * n * n
    for i in range(n):
        for j in range(n):
            if u.session[i] == u.session[j] and j == i + 1:
                assert g.stitch_to[i, j] == g.stitch_from[i, j] + 1  # playing on
                continue
            _, arg = brute(p, u, i, j, 2)
            if arg is not None:
                assert (g.stitch_from[i, j], g.stitch_to[i, j]) == arg
            assert (g.stitches.lookup([i], [j])[0][0], g.stitches.lookup([i], [j])[1][0]) \
                == (g.stitch_from[i, j], g.stitch_to[i, j])
    us, (prob, a, b) = _rows_task(p, u, [0, 1, 2], 2)
    assert prob.nbytes + a.nbytes + b.nbytes == 6 * 3 * n


def test_stitch_offsets_widen_where_a_unit_is_too_long_for_a_byte():
    from vss_core.graph.edges import Stitches

    centre, start = np.array([10, 400, 900]), np.array([0, 300, 700])
    s = Stitches(centre, start)
    s.set_pair(0, 1, 12, 305)
    assert s.from_off.dtype == np.int8
    s.set_pair(1, 2, 400 + 300, 700 + 199)  # 300 frames into unit 1's offset
    assert s.from_off.dtype == np.int16 and s.to_off.dtype == np.int16
    fa, fb = s.frames()
    assert (fa[0, 1], fb[0, 1]) == (12, 305) and (fa[1, 2], fb[1, 2]) == (700, 899)
    bigger = s.extended(np.array([10, 400, 900, 2000]), np.array([0, 300, 700, 1900]))
    assert bigger.from_off.shape == (4, 4) and bigger.from_off.dtype == np.int16
    assert tuple(x[0] for x in bigger.lookup([1], [2])) == (700, 899)


def test_pruning_row_block_by_row_block_in_place_equals_the_whole_rectangle_rule():
    """The graph is pruned in place a block of rows at a time (no temporary as large as
    the graph): the same weights and counts as the rule applied to the whole rectangle
    at once, also on the rectangles an incremental build prunes (views into the graph)."""
    from vss_core.graph.edges import _prune

    u = units()
    n = len(u)
    rng = np.random.default_rng(3)
    raw = rng.random((n, n)).astype(np.float32)
    raw[rng.random((n, n)) < 0.2] = 0.0
    playon = np.zeros((n, n), dtype=bool)
    playon[[0, 1, 5, 4], [1, 2, 6, 5]] = True  # 4 -> 5: sil -> sil, kept at full weight
    params = GraphParams(min_prob=0.3, within_class_weight=0.5)
    allowed = phonotactic_pairs()

    def rule(p, cr, cc, po, selves=None):  # the whole-rectangle rule, written out
        keep = (p > 0) & ((p >= 0.3) | po)
        ok = np.array([[(a, b) in allowed for b in cc] for a in cr])
        keep &= ok | po
        if selves is not None:
            keep[selves] = False
        out = np.where(keep, p, 0.0).astype(np.float32)
        out[(cr[:, None] == cc[None, :]) & ~po] *= np.float32(0.5)
        return out, int(keep.sum())

    idx = np.arange(n)
    want, kept = rule(raw, u.cls, u.cls, playon, (idx, idx))
    assert 0 < kept < n * n and (want != raw).any()
    for block in (1, 2, 3, n, 1024):
        got, counts = _prune(raw.copy(), u.cls, u.cls, playon, params, (idx, idx), block)
        np.testing.assert_array_equal(got, want)
        assert counts["after_self"] == kept and counts["play_on"] == 4
    n0 = 4  # an incremental build: the new rows, then the old rows' new columns, in place
    whole = raw.copy()
    new = np.arange(n - n0)
    _, c_rows = _prune(whole[n0:], u.cls[n0:], u.cls, playon[n0:], params, (new, new + n0), 2)
    _prune(whole[:n0, n0:], u.cls[:n0], u.cls[n0:], np.zeros((n0, n - n0), bool), params,
           block_rows=3)
    np.testing.assert_array_equal(whole[n0:], rule(raw[n0:], u.cls[n0:], u.cls, playon[n0:],
                                                   (new, new + n0))[0])
    np.testing.assert_array_equal(whole[:n0, n0:], rule(raw[:n0, n0:], u.cls[:n0], u.cls[n0:],
                                                        np.zeros((n0, n - n0), bool))[0])
    np.testing.assert_array_equal(whole[:n0, :n0], raw[:n0, :n0])  # untouched
