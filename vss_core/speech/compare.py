"""Comparing two labellings of the same audio: phone error rate and boundary errors.

The speech phones of both (silence left out) are paired by a minimum edit distance
alignment (substitutions, insertions and deletions cost 1).  :func:`phone_error_rate`
is the edit distance over the reference's length; :func:`onset_errors` gives, for each
reference phone paired with a hypothesis phone (same or substituted), how far apart
their starts are -- a phone onset is a boundary both sides agree exists, whatever each
did with the pauses around it.
"""

from __future__ import annotations

import numpy as np

from ..capture.labels import PhoneIntervals
from ..capture.phones import SILENCE

__all__ = ["pair_phones", "phone_error_rate", "onset_errors", "paired_onsets"]


def _speech(iv: PhoneIntervals):
    keep = [k for k, p in enumerate(iv.phone) if p != SILENCE]
    return [iv.phone[k] for k in keep], iv.start[keep], np.array(keep, dtype=np.int64)


def pair_phones(ref, hyp) -> tuple[list[tuple[int, int]], int]:
    """Minimum edit-distance pairing of two phone sequences.

    Parameters
    ----------
    ref, hyp : sequence of str

    Returns
    -------
    pairs : list of (int, int)
        Indices paired (equal or substituted), in order.
    distance : int
        Substitutions + insertions + deletions.
    """
    n, m = len(ref), len(hyp)
    d = np.zeros((n + 1, m + 1), dtype=np.int64)
    d[:, 0] = np.arange(n + 1)
    d[0, :] = np.arange(m + 1)
    for i in range(1, n + 1):
        for j in range(1, m + 1):
            d[i, j] = min(d[i - 1, j] + 1, d[i, j - 1] + 1,
                          d[i - 1, j - 1] + (ref[i - 1] != hyp[j - 1]))
    pairs = []
    i, j = n, m
    while i > 0 and j > 0:
        if d[i, j] == d[i - 1, j - 1] + (ref[i - 1] != hyp[j - 1]):
            pairs.append((i - 1, j - 1))
            i, j = i - 1, j - 1
        elif d[i, j] == d[i - 1, j] + 1:
            i -= 1
        else:
            j -= 1
    return pairs[::-1], int(d[n, m])


def phone_error_rate(ref: PhoneIntervals, hyp: PhoneIntervals) -> float:
    """Edit distance between the speech phones over the number of reference phones."""
    a, _, _ = _speech(ref)
    b, _, _ = _speech(hyp)
    _, dist = pair_phones(a, b)
    return dist / max(len(a), 1)


def paired_onsets(ref: PhoneIntervals, hyp: PhoneIntervals) -> tuple[np.ndarray, np.ndarray]:
    """The paired speech phones and their signed onset differences.

    Returns
    -------
    ref_index : (n_pairs,) int64
        Index into ``ref``'s intervals of each paired reference phone.
    delta : (n_pairs,) float64
        Hypothesis onset minus reference onset, s.
    """
    a, ta, ka = _speech(ref)
    b, tb, _ = _speech(hyp)
    pairs, _ = pair_phones(a, b)
    return (np.array([ka[i] for i, _ in pairs], dtype=np.int64),
            np.array([tb[j] - ta[i] for i, j in pairs], dtype=np.float64))


def onset_errors(ref: PhoneIntervals, hyp: PhoneIntervals) -> np.ndarray:
    """Absolute onset differences (s) of the paired speech phones.

    Returns
    -------
    (n_pairs,) float64
    """
    return np.abs(paired_onsets(ref, hyp)[1])
