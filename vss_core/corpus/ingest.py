"""Ingest: decode capture sessions in parallel and append them to a corpus store.

Each new session is validated (:func:`vss_core.capture.session.open_session`; a session
with ``audio.wav`` and ``transcript.txt`` but no label file is labelled by forced
alignment, :func:`vss_core.speech.align.label_capture`), then its
frames are decoded by dask tasks, one task per zarr chunk of frames, each writing
its own chunk region (tasks never share a chunk, so parallel writes are safe), so no
more than ``workers x frames_per_chunk`` frames are in memory at once.  Every
session is one :class:`~vss_core.corpus.journal.CorpusTransaction`: it lands whole or not at
all.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..capture.coverage import check_label_coverage
from ..capture.session import discover_sessions, normalised_name, open_session
from ..compute import run_tasks
from ..errors import CorpusError, CorpusLockedError, IngestError, VSSError, storage_error
from ..progress import Progress
from ..speech.align import label_capture
from .journal import CorpusTransaction, recover
from .layout import JOURNAL
from .store import corpus_lock, is_corpus, read_corpus_attrs

__all__ = ["IngestReport", "ingest", "ingest_session"]

log = logging.getLogger(__name__)


@dataclass
class IngestReport:
    """What an ingest did.

    Attributes
    ----------
    added : list of str
        Sessions appended, in order.
    skipped : list of str
        Sessions already in the corpus (unchanged).
    changed : list of str
        Sessions already in the corpus whose frames differ from what was ingested
        (left as ingested; a warning is logged; ``replace=`` re-ingests them).
    relabelled : list of str
        Sessions whose labels changed: their labels were replaced, frames kept.
    replaced : list of str
        Sessions re-ingested on request (``replace=``).
    failed : dict of str to Exception
        Sessions rejected, with the error.
    frames_added : int
    seconds : float
    stopped : Exception or None
        A file-system fault (no space, read-only ...) that stopped the ingest early;
        the sessions before it landed.
    """

    added: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    changed: list[str] = field(default_factory=list)
    relabelled: list[str] = field(default_factory=list)
    replaced: list[str] = field(default_factory=list)
    failed: dict[str, Exception] = field(default_factory=dict)
    frames_added: int = 0
    seconds: float = 0.0
    stopped: Exception | None = None

    @property
    def fps(self) -> float:
        """Frames ingested per second of wall time."""
        return self.frames_added / self.seconds if self.seconds else 0.0


class _AlreadyIngested(Exception):
    """Raised inside a transaction to leave it untouched (rolled back, nothing written)."""


def _write_block(source, lo: int, hi: int, depth_arr, texture_arr, offset: int,
                 texture_dtype: str) -> int:
    """Read frames ``lo:hi`` of a frame source and write them at ``offset + lo``."""
    depth, texture = source.read_frames(lo, hi, texture_dtype)
    depth_arr[offset + lo: offset + hi] = depth
    texture_arr[offset + lo: offset + hi] = texture
    return hi - lo


def _aligned_blocks(offset: int, n: int, chunk: int) -> list[tuple[int, int]]:
    """Session-relative frame ranges whose corpus positions cover whole chunks.

    The first block ends at the first chunk boundary after ``offset``; the others
    are one chunk each, so no two blocks write into the same chunk.
    """
    edges = [0]
    first = (-offset) % chunk or chunk
    pos = min(first, n)
    while pos < n:
        edges.append(pos)
        pos += chunk
    edges.append(n)
    return list(zip(edges[:-1], edges[1:]))


def ingest_session(tx: CorpusTransaction, session, *,
                   progress: Callable[[Progress], None] | None = None,
                   num_workers: int | None = None) -> None:
    """Append one validated session inside an open transaction.

    Parameters
    ----------
    tx : CorpusTransaction
    session : CaptureSession or another frame source
        Anything with ``name``, ``fps``, ``n_frames``, ``depth_shape``,
        ``texture_shape``, ``intervals`` (:class:`~vss_core.capture.labels.PhoneIntervals`),
        ``record()`` and ``read_frames(lo, hi, texture_dtype)``; the synthetic rig's
        direct mode passes its own.
    progress : callable, optional
        Receives :class:`~vss_core.progress.Progress` in frames.
    num_workers : int, optional
        Local decode threads.
    """
    tx.check_compatible(session.fps, session.depth_shape, session.texture_shape,
                        session=session.name, pitch=getattr(session, "pixel_mm", None))
    n = session.n_frames
    iv = session.intervals
    f0, i0 = tx.grow(n, len(iv))
    depth_arr, texture_arr = tx.array("depth"), tx.array("texture")
    chunk = depth_arr.chunks[0]
    tdtype = str(texture_arr.dtype)
    blocks = _aligned_blocks(f0, n, chunk)
    run_tasks(_write_block, [(session, lo, hi, depth_arr, texture_arr, f0, tdtype)
                             for lo, hi in blocks],
              [hi - lo for lo, hi in blocks], stage=f"ingest {session.name}",
              progress=progress, num_workers=num_workers)

    fps = session.fps
    frames = np.arange(n)
    tx.array("session")[f0:f0 + n] = np.full(n, session.name, dtype=object)
    tx.array("time")[f0:f0 + n] = frames / fps
    tx.array("source_frame")[f0:f0 + n] = frames.astype(np.int32)
    tx.array("phone")[f0:f0 + n] = iv.frame_phones(n, fps)
    m = len(iv)
    if m:
        tx.array("interval_session")[i0:i0 + m] = np.full(m, session.name, dtype=object)
        tx.array("interval_start")[i0:i0 + m] = iv.start
        tx.array("interval_end")[i0:i0 + m] = iv.end
        tx.array("interval_phone")[i0:i0 + m] = np.asarray(iv.phone, dtype=object)
        tx.array("interval_label")[i0:i0 + m] = np.asarray(iv.label, dtype=object)
    record = session.record() | {"frame_start": f0, "interval_start": i0,
                                 "n_intervals": m}
    tx.add_session(record, n, m)


def _check_coverage(session, accept: bool) -> None:
    """Refuse (unless ``accept``) labels whose silence holds speech in ``audio.wav``."""
    if accept or session.audio is None or session.intervals is None:
        return
    check_label_coverage(session.intervals, session.path / session.audio["path"],
                         session.n_frames, session.fps, session=session.name)


def ingest(captures, corpus, params=None, *,
           progress: Callable[[Progress], None] | None = None,
           num_workers: int | None = None, raise_on_failure: bool = True,
           replace=(), accept_unlabelled_speech: bool = False) -> IngestReport:
    """Append every session under ``captures`` that the corpus does not hold yet.

    Sessions are taken in name order, each in its own transaction: a bad session is
    reported and leaves the corpus untouched while the good ones land.  Re-running
    on the same captures changes nothing.  A session already in the corpus is checked
    by its fingerprints alone (file names and sizes, label bytes; no EXR header read):

    * same frames, new labels (a corrected ``phones.TextGrid``): its labels are
      replaced in the corpus (interval table and per-frame phones), frames kept;
    * frames changed: left as ingested, reported in ``changed`` -- unless it is named
      in ``replace``, then it is removed and ingested afresh in one transaction.

    Parameters
    ----------
    captures : path-like
        A folder of session folders (or one session folder).
    corpus : path-like
        The corpus store; created by the first good session.
    params : IngestParams, optional
        Store layout for a new corpus (an existing corpus keeps its own).
    progress : callable, optional
    num_workers : int, optional
    raise_on_failure : bool
        Raise :class:`IngestError` at the end if any session was rejected.
    replace : iterable of str
        Sessions to re-ingest from their files even though the corpus holds them.
    accept_unlabelled_speech : bool
        Take sessions whose ``audio.wav`` shows speech where their labels give silence
        (:func:`vss_core.capture.coverage.check_label_coverage`), storing those frames
        as silence; by default such a session is refused, naming the stretches.

    Session names are compared in Unicode NFC
    (:func:`vss_core.capture.session.normalised_name`): a folder named ``café`` in NFD
    is the session ``café`` an NFC folder would be.

    Returns
    -------
    IngestReport
    """
    import time

    from ..capture.session import combined_fingerprint, read_session_labels, session_fingerprints
    from ..params import IngestParams
    from .edit import compact, write_labels

    params = params or IngestParams()
    corpus = Path(corpus).absolute()
    replace = {normalised_name(r) for r in replace}
    if corpus.exists() and not is_corpus(corpus) and not (corpus / JOURNAL).exists():
        if (corpus / "zarr.json").is_file():
            read_corpus_attrs(corpus)  # a damaged root document: named there
        entries = [p.name for p in corpus.iterdir() if not p.name.startswith(".vss-")]
        if entries:
            raise CorpusError(f"{corpus}: exists and is not a vss corpus (holds "
                              f"{entries[:5]}); expected a corpus or a new folder")
    if (corpus / JOURNAL).exists():  # a write died here: undo or finish it first
        with corpus_lock(corpus):
            recover(corpus)
    report = IngestReport()
    t0 = time.perf_counter()
    known = {}
    if is_corpus(corpus):
        known = {normalised_name(s["name"]): s for s in read_corpus_attrs(corpus)["sessions"]}
    folders = discover_sessions(captures)
    missing = replace - {normalised_name(f) for f in folders}
    for name in sorted(missing):
        report.failed[name] = CorpusError(f"--replace {name}: no session folder {name!r} "
                                          f"in {captures}")
    for folder in folders:
        name = normalised_name(folder)
        try:
            shapes = {}
            if is_corpus(corpus):
                a = read_corpus_attrs(corpus)
                shapes = {"depth_shape": a["depth_shape"], "texture_shape": a["texture_shape"]}
            old = known.get(name)
            if old is not None and name not in replace:
                fps = session_fingerprints(folder)
                frames_same = fps is not None and fps[0] == old.get("frames_fingerprint")
                labels_same = fps is not None and fps[1] == old.get("labels_fingerprint")
                if "frames_fingerprint" not in old:  # a record from before the split
                    frames_same = labels_same = fps is not None and \
                        open_session(folder, **shapes).fingerprint == old["fingerprint"]
                if frames_same and labels_same:
                    report.skipped.append(name)
                elif frames_same:
                    intervals, rec = read_session_labels(folder, old["n_frames"], old["fps"],
                                                      labeller=label_capture)
                    if not accept_unlabelled_speech and (folder / "audio.wav").is_file():
                        check_label_coverage(intervals, folder / "audio.wav", old["n_frames"],
                                             old["fps"], session=name)
                    rec["fingerprint"] = combined_fingerprint(fps[0], fps[1])
                    with CorpusTransaction(corpus) as tx:
                        write_labels(tx, old["name"], intervals, rec)
                    known[name] = next(s for s in tx.attrs["sessions"]
                                       if s["name"] == old["name"])
                    report.relabelled.append(name)
                else:
                    log.warning("session %r is in the corpus but its frames changed since it "
                                "was ingested; left as ingested (re-ingest it with "
                                "--replace %s)", name, name)
                    report.changed.append(name)
                continue
            session = open_session(folder, **shapes, labeller=label_capture)
            _check_coverage(session, accept_unlabelled_speech)
            if session.pixel_mm_default:
                log.warning("session %r: session.json gives no pixel_mm; using the default "
                            "%s mm per depth pixel (rows, cols)", name, list(session.pixel_mm))
            create = {"fps": session.fps, "depth_shape": session.depth_shape,
                      "texture_shape": session.texture_shape, "params": params,
                      "pixel_mm": session.pixel_mm}
            start = old["frame_start"] if old is not None else None
            try:
                with CorpusTransaction(corpus, create=create, rewrite_from=start) as tx:
                    here = {normalised_name(s["name"]): s["name"]
                            for s in tx.attrs.get("sessions", [])}
                    if old is None and name in here:
                        raise _AlreadyIngested  # another ingest landed it meanwhile
                    if old is not None and name in here:
                        compact(tx, [here[name]])
                    ingest_session(tx, session, progress=progress, num_workers=num_workers)
            except _AlreadyIngested:
                report.skipped.append(name)
                continue
            known[name] = tx.attrs["sessions"][-1]
            (report.replaced if old is not None else report.added).append(name)
            report.frames_added += session.n_frames
        except CorpusLockedError:
            raise  # not this session's fault: the whole ingest waits or refuses
        except VSSError as err:
            log.info("rejected: %s", err)
            report.failed[name] = err
        except OSError as err:  # the file system, not the session: stop here
            report.failed[name] = storage_error(err, f"ingesting session {name!r}", corpus)
            report.stopped = report.failed[name]
            break
    report.seconds = time.perf_counter() - t0
    if report.failed and raise_on_failure:
        err = IngestError(report.failed)
        err.report = report
        raise err
    return report
