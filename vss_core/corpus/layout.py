"""Where things lie in a corpus folder, the write lock, and the tolerant readers every
layer above needs (the bottom of :mod:`vss_core.corpus`: it imports nothing of vss but
the errors).

Layering of the package, each module importing only those before it::

    layout -> durable -> integrity -> store -> versions -> journal -> verify -> edit, ingest

A corpus folder::

    zarr.json                 the committed state (root attributes + consolidated metadata)
    depth/ texture/ ...       the frame arrays, coordinates and interval table
    .vss-manifest/            checksum manifests of the frame arrays, one per generation
    versions/CURRENT          the served version's id
    versions/v0001/ ...       published versions (immutable)
    .vss-build/next/          the version being built
    .vss-journal/             the journal of a running (or killed) corpus transaction
    .vss-lock                 the write lock
"""

from __future__ import annotations

import fcntl
import json
import os
import re
import warnings
from contextlib import contextmanager
from pathlib import Path

from ..errors import CorpusLockedError

__all__ = [
    "JOURNAL", "JOURNAL_FILES", "LOCK", "MANIFEST_DIR", "STAGE_MANIFEST", "VERSION_MANIFEST",
    "VERSIONS", "POINTER", "STAGING", "NEXT", "VERSION_ID",
    "no_consolidated_warning", "open_group", "corpus_lock", "report_dir", "root_document", "root_attrs",
    "chunk_entries", "metadata_files", "version_ids", "read_pointer",
]

JOURNAL = ".vss-journal"
JOURNAL_FILES = Path(JOURNAL) / "files"  #: a write's saved committed files, by path
LOCK = ".vss-lock"
MANIFEST_DIR = ".vss-manifest"
STAGE_MANIFEST = ".vss-manifest.json"  #: inside each stage folder
VERSION_MANIFEST = ".vss-version.json"  #: inside each version folder
VERSIONS = "versions"
POINTER = "CURRENT"
STAGING = ".vss-build"
NEXT = "next"
VERSION_ID = re.compile(r"^v(\d{4,})$")


@contextmanager
def no_consolidated_warning():
    """Silence zarr's warnings about consolidated metadata and vss's own hidden files
    (the journal, the lock, the version pointer) while opening corpus groups."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="Consolidated metadata is currently not part")
        warnings.filterwarnings("ignore", message="Object at .vss-")
        warnings.filterwarnings("ignore", message="Object at (versions/)?[.]?CURRENT")
        yield


def open_group(path):
    """The zarr group at ``path``, read-only, without the warnings of
    :func:`no_consolidated_warning` (a build stage, a version, a corpus's root)."""
    import zarr  # here, so that the bottom of the package stays free of zarr at import

    with no_consolidated_warning():
        return zarr.open_group(str(path), mode="r")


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
    fh = open(path / LOCK, "a+")
    try:
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | (0 if wait else fcntl.LOCK_NB))
        except BlockingIOError:
            raise CorpusLockedError(f"{path}: corpus is locked by another running write "
                                    f"(lock file {path / LOCK})") from None
        yield
    finally:
        fh.close()  # closing releases the lock


def report_dir(corpus) -> Path:
    """Where a corpus's pictures and reports go: ``<corpus>.report/`` beside the corpus."""
    corpus = Path(corpus)
    return corpus.parent / (corpus.name + ".report")


def root_document(path) -> dict | None:
    """The parsed root ``zarr.json`` of ``path``, or None when it is missing or is not a
    JSON object (damage is named by :mod:`vss_core.corpus.store`, which raises)."""
    try:
        doc = json.loads((Path(path) / "zarr.json").read_bytes())
    except (OSError, ValueError):
        return None
    return doc if isinstance(doc, dict) else None


def root_attrs(path) -> dict | None:
    """Root attributes of a vss corpus at ``path``, or None if it holds none (readable)."""
    doc = root_document(path)
    attrs = doc.get("attributes") if doc is not None else None
    return attrs if isinstance(attrs, dict) and "vss_format" in attrs else None


def chunk_entries(cdir: Path, first: int) -> list[Path]:
    """Chunk files of an array (below ``<array>/c``) whose first index is ``>= first``."""
    if not cdir.is_dir():
        return []
    out = []
    for entry in cdir.iterdir():
        if entry.name.isdigit() and int(entry.name) >= first:
            out += [entry] if entry.is_file() else [p for p in entry.rglob("*") if p.is_file()]
    return out


def metadata_files(path: Path):
    """Every ``zarr.json`` of the hierarchy below ``path`` (hidden folders such as
    ``.vss-build`` and chunk folders ``c`` left out)."""
    for dirpath, dirnames, filenames in os.walk(path):
        dirnames[:] = [d for d in dirnames if not d.startswith(".") and d != "c"]
        if "zarr.json" in filenames:
            yield Path(dirpath) / "zarr.json"


def version_ids(corpus) -> list[str]:
    """Ids of the published versions present in ``corpus``, oldest first.

    A version that the committed root lists in ``retired_versions`` (a removal moved the
    frames it was built on; its folder is deleted after the commit) is not published any
    more, whether or not its folder is still there."""
    root = Path(corpus) / VERSIONS
    if not root.is_dir():
        return []
    retired = set((root_attrs(corpus) or {}).get("retired_versions", ()))
    found = [p.name for p in root.iterdir()
             if VERSION_ID.match(p.name) and p.name not in retired
             and (p / "zarr.json").is_file()]
    return sorted(found, key=lambda v: int(v[1:]))


def read_pointer(corpus) -> str | None:
    """What ``versions/CURRENT`` names, if it names a version id at all."""
    try:
        v = (Path(corpus) / VERSIONS / POINTER).read_bytes().decode("utf-8").strip()
    except (FileNotFoundError, NotADirectoryError, IsADirectoryError, UnicodeDecodeError):
        return None
    return v if VERSION_ID.match(v) else None
