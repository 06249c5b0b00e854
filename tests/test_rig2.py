"""The second capture generator: it is not the rig (vocabulary, durations, rate, mouth
trajectories for the same timed sentence, nuisances) and vss ingests what it writes."""

from __future__ import annotations

import numpy as np
import pytest

from vss_core.capture.phones import SILENCE
from vss_core.rig2.capture import make_session, write_capture_set
from vss_core.rig2.speech import RATE_RANGE, articulate, timed_phones, vocabulary


def test_vocabulary_is_not_the_rigs():
    from vss_core.rig.speech import rig_words

    v = vocabulary()
    assert len(v) == 600 and not set(v) & set(rig_words())
    assert vocabulary() == v  # deterministic


def test_same_timed_sentence_gives_another_mouth_trajectory():
    """The rig's own timings, articulated by both generators: not the same mouth."""
    from vss_core.rig.speech import make_script, mouth_trajectory, phone_timings

    rng = np.random.default_rng(4)
    sentences = make_script(rng, 6)
    timings = phone_timings(sentences, rng)
    n = int(np.ceil(timings[-1][1] * 25))
    rig = mouth_trajectory(timings, n, 25.0).astype(np.float64)
    gen2 = articulate([(a, b, p, p) for a, b, p in timings], n, 25.0).astype(np.float64)
    spread = rig.std(axis=0)
    rms = np.sqrt(((gen2 - rig) ** 2).mean(axis=0)) / spread
    # opening, width and protrusion differ by at least a third of the rig's own spread
    assert (rms[:3] > 0.33).all(), rms
    # and the trajectories are not a rescaling of one another: per parameter, the best
    # affine map of one onto the other leaves a large part unexplained
    for j in range(3):
        a = np.c_[gen2[:, j], np.ones(n)]
        coef, *_ = np.linalg.lstsq(a, rig[:, j], rcond=None)
        unexplained = np.var(rig[:, j] - a @ coef) / np.var(rig[:, j])
        assert unexplained > 0.1, (j, unexplained)


def test_look_ahead_rounding_spreads_over_the_consonants_before_the_vowel():
    """Henke's look-ahead: /s t k/ before /uː/ take its protrusion from the start of the
    cluster (the target is held across them); the rig's dominance functions decay with
    the distance to the vowel, so there the first consonant is barely protruded."""
    from vss_core.rig.speech import mouth_trajectory

    def protrusion_at_s(vowel, fn):
        t = [(0.0, 0.5, SILENCE), (0.5, 0.62, "s"), (0.62, 0.72, "t"), (0.72, 0.82, "k"),
             (0.82, 1.0, vowel), (1.0, 1.4, SILENCE)]
        m = fn(t)
        return float(m[int(round(0.6 * 25)), 2])

    def gen2(t):
        return articulate([(a, b, p, p) for a, b, p in t], 35, 25.0)

    def rig(t):
        return mouth_trajectory(t, 35, 25.0)

    lead2 = protrusion_at_s("uː", gen2) - protrusion_at_s("iː", gen2)
    lead_rig = protrusion_at_s("uː", rig) - protrusion_at_s("iː", rig)
    assert lead2 > 3.0 and lead2 > 2 * lead_rig, (lead2, lead_rig)


def test_durations_and_rate():
    rng = np.random.default_rng(1)
    from vss_core.rig2.speech import make_sentences

    sents = make_sentences(rng, 30)
    t = timed_phones(sents, rng)
    d = np.array([b - a for a, b, p, _ in t if p != SILENCE])
    assert d.min() >= 1.5 / 25
    # gamma around kind means over rate 0.7-1.4: median ~ 0.08-0.11 s, a long right tail
    assert 0.06 < np.median(d) < 0.12 and np.percentile(d, 95) > 2 * np.median(d)
    labels = [lab for *_, lab in t]
    assert any(lab[-1:] in "012" for lab in labels if lab)  # stress digits
    assert "" in labels and labels[0] == "" and labels[-1] == ""
    assert RATE_RANGE == (0.7, 1.4)


def test_sessions_are_seeded_and_carry_nuisances():
    a, b = make_session(3, 0, 4), make_session(3, 0, 4)
    np.testing.assert_array_equal(a.mouth, b.mouth)
    np.testing.assert_array_equal(a.pose, b.pose)
    assert make_session(3, 1, 4).timings != a.timings
    smile, brow, blink = a.nuisance.T
    assert blink.max() > 0.9 and (blink > 0.5).mean() < 0.2  # a few blinks
    assert smile.std() > 0.05
    assert np.ptp(a.pose[:, :2], axis=0).min() > 0.5  # the head drifts


@pytest.fixture(scope="module")
def captures(tmp_path_factory):
    out = tmp_path_factory.mktemp("gen2") / "captures"
    write_capture_set(out, n_sessions=2, sentences_per_session=2, seed=5,
                      depth_shape=(40, 40), texture_shape=(48, 48))
    return out


def test_vss_ingests_the_second_generator(captures, tmp_path):
    from vss_core.corpus.ingest import ingest
    from vss_core.corpus.store import read_corpus_attrs
    from vss_core.evaluation.sentences import find_sentences, read_intervals
    from vss_core.evaluation.truth import load_ground_truth

    corpus = tmp_path / "c.zarr"
    rep = ingest(captures, corpus, num_workers=1)
    assert len(rep.added) == 2
    attrs = read_corpus_attrs(corpus)
    s0 = make_session(5, 0, 2)
    assert attrs["sessions"][0]["n_frames"] == s0.n_frames
    assert attrs["n_intervals"] == len(s0.timings) + len(make_session(5, 1, 2).timings)
    ivs = read_intervals(corpus, attrs["n_intervals"])
    # the internal phones are what the generator said (stress digits parsed, "" and sp
    # silences)
    assert [str(p) for p in ivs[3][:len(s0.timings)]] == [p for _, _, p, _ in s0.timings]
    assert len(find_sentences(attrs, ivs)) >= 4
    truth = load_ground_truth(corpus, attrs)
    np.testing.assert_allclose(truth.mouth[:s0.n_frames], s0.mouth, atol=1e-3)
    assert truth.pose is not None
