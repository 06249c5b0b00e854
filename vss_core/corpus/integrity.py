"""Corpus integrity: checksum manifests, verified reads and ``vss verify``.

zarr reads a missing chunk file as the array's fill value, so a partial copy or an
interrupted sync of a corpus would silently read as zeros (texture) or holes
(depth).  Every chunk file vss commits is therefore listed, with its size and
CRC-32C, in a manifest:

* frame arrays (``depth``, ``texture``, the frame coordinates, the interval table):
  ``<corpus>/.vss-manifest/frames-<generation>.json``, written by each corpus
  transaction just before its commit point (:class:`~vss_core.corpus.journal.CorpusTransaction`;
  ``generation`` is the root attribute it bumps), older generations pruned after;
* every stage of a version: ``<stage>/.vss-manifest.json``, written when the stage is
  finished (:func:`vss_core.corpus.versions.finish_stage`), so a stage hard-linked
  into a later version carries its manifest along.

A manifest is ``{"arrays": {name: {"chunk": frames per chunk or 0}}, "files":
{relative path: [size, crc32c hex]}}``.  A chunk absent from the manifest was never
written (all fill value, which zarr does not store: stage arrays, and frame chunks of
corpora ingested before ingest wrote every chunk); a chunk in it that is missing, of
another size or another checksum is damage.

Metadata documents are covered too: the frame manifest lists each frame array's
``zarr.json``; a stage manifest lists the ``zarr.json`` of every array and group below
the stage; a version's own ``zarr.json`` and its stages' group documents (written
after the stage manifests) are listed in ``<version>/.vss-version.json``
(:func:`write_version_manifest`); the root ``zarr.json`` carries a checksum of itself
(:func:`seal_root`).

:class:`VerifiedStore` reads chunks through a manifest and raises
:class:`~vss_core.errors.CorpusIntegrityError` naming the array, the chunk and the
frames (and sessions) it holds instead of returning fill values.  The checks over
whole corpora (``vss verify``) are in :mod:`vss_core.corpus.verify`.
"""

from __future__ import annotations

import json
import os
from functools import lru_cache
from pathlib import Path

import google_crc32c
from zarr.storage import LocalStore

from ..errors import CorpusIntegrityError
from . import durable
from .layout import (
    JOURNAL_FILES,
    MANIFEST_DIR,
    STAGE_MANIFEST,
    VERSION_MANIFEST,
    chunk_entries,
    no_consolidated_warning,
    root_attrs,
)

__all__ = ["VerifiedStore", "verified_store", "frames_manifest", "manifest_path",
           "prune_manifests", "stage_manifest", "version_manifest", "write_frames_manifest",
           "write_stage_manifest", "write_version_manifest", "seal_root", "root_seal_problem",
           "file_entry", "describe", "verified_group"]

ROOT_SEAL = "vss_root_crc"  #: root attribute: CRC-32C of the rest of the root document


def _crc(data: bytes) -> str:
    return f"{google_crc32c.value(data):08x}"


def file_entry(path: Path) -> list:
    """``[size, crc32c hex]`` of the file at ``path``."""
    data = path.read_bytes()
    return [len(data), _crc(data)]


def _atomic_json(path: Path, obj) -> None:
    durable.write_atomic(path, json.dumps(obj, separators=(",", ":")).encode(), "manifest")


def _canonical(doc: dict) -> bytes:
    return json.dumps(doc, sort_keys=True, separators=(",", ":")).encode()


def seal_root(doc: dict) -> dict:
    """``doc`` (a root ``zarr.json`` document) with :data:`ROOT_SEAL` set to the CRC-32C
    of the rest of it, so that damage to the root document that still parses is found."""
    attrs = {k: v for k, v in doc.get("attributes", {}).items() if k != ROOT_SEAL}
    body = doc | {"attributes": attrs}
    return doc | {"attributes": attrs | {ROOT_SEAL: _crc(_canonical(body))}}


