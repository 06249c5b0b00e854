"""Label coverage: speech in the audio where a session's labels say silence.

A session whose labels cover only part of its frames is a valid session -- the frames
in no interval are silence -- but when its ``audio.wav`` shows speech there, the labels
are incomplete (a label file cut short, a transcript of only the first sentences), and
ingesting would store speaking frames as silence units.  :func:`unlabelled_speech`
finds such stretches; :func:`check_label_coverage` refuses the session, naming them.

Speech is measured by short-time energy: the RMS of 20 ms windows (10 ms hop) is
speech where it is above 5 % (-26 dB) of the loud level (the 95th percentile of the
windows' RMS) and above 4 times (+12 dB) the noise floor (their 5th percentile) -- or a
quarter of the loud level, where that is lower (a session that speaks nearly throughout
has its 5th percentile in speech).  A
labelled-silence stretch holds speech when such windows run on for at least
``min_run_s`` (0.5 s by default: longer than a breath, a lip smack or an aligner's
boundary error, shorter than any spoken word pair).  Silence intervals are shrunk by
50 ms at each end first, so phone boundaries placed a little early or late do not
count.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import LabelError
from .labels import PhoneIntervals
from .phones import SILENCE

__all__ = ["unlabelled_speech", "check_label_coverage", "MIN_RUN_S"]

MIN_RUN_S = 0.5
"""Shortest run of speech energy (seconds) in labelled silence that refuses a session."""
_WIN_S, _HOP_S = 0.020, 0.010
_REL_LOUD, _REL_FLOOR, _CAP_LOUD = 0.05, 4.0, 0.25
_EDGE_S = 0.05
_QUIET = 10 ** (-50 / 20)  # loud level under -50 dBFS: nothing to measure


def _window_rms(x: np.ndarray, rate: int) -> np.ndarray:
    """RMS of ``_WIN_S`` windows every ``_HOP_S`` seconds: (n_windows,) float64."""
    win, hop = max(1, int(round(_WIN_S * rate))), max(1, int(round(_HOP_S * rate)))
    if len(x) < win:
        return np.zeros(0)
    c = np.concatenate([[0.0], np.cumsum(x.astype(np.float64) ** 2)])
    starts = np.arange(0, len(x) - win + 1, hop)
    return np.sqrt(np.maximum(c[starts + win] - c[starts], 0.0) / win)


def _silence_mask(intervals: PhoneIntervals, t: np.ndarray, duration: float) -> np.ndarray:
    """Whether each time ``t`` (n,) lies in labelled silence, 50 ms in from its edges."""
    spans = []
    prev = 0.0
    for a, b, ph in zip(intervals.start, intervals.end, intervals.phone):
        if a > prev:
            spans.append((prev, float(a)))
        if ph == SILENCE:
            spans.append((float(a), float(b)))
        prev = max(prev, float(b))
    if duration > prev:
        spans.append((prev, duration))
    merged = []
    for a, b in spans:  # adjacent silences ("sil" then an unlabelled gap) are one stretch
        if merged and a <= merged[-1][1] + 1e-9:
            merged[-1] = (merged[-1][0], max(merged[-1][1], b))
        else:
            merged.append((a, b))
    mask = np.zeros(t.shape, bool)
    for a, b in merged:
        lo = a + (_EDGE_S if a > 0 else 0.0)
        hi = b - (_EDGE_S if b < duration else 0.0)
        if hi > lo:
            mask |= (t >= lo) & (t < hi)
    return mask


def unlabelled_speech(intervals: PhoneIntervals, samples: np.ndarray, rate: int,
                      duration: float, *, min_run_s: float = MIN_RUN_S
                      ) -> list[tuple[float, float]]:
    """Stretches of speech energy, at least ``min_run_s`` long, in labelled silence.

    Parameters
    ----------
    intervals : PhoneIntervals
        The session's labels; times in no interval are silence.
    samples : (n,) float32
        Mono audio, full scale 1.0.
    rate : int
        Sample rate, Hz.
    duration : float
        The session's length in seconds (its frames over its fps); audio past it is
        not looked at.
    min_run_s : float

    Returns
    -------
    list of (float, float)
        ``(start, end)`` seconds of each stretch, in time order (empty: none).
    """
    rms = _window_rms(np.asarray(samples), int(rate))
    if rms.size == 0:
        return []
    loud = float(np.percentile(rms, 95))
    if loud < _QUIET:
        return []
    floor = float(np.percentile(rms, 5))
    # above the noise floor by 12 dB, but never asking for more than a quarter of the
    # loud level (a session that speaks nearly throughout has its "floor" in speech)
    speech = rms > max(_REL_LOUD * loud, min(_REL_FLOOR * floor, _CAP_LOUD * loud))
    t = np.arange(rms.size) * _HOP_S + _WIN_S / 2  # window centres
    hit = speech & _silence_mask(intervals, t, duration) & (t < duration)
    out = []
    edges = np.flatnonzero(np.diff(np.concatenate([[0], hit.astype(np.int8), [0]])))
    for a, b in zip(edges[::2], edges[1::2]):
        t0, t1 = t[a] - _WIN_S / 2, t[b - 1] + _WIN_S / 2
        if t1 - t0 >= min_run_s:
            out.append((float(t0), float(min(t1, duration))))
    return out


def check_label_coverage(intervals: PhoneIntervals, audio_path, n_frames: int, fps: float,
                         *, session: str = "", min_run_s: float = MIN_RUN_S) -> None:
    """Refuse labels whose silence holds speech in the session's audio.

    Parameters
    ----------
    intervals : PhoneIntervals
    audio_path : path-like
        The session's ``audio.wav``.
    n_frames : int
    fps : float
    session : str, optional
    min_run_s : float

    Raises
    ------
    LabelError
        Naming the label file, the stretches (seconds), how far the labels reach and
        what to do (label them, or accept them as silence with
        ``--accept-unlabelled-speech``).
    AudioError
        An unreadable ``audio.wav``.
    """
    from ..speech.audio import read_audio

    audio = read_audio(Path(audio_path))
    duration = n_frames / fps
    runs = unlabelled_speech(intervals, audio.samples, audio.rate, duration,
                             min_run_s=min_run_s)
    if not runs:
        return
    total = sum(b - a for a, b in runs)
    shown = ", ".join(f"{a:.2f}-{b:.2f} s" for a, b in runs[:5])
    more = f" and {len(runs) - 5} more" if len(runs) > 5 else ""
    spoken = [float(e) for e, p in zip(intervals.end, intervals.phone) if p != SILENCE]
    last = max(spoken, default=0.0)
    reach = (f"the last phone ends at {last:.2f} s of the session's {duration:.2f} s"
             if last < duration - min_run_s else "those times are labelled silence")
    raise LabelError(
        f"{intervals.source}: {Path(audio_path).name} has speech for {total:.1f} s where the labels "
        f"give silence ({shown}{more}; {reach}); expected phone labels wherever the audio "
        "speaks -- label those stretches, or ingest with --accept-unlabelled-speech to "
        "store them as silence", session=session, path=str(intervals.source))
