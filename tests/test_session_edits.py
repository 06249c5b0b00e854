"""Sessions already in a corpus: new labels replace the old ones (frames kept), `vss
remove` takes sessions out (frames compacted, versions built on moved frames retired),
and `vss ingest --replace` re-ingests a session whose frames changed."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap

import numpy as np
import pytest
from conftest import make_session, tree_digest
from typer.testing import CliRunner

from vss_core.build import build
from vss_core.capture.labels import write_htk_lab, write_textgrid
from vss_core.cli import app
from vss_core.corpus import versions as vs
from vss_core.corpus.edit import remove_sessions
from vss_core.corpus.ingest import ingest
from vss_core.corpus.store import open_corpus, read_corpus_attrs
from vss_core.corpus.verify import verify
from vss_core.errors import CorpusError, CorpusLockedError
from vss_core.params import BuildParams, IngestParams, PCAParams, TransitionParams, WaveletParams

runner = CliRunner()
PARAMS = IngestParams(frames_per_chunk=4)
BUILD = BuildParams(wavelet=WaveletParams(texture_levels=None), pca=PCAParams(n_components=3),
                    transitions=TransitionParams(block=16))


@pytest.fixture
def three(tmp_path):
    """Sessions a (10 frames), b (7), c (9) ingested into a corpus with 4-frame chunks."""
    root = tmp_path / "caps"
    root.mkdir()
    frames = {}
    for name, n, seed in (("a", 10, 1), ("b", 7, 2), ("c", 9, 3)):
        _, d, t = make_session(root, name, n_frames=n, seed=seed)
        frames[name] = (d, t)
    corpus = tmp_path / "corpus"
    ingest(root, corpus, PARAMS)
    return root, corpus, frames


def _frames(corpus):
    ds = open_corpus(corpus)
    return ds.depth.values, ds.texture.values


def test_new_labels_replace_the_old_ones_and_frames_stay(three):
    root, corpus, frames = three
    chunks_before = {k: v for k, v in tree_digest(corpus).items()
                     if k.startswith(("depth/", "texture/"))}
    old = read_corpus_attrs(corpus)["sessions"][1]
    # a corrected label file (as after forced alignment): other phones, other count
    (root / "b" / "phones.TextGrid").unlink()
    write_htk_lab(root / "b" / "phones.lab",
                  [(0.0, 0.1, "sil"), (0.1, 0.2, "p"), (0.2, 0.28, "æ")], "arpabet")
    rep = ingest(root, corpus, PARAMS)
    assert rep.relabelled == ["b"] and rep.added == [] and rep.changed == []
    ds = open_corpus(corpus)
    assert list(ds.interval_phone.values[ds.interval_session.values == "b"]) == \
        ["sil", "p", "æ"]
    # per-frame phones of b follow the new labels (frame n at n/25 s)
    b = ds.session.values == "b"
    assert list(ds.phone.values[b]) == ["sil", "sil", "sil", "p", "p", "æ", "æ"]
    # a and c keep theirs; the interval table stays grouped by session
    assert list(ds.interval_session.values) == sorted(ds.interval_session.values,
                                                      key="abc".index)
    assert ds.sizes["interval"] == 10 + 3 + 10
    new = read_corpus_attrs(corpus)["sessions"][1]
    assert new["frames_fingerprint"] == old["frames_fingerprint"]
    assert new["labels_fingerprint"] != old["labels_fingerprint"]
    assert new["labels"] == "phones.lab" and new["n_intervals"] == 3
    assert read_corpus_attrs(corpus)["sessions"][2]["interval_start"] == 13
    # frames untouched, byte for byte
    after = {k: v for k, v in tree_digest(corpus).items() if k.startswith(("depth/", "texture/"))}
    assert after == chunks_before
    assert verify(corpus).ok
    rep = ingest(root, corpus, PARAMS)  # idempotent
    assert rep.skipped == ["a", "b", "c"] and rep.relabelled == []


def test_bad_new_labels_are_rejected_and_the_corpus_kept(three):
    root, corpus, _ = three
    before = tree_digest(corpus)
    write_textgrid(root / "b" / "phones.TextGrid", [(0.0, 5.0, "sil")], duration=5.0)
    rep = ingest(root, corpus, PARAMS, raise_on_failure=False)
    assert "b" in rep.failed and "ends at 5.0000 s" in str(rep.failed["b"])
    assert tree_digest(corpus) == before


def test_remove_compacts_the_frames_and_retires_versions_on_moved_frames(three, tmp_path):
    root, corpus, frames = three
    build(corpus, BUILD, num_workers=2)
    v1 = vs.current_version(corpus)
    res = runner.invoke(app, ["remove", "b", "--corpus", str(corpus)])
    assert res.exit_code == 0, res.output
    assert "removed 1 session(s), 7 frames; 19 frames left; versions retired: v0001" in \
        res.output
    d, t = _frames(corpus)
    np.testing.assert_array_equal(d, np.concatenate([frames["a"][0], frames["c"][0]]))
    np.testing.assert_array_equal(t, np.concatenate([frames["a"][1], frames["c"][1]]))
    attrs = read_corpus_attrs(corpus)
    assert [(s["name"], s["frame_start"]) for s in attrs["sessions"]] == [("a", 0), ("c", 10)]
    ds = open_corpus(corpus)
    assert set(ds.interval_session.values) == {"a", "c"}
    assert list(ds.source_frame.values[10:]) == list(range(9))
    assert vs.list_versions(corpus) == [] and vs.current_version(corpus) is None
    assert verify(corpus).ok
    res = runner.invoke(app, ["synthesize", "--corpus", str(corpus), "--text", "hello",
                              "--out", str(tmp_path / "o")])
    assert res.exit_code == 1 and "run 'vss build'" in res.output
    rep = build(corpus, BUILD, num_workers=2)
    assert rep.version == "v0002" != v1
    assert [s["name"] for s in vs.version_attrs(corpus)["sessions"]] == ["a", "c"]
    # removing the last session moves nothing: the version keeps serving
    rep = remove_sessions(corpus, ["c"])
    assert rep["versions_retired"] == ["v0002"]  # it was built on c's frames
    build(corpus, BUILD, num_workers=2)
    ingest(root, corpus, PARAMS)  # b and c come back, appended
    assert [s["name"] for s in read_corpus_attrs(corpus)["sessions"]] == ["a", "b", "c"]
    with pytest.raises(CorpusError, match=r"\['zz'\] are not in the corpus"):
        remove_sessions(corpus, ["zz"])


def test_remove_refuses_while_a_version_it_would_retire_is_read(three):
    root, corpus, _ = three
    build(corpus, BUILD, num_workers=2)
    before = tree_digest(corpus)
    with vs.lease_version(corpus):
        with pytest.raises(CorpusLockedError, match="is being read"):
            remove_sessions(corpus, ["a"])
    assert tree_digest(corpus) == before


_KILL_REMOVE = textwrap.dedent("""
    import os, signal, sys
    import vss_core.corpus.edit as edit
    real = edit._write_table
    def table(tx, cols, length):
        if "session" in cols:  # the frames have moved, the coordinates are next
            os.kill(os.getpid(), signal.SIGKILL)
        real(tx, cols, length)
    edit._write_table = table
    edit.remove_sessions(sys.argv[1], ["a"])