def root_seal_problem(doc: dict) -> str | None:
    """What is wrong with a sealed root document (None: intact, or made before seals)."""
    attrs = doc.get("attributes", {})
    want = attrs.get(ROOT_SEAL)
    if want is None:
        return None
    body = doc | {"attributes": {k: v for k, v in attrs.items() if k != ROOT_SEAL}}
    got = _crc(_canonical(body))
    return None if got == want else f"content checksum {got}, expected {want} (sealed at commit)"


# -- writing -------------------------------------------------------------------------

def manifest_path(corpus: Path, generation: int) -> Path:
    """Where the frame manifest of ``generation`` lies."""
    return Path(corpus) / MANIFEST_DIR / f"frames-{generation:08d}.json"


_manifest_path = manifest_path


def frames_manifest(corpus, generation: int | None = None) -> dict | None:
    """The frame arrays' manifest of a corpus generation (default: the committed one),
    or None for a corpus made before manifests existed."""
    corpus = Path(corpus)
    if generation is None:
        generation = int((root_attrs(corpus) or {}).get("generation", 0))
    return _load(str(_manifest_path(corpus, generation)))


@lru_cache(maxsize=16)
def _load_cached(path: str, mtime_ns: int, size: int) -> dict:
    with open(path) as fh:
        return json.load(fh)


def _load(path: str) -> dict | None:
    try:
        st = os.stat(path)
    except FileNotFoundError:
        return None
    try:
        return _load_cached(path, st.st_mtime_ns, st.st_size)
    except (OSError, json.JSONDecodeError) as err:
        raise CorpusIntegrityError(f"{path}: checksum manifest unreadable ({err}); run "
                                   "'vss verify' and re-ingest from the captures") from None


def write_frames_manifest(corpus, group, first: dict, generation: int,
                          moved_from: int | None = None) -> None:
    """Write the manifest of ``generation``: the previous one with every chunk a
    transaction may have rewritten (index ``>= first[array]``) listed afresh.

    Parameters
    ----------
    corpus : path-like
    group : zarr.Group
        The corpus root, open for writing.
    first : dict of str to int
        Per array, the first chunk index the transaction may have touched.
    generation : int
        The generation being committed.
    moved_from : int, optional
        First frame whose content moved (a removal): readers of an older generation
        must not take those chunks for theirs.
    """
    corpus = Path(corpus)
    prev = frames_manifest(corpus, generation - 1) or {"arrays": {}, "files": {}}
    files = {k: v for k, v in prev["files"].items() if "/c/" in k}
    arrays = {}
    with no_consolidated_warning():
        members = list(group.arrays())
    for name, arr in members:
        dim = arr.metadata.dimension_names[0] if arr.metadata.dimension_names else None
        arrays[name] = {"chunk": int(arr.chunks[0]) if dim == "frame" else 0}
        lo = first.get(name, 0)
        prefix = f"{name}/c/"
        for rel in [k for k in files if k.startswith(prefix)]:
            if int(rel[len(prefix):].split("/")[0]) >= lo:
                del files[rel]
        for f in chunk_entries(corpus / name / "c", lo):
            if not f.name.endswith(".partial"):
                files[str(f.relative_to(corpus))] = file_entry(f)
        files[f"{name}/zarr.json"] = file_entry(corpus / name / "zarr.json")
    moves = list(prev.get("moves", []))
    if moved_from is not None:
        moves.append([generation, int(moved_from)])
    (corpus / MANIFEST_DIR).mkdir(exist_ok=True)
    _atomic_json(_manifest_path(corpus, generation),
                 {"generation": generation, "arrays": arrays, "files": files, "moves": moves})


def prune_manifests(corpus, committed: int) -> None:
    """Remove frame manifests of every generation but ``committed``."""
    d = Path(corpus) / MANIFEST_DIR
    if not d.is_dir():
        return
    keep = _manifest_path(Path(corpus), committed).name
    for p in d.iterdir():
        if p.name != keep:
            durable.unlink(p, "prune manifest")


