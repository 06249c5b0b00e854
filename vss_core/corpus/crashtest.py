"""A kill-point harness for the corpus's writers and their recovery.

Every durable step of a writer goes through :mod:`vss_core.corpus.durable`, which calls
a crash hook first.  The harness runs a writer in a child process whose hook sends
itself ``SIGKILL`` at its n-th step, for every n; then it runs the recovery that the
next writer runs first (:func:`vss_core.corpus.journal.recover`), killed at each of
*its* steps too, and checks after each kill and after each completed recovery:

* ``vss verify --version all`` finds nothing missing or damaged;
* a reader sees the committed frames exactly: every array equal, bit for bit, to the
  corpus before the write or (when the write had committed) to a clean run's result;
* the served version is there whenever the committed state has one ("built nothing
  yet" never shows on a corpus with a committed version);
* after the recovery the writer runs again to the end (no stuck writer).

Children are forked from a ``forkserver`` (a clean process with vss imported and no
threads), so a kill point costs a copy of the small corpus and a fork, not an
interpreter start.

Used by ``tests/test_crash_points.py`` (a sampled sweep) and ``bench/bench_crash.py``
(every single and double crash point).
"""

from __future__ import annotations

import hashlib
import multiprocessing as mp
import os
import shutil
import signal
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

__all__ = ["Operation", "SweepReport", "corpus_state", "count_steps", "run_killed", "sweep"]


@dataclass(frozen=True)
class Operation:
    """A writer to crash: ``kind`` is one of ``remove`` (args: session names),
    ``ingest`` (captures), ``replace`` (captures, session names), ``build`` (a
    ``BuildParams.to_dict()``, force), ``recover``; arguments are picklable."""

    kind: str
    args: tuple = ()


def _perform(op: Operation, corpus: str) -> None:
    from . import journal
    from .layout import corpus_lock

    if op.kind == "remove":
        from .edit import remove_sessions

        remove_sessions(corpus, list(op.args))
    elif op.kind == "ingest":
        from .ingest import ingest

        ingest(op.args[0], corpus, num_workers=1)
    elif op.kind == "replace":
        from .ingest import ingest

        ingest(op.args[0], corpus, replace=list(op.args[1:]), num_workers=1)
    elif op.kind == "build":
        from ..build import build
        from ..params import BuildParams

        build(corpus, BuildParams.from_dict(op.args[0]),
              force=bool(op.args[1]) if len(op.args) > 1 else False, num_workers=1)
    elif op.kind == "recover":
        with corpus_lock(corpus):
            journal.recover(corpus)
    else:
        raise ValueError(f"operation kind is {op.kind!r}; expected remove, ingest, replace, "
                         "build or recover")


def _child(op: Operation, corpus: str, kill_at: int, log: str | None) -> None:
    """Run ``op`` with a hook that kills this process at step ``kill_at`` (0: never) and,
    with ``log``, appends each step's label to that file."""
    from . import durable

    count = [0]
    fh = open(log, "a", buffering=1) if log else None

    def hook(label: str) -> None:
        count[0] += 1
        if fh is not None:
            fh.write(label.replace("\n", " ") + "\n")
        if count[0] == kill_at:
            os.kill(os.getpid(), signal.SIGKILL)

    durable.set_crash_hook(hook)
    try:
        _perform(op, corpus)
    finally:
        durable.set_crash_hook(None)
        if fh is not None:
            fh.close()


_CTX = None


def _context():
    global _CTX
    if _CTX is None:
        _CTX = mp.get_context("forkserver")
        _CTX.set_forkserver_preload(["vss_core.corpus.crashtest", "vss_core.corpus.ingest",
                                     "vss_core.corpus.edit", "vss_core.build"])
    return _CTX


def _run(op: Operation, corpus: Path, kill_at: int, log: Path | None = None) -> int:
    p = _context().Process(target=_child, args=(op, str(corpus), kill_at,
                                                str(log) if log else None))
    p.start()
    p.join(600)
    if p.is_alive():
        p.kill()
        p.join()
        raise RuntimeError(f"{op.kind} on {corpus} did not finish in 600 s")
    return p.exitcode


