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
journal of every file the write can touch.  A transaction that fails, or a process
that dies inside one, is rolled back byte for byte (by the failing process, or by the
next writer that takes the lock).  The committed state is the root attributes; the
metadata is re-consolidated after every commit.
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
        are shown, even while a write is in progress.

    Raises
    ------
    CorpusError
        Missing path, not a corpus, or metadata left inconsistent by a killed write
        (any ``vss ingest`` on it repairs that).
    """
    import xarray as xr

    attrs = read_corpus_attrs(path)
    with no_consolidated_warning():
        ds = xr.open_zarr(str(path), consolidated=True)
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
    g.attrs.update({
        "vss_format": CORPUS_FORMAT,
        "fps": float(fps),
        "depth_shape": list(depth_shape),
        "texture_shape": list(texture_shape),
        "ingest_params": params.to_dict(),
        "pixel_mm": [float(v) for v in (pitch or pixel_mm({}))],
        "n_frames": 0,
        "n_intervals": 0,
        "sessions": [],
    })
    return g


class CorpusTransaction:
    """Exclusive, journalled write access to a corpus.

    Use as a context manager.  On normal exit the new state is committed; on an
    exception every file the transaction touched is restored and every file it
    created is removed, so the corpus is byte-for-byte as before (a corpus that
    the transaction created is removed entirely).

    Parameters
    ----------
    path : path-like
        The corpus folder (created if missing and ``create`` is given).
    create : dict, optional
        ``{"fps", "depth_shape", "texture_shape", "params"}`` for a new corpus.
    wait : bool
        Block until the lock is free instead of raising :class:`CorpusLockedError`.
    """

    def __init__(self, path, *, create: dict | None = None, wait: bool = False):
        self.path = Path(path)
        self._create = create
        self._wait = wait
        self._lock_fh = None
        self.group = None
        self.created = False
        self.attrs: dict = {}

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
        lengths = {}
        saved = []
        if not self.created:
            with no_consolidated_warning():
                arrays = list(self.group.arrays())
            for name, arr in arrays:
                lengths[name] = [int(arr.shape[0]), int(arr.chunks[0])]
            for rel in ["zarr.json"] + [f"{n}/zarr.json" for n in lengths]:
                saved.append(rel)
            for name, (length, chunk) in lengths.items():
                first = length // chunk
                cdir = self.path / name / "c"
                if cdir.is_dir():
                    for entry in cdir.iterdir():
                        if entry.name.isdigit() and int(entry.name) >= first:
                            for f in ([entry] if entry.is_file() else
                                      [p for p in entry.rglob("*") if p.is_file()]):
                                saved.append(str(f.relative_to(self.path)))
            for rel in saved:
                dst = j / "files" / rel
                dst.parent.mkdir(parents=True, exist_ok=True)
                shutil.copy2(self.path / rel, dst)
        had_c = {name: (self.path / name / "c").is_dir() for name in lengths}
        record = {"created": self.created, "lengths": lengths, "saved": saved, "had_c": had_c,
                  "sessions_before": len(self.attrs.get("sessions", []))}
        tmp = j / "journal.json.tmp"
        tmp.write_text(json.dumps(record))
        os.replace(tmp, j / "journal.json")

    def _rollback(self):
        j = self._journal
        if not (j / "journal.json").is_file():
            if j.exists():
                shutil.rmtree(j)  # died before the journal was complete: nothing written
            return
        record = json.loads((j / "journal.json").read_text())
        if self._committed(record):
            # the process died after writing the new root attributes: the transaction
            # is committed; finish it (metadata may still need consolidating)
            consolidate(self.path)
            shutil.rmtree(j)
            return
        if record["created"]:
            for entry in self.path.iterdir():
                if entry.name != _LOCK:
                    shutil.rmtree(entry) if entry.is_dir() else entry.unlink()
            return
        for name, (length, chunk) in record["lengths"].items():
            first = length // chunk
            cdir = self.path / name / "c"
            if cdir.is_dir():
                for entry in cdir.iterdir():
                    if entry.name.isdigit() and int(entry.name) >= first:
                        shutil.rmtree(entry) if entry.is_dir() else entry.unlink()
        for rel in record["saved"]:
            dst = self.path / rel
            dst.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(j / "files" / rel, dst)
        for name, had in record.get("had_c", {}).items():
            cdir = self.path / name / "c"
            if not had and cdir.is_dir():
                shutil.rmtree(cdir)
        shutil.rmtree(j)

    def _committed(self, record: dict) -> bool:
        """Whether the root attributes already hold the journal's transaction."""
        attrs = _root_attrs(self.path)
        if attrs is None:
            return False
        return len(attrs.get("sessions", [])) > record.get("sessions_before", 0)

    def _finish_journal(self):
        trash = self.path / (_JOURNAL + ".done")
        os.replace(self._journal, trash)
        shutil.rmtree(trash)

    # -- context --------------------------------------------------------------
    def __enter__(self):
        self._lock()
        try:
            if self._journal.exists():
                self._rollback()  # a previous write died: restore its starting state
            done = self.path / (_JOURNAL + ".done")
            if done.exists():
                shutil.rmtree(done)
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
            self._begin_journal()
            if self.created:
                c = self._create
                self.group = _create(self.path, c["fps"], c["depth_shape"],
                                     c["texture_shape"], c["params"], c.get("pixel_mm"))
                self.attrs = dict(self.group.attrs)
        except BaseException:
            self._unlock()
            raise
        return self

    def __exit__(self, exc_type, exc, tb):
        try:
            if exc_type is None:
                self._commit()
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
        """The zarr array ``name`` of this corpus (opened for writing)."""
        return self.group[name]

    def add_session(self, record: dict, n_frames: int, n_intervals: int):
        """Record a written session; takes effect at commit."""
        self.attrs["sessions"] = [*self.attrs["sessions"], record]
        self.attrs["n_frames"] += n_frames
        self.attrs["n_intervals"] += n_intervals

    def _commit(self):
        self.group.attrs.update(self.attrs)
        consolidate(self.path)
