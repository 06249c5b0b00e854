"""Corpus integrity: checksum manifests, verified reads and ``vss verify``.

zarr reads a missing chunk file as the array's fill value, so a partial copy or an
interrupted sync of a corpus would silently read as zeros (texture) or holes
(depth).  Every chunk file vss commits is therefore listed, with its size and
CRC-32C, in a manifest:

* frame arrays (``depth``, ``texture``, the frame coordinates, the interval table):
  ``<corpus>/.vss-manifest/frames-<generation>.json``, written by each corpus
  transaction just before its commit point (:class:`~vss_core.corpus.store.CorpusTransaction`;
  ``generation`` is the root attribute it bumps), older generations pruned after;
* every stage of a version: ``<stage>/.vss-manifest.json``, written when the stage is
  finished (:func:`vss_core.corpus.versions.finish_stage`), so a stage hard-linked
  into a later version carries its manifest along.

A manifest is ``{"arrays": {name: {"chunk": frames per chunk or 0}}, "files":
{relative path: [size, crc32c hex]}}``.  A chunk absent from the manifest was never
written (all fill value, which zarr does not store: stage arrays, and frame chunks of
corpora ingested before ingest wrote every chunk); a chunk in it that is missing, of
another size or another checksum is damage.

* :func:`open_verified` opens a corpus (or one stage) through :class:`VerifiedStore`,
  which raises :class:`~vss_core.errors.CorpusIntegrityError` naming the array, the
  chunk and the frames (and sessions) it holds instead of returning fill values.
* :func:`check_present` is the cheap existence check (one ``stat`` per chunk file)
  that ``build`` and ``synthesize`` run first; :func:`verify` reads and checksums
  everything (``vss verify``).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import google_crc32c
import zarr
from zarr.storage import LocalStore

from ..errors import CorpusIntegrityError
from .store import JOURNAL_FILES

__all__ = ["MANIFEST_DIR", "STAGE_MANIFEST", "VerifyReport", "VerifiedStore", "adopt",
           "check_present",
           "verified_store",
           "frames_manifest", "open_verified", "prune_manifests", "require_intact",
           "stage_manifest", "verify", "write_frames_manifest", "write_stage_manifest"]

MANIFEST_DIR = ".vss-manifest"
STAGE_MANIFEST = ".vss-manifest.json"


def _crc(data: bytes) -> str:
    return f"{google_crc32c.value(data):08x}"


def _file_entry(path: Path) -> list:
    data = path.read_bytes()
    return [len(data), _crc(data)]


def _atomic_json(path: Path, obj) -> None:
    tmp = path.with_name(path.name + f".{os.getpid()}.tmp")
    with open(tmp, "w") as fh:
        json.dump(obj, fh, separators=(",", ":"))
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


# -- writing -------------------------------------------------------------------------

def _manifest_path(corpus: Path, generation: int) -> Path:
    return corpus / MANIFEST_DIR / f"frames-{generation:08d}.json"


def frames_manifest(corpus, generation: int | None = None) -> dict | None:
    """The frame arrays' manifest of a corpus generation (default: the committed one),
    or None for a corpus made before manifests existed."""
    corpus = Path(corpus)
    if generation is None:
        from .store import read_corpus_attrs

        generation = int(read_corpus_attrs(corpus).get("generation", 0))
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
    from .store import _chunk_entries, no_consolidated_warning

    corpus = Path(corpus)
    prev = frames_manifest(corpus, generation - 1) or {"arrays": {}, "files": {}}
    files = dict(prev["files"])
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
        for f in _chunk_entries(corpus / name / "c", lo):
            if not f.name.endswith(".partial"):
                files[str(f.relative_to(corpus))] = _file_entry(f)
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
            p.unlink()


def write_stage_manifest(stage) -> None:
    """List every chunk file of a finished stage in ``<stage>/.vss-manifest.json``."""
    stage = Path(stage)
    arrays, files = {}, {}
    for dirpath, dirnames, filenames in os.walk(stage):
        dirnames[:] = [d for d in dirnames if not d.startswith(".")]
        rel_dir = Path(dirpath).relative_to(stage)
        if "c" in rel_dir.parts:
            for f in filenames:
                if not f.endswith(".partial"):
                    p = Path(dirpath) / f
                    files[str(p.relative_to(stage))] = _file_entry(p)
        elif "zarr.json" in filenames and rel_dir != Path("."):
            meta = json.loads((Path(dirpath) / "zarr.json").read_text())
            if meta.get("node_type") == "array":
                arrays[str(rel_dir)] = {"chunk": 0}
    _atomic_json(stage / STAGE_MANIFEST, {"arrays": arrays, "files": files})


def stage_manifest(stage) -> dict | None:
    """The manifest of a finished stage folder (None if it has none)."""
    return _load(str(Path(stage) / STAGE_MANIFEST))


# -- reading -------------------------------------------------------------------------

def _describe(root: Path, key: str, manifest: dict, sessions) -> str:
    """``array 'texture', chunk 12 (frames 192-207, session 'rig-s001')``."""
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
        """While a transaction runs, the committed bytes of a chunk it may rewrite are
        in its journal (a hard link): read those."""
        if "/c/" not in f"/{key}":
            return None
        saved = Path(self.root) / JOURNAL_FILES / key
        return str(saved) if saved.is_file() else None

    async def get(self, key, prototype=None, byte_range=None):
        saved = self._journalled(key)
        if saved is not None:
            try:
                return self._checked(key, await LocalStore(Path(saved).parent, read_only=True)
                                     .get(Path(saved).name, prototype, byte_range), byte_range)
            except CorpusIntegrityError:
                pass  # the transaction finished meanwhile: the live file is the truth
        return self._checked(key, await super().get(key, prototype, byte_range), byte_range)

    def get_sync(self, key, *, prototype=None, byte_range=None):
        saved = self._journalled(key)
        if saved is not None:
            try:
                return self._checked(key, LocalStore(Path(saved).parent, read_only=True)
                                     .get_sync(Path(saved).name, prototype=prototype,
                                               byte_range=byte_range), byte_range)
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
        from .store import _root_attrs

        attrs = _root_attrs(Path(self.root))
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

    def _checked(self, key: str, buf, byte_range):
        """``buf`` if the manifest agrees with it; else a clear error."""
        if "/c/" not in f"/{key}":
            return buf  # metadata
        manifest = _load(self.manifest_file)
        entry = None if manifest is None else manifest["files"].get(key)
        if entry is None:
            return buf  # never written (all fill value), or no manifest
        where = f"{Path(self.root) / key}"
        what = _describe(Path(self.root), key, manifest, self.sessions)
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


def verified_store(corpus, attrs: dict | None = None) -> VerifiedStore | None:
    """A :class:`VerifiedStore` on a corpus's committed generation (None: no manifest)."""
    from .store import read_corpus_attrs

    corpus = Path(corpus)
    attrs = attrs if attrs is not None else read_corpus_attrs(corpus)
    mfile = _manifest_path(corpus, int(attrs.get("generation", 0)))
    return VerifiedStore(corpus, str(mfile), attrs["sessions"]) if mfile.is_file() else None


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
    from .store import no_consolidated_warning, read_corpus_attrs

    corpus = Path(corpus)
    if stage is not None:
        root = Path(stage)
        mfile = root / STAGE_MANIFEST
        sessions = None
    else:
        attrs = read_corpus_attrs(corpus)
        root = corpus
        mfile = _manifest_path(corpus, int(attrs.get("generation", 0)))
        sessions = attrs["sessions"]
    with no_consolidated_warning():
        if not mfile.is_file():
            return zarr.open_group(str(root), mode=mode, use_consolidated=False)
        store = VerifiedStore(root, str(mfile), sessions)
        return zarr.open_group(store, mode=mode, use_consolidated=False)


