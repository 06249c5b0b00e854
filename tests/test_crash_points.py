"""Crash consistency of the corpus's writers (issue 27): each writer killed (SIGKILL) at
sampled durable steps, its recovery killed at sampled steps of its own, and after every
kill and every recovery: ``verify`` passes, readers see exactly the committed frames,
the served version is never lost, and the writer runs again to the clean result.  The
exhaustive sweep (every single and double crash point) is ``bench/bench_crash.py``."""

from __future__ import annotations

import shutil

import pytest
from conftest import make_session

from vss_core.build import build
from vss_core.corpus import durable
from vss_core.corpus.crashtest import Operation, count_steps, sweep
from vss_core.corpus.ingest import ingest
from vss_core.params import BuildParams, IngestParams, PCAParams, TransitionParams, WaveletParams

BUILD = BuildParams(wavelet=WaveletParams(texture_levels=None), pca=PCAParams(n_components=3),
                    transitions=TransitionParams(block=16))


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    """Three sessions (10, 9, 8 frames; 4 frames a chunk), built once (v0001); a capture
    folder with a fourth session, and one where session 'b' changed."""
    root = tmp_path_factory.mktemp("crash")
    caps = root / "caps"
    caps.mkdir()
    for name, n, seed in (("a", 10, 1), ("b", 9, 2), ("c", 8, 3)):
        make_session(caps, name, n_frames=n, seed=seed)
    corpus = root / "base.zarr"
    ingest(caps, corpus, IngestParams(frames_per_chunk=4), num_workers=1)
    build(corpus, BUILD, num_workers=1)
    more = root / "more"
    shutil.copytree(caps, more)
    make_session(more, "d", n_frames=6, seed=4)
    changed = root / "changed"
    changed.mkdir()
    for name in "ac":
        shutil.copytree(caps / name, changed / name)
    make_session(changed, "b", n_frames=7, seed=22)
    return root, corpus, more, changed


@pytest.mark.parametrize("kind,every,double_every", [
    ("remove", 6, 6), ("replace", 8, 7), ("ingest", 6, 4)])
def test_every_sampled_single_and_double_crash_point_loses_nothing(base, kind, every,
                                                                   double_every):
    root, corpus, more, changed = base
    op = {"remove": Operation("remove", ("a",)),
          "replace": Operation("replace", (str(changed), "b")),
          "ingest": Operation("ingest", (str(more),))}[kind]
    rep = sweep(op, corpus, root / f"sweep-{kind}", every=every, double_every=double_every)
    assert rep.failures == []
    assert rep.writer_steps >= 30 and rep.single >= rep.writer_steps // every - 1
    assert rep.double >= 5  # recoveries that had work to do were crashed too


def test_a_forced_build_killed_at_sampled_points_keeps_the_served_version(base):
    root, corpus, _, _ = base
    rep = sweep(Operation("build", (BUILD.to_dict(), True)), corpus, root / "sweep-build",
                every=5, double_every=4)
    assert rep.failures == []
    assert rep.single >= 4


def test_the_steps_are_named_and_a_rollback_restores_before_it_deletes(base, tmp_path):
    """The journal's order, read off the steps of an append killed just before its commit
    point (every chunk written, the manifest of the next generation too): the recovery
    restores every saved file before it removes anything the append added, and the
    journal goes after both."""
    from vss_core.corpus.crashtest import run_killed

    _, corpus, more, _ = base
    op = Operation("ingest", (str(more),))
    work = tmp_path / "c"
    shutil.copytree(corpus, work)
    steps = count_steps(op, work, tmp_path / "steps.log")
    assert steps[0].startswith("begin journal")
    labels = [" ".join(s.split()[:2]) for s in steps]
    assert labels.index("intent journal.json") < labels.index("commit manifest") \
        < labels.index("commit root")
    run = tmp_path / "run"
    shutil.copytree(corpus, run)
    assert run_killed(op, run, labels.index("commit root") + 1)  # 1-based: that step
    rsteps = [s.split()[0] for s in count_steps(Operation("recover"), run, tmp_path / "r.log")]
    restores = [i for i, s in enumerate(rsteps) if s == "restore"]
    deletes = [i for i, s in enumerate(rsteps) if s in ("undo", "prune")]
    finish = rsteps.index("finish")
    assert restores and deletes, rsteps
    assert max(restores) < min(deletes) and max(deletes) < finish, rsteps


def test_no_hook_no_cost():
    assert durable.set_crash_hook(None) is None  # nothing installed outside crash tests