""")


def test_a_killed_removal_is_rolled_back_byte_for_byte(three, tmp_path):
    root, corpus, frames = three
    before = tree_digest(corpus)
    script = tmp_path / "kill.py"
    script.write_text(_KILL_REMOVE)
    res = subprocess.run([sys.executable, str(script), str(corpus)], capture_output=True)
    assert res.returncode == -signal.SIGKILL
    assert (corpus / ".vss-journal").exists()
    d, _ = _frames(corpus)  # readers still see the committed corpus (from the journal)
    np.testing.assert_array_equal(d, np.concatenate([frames[k][0] for k in "abc"]))
    ingest(root, corpus, PARAMS)  # the next writer rolls it back
    assert tree_digest(corpus) == before


def test_replace_reingests_a_session_whose_frames_changed(three):
    root, corpus, frames = three
    # b's capture re-exported: 8 frames now, other pixels
    import shutil
    shutil.rmtree(root / "b")
    _, d_b, t_b = make_session(root, "b", n_frames=8, seed=11)
    rep = ingest(root, corpus, PARAMS)
    assert rep.changed == ["b"] and rep.added == []  # left as ingested, with a warning
    res = runner.invoke(app, ["ingest", str(root), "--corpus", str(corpus)])
    assert res.exit_code == 0 and "--replace b" in res.output
    res = runner.invoke(app, ["ingest", str(root), "--corpus", str(corpus), "--replace", "b"])
    assert res.exit_code == 0 and "1 replaced" in res.output, res.output
    d, t = _frames(corpus)
    np.testing.assert_array_equal(d, np.concatenate([frames["a"][0], frames["c"][0], d_b]))
    np.testing.assert_array_equal(t, np.concatenate([frames["a"][1], frames["c"][1], t_b]))
    assert [s["name"] for s in read_corpus_attrs(corpus)["sessions"]] == ["a", "c", "b"]
    assert verify(corpus).ok
    res = runner.invoke(app, ["ingest", str(root), "--corpus", str(corpus), "--replace", "zz"])
    assert res.exit_code == 1 and "--replace zz: no session folder 'zz'" in res.output


def test_workers_are_absolute_paths_on_every_entry(three, tmp_path, monkeypatch):
    """Relative corpus paths are made absolute before any task runs."""
    root, corpus, _ = three
    monkeypatch.chdir(tmp_path)
    rep = ingest(os.path.relpath(root), os.path.relpath(corpus), PARAMS)
    assert rep.skipped == ["a", "b", "c"]


def test_sessions_already_ingested_are_recognised_without_reading_an_exr_header(
        three, monkeypatch):
    """The scheduled inbox check re-runs ingest every 10 minutes: sessions already in the
    corpus are compared by file names, sizes and label bytes only."""
    import vss_core.capture.session as session_mod

    root, corpus, _ = three
    calls = []
    real = session_mod.exr_size
    monkeypatch.setattr(session_mod, "exr_size",
                        lambda *a, **k: calls.append(a) or real(*a, **k))
    rep = ingest(root, corpus, PARAMS)
    assert rep.skipped == ["a", "b", "c"] and calls == []
    make_session(root, "d", n_frames=5, seed=9)
    rep = ingest(root, corpus, PARAMS)
    assert rep.added == ["d"] and len(calls) == 10  # only the new session's 5 + 5 files


def test_evaluate_out_inside_the_corpus_is_refused(three):
    root, corpus, _ = three
    res = runner.invoke(app, ["evaluate", "--corpus", str(corpus), "--out",
                              str(corpus / "versions")])
    assert res.exit_code == 1 and "is inside the corpus" in res.output
