"""Corpus transactions: the write lock, a write-ahead journal, and a recovery that can
itself be killed anywhere.

Every write of a corpus's frames, coordinates or labels (ingest, ``--replace``,
``vss remove``, new labels) is one :class:`CorpusTransaction`.  Before it changes
anything, it keeps (hard-links, :mod:`vss_core.corpus.durable`) every committed file it
may replace in ``<corpus>/.vss-journal/files/`` and then writes
``.vss-journal/journal.json`` (the intent: which arrays, from which chunk on, which
files were saved).  The commit point is one atomic replace of the root ``zarr.json``
(:func:`~vss_core.corpus.store.write_root`), which bumps ``generation``.

Recovery (:meth:`CorpusTransaction.recover`, run by every writer before it writes)
decides from the committed root alone: a generation above the journal's means the
transaction committed (roll forward: tidy after it); otherwise it is rolled back.
Every step of both directions can be repeated, and the journal is removed last, so a
recovery killed at any instruction is finished by the next one:

* roll back: every saved file is put back by a *new* link, so the journal keeps its
  copy (restore before delete); then the files the transaction added are removed; then
  the journal goes.
* roll forward: retired versions are deleted, the pointer repointed, the journal goes.

A removal that moves frames retires the versions built on them *inside* the commit:
their ids go into the root attribute ``retired_versions`` in the same atomic replace
(readers stop listing them at that instant, see
:func:`~vss_core.corpus.layout.version_ids`); their folders are deleted afterwards.
Until the commit the served version stays where it is, so a killed removal never hides
it.
"""

from __future__ import annotations

import fcntl
import json
import os
from pathlib import Path

import zarr

from ..errors import CorpusError, CorpusLockedError, CorpusMismatchError
from . import durable
from .integrity import prune_manifests, write_frames_manifest
from .layout import (
    JOURNAL,
    JOURNAL_FILES,
    LOCK,
    VERSIONS,
    chunk_entries,
    corpus_lock,
    metadata_files,
    no_consolidated_warning,
    root_attrs,
    version_ids,
)
from .store import CORPUS_FORMAT, create_arrays, is_corpus, pixel_mm, read_corpus_attrs, write_root

__all__ = ["CorpusTransaction", "recover"]

_FRAME_ARRAYS = ("depth", "texture")
_DONE = JOURNAL + ".done"


def recover(path) -> None:
    """Finish or undo a write that a killed process left, then tidy what a killed build
    left (call under the corpus lock).

    Every writer (ingest, build, remove) calls this first, so no write ever starts on
    top of another's half-done transaction.  Safe to call any number of times, and to
    kill anywhere: the next call finishes the job.
    """
    from . import versions

    CorpusTransaction(path).recover()
    if is_corpus(path):
        versions.recover(Path(path))


def _save(src: Path, dst: Path) -> None:
    """Keep ``src``'s current content at ``dst``: a hard link (zarr replaces files by
    rename, never in place, so the link keeps the old bytes), a copy where links fail."""
    durable.step(f"save {src.name}")
    dst.parent.mkdir(parents=True, exist_ok=True)
    try:
        os.link(src, dst)
    except OSError:
        import shutil

        shutil.copy2(src, dst)


def _version_frames(path: Path) -> int | None:
    try:
        return int(json.loads((path / "zarr.json").read_bytes())["attributes"]["n_frames"])
    except (OSError, KeyError, TypeError, ValueError):
        return None


