"""Synthesis planning on a built corpus: provenance rows, captured sentences, errors."""

from __future__ import annotations

import csv

import numpy as np
import pytest
from conftest import LowRankSource, write_sources

from vss_core.build import build
from vss_core.capture.labels import PhoneIntervals
from vss_core.corpus.store import open_corpus
from vss_core.errors import CorpusError
from vss_core.params import BuildParams, PCAParams, TransitionParams, WaveletParams
from vss_core.synthesis.planning import MANIFEST_COLUMNS, plan, write_manifest

PARAMS = BuildParams(wavelet=WaveletParams(texture_levels=None), pca=PCAParams(n_components=5),
                     transitions=TransitionParams(block=32))


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """Two sessions saying different things (so a sentence's own units are unique)."""
    a, b = LowRankSource("a", 41, 1), LowRankSource("b", 30, 2)
    phones = ("sil", "m", "ɪ", "s", "t", "ə", "r", "iː", "z", "sil")
    iv = b.intervals
    b.intervals = PhoneIntervals(iv.start, iv.end, phones, phones, iv.source)
    path = write_sources(tmp_path_factory.mktemp("built") / "corpus", [a, b])
    build(path, PARAMS, num_workers=2)
    return path


def session_target(corpus, name):
    ds = open_corpus(corpus)
    sel = ds.interval_session.values == name
    return PhoneIntervals(ds.interval_start.values[sel], ds.interval_end.values[sel],
                          tuple(str(p) for p in ds.interval_phone.values[sel]),
                          tuple(str(p) for p in ds.interval_label.values[sel]), name)


def test_captured_sentence_plays_back_its_own_frames(built):
    target = session_target(built, "b")
    p = plan(built, target)
    assert [r["session"] for r in p.rows] == ["b"] * len(p.rows)
    assert [r["source_frame"] for r in p.rows] == list(range(len(p.rows)))
    assert sum(r["jump"] for r in p.rows) == 0
    assert len(p.rows) == round(target.end[-1] * 25)


def test_leave_one_out_uses_other_sessions_and_marks_jumps(built, tmp_path):
    target = session_target(built, "b")
    for method in ("viterbi", "greedy", "random"):
        p = plan(built, target, method, exclude_sessions=["b"])
        assert {r["session"] for r in p.rows} == {"a"}
        assert all(r["jump"] in (0, 1) for r in p.rows)
        jumps = [n for n in range(1, len(p.rows))
                 if p.rows[n]["source_frame"] != p.rows[n - 1]["source_frame"] + 1]
        assert [n for n in range(len(p.rows)) if p.rows[n]["jump"]] == jumps
    out = write_manifest(p.rows, tmp_path / "manifest.csv")
    with open(out, newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert tuple(rows[0]) == MANIFEST_COLUMNS and len(rows) == len(p.rows)


def test_unbuilt_corpus_and_bad_requests(tmp_path, lowrank_corpus, built):
    target = session_target(built, "a")
    with pytest.raises(CorpusError, match="no unit graph"):
        plan(lowrank_corpus[0], target)
    with pytest.raises(ValueError, match="method"):
        plan(built, target, "best")
    empty = PhoneIntervals(np.array([]), np.array([]), (), (), "x")
    with pytest.raises(ValueError, match="empty target"):
        plan(built, empty)
    with pytest.raises(CorpusError, match="no units left"):
        plan(built, target, exclude_sessions=["a", "b"])
