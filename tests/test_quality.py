"""The unit graph and selection on a transition matrix computed from rig frames (not random
matrices): no free skip joins, within-class joins weighed, gap silences, the context
weight chosen and recorded by the build, incremental builds with head stabilisation."""

from __future__ import annotations

import numpy as np
import pytest

from vss_core.build import build
from vss_core.corpus.versions import open_stage, version_attrs
from vss_core.evaluation.sentences import find_sentences, read_intervals, sentence_target
from vss_core.graph.store import read_graph, read_units
from vss_core.params import (
    BuildParams,
    GraphParams,
    PCAParams,
    SelectionParams,
    TransitionParams,
)
from vss_core.rig.capture import write_direct_corpus
from vss_core.rig.params import RigParams
from vss_core.synthesis.planning import Planner

RIG = RigParams(depth_shape=(60, 60), texture_shape=(64, 64))
PARAMS = BuildParams(pca=PCAParams(n_components=8), transitions=TransitionParams(block=128),
                     selection=SelectionParams(weights=(0.0, 1.0, 4.0), tune_sentences=6))


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    path = tmp_path_factory.mktemp("quality") / "c.zarr"
    write_direct_corpus(path, 420, seed=5, params=RIG, sentences_per_session=4, num_workers=2)
    rep = build(path, PARAMS, num_workers=2)
    return path, rep


def test_no_stitch_plays_the_frames_between_two_units_of_a_session(built):
    path, _ = built
    g = open_stage(path, "graph")
    units, graph = read_units(g), read_graph(g)
    gap = PARAMS.graph.continuation_frames
    n = len(units)
    same = units.session[:, None] == units.session[None, :]
    consecutive = np.zeros((n, n), bool)
    consecutive[np.arange(n - 1), np.arange(1, n)] = units.session[:-1] == units.session[1:]
    other = same & ~consecutive
    jump = graph.stitch_to - graph.stitch_from - 1
    # every other same-session pair with an edge stitches further than a continuation ...
    has = other & (graph.prob > 0)
    assert has.sum() > 100
    assert (np.abs(jump[has]) > gap).all()
    # ... so P = 1 belongs to playing on only (i -> i + 2 used to be a free play-on)
    assert (graph.prob == 1.0).sum() == consecutive.sum()
    assert graph.prob[np.arange(n - 2), np.arange(2, n)][units.session[:-2] ==
                                                         units.session[2:]].max() < 1.0
    assert not np.diag(graph.prob).any()  # no unit joined to itself


def test_within_class_joins_keep_their_stitch_quality(built):
    path, _ = built
    g = open_stage(path, "graph")
    units, graph = read_units(g), read_graph(g)
    same_cls = (units.cls[:, None] == units.cls[None, :]) & ~np.eye(len(units), dtype=bool)
    kept = graph.prob[same_cls]
    # real, varied weights (they used to be all pruned to the floor)
    assert (kept > 0).mean() > 0.5 and len(np.unique(kept[kept > 0])) > 50


def test_played_frames_never_run_on_between_non_consecutive_units(built):
    path, _ = built
    planner = Planner(path)
    snap = planner.attrs
    ivs = read_intervals(path, snap["n_intervals"])
    units = planner.units
    for s in find_sentences(snap, ivs)[:6]:
        target = sentence_target(s, ivs)
        for method in ("viterbi", "paper", "greedy", "random"):
            p = planner.plan(target, method, exclude_frames=[(s.frame0, s.frame0 + s.n_frames)],
                             warn=False)
            units_at = [int(r["unit"]) for r in p.rows]
            for k in range(1, len(p.rows)):
                a, b = units_at[k - 1], units_at[k]
                if p.rows[k]["jump"] == 0 and a != b:
                    # a frame that continues the capture comes from the next captured unit
                    assert b == a + 1 and units.session[a] == units.session[b], (method, k)


