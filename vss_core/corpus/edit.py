"""Changing sessions already in a corpus: new labels, removal, re-ingest.

Each change is one :class:`~vss_core.corpus.journal.CorpusTransaction`: it lands whole
or not at all, and a kill leaves the corpus as it was (rolled back by the next
writer).

* **New labels** (:func:`replace_labels`): a corrected label file of a session
  already ingested.  The session's intervals in the interval table and its per-frame
  ``phone`` coordinate are rewritten; its frames stay.  Published versions keep the
  units they were built with until the next ``vss build``.
* **Removal** (:func:`remove_sessions`, ``vss remove``): the frames are *compacted*:
  every later session's frames move down to close the gap, the arrays shrink, and
  the session records, frame coordinates and interval table are rewritten.  Frame
  numbers of the later sessions change, so every published version built on frames
  that moved is retired in the same transaction (a version whose frames all lie
  before the first removed one keeps serving).  With none left, ``synthesize`` asks
  for ``vss build``, which publishes a version without the removed sessions.  The
  cost is a rewrite of every frame after the first removed one, one chunk at a time.
* **Re-ingest** (``vss ingest --replace SESSION``): removal and ingest of the new
  files in one transaction (the session moves to the end of the corpus).
"""

from __future__ import annotations

import numpy as np

from ..errors import CorpusError
from .journal import CorpusTransaction
from .store import read_corpus_attrs

__all__ = ["compact", "remove_sessions", "replace_labels", "write_labels"]

_COORDS = ("session", "time", "source_frame", "phone")
_INTERVALS = ("interval_session", "interval_start", "interval_end", "interval_phone",
              "interval_label")


def _table(tx: CorpusTransaction, names, n: int) -> dict:
    return {k: tx.array(k)[:n] for k in names}


def _write_table(tx: CorpusTransaction, cols: dict, length: int) -> None:
    for k, v in cols.items():
        arr = tx.array(k)
        if arr.shape[0] != length:
            arr.resize((length,))
        if length:
            arr[:length] = v