def write_stage_manifest(stage) -> None:
    """List every chunk file of a finished stage, and the ``zarr.json`` of every array
    and group below it, in ``<stage>/.vss-manifest.json``."""
    stage = Path(stage)
    arrays, files = {}, {}
    for dirpath, dirnames, filenames in os.walk(stage):
        dirnames[:] = [d for d in dirnames if not d.startswith(".")]
        rel_dir = Path(dirpath).relative_to(stage)
        if "c" in rel_dir.parts:
            for f in filenames:
                if not f.endswith(".partial"):
                    p = Path(dirpath) / f
                    files[str(p.relative_to(stage))] = file_entry(p)
        elif "zarr.json" in filenames and rel_dir != Path("."):
            p = Path(dirpath) / "zarr.json"
            files[str(p.relative_to(stage))] = file_entry(p)
            meta = json.loads(p.read_text())
            if meta.get("node_type") == "array":
                arrays[str(rel_dir)] = {"chunk": 0}
    _atomic_json(stage / STAGE_MANIFEST, {"arrays": arrays, "files": files})


def stage_manifest(stage) -> dict | None:
    """The manifest of a finished stage folder (None if it has none)."""
    return _load(str(Path(stage) / STAGE_MANIFEST))


def write_version_manifest(version) -> None:
    """Record the checksums of a version's own ``zarr.json`` and of its stages' group
    documents (written after their stage manifests) in ``<version>/.vss-version.json``."""
    version = Path(version)
    files = {"zarr.json": file_entry(version / "zarr.json")}
    for stage in sorted(p for p in version.iterdir() if p.is_dir() and not p.name.startswith(".")):
        if (stage / "zarr.json").is_file():
            files[f"{stage.name}/zarr.json"] = file_entry(stage / "zarr.json")
    _atomic_json(version / VERSION_MANIFEST, {"arrays": {}, "files": files})


def version_manifest(version) -> dict | None:
    """The metadata manifest of a version folder (None: made before vss kept one)."""
    return _load(str(Path(version) / VERSION_MANIFEST))


# -- reading -------------------------------------------------------------------------

def describe(root: Path, key: str, manifest: dict, sessions) -> str:
    """``array 'texture', chunk 12 (frames 192-207, session 'rig-s001')``, or
    ``metadata document of 'depth'`` for a ``zarr.json``."""
    if "/c/" not in f"/{key}":
        node = str(Path(key).parent)
        return f"metadata document of {'the group' if node == '.' else repr(node)}"
    array, _, rest = key.partition("/c/")
    idx = rest.split("/")
    chunk = manifest["arrays"].get(array, {}).get("chunk", 0)
    what = f"array {array!r}, chunk {'/'.join(idx)}"
    if chunk:
        lo = int(idx[0]) * chunk
        hi = lo + chunk - 1
        what += f" (frames {lo}-{hi}"
        names = [s["name"] for s in sessions or ()
                 if s["frame_start"] <= hi and s["frame_start"] + s["n_frames"] > lo]
        if names:
            what += ", session" + ("s " if len(names) > 1 else " ") + ", ".join(map(repr, names))
        what += ")"
    return what


