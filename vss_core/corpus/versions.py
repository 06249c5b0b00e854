"""Corpus versions: every build publishes one complete, immutable version atomically.

Layout inside a corpus folder::

    versions/CURRENT              id of the current version (one line; replaced atomically)
    versions/v0001/               a version: a zarr group whose attributes are the snapshot
    versions/v0001/pose           its stages, each a consolidated zarr group
    versions/v0001/similarity
    versions/v0001/transitions
    versions/v0001/graph
    .vss-build/next/              the version being built (same layout); survives a kill

A build fills ``.vss-build/next``, renames it to ``versions/<id>`` (ids ``v0001``,
``v0002``, ... increase) and then replaces ``versions/CURRENT`` (written to a temporary
file and ``os.replace``-d), so a reader sees the previous version or the new one, never
a mix.  Readers resolve the pointer once (:func:`current_version`) and then read only
that version's folder; a pointer that is missing, unreadable or names no present
version reads as the newest version, and the next build rewrites it.  After
publishing, all but the newest :data:`KEEP` versions are removed -- never the current
one, and never one a reader holds with :func:`lease_version` (a shared ``flock`` on
its ``zarr.json``).

A version's attributes record the corpus state it was built from -- ``n_frames``,
``n_intervals``, ``sessions``, ``fps``, ``depth_shape``, ``texture_shape`` (the same
keys as the corpus's root attributes), ``ingest_params`` -- and the build: stage
``fingerprints``, ``params``, ``mode``, ``metric``, ``drift``, ``build_seconds``,
``created``.  The frame arrays are append-only (ingest appends; zarr writes every
chunk file to a temporary name and renames it), so frames below a version's
``n_frames`` never change: a version plus the frame arrays is a consistent
snapshot even while an ingest appends.

Stages are immutable once complete, and zarr replaces files by rename, never writing
in place; so a stage that a new version shares with the current one is hard-linked
(:func:`link_tree`), not copied.  ``versions/`` and every version are zarr groups and
the corpus's root metadata is re-consolidated after each publish, so
``xarray.open_zarr(corpus, group=f"versions/{v}/similarity")`` works for the versions
present.
"""

from __future__ import annotations

import fcntl
import json
import logging
import os
import time
from contextlib import contextmanager
from pathlib import Path

from ..errors import CorpusError, CorpusIntegrityError, CorpusVersionError
from . import durable
from .integrity import write_stage_manifest, write_version_manifest
from .layout import (
    NEXT,
    POINTER,
    STAGING,
    VERSIONS,
    no_consolidated_warning,
    read_pointer,
    root_attrs,
    version_ids,
)
from .layout import VERSION_ID as _ID
from .store import open_verified, read_corpus_attrs, write_root

__all__ = ["STAGES", "KEEP", "current_version", "list_versions", "version_path",
           "version_attrs", "open_stage", "lease_version", "pointer_problem",
           "staging_path", "stage_complete", "finish_stage", "link_tree", "write_pointer",
           "next_id", "publish", "reconsolidate", "collect_garbage", "collect_versions", "recover",
           "versions_group_problem"]

STAGES = ("pose", "similarity", "transitions", "graph")
KEEP = 2  #: versions kept after a publish (the current one always among them)
log = logging.getLogger(__name__)
SNAPSHOT_KEYS = ("n_frames", "n_intervals", "sessions", "fps", "depth_shape", "texture_shape",
                 "ingest_params", "pixel_mm")


def _corpus(corpus) -> Path:
    corpus = Path(corpus)
    read_corpus_attrs(corpus)  # clear errors for a missing path or a non-corpus
    return corpus


def list_versions(corpus) -> list[str]:
    """Ids of the corpus's published versions, oldest first.

    Raises
    ------
    CorpusError
        Missing path or not a corpus.
    """
    return version_ids(_corpus(corpus))


def pointer_problem(corpus) -> str | None:
    """What is wrong with ``versions/CURRENT`` (None when it names a present version, or
    when there is no version at all)."""
    corpus = Path(corpus)
    ids = version_ids(corpus)
    if not ids:
        return None
    path = corpus / VERSIONS / POINTER
    try:
        raw = path.read_bytes()
    except (FileNotFoundError, NotADirectoryError):
        return f"{path} is missing"
    except IsADirectoryError:
        return f"{path} is a folder"
    try:
        text = raw.decode("utf-8").strip()
    except UnicodeDecodeError:
        return f"{path} holds bytes that are not UTF-8 text"
    if not _ID.match(text):
        return f"{path} holds {text[:40]!r}, not a version id like 'v0001'"
    if text not in ids:
        return f"{path} names {text!r}, which does not exist"
    return None


