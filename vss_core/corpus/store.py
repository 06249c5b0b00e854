"""The corpus store: a zarr v3 group of frames, frame coordinates and phone intervals.

Layout (every array has ``dimension_names``, so plain ``xarray.open_zarr`` reads it)::

    depth         (frame, y, x)               float32   mm, NaN = no surface
    texture       (frame, ty, tx, channel)    float16   linear RGB (or float32)
    session       (frame,)                    str       capture session folder name
    time          (frame,)                    float64   seconds within the session (n / fps)
    source_frame  (frame,)                    int32     frame number n within the session
    phone         (frame,)                    str       internal phone active at the frame
    interval_session, interval_phone, interval_label   (interval,) str
    interval_start, interval_end                        (interval,) float64 seconds

Root attributes: ``vss_format``, ``fps``, ``depth_shape``, ``texture_shape``,
``ingest_params``, ``n_frames``, ``n_intervals`` and ``sessions`` (one record per
session: name, frame_start, n_frames, fingerprint, source, ...).

Writes go through :class:`CorpusTransaction`: an exclusive lock plus an on-disk
journal (hard links) of every file the write can replace.  A transaction that fails,
or a process that dies inside one, is rolled back byte for byte (by the failing
process, or by the next writer: every writer calls :func:`recover` first).  The
committed state is the root ``zarr.json``: attributes and consolidated metadata, both
replaced by one atomic rename (:func:`write_root`), so a reader never sees one without
the other.  Each commit bumps ``generation`` and writes the checksum manifest of that
generation just before (:mod:`vss_core.corpus.integrity`).
"""

from __future__ import annotations

import fcntl
import json
import os
import shutil
import warnings
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import zarr

from ..errors import CorpusError, CorpusLockedError, CorpusMismatchError
from ..params import IngestParams

__all__ = [
    "CORPUS_FORMAT",
    "FRAME_COORDS",
    "INTERVAL_VARS",
    "CorpusTransaction",
    "corpus_lock",
    "recover",
    "write_root",
    "consolidate",
    "open_corpus",
    "read_corpus_attrs",
    "is_corpus",
    "no_consolidated_warning",
    "report_dir",
    "pixel_mm",
]

CORPUS_FORMAT = 1
FRAME_COORDS = ("session", "time", "source_frame", "phone")
INTERVAL_VARS = ("interval_session", "interval_start", "interval_end", "interval_phone",
                 "interval_label")
_COORD_CHUNK = 4096
_JOURNAL = ".vss-journal"
JOURNAL_FILES = Path(_JOURNAL) / "files"  # a write's saved committed files, by path
_FRAME_ARRAYS = ("depth", "texture")
_LOCK = ".vss-lock"


@contextmanager
def no_consolidated_warning():
    """Silence zarr's warnings about consolidated metadata and vss's own hidden files
    (the journal, the lock, the version pointer) while opening corpus groups."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="Consolidated metadata is currently not part")
        warnings.filterwarnings("ignore", message="Object at .vss-")
        warnings.filterwarnings("ignore", message="Object at (versions/)?[.]?CURRENT")  # versions.py
        yield


@contextmanager
def corpus_lock(path, *, wait: bool = False):
    """Hold the corpus's exclusive write lock (``<corpus>/.vss-lock``).

    Raises
    ------
    CorpusLockedError
        If another process holds it and ``wait`` is false.
    """
    path = Path(path)
    path.mkdir(parents=True, exist_ok=True)
    fh = open(path / _LOCK, "a+")
    try:
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | (0 if wait else fcntl.LOCK_NB))
        except BlockingIOError:
            raise CorpusLockedError(f"{path}: corpus is locked by another running write "
                                    f"(lock file {path / _LOCK})") from None
        yield
    finally:
        fh.close()  # closing releases the lock


def report_dir(corpus) -> Path:
    """Where a corpus's pictures and reports go: ``<corpus>.report/`` beside the corpus."""
    corpus = Path(corpus)
    return corpus.parent / (corpus.name + ".report")