class VerifiedStore(LocalStore):
    """A read-only zarr ``LocalStore`` that checks every chunk it reads against a
    manifest: a chunk the manifest lists must exist, with its size and CRC-32C.

    Parameters
    ----------
    root : path-like
        The folder the manifest's paths are relative to (the corpus or a stage).
    manifest_file : str
        Where the manifest lies (read lazily, cached per process, so the store
        pickles small for dask workers).
    sessions : list of dict, optional
        Session records, to name the sessions a damaged frame chunk holds.
    checksum : bool
        Also check the CRC-32C of every chunk read (size is always checked).
    """

    def __init__(self, root, manifest_file: str, sessions=None, checksum: bool = True,
                 read_only: bool = True):
        super().__init__(str(root), read_only=read_only)
        self.manifest_file = str(manifest_file)
        self.sessions = [{"name": s["name"], "frame_start": s["frame_start"],
                          "n_frames": s["n_frames"]} for s in sessions or ()]
        self.checksum = checksum

    def with_read_only(self, read_only: bool = False):
        return VerifiedStore(self.root, self.manifest_file, self.sessions, self.checksum,
                             read_only=read_only)

    def __eq__(self, other):
        return (isinstance(other, VerifiedStore) and self.root == other.root
                and self.manifest_file == other.manifest_file)

    def __hash__(self):
        return hash((str(self.root), self.manifest_file))

    def _journalled(self, key: str) -> str | None:
        """While a transaction runs (or after one was killed), the committed bytes of a
        file it may rewrite -- a chunk or a metadata document -- are in its journal (a
        hard link): read those."""
        saved = Path(self.root) / JOURNAL_FILES / key
        return str(saved) if saved.is_file() else None

    async def get(self, key, prototype=None, byte_range=None):
        saved = self._journalled(key)
        if saved is not None:
            try:
                return self._checked(key, await LocalStore(Path(saved).parent, read_only=True)
                                     .get(Path(saved).name, prototype, byte_range), byte_range,
                                     journal=True)
            except CorpusIntegrityError:
                pass  # the transaction finished meanwhile: the live file is the truth
        return self._checked(key, await super().get(key, prototype, byte_range), byte_range)

    def get_sync(self, key, *, prototype=None, byte_range=None):
        saved = self._journalled(key)
        if saved is not None:
            try:
                return self._checked(key, LocalStore(Path(saved).parent, read_only=True)
                                     .get_sync(Path(saved).name, prototype=prototype,
                                               byte_range=byte_range), byte_range,
                                     journal=True)
            except CorpusIntegrityError:
                pass
        return self._checked(key, super().get_sync(key, prototype=prototype,
                                                   byte_range=byte_range), byte_range)

    def get_mapped(self, key: str):
        """Chunk ``key`` as :meth:`get_sync` returns it (checked the same way), but mapped
        into memory instead of copied: a reader that decodes a few frames of a chunk
        touches its pages once, for the checksum (about 4 ms for a 20 MB texture chunk
        against 12 ms read and checked).  None for a chunk never written."""
        saved = self._journalled(key)
        if saved is not None:
            try:
                return self._checked(key, _mapped(Path(saved)), None)
            except CorpusIntegrityError:
                pass  # the transaction finished meanwhile: the live file is the truth
        return self._checked(key, _mapped(Path(self.root) / key), None)

    def _newer_agrees(self, key: str, manifest: dict, data: bytes | None) -> bool:
        """Whether a generation committed after this store's manifest holds exactly
        these bytes for ``key`` without having moved its frames (an append rewrote the
        partial last chunk: the frames a reader of the older generation sees are the
        same)."""
        attrs = root_attrs(Path(self.root))
        mine = manifest.get("generation")
        if attrs is None or mine is None or int(attrs.get("generation", 0)) <= mine:
            return False
        newer = _load(str(_manifest_path(Path(self.root), int(attrs["generation"]))))
        entry = None if newer is None else newer["files"].get(key)
        if entry is None or data is None or len(data) != entry[0] or _crc(data) != entry[1]:
            return False
        array, _, rest = key.partition("/c/")
        chunk = newer["arrays"].get(array, {}).get("chunk", 0)
        hi = (int(rest.split("/")[0]) + 1) * chunk if chunk else float("inf")
        moved = [f for g, f in newer.get("moves", []) if g > mine and f < hi]
        if moved:
            raise CorpusIntegrityError(
                f"{Path(self.root) / key}: the corpus changed while it was being read "
                f"(sessions were removed or replaced from frame {min(moved)} on, generation "
                f"{mine} -> {attrs['generation']}); run the command again")
        return True

    def _checked(self, key: str, buf, byte_range, journal: bool = False):
        """``buf`` if the manifest agrees with it; else a clear error.  ``journal``: the
        bytes came from the journal."""
        if "/c/" not in f"/{key}":
            return self._checked_metadata(key, buf, journal)
        manifest = _load(self.manifest_file)
        entry = None if manifest is None else manifest["files"].get(key)
        if entry is None:
            return buf  # never written (all fill value), or no manifest
        where = f"{Path(self.root) / key}"
        what = describe(Path(self.root), key, manifest, self.sessions)
        if byte_range is None and buf is not None:
            data = buf.as_numpy_array()  # a view of the bytes read: checked without a copy
            if len(data) == entry[0] and (not self.checksum or _crc(data) == entry[1]):
                return buf
            if self._newer_agrees(key, manifest, data):
                return buf
        if buf is None:
            raise CorpusIntegrityError(
                f"{where}: chunk file is missing ({what}); the corpus is damaged - run "
                f"'vss verify --corpus {self._corpus_hint()}' to list every damaged chunk")
        if byte_range is not None:
            return buf
        got = f"{len(data)} bytes" if len(data) != entry[0] else "another checksum"
        raise CorpusIntegrityError(
            f"{where}: chunk file is damaged ({what}): {got}, expected {entry[0]} bytes "
            f"with CRC-32C {entry[1]}; run 'vss verify --corpus {self._corpus_hint()}'")

    def _checked_metadata(self, key: str, buf, journal: bool):
        """A metadata document read from the journal must be the one this store's
        generation committed (else the transaction has committed since and the live file
        is the truth: the caller falls back to it).  Live documents are returned as they
        are (``vss verify`` checks them)."""
        if buf is None or not journal:
            return buf
        manifest = _load(self.manifest_file)
        entry = None if manifest is None else manifest["files"].get(key)
        data = buf.as_numpy_array()
        if entry is not None and len(data) == entry[0] and _crc(data) == entry[1]:
            return buf
        # not a document this generation lists (the root, the commit point, is always
        # read live), or the transaction has committed since: the live file is the truth
        raise CorpusIntegrityError(f"{Path(self.root) / key}: not this generation's metadata")

    def _corpus_hint(self) -> str:
        root = Path(self.root)
        return str(root.parent.parent if root.parent.name == "versions"
                   else next((p for p in [root, *root.parents]
                              if (p / MANIFEST_DIR).is_dir()), root))


