"""A session's phone labels as stored in the corpus: reading them back and exporting them.

Ingest stores every session's intervals in the interval table (``interval_*`` arrays)
and, in the session record, where they came from: ``labels_source`` is ``"file"``
(the session's ``phones.TextGrid``/``.lab``) or ``"aligned"`` (its ``transcript.txt``
force-aligned to its ``audio.wav`` at ingest, with ``aligner`` naming the aligner).
:func:`export_labels` writes them as a Praat TextGrid for hand correction
(``vss labels export``).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import zarr

from ..capture.labels import PhoneIntervals, write_textgrid
from ..capture.session import normalised_name
from ..errors import CorpusError
from .store import no_consolidated_warning, read_corpus_attrs

__all__ = ["session_record", "session_labels", "export_labels"]


def session_record(corpus, session: str) -> dict:
    """The stored record of one session.

    Raises
    ------
    CorpusError
        No such session (the message lists the sessions there are).
    """
    sessions = read_corpus_attrs(corpus)["sessions"]
    want = normalised_name(session)  # NFC: 'café' typed or stored either way is one name
    for rec in sessions:
        if normalised_name(rec["name"]) == want:
            return rec
    names = [s["name"] for s in sessions]
    raise CorpusError(f"{corpus}: no session {session!r} in the corpus; it holds "
                      f"{names[:20]}{' ...' if len(names) > 20 else ''}")


def session_labels(corpus, session: str) -> PhoneIntervals:
    """The stored phone intervals of one session (internal symbols, stored labels).

    Returns
    -------
    PhoneIntervals
        ``source`` says where they came from.
    """
    rec = session_record(corpus, session)
    i0, m = int(rec["interval_start"]), int(rec["n_intervals"])
    with no_consolidated_warning():
        root = zarr.open_group(str(corpus), mode="r", use_consolidated=False)
        start = np.asarray(root["interval_start"][i0:i0 + m], dtype=np.float64)
        end = np.asarray(root["interval_end"][i0:i0 + m], dtype=np.float64)
        phone = tuple(str(p) for p in root["interval_phone"][i0:i0 + m])
        label = tuple(str(p) for p in root["interval_label"][i0:i0 + m])
    how = rec.get("labels_source", "file")
    origin = f"aligned by {rec['aligner']}" if how == "aligned" else rec.get("labels", "")
    return PhoneIntervals(start=start, end=end, phone=phone, label=label,
                          source=f"{corpus} session {session!r} ({origin})")


def export_labels(corpus, session: str, out, *, overwrite: bool = False) -> dict:
    """Write a session's stored labels as a TextGrid (tier ``phones``).

    The labels are spelt in the session's phone set (``session.json``'s ``phone_set``),
    so the file can be dropped into the session folder as ``phones.TextGrid``; the grid
    spans the session's frames.

    Parameters
    ----------
    corpus : path-like
    session : str
    out : path-like
    overwrite : bool

    Returns
    -------
    dict
        The session's record.

    Raises
    ------
    CorpusError
        No such corpus or session, or ``out`` exists (without ``overwrite``).
    """
    out = Path(out)
    if out.exists() and not overwrite:
        raise CorpusError(f"{out}: file exists; pass --overwrite to replace it, or name "
                          "another file")
    rec = session_record(corpus, session)
    iv = session_labels(corpus, session)
    tmp = out.parent / f".{out.name}.tmp-{os.getpid()}"
    try:
        write_textgrid(tmp, list(zip(iv.start, iv.end, iv.phone)),
                       rec.get("phone_set", "arpabet"),
                       duration=max(rec["n_frames"] / rec["fps"], iv.last_end))
        os.replace(tmp, out)
    finally:
        tmp.unlink(missing_ok=True)
    return rec