class CorpusTransaction:
    """Exclusive, journalled write access to a corpus.

    Use as a context manager.  On normal exit the new state is committed; on an
    exception every file the transaction touched is restored and every file it
    created is removed, so the corpus is byte-for-byte as before (a corpus that
    the transaction created is removed entirely).

    The journal keeps (hard-links) every file the write may replace: all metadata,
    every chunk of the small arrays (frame coordinates and the interval table, so a
    transaction may rewrite them anywhere) and the chunks of ``depth``/``texture``
    from frame ``rewrite_from`` on (by default only the partial last chunk: an
    append).  The commit point is one atomic replace of the root ``zarr.json``
    (:func:`~vss_core.corpus.store.write_root`), which also bumps the ``generation``
    attribute; a checksum manifest of the frame arrays for that generation is written
    just before it (:mod:`vss_core.corpus.integrity`).

    Parameters
    ----------
    path : path-like
        The corpus folder (created if missing and ``create`` is given).
    create : dict, optional
        ``{"fps", "depth_shape", "texture_shape", "params"}`` for a new corpus.
    wait : bool
        Block until the lock is free instead of raising :class:`CorpusLockedError`.
    rewrite_from : int, optional
        First frame whose ``depth``/``texture`` chunks this transaction may rewrite
        (removing or replacing sessions); default: the end of the corpus.
    """

    def __init__(self, path, *, create: dict | None = None, wait: bool = False,
                 rewrite_from: int | None = None):
        self.path = Path(path)
        self._create = create
        self._wait = wait
        self._rewrite_from = rewrite_from
        self._lock_fh = None
        self.group = None
        self.created = False
        self.attrs: dict = {}
        self.retired: list[str] = []
        self._first: dict = {}
        self._n_before = 0

    # -- locking and journal ------------------------------------------------
    def _lock(self):
        self._lock_fh = corpus_lock(self.path, wait=self._wait)
        self._lock_fh.__enter__()

    def _unlock(self):
        if self._lock_fh is not None:
            self._lock_fh.__exit__(None, None, None)
            self._lock_fh = None

    @property
    def _journal(self) -> Path:
        return self.path / JOURNAL

    def _begin_journal(self):
        j = self._journal
        durable.step("begin journal")
        j.mkdir()
        lengths, saved, first = {}, [], {}
        if not self.created:
            with no_consolidated_warning():
                arrays = list(self.group.arrays())
            n = self.attrs["n_frames"]
            start = n if self._rewrite_from is None else min(n, self._rewrite_from)
            for name, arr in arrays:
                length, chunk = int(arr.shape[0]), int(arr.chunks[0])
                lengths[name] = [length, chunk]
                first[name] = start // chunk if name in _FRAME_ARRAYS else 0
            saved = [p for p in metadata_files(self.path)  # versions are never rewritten
                     if p.relative_to(self.path).parts[0] != VERSIONS]
            for name in lengths:
                saved += chunk_entries(self.path / name / "c", first[name])
            saved = [str(p.relative_to(self.path)) for p in saved
                     if not p.name.endswith(".partial")]
            for rel in saved:
                _save(self.path / rel, self.path / JOURNAL_FILES / rel)
            for dirpath, _, _ in os.walk(j):  # the saved links are durable before the intent
                durable.fsync_dir(dirpath)
        had_c = {name: (self.path / name / "c").is_dir() for name in lengths}
        self._first = first
        record = {"created": self.created, "lengths": lengths, "first": first, "saved": saved,
                  "had_c": had_c, "generation": int(self.attrs.get("generation", 0)),
                  "sessions_before": len(self.attrs.get("sessions", []))}
        durable.write_atomic(j / "journal.json", json.dumps(record).encode(), "intent")

    def _record(self) -> dict | None:
        try:
            return json.loads((self._journal / "journal.json").read_bytes())
        except FileNotFoundError:
            return None

    def recover(self):
        """Roll a dead write's journal back (or forward, if it had committed).  Call
        under the corpus lock; idempotent."""
        for leftover in self.path.glob(".vss-meta-*"):
            durable.rmtree(leftover, "tidy mirror")
        if (self.path / _DONE).exists():
            durable.rmtree(self.path / _DONE, "tidy journal")
        if not self._journal.exists():
            return
        record = self._record()
        if record is None:
            # died before the intent was written: nothing outside the journal changed
            durable.rmtree(self._journal, "drop journal")
            return
        if self._committed(record):
            self._roll_forward()
        else:
            self._rollback(record)

    _recover = recover

    def _roll_forward(self):
        """The transaction stands (its commit point passed): tidy up after it."""
        prune_manifests(self.path, int(root_attrs(self.path)["generation"]))
        self._after_commit()
        self._finish_journal()

    def _rollback(self, record: dict | None = None):
        """Put back every committed file; remove what the transaction added.  Each step
        can be repeated: saved files are restored by new links (the journal keeps its
        copies) and the journal is removed last."""
        record = record or self._record()
        if record is None:
            if self._journal.exists():
                durable.rmtree(self._journal, "drop journal")
            return
        if record["created"]:
            for entry in sorted(self.path.iterdir()):
                if entry.name not in (LOCK, JOURNAL):
                    durable.rmtree(entry, "undo create") if entry.is_dir() \
                        else durable.unlink(entry, "undo create")
            self._finish_journal()
            return
        saved = record["saved"]
        files = self.path / JOURNAL_FILES
        touched = set()
        for rel in saved:  # 1. restore before anything is deleted
            if durable.restore_link(files / rel, self.path / rel):
                touched.add((self.path / rel).parent)
        for d in touched:
            durable.fsync_dir(d)
        keep = set(saved)
        first = record.get("first") or {n: ln // ch for n, (ln, ch) in record["lengths"].items()}
        for name in record["lengths"]:  # 2. what the transaction added
            cdir = self.path / name / "c"
            for f in chunk_entries(cdir, first[name]):
                if str(f.relative_to(self.path)) not in keep:
                    durable.unlink(f, "undo chunk")
            _prune_empty_dirs(cdir, first[name])
        for name, had in record.get("had_c", {}).items():
            cdir = self.path / name / "c"
            if not had and cdir.is_dir():
                durable.rmtree(cdir, "undo chunks")
        for entry in sorted(self.path.iterdir()):  # arrays the transaction created
            if (entry.is_dir() and not entry.name.startswith(".") and entry.name != VERSIONS
                    and entry.name not in record["lengths"]):
                durable.rmtree(entry, "undo array")
        prune_manifests(self.path, record["generation"])
        self._finish_journal()

    def _committed(self, record: dict) -> bool:
        """Whether the root attributes already hold the journal's transaction."""
        attrs = root_attrs(self.path)
        if attrs is None:
            return False
        if "generation" in attrs:
            return int(attrs["generation"]) > int(record.get("generation", 0))
        return len(attrs.get("sessions", [])) > record.get("sessions_before", 0)

    def retire_versions(self, from_frame: int) -> list[str]:
        """Retire every published version built on frames from ``from_frame`` on (a
        removal is about to move them).  Nothing moves now: their ids are committed
        with the transaction (root attribute ``retired_versions``), so they serve until
        the commit and never after; their folders are deleted after it.

        Raises
        ------
        CorpusLockedError
            A version to retire is being read (it holds a lease).
        """
        out = []
        for v in version_ids(self.path):
            path = self.path / VERSIONS / v
            n = _version_frames(path)
            if n is not None and n <= from_frame:
                continue  # its frames stay where they are: it keeps serving
            with open(path / "zarr.json", "rb") as fh:
                try:
                    fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
                except BlockingIOError:
                    raise CorpusLockedError(
                        f"{path}: version {v} is being read (a synthesis or evaluation holds "
                        "it); run this again when that has finished") from None
            out.append(v)
        if out:  # ids are never reused: the next build numbers after these
            before = [v for v in self.attrs.get("retired_versions", [])
                      if (self.path / VERSIONS / v).is_dir()]
            last = max([int(v[1:]) for v in out] + [int(self.attrs.get("last_version_id", 0))])
            self.attrs = self.attrs | {"last_version_id": last,
                                       "retired_versions": sorted(set(before) | set(out))}
        self.retired = sorted(set(self.retired) | set(out))
        return out

    def _after_commit(self):
        """Delete the folders of retired versions; point ``versions/CURRENT`` at a
        version that survived (or at none)."""
        from .layout import POINTER, read_pointer
        from .versions import collect_garbage, write_pointer

        if not (root_attrs(self.path) or {}).get("retired_versions"):
            return
        ids = version_ids(self.path)
        cur = read_pointer(self.path)
        if cur is not None and cur not in ids:
            if ids:
                write_pointer(self.path, ids[-1])
            else:
                durable.unlink(self.path / VERSIONS / POINTER, "drop pointer")
        collect_garbage(self.path)

    def _finish_journal(self):
        durable.replace(self._journal, self.path / _DONE, "finish journal")
        durable.rmtree(self.path / _DONE, "finish journal")

    # -- context --------------------------------------------------------------
    def __enter__(self):
        self._lock()
        try:
            self.recover()  # a previous write died: finish or undo it first
            if is_corpus(self.path):
                self.attrs = read_corpus_attrs(self.path)
                with no_consolidated_warning():
                    self.group = zarr.open_group(str(self.path), mode="r+",
                                                 use_consolidated=False)
            elif self._create is not None:
                leftovers = [p.name for p in self.path.iterdir() if p.name != LOCK]
                if leftovers:
                    raise CorpusError(f"{self.path}: folder exists and is not a vss corpus "
                                      f"(holds {leftovers[:5]}); expected an empty or new folder")
                self.created = True
            else:
                raise CorpusError(f"{self.path}: not a vss corpus")
            self._n_before = int(self.attrs.get("n_frames", 0))
            self._begin_journal()
            if self.created:
                c = self._create
                self.group, self.attrs = create_arrays(self.path, c["fps"], c["depth_shape"],
                                                       c["texture_shape"], c["params"],
                                                       c.get("pixel_mm"))
                with no_consolidated_warning():
                    self._first = {name: 0 for name, _ in self.group.arrays()}
        except BaseException:
            self._unlock()
            raise
        return self

    def __exit__(self, exc_type, exc, tb):
        try:
            if exc_type is None:
                try:
                    self._commit()
                except BaseException:
                    # a commit that failed before its commit point (a full disk while
                    # writing the root) is undone like any other failure
                    record = self._record()
                    if record is None or not self._committed(record):
                        self._rollback(record)
                        raise
                    self._after_commit()
                self._finish_journal()
            else:
                self._rollback()
        finally:
            self._unlock()
        return False

    # -- writing --------------------------------------------------------------
    def check_compatible(self, fps: float, depth_shape, texture_shape, *, session: str,
                         pitch=None):
        """Raise :class:`CorpusMismatchError` if a session cannot join this corpus
        (another fps, frame size or pixel pitch)."""
        a = self.attrs
        if pitch is not None and any(abs(x - y) > 1e-9 for x, y in
                                     zip(pixel_mm(a), pitch)):
            raise CorpusMismatchError(f"session {session!r}: pixel_mm {list(pitch)} differs "
                                      f"from the corpus's {list(pixel_mm(a))} ({self.path})")
        if abs(a["fps"] - fps) > 1e-9:
            raise CorpusMismatchError(f"session {session!r}: fps {fps:g} differs from the "
                                      f"corpus's {a['fps']:g} fps ({self.path})")
        for kind, got in (("depth", depth_shape), ("texture", texture_shape)):
            want = tuple(a[f"{kind}_shape"])
            if tuple(got) != want:
                raise CorpusMismatchError(
                    f"session {session!r}: {kind} frames are {got[0]}x{got[1]}; the corpus "
                    f"{self.path} holds {want[0]}x{want[1]}")

    def grow(self, n_frames: int, n_intervals: int) -> tuple[int, int]:
        """Extend every frame array by ``n_frames`` and interval array by ``n_intervals``.

        Returns
        -------
        (int, int)
            The first new frame and the first new interval.
        """
        f0, i0 = self.attrs["n_frames"], self.attrs["n_intervals"]
        with no_consolidated_warning():
            arrays = list(self.group.arrays())
        for _name, arr in arrays:
            dim = arr.metadata.dimension_names[0]
            new = f0 + n_frames if dim == "frame" else i0 + n_intervals
            arr.resize((new, *arr.shape[1:]))
        return f0, i0

    def array(self, name: str):
        """The zarr array ``name`` of this corpus (opened for writing).

        Every chunk written is stored, even one that equals the fill value: zarr's
        default compares each chunk with it first, a pass over the frames that cost
        ingest 6 % of its time (and a frame chunk of all zeros is real data)."""
        return self.group[name].with_config({"write_empty_chunks": True})

    def add_session(self, record: dict, n_frames: int, n_intervals: int):
        """Record a written session; takes effect at commit."""
        self.attrs["sessions"] = [*self.attrs["sessions"], record]
        self.attrs["n_frames"] += n_frames
        self.attrs["n_intervals"] += n_intervals

    def _commit(self):
        gen = int(self.attrs.get("generation", 0)) + 1
        self.attrs = self.attrs | {"vss_format": CORPUS_FORMAT, "generation": gen}
        before = self._n_before
        moved = (self._rewrite_from if self._rewrite_from is not None
                 and self._rewrite_from < before else None)
        durable.step("commit manifest")
        write_frames_manifest(self.path, self.group, self._first, gen, moved_from=moved)
        write_root(self.path, self.attrs)  # the commit point
        prune_manifests(self.path, gen)
        self._after_commit()


def _prune_empty_dirs(cdir: Path, first: int) -> None:
    """Remove the empty folders below chunk folders ``>= first`` of ``cdir`` (left by
    chunk files the rollback removed; zarr never commits an empty folder)."""
    if not cdir.is_dir():
        return
    for entry in cdir.iterdir():
        if entry.is_dir() and entry.name.isdigit() and int(entry.name) >= first:
            for dirpath, _, _ in sorted(os.walk(entry), key=lambda t: -len(t[0])):
                try:
                    os.rmdir(dirpath)  # only succeeds on an empty folder
                except OSError:
                    pass