def _mapped(path: Path):
    """A zarr CPU buffer over the file at ``path`` mapped read-only, or None when it does
    not exist.  (Chunk files are replaced by rename, never rewritten in place: the
    mapping keeps the bytes it was opened on.)"""
    import mmap

    import numpy as np
    from zarr.core.buffer.cpu import Buffer

    try:
        fh = open(path, "rb")
    except FileNotFoundError:
        return None
    with fh:
        if os.fstat(fh.fileno()).st_size == 0:
            return Buffer.from_bytes(b"")
        view = mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ)
    return Buffer.from_array_like(np.frombuffer(view, np.uint8))


def verified_store(corpus, attrs: dict) -> VerifiedStore | None:
    """A :class:`VerifiedStore` on the corpus generation of ``attrs`` (its root
    attributes); None when that generation has no manifest."""
    corpus = Path(corpus)
    mfile = _manifest_path(corpus, int(attrs.get("generation", 0)))
    return VerifiedStore(corpus, str(mfile), attrs["sessions"]) if mfile.is_file() else None


def verified_group(root, manifest_file, sessions=None, mode: str = "r"):
    """A zarr group at ``root`` read through :class:`VerifiedStore` and the manifest at
    ``manifest_file`` (plain reads when there is no manifest)."""
    import zarr

    with no_consolidated_warning():
        if not Path(manifest_file).is_file():
            return zarr.open_group(str(root), mode=mode, use_consolidated=False)
        store = VerifiedStore(root, str(manifest_file), sessions)
        return zarr.open_group(store, mode=mode, use_consolidated=False)