# -- checking ------------------------------------------------------------------------

@dataclass
class VerifyReport:
    """What :func:`verify` / :func:`check_present` found.

    Attributes
    ----------
    checked : int
        Chunk files checked.
    problems : list of str
        One line per missing or damaged file (naming array, chunk and frames).
    damaged_sessions : set of str
        Sessions with a damaged frame chunk (re-ingest them with ``--replace``).
    damaged_versions : set of str
        Versions with a damaged stage.
    """

    checked: int = 0
    problems: list = field(default_factory=list)
    damaged_sessions: set = field(default_factory=set)
    damaged_versions: set = field(default_factory=set)

    @property
    def ok(self) -> bool:
        return not self.problems


def _problem(p: Path, size: int, crc: str, full: bool) -> str | None:
    """What is wrong with chunk file ``p`` against its manifest entry (None: nothing)."""
    try:
        st = p.stat()
    except FileNotFoundError:
        return "missing"
    if st.st_size != size:
        return f"{st.st_size} bytes, expected {size}"
    if full and _crc(p.read_bytes()) != crc:
        return f"CRC-32C differs from {crc} recorded at commit"
    return None


def _check(root: Path, manifest: dict, sessions, full: bool, report: VerifyReport,
           label: str, journal: Path | None = None) -> bool:
    """Check the files of ``manifest`` under ``root``.  ``journal``: the folder of a
    transaction's saved files (``.vss-journal/files``): a file a running or killed write
    has rewritten is checked there, as the readers read it (the committed bytes, kept
    by hard link until the transaction commits or is rolled back)."""
    ok = True
    for rel, (size, crc) in manifest["files"].items():
        p = root / rel
        report.checked += 1
        problem = _problem(p, size, crc, full)
        if problem and journal is not None and (journal / rel).is_file():
            problem = _problem(journal / rel, size, crc, full)
        if problem:
            ok = False
            what = _describe(root, rel, manifest, sessions)
            report.problems.append(f"{label}{p}: {problem} ({what})")
            chunk = manifest["arrays"].get(rel.partition("/c/")[0], {}).get("chunk", 0)
            if chunk and sessions:
                lo = int(rel.partition("/c/")[2].split("/")[0]) * chunk
                report.damaged_sessions |= {s["name"] for s in sessions
                                            if s["frame_start"] < lo + chunk
                                            and s["frame_start"] + s["n_frames"] > lo}
    return ok


