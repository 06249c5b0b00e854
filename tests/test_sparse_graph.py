"""The sparse unit graph, P computed where the graph reads it, and sigma from a sample.

On a transition matrix computed from the frames of a small generated rig corpus (not
random matrices): the sparse graph holding every edge the dense graph keeps gives the
same selections (unit sequences and stitch frames) as the dense graph, for many
targets and every method; sparsity keeps exactly the K best per unit and class each
way; the windows computed from the projections give the stored matrix's graph; the
incremental extension equals a full build; a version stored in the dense format is
still read; Viterbi equals brute force on small graphs.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import zarr
from hypothesis import given, settings
from hypothesis import strategies as st

from vss_core.build import build
from vss_core.corpus.versions import open_stage, version_attrs
from vss_core.errors import CorpusError
from vss_core.evaluation.sentences import find_sentences, read_intervals, sentence_target
from vss_core.graph.csr import SparseGraph
from vss_core.graph.edges import build_graph
from vss_core.graph.search import SparseSelectionGraph
from vss_core.graph.selection import FLOOR, SelectionGraph, candidates, class_order, log_weights
from vss_core.graph.sparse import build_sparse_graph, extend_sparse_graph, pair_stitches
from vss_core.graph.store import (
    edge_weights,
    graph_format,
    read_graph,
    read_sparse_graph,
    read_units,
    write_graph,
)
from vss_core.graph.units import UnitTable
from vss_core.params import (
    BuildParams,
    GraphParams,
    PCAParams,
    SelectionParams,
    TransitionParams,
    WaveletParams,
)
from vss_core.rig.capture import write_direct_corpus
from vss_core.rig.params import RigParams
from vss_core.similarity.sigma import estimate_sigma, sample_pairs, sampled_mean_distance
from vss_core.similarity.transitions import mean_distance
from vss_core.similarity.windows import TransitionWindows, point_thumbnail
from vss_core.synthesis.planning import Planner

RIG = RigParams(depth_shape=(40, 40), texture_shape=(48, 48))
PARAMS = BuildParams(wavelet=WaveletParams(texture_levels=None),
                     pca=PCAParams(n_components=8),
                     transitions=TransitionParams(block=128, matrix=True),
                     selection=SelectionParams(context_weight=1.0))
DENSE = GraphParams(top_k=0)


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    """A 3-session rig corpus built with the whole matrix stored; (path, P, y, units)."""
    path = tmp_path_factory.mktemp("sparse") / "c.zarr"
    write_direct_corpus(path, 540, seed=9, params=RIG, sentences_per_session=2,
                        num_workers=2)
    build(path, PARAMS, num_workers=2)
    p = open_stage(path, "transitions")["P"][:]
    y = open_stage(path, "similarity")["projections"][:]
    units = read_units(open_stage(path, "graph"))
    return path, p, y, units


def _sub_units(units: UnitTable, n: int) -> UnitTable:
    return UnitTable(**{k: v[:n] for k, v in units.to_dict().items()})


def _targets(units: UnitTable, n: int, seed: int = 0) -> list[list[str]]:
    """Random phone sequences of the corpus's phones, and runs of its own units."""
    rng = np.random.default_rng(seed)
    phones = [str(p) for p in units.phone]
    out = []
    for k in range(n):
        length = int(rng.integers(2, 30))
        if k % 3 == 0:
            s = int(rng.integers(0, len(phones) - length))
            out.append(phones[s:s + length])
        else:
            out.append([phones[i] for i in rng.integers(0, len(phones), size=length)])
    return out


def _kept_by_rule(prob: np.ndarray, units: UnitTable, k: int) -> np.ndarray:
    """Brute force: the K best out of each unit into each class and into each unit from
    each class (ties: the lower index), and playing on."""
    n = len(units)
    cls = units.cls.astype(str)
    keep = np.zeros((n, n), bool)
    for c in sorted(set(cls)):
        members = np.flatnonzero(cls == c)
        for i in range(n):  # out of i into class c
            vals = prob[i, members]
            order = sorted(range(len(members)), key=lambda q: (-vals[q], members[q]))
            keep[i, [members[q] for q in order[:k] if vals[q] > 0]] = True
        for j in range(n):  # into j from class c
            vals = prob[members, j]
            order = sorted(range(len(members)), key=lambda q: (-vals[q], members[q]))
            keep[[members[q] for q in order[:k] if vals[q] > 0], j] = True
    nxt = np.flatnonzero(units.session[:-1] == units.session[1:])
    keep[nxt, nxt + 1] = True
    return keep


