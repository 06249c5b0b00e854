"""Ingest of real-world session variants (issue 25): Unicode folder names, labels that
cover part of a session whose audio speaks on, refusals that leave nothing behind."""

from __future__ import annotations

import os
import shutil
import unicodedata

import numpy as np
import pytest
from conftest import default_timings, make_session, tree_digest
from typer.testing import CliRunner

from vss_core.capture.coverage import check_label_coverage, unlabelled_speech
from vss_core.capture.exr import write_texture
from vss_core.capture.labels import PhoneIntervals
from vss_core.capture.session import normalised_name, open_session
from vss_core.corpus.ingest import ingest
from vss_core.corpus.labels import export_labels, session_record
from vss_core.corpus.store import open_corpus
from vss_core.errors import IngestError, LabelError
from vss_core.params import IngestParams

PARAMS = IngestParams(frames_per_chunk=4)
NFC = unicodedata.normalize("NFC", "café")
NFD = unicodedata.normalize("NFD", "café")


def _write_wav(path, samples, rate=16000):
    from scipy.io import wavfile
    wavfile.write(path, rate, np.round(np.clip(samples, -1, 1) * 32767).astype(np.int16))


def _voice(duration, spans, rate=16000, seed=0):
    """A vowel-like buzz (150 Hz harmonics) inside ``spans`` (seconds), faint noise
    elsewhere: (n,) float64."""
    rng = np.random.default_rng(seed)
    t = np.arange(int(duration * rate)) / rate
    x = 1e-4 * rng.standard_normal(t.size)
    buzz = sum(np.sin(2 * np.pi * 150 * k * t) / k for k in range(1, 8)) * 0.15
    for a, b in spans:
        x = np.where((t >= a) & (t < b), x + buzz, x)
    return x


# -- Unicode session names --------------------------------------------------------------

def test_nfd_and_nfc_folders_are_one_session(tmp_path):
    assert NFC != NFD and normalised_name(NFD) == NFC
    nfd_root, nfc_root = tmp_path / "from-mac", tmp_path / "typed"
    nfd_root.mkdir()
    folder, depth, _ = make_session(nfd_root, NFD, n_frames=6, seed=3)
    assert open_session(folder).name == NFC
    corpus = tmp_path / "c"
    assert ingest(nfd_root, corpus, PARAMS).added == [NFC]
    shutil.copytree(folder, nfc_root / NFC)
    report = ingest(nfc_root, corpus, PARAMS)  # the same capture under its NFC name
    assert report.added == [] and report.skipped == [NFC]
    ds = open_corpus(corpus)
    assert [s["name"] for s in ds.attrs["sessions"]] == [NFC]
    assert ds.sizes["frame"] == 6  # not twice
    assert set(ds.session.values.astype(object)) == {NFC}
    # both spellings find it
    assert session_record(corpus, NFD)["name"] == session_record(corpus, NFC)["name"] == NFC
    export_labels(corpus, NFC, tmp_path / "out.TextGrid")
    assert (tmp_path / "out.TextGrid").is_file()


def test_labels_export_cli_finds_a_session_stored_under_its_nfd_name(tmp_path, monkeypatch):
    """A corpus ingested before names were normalised holds ``'cafe\\u0301'``; typing the
    NFC name finds it (it said "no session 'café'" listing an identical-looking name)."""
    from vss_core.cli import app

    root = tmp_path / "r"
    root.mkdir()
    make_session(root, "cafe\u0301", n_frames=5)
    corpus = tmp_path / "c"
    import vss_core.corpus.ingest as ing
    monkeypatch.setattr(ing, "normalised_name", lambda f: f.name if hasattr(f, "name") else f)
    monkeypatch.setattr("vss_core.capture.session.normalised_name",
                        lambda f: f.name if hasattr(f, "name") else f)
    ingest(root, corpus, PARAMS)  # as the old code stored it
    monkeypatch.undo()
    assert [s["name"] for s in open_corpus(corpus).attrs["sessions"]] == [NFD]
    out = tmp_path / "x.TextGrid"
    res = CliRunner().invoke(app, ["labels", "export", "--corpus", str(corpus),
                                   "--session", NFC, "--out", str(out)])
    assert res.exit_code == 0, res.output
    assert out.is_file()
    # and ingesting the same folder again (now normalised) adds nothing
    assert ingest(root, corpus, PARAMS).skipped == [NFC]
    assert open_corpus(corpus).sizes["frame"] == 5


# -- labels that stop while the audio speaks on ------------------------------------------

