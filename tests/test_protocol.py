"""The held-out protocol: tuning/test split, folds, bootstrap intervals, and that nothing
computed from excluded frames reaches a plan (the trajectory predictor against
scikit-learn's ridge, the models against perturbed excluded frames)."""

from __future__ import annotations

import numpy as np
import pytest

from vss_core.build import build
from vss_core.corpus.versions import version_attrs
from vss_core.evaluation.protocol import bootstrap_mean, make_split, tuning_folds
from vss_core.evaluation.sentences import find_sentences, read_intervals, sentence_target
from vss_core.graph.trajectory import TrajectoryModel, design, frame_classes
from vss_core.params import (
    BuildParams,
    PCAParams,
    SelectionParams,
    TrajectoryParams,
    TransitionParams,
)
from vss_core.rig.capture import write_direct_corpus
from vss_core.rig.params import RigParams
from vss_core.synthesis.planning import Planner

RIG = RigParams(depth_shape=(48, 48), texture_shape=(64, 64))
PARAMS = BuildParams(pca=PCAParams(n_components=6), transitions=TransitionParams(block=128),
                     selection=SelectionParams(weights=(0.0, 1.0), trajectory_weights=(1.0, 4.0),
                                               tune_sentences=6))


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    path = tmp_path_factory.mktemp("protocol") / "c.zarr"
    # sessions of 2 sentences: enough sessions for a session split
    write_direct_corpus(path, 700, seed=11, params=RIG, sentences_per_session=2,
                        num_workers=2)
    build(path, PARAMS, num_workers=2)
    return path


def _snapshot():
    sessions = [{"name": f"s{k}", "frame_start": 100 * k, "n_frames": 100} for k in range(7)]
    rows = []
    for k in range(7):  # per session: sil, two sentences split by a long pause, sil
        rows += [(f"s{k}", 0.0, 0.5, "sil"), (f"s{k}", 0.5, 1.0, "p"), (f"s{k}", 1.0, 1.5, "æ"),
                 (f"s{k}", 1.5, 2.0, "sil"), (f"s{k}", 2.0, 2.5, "t"), (f"s{k}", 2.5, 3.0, "iː"),
                 (f"s{k}", 3.0, 4.0, "sil")]
    s, a, b, p = zip(*rows)
    ivs = (np.array(s, dtype=object), np.array(a), np.array(b), np.array(p, dtype=object))
    return {"sessions": sessions, "fps": 25.0}, ivs


def test_session_split_puts_every_third_session_in_the_test_part():
    snap, ivs = _snapshot()
    sp = make_split(snap, ivs, test_every=3)
    assert sp.rule == "session" and sp.test_sessions == ("s2", "s5")
    assert sp.tuning_sessions == ("s0", "s1", "s3", "s4", "s6")
    assert {s.name for s in sp.test} == {"s2", "s5"} and len(sp.test) == 4
    assert not {s.name for s in sp.tuning} & set(sp.test_sessions) and len(sp.tuning) == 10
    assert sp.test_frames == ((200, 300), (500, 600))
    mask = sp.is_test_frame(700)
    assert mask.sum() == 200 and mask[200:300].all() and mask[500:600].all()
    folds = tuning_folds(sp, snap)
    assert len(folds) == 5  # one per tuning session
    for sentences, exclude in folds:
        assert len({s.name for s in sentences}) == 1
        k = int(sentences[0].name[1:])
        # the fold's whole session and the test part are excluded
        assert (100 * k, 100 * k + 100) in exclude and set(sp.test_frames) <= set(exclude)
        for s in sentences:
            assert any(lo <= s.frame0 and s.frame0 + s.n_frames <= hi for lo, hi in exclude)
    # a cap keeps fold membership
    capped = tuning_folds(sp, snap, 4)
    assert sum(len(ss) for ss, _ in capped) == 4


def test_sentence_split_when_sessions_are_few():
    snap, ivs = _snapshot()
    snap = {"sessions": snap["sessions"][:2], "fps": 25.0}
    keep = np.isin(ivs[0], ["s0", "s1"])
    ivs = tuple(c[keep] for c in ivs)
    sp = make_split(snap, ivs, test_every=3)
    sentences = find_sentences(snap, ivs)
    assert sp.rule == "sentence" and len(sentences) == 4
    assert list(sp.test) == [sentences[2]]
    assert sp.test_frames == ((sentences[2].frame0, sentences[2].frame0 + sentences[2].n_frames),)
    assert set(sp.tuning) | set(sp.test) == set(sentences) and not set(sp.tuning) & set(sp.test)
    with pytest.raises(ValueError, match="test_every"):
        make_split(snap, ivs, test_every=1)