def compact(tx: CorpusTransaction, names) -> int:
    """Take sessions ``names`` out of the corpus open in ``tx`` (opened with
    ``rewrite_from`` at or below their first frame).  Returns the frames removed."""
    attrs = tx.attrs
    gone = set(names)
    sessions = attrs["sessions"]
    unknown = gone - {s["name"] for s in sessions}
    if unknown:
        raise CorpusError(f"{tx.path}: session(s) {sorted(unknown)} are not in the corpus; "
                          f"it holds {[s['name'] for s in sessions]}")
    n, m = attrs["n_frames"], attrs["n_intervals"]
    keep = np.ones(n, dtype=bool)
    for s in sessions:
        if s["name"] in gone:
            keep[s["frame_start"]:s["frame_start"] + s["n_frames"]] = False
    src = np.flatnonzero(keep)  # new frame i holds old frame src[i]
    first = int(np.argmin(keep)) if not keep.all() else n
    tx.retire_versions(first)
    depth, texture = tx.array("depth"), tx.array("texture")
    chunk = int(depth.chunks[0])
    new_n = len(src)
    for lo in range((first // chunk) * chunk, new_n, chunk):
        hi = min(lo + chunk, new_n)
        a, b = max(lo, first), hi
        if a >= b:
            continue
        idx = src[a:b]  # increasing, >= a: never a frame written already
        runs = np.flatnonzero(np.diff(idx) != 1) + 1
        parts_d, parts_t = [], []
        for part in np.split(idx, runs):
            parts_d.append(depth[int(part[0]):int(part[-1]) + 1])
            parts_t.append(texture[int(part[0]):int(part[-1]) + 1])
        depth[a:b] = np.concatenate(parts_d)
        texture[a:b] = np.concatenate(parts_t)
    depth.resize((new_n, *depth.shape[1:]))
    texture.resize((new_n, *texture.shape[1:]))
    coords = _table(tx, _COORDS, n)
    _write_table(tx, {k: v[src] for k, v in coords.items()}, new_n)
    iv = _table(tx, _INTERVALS, m)
    ikeep = ~np.isin(iv["interval_session"], list(gone))
    _write_table(tx, {k: v[ikeep] for k, v in iv.items()}, int(ikeep.sum()))
    records, f0, i0 = [], 0, 0
    for s in sessions:
        if s["name"] in gone:
            continue
        records.append(s | {"frame_start": f0, "interval_start": i0})
        f0 += s["n_frames"]
        i0 += s.get("n_intervals", int(np.sum(iv["interval_session"][ikeep] == s["name"])))
    tx.attrs = tx.attrs | {"sessions": records, "n_frames": new_n,
                           "n_intervals": int(ikeep.sum())}
    return n - new_n


def remove_sessions(corpus, names, *, wait: bool = False) -> dict:
    """Remove sessions from a corpus (``vss remove``), compacting the frames.

    Parameters
    ----------
    corpus : path-like
    names : iterable of str
        Session folder names, as ``vss info`` lists them.
    wait : bool
        Wait for the corpus lock instead of raising.

    Returns
    -------
    dict
        ``{"removed", "frames_removed", "versions_retired", "n_frames"}``.

    Raises
    ------
    CorpusError
        Not a corpus, or a name that is not in it.
    CorpusLockedError
        Another write holds the corpus, or a version that must be retired is being read.
    """
    names = list(dict.fromkeys(names))
    attrs = read_corpus_attrs(corpus)
    starts = [s["frame_start"] for s in attrs["sessions"] if s["name"] in names]
    start = min(starts) if starts else attrs["n_frames"]
    with CorpusTransaction(corpus, wait=wait, rewrite_from=start) as tx:
        removed = compact(tx, names)
    return {"removed": names, "frames_removed": removed, "versions_retired": tx.retired,
            "n_frames": tx.attrs["n_frames"]}


def write_labels(tx: CorpusTransaction, name: str, intervals, record: dict) -> None:
    """Replace session ``name``'s intervals and per-frame phones inside ``tx``."""
    attrs = tx.attrs
    sessions = attrs["sessions"]
    k = next((i for i, s in enumerate(sessions) if s["name"] == name), None)
    if k is None:
        raise CorpusError(f"{tx.path}: session {name!r} is not in the corpus")
    s = sessions[k]
    m = attrs["n_intervals"]
    iv = _table(tx, _INTERVALS, m)
    mine = iv["interval_session"] == name
    pos = int(np.argmax(mine)) if mine.any() else int(s.get("interval_start", m))
    new = {"interval_session": np.full(len(intervals), name, dtype=object),
           "interval_start": intervals.start, "interval_end": intervals.end,
           "interval_phone": np.asarray(intervals.phone, dtype=object),
           "interval_label": np.asarray(intervals.label, dtype=object)}
    cols = {}
    for key, v in iv.items():
        rest = v[~mine]
        cols[key] = np.concatenate([rest[:pos], np.asarray(new[key], dtype=v.dtype),
                                    rest[pos:]])
    new_m = len(cols["interval_session"])
    _write_table(tx, cols, new_m)
    f0, n = s["frame_start"], s["n_frames"]
    tx.array("phone")[f0:f0 + n] = intervals.frame_phones(n, s["fps"])
    shift = len(intervals) - int(mine.sum())
    records = []
    for i, r in enumerate(sessions):
        if i == k:
            r = r | record | {"n_intervals": len(intervals), "interval_start": pos}
        elif r.get("interval_start", 0) > pos:
            r = r | {"interval_start": r["interval_start"] + shift}
        records.append(r)
    tx.attrs = attrs | {"sessions": records, "n_intervals": new_m}


def replace_labels(corpus, name: str, intervals, record: dict, *, wait: bool = False) -> None:
    """Replace one session's labels (intervals and per-frame phones); frames stay.

    Parameters
    ----------
    corpus : path-like
    name : str
    intervals : PhoneIntervals
        Checked against the session's frames already
        (:func:`vss_core.capture.session.read_session_labels`).
    record : dict
        Session-record fields that change (``labels``, ``labels_fingerprint``,
        ``fingerprint``, ...).
    """
    with CorpusTransaction(corpus, wait=wait) as tx:
        write_labels(tx, name, intervals, record)