def consolidate(path) -> None:
    """Re-consolidate a corpus's metadata (after any change of its arrays or groups)."""
    with no_consolidated_warning():
        zarr.consolidate_metadata(str(path))


def _root_attrs(path) -> dict | None:
    """Root attributes of a vss corpus at ``path``, or None if it holds none (readable)."""
    meta = Path(path) / "zarr.json"
    if not meta.is_file():
        return None
    try:
        attrs = json.loads(meta.read_text()).get("attributes", {})
    except (OSError, json.JSONDecodeError):
        return None
    return attrs if "vss_format" in attrs else None


def is_corpus(path) -> bool:
    """Whether ``path`` holds a vss corpus store."""
    return _root_attrs(path) is not None


def read_corpus_attrs(path) -> dict:
    """Root attributes of a corpus (its committed state).

    Raises
    ------
    CorpusError
        If ``path`` does not exist or is not a vss corpus.
    """
    path = Path(path)
    if not path.exists():
        raise CorpusError(f"{path}: corpus does not exist")
    if not is_corpus(path):
        raise CorpusError(f"{path}: not a vss corpus (no zarr.json with 'vss_format' "
                          "attribute); expected a folder made by 'vss ingest'")
    attrs = json.loads((path / "zarr.json").read_text())["attributes"]
    if attrs["vss_format"] != CORPUS_FORMAT:
        raise CorpusError(f"{path}: corpus format {attrs['vss_format']}, this vss reads "
                          f"format {CORPUS_FORMAT}")
    return attrs


def open_corpus(path):
    """Open a corpus as a labelled dataset (lazy, dask-backed).

    Parameters
    ----------
    path : path-like

    Returns
    -------
    xarray.Dataset
        ``depth (frame, y, x) float32``, ``texture (frame, ty, tx, channel)``,
        coordinates ``session``, ``time``, ``source_frame``, ``phone`` along
        ``frame``, and the interval table along ``interval``.  Only committed frames
        are shown, even while a write is in progress; a chunk that is missing or
        damaged raises :class:`~vss_core.errors.CorpusIntegrityError` when read.

    Raises
    ------
    CorpusError
        Missing path, not a corpus, or metadata left inconsistent by a killed write
        (any ``vss ingest`` on it repairs that).
    """
    import xarray as xr

    from .integrity import verified_store

    attrs = read_corpus_attrs(path)
    with no_consolidated_warning():  # chunks read through the checksum manifest
        ds = xr.open_zarr(verified_store(path, attrs) or str(path), consolidated=True)
    n, m = attrs["n_frames"], attrs["n_intervals"]
    if ds.sizes.get("frame", 0) < n or ds.sizes.get("interval", 0) < m:
        raise CorpusError(f"{path}: metadata shows fewer frames ({ds.sizes.get('frame', 0)}) "
                          f"than committed ({n}); a write was interrupted - run 'vss ingest' "
                          "on this corpus to roll it back")
    ds = ds.isel(frame=slice(0, n), interval=slice(0, m))
    return ds.assign_coords(frame=np.arange(n, dtype=np.int64))


def _codecs(params: IngestParams):
    if params.codec == "zstd":
        return (zarr.codecs.ZstdCodec(level=params.clevel),)
    if params.codec == "blosc-lz4":
        return (zarr.codecs.BloscCodec(cname="lz4", clevel=params.clevel, shuffle="shuffle"),)
    return ()


def pixel_mm(attrs: dict) -> tuple[float, float]:
    """Depth pixel pitch (rows, cols) in mm of a corpus (or version) from its attributes;
    corpora made before the pitch was recorded have the session format's default."""
    from ..capture.session import DEFAULT_PIXEL_MM

    return tuple(float(v) for v in attrs.get("pixel_mm", DEFAULT_PIXEL_MM))