def _pointer(corpus: Path) -> str | None:
    """The served version: what the pointer names when that version is present, else
    the newest complete version (what the next build's recovery points it at: a
    version folder newer than the pointer was renamed into place complete)."""
    ids = version_ids(corpus)
    v = read_pointer(corpus)
    if v is not None and v in ids:
        return v
    return ids[-1] if ids else None


def current_version(corpus) -> str | None:
    """Id of the current (served) version, or None if the corpus was never built.

    A pointer that is missing, unreadable or names a version that does not exist
    is read as the newest complete version (``vss build`` rewrites it so)."""
    return _pointer(_corpus(corpus))


def version_path(corpus, version: str | None = None) -> Path:
    """Folder of a version (default: the current one).

    Raises
    ------
    CorpusError
        The corpus has no version yet (run ``vss build``).
    CorpusVersionError
        ``version`` does not exist; the message lists the available ones.
    """
    corpus = _corpus(corpus)
    if version is None:
        version = _pointer(corpus)
        if version is None:
            raise CorpusError(f"{corpus}: corpus has no built version (no similarity, "
                              "transitions or unit graph yet); run 'vss build' on it first")
    path = corpus / VERSIONS / str(version)
    if not (_ID.match(str(version)) and (path / "zarr.json").is_file()):
        have = version_ids(corpus)
        raise CorpusVersionError(f"{corpus}: corpus version {version!r} does not exist; "
                                 f"available: {', '.join(have) if have else 'none'}"
                                 + (f" (current: {_pointer(corpus)})" if have else ""))
    return path


def version_attrs(corpus, version: str | None = None) -> dict:
    """A version's attributes: the corpus snapshot it was built from and its build record.

    Returns
    -------
    dict
        ``version``, ``n_frames``, ``n_intervals``, ``sessions``, ``fps``,
        ``depth_shape``, ``texture_shape``, ``ingest_params`` (as in the corpus's root
        attributes), ``fingerprints``, ``params``, ``mode``, ``metric``, ``drift``,
        ``frames_added``, ``build_seconds``, ``created``, ``figures``.

    Raises
    ------
    CorpusError, CorpusVersionError
        As :func:`version_path`.
    """
    path = version_path(corpus, version) / "zarr.json"
    try:
        doc = json.loads(path.read_bytes())
        return dict(doc["attributes"])
    except (ValueError, KeyError, TypeError) as err:
        raise CorpusIntegrityError(
            f"{path}: metadata document of version {path.parent.name} is damaged ({err!r}); "
            f"rebuild without it: vss build --corpus {path.parent.parent.parent} --force"
        ) from None


def open_stage(corpus, stage: str, version: str | None = None):
    """Open one stage of a version (default: the current one) read-only.

    Parameters
    ----------
    corpus : path-like
    stage : {"similarity", "transitions", "graph"}
    version : str, optional

    Returns
    -------
    zarr.Group

    Raises
    ------
    ValueError
        Unknown stage.
    CorpusError, CorpusVersionError
        As :func:`version_path`.
    """
    if stage not in STAGES:
        raise ValueError(f"stage is {stage!r}; expected one of {STAGES}")
    path = version_path(corpus, version) / stage
    return open_verified(corpus, stage=path)

# -- writing (used by vss_core.build, under the corpus lock) --------------------------


def staging_path(corpus) -> Path:
    """Where the next version is assembled: ``<corpus>/.vss-build/next``."""
    return Path(corpus) / STAGING / NEXT


def stage_complete(path: Path, fingerprint: str) -> bool:
    """Whether ``path`` holds a complete stage made for ``fingerprint``.

    A stage is complete once :func:`finish_stage` consolidated it: its group metadata
    holds the fingerprint and the consolidated metadata (written last, in one rename).
    """
    try:
        meta = json.loads((Path(path) / "zarr.json").read_text())
    except (OSError, json.JSONDecodeError):
        return False
    return (meta.get("attributes", {}).get("fingerprint") == fingerprint
            and bool(meta.get("consolidated_metadata")))


def _all_arrays(group):
    for name, arr in group.arrays():
        yield name, arr
    for name, sub in group.groups():
        for sub_name, arr in _all_arrays(sub):
            yield f"{name}/{sub_name}", arr