def test_bootstrap_interval_agrees_with_scipy():
    from scipy.stats import bootstrap

    rng = np.random.default_rng(3)
    v = rng.gamma(2.0, 0.2, size=30)
    ours = bootstrap_mean(v, seed=5, n=20000)
    ref = bootstrap(v[None], np.mean, n_resamples=20000, method="percentile",
                    random_state=np.random.default_rng(9)).confidence_interval
    assert ours["mean"] == pytest.approx(v.mean()) and ours["n"] == 30
    assert ours["lo"] == pytest.approx(ref.low, abs=0.01)
    assert ours["hi"] == pytest.approx(ref.high, abs=0.01)
    assert bootstrap_mean(v, seed=5, n=2000) == bootstrap_mean(v, seed=5, n=2000)
    assert bootstrap_mean([np.nan])["n"] == 0


def test_trajectory_predictor_is_scikit_learn_ridge_on_its_windows(built):
    from sklearn.linear_model import Ridge

    planner = Planner(built)
    snap = planner.attrs
    params = TrajectoryParams(half_window=4, step=2, ridge=3.0, phone_terms=True)
    rng = np.random.default_rng(0)
    frames = rng.random(len(planner.y)) < 0.7
    m = TrajectoryModel.fit(planner.units, planner.y, frames, snap["sessions"], params)
    x = design(planner.units, len(planner.y), m.classes, params)
    ref = Ridge(alpha=3.0).fit(x[frames, :-1].astype(np.float64),
                               planner.y[frames].astype(np.float64))
    ours = x.astype(np.float64) @ m.coef
    np.testing.assert_allclose(ours, ref.predict(x[:, :-1].astype(np.float64)), atol=1e-6)
    assert m.n_fit == frames.sum()
    # the window's centre block is the one-hot class of the frame's own phone
    c = len(m.classes)
    rows = frame_classes(planner.units, len(planner.y), m.classes)
    centre = x[:, 2 * c:3 * c]  # offsets -4, -2, 0, 2, 4
    np.testing.assert_array_equal(centre.argmax(axis=1), rows)
    assert (centre.sum(axis=1) == 1).all()


def test_frame_classes_follow_the_labels(built):
    planner = Planner(built)
    snap = planner.attrs
    ivs = read_intervals(built, snap["n_intervals"])
    classes = tuple(sorted({str(c) for c in planner.units.cls}))
    rows = frame_classes(planner.units, len(planner.y), classes)
    from vss_core.capture.phones import inventory

    inv = inventory()
    fps = snap["fps"]
    agree = total = 0
    for s in snap["sessions"]:
        sel = ivs[0] == s["name"]
        st, en, ph = ivs[1][sel], ivs[2][sel], ivs[3][sel]
        for n in range(s["n_frames"]):
            j = np.searchsorted(st, n / fps, side="right") - 1
            if 0 <= j and n / fps < en[j]:
                total += 1
                agree += classes[rows[s["frame_start"] + n]] == inv.merge_class(str(ph[j]))
    assert agree / total > 0.97


def test_nothing_from_excluded_frames_reaches_a_plan(built):
    snap = version_attrs(built)
    planner = Planner(built)
    ivs = read_intervals(built, snap["n_intervals"])
    sp = make_split(snap, ivs, test_every=3)
    assert sp.rule == "session" and len(sp.test) >= 2
    s = sp.test[0]
    target = sentence_target(s, ivs)
    ex = list(sp.test_frames)
    methods = ("context", "trajectory", "trajectory-only", "viterbi")
    before = {m: planner.plan(target, m, exclude_frames=ex, warn=False).path for m in methods}
    def fit_all():
        return TrajectoryModel.fit(planner.units, planner.y, planner.posed, snap["sessions"],
                                   planner.trajectory_params, metric=planner.mouth_metric).coef

    coef_all = fit_all()
    # the build recorded the whole corpus's predictor: a synthesis reads it, equal to a fit
    stored = planner.models(planner.usable, planner.posed)[1]
    assert "trajectory_model" in snap["selection"]
    np.testing.assert_allclose(stored.coef, coef_all, rtol=1e-9, atol=1e-9)
    # the test part's frames scrambled: the models fitted without them give the same plans
    mask = sp.is_test_frame(len(planner.y))
    planner.y = planner.y.copy()
    planner.y[mask] = np.random.default_rng(1).normal(0, 50, planner.y[mask].shape)
    planner._models.clear()
    after = {m: planner.plan(target, m, exclude_frames=ex, warn=False).path for m in methods}
    assert after == before
    # ... and no unit of the test part is used
    units = planner.units
    for p in before.values():
        assert not any(mask[units.start[u]:units.end[u] + 1].any() for u in p)
    # whereas a predictor allowed to learn from them changes (the check has teeth)
    assert np.abs(fit_all() - coef_all).max() > 1.0


