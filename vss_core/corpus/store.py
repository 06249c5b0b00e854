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

The committed state is the root ``zarr.json``: attributes and consolidated metadata,
both replaced by one atomic rename (:func:`write_root`), so a reader never sees one
without the other.  Writes go through :class:`~vss_core.corpus.journal.CorpusTransaction`
(the lock and the journal); each commit bumps ``generation`` and writes the checksum
manifest of that generation just before (:mod:`vss_core.corpus.integrity`).
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import numpy as np
import zarr

from ..errors import CorpusError, CorpusIntegrityError
from ..params import IngestParams
from . import durable
from .integrity import (
    manifest_path,
    root_seal_problem,
    seal_root,
    verified_group,
    verified_store,
)
from .layout import corpus_lock, metadata_files, no_consolidated_warning, report_dir, root_attrs

__all__ = [
    "CORPUS_FORMAT",
    "FRAME_COORDS",
    "INTERVAL_VARS",
    "corpus_lock",
    "write_root",
    "consolidate",
    "create_arrays",
    "open_corpus",
    "open_verified",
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


def consolidate(path) -> None:
    """Re-consolidate a corpus's metadata (after any change of its arrays or groups)."""
    with no_consolidated_warning():
        zarr.consolidate_metadata(str(path))


def is_corpus(path) -> bool:
    """Whether ``path`` holds a vss corpus store."""
    return root_attrs(path) is not None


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
    meta = path / "zarr.json"
    try:
        raw = meta.read_bytes()
    except FileNotFoundError:
        raw = None
    except OSError as err:
        raise CorpusError(f"{meta}: cannot be read ({err.strerror})") from None
    if raw is None:
        raise CorpusError(f"{path}: not a vss corpus (no zarr.json with 'vss_format' "
                          "attribute); expected a folder made by 'vss ingest'")
    try:
        doc = json.loads(raw)
    except ValueError as err:
        raise CorpusIntegrityError(
            f"{meta}: the corpus's root metadata document is damaged (not JSON: {err}); "
            "restore it from a good copy of the corpus") from None
    attrs = doc.get("attributes") if isinstance(doc, dict) else None
    if not isinstance(attrs, dict) or "vss_format" not in attrs:
        raise CorpusError(f"{path}: not a vss corpus (no zarr.json with 'vss_format' "
                          "attribute); expected a folder made by 'vss ingest'")
    problem = root_seal_problem(doc)
    if problem:
        raise CorpusIntegrityError(f"{meta}: the corpus's root metadata document is damaged "
                                   f"({problem}); restore it from a good copy of the corpus")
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


def create_arrays(path: Path, fps: float, depth_shape, texture_shape, params: IngestParams,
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




def _checked_metadata(path: Path, root: Path) -> bytes:
    """The bytes of metadata document ``path``, refused when they are not a JSON object
    (zarr would raise a bare decoding error naming no file)."""
    raw = path.read_bytes()
    try:
        doc = json.loads(raw)
    except ValueError as err:
        doc, why = None, f"not JSON: {err}"
    else:
        why = "not a JSON object"
    if isinstance(doc, dict) and (doc.get("zarr_format") != 3
                                  or doc.get("node_type") not in ("group", "array")):
        doc, why = None, (f"zarr_format {doc.get('zarr_format')!r}, node_type "
                          f"{doc.get('node_type')!r}; expected 3 and 'group' or 'array'")
    if not isinstance(doc, dict):
        rel = path.relative_to(root)
        fix = ("rebuild without it: vss build --corpus " f"{root} --force"
               if rel.parts[0] == "versions" else
               "restore the corpus from a good copy, or re-ingest its sessions")
        raise CorpusIntegrityError(f"{path}: metadata document is damaged ({why}); {fix}")
    return raw


def write_root(path, attrs: dict) -> None:
    """Commit ``attrs`` as the corpus's root attributes together with the consolidated
    metadata of everything below, in one atomic file replace (the commit point).

    The consolidated metadata is made by zarr itself (:func:`zarr.consolidate_metadata`)
    on a mirror of the metadata files, sealed with a checksum of itself
    (:func:`~vss_core.corpus.integrity.seal_root`), flushed, then renamed over
    ``<corpus>/zarr.json``: a reader sees the old attributes with the old metadata or
    the new with the new.

    Raises
    ------
    CorpusIntegrityError
        A metadata document below the corpus is damaged (named).
    """
    path = Path(path)
    mirror = path / f".vss-meta-{os.getpid()}"
    shutil.rmtree(mirror, ignore_errors=True)
    retired = set(attrs.get("retired_versions", ()))  # no longer listed from this commit on
    try:
        for meta in metadata_files(path):
            rel = meta.relative_to(path)
            if rel.parts[0] == "versions" and len(rel.parts) > 2 and rel.parts[1] in retired:
                continue
            (mirror / rel).parent.mkdir(parents=True, exist_ok=True)
            if rel == Path("zarr.json"):
                continue
            (mirror / rel).write_bytes(_checked_metadata(meta, path))
        attrs = {k: v for k, v in attrs.items() if k != "vss_root_crc"}
        (mirror / "zarr.json").write_text(json.dumps(
            {"zarr_format": 3, "node_type": "group", "attributes": attrs}))
        consolidate(mirror)
        doc = seal_root(json.loads((mirror / "zarr.json").read_bytes()))
        durable.write_atomic(mirror / "zarr.json", json.dumps(doc).encode(), "seal root")
        durable.replace(mirror / "zarr.json", path / "zarr.json", "commit root")
    finally:
        shutil.rmtree(mirror, ignore_errors=True)


def open_verified(corpus, *, stage=None, mode: str = "r"):
    """Open a corpus's root group (or a stage folder) with verified chunk reads.

    Parameters
    ----------
    corpus : path-like
    stage : path-like, optional
        A stage folder of a version (``versions/v0002/graph``) to open instead.

    Returns
    -------
    zarr.Group
        Reads of a chunk that is missing or damaged raise
        :class:`~vss_core.errors.CorpusIntegrityError`.  A corpus (or stage) without a
        manifest opens with plain reads.
    """
    from .layout import STAGE_MANIFEST

    corpus = Path(corpus)
    if stage is not None:
        return verified_group(Path(stage), Path(stage) / STAGE_MANIFEST, None, mode)
    attrs = read_corpus_attrs(corpus)
    return verified_group(corpus, manifest_path(corpus, int(attrs.get("generation", 0))),
                          attrs["sessions"], mode)