def finish_stage(path: Path, stamp: dict) -> None:
    """Stamp every array and the group of a stage, then consolidate it (its completion)."""
    import zarr

    with no_consolidated_warning():
        g = zarr.open_group(str(path), mode="r+", use_consolidated=False)
        for _name, arr in _all_arrays(g):
            arr.attrs.update(stamp)
        g.attrs.update(stamp)
        write_stage_manifest(path)  # checksums of every chunk file, before completion
        durable.step(f"complete {path.name}")
        zarr.consolidate_metadata(str(path))


def link_tree(src: Path, dst: Path, *, skip=()) -> int:
    """Hard-link every file below ``src`` into ``dst`` (created); returns the count.

    Parameters
    ----------
    skip : iterable of str
        Top-level entries of ``src`` to leave out.

    Safe because zarr never writes a file in place: a later write to either tree
    replaces its own link by rename.  Temporary ``*.partial`` files are not linked.
    """
    src, dst = Path(src), Path(dst)
    durable.step(f"link {src.name}")
    skip = set(skip)
    n = 0
    for dirpath, dirnames, filenames in os.walk(src):
        rel = Path(dirpath).relative_to(src)
        if rel == Path("."):
            dirnames[:] = [d for d in dirnames if d not in skip]
            filenames = [f for f in filenames if f not in skip]
        (dst / rel).mkdir(parents=True, exist_ok=True)
        for f in filenames:
            if not f.endswith(".partial"):
                os.link(Path(dirpath) / f, dst / rel / f)
                n += 1
    return n


def write_pointer(corpus: Path, version: str) -> None:
    """Point ``versions/CURRENT`` at ``version`` (one durable atomic replace)."""
    durable.write_atomic(Path(corpus) / VERSIONS / POINTER, (version + "\n").encode(),
                         "pointer")


def next_id(corpus: Path) -> str:
    """The id the next published version gets (one more than any present)."""
    ids = version_ids(corpus)
    retired = int(read_corpus_attrs(corpus).get("last_version_id", 0))  # ``vss remove``
    return f"v{max(int(ids[-1][1:]) if ids else 0, retired) + 1:04d}"


def publish(corpus: Path, attrs: dict, version: str) -> str:
    """Publish the staging folder as ``version``: write its attributes, rename, repoint.

    Returns
    -------
    str
        The version id.
    """
    import zarr

    corpus = Path(corpus)
    nxt = staging_path(corpus)
    with no_consolidated_warning():
        g = zarr.open_group(str(nxt), mode="a", zarr_format=3, use_consolidated=False)
        g.attrs.update(attrs | {"version": version, "created": time.strftime("%Y-%m-%d %H:%M:%S")})
    write_version_manifest(nxt)  # the version's own metadata documents, checksummed
    vdir = corpus / VERSIONS
    if not _group_document_ok(vdir):
        vdir.mkdir(exist_ok=True)
        durable.write_atomic(vdir / "zarr.json", _GROUP_DOC, "versions group")
    durable.replace(nxt, vdir / version, "publish")  # the version exists, complete ...
    try:
        reconsolidate(corpus)  # ... the root metadata lists it (xarray's group= finds it) ...
        write_pointer(corpus, version)  # ... and now it serves
    except OSError:
        # not served (a full disk, say): the version goes back to staging, where the
        # next build finds its stages complete, so the build fails as a whole
        try:
            durable.replace(vdir / version, nxt, "unpublish")
            reconsolidate(corpus)
        except OSError:
            pass  # the next build's recovery serves it (a complete version newer than CURRENT)
        raise
    try:
        if collect_garbage(corpus):
            reconsolidate(corpus)
    except OSError as err:  # published and served: the old versions go at the next build
        log.warning("version %s published; removing old versions failed: %s", version, err)
    return version


_GROUP_DOC = json.dumps({"zarr_format": 3, "node_type": "group", "attributes": {}}).encode()


def _group_document_ok(folder: Path) -> bool:
    """Whether ``folder/zarr.json`` is a zarr v3 group document."""
    try:
        doc = json.loads((folder / "zarr.json").read_bytes())
    except (OSError, ValueError):
        return False
    return isinstance(doc, dict) and doc.get("zarr_format") == 3 \
        and doc.get("node_type") == "group"


def versions_group_problem(corpus) -> str | None:
    """What is wrong with ``versions/zarr.json`` (None: fine, or no versions folder)."""
    vdir = Path(corpus) / VERSIONS
    if not vdir.is_dir() or _group_document_ok(vdir):
        return None
    return f"{vdir / 'zarr.json'}: not a zarr group document (missing or damaged)"