def count_steps(op: Operation, corpus: Path, log: Path) -> list[str]:
    """Run ``op`` on ``corpus`` to the end and return the labels of its steps.

    Raises
    ------
    RuntimeError
        The operation failed.
    """
    log.unlink(missing_ok=True)
    code = _run(op, corpus, 0, log)
    if code != 0:
        raise RuntimeError(f"{op.kind} on {corpus} exited {code} without a kill")
    return log.read_text().splitlines() if log.exists() else []


def run_killed(op: Operation, corpus: Path, n: int) -> bool:
    """Run ``op`` on ``corpus`` killed at its ``n``-th step; whether it was killed
    (False: it finished first).

    Raises
    ------
    RuntimeError
        The operation failed without being killed.
    """
    code = _run(op, corpus, n)
    if code == -signal.SIGKILL:
        return True
    if code != 0:
        raise RuntimeError(f"{op.kind} on {corpus} killed at step {n} exited {code}")
    return False


def corpus_state(corpus) -> dict:
    """What a reader sees: a digest of every committed array (read as the readers read
    it, through the checksum manifest and the journal), the session names and the
    served version.

    Returns
    -------
    dict
        ``{"frames": sha256 hex, "sessions": [...], "version": id or None}``.
    """
    from .store import FRAME_COORDS, open_verified, read_corpus_attrs
    from .versions import current_version

    attrs = read_corpus_attrs(corpus)
    g = open_verified(corpus)
    h = hashlib.sha256()
    for name in ("depth", "texture", *FRAME_COORDS, "interval_session", "interval_start",
                 "interval_end", "interval_phone", "interval_label"):
        n = attrs["n_intervals"] if name.startswith("interval_") else attrs["n_frames"]
        v = g[name][:n]
        h.update(name.encode())
        h.update("\x00".join(map(str, v.ravel())).encode() if v.dtype.kind in "OTUS"
                 else np.ascontiguousarray(v).tobytes())
    return {"frames": h.hexdigest(), "sessions": [s["name"] for s in attrs["sessions"]],
            "version": current_version(corpus)}


def _tree_key(path: Path) -> str:
    """A fingerprint of every file (path and bytes) below ``path``: crash states that
    are equal on disk need their recovery swept once."""
    h = hashlib.sha256()
    for p in sorted(path.rglob("*")):
        h.update(str(p.relative_to(path)).encode())
        if p.is_file() and p.name != ".vss-lock":
            h.update(p.read_bytes())
    return h.hexdigest()


def _copy(src: Path, dst: Path) -> Path:
    """A fresh copy of the corpus ``src`` at ``dst`` (whatever was there removed)."""
    shutil.rmtree(dst, ignore_errors=True)
    shutil.copytree(src, dst)
    return dst


@dataclass
class SweepReport:
    """What :func:`sweep` covered and found.

    Attributes
    ----------
    writer_steps : int
        Steps of a clean run of the writer.
    single : int
        Crash points of the writer swept (each followed by a recovery).
    double : int
        Crash points of a recovery swept (each after a writer's crash).
    states : int
        Distinct on-disk crash states of the writer.
    failures : list of str
        Each violated check, naming the crash points.
    """

    op: str
    writer_steps: int = 0
    single: int = 0
    double: int = 0
    states: int = 0
    failures: list = field(default_factory=list)


