"""Captured sentences: the units of leave-one-sentence-out evaluation.

A sentence is a run of speech between pauses (silences of at least ``min_pause_s``),
with the pauses around it.  Resynthesising it from the rest of the corpus, with its
own phone timings, and comparing with what was captured is how vss measures unit
selection (:mod:`vss_core.evaluation.evaluate`) and tunes it
(:mod:`vss_core.evaluation.tuning`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..capture.labels import PhoneIntervals
from ..capture.phones import SILENCE

__all__ = ["Sentence", "find_sentences", "read_intervals", "sentence_target",
           "spread_pick"]


@dataclass(frozen=True)
class Sentence:
    """A captured sentence: interval rows ``i0 .. i1`` (inclusive, with the pauses
    around it) of session ``session`` (index), frames ``frame0 ..`` (corpus)."""

    session: int
    name: str
    i0: int
    i1: int
    start: float
    end: float
    frame0: int
    n_frames: int


def read_intervals(corpus, n: int):
    """The first ``n`` rows of a corpus's interval table: (session, start, end, phone)."""
    import zarr

    from ..corpus.store import no_consolidated_warning

    with no_consolidated_warning():
        root = zarr.open_group(str(corpus), mode="r", use_consolidated=False)
        return (np.asarray(root["interval_session"][:n], dtype=object),
                root["interval_start"][:n], root["interval_end"][:n],
                np.asarray(root["interval_phone"][:n], dtype=object))


def find_sentences(snapshot: dict, intervals, min_pause_s: float = 0.25) -> list[Sentence]:
    """Split every session at its pauses (silences of at least ``min_pause_s``).

    Parameters
    ----------
    snapshot : dict
        Version attributes (``sessions``, ``fps``).
    intervals : tuple
        ``(session, start, end, phone)`` arrays of the interval table.
    min_pause_s : float

    Returns
    -------
    list of Sentence
        Each with its bounding pauses (or the session's ends).
    """
    sess, start, end, phone = intervals
    fps = float(snapshot["fps"])
    out = []
    for k, s in enumerate(snapshot["sessions"]):
        rows = np.flatnonzero(sess == s["name"])
        if not len(rows):
            continue
        pause = [(phone[r] == SILENCE and end[r] - start[r] >= min_pause_s) for r in rows]
        cuts = [j for j, p in enumerate(pause) if p]
        bounds = ([0] if not cuts or cuts[0] != 0 else []) + cuts + \
                 ([len(rows) - 1] if not cuts or cuts[-1] != len(rows) - 1 else [])
        for a, b in zip(bounds, bounds[1:]):
            if b - a < 2:
                continue
            i0, i1 = int(rows[a]), int(rows[b])
            t0, t1 = float(start[i0]), float(end[i1])
            f0 = int(round(t0 * fps))
            nf = min(int(round((t1 - t0) * fps)), int(s["n_frames"]) - f0)
            if nf > 2:
                out.append(Sentence(k, s["name"], i0, i1, t0, t1,
                                    int(s["frame_start"]) + f0, nf))
    return out


def sentence_target(s: Sentence, intervals) -> PhoneIntervals:
    """The phones of a captured sentence with their own timing, from its start."""
    _, st, en, ph = intervals
    return PhoneIntervals(start=st[s.i0:s.i1 + 1] - s.start, end=en[s.i0:s.i1 + 1] - s.start,
                          phone=tuple(ph[s.i0:s.i1 + 1]), label=tuple(ph[s.i0:s.i1 + 1]),
                          source=f"{s.name} {s.start:.2f}-{s.end:.2f} s")


def spread_pick(sentences: list, k: int) -> list:
    """``k`` sentences evenly spread over the list (all of them when fewer)."""
    if not sentences:
        return []
    idx = np.unique(np.linspace(0, len(sentences) - 1, min(k, len(sentences)))
                    .round().astype(int))
    return [sentences[i] for i in idx]