def reconsolidate(corpus: Path) -> None:
    """Rewrite the root metadata (same attributes) to list the versions present."""
    write_root(corpus, read_corpus_attrs(corpus))


def _trash(corpus: Path, path: Path) -> None:
    """Remove a folder by first renaming it aside (so it never looks half-deleted)."""
    durable.trash(path, corpus / STAGING / f"trash-{path.name}-{os.getpid()}-"
                  f"{time.monotonic_ns()}", "collect")


def _retired_present(corpus: Path) -> list[str]:
    """Version folders a committed removal retired that are still on disk."""
    retired = (root_attrs(corpus) or {}).get("retired_versions", ())
    return [v for v in retired if (corpus / VERSIONS / v).is_dir()]


def collect_garbage(corpus: Path, keep: int = KEEP) -> list[str]:
    """Remove all but the newest ``keep`` versions (never the current one, never one that
    a reader holds a lease on: :func:`lease_version`; those go at a later publish), and
    the folders of versions a removal retired."""
    corpus = Path(corpus)
    ids = version_ids(corpus)
    cur = _pointer(corpus)
    old = [v for v in ids[:-keep] if v != cur] if keep > 0 else [v for v in ids if v != cur]
    return collect_versions(corpus, old + _retired_present(corpus))


def collect_versions(corpus: Path, ids) -> list[str]:
    """Remove the version folders ``ids`` unless a reader holds them; returns those
    removed."""
    corpus = Path(corpus)
    gone = []
    for v in dict.fromkeys(ids):
        path = corpus / VERSIONS / v
        try:
            fh = open(path / "zarr.json", "rb")
        except FileNotFoundError:
            continue
        try:
            try:
                fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                continue  # a synthesis or an evaluation is reading it
            _trash(corpus, path)
            gone.append(v)
        finally:
            fh.close()
    return gone


@contextmanager
def lease_version(corpus, version: str | None = None):
    """Hold a version for reading: garbage collection never removes it meanwhile.

    A shared ``flock`` on the version's ``zarr.json`` (which is never rewritten once
    published, so a read-only file system or a read-only corpus works too).

    Yields
    ------
    str
        The version id (the current one when ``version`` is None).

    Raises
    ------
    CorpusError, CorpusVersionError
        As :func:`version_path`.
    """
    corpus = _corpus(corpus)
    for _ in range(3):
        path = version_path(corpus, version)
        try:
            fh = open(path / "zarr.json", "rb")
        except FileNotFoundError:
            continue  # collected between resolving and opening: resolve again
        try:
            fcntl.flock(fh, fcntl.LOCK_SH)
            try:
                still = os.stat(path / "zarr.json").st_ino == os.fstat(fh.fileno()).st_ino
            except FileNotFoundError:
                still = False
            if still:
                yield path.name
                return
        finally:
            fh.close()
    raise CorpusVersionError(f"{corpus}: version {version or 'current'} was removed while "
                             "being opened; run the command again")


def recover(corpus: Path) -> None:
    """Tidy what a killed build left (call under the corpus lock, after
    :func:`vss_core.corpus.journal.recover` has settled any corpus transaction; that
    function calls this one).

    A version folder newer than the pointer was renamed into place complete, so the
    build that made it was killed just before repointing: the pointer rolls forward.
    A pointer that is missing, unreadable or names no present version is rewritten
    to the newest version.  Leftovers in the staging area other than ``next`` (which
    a build resumes from) are removed.
    """
    corpus = Path(corpus)
    ids = version_ids(corpus)
    raw = read_pointer(corpus)
    if ids and (raw is None or raw not in ids or int(ids[-1][1:]) > int(raw[1:])):
        # killed before repointing, or a pointer that is missing, empty, not UTF-8 or
        # names a version that does not exist: the newest complete version serves
        write_pointer(corpus, ids[-1])
    if ids or _retired_present(corpus):
        collect_garbage(corpus)
    for tmp in (corpus / VERSIONS).glob(f".{POINTER}.*tmp"):
        durable.unlink(tmp, "tidy pointer")
    staging = corpus / STAGING
    if staging.is_dir():
        for entry in staging.iterdir():
            if entry.name != NEXT:
                durable.rmtree(entry, "tidy staging") if entry.is_dir() \
                    else durable.unlink(entry, "tidy staging")
    if ids:
        try:  # in case a build died between publishing and consolidating
            reconsolidate(corpus)
        except (CorpusIntegrityError, ValueError, KeyError, TypeError):
            pass  # a damaged metadata document: named by the checks that follow