def test_trajectory_cost_is_the_mapped_frames_distance_to_the_prediction(built):
    """The vectorised cost against a per-candidate loop written from the definition."""
    planner = Planner(built)
    snap = planner.attrs
    ivs = read_intervals(built, snap["n_intervals"])
    s = find_sentences(snap, ivs)[1]
    tg = sentence_target(s, ivs)
    rng = np.random.default_rng(2)
    k = planner.y.shape[1]
    a = rng.normal(size=(k, k))
    metric = a @ a.T + np.eye(k)
    m = TrajectoryModel.fit(planner.units, planner.y, planner.posed, snap["sessions"],
                            TrajectoryParams(samples=3), metric=metric)
    fps = snap["fps"]
    yhat = m.predict(tg.phone, tg.start, tg.end, fps)
    units = planner.units
    cands = [rng.choice(len(units), size=5, replace=False) for _ in range(len(tg))]
    got = m.costs(yhat, planner.y, units, cands, tg.start, tg.end, fps, 2.0)
    centre = 0.5 * (tg.start + tg.end)
    for t, c in enumerate(cands):
        a_t = tg.start[0] if t == 0 else centre[t - 1]
        b_t = tg.end[-1] if t == len(tg) - 1 else centre[t + 1]
        for i, u in enumerate(c):
            cu = units.centre_pos[u]
            lo, hi = min(units.start[u], cu), max(units.end[u], cu)
            total = 0.0
            for q in range(6):
                frac = (q % 3 + 0.5) / 3
                if q < 3:
                    tau, fpos = a_t + frac * (centre[t] - a_t), lo + frac * (cu - lo)
                else:
                    tau, fpos = centre[t] + frac * (b_t - centre[t]), cu + frac * (hi - cu)
                f = int(np.clip(round(fpos), lo, hi))
                d = planner.y[f] - yhat[min(int(round(tau * fps)), len(yhat) - 1)]
                total += 0.5 * d @ m.metric @ d
            assert got[t][i] == pytest.approx(2.0 * total / 6, rel=1e-6), (t, i)
    # the metric is scaled so the predictor's own residual costs 0.5 a frame on average
    x = design(units, len(planner.y), m.classes, m.params)
    r = planner.y[planner.posed] - x[planner.posed] @ m.coef
    assert np.mean(np.einsum("ik,kl,il->i", r, m.metric, r)) == pytest.approx(1.0, rel=1e-6)


def test_rest_silences_take_rest_units(built):
    """Leading, trailing and long target silences play silences that are long or at a
    session's end (the mouth at rest); short pauses inside speech may take any."""
    from vss_core.synthesis.planning import REST_PAUSE_S

    planner = Planner(built)
    snap = planner.attrs
    ivs = read_intervals(built, snap["n_intervals"])
    units = planner.units
    first = np.r_[True, units.session[1:] != units.session[:-1]]
    last = np.r_[units.session[1:] != units.session[:-1], True]
    rest = (units.cls.astype(str) == "sil") & ((units.duration >= REST_PAUSE_S) | first | last)
    sentences = find_sentences(snap, ivs)
    checked = 0
    for s in sentences[:4]:
        tg = sentence_target(s, ivs)
        ex = [(s.frame0, s.frame0 + s.n_frames)]
        for m in ("viterbi", "context", "paper", "greedy"):
            p = planner.plan(tg, m, exclude_frames=ex, warn=False)
            dur = tg.end - tg.start
            for t, u in enumerate(p.path):
                if tg.phone[t] == "sil" and (t in (0, len(tg) - 1) or dur[t] >= REST_PAUSE_S):
                    assert rest[u], (m, t, u)
                    checked += 1
    assert checked >= 16
    short = units.cls.astype(str) == "sil"
    assert (short & ~rest).any()  # the corpus has non-rest silences to avoid