def _create(path: Path, fps: float, depth_shape, texture_shape, params: IngestParams,
            pitch=None):
    g = zarr.open_group(str(path), mode="a", zarr_format=3)
    c = params.frames_per_chunk
    coords = " ".join(FRAME_COORDS)
    g.create_array("depth", shape=(0, *depth_shape), chunks=(c, *depth_shape), dtype="float32",
                   fill_value=np.nan, compressors=_codecs(params),
                   dimension_names=("frame", "y", "x"),
                   attributes={"units": "mm", "long_name": "depth (distance from camera)",
                               "coordinates": coords})
    g.create_array("texture", shape=(0, *texture_shape, 3), chunks=(c, *texture_shape, 3),
                   dtype=params.texture_dtype, fill_value=0.0, compressors=_codecs(params),
                   dimension_names=("frame", "ty", "tx", "channel"),
                   attributes={"long_name": "linear RGB texture", "channels": "RGB",
                               "coordinates": coords})
    for name, dtype, fill, extra in (
        ("session", str, "", {"long_name": "capture session"}),
        ("time", "float64", 0.0, {"units": "s", "long_name": "time within session"}),
        ("source_frame", "int32", 0, {"long_name": "frame number within session"}),
        ("phone", str, "", {"long_name": "phone active at the frame (internal IPA)"}),
    ):
        g.create_array(name, shape=(0,), chunks=(_COORD_CHUNK,), dtype=dtype, fill_value=fill,
                       dimension_names=("frame",), attributes=extra)
    for name, dtype, fill in (("interval_session", str, ""), ("interval_start", "float64", 0.0),
                              ("interval_end", "float64", 0.0), ("interval_phone", str, ""),
                              ("interval_label", str, "")):
        g.create_array(name, shape=(0,), chunks=(_COORD_CHUNK,), dtype=dtype, fill_value=fill,
                       dimension_names=("interval",))
    return g, {  # written at commit: until then the folder is not a corpus
        "fps": float(fps),
        "depth_shape": list(depth_shape),
        "texture_shape": list(texture_shape),
        "ingest_params": params.to_dict(),
        "pixel_mm": [float(v) for v in (pitch or pixel_mm({}))],
        "n_frames": 0,
        "n_intervals": 0,
        "sessions": [],
        "generation": 0,
    }


def _chunk_entries(cdir: Path, first: int):
    """Chunk files of an array (below ``<array>/c``) whose first index is ``>= first``."""
    if not cdir.is_dir():
        return []
    out = []
    for entry in cdir.iterdir():
        if entry.name.isdigit() and int(entry.name) >= first:
            out += [entry] if entry.is_file() else [p for p in entry.rglob("*") if p.is_file()]
    return out


def _save(src: Path, dst: Path) -> None:
    """Keep ``src``'s current content at ``dst``: a hard link (zarr replaces files by
    rename, never in place, so the link keeps the old bytes), a copy where links fail."""
    dst.parent.mkdir(parents=True, exist_ok=True)
    try:
        os.link(src, dst)
    except OSError:
        shutil.copy2(src, dst)