def _same_graph(a: SparseGraph, b: SparseGraph) -> None:
    np.testing.assert_array_equal(a.indptr, b.indptr)
    np.testing.assert_array_equal(a.indices, b.indices)
    np.testing.assert_array_equal(a.prob, b.prob)
    np.testing.assert_array_equal(a.from_off.astype(np.int64), b.from_off.astype(np.int64))
    np.testing.assert_array_equal(a.to_off.astype(np.int64), b.to_off.astype(np.int64))


def test_sparse_graph_with_every_kept_edge_is_the_dense_graph(rig):
    _, p, _, units = rig
    dense = build_graph(p, units, DENSE, num_workers=2)
    sparse = build_sparse_graph(p, units, DENSE, num_workers=2)
    back = sparse.to_dense()
    np.testing.assert_array_equal(back.prob, dense.prob)
    kept = dense.prob > 0
    assert sparse.n_edges == kept.sum() == dense.counts["after_self"]
    np.testing.assert_array_equal(back.stitch_from[kept], dense.stitch_from[kept])
    np.testing.assert_array_equal(back.stitch_to[kept], dense.stitch_to[kept])
    assert {k: sparse.counts[k] for k in dense.counts} == dense.counts
    assert sparse.indices.dtype == np.int32 and sparse.prob.dtype == np.float32
    assert sparse.from_off.dtype == np.int8 and sparse.to_off.dtype == np.int8


def test_sparse_viterbi_selects_what_the_dense_graph_selects(rig):
    """Same paths and scores, bit for bit, with and without target costs, for targets
    the corpus covers and ones it does not (viseme fall-backs), and for candidate
    subsets (exclusions)."""
    _, p, _, units = rig
    dense = build_graph(p, units, DENSE, num_workers=2)
    sparse = SparseSelectionGraph(build_sparse_graph(p, units, DENSE, num_workers=2), units)
    ref = SelectionGraph(dense.prob, units)
    rng = np.random.default_rng(1)
    n_floor = 0
    for k, target in enumerate(_targets(units, 150)):
        allowed = rng.random(len(units)) > (0.3 if k % 2 else 0.0)
        cands = candidates(target, units, allowed, warn=False).units
        costs = None if k % 4 == 0 else [rng.random(len(c)) * 4 for c in cands]
        path, score = sparse.viterbi(cands, costs)
        ref_path, ref_score = ref.viterbi(cands, costs)
        assert path == ref_path and score == ref_score, k
        n_floor += sum(dense.prob[a, b] == 0 for a, b in zip(path, path[1:]))
    assert n_floor > 0  # some paths cross a pruned pair at the floor weight


def test_sparse_graph_keeps_the_k_best_per_unit_and_class_each_way(rig):
    _, p, _, units = rig
    dense = build_graph(p, units, DENSE, num_workers=2)
    for k in (1, 3):
        sparse = build_sparse_graph(p, units, GraphParams(top_k=k), num_workers=2)
        want = _kept_by_rule(dense.prob, units, k)
        got = sparse.to_dense()
        np.testing.assert_array_equal(got.prob > 0, want)
        np.testing.assert_array_equal(got.prob[want], dense.prob[want])
        np.testing.assert_array_equal(got.stitch_from[want], dense.stitch_from[want])
        np.testing.assert_array_equal(got.stitch_to[want], dense.stitch_to[want])
        assert sparse.counts["kept"] == want.sum() and sparse.counts["top_k"] == k
        # Viterbi on it is the dense search on the same edges
        restricted = np.where(want, dense.prob, np.float32(0))
        ss, ref = SparseSelectionGraph(sparse, units), SelectionGraph(restricted, units)
        rng = np.random.default_rng(k)
        for target in _targets(units, 40, seed=k):
            cands = candidates(target, units, warn=False).units
            costs = [rng.random(len(c)) * 2 for c in cands]
            assert ss.viterbi(cands, costs) == ref.viterbi(cands, costs)