def _half_labelled(root, name, n_frames=50, fps=25.0, audio_spans=None):
    """A 2 s session labelled over its first second only; audio speaks 0.1-1.9 s."""
    timings = default_timings(n_frames // 2, fps)  # sil .. phones .. sil, ends at 1.0 s
    folder, _, _ = make_session(root, name, n_frames=n_frames, fps=fps, timings=timings)
    dur = n_frames / fps
    _write_wav(folder / "audio.wav", _voice(dur, audio_spans or [(0.1, 1.9)]))
    return folder


def test_half_labelled_session_with_speech_is_refused_corpus_unchanged(tmp_path):
    good = tmp_path / "good"
    good.mkdir()
    make_session(good, "a", n_frames=13, seed=5)
    corpus = tmp_path / "c"
    ingest(good, corpus, PARAMS)
    before = tree_digest(corpus)
    root = tmp_path / "r"
    root.mkdir()
    _half_labelled(root, "half")
    with pytest.raises(IngestError) as info:
        ingest(root, corpus, PARAMS)
    err = info.value.failures["half"]
    assert isinstance(err, LabelError)
    msg = str(err)
    assert "phones.TextGrid" in msg and "audio.wav has speech for" in msg, msg
    assert "the last phone ends at 0.90 s of the session's 2.00 s" in msg, msg
    assert "--accept-unlabelled-speech" in msg, msg
    # the stretch found is the unlabelled speech, 0.9-1.9 s (less 50 ms at the label edge)
    start, end = (float(v) for v in msg.split("(")[1].split(" s")[0].split("-"))
    assert 0.93 <= start <= 0.97 and 1.88 <= end <= 1.92, msg
    assert tree_digest(corpus) == before
    report = ingest(root, corpus, PARAMS, accept_unlabelled_speech=True)
    assert report.added == ["half"]


def test_speech_only_inside_phones_is_accepted(tmp_path):
    root = tmp_path / "r"
    root.mkdir()
    # labels cover the first second; the audio speaks only there (then silence)
    tim = default_timings(25, 25.0)
    _half_labelled(root, "ok", audio_spans=[(tim[1][0], tim[-1][0])])
    assert ingest(root, tmp_path / "c", PARAMS).added == ["ok"]


def test_short_sounds_in_silence_are_not_speech():
    rate, dur = 16000, 3.0
    iv = PhoneIntervals(np.array([0.0, 1.0]), np.array([1.0, 2.0]), ("sil", "ɑː"), ("sil", "AA"))
    x = _voice(dur, [(1.0, 2.0), (0.3, 0.6), (2.04, 2.3)])  # a 0.3 s breath; 0.26 s late
    assert unlabelled_speech(iv, x.astype(np.float32), rate, dur) == []
    x = _voice(dur, [(1.0, 2.0), (2.2, 2.9)])
    (a, b), = unlabelled_speech(iv, x.astype(np.float32), rate, dur)
    assert 2.18 <= a <= 2.22 and 2.88 <= b <= 2.92
    assert unlabelled_speech(iv, np.zeros(int(dur * rate), np.float32), rate, dur) == []


def test_rig_sessions_pass_the_coverage_check(tmp_path):
    from vss_core.rig.capture import write_capture_set
    from vss_core.rig.params import RigParams

    folders = write_capture_set(tmp_path / "caps", n_sessions=2, sentences_per_session=2,
                                seed=4, params=RigParams(depth_shape=(20, 20),
                                                         texture_shape=(24, 24)),
                                num_workers=2)
    for f in folders:
        s = open_session(f)
        check_label_coverage(s.intervals, f / "audio.wav", s.n_frames, s.fps, session=s.name)
        # and the same labels cut to their first half are refused
        keep = s.intervals.end <= s.n_frames / s.fps / 2
        cut = PhoneIntervals(s.intervals.start[keep], s.intervals.end[keep],
                             tuple(np.array(s.intervals.phone)[keep]),
                             tuple(np.array(s.intervals.label)[keep]), s.intervals.source)
        with pytest.raises(LabelError, match="has speech for"):
            check_label_coverage(cut, f / "audio.wav", s.n_frames, s.fps, session=s.name)


def test_corrected_labels_that_stop_early_are_refused_too(tmp_path):
    root = tmp_path / "r"
    root.mkdir()
    folder, _, _ = make_session(root, "s", n_frames=50)
    _write_wav(folder / "audio.wav", _voice(2.0, [(0.2, 1.8)]))
    corpus = tmp_path / "c"
    ingest(root, corpus, PARAMS)
    from vss_core.capture.labels import write_textgrid
    write_textgrid(folder / "phones.TextGrid", default_timings(25, 25.0), "arpabet",
                   duration=2.0)
    with pytest.raises(IngestError) as info:
        ingest(root, corpus, PARAMS)
    assert "has speech for" in str(info.value.failures["s"])
    assert ingest(root, corpus, PARAMS, accept_unlabelled_speech=True).relabelled == ["s"]


# -- a refusal mid-decode leaves nothing, and never shows 100 % --------------------------

def _folders(root):
    return {os.path.relpath(d, root) for d, _, _ in os.walk(root)}


def test_refused_ingest_leaves_no_empty_chunk_folders_nor_100_percent(tmp_path):
    good = tmp_path / "good"
    good.mkdir()
    make_session(good, "a", n_frames=13, seed=5)
    corpus = tmp_path / "c"
    ingest(good, corpus, PARAMS)
    files, dirs = tree_digest(corpus), _folders(corpus)
    bad = tmp_path / "bad"
    bad.mkdir()
    folder, _, _ = make_session(bad, "bad", n_frames=64, seed=9)
    tex = np.full((16, 14, 3), 0.5, dtype=np.float32)
    tex[3, 4, 1] = np.nan  # found only when frame 50 is decoded, after others were written
    write_texture(folder / "texture" / "0050.exr", tex, half=True)
    seen = []
    with pytest.raises(IngestError, match="0050.exr"):
        ingest(bad, corpus, PARAMS, num_workers=2, progress=seen.append)
    assert tree_digest(corpus) == files
    assert _folders(corpus) == dirs  # no chunk folders of the rolled-back frames
    assert seen and all(p.done < p.total for p in seen), [str(p) for p in seen]
