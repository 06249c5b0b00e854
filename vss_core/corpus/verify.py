"""Checking a whole corpus against its manifests: ``vss verify``, the cheap presence
check that ``build`` and ``synthesize`` run first, and adopting corpora made before
manifests existed.

What is checked (:mod:`vss_core.corpus.integrity` describes the manifests):

* the root ``zarr.json``: that it parses and that its seal matches;
* the frame arrays: every chunk file and every array's ``zarr.json`` in the committed
  generation's manifest (a file that a running or killed write replaced is checked in
  the journal, where readers read it);
* ``versions/zarr.json``: a zarr group document;
* every version: its own ``zarr.json`` and its stages' group documents
  (``.vss-version.json``), every chunk file and metadata document of each stage (the
  stage manifests).

Metadata documents are small: they are checksummed by the cheap check too.  Chunk
files are checksummed only by the full one (:func:`verify`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import zarr

from ..errors import CorpusIntegrityError, CorpusVersionError
from . import versions as vs
from .integrity import (
    _crc,
    describe,
    frames_manifest,
    manifest_path,
    stage_manifest,
    version_manifest,
    write_frames_manifest,
    write_stage_manifest,
    write_version_manifest,
)
from .layout import JOURNAL_FILES, STAGE_MANIFEST, VERSION_MANIFEST, corpus_lock
from .store import read_corpus_attrs

__all__ = ["VerifyReport", "verify", "check_present", "require_intact", "adopt",
           "damaged_versions"]


@dataclass
class VerifyReport:
    """What :func:`verify` / :func:`check_present` found.

    Attributes
    ----------
    checked : int
        Files checked (chunk files and metadata documents).
    problems : list of str
        One line per missing or damaged file (naming the file, and for a chunk its
        array, chunk and frames).
    damaged_sessions : set of str
        Sessions with a damaged frame chunk (re-ingest them with ``--replace``).
    damaged_versions : set of str
        Versions with a damaged stage or metadata document.
    damaged_frames_metadata : bool
        A frame array's metadata document (or the root's) is damaged.
    """

    checked: int = 0
    problems: list = field(default_factory=list)
    damaged_sessions: set = field(default_factory=set)
    damaged_versions: set = field(default_factory=set)
    damaged_frames_metadata: bool = False

    @property
    def ok(self) -> bool:
        return not self.problems


def _problem(p: Path, size: int, crc: str, full: bool) -> str | None:
    """What is wrong with file ``p`` against its manifest entry (None: nothing)."""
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
        meta = "/c/" not in f"/{rel}"
        report.checked += 1
        problem = _problem(p, size, crc, full or meta)
        if problem and journal is not None and (journal / rel).is_file():
            problem = _problem(journal / rel, size, crc, full or meta)
        if not problem:
            continue
        ok = False
        report.problems.append(f"{label}{p}: {problem} ({describe(root, rel, manifest, sessions)})")
        if meta:
            report.damaged_frames_metadata |= sessions is not None
            continue
        chunk = manifest["arrays"].get(rel.partition("/c/")[0], {}).get("chunk", 0)
        if chunk and sessions:
            lo = int(rel.partition("/c/")[2].split("/")[0]) * chunk
            report.damaged_sessions |= {s["name"] for s in sessions
                                        if s["frame_start"] < lo + chunk
                                        and s["frame_start"] + s["n_frames"] > lo}
    return ok


def _check_version(corpus: Path, v: str, full: bool, report: VerifyReport) -> None:
    vpath = corpus / vs.VERSIONS / v
    label = f"version {v}: "
    vm = version_manifest(vpath)
    if vm is not None and not _check(vpath, vm, None, full, report, label):
        report.damaged_versions.add(v)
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
        elif not _check(stage, m, None, full, report, label):
            report.damaged_versions.add(v)


def _run(corpus, version, full: bool, frames: bool = True) -> VerifyReport:
    corpus = Path(corpus)
    attrs = read_corpus_attrs(corpus)  # a damaged root document is named there
    report = VerifyReport()
    if frames:
        gen = int(attrs.get("generation", 0))
        manifest = frames_manifest(corpus, gen)
        if manifest is None:
            report.problems.append(
                f"{corpus}: no checksum manifest for generation {gen} (expected "
                f"{manifest_path(corpus, gen)}); the corpus was made by an older vss or the "
                "manifest was lost; if its files are known good, record their checksums: "
                f"vss verify --corpus {corpus} --adopt")
        else:
            _check(corpus, manifest, attrs["sessions"], full, report, "",
                   journal=corpus / JOURNAL_FILES)
    if version == "none":
        return report
    problem = vs.versions_group_problem(corpus)
    if problem:
        report.problems.append(problem + f"; 'vss build --corpus {corpus}' rewrites it")
    ids = vs.list_versions(corpus) if version == "all" else [version]
    for v in ids:
        if version != "all":
            vs.version_path(corpus, v)  # CorpusVersionError for one that does not exist
        try:
            with vs.lease_version(corpus, v):  # no garbage collection while it is read
                _check_version(corpus, v, full, report)
        except CorpusVersionError:
            if version != "all":
                raise
            # collected by a build meanwhile: no longer published, nothing to check
    return report


def verify(corpus, version: str | None = "all", *, frames: bool = True) -> VerifyReport:
    """Read every committed file and compare size and CRC-32C with the manifests.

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
        Not a corpus (or its root document is damaged); the version does not exist.
    """
    return _run(corpus, version, True, frames)


def check_present(corpus, version: str | None = "all", *, frames: bool = True) -> VerifyReport:
    """The cheap check: every chunk file in the manifests exists with its size, and
    every metadata document has its checksum."""
    return _run(corpus, version, False, frames)


def adopt(corpus) -> list[str]:
    """Record checksum manifests for a corpus made before vss kept them.

    Lists the frame arrays' files for the committed generation and every stage and
    version that has no manifest, trusting the files as they are now (so run it only on
    a corpus known to be good).  Manifests that exist are left alone.

    Parameters
    ----------
    corpus : path-like

    Returns
    -------
    list of str
        What was recorded (``"frames"``, ``"v0001/graph"``, ``"v0001"`` ...); empty when
        nothing lacked a manifest.

    Raises
    ------
    CorpusError, CorpusLockedError
        Not a corpus; another process writes it.
    """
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
            if not (vpath / VERSION_MANIFEST).is_file():
                write_version_manifest(vpath)
                done.append(v)
    return done


def require_intact(corpus, version: str | None, *, frames: bool = True,
                   full: bool = False) -> None:
    """Refuse a corpus that fails :func:`check_present` (or :func:`verify` with
    ``full``): the frames, and ``version`` if given.

    Raises
    ------
    CorpusIntegrityError
        Naming the first missing or damaged files and what to do.
    """
    rep = _run(corpus, version or "none", full, frames)
    if rep.ok:
        return
    fix = []
    if rep.damaged_sessions:
        fix.append("restore the corpus from a good copy, or re-ingest the damaged sessions "
                   f"from their captures: vss ingest CAPTURES --corpus {corpus} --replace "
                   + " --replace ".join(sorted(rep.damaged_sessions)))
    if rep.damaged_frames_metadata:
        fix.append("a frame array's metadata document is damaged: restore the corpus from a "
                   "good copy, or ingest its captures into a new corpus")
    if rep.damaged_versions:
        fix.append(f"rebuild without the damaged version: vss build --corpus {corpus} --force")
    if not fix:
        fix.append(f"run 'vss verify --corpus {corpus}' for details")
    shown = "\n  ".join(rep.problems[:5])
    more = f"\n  ... and {len(rep.problems) - 5} more" if len(rep.problems) > 5 else ""
    raise CorpusIntegrityError(f"{corpus}: the corpus is damaged ({len(rep.problems)} "
                               f"file(s) missing or damaged):\n  {shown}{more}\n"
                               + "\n".join(fix))


def damaged_versions(corpus) -> dict[str, list[str]]:
    """Versions that fail the full check, each with its problems (what ``vss build
    --force`` removes before it builds)."""
    out: dict[str, list[str]] = {}
    for v in vs.list_versions(corpus):
        rep = VerifyReport()
        try:
            with vs.lease_version(corpus, v):
                _check_version(Path(corpus), v, True, rep)
        except CorpusVersionError:
            continue
        if rep.problems:
            out[v] = rep.problems
    return out