def _face(open_mouth: bool):
    """A stabilised frame of a face whose opening jaw moves its chin's outline down over
    the background: depth (60, 60) NaN outside the face, texture (64, 64, 3)."""
    th = tw = 64
    r, c = np.mgrid[0:th, 0:tw] + 0.5
    chin = 58.0 if open_mouth else 50.0  # the face's lower edge, texture rows
    face_t = ((c - 32) / 22) ** 2 + ((r - 30) / np.where(r > 30, chin - 30, 28)) ** 2 <= 1
    tex = np.zeros((th, tw, 3), np.float32)
    tex[face_t] = 0.6
    lips = (np.abs(c - 32) < 8) & (np.abs(r - 40) < (3 if open_mouth else 1))
    tex[lips] = 0.3 if open_mouth else 0.5  # the open mouth is darker inside
    rd, cd = np.mgrid[0:60, 0:60]
    depth = np.where(face_t[rd * th // 60, cd * tw // 60], 500.0, np.nan)
    return depth, tex


def test_mouth_box_is_on_the_lips_not_the_chin_outline():
    """The chin's silhouette moving over the background differs most between open vowels
    and closures; the box must still be the lips (found on rig2, whose jaw moves the
    outline: the box had covered the chin)."""
    from types import SimpleNamespace

    from vss_core.evaluation.evaluate import mouth_box

    phones = np.array(["æ", "p", "ɑː", "b", "m", "ʌ"] * 4, dtype=object)
    units = SimpleNamespace(phone=phones, centre=np.arange(len(phones)))
    r0, r1, c0, c1 = mouth_box(lambda f: _face(phones[f] in ("æ", "ɑː", "ʌ")), units)
    assert 34 <= r0 and r1 <= 46, (r0, r1)  # the lips' rows 37..43, not the chin's 50..58
    assert 20 <= c0 and c1 <= 44, (c0, c1)


def test_mouth_metric_depth_share_against_sklearn():
    """The mouth metric is B B^T of the least-squares map from coordinates to the mouth's
    pixels (scikit-learn's linear regression as the oracle); depth's share means the
    same whatever its units, and share 0 / 1 ignores depth / texture."""
    from sklearn.linear_model import LinearRegression

    from vss_core.graph.mouth import mouth_metric

    rng = np.random.default_rng(3)
    n, k = 200, 5
    y = rng.normal(size=(n, k)).astype(np.float32)
    tex = (y @ rng.normal(size=(k, 8 * 8 * 3))).reshape(n, 8, 8, 3) + 0.1 * rng.normal(
        size=(n, 8, 8, 3))
    depth = (y[:, ::-1] @ rng.normal(size=(k, 8 * 8))).reshape(n, 8, 8)

    def play(scale, tex_on=1.0):
        return lambda f: (scale * depth[f], tex_on * tex[f])

    box, frames = (0, 8, 0, 8), np.ones(n, bool)
    ref = LinearRegression().fit(y.astype(np.float64), tex.reshape(n, -1)).coef_.T  # (k, px)
    ref_m = ref @ ref.T
    np.testing.assert_allclose(mouth_metric(play(1.0), y, box, frames, depth_share=0.0),
                               ref_m / np.trace(ref_m), rtol=1e-6, atol=1e-9)
    half = mouth_metric(play(1.0), y, box, frames, depth_share=0.5)
    np.testing.assert_allclose(mouth_metric(play(1000.0), y, box, frames, depth_share=0.5),
                               half, rtol=1e-6, atol=1e-9)
    assert not np.allclose(half, ref_m / np.trace(ref_m), atol=1e-3)
    only_depth = mouth_metric(play(1.0), y, box, frames, depth_share=1.0)
    np.testing.assert_allclose(mouth_metric(play(1.0, 0.0), y, box, frames, depth_share=1.0),
                               only_depth, rtol=1e-6, atol=1e-9)
    # a depth hole is that pixel's mean over the other frames (no deviation), not 0 mm:
    # the oracle regresses the pixels with the hole so filled
    holed = depth + 600.0  # depth in mm in front of the camera
    holed[[5, 17], 2, 3] = np.nan
    filled = holed.reshape(n, -1).copy()
    col = np.nanmean(filled, axis=0)
    filled[np.isnan(filled)] = np.take(col, np.nonzero(np.isnan(filled))[1])
    ref = LinearRegression().fit(y.astype(np.float64), filled).coef_.T
    got = mouth_metric(lambda f: (holed[f], tex[f]), y, box, frames, depth_share=1.0)
    np.testing.assert_allclose(got, ref @ ref.T / np.trace(ref @ ref.T), rtol=1e-6, atol=1e-9)
    zero = np.nan_to_num(holed.reshape(n, -1))
    bad = LinearRegression().fit(y.astype(np.float64), zero).coef_.T
    assert not np.allclose(got, bad @ bad.T / np.trace(bad @ bad.T), atol=1e-3)