def test_windows_computed_from_the_projections_give_the_stored_matrix_graph(rig):
    path, p, y, units = rig
    snap = version_attrs(path)
    tr = open_stage(path, "transitions")
    win = TransitionWindows(y, snap["sessions"], tr.attrs["sigma"], PARAMS.transitions.diagonal_taps)
    assert win.shape == p.shape
    for r0, r1, c0, c1 in ((0, 37, 0, len(p)), (100, 229, 13, 400), (len(p) - 9, len(p), 0, 64)):
        np.testing.assert_array_equal(win[r0:r1, c0:c1], p[r0:r1, c0:c1])
    for k in (0, 4):
        params = GraphParams(top_k=k, block_units=16)
        _same_graph(build_sparse_graph(win, units, params, num_workers=2),
                    build_sparse_graph(p, units, params, num_workers=2))
    # the stitch of any pair computed on demand is the dense graph's (pruned or not)
    dense = build_graph(p, units, DENSE, num_workers=2)
    rng = np.random.default_rng(3)
    a, b = rng.integers(0, len(units), 300), rng.integers(0, len(units), 300)
    prob, fa, fb = pair_stitches(y, snap["sessions"], tr.attrs["sigma"],
                                 PARAMS.transitions.diagonal_taps, units, a, b, 2)
    np.testing.assert_array_equal(fa, dense.stitch_from[a, b])
    np.testing.assert_array_equal(fb, dense.stitch_to[a, b])
    # the picture's thumbnail samples P at each pixel's middle frame
    thumb, pool = point_thumbnail(y, snap["sessions"], tr.attrs["sigma"],
                                  PARAMS.transitions.diagonal_taps, thumb_size=50)
    mid = np.minimum(np.arange(0, len(p), pool) + pool // 2, len(p) - 1)
    np.testing.assert_allclose(thumb, p[np.ix_(mid, mid)], rtol=1e-6, atol=1e-7)


@pytest.mark.parametrize("k", [0, 3])
def test_extending_the_sparse_graph_equals_building_it(rig, k):
    path, p, _, units = rig
    snap = version_attrs(path)
    s1 = snap["sessions"][1]
    f0 = s1["frame_start"] + s1["n_frames"]  # the first two sessions are the old corpus
    n0 = int((units.end < f0).sum())
    old_units = _sub_units(units, n0)
    params = GraphParams(top_k=k, block_units=8)
    old = build_sparse_graph(p[:f0, :f0], old_units, params, num_workers=2)
    ext = extend_sparse_graph(p, units, old, params, num_workers=2)
    full = build_sparse_graph(p, units, params, num_workers=2)
    _same_graph(ext, full)
    assert ext.counts == full.counts


def test_the_stored_graph_is_compressed_rows_with_its_parameters(rig):
    path, p, _, units = rig
    g = open_stage(path, "graph")
    assert graph_format(g) == "csr"
    e = g["edges"]
    n, n_e = len(units), int(g.attrs["n_edges"])
    assert e["indptr"].shape == (n + 1,) and e["indptr"].dtype == np.int64
    assert e["successor"].shape == (n_e,) and e["successor"].dtype == np.int32
    assert e["prob"].dtype == np.float32 and e["from_off"].dtype == np.int8
    assert "prob" not in g and "selection" not in g  # no (U, U) array
    assert g.attrs["params"]["graph"]["top_k"] == GraphParams().top_k
    assert g.attrs["graph_meta"]["sigma"] == open_stage(path, "transitions").attrs["sigma"]
    sparse = read_sparse_graph(g)
    want = build_sparse_graph(p, units, GraphParams(), num_workers=2)
    _same_graph(sparse, want)
    a, b = np.arange(n - 1), np.arange(1, n)
    np.testing.assert_array_equal(edge_weights(g, a, b), sparse.weights(a, b))
    assert read_graph(g).prob.shape == (n, n)


def _write_dense_version_graph(group, units: UnitTable, gr) -> None:
    """The graph group as versions made before the sparse graph stored it."""
    u = group.create_group("units")
    for name, values in units.to_dict().items():
        if values.dtype == object:
            u.create_array(name, shape=values.shape, dtype=str, dimension_names=("unit",))[:] = \
                values
        else:
            u.create_array(name, data=values, dimension_names=("unit",))
    group.create_array("prob", data=gr.prob, dimension_names=("from_unit", "to_unit"))
    for name, frames in zip(("stitch_from", "stitch_to"), gr.stitches.frames()):
        group.create_array(name, data=frames.astype(np.int32),
                           dimension_names=("from_unit", "to_unit"))
    perm = class_order(units)
    sel = group.create_group("selection")
    sel.create_array("order", data=perm.astype(np.int64), dimension_names=("rank",))
    sel.create_array("logw", data=log_weights(np.ascontiguousarray(gr.prob[np.ix_(perm, perm)])),
                     dimension_names=("from_rank", "to_rank"))
    group.attrs.update({"counts": gr.counts})


def test_plans_on_the_sparse_graph_equal_plans_on_a_dense_version(rig, tmp_path):
    """Every method, leave-one-sentence-out: the same units and the same frames (the
    stitch frames too) from a dense-format graph group (what versions made before the
    sparse graph hold: still read) and from the sparse graph with every kept edge."""
    path, p, _, units = rig
    snap = version_attrs(path)
    dense = build_graph(p, units, DENSE, num_workers=2)
    root = zarr.open_group(str(tmp_path / "g.zarr"), mode="w", zarr_format=3)
    old_g, new_g = root.create_group("dense"), root.create_group("sparse")
    _write_dense_version_graph(old_g, units, dense)
    sigma = open_stage(path, "transitions").attrs["sigma"]
    write_graph(new_g, units, build_sparse_graph(p, units, DENSE, num_workers=2,
                                                 meta={"sigma": sigma}))
    assert graph_format(old_g) == "dense" and graph_format(new_g) == "csr"
    attrs = snap | {"params": PARAMS.to_dict()}
    sim, pose = open_stage(path, "similarity"), open_stage(path, "pose")
    planners = [Planner.from_groups(path, attrs, g, sim, pose) for g in (old_g, new_g)]
    ivs = read_intervals(path, snap["n_intervals"])
    sentences = find_sentences(snap, ivs)
    assert len(sentences) >= 4
    for s in sentences:
        target = sentence_target(s, ivs)
        ex = [(s.frame0, s.frame0 + s.n_frames)]
        for method in ("viterbi", "paper", "context", "trajectory", "greedy"):
            a, b = (pl.plan(target, method, exclude_frames=ex, warn=False) for pl in planners)
            assert a.path == b.path, (s.name, method)
            assert a.rows == b.rows, (s.name, method)
    np.testing.assert_array_equal(planners[0].prob, planners[1].prob)


def test_a_group_without_a_graph_is_refused_with_a_rebuild_hint(tmp_path):
    g = zarr.open_group(str(tmp_path / "g.zarr"), mode="w", zarr_format=3)
    g.create_group("units")
    with pytest.raises(CorpusError, match="vss build --force"):
        graph_format(g)


def test_the_build_without_the_matrix_makes_the_same_graph(rig):
    """The default build stores no (F, F) matrix and computes the graph's windows from the
    projections: the same graph as from the stored matrix (same sigma)."""
    path, _, _, _ = rig
    with_matrix = read_sparse_graph(open_stage(path, "graph"))
    sigma_before = open_stage(path, "transitions").attrs["sigma"]
    params = BuildParams(wavelet=PARAMS.wavelet, pca=PARAMS.pca,
                         transitions=TransitionParams(block=128), selection=PARAMS.selection)
    rep = build(path, params, num_workers=2)
    assert rep.stages["similarity"] == "unchanged" and rep.stages["transitions"] == "built"
    tr = open_stage(path, "transitions")
    assert "P" not in tr and tr.attrs["thumbnail_sampling"] == "point"
    assert tr.attrs["sigma"] == sigma_before
    _same_graph(read_sparse_graph(open_stage(path, "graph")), with_matrix)


def test_sigma_from_a_seeded_sample(rig):
    path, _, y, _ = rig
    exact = mean_distance(y, 128)
    mean, err = sampled_mean_distance(y, 200_000, 0)
    rel = abs(mean - exact) / exact
    assert rel < 0.01 and abs(mean - exact) < 5 * err, (rel, err / exact)
    assert sampled_mean_distance(y, 200_000, 0) == (mean, err)  # seeded
    assert sampled_mean_distance(y, 200_000, 1)[0] != mean
    i, j = sample_pairs(len(y), 100_000, 4)
    assert (i != j).all() and i.min() == 0 and j.max() == len(y) - 1
    tp = TransitionParams(sigma_pairs=200_000, sigma_seed=0)
    est = estimate_sigma(y, tp)
    assert est["estimate"] == "sample" and est["pairs"] == 200_000 and est["seed"] == 0
    assert est["sigma"] == 0.5 * mean
    assert estimate_sigma(y, TransitionParams(sigma_pairs=0), block=128)["mean_distance"] == exact
    assert estimate_sigma(y[:50], tp)["estimate"] == "exact"  # fewer pairs than asked
    rec = open_stage(path, "transitions").attrs["sigma_estimate"]
    assert rec == {"estimate": "sample", "pairs": 200_000, "seed": 0, "stderr": rec["stderr"]}
    print(f"sigma sample of 200,000 pairs on {len(y)} frames: relative error {rel:.2e}, "
          f"standard error {err / exact:.2e}")


@st.composite
def sparse_graphs(draw):
    n = draw(st.integers(2, 7))
    rng = np.random.default_rng(draw(st.integers(0, 2**31)))
    prob = rng.random((n, n)).astype(np.float32)
    prob[rng.random((n, n)) < draw(st.floats(0.0, 0.9))] = 0.0  # not listed
    if draw(st.booleans()):
        prob[rng.random((n, n)) < 0.5] = np.float32(0.5)  # ties
    length = draw(st.integers(1, 5))
    cands = [rng.integers(0, n, size=draw(st.integers(1, 4))) for _ in range(length)]
    if draw(st.booleans()):
        cands = [np.unique(c) for c in cands]
    costs = [rng.random(len(c)) * 3 for c in cands] if draw(st.booleans()) else None
    return prob, cands, costs


def _units_of(n: int) -> UnitTable:
    phones = np.array(["p", "t", "k", "s", "m", "n", "l"][:n], dtype=object)
    z = np.zeros(n, np.int64)
    return UnitTable(phone=phones, cls=phones.copy(), session=z.astype(np.int32), start=z,
                     centre=z, end=z, interval=z, centre_pos=z.astype(float),
                     duration=z.astype(float))


@settings(max_examples=300, deadline=None)
@given(sparse_graphs())
def test_sparse_viterbi_equals_brute_force_and_the_dense_search(g):
    prob, cands, costs = g
    n = len(prob)
    units = _units_of(n)
    r, c = np.nonzero(prob > 0)
    graph = SparseGraph.from_coo(r, c, prob[r, c], np.zeros(len(r)), np.zeros(len(r)),
                                 units.centre, units.start)
    path, score = SparseSelectionGraph(graph, units).viterbi(cands, costs)
    lw = log_weights(prob, FLOOR).astype(np.float64)
    cs = [np.asarray(cc) for cc in cands]
    ks = costs or [np.zeros(len(cc)) for cc in cands]

    def total(idx):  # positions in the candidate lists (a unit may be listed twice)
        q = [int(cs[t][i]) for t, i in enumerate(idx)]
        return sum(lw[a, b] for a, b in zip(q, q[1:])) - sum(ks[t][i] for t, i in enumerate(idx))

    best = max(total(idx) for idx in itertools.product(*[range(len(cc)) for cc in cs]))
    assert np.isclose(score, best, rtol=1e-12, atol=1e-9)
    got = sum(lw[a, b] for a, b in zip(path, path[1:])) - sum(
        min(ks[t][i] for i in np.flatnonzero(cs[t] == u)) for t, u in enumerate(path))
    assert np.isclose(got, best, rtol=1e-12, atol=1e-9)
    assert all(u in cc for u, cc in zip(path, cands))
    assert (path, score) == SelectionGraph(prob, units).viterbi(cands, costs)


def test_sparsify_a_fuller_graph_equals_building_with_that_k(rig):
    from vss_core.graph.sparse import sparsify

    _, p, _, units = rig
    full = build_sparse_graph(p, units, DENSE, num_workers=2)
    four = build_sparse_graph(p, units, GraphParams(top_k=4), num_workers=2)
    for k in (1, 2):
        want = build_sparse_graph(p, units, GraphParams(top_k=k), num_workers=2)
        _same_graph(sparsify(full, units, k), want)
        _same_graph(sparsify(four, units, k), want)
        assert sparsify(four, units, k).counts == want.counts