def write_root(path, attrs: dict) -> None:
    """Commit ``attrs`` as the corpus's root attributes together with the consolidated
    metadata of everything below, in one atomic file replace (the commit point).

    The consolidated metadata is made by zarr itself (:func:`zarr.consolidate_metadata`)
    on a mirror of the metadata files, then renamed over ``<corpus>/zarr.json``: a
    reader sees the old attributes with the old metadata or the new with the new.
    """
    path = Path(path)
    mirror = path / f".vss-meta-{os.getpid()}"
    shutil.rmtree(mirror, ignore_errors=True)
    try:
        for meta in _metadata_files(path):
            rel = meta.relative_to(path)
            (mirror / rel).parent.mkdir(parents=True, exist_ok=True)
            if rel == Path("zarr.json"):
                continue
            shutil.copyfile(meta, mirror / rel)
        (mirror / "zarr.json").write_text(json.dumps(
            {"zarr_format": 3, "node_type": "group", "attributes": attrs}))
        consolidate(mirror)
        fd = os.open(mirror / "zarr.json", os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(mirror / "zarr.json", path / "zarr.json")
    finally:
        shutil.rmtree(mirror, ignore_errors=True)


def _metadata_files(path: Path):
    """Every ``zarr.json`` of the hierarchy (hidden folders such as ``.vss-build`` and
    chunk folders ``c`` left out)."""
    for dirpath, dirnames, filenames in os.walk(path):
        dirnames[:] = [d for d in dirnames if not d.startswith(".") and d != "c"]
        if "zarr.json" in filenames:
            yield Path(dirpath) / "zarr.json"


def recover(path) -> None:
    """Finish or undo a write that a killed process left (call under the corpus lock).

    Every writer (ingest, build, remove) calls this first, so no write ever starts on
    top of another's half-done transaction.
    """
    tx = CorpusTransaction(path)
    tx._recover()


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
    (:func:`write_root`), which also bumps the ``generation`` attribute; a
    checksum manifest of the frame arrays for that generation is written just
    before it (:mod:`vss_core.corpus.integrity`).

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
        return self.path / _JOURNAL

    def _begin_journal(self):
        j = self._journal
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
            saved = [p for p in _metadata_files(self.path)  # versions are never rewritten
                     if p.relative_to(self.path).parts[0] != "versions"]
            for name in lengths:
                saved += _chunk_entries(self.path / name / "c", first[name])
            saved = [str(p.relative_to(self.path)) for p in saved]
            for rel in saved:
                _save(self.path / rel, self.path / JOURNAL_FILES / rel)
        had_c = {name: (self.path / name / "c").is_dir() for name in lengths}
        self._first = first
        record = {"created": self.created, "lengths": lengths, "first": first, "saved": saved,
                  "had_c": had_c, "generation": int(self.attrs.get("generation", 0)),
                  "sessions_before": len(self.attrs.get("sessions", []))}
        tmp = j / "journal.json.tmp"
        tmp.write_text(json.dumps(record))
        os.replace(tmp, j / "journal.json")

    def _recover(self):
        """Roll a dead write's journal back (or forward, if it had committed)."""
        j = self._journal
        for leftover in self.path.glob(".vss-meta-*"):
            shutil.rmtree(leftover, ignore_errors=True)
        done = self.path / (_JOURNAL + ".done")
        if done.exists():
            shutil.rmtree(done)
        if not j.exists():
            return
        if not (j / "journal.json").is_file():
            shutil.rmtree(j)  # died before the journal was complete: nothing written
            return
        record = json.loads((j / "journal.json").read_text())
        from .integrity import prune_manifests

        if self._committed(record):
            # died after the commit point: the transaction stands; tidy up after it
            prune_manifests(self.path, int(_root_attrs(self.path)["generation"]))
            self._after_commit()
            self._finish_journal()
            return
        self._rollback(record)

    def _rollback(self, record: dict | None = None):
        j = self._journal
        if record is None:
            if not (j / "journal.json").is_file():
                if j.exists():
                    shutil.rmtree(j)
                return
            record = json.loads((j / "journal.json").read_text())
        from .integrity import prune_manifests

        if record["created"]:
            for entry in self.path.iterdir():
                if entry.name != _LOCK:
                    shutil.rmtree(entry) if entry.is_dir() else entry.unlink()
            return
        first = record.get("first") or {n: ln // ch for n, (ln, ch) in record["lengths"].items()}
        for name in record["lengths"]:
            for f in _chunk_entries(self.path / name / "c", first[name]):
                f.unlink()
        retired = j / "retired"
        if retired.is_dir():  # versions taken out by a removal come back
            for v in retired.iterdir():
                os.replace(v, self.path / "versions" / v.name)
        for rel in record["saved"]:
            dst = self.path / rel
            dst.parent.mkdir(parents=True, exist_ok=True)
            os.replace(self.path / JOURNAL_FILES / rel, dst)
        for name, had in record.get("had_c", {}).items():
            cdir = self.path / name / "c"
            if not had and cdir.is_dir():
                shutil.rmtree(cdir)
        # arrays created by the transaction (absent from the journal) go too
        for entry in self.path.iterdir():
            if (entry.is_dir() and not entry.name.startswith(".") and entry.name != "versions"
                    and entry.name not in record["lengths"]):
                shutil.rmtree(entry)
        prune_manifests(self.path, record["generation"])
        # the saved root is the state before; re-consolidate what is on disk now
        attrs = _root_attrs(self.path)
        if attrs is not None:
            try:
                write_root(self.path, attrs)
            except OSError:
                pass  # the restored root is the state before, complete in itself
        shutil.rmtree(j)

    def _committed(self, record: dict) -> bool:
        """Whether the root attributes already hold the journal's transaction."""
        attrs = _root_attrs(self.path)
        if attrs is None:
            return False
        if "generation" in attrs:
            return int(attrs["generation"]) > int(record.get("generation", 0))
        return len(attrs.get("sessions", [])) > record.get("sessions_before", 0)

    def retire_versions(self, from_frame: int) -> list[str]:
        """Take out every published version built on frames from ``from_frame`` on (a
        removal is about to move them): they go into the journal, come back on
        rollback and are deleted at commit.

        Raises
        ------
        CorpusLockedError
            A version to retire is being read (it holds a lease).
        """
        from .versions import _ids

        out = []
        (self._journal / "retired").mkdir(exist_ok=True)
        for v in _ids(self.path):
            path = self.path / "versions" / v
            try:
                n = json.loads((path / "zarr.json").read_text())["attributes"]["n_frames"]
            except (OSError, KeyError, json.JSONDecodeError):
                n = None
            if n is not None and n <= from_frame:
                continue  # its frames stay where they are: it keeps serving
            with open(path / "zarr.json", "rb") as fh:
                try:
                    fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
                except BlockingIOError:
                    raise CorpusLockedError(
                        f"{path}: version {v} is being read (a synthesis or evaluation holds "
                        "it); run this again when that has finished") from None
            os.replace(path, self._journal / "retired" / v)
            out.append(v)
        if out:  # ids are never reused: the next build numbers after these
            last = max([int(v[1:]) for v in out] + [int(self.attrs.get("last_version_id", 0))])
            self.attrs = self.attrs | {"last_version_id": last}
        return out

    def _after_commit(self):
        """Point ``versions/CURRENT`` at a version that survived a removal (or at none)."""
        from .versions import POINTER, _ids, _read_pointer, _write_pointer

        if not (self._journal / "retired").is_dir():
            return
        ids = _ids(self.path)
        cur = _read_pointer(self.path)
        if cur is not None and cur not in ids:
            if ids:
                _write_pointer(self.path, ids[-1])
            else:
                (self.path / "versions" / POINTER).unlink(missing_ok=True)

    def _finish_journal(self):
        trash = self.path / (_JOURNAL + ".done")
        os.replace(self._journal, trash)
        shutil.rmtree(trash)

    # -- context --------------------------------------------------------------
    def __enter__(self):
        self._lock()
        try:
            self._recover()  # a previous write died: finish or undo it first
            if is_corpus(self.path):
                self.attrs = read_corpus_attrs(self.path)
                with no_consolidated_warning():
                    self.group = zarr.open_group(str(self.path), mode="r+",
                                                 use_consolidated=False)
            elif self._create is not None:
                leftovers = [p.name for p in self.path.iterdir() if p.name != _LOCK]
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
                self.group, self.attrs = _create(self.path, c["fps"], c["depth_shape"],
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
                    record = json.loads((self._journal / "journal.json").read_text())
                    if not self._committed(record):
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
        from .integrity import prune_manifests, write_frames_manifest

        gen = int(self.attrs.get("generation", 0)) + 1
        self.attrs = self.attrs | {"vss_format": CORPUS_FORMAT, "generation": gen}
        before = self._n_before
        moved = (self._rewrite_from if self._rewrite_from is not None
                 and self._rewrite_from < before else None)
        write_frames_manifest(self.path, self.group, self._first, gen, moved_from=moved)
        write_root(self.path, self.attrs)  # the commit point
        prune_manifests(self.path, gen)
        self._after_commit()
