"""Timed phones from an engine -> :class:`~vss_core.capture.labels.PhoneIntervals`.

Aligner, recogniser and synthesiser each report phones as (start, end, name); the
labels vss stores cover the audio from 0 to its end with no gaps: :func:`cover`
clips the rows to the audio, turns gaps into silence and merges neighbouring silences.
"""

from __future__ import annotations

import numpy as np

from ..capture.labels import PhoneIntervals
from ..capture.phones import SILENCE

__all__ = ["cover"]


def cover(rows, duration: float, source: str) -> PhoneIntervals:
    """Phone intervals covering ``[0, duration]``.

    Parameters
    ----------
    rows : iterable of (float, float, str, str)
        Start (s), end (s), internal symbol and label as the engine wrote it, in time
        order; rows may leave gaps and may reach outside the audio.
    duration : float
        Seconds of audio.
    source : str

    Returns
    -------
    PhoneIntervals
        Sorted, non-overlapping, from 0 to ``duration``; silence labelled ``"sil"``.
    """
    out: list[list] = []

    def add(s, e, sym, label):
        if e <= s + 1e-9:
            return
        if out and sym == SILENCE and out[-1][2] == SILENCE:
            out[-1][1] = e
        else:
            out.append([s, e, sym, "sil" if sym == SILENCE else label])

    t = 0.0
    for s, e, sym, label in rows:
        s, e = min(max(float(s), t), duration), min(float(e), duration)
        if s > t + 1e-9:
            add(t, s, SILENCE, "sil")
        else:  # a gap under a nanosecond is rounding: the row starts where the last ended
            s = t
        add(s, e, sym, label)
        t = out[-1][1] if out else 0.0  # a row too short to keep leaves no gap
    add(t, duration, SILENCE, "sil")
    return PhoneIntervals(start=np.array([r[0] for r in out], dtype=np.float64),
                          end=np.array([r[1] for r in out], dtype=np.float64),
                          phone=tuple(r[2] for r in out), label=tuple(r[3] for r in out),
                          source=source)