def _run(corpus, version, full: bool, frames: bool = True) -> VerifyReport:
    from . import versions as vs
    from .store import read_corpus_attrs

    corpus = Path(corpus)
    attrs = read_corpus_attrs(corpus)
    report = VerifyReport()
    if frames:
        manifest = frames_manifest(corpus, int(attrs.get("generation", 0)))
        if manifest is None:
            report.problems.append(
                f"{corpus}: no checksum manifest for generation {attrs.get('generation', 0)} "
                f"(expected {_manifest_path(corpus, int(attrs.get('generation', 0)))}); the "
                "corpus was made by an older vss or the manifest was lost; if its files are "
                f"known good, record their checksums: vss verify --corpus {corpus} --adopt")
        else:
            _check(corpus, manifest, attrs["sessions"], full, report, "",
                   journal=corpus / JOURNAL_FILES)
    if version == "none":
        return report
    ids = vs.list_versions(corpus) if version == "all" else [version]
    for v in ids:
        vpath = vs.version_path(corpus, v)
        stages = sorted(p for p in vpath.iterdir() if p.is_dir() and not p.name.startswith("."))
        if not stages:
            report.problems.append(f"{vpath}: version {v} holds no stage")
            report.damaged_versions.add(v)
        for stage in stages:
            m = stage_manifest(stage)
            if m is None:
                report.problems.append(f"{stage}: stage {stage.name!r} of version {v} has no "
                                       f"checksum manifest ({STAGE_MANIFEST}); made by an "
                                       "older vss? 'vss verify --adopt' records one")
                report.damaged_versions.add(v)
            elif not _check(stage, m, None, full, report, f"version {v}: "):
                report.damaged_versions.add(v)
    return report


def verify(corpus, version: str | None = "all", *, frames: bool = True) -> VerifyReport:
    """Read every committed chunk file and compare size and CRC-32C with the manifests.

    Parameters
    ----------
    corpus : path-like
    version : str, optional
        ``"all"`` (every published version), one version id, or ``"none"``.
    frames : bool
        Check the frame arrays too.

    Returns
    -------
    VerifyReport

    Raises
    ------
    CorpusError, CorpusVersionError
        Not a corpus; the version does not exist.
    """
    return _run(corpus, version, True, frames)


def check_present(corpus, version: str | None = "all", *, frames: bool = True) -> VerifyReport:
    """The cheap check: every chunk file in the manifests exists with its size."""
    return _run(corpus, version, False, frames)


def adopt(corpus) -> list[str]:
    """Record checksum manifests for a corpus made before vss kept them.

    Lists the frame arrays' chunk files for the committed generation and every stage of
    every version that has no manifest, trusting the files as they are now (so run it
    only on a corpus known to be good).  Manifests that exist are left alone.

    Parameters
    ----------
    corpus : path-like

    Returns
    -------
    list of str
        What was recorded (``"frames"``, ``"v0001/graph"`` ...); empty when nothing
        lacked a manifest.

    Raises
    ------
    CorpusError, CorpusLockedError
        Not a corpus; another process writes it.
    """
    from . import versions as vs
    from .store import corpus_lock, read_corpus_attrs

    corpus = Path(corpus)
    done = []
    with corpus_lock(corpus):
        attrs = read_corpus_attrs(corpus)
        gen = int(attrs.get("generation", 0))
        if frames_manifest(corpus, gen) is None:
            group = zarr.open_group(str(corpus), mode="r+")
            write_frames_manifest(corpus, group, {}, gen)
            done.append("frames")
        for v in vs.list_versions(corpus):
            vpath = vs.version_path(corpus, v)
            for stage in sorted(p for p in vpath.iterdir()
                                if p.is_dir() and not p.name.startswith(".")):
                if stage_manifest(stage) is None:
                    write_stage_manifest(stage)
                    done.append(f"{v}/{stage.name}")
    return done


def require_intact(corpus, version: str | None, *, frames: bool = True) -> None:
    """Refuse a corpus that fails :func:`check_present` (frames, and ``version`` if
    given).

    Raises
    ------
    CorpusIntegrityError
        Naming the first missing or damaged files and what to do.
    """
    rep = check_present(corpus, version or "none", frames=frames)
    if rep.ok:
        return
    fix = []
    if rep.damaged_sessions:
        fix.append("restore the corpus from a good copy, or re-ingest the damaged sessions "
                   f"from their captures: vss ingest CAPTURES --corpus {corpus} --replace "
                   + " --replace ".join(sorted(rep.damaged_sessions)))
    if rep.damaged_versions:
        fix.append(f"rebuild without the damaged version: vss build --corpus {corpus} --force")
    if not fix:
        fix.append(f"run 'vss verify --corpus {corpus}' for details")
    shown = "\n  ".join(rep.problems[:5])
    more = f"\n  ... and {len(rep.problems) - 5} more" if len(rep.problems) > 5 else ""
    raise CorpusIntegrityError(f"{corpus}: the corpus is damaged ({len(rep.problems)} chunk "
                               f"file(s) missing or of the wrong size):\n  {shown}{more}\n"
                               + "\n".join(fix))
