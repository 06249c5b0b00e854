"""Operational faults as a user meets them, each a real one in a private mount namespace
(``unshare -m``): a full disk, a read-only file system, a second path to the corpus.
No vss command prints a Python traceback for them; each names the file, what happened
and what to do, and nothing committed is lost.  Also: bad option values are refused
before any work."""

from __future__ import annotations

import shlex
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import can_unshare_mounts, make_session
from typer.testing import CliRunner

from vss_core.build import build
from vss_core.cli import app
from vss_core.corpus import versions as vs
from vss_core.corpus.ingest import ingest
from vss_core.params import BuildParams, IngestParams, PCAParams, TransitionParams, WaveletParams

runner = CliRunner()
VSS = str(Path(sys.executable).parent / "vss")
PY = sys.executable
BUILD = BuildParams(wavelet=WaveletParams(texture_levels=None), pca=PCAParams(n_components=3),
                    transitions=TransitionParams(block=16))
needs_ns = pytest.mark.skipif(not can_unshare_mounts(),
                              reason="needs a private mount namespace (unshare -m as root)")


def in_namespace(script: str) -> subprocess.CompletedProcess:
    """Run a shell script in a private mount namespace (its mounts vanish with it)."""
    return subprocess.run(["unshare", "-m", "--propagation", "private", "sh", "-c", script],
                          capture_output=True, text=True, timeout=300)


@pytest.fixture
def built(tmp_path):
    root = tmp_path / "caps"
    root.mkdir()
    make_session(root, "a", n_frames=10, seed=1)
    make_session(root, "b", n_frames=9, seed=2)
    corpus = tmp_path / "corpus.zarr"
    ingest(root, corpus, IngestParams(frames_per_chunk=4))
    build(corpus, BUILD, num_workers=2)
    return root, corpus


@needs_ns
def test_a_full_disk_during_a_multi_session_ingest(tmp_path):
    """The second session does not fit: the summary says the first landed, the error
    names the file and says what to do, no traceback, and the corpus holds the first."""
    caps = tmp_path / "caps"
    caps.mkdir()
    make_session(caps, "s1", n_frames=4, seed=1, texture_shape=(64, 64))
    make_session(caps, "s2", n_frames=300, seed=2, texture_shape=(64, 64))
    disk = tmp_path / "disk"
    disk.mkdir()
    check = (f"from vss_core.corpus.store import open_corpus; "
             f"print('SESSIONS', list(open_corpus('{disk}/c.zarr').attrs['n_frames'] "
             f"for _ in [0]), flush=True)")
    res = in_namespace(
        f"mount -t tmpfs -o size=2M none {disk} && "
        f"{VSS} ingest {caps} --corpus {disk}/c.zarr; echo RC=$?; "
        f"{PY} -c {shlex.quote(check)}")
    out = res.stdout + res.stderr
    assert "RC=1" in out, out
    assert "Traceback" not in out.split("SESSIONS")[0], out
    assert "ingested 1 session(s), 4 frames" in out, out
    assert f"error: {disk}/c.zarr" in out and "No space left on device" in out, out
    assert "free space on that file system and run the command again" in out
    assert "SESSIONS [4]" in out, out  # s1 committed, s2 rolled back
    # the first session of a new corpus fails late (while committing): nothing is left
    first = tmp_path / "caps-first"
    first.mkdir()
    make_session(first, "s1", n_frames=200, seed=3, depth_shape=(16, 16),
                 texture_shape=(32, 32))
    res = in_namespace(
        f"mount -t tmpfs -o size=1500k none {disk} && "
        f"{VSS} ingest {first} --corpus {disk}/c.zarr; echo RC=$?; ls -A {disk}/c.zarr")
    out = res.stdout + res.stderr
    assert "RC=1" in out and "No space left on device" in out and "Traceback" not in out, out
    assert "no corpus written" in out, out
    assert res.stdout.strip().splitlines()[-1] == ".vss-lock", out  # rolled back whole


