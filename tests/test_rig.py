"""Tests of the synthetic capture rig (rig_speech, rig_face, rig_session)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from vss_core.capture.phones import SILENCE, inventory
from vss_core.rig.face import FaceModel
from vss_core.rig.params import RigParams
from vss_core.rig.session import SessionScript, make_session
from vss_core.rig.speech import (
    MOUTH_PARAMS,
    head_pose,
    make_script,
    max_pose_extent,
    mouth_trajectory,
    phone_timings,
    pronounce,
    rig_words,
    synth_audio,
)

SMALL = RigParams(depth_shape=(40, 40), texture_shape=(64, 64))
OPEN, WIDTH, PROT, CLOS = range(4)
ROUNDED = {"uː", "ʊ", "ɔː", "əʊ", "w"}
SPREAD = {"iː", "ɪ", "eɪ", "e", "j"}


@pytest.fixture(scope="module")
def small_model():
    return FaceModel(SMALL, seed=5)


@pytest.fixture(scope="module")
def corpus():
    """A longer session for statistics over phones."""
    return make_session(SMALL, seed=11, n_sentences=60)


def _hand_timings(symbols, dur=0.09, sil=0.3):
    t, out = 0.0, []
    for s in symbols:
        d = sil if s == SILENCE else dur
        out.append((t, t + d, s))
        t += d
    return out


def _at(timings, k, fps):
    """Mouth parameters at the centre of phone k, sampled at fps."""
    n = int(math.ceil(timings[-1][1] * fps)) + 1
    traj = mouth_trajectory(timings, n, fps)
    a, b, _ = timings[k]
    return traj[int(round(0.5 * (a + b) * fps))]


# -- params -------------------------------------------------------------------
def test_params_roundtrip_and_json():
    p = RigParams(depth_shape=[50, 60], fps=30)
    d = p.to_dict()
    assert d["depth_shape"] == [50, 60] and isinstance(d["fps"], float)
    assert RigParams.from_dict(json.loads(json.dumps(d))) == p
    assert p.depth_shape == (50, 60)


@pytest.mark.parametrize(
    "kw",
    [
        {"fps": 0}, {"fps": -25}, {"depth_noise_mm": -1}, {"spike_rate": 1.5},
        {"texture_noise": float("nan")}, {"depth_shape": (200,)}, {"depth_shape": (4, 4)},
        {"texture_shape": "big"}, {"audio_rate": 100}, {"audio_rate": 16000.5},
        {"head_drift_deg": 90}, {"fps": "fast"},
    ],
)
def test_params_reject_bad_values(kw):
    with pytest.raises(ValueError, match="RigParams"):
        RigParams(**kw)


def test_params_from_dict_rejects_unknown_key():
    with pytest.raises(ValueError, match="unknown"):
        RigParams.from_dict({"fps": 25, "colour": 1})


# -- words and script ---------------------------------------------------------
def test_words_are_in_cmudict_and_map_to_inventory():
    words = rig_words()
    assert 200 <= len(words) <= 400 and len(set(words)) == len(words)
    inv = inventory()
    for w in words:
        for ph in pronounce(w):
            inv.to_internal(ph, "arpabet")  # raises if unmapped


def test_make_script_ranges_and_determinism():
    a = make_script(np.random.default_rng(1), 20, (3, 5))
    b = make_script(np.random.default_rng(1), 20, (3, 5))
    assert a == b and len(a) == 20
    assert all(3 <= len(s) <= 5 for s in a)
    assert {len(s) for s in a} == {3, 4, 5}
    assert make_script(np.random.default_rng(2), 20, (3, 5)) != a


# -- timings ------------------------------------------------------------------
def test_timings_contiguous_and_inside_session(corpus):
    tm = corpus.timings
    assert tm[0][0] == 0.0 and tm[0][2] == SILENCE and tm[-1][2] == SILENCE
    for (a0, a1, _), (b0, _b1, _) in zip(tm, tm[1:], strict=False):
        assert a1 == b0 and a1 > a0
    fps = SMALL.fps
    assert corpus.n_frames == math.ceil(tm[-1][1] * fps)
    assert tm[-1][1] <= corpus.n_frames / fps
    assert 0.3 <= tm[0][1] - tm[0][0] <= 0.6
    inv = inventory()
    assert all(s in inv for _, _, s in tm)


def test_every_phone_at_least_one_and_a_half_frames(corpus):
    durs = np.array([b - a for a, b, _ in corpus.timings])
    assert durs.min() >= 1.5 / SMALL.fps
    # and every phone holds at least one frame time n / fps
    t = np.arange(corpus.n_frames) / SMALL.fps
    for a, b, _ in corpus.timings:
        assert np.any((t >= a) & (t < b))


def test_timings_have_sentence_silences_and_plausible_durations(corpus):
    tm = corpus.timings
    inv = inventory()
    n_sil = sum(s == SILENCE for _, _, s in tm)
    assert n_sil >= len(corpus.sentences) + 1
    vowels = [b - a for a, b, s in tm if inv[s].kind == "vowel"]
    stops = [b - a for a, b, s in tm if s in ("p", "b", "t", "d", "k", "g")]
    assert 0.07 < np.mean(vowels) < 0.16
    assert 0.06 < np.mean(stops) < 0.11
    assert np.std(vowels) > 0.01  # jittered, not constant


def test_phone_timings_deterministic():
    s = [["hello", "world"], ["good", "morning"]]
    assert phone_timings(s, np.random.default_rng(3)) == phone_timings(
        s, np.random.default_rng(3)
    )
    assert phone_timings(s, np.random.default_rng(3)) != phone_timings(
        s, np.random.default_rng(4)
    )


# -- mouth trajectory ---------------------------------------------------------
def test_trajectory_shape_dtype_and_ranges(corpus):
    m = corpus.mouth
    assert m.shape == (corpus.n_frames, len(MOUTH_PARAMS)) and m.dtype == np.float32
    assert np.all(np.isfinite(m))
    assert m[:, OPEN].min() >= 0 and m[:, OPEN].max() <= 25
    assert 38 <= m[:, WIDTH].min() and m[:, WIDTH].max() <= 60
    assert 0 <= m[:, CLOS].min() and m[:, CLOS].max() <= 1
    assert m[:, OPEN].max() > 10  # the mouth does open


@pytest.mark.parametrize("cons", ["p", "b", "m"])
@pytest.mark.parametrize("vowel", ["ɑː", "iː", "uː"])
def test_bilabials_close(cons, vowel):
    tm = _hand_timings([SILENCE, vowel, cons, vowel, SILENCE], dur=0.08)
    v = _at(tm, 2, 1000.0)
    assert v[OPEN] < 1.0 and v[CLOS] > 0.8
    assert _at(tm, 1, 1000.0)[OPEN] > v[OPEN] + 2.0


def test_bilabials_close_in_corpus(corpus):
    fps = SMALL.fps
    opens = []
    for a, b, s in corpus.timings:
        if inventory().merge_class(s) in ("p/b", "m"):
            opens.append(corpus.mouth[int(round(0.5 * (a + b) * fps)), OPEN])
    assert len(opens) > 20
    assert np.median(opens) < 2.0 and np.max(opens) < 4.0


def test_labiodentals_tuck_lower_lip():
    tm = _hand_timings([SILENCE, "ɑː", "f", "ɑː", SILENCE])
    v = _at(tm, 2, 1000.0)
    assert v[OPEN] < 3.0 and v[CLOS] > 0.3


def test_coarticulation_hand_built():
    s_u = _at(_hand_timings([SILENCE, "s", "uː", SILENCE]), 1, 1000.0)
    s_i = _at(_hand_timings([SILENCE, "s", "iː", SILENCE]), 1, 1000.0)
    assert s_u[PROT] > s_i[PROT] + 3.0
    assert s_u[WIDTH] < s_i[WIDTH] - 5.0


def test_coarticulation_in_corpus(corpus):
    fps = SMALL.fps
    before = {"r": [], "s": []}
    tm = corpus.timings
    for (a, b, s), (_, _, nxt) in zip(tm, tm[1:], strict=False):
        if s in ("s", "z", "t", "d"):
            key = "r" if nxt in ROUNDED else "s" if nxt in SPREAD else None
            if key:
                before[key].append(corpus.mouth[int(round(0.5 * (a + b) * fps))])
    assert len(before["r"]) >= 5 and len(before["s"]) >= 5
    r, s = np.mean(before["r"], axis=0), np.mean(before["s"], axis=0)
    assert r[PROT] > s[PROT] + 1.5
    assert r[WIDTH] < s[WIDTH] - 3.0


def test_silence_is_relaxed_and_nearly_closed():
    tm = _hand_timings([SILENCE, "ɑː", SILENCE], sil=0.8)
    v = _at(tm, 0, 100.0)
    assert v[OPEN] < 3.0 and 45 < v[WIDTH] < 53


# -- head pose ----------------------------------------------------------------
def test_head_pose_drifts_bounded_smooth_deterministic():
    p = RigParams()
    a = head_pose(30000, np.random.default_rng(0), p)  # 20 minutes
    assert a.shape == (30000, 6) and a.dtype == np.float32
    t_max, deg_max = max_pose_extent(p)
    assert np.abs(a[:, :3]).max() <= t_max and np.abs(a[:, 3:]).max() <= deg_max
    # the slow drift has the stated spread (x, y; z and roll 0.6 times as much) ...
    assert 0.7 * p.head_drift_mm < a[:, 0].std() < 1.3 * p.head_drift_mm
    assert 0.7 * p.head_drift_deg < a[:, 3].std() < 1.3 * p.head_drift_deg
    assert a[:, 2].std() < 0.8 * a[:, 0].std()
    # ... and moves several mm within a minute, while frame to frame it is small
    minute = a[:1500, 0]
    assert minute.max() - minute.min() > 2.0
    step = np.abs(np.diff(a[:, 0]))
    assert np.median(step) < 0.2 and np.median(step) > 0.01
    np.testing.assert_array_equal(head_pose(500, np.random.default_rng(3), p),
                                  head_pose(500, np.random.default_rng(3), p))
    still = RigParams(head_drift_mm=0.0, head_drift_deg=0.0, head_jitter_mm=0.0,
                      head_jitter_deg=0.0)
    assert not head_pose(100, np.random.default_rng(0), still).any()


# -- audio --------------------------------------------------------------------
def test_audio_length_dtype_and_alignment(corpus):
    y = corpus.audio()
    assert y.dtype == np.int16
    assert y.size == round(corpus.duration_s * SMALL.audio_rate)
    rate = SMALL.audio_rate
    inv = inventory()

    def rms(kind):
        seg = [y[int(a * rate) + 80:int(b * rate) - 80] for a, b, s in corpus.timings
               if (s == SILENCE if kind == "sil" else inv[s].kind == kind)]
        x = np.concatenate([s.astype(np.float64) for s in seg if s.size])
        return np.sqrt(np.mean(x**2))

    assert rms("vowel") > 20 * (rms("sil") + 1.0)
    np.testing.assert_array_equal(y, corpus.audio())


def test_synth_audio_explicit_length():
    tm = _hand_timings([SILENCE, "ɑː", "s", SILENCE])
    y = synth_audio(tm, 1.0, 8000, np.random.default_rng(0))
    assert y.shape == (8000,) and y.dtype == np.int16 and np.abs(y).max() > 1000


# -- face and frames ----------------------------------------------------------
def test_session_determinism_and_seed_dependence(small_model):
    a = make_session(SMALL, 3, 2)
    b = make_session(SMALL, 3, 2)
    c = make_session(SMALL, 4, 2)
    assert isinstance(a, SessionScript)
    assert a.timings == b.timings and a.sentences == b.sentences
    np.testing.assert_array_equal(a.mouth, b.mouth)
    np.testing.assert_array_equal(a.pose, b.pose)
    assert a.timings != c.timings
    fa = list(a.frames(0, 3, small_model))
    fb = list(b.frames(0, 3, FaceModel(SMALL, 5)))
    for (da, ta), (db, tb) in zip(fa, fb, strict=True):
        np.testing.assert_array_equal(da, db)
        np.testing.assert_array_equal(ta, tb)
    dc, _ = next(c.frames(0, 1, small_model))
    assert not np.array_equal(dc, fa[0][0], equal_nan=True)


def test_speaker_seed_changes_face():
    a, b = FaceModel(SMALL, 1), FaceModel(SMALL, 2)
    assert not np.allclose(a.base_depth, b.base_depth, equal_nan=True)
    np.testing.assert_array_equal(a.base_depth, FaceModel(SMALL, 1).base_depth)


def test_frame_range_independence(small_model):
    s = make_session(SMALL, 8, 1)
    full = list(s.frames(0, 10, small_model))
    part = list(s.frames(5, 8, FaceModel(SMALL, 5)))
    for (d0, t0), (d1, t1) in zip(full[5:8], part, strict=True):
        np.testing.assert_array_equal(d0, d1)
        np.testing.assert_array_equal(t0, t1)
    # rendering out of order on the same model gives the same frames too
    again = list(s.frames(5, 8, small_model))
    np.testing.assert_array_equal(again[0][1], full[5][1])


def test_frames_rejects_bad_range(small_model):
    s = make_session(SMALL, 8, 1)
    with pytest.raises(ValueError):
        s.frames(3, 2, small_model)
    with pytest.raises(ValueError):
        s.frames(0, s.n_frames + 1, small_model)
    with pytest.raises(ValueError):
        s.frames(0, 1, FaceModel(RigParams(), 5))


def test_nan_at_edges_centre_finite(small_model):
    d, _ = small_model.render((2.0, 50.0, 2.0, 0.0), (0,) * 6, np.random.default_rng(0))
    H, W = SMALL.depth_shape
    assert d.shape == (H, W) and d.dtype == np.float32
    assert np.isnan(d[0, 0]) and np.isnan(d[-1, -1]) and np.isnan(d[H // 2, 0])
    assert np.isfinite(d[H // 4:3 * H // 4, W // 3:2 * W // 3]).all()
    r, c = small_model.depth_pixel(*small_model.landmarks["nose_tip"])
    assert 530 < np.nanmin(d[r - 2:r + 3, c - 2:c + 3]) < 570


def test_holes_vary_per_frame():
    p = RigParams(depth_shape=(100, 100), texture_shape=(64, 64), spike_rate=0.0)
    m = FaceModel(p, 0)
    masks = [np.isnan(m.render((2, 50, 2, 0), (0,) * 6, np.random.default_rng(k))[0])
             for k in range(4)]
    extra = [mk & m.mask for mk in masks]
    assert all(e.any() for e in extra)  # holes inside the face outline
    assert not all(np.array_equal(extra[0], e) for e in extra[1:])


def test_spikes_present():
    kw = dict(depth_shape=(100, 100), texture_shape=(64, 64), depth_noise_mm=0.4)
    spiky = FaceModel(RigParams(**kw, spike_rate=2e-3, spike_mm=15.0), 0)
    clean = FaceModel(RigParams(**kw, spike_rate=0.0), 0)
    mouth = (2.0, 50.0, 2.0, 0.0)
    d = spiky.render(mouth, (0,) * 6, np.random.default_rng(1))[0]
    d0 = clean.render(mouth, (0,) * 6, np.random.default_rng(1))[0]
    d0b = clean.render(mouth, (0,) * 6, np.random.default_rng(2))[0]
    diff = (d - d0)[np.isfinite(d) & np.isfinite(d0)]
    assert 5 <= (diff > 7.0).sum() + (diff < -7.0).sum() <= 60  # ~2e-3 of 10^4 pixels
    assert (diff > 7.0).any() and (diff < -7.0).any()
    noise = (d0 - d0b)[np.isfinite(d0) & np.isfinite(d0b)]
    assert np.abs(noise).max() < 7.0  # without spikes, nothing that large


def test_noise_level_matches_params():
    p = RigParams(depth_shape=(100, 100), texture_shape=(128, 128), spike_rate=0.0)
    m = FaceModel(p, 0)
    mouth = (0.0, 50.0, 2.0, 1.0)
    d1, t1 = m.render(mouth, (0,) * 6, np.random.default_rng(1))
    d2, t2 = m.render(mouth, (0,) * 6, np.random.default_rng(2))
    dd = (d1 - d2)[np.isfinite(d1 - d2)]
    assert abs(dd.std() / math.sqrt(2) - p.depth_noise_mm) < 0.05
    td = (t1 - t2)[(t1 > 0.05) & (t1 < 0.95) & (t2 > 0.05) & (t2 < 0.95)]
    assert abs(td.std() / math.sqrt(2) - p.texture_noise) < 0.002


def test_texture_range_lips_interior():
    p = RigParams(depth_shape=(50, 50), texture_shape=(256, 256))
    m = FaceModel(p, 2)
    _, closed = m.render((0.0, 50.0, 2.0, 1.0), (0,) * 6, np.random.default_rng(0))
    _, wide = m.render((20.0, 52.0, 2.0, 0.0), (0,) * 6, np.random.default_rng(0))
    for t in (closed, wide):
        assert t.shape == (256, 256, 3) and t.dtype == np.float32
        assert t.min() >= 0.0 and t.max() <= 1.0
    mx, my = m.landmarks["mouth"]

    def patch(img, x, y, r=2):
        i, j = m.texture_pixel(x, y)
        return img[i - r:i + r + 1, j - r:j + r + 1].mean(axis=(0, 1))

    lips = patch(closed, mx, my - 3.0)
    cheek = patch(closed, *m.landmarks["left_cheek"])
    above = patch(closed, mx, my - 13.0)  # skin between the upper lip and the nose
    assert lips.mean() < 0.85 * above.mean() and lips.mean() < 0.95 * cheek.mean()
    assert lips[0] / lips[1] > cheek[0] / cheek[1]  # redder
    inner = patch(wide, mx, my + 4.0)
    assert inner.mean() < 0.3 * cheek.mean()
    assert patch(closed, mx, my + 4.0).mean() > 2 * inner.mean()  # closed: no cavity
    teeth = patch(wide, mx, my - 6.0, r=1)
    assert teeth.mean() > cheek.mean() and teeth.mean() > 3 * inner.mean()


def test_depth_mouth_geometry():
    p = RigParams(depth_shape=(200, 200), texture_shape=(64, 64), depth_noise_mm=0.0,
                  spike_rate=0.0)
    m = FaceModel(p, 4)
    rng = np.random.default_rng(0)
    mx, my = m.landmarks["mouth"]
    r, c = m.depth_pixel(mx, my + 2.0)
    closed, _ = m.render((0.0, 50.0, 2.0, 1.0), (0,) * 6, rng)
    wide, _ = m.render((20.0, 50.0, 2.0, 0.0), (0,) * 6, rng)
    pout, _ = m.render((3.0, 42.0, 9.0, 0.0), (0,) * 6, rng)
    assert wide[r, c] - closed[r, c] > 15.0  # cavity steps back
    rl, cl = m.depth_pixel(mx, my - 4.0)  # upper lip
    assert m.base_depth[rl, cl] - closed[rl, cl] > 1.0  # lips are raised
    assert closed[rl, cl] - pout[rl, cl] > 3.0  # protrusion moves lips forward


def test_pose_moves_face():
    p = RigParams(depth_shape=(100, 100), texture_shape=(128, 128), depth_noise_mm=0.0,
                  spike_rate=0.0, texture_noise=0.0)
    m = FaceModel(p, 1)
    mouth = (5.0, 50.0, 2.0, 0.0)
    d0, t0 = m.render(mouth, (0,) * 6, np.random.default_rng(0))
    d1, t1 = m.render(mouth, (0, 0, 0, 3.0, 0, 0), np.random.default_rng(0))
    d2, _ = m.render(mouth, (0, 1.5, 0, 0, 3.0, 0), np.random.default_rng(0))
    assert not np.array_equal(t0, t1)
    # yaw turns the face towards +x: the nose column moves right
    def argmin(d, axis):
        return int(np.argmin(np.nan_to_num(d, nan=np.inf).min(axis=axis)))

    assert argmin(d1, 0) >= argmin(d0, 0) + 1
    assert argmin(d2, 1) >= argmin(d0, 1) + 1  # pitch and shift move it down


def test_pose_is_an_exact_rigid_motion():
    """Depth under a pose equals the rest surface moved rigidly (checked against an
    independent evaluation: the rest surface sampled by scipy at the shifted places,
    and the nose tip moved by R (X - c) + c + t)."""
    from scipy import ndimage

    from vss_core.geometry import rotation_matrix

    p = RigParams(depth_shape=(100, 100), texture_shape=(128, 128), depth_noise_mm=0.0,
                  spike_rate=0.0, texture_noise=0.0)
    m = FaceModel(p, 2)
    mouth = (5.0, 50.0, 2.0, 0.0)
    rest, t_rest = m.render(mouth, (0,) * 6, np.random.default_rng(0))
    px = 200.0 / 100  # mm per depth pixel
    # pure translation: the map shifts by (tx, ty) and every depth grows by tz
    moved, t_moved = m.render(mouth, (3.0, -2.0, 1.5, 0, 0, 0), np.random.default_rng(0))
    ref = ndimage.shift(np.nan_to_num(rest, nan=0.0), (-2.0 / px, 3.0 / px), order=1)
    ok = np.isfinite(moved) & (ndimage.minimum_filter(np.isfinite(rest), 5)) \
        & (ndimage.shift(np.isfinite(rest).astype(float), (-2.0 / px, 3.0 / px), order=0) > 0)
    ok[:5] = ok[-5:] = False
    ok[:, :5] = ok[:, -5:] = False
    assert ok.sum() > 2000
    np.testing.assert_allclose(moved[ok], ref[ok] + 1.5, atol=0.02)
    tref = ndimage.shift(t_rest[..., 1], (-2.0 / (200 / 128), 3.0 / (200 / 128)), order=1)
    inner = (slice(20, 108), slice(20, 108))
    np.testing.assert_allclose(t_moved[..., 1][inner], tref[inner], atol=0.02)
    # rotation: rest-pose surface points land where R (X - c) + c puts them (the posed
    # map, interpolated there, has the moved point's depth)
    pose = (0.0, 0.0, 0.0, 2.5, -1.5, 1.0)
    rot, _ = m.render(mouth, pose, np.random.default_rng(0))
    rr, cc = np.mgrid[20:80:3, 20:80:3]
    smooth = np.isfinite(ndimage.generic_filter(rest, np.max, size=5, mode="nearest"))
    keep = smooth[rr, cc]
    rr, cc = rr[keep], cc[keep]
    pts = np.stack([(cc + 0.5) * px - 100.0, (rr + 0.5) * px - 100.0, rest[rr, cc]])
    c = m.rotation_centre
    want = rotation_matrix(pose[3:]) @ (pts - c[:, None]) + c[:, None]
    got = ndimage.map_coordinates(np.nan_to_num(rot, nan=0.0),
                                  [(want[1] + 100.0) / px - 0.5, (want[0] + 100.0) / px - 0.5],
                                  order=1)
    err = np.abs(got - want[2])
    assert len(err) > 200 and np.median(err) < 0.05 and np.percentile(err, 90) < 0.3


def test_full_resolution_smoke():
    p = RigParams()
    m = FaceModel(p, 0)
    s = make_session(p, 1, 1)
    (d, t), = list(s.frames(10, 11, m))
    assert d.shape == (200, 200) and d.dtype == np.float32
    assert t.shape == (512, 512, 3) and t.dtype == np.float32
    assert 0.3 < np.isfinite(d).mean() < 0.75
    assert 540 < np.nanmin(d) < 560 and np.nanmax(d) < 700
    assert 0.0 <= t.min() and t.max() <= 1.0