def test_the_build_chooses_and_records_the_context_weight(built, tmp_path):
    path, rep = built
    snap = version_attrs(path)
    sel = snap["selection"]
    # chosen on the tuning part of a session split: no test sentence was resynthesised
    split = sel["split"]
    names = [s["name"] for s in snap["sessions"]]
    assert sel["chosen"] == "tuning split" and len(names) < 3 and split["rule"] == "sentence"
    ivs = read_intervals(path, snap["n_intervals"])
    sentences = find_sentences(snap, ivs)
    test = [s for i, s in enumerate(sentences) if (i + 1) % 3 == 0]
    assert split["test_frames"] == [[s.frame0, s.frame0 + s.n_frames] for s in test]
    assert split["test_sentences"] == len(test) >= 1
    assert split["tuning_sentences"] == len(sentences) - len(test)
    assert sel["sentences"] == min(6, split["tuning_sentences"]) >= 2
    assert sel["context_weight"] in (0.0, 1.0, 4.0)
    errors = {w: (e, se) for w, e, se in sel["errors"]}
    assert set(errors) == {0.0, 1.0, 4.0}
    best = min(errors, key=lambda w: errors[w][0])
    assert sel["best_weight"] == best
    # the smallest weight within one standard error of the best
    near = [w for w in errors if errors[w][0] <= errors[best][0] + errors[best][1]]
    assert sel["context_weight"] == min(near)
    # the trajectory cost was tuned beside it, and the default is the cost whose kept
    # weight has the lower tuning error
    terr = {w: (e, se) for w, e, se in sel["trajectory_errors"]}
    assert set(terr) == set(SelectionParams().trajectory_weights)
    tbest = min(terr, key=lambda w: terr[w][0])
    assert sel["trajectory_weight"] == min(w for w in terr
                                           if terr[w][0] <= terr[tbest][0] + terr[tbest][1])
    kept = {"context": errors[sel["context_weight"]][0],
            "trajectory": terr[sel["trajectory_weight"]][0]}
    assert sel["target_cost"] == min(kept, key=kept.get)
    assert Planner(path).target_cost == sel["target_cost"]
    assert rep.figures["context_weight"] == sel["context_weight"]
    assert Planner(path).context_weight == sel["context_weight"]
    # a weight that is given is used as given (and only the selection is redone)
    given = BuildParams(pca=PARAMS.pca, transitions=PARAMS.transitions,
                        selection=SelectionParams(context_weight=2.5))
    rep2 = build(path, given, num_workers=2)
    assert rep2.stages == dict.fromkeys(("pose", "similarity", "transitions", "graph"),
                                        "unchanged")
    assert version_attrs(path)["selection"] == {"context_weight": 2.5, "chosen": "given"}


def test_label_gaps_are_silence_units(tmp_path):
    from vss_core.graph.units import make_units

    sessions = [{"name": "a", "frame_start": 0, "n_frames": 50}]
    # a gap 0.6-0.9 s between two phones and a trailing gap after 1.6 s
    rows = [("a", 0.0, 0.3, "sil"), ("a", 0.3, 0.6, "p"), ("a", 0.9, 1.2, "æ"),
            ("a", 1.2, 1.6, "t")]
    s, a, b, p = zip(*rows)
    u = make_units(sessions, np.array(s), np.array(a), np.array(b), np.array(p), 25.0)
    assert list(u.cls) == ["sil", "p/b", "sil", "æ", "t/d", "sil"]
    assert list(u.interval) == [0, 1, -1, 2, 3, -1]
    assert u.centre[2] == round(0.75 * 25) and u.end[-1] == 49


def test_incremental_with_stabilisation_equals_a_rebuild_on_the_same_metric(tmp_path):
    path = tmp_path / "c.zarr"
    rig = RigParams(depth_shape=(48, 48), texture_shape=(64, 64))
    write_direct_corpus(path, 260, seed=2, params=rig, sentences_per_session=3, num_workers=2)
    params = BuildParams(pca=PCAParams(n_components=6), transitions=TransitionParams(block=64),
                         graph=GraphParams(), selection=SelectionParams(context_weight=1.0))
    build(path, params, num_workers=2)
    pose1 = open_stage(path, "pose", "v0001")
    assert pose1.attrs["enabled"] and not pose1.attrs["summary"].get("still")
    t1 = pose1["translation"][:]  # (v0001 is removed once two newer versions exist)
    write_direct_corpus(path, 90, seed=2, params=rig, sentences_per_session=3, append=True,
                        num_workers=2)
    inc = build(path, params, num_workers=2)
    assert inc.mode == "incremental" and inc.stages["pose"] == "incremental"
    ref = build(path, params, basis_from="v0001", force=True, num_workers=2)
    assert ref.mode == "full"
    for stage, name in (("pose", "translation"), ("pose", "rotation"), ("pose", "valid"),
                        ("similarity", "projections"), ("transitions", "P"),
                        ("graph", "prob"), ("graph", "stitch_from"), ("graph", "stitch_to")):
        a = open_stage(path, stage, inc.version)[name][:]
        b = open_stage(path, stage, ref.version)[name][:]
        np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-6, err_msg=f"{stage}/{name}")
    # the kept reference poses the old frames exactly as before
    np.testing.assert_array_equal(open_stage(path, "pose", inc.version)["translation"][:260],
                                  t1)
    assert np.abs(t1).max() > 1.0
