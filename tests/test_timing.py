"""Linear timing of selected units onto a target (nearest frame, no interpolation)."""

import numpy as np

from vss_core.graph.edges import build_graph
from vss_core.graph.units import make_units
from vss_core.params import GraphParams
from vss_core.synthesis.timing import frame_plan, unit_spans

PHONES = ["sil", "p", "æ", "t", "s", "ɪ", "n", "sil"]


def corpus(n_frames=60, fps=25.0):
    edges = np.linspace(0, n_frames / fps, len(PHONES) + 1)
    sess = [{"name": "a", "frame_start": 0, "n_frames": n_frames}]
    u = make_units(sess, np.array(["a"] * len(PHONES)), edges[:-1], edges[1:],
                   np.array(PHONES), fps)
    p = np.random.default_rng(0).random((n_frames, n_frames)).astype(np.float32) * 0.5
    g = build_graph(p, u, GraphParams(min_prob=0.0), num_workers=1)
    return u, g, edges


def test_own_timing_plays_the_capture_back_unchanged():
    u, g, edges = corpus()
    path = list(range(len(u)))  # the captured sentence, contiguous
    spans = unit_spans(path, u, g.stitch_from, g.stitch_to)
    src, pos = frame_plan(spans, edges[:-1], edges[1:], 25.0, centres=u.centre_pos[path])
    assert len(src) == 60
    np.testing.assert_array_equal(src, np.arange(60))  # every frame, in order, no jump
    assert (np.diff(pos) >= 0).all()


def test_stretching_repeats_frames_and_keeps_centres():
    u, g, edges = corpus()
    path = list(range(len(u)))
    spans = unit_spans(path, u, g.stitch_from, g.stitch_to)
    src, pos = frame_plan(spans, 2 * edges[:-1], 2 * edges[1:], 25.0,
                          centres=u.centre_pos[path])  # twice as slow
    assert len(src) == 120
    assert (np.diff(src) >= 0).all()  # still monotone: playing on, slowed down
    counts = np.bincount(src, minlength=60)
    assert counts.max() <= 3 and (counts[1:-1] >= 1).all()
    # each unit's centre frame is shown at (about) its target phone's centre
    centre_t = (edges[:-1] + edges[1:])  # doubled times' centres
    for t in range(1, len(u) - 1):
        k = int(round(centre_t[t] * 25.0))
        assert abs(src[k] - u.centre[path[t]]) <= 1


def test_jumps_follow_the_stitches():
    u, g, edges = corpus()
    path = [0, 1, 2, 6, 7]  # sil p æ | n sil : one jump from unit 2 to unit 6
    spans = unit_spans(path, u, g.stitch_from, g.stitch_to)
    assert spans[2, 2] == g.stitch_from[2, 6] and spans[3, 0] == g.stitch_to[2, 6]
    tgt = np.linspace(0, 1.0, 6)
    src, pos = frame_plan(spans, tgt[:-1], tgt[1:], 25.0)
    jumps = np.flatnonzero(np.diff(src) != 1)
    # frames outside each unit never appear; the path's units appear in order
    for k, t in enumerate(pos):
        assert spans[t, 0] <= src[k] <= spans[t, 2]
    assert list(np.unique(pos)) == list(range(5)) and len(jumps) >= 1
