"""Ingest: EXR -> zarr round trip, idempotence, and every bad input leaving the corpus intact."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
import xarray as xr
from conftest import default_timings, glibc, make_session, malloc_env, tree_digest

from vss_core.capture.exr import write_depth, write_texture
from vss_core.capture.labels import write_textgrid
from vss_core.corpus.ingest import _aligned_blocks, ingest
from vss_core.corpus.store import open_corpus
from vss_core.errors import (
    CaptureFormatError,
    CorpusError,
    IngestError,
    LabelError,
    PhoneSymbolError,
)
from vss_core.params import IngestParams

PARAMS = IngestParams(frames_per_chunk=4)


def test_round_trip_values_identical(session_factory, tmp_path):
    _, d1, t1 = session_factory("s1", n_frames=13, seed=1)
    _, d2, t2 = session_factory("s2", n_frames=6, seed=2, label_format="lab")
    corpus = tmp_path / "corpus"
    report = ingest(session_factory.root, corpus, PARAMS)
    assert report.added == ["s1", "s2"] and report.frames_added == 19
    ds = xr.open_zarr(corpus)  # plain xarray, no vss code
    assert ds.depth.dtype == np.float32 and ds.depth.dims == ("frame", "y", "x")
    assert ds.texture.dims == ("frame", "ty", "tx", "channel")
    assert np.array_equal(ds.depth.values, np.concatenate([d1, d2]), equal_nan=True)
    assert np.array_equal(ds.texture.values, np.concatenate([t1, t2]))
    assert list(ds.session.values) == ["s1"] * 13 + ["s2"] * 6
    np.testing.assert_allclose(ds.time.values[13:], np.arange(6) / 25.0)
    assert list(ds.source_frame.values) == list(range(13)) + list(range(6))
    assert {"session", "time", "phone"} <= set(ds.depth.coords)


def test_float_texture_and_half_depth(session_factory, tmp_path):
    _, d, t = session_factory("s1", n_frames=5, half_depth=True, float_texture=True)
    corpus = tmp_path / "c"
    ingest(session_factory.root, corpus, IngestParams(texture_dtype="float32"))
    ds = open_corpus(corpus)
    assert ds.texture.dtype == np.float32
    assert np.array_equal(ds.texture.values, t)
    assert np.array_equal(ds.depth.values, d, equal_nan=True)


def test_frame_phones_and_interval_table(session_factory, tmp_path):
    timings = [(0.0, 0.1, "sil"), (0.1, 0.22, "p"), (0.22, 0.4, "æ"), (0.4, 0.48, "t")]
    session_factory("s1", n_frames=12, timings=timings)
    corpus = tmp_path / "c"
    ingest(session_factory.root, corpus, PARAMS)
    ds = open_corpus(corpus)
    # frame n at n/25 s: 0..2 sil, 3..5 p (0.12..0.20), 6..9 æ, 10..11 t
    assert list(ds.phone.values) == ["sil"] * 3 + ["p"] * 3 + ["æ"] * 4 + ["t"] * 2
    assert list(ds.interval_phone.values) == ["sil", "p", "æ", "t"]
    assert list(ds.interval_label.values) == ["sil", "P", "AE1", "T"]
    np.testing.assert_allclose(ds.interval_end.values, [0.1, 0.22, 0.4, 0.48])


@pytest.mark.parametrize("fmt", ["TextGrid", "lab"])
@pytest.mark.parametrize("phone_set", ["arpabet", "ipa"])
def test_label_formats_and_phone_sets(session_factory, tmp_path, fmt, phone_set):
    timings = [(0.0, 0.1, "sil"), (0.1, 0.2, "ʃ"), (0.2, 0.32, "ɔɪ"), (0.32, 0.4, "ŋ")]
    session_factory("s1", n_frames=10, timings=timings, label_format=fmt, phone_set=phone_set)
    ingest(session_factory.root, tmp_path / "c", PARAMS)
    ds = open_corpus(tmp_path / "c")
    assert list(ds.interval_phone.values) == ["sil", "ʃ", "ɔɪ", "ŋ"]


def test_reingest_changes_nothing(session_factory, tmp_path):
    session_factory("s1", n_frames=9)
    corpus = tmp_path / "c"
    ingest(session_factory.root, corpus, PARAMS)
    before = tree_digest(corpus)
    report = ingest(session_factory.root, corpus, PARAMS)
    assert report.added == [] and report.skipped == ["s1"]
    assert tree_digest(corpus) == before


def test_incremental_ingest_appends_only_new(session_factory, tmp_path):
    _, d1, _ = session_factory("s1", n_frames=9)
    corpus = tmp_path / "c"
    ingest(session_factory.root, corpus, PARAMS)
    _, d2, _ = session_factory("s2", n_frames=5, seed=3)
    report = ingest(session_factory.root, corpus, PARAMS)
    assert report.added == ["s2"] and report.skipped == ["s1"]
    ds = open_corpus(corpus)
    assert np.array_equal(ds.depth.values, np.concatenate([d1, d2]), equal_nan=True)
    recs = ds.attrs["sessions"]
    assert [(r["name"], r["frame_start"], r["n_frames"]) for r in recs] == [("s1", 0, 9),
                                                                            ("s2", 9, 5)]


@pytest.mark.parametrize("offset,n,chunk", [(0, 10, 4), (3, 10, 4), (4, 4, 4), (5, 1, 4),
                                            (7, 20, 8)])
def test_aligned_blocks_cover_whole_chunks(offset, n, chunk):
    blocks = _aligned_blocks(offset, n, chunk)
    assert blocks[0][0] == 0 and blocks[-1][1] == n
    assert all(a < b for a, b in blocks)
    assert all(b1 == a2 for (_, b1), (a2, _) in zip(blocks, blocks[1:]))
    chunks_of = [set(range((offset + a) // chunk, (offset + b - 1) // chunk + 1)) for a, b in blocks]
    for i, ci in enumerate(chunks_of):
        for cj in chunks_of[i + 1:]:
            assert not ci & cj  # no chunk written by two blocks


# ---------------------------------------------------------------------------
# bad input: each leaves an existing corpus byte-for-byte as it was
# ---------------------------------------------------------------------------

def _corrupt_truncated(folder):
    p = folder / "depth" / "0009.exr"
    p.write_bytes(p.read_bytes()[: len(p.read_bytes()) // 2])
    return "0009.exr", "not a readable OpenEXR"


def _corrupt_not_exr(folder):
    (folder / "texture" / "0005.exr").write_text("this is not an image")
    return "0005.exr", "not a readable OpenEXR"


def _corrupt_missing_z(folder):
    write_texture(folder / "depth" / "0003.exr", np.zeros((12, 10, 3)))
    return "0003.exr", "channel(s) ['Z'] missing"


def _corrupt_missing_rgb(folder):
    write_depth(folder / "texture" / "0002.exr", np.zeros((16, 14)))
    return "0002.exr", "channel(s) ['R', 'G', 'B'] missing"


def _corrupt_wrong_size(folder):
    write_depth(folder / "depth" / "0004.exr", np.zeros((11, 10)))
    return "0004.exr", "expected 12x10"


def _corrupt_gap(folder):
    (folder / "depth" / "0006.exr").unlink()
    (folder / "texture" / "0006.exr").unlink()
    return "depth", "gap in frame numbering: frame 5 is followed by 7"


def _corrupt_depth_without_texture(folder):
    (folder / "texture" / "0011.exr").unlink()
    return "0011.exr", "depth frame 11 has no texture"


def _corrupt_labels_too_long(folder):
    (folder / "phones.TextGrid").unlink()
    (folder / "phones.lab").write_text("0 1000000 sil\n1000000 9000000 AA1\n")
    return "phones.lab", "ends at 0.9000 s, after the session's 16 frames"


def _corrupt_labels_negative(folder):
    (folder / "phones.TextGrid").unlink()
    (folder / "phones.lab").write_text("-500000 1000000 sil\n1000000 2000000 AA1\n")
    return "phones.lab", "starts at -0.0500 s"


def _corrupt_labels_overlap(folder):
    (folder / "phones.TextGrid").unlink()
    (folder / "phones.lab").write_text("0 1000000 sil\n900000 2000000 AA1\n")
    return "phones.lab", "overlaps"


def _corrupt_labels_unsorted(folder):
    text = (folder / "phones.TextGrid").read_text()
    # swap the times of intervals 2 and 3 in place, keeping the file well formed
    head, rest = text.split("intervals [2]:", 1)
    second, third = rest.split("intervals [3]:", 1)
    third, tail = third.split("intervals [4]:", 1)
    (folder / "phones.TextGrid").write_text(
        head + "intervals [2]:" + third + "intervals [3]:" + second + "intervals [4]:" + tail)
    return "phones.TextGrid", "out of order"


def _corrupt_unknown_phone(folder):
    (folder / "phones.TextGrid").unlink()
    (folder / "phones.lab").write_text("0 1000000 sil\n1000000 2000000 QQ1\n")
    return "phones.lab", "line 2: phone symbol 'QQ1' maps to nothing"


def _corrupt_missing_json(folder):
    (folder / "session.json").unlink()
    return "session.json", "session.json is missing"


def _corrupt_malformed_json(folder):
    (folder / "session.json").write_text('{"fps": 25,')
    return "session.json", "malformed session.json"


def _corrupt_bad_fps(folder):
    (folder / "session.json").write_text('{"fps": "fast"}')
    return "session.json", "fps is 'fast'"


def _corrupt_empty(folder):
    shutil.rmtree(folder / "depth")
    shutil.rmtree(folder / "texture")
    (folder / "depth").mkdir()
    (folder / "texture").mkdir()
    return "bad", "empty session"


def _corrupt_other_fps(folder):
    meta = json.loads((folder / "session.json").read_text())
    (folder / "session.json").write_text(json.dumps(meta | {"fps": 30}))
    write_textgrid(folder / "phones.TextGrid", default_timings(16, 30.0), duration=16 / 30)
    return "bad", "fps 30 differs from the corpus's 25 fps"


def _corrupt_nan_texture(folder):
    tex = np.full((16, 14, 3), 0.5, dtype=np.float32)
    tex[3, 4, 1] = np.nan
    tex[7, 2, :] = np.inf
    write_texture(folder / "texture" / "0008.exr", tex, half=True)
    return "0008.exr", "2 texture pixel(s) are NaN or infinite"


def _corrupt_texture_overflow(folder):
    tex = np.full((16, 14, 3), 0.5, dtype=np.float32)
    tex[0, :5, 0] = 70000.0  # FLOAT: finite, but above the largest float16 the corpus stores
    write_texture(folder / "texture" / "0010.exr", tex, half=False)
    return "0010.exr", "5 texture pixel(s) are NaN or infinite as stored (float16"


def _corrupt_inf_depth(folder):
    d = np.full((12, 10), 500.0, dtype=np.float32)
    d[2, 2] = np.inf
    write_depth(folder / "depth" / "0001.exr", d)
    return "0001.exr", "1 depth pixel(s) are infinite"


CORRUPTIONS = {f.__name__.removeprefix("_corrupt_"): f for f in [
    _corrupt_nan_texture, _corrupt_texture_overflow, _corrupt_inf_depth,
    _corrupt_truncated, _corrupt_not_exr, _corrupt_missing_z, _corrupt_missing_rgb,
    _corrupt_wrong_size, _corrupt_gap, _corrupt_depth_without_texture, _corrupt_labels_too_long,
    _corrupt_labels_negative, _corrupt_labels_overlap, _corrupt_labels_unsorted,
    _corrupt_unknown_phone, _corrupt_missing_json, _corrupt_malformed_json, _corrupt_bad_fps,
    _corrupt_empty, _corrupt_other_fps]}


@pytest.fixture
def base_corpus(tmp_path):
    """A corpus of one good 13-frame session (ends mid-chunk), plus its digest."""
    good = tmp_path / "good"
    good.mkdir()
    make_session(good, "a", n_frames=13, seed=5)
    corpus = tmp_path / "corpus"
    ingest(good, corpus, PARAMS)
    return corpus, tree_digest(corpus)


@pytest.mark.parametrize("kind", sorted(CORRUPTIONS))
def test_bad_session_is_rejected_and_corpus_untouched(tmp_path, base_corpus, kind):
    corpus, before = base_corpus
    bad_root = tmp_path / "bad_root"
    bad_root.mkdir()
    folder, _, _ = make_session(bad_root, "bad", n_frames=16, seed=9)
    culprit, expected = CORRUPTIONS[kind](folder)
    with pytest.raises(IngestError) as info:
        ingest(bad_root, corpus, PARAMS)
    err = info.value.failures["bad"]
    assert isinstance(err, CaptureFormatError | CorpusError)
    msg = str(err)
    assert "'bad'" in msg, msg  # names the session
    assert culprit in msg, msg  # names the file
    assert expected in msg, msg  # says what was wrong / expected
    assert tree_digest(corpus) == before


def test_label_error_types(tmp_path, base_corpus):
    corpus, _ = base_corpus
    root = tmp_path / "r"
    root.mkdir()
    folder, _, _ = make_session(root, "bad", n_frames=16)
    _corrupt_unknown_phone(folder)
    with pytest.raises(IngestError) as info:
        ingest(root, corpus, PARAMS)
    assert isinstance(info.value.failures["bad"], PhoneSymbolError)
    assert isinstance(info.value.failures["bad"], LabelError)
    assert isinstance(info.value.failures["bad"], ValueError)


def test_first_session_bad_leaves_no_corpus(tmp_path):
    root = tmp_path / "r"
    root.mkdir()
    folder, _, _ = make_session(root, "bad", n_frames=16)
    _corrupt_truncated(folder)
    corpus = tmp_path / "c"
    with pytest.raises(IngestError):
        ingest(root, corpus, PARAMS)
    assert not (corpus / "zarr.json").exists()
    # a good session afterwards starts a fresh corpus with its own fps
    good = tmp_path / "g"
    good.mkdir()
    make_session(good, "ok", n_frames=5, fps=30.0)
    ingest(good, corpus, PARAMS)
    assert open_corpus(corpus).attrs["fps"] == 30.0


def test_many_sessions_one_bad_good_ones_land(tmp_path):
    root = tmp_path / "r"
    root.mkdir()
    _, d1, _ = make_session(root, "s1", n_frames=6, seed=1)
    folder, _, _ = make_session(root, "s2", n_frames=9, seed=2)
    _corrupt_truncated_at(folder, 7)
    _, d3, _ = make_session(root, "s3", n_frames=7, seed=3)
    corpus = tmp_path / "c"
    with pytest.raises(IngestError) as info:
        ingest(root, corpus, PARAMS)
    assert list(info.value.failures) == ["s2"]
    assert info.value.report.added == ["s1", "s3"]
    ds = open_corpus(corpus)
    assert np.array_equal(ds.depth.values, np.concatenate([d1, d3]), equal_nan=True)


def _corrupt_truncated_at(folder, n):
    p = folder / "texture" / f"{n:04d}.exr"
    p.write_bytes(p.read_bytes()[:300])


def test_not_a_corpus(tmp_path, session_factory):
    session_factory("s1", n_frames=3)
    other = tmp_path / "other"
    other.mkdir()
    (other / "notes.txt").write_text("mine")
    with pytest.raises(CorpusError, match="not a vss corpus"):
        ingest(session_factory.root, other, PARAMS)
    assert (other / "notes.txt").read_text() == "mine"
    with pytest.raises(CorpusError, match="does not exist"):
        open_corpus(tmp_path / "nowhere")
    with pytest.raises(CorpusError, match="not a vss corpus"):
        open_corpus(other)


def test_missing_captures_folder(tmp_path):
    with pytest.raises(CaptureFormatError, match="does not exist"):
        ingest(tmp_path / "nope", tmp_path / "c", PARAMS)


def test_captures_never_modified(session_factory, tmp_path):
    session_factory("s1", n_frames=5)
    before = tree_digest(session_factory.root)
    ingest(session_factory.root, tmp_path / "c", PARAMS)
    assert tree_digest(session_factory.root) == before


def test_session_landed_by_another_ingest_meanwhile_is_skipped(tmp_path, monkeypatch):
    """Two ingests racing on one session: the second finds it under the lock and skips."""
    import vss_core.corpus.ingest as ing

    root = tmp_path / "r"
    root.mkdir()
    make_session(root, "s1", n_frames=5)
    corpus = tmp_path / "c"
    real_open = ing.open_session
    state = {"raced": False}

    def racing_open(folder, **kw):
        sess = real_open(folder, **kw)
        if not state["raced"]:
            state["raced"] = True
            monkeypatch.setattr(ing, "open_session", real_open)
            ingest(root, corpus, PARAMS)  # the other ingest lands s1 now
        return sess

    monkeypatch.setattr(ing, "open_session", racing_open)
    report = ingest(root, corpus, PARAMS)
    assert report.added == [] and report.skipped == ["s1"]
    assert [s["name"] for s in open_corpus(corpus).attrs["sessions"]] == ["s1"]


def test_kill_after_commit_keeps_the_committed_session(tmp_path, monkeypatch):
    """A process that dies after writing the new root attributes but before removing
    its journal has committed: the next writer finishes the commit, never undoes it."""
    import vss_core.corpus.journal as cm

    root = tmp_path / "r"
    root.mkdir()
    _, d1, _ = make_session(root, "a", n_frames=6, seed=1)
    corpus = tmp_path / "c"

    def die(self):
        raise SystemExit("killed after commit")

    monkeypatch.setattr(cm.CorpusTransaction, "_finish_journal", die)
    with pytest.raises(SystemExit):
        ingest(root, corpus, PARAMS)
    monkeypatch.undo()
    assert (corpus / ".vss-journal").exists()
    make_session(root, "b", n_frames=4, seed=2)
    ingest(root, corpus, PARAMS)  # takes the lock, finds the journal: rolls forward
    ds = open_corpus(corpus)
    assert [s["name"] for s in ds.attrs["sessions"]] == ["a", "b"]
    assert np.array_equal(ds.depth.values[:6], d1, equal_nan=True)


# ---------------------------------------------------------------------------
# capture geometry (pixel pitch) in session.json
# ---------------------------------------------------------------------------

def _set_meta(folder, **kw):
    meta = json.loads((folder / "session.json").read_text())
    meta.update(kw)
    (folder / "session.json").write_text(json.dumps(meta))


def test_pixel_pitch_recorded_default_said_once(session_factory, tmp_path, caplog):
    import logging

    f1, _, _ = session_factory("s1", n_frames=8, seed=1)
    f2, _, _ = session_factory("s2", n_frames=8, seed=2)
    _set_meta(f2, pixel_mm=[1.0, 1.0])
    corpus = tmp_path / "c.zarr"
    with caplog.at_level(logging.WARNING, logger="vss_core.corpus.ingest"):
        ingest(session_factory.root, corpus, PARAMS, num_workers=2)
        ingest(session_factory.root, corpus, PARAMS, num_workers=2)  # nothing new: silent
    said = [r for r in caplog.records if "pixel_mm" in r.getMessage()]
    assert len(said) == 1 and "'s1'" in said[0].getMessage()
    attrs = open_corpus(corpus).attrs
    assert attrs["pixel_mm"] == [1.0, 1.0]
    rec = {s["name"]: s for s in attrs["sessions"]}
    assert rec["s1"]["pixel_mm_default"] and not rec["s2"]["pixel_mm_default"]


def test_pixel_pitch_mismatch_and_malformed(session_factory, tmp_path):
    f1, _, _ = session_factory("s1", n_frames=8, seed=1)
    _set_meta(f1, pixel_mm=0.5)
    corpus = tmp_path / "c.zarr"
    ingest(session_factory.root, corpus, PARAMS, num_workers=2)
    before = tree_digest(corpus)
    f2, _, _ = session_factory("s2", n_frames=8, seed=2)
    _set_meta(f2, pixel_mm=[0.5, 0.6])
    f3, _, _ = session_factory("s3", n_frames=8, seed=3)
    _set_meta(f3, pixel_mm="wide")
    with pytest.raises(IngestError) as err:
        ingest(session_factory.root, corpus, PARAMS, num_workers=2)
    fails = err.value.failures
    assert "pixel_mm [0.5, 0.6] differs from the corpus's [0.5, 0.5]" in str(fails["s2"])
    assert isinstance(fails["s3"], CaptureFormatError) and "pixel_mm is 'wide'" in str(fails["s3"])
    assert tree_digest(corpus) == before


def test_half_float_finite_check_agrees_with_numpy_on_every_bit_pattern():
    """The ingest's float16 finite test reads the bits; against np.isfinite on all 65,536
    half-float patterns, one at a time and in frames with a single bad value."""
    from vss_core.capture.session import _all_finite

    every = np.arange(65536, dtype=np.uint16).view(np.float16)
    with np.errstate(invalid="ignore"):
        want = np.isfinite(every)
    got = np.array([_all_finite(every[i:i + 1]) for i in range(65536)])
    np.testing.assert_array_equal(got, want)
    assert not want.all() and want.sum() == 65536 - 2 * 1024  # NaNs and ±inf: 2048
    frame = np.full((8, 6, 3), 0.25, np.float16)
    assert _all_finite(frame) and _all_finite(frame[:, ::2]) and _all_finite(frame[:0])
    for bad in (np.nan, np.inf, -np.inf):
        f = frame.copy()
        f[5, 1, 2] = bad
        assert not _all_finite(f) and not _all_finite(f[:, ::-1])
    assert _all_finite(np.float16([65504.0, -65504.0, 6e-8]))
    assert not _all_finite(np.float32([1.0, np.inf])) and _all_finite(np.float32([1.0, 2.0]))


_ARENAS = """
import ctypes, sys, threading
from vss_core.malloc import one_malloc_arena
took = one_malloc_arena() if sys.argv[1] == "one" else None
gate = threading.Barrier(4)
def work():
    keep = [bytearray(64 * 1024) for _ in range(64)]  # malloc'd, below the mmap threshold
    gate.wait()
    del keep
threads = [threading.Thread(target=work) for _ in range(3)]
for t in threads:
    t.start()
gate.wait()
for t in threads:
    t.join()
sys.stdout.write(f"took={took}\\n")
sys.stdout.flush()
ctypes.CDLL(None).malloc_stats()  # glibc: one "Arena N:" block per arena, on stderr
"""


@pytest.mark.skipif(not glibc(), reason="not glibc")
def test_one_malloc_arena_makes_the_threads_share_the_main_arena():
    import subprocess
    import sys

    def arenas(mode):
        r = subprocess.run([sys.executable, "-c", _ARENAS, mode], capture_output=True,
                           text=True, check=True, env=malloc_env())
        return r.stdout.strip(), r.stderr.count("Arena ")

    assert arenas("default") == ("took=None", 4)  # the main thread's and one per thread
    assert arenas("one") == ("took=True", 1)