@needs_ns
def test_a_read_only_file_system(built, tmp_path):
    """An up-to-date corpus on a read-only mount: info and synthesis work (leases need no
    write), build and ingest say the file system is read-only."""
    root, corpus = built
    out_dir = tmp_path / "synth"
    res = in_namespace(
        f"mount --bind {corpus} {corpus} && mount -o remount,ro,bind {corpus} && "
        f"{VSS} info --corpus {corpus}; echo RC_INFO=$?; "
        f"{VSS} build --corpus {corpus} --components 3; echo RC_BUILD=$?; "
        f"{VSS} ingest {root} --corpus {corpus}; echo RC_INGEST=$?; "
        f"{VSS} synthesize --corpus {corpus} --phones {root}/a/phones.TextGrid "
        f"--out {out_dir} --no-preview; echo RC_SYNTH=$?")
    out = res.stdout + res.stderr
    assert "Traceback" not in out, out
    assert "RC_INFO=0" in out and "RC_SYNTH=0" in out, out
    assert "RC_BUILD=1" in out and "RC_INGEST=0" in out, out  # nothing new: ingest writes nothing
    assert "Read-only file system" in out and "mounted read-only" in out, out
    assert str(corpus) in out


@needs_ns
def test_out_through_a_second_path_to_the_corpus_is_refused(built, tmp_path):
    """A bind mount of the corpus elsewhere: --out into it, or --out <alias>/versions
    --overwrite, is refused and the corpus keeps every version and the pointer."""
    root, corpus = built
    alias = tmp_path / "alias"
    alias.mkdir()
    versions = vs.list_versions(corpus)
    res = in_namespace(
        f"mount --bind {corpus} {alias} && "
        f"{VSS} synthesize --corpus {corpus} --phones {root}/a/phones.TextGrid "
        f"--out {alias}/versions --overwrite --no-preview; echo RC1=$?; "
        f"{VSS} synthesize --corpus {corpus} --phones {root}/a/phones.TextGrid "
        f"--out {alias}/new --no-preview; echo RC2=$?")
    out = res.stdout + res.stderr
    assert "RC1=1" in out and "RC2=1" in out, out
    assert out.count("is inside the corpus") == 2, out
    assert vs.list_versions(corpus) == versions and vs.current_version(corpus) == versions[-1]
    assert not (corpus / "new").exists()


def test_out_that_holds_a_corpus_or_its_report_is_never_overwritten(built, tmp_path):
    root, corpus = built
    report = corpus.parent / (corpus.name + ".report")
    assert (report / "build_report.md").is_file()
    other = tmp_path / "old-outputs"
    (other / "kept.zarr").mkdir(parents=True)
    (other / "kept.zarr" / "zarr.json").write_text((corpus / "zarr.json").read_text())
    for out, why in ((report, "corpus report folder"), (other, "holds the corpus")):
        res = runner.invoke(app, ["synthesize", "--corpus", str(corpus), "--phones",
                                  str(root / "a" / "phones.TextGrid"), "--out", str(out),
                                  "--overwrite", "--no-preview"])
        assert res.exit_code == 1 and why in res.output, res.output
    assert (report / "build_report.md").is_file()


def test_bad_option_values_are_refused_before_any_work(built, tmp_path):
    root, corpus = built
    for args, want in (
            (["evaluate", "--corpus", str(corpus), "--k", "0"], "k is 0; expected"),
            (["build", "--corpus", str(corpus), "--depth-weight", "nan"],
             "depth_weight is nan; expected a finite number"),
            (["build", "--corpus", str(corpus), "--texture-weight", "inf"],
             "texture_weight is inf"),
            (["build", "--corpus", str(corpus), "--workers", "-2"], "--workers is -2"),
            (["ingest", str(root), "--corpus", str(corpus), "--workers", "0"],
             "--workers is 0")):
        res = runner.invoke(app, args)
        assert res.exit_code in (1, 2) and want in res.output, (args, res.output)
        assert isinstance(res.exception, SystemExit), (args, res.exception)
