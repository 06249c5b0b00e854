"""The vss command line: help, ingest exit codes, info, and a killed ingest."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from conftest import glibc, make_session, malloc_env, tree_digest
from typer.testing import CliRunner

from vss_core.cli import app
from vss_core.corpus.store import open_corpus

runner = CliRunner()


def test_help_lists_every_command():
    out = runner.invoke(app, ["--help"]).output
    for cmd in ("synth-captures", "ingest", "build", "info", "demo"):
        assert cmd in out
    for cmd in ("synth-captures", "ingest", "build", "info", "demo"):
        res = runner.invoke(app, [cmd, "--help"])
        assert res.exit_code == 0 and "Usage" in res.output


def test_ingest_exit_codes_and_info(tmp_path):
    root = tmp_path / "caps"
    root.mkdir()
    make_session(root, "good", n_frames=6)
    folder, _, _ = make_session(root, "worse", n_frames=6, seed=2)
    (folder / "session.json").write_text("{")
    corpus = tmp_path / "c"
    res = runner.invoke(app, ["ingest", str(root), "--corpus", str(corpus)])
    assert res.exit_code == 1
    assert "ingested 1 session(s), 6 frames" in res.output
    assert "worse" in res.output and "malformed session.json" in res.output
    (folder / "session.json").write_text('{"fps": 25}')
    res = runner.invoke(app, ["ingest", str(root), "--corpus", str(corpus)])
    assert res.exit_code == 0, res.output
    assert "1 already in the corpus" in res.output
    res = runner.invoke(app, ["info", "--corpus", str(corpus), "--preview",
                              str(tmp_path / "sheet.png")])
    assert res.exit_code == 0, res.output
    assert "sessions   2" in res.output and "frames     12" in res.output
    assert (tmp_path / "sheet.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_info_on_missing_corpus(tmp_path):
    res = runner.invoke(app, ["info", "--corpus", str(tmp_path / "none")])
    assert res.exit_code == 1 and "does not exist" in res.output


def _wait_for(path: Path, timeout: float):
    t0 = time.monotonic()
    while not path.exists():
        if time.monotonic() - t0 > timeout:
            raise TimeoutError(f"{path} did not appear in {timeout} s")
        time.sleep(0.005)


def test_killed_ingest_rolls_back_and_resumes(tmp_path):
    """SIGKILL an ingest mid-session: the corpus reads as before; the next ingest
    rolls the half-written session back and lands it whole."""
    root = tmp_path / "caps"
    root.mkdir()
    _, d1, _ = make_session(root, "a", n_frames=13, seed=1)
    corpus = tmp_path / "c"
    subprocess.run([sys.executable, "-m", "vss_core.cli", "ingest", str(root), "--corpus",
                    str(corpus)], check=True, capture_output=True)
    before = tree_digest(corpus)
    _, d2, _ = make_session(root, "b", n_frames=400, seed=2, depth_shape=(12, 10),
                            texture_shape=(16, 14))
    # slow the frame reads down so the kill lands mid-write
    slow = tmp_path / "slow.py"
    slow.write_text(
        "import sys, time\n"
        "import vss_core.capture.session as s\n"
        "orig = s.CaptureSession.read_frames\n"
        "def read(self, lo, hi, dt='float16'):\n"
        "    time.sleep(0.02)\n"
        "    return orig(self, lo, hi, dt)\n"
        "s.CaptureSession.read_frames = read\n"
        "from vss_core.cli import app\n"
        "sys.argv = ['vss', 'ingest', sys.argv[1], '--corpus', sys.argv[2]]\n"
        "app()\n")
    proc = subprocess.Popen([sys.executable, str(slow), str(root), str(corpus)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        _wait_for(corpus / ".vss-journal" / "journal.json", 30)
        # let some chunks of session b land
        t0 = time.monotonic()
        while not (corpus / "depth" / "c" / "5").exists() and time.monotonic() - t0 < 30:
            time.sleep(0.005)
        assert (corpus / "depth" / "c" / "5").exists(), "no chunk of session b was written"
        assert proc.poll() is None, "ingest finished before it could be killed"
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait()
    assert (corpus / ".vss-journal").exists()
    ds = open_corpus(corpus)  # readers still see exactly the committed corpus
    assert ds.sizes["frame"] == 13
    assert np.array_equal(ds.depth.values, d1, equal_nan=True)
    res = subprocess.run([sys.executable, "-m", "vss_core.cli", "ingest", str(root),
                          "--corpus", str(corpus)], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    ds = open_corpus(corpus)
    assert np.array_equal(ds.depth.values, np.concatenate([d1, d2]), equal_nan=True)
    assert not (corpus / ".vss-journal").exists()
    # every file of the committed corpus is still there (the checksum manifest of
    # generation 1 is superseded by generation 2's, by design)
    kept = {k for k in before if not k.startswith(".vss-manifest/")}
    assert kept <= tree_digest(corpus).keys()
    assert (corpus / ".vss-manifest" / "frames-00000002.json").is_file()


def test_run_tasks_waits_for_running_tasks_after_an_interrupt():
    """An exception in the caller's thread (here the progress callback) must not leave
    tasks running after run_tasks returns: undoing their writes would race them."""
    import threading

    from vss_core.compute import run_tasks

    finished_after = []
    returned = threading.Event()

    def work(i):
        time.sleep(0.2)
        if returned.is_set():
            finished_after.append(i)
        return i

    def boom(p):
        raise KeyboardInterrupt("stop")

    try:
        run_tasks(work, [(i,) for i in range(8)], [1] * 8, stage="t", progress=boom,
                  num_workers=2)
    except KeyboardInterrupt:
        returned.set()
    time.sleep(0.6)
    assert returned.is_set() and finished_after == []


def test_vss_ingest_threads_share_one_malloc_arena(tmp_path):
    import pytest
    if not glibc():
        pytest.skip("not glibc")
    root = tmp_path / "caps"
    root.mkdir()
    make_session(root, "s1", n_frames=40)
    # whole processes, as a user runs them; glibc's malloc_stats at exit lists the arenas
    def arenas(code, *argv):
        r = subprocess.run([sys.executable, "-c", code, *argv], capture_output=True, text=True,
                           env=malloc_env())
        assert r.returncode == 0, r.stderr[-2000:]
        return r.stderr.count("Arena ")

    stats = "import atexit, ctypes, sys; atexit.register(ctypes.CDLL(None).malloc_stats); "
    cli = stats + "from vss_core.cli import main; sys.argv = ['vss'] + sys.argv[1:]; main()"
    assert arenas(cli, "ingest", str(root), "--corpus", str(tmp_path / "c"),
                  "--workers", "2") == 1
    # the same ingest called as a library leaves glibc's arena per thread
    lib = stats + "from vss_core.corpus.ingest import ingest; ingest(sys.argv[1], sys.argv[2])"
    assert arenas(lib, str(root), str(tmp_path / "d")) > 1