def _check(where: str, corpus: Path, ok_states: list[dict], report: SweepReport,
           recovered: bool) -> dict | None:
    from ..errors import VSSError
    from .verify import verify

    try:
        rep = verify(corpus, "all")
        if not rep.ok:
            report.failures.append(f"{where}: verify: {rep.problems[:3]}")
        st = corpus_state(corpus)
    except (VSSError, OSError) as err:
        report.failures.append(f"{where}: {type(err).__name__}: {err}")
        return None
    if not any(st["frames"] == s["frames"] and st["sessions"] == s["sessions"]
               for s in ok_states):
        report.failures.append(f"{where}: committed frames differ from before and after "
                               f"(sessions {st['sessions']})")
    if st["version"] is None and any(s["version"] is not None and s["frames"] == st["frames"]
                                     for s in ok_states):
        report.failures.append(f"{where}: no served version, but the committed state has one")
    if recovered and (corpus / ".vss-journal").exists():
        report.failures.append(f"{where}: the journal is still there after recovery")
    return st


def sweep(op: Operation, base: Path, work: Path, *, every: int = 1, double_every: int = 1,
          rerun: bool = True, progress: Callable[[str], None] | None = None) -> SweepReport:
    """Crash ``op`` at every ``every``-th step on copies of ``base``, recover, and crash
    each distinct recovery at every ``double_every``-th step; check after each.

    Parameters
    ----------
    op : Operation
    base : Path
        A corpus (left untouched; each run works on a copy under ``work``).
    work : Path
        Scratch folder (emptied).
    every, double_every : int
        Sweep every n-th crash point (1: all of them).
    rerun : bool
        After each distinct crash state, run the writer again to its end (no stuck
        writer; it recovers first, as every writer does).

    Returns
    -------
    SweepReport
    """
    say = progress or (lambda s: None)
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir(parents=True)
    report = SweepReport(op.kind)
    before = corpus_state(base)
    clean = work / "clean"
    shutil.copytree(base, clean)
    steps = count_steps(op, clean, work / "steps.log")
    after = corpus_state(clean)
    report.writer_steps = len(steps)
    ok_states = [before, after]
    recover = Operation("recover")
    seen: set[str] = set()
    for n in range(1, len(steps) + 1, every):
        run = _copy(base, work / "run")
        if not run_killed(op, run, n):
            continue
        report.single += 1
        where = f"{op.kind} killed at step {n} ({steps[n - 1]})"
        seen_by_reader = _check(where + ", before recovery (a reader)", run, ok_states,
                                report, False)
        key = _tree_key(run)
        fresh = key not in seen
        seen.add(key)
        if fresh:  # the recovery of this state, killed at each of its steps
            probe = _copy(run, work / "probe")
            try:
                rsteps = count_steps(recover, probe, work / "rsteps.log")
            except RuntimeError as err:
                report.failures.append(f"{where}: the recovery failed (a stuck writer): {err}")
                continue
            _check(where + ", recovered", probe, ok_states, report, True)
            for m in range(1, len(rsteps) + 1, double_every):
                twice = _copy(run, work / "twice")
                if not run_killed(recover, twice, m):
                    continue
                report.double += 1
                w2 = f"{where}, recovery killed at step {m} ({rsteps[m - 1]})"
                _check(w2 + " (a reader)", twice, ok_states, report, False)
                try:
                    run_killed(recover, twice, 0)
                except RuntimeError as err:
                    report.failures.append(f"{w2}: the second recovery failed (a stuck "
                                           f"writer): {err}")
                    continue
                _check(w2 + ", recovered again", twice, ok_states, report, True)
        if rerun and fresh and seen_by_reader is not None:
            # the next writer recovers first, then writes: a write that had not committed
            # runs again to the clean result; one that had is done (run a recovery)
            done = seen_by_reader["frames"] == after["frames"] and after != before
            try:
                run_killed(recover if done else op, run, 0)
                again = corpus_state(run)
                if again["frames"] != after["frames"] or again["sessions"] != after["sessions"]:
                    report.failures.append(f"{where}: the writer run again ended with other "
                                           "frames than a clean run")
            except (RuntimeError, OSError, ValueError) as err:
                report.failures.append(f"{where}: the writer run again failed: {err}")
        say(f"{op.kind}: step {n}/{len(steps)} ({steps[n - 1]}), {report.double} double "
            f"crash points so far, {len(report.failures)} failures")
    report.states = len(seen)
    return report
