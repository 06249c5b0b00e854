"""The transition matrix computed where it is read, never stored.

The unit graph reads ``P`` only in the windows its stitches can use: the offset frames
of a unit (its rows) against the onset frames of every other unit (the columns), block
by block (:mod:`vss_core.graph.sparse`).  :class:`TransitionWindows` stands in for the
stored ``(F, F)`` array there: indexing it with two slices computes that block from the
frames' coordinates ``y`` (``(F, K)`` float32, K = 10: tiny, and what travels to a
dask worker with the task), with :func:`~vss_core.similarity.transitions.transition_block`
-- the function that fills the stored matrix, so a window holds the stored values.  The
windows of all units tile the frames (a unit's offset is the next unit's onset), so
together they are almost every pair of frames: what is saved is the ``(F, F)`` array
on disk (1.3 GB at 18,000 frames) and its write and read, not the arithmetic.

For the build's picture of ``P`` (:func:`point_thumbnail`) a point sample at the
thumbnail's pixels stands in for the mean-pooled thumbnail of the stored matrix.
"""

from __future__ import annotations

import numpy as np

from .transitions import _cdist, session_ids, transition_block

__all__ = ["TransitionWindows", "transition_source", "point_thumbnail", "transition_at"]


class TransitionWindows:
    """``P`` as an array-like whose blocks are computed when indexed.

    Parameters
    ----------
    y : (F, K) float32
        Frame coordinates in the similarity basis.
    sessions : list of dict
        Corpus session records (``frame_start``, ``n_frames``).
    sigma : float
    taps : sequence of float
        Diagonal filter weights (:class:`~vss_core.params.TransitionParams`).

    Attributes
    ----------
    shape : (F, F)
    dtype : float32
    """

    ndim = 2
    dtype = np.dtype(np.float32)

    def __init__(self, y: np.ndarray, sessions, sigma: float, taps):
        self.y = np.ascontiguousarray(y, dtype=np.float32)
        n = len(self.y)
        self.sess = session_ids(sessions, n)
        self.sigma = float(sigma)
        self.taps = tuple(float(t) for t in taps)
        self.shape = (n, n)

    def __getitem__(self, key) -> np.ndarray:
        """``P[r0:r1]`` or ``P[r0:r1, c0:c1]`` (slices with step 1), computed now.

        Returns
        -------
        (r1 - r0, c1 - c0) float32
        """
        if not isinstance(key, tuple):
            key = (key,)
        if len(key) == 1:
            key = (key[0], slice(None))
        if len(key) != 2 or not all(isinstance(k, slice) for k in key):
            raise TypeError(f"TransitionWindows: index with two slices, not {key!r}")
        (r0, r1, rs), (c0, c1, cs) = (k.indices(n) for k, n in zip(key, self.shape))
        if rs != 1 or cs != 1:
            raise TypeError("TransitionWindows: slices with step 1 only")
        if r1 <= r0 or c1 <= c0:
            return np.zeros((max(r1 - r0, 0), max(c1 - c0, 0)), np.float32)
        return transition_block(self.y, self.sess, self.sigma, self.taps, r0, r1, c0, c1)


def transition_source(tr_group, y: np.ndarray, sessions, taps):
    """What the graph stage reads ``P`` from: the stored matrix of a ``transitions``
    group when it holds one (``TransitionParams.matrix``), else the windows computed
    from ``y`` with the group's sigma.

    Parameters
    ----------
    tr_group : zarr.Group
    y : (F, K) float32
    sessions : list of dict
    taps : sequence of float

    Returns
    -------
    zarr.Array or TransitionWindows
    """
    if "P" in tr_group:
        return tr_group["P"]
    return TransitionWindows(y, sessions, float(tr_group.attrs["sigma"]), taps)


def transition_at(y: np.ndarray, sess: np.ndarray, sigma: float, taps, rows: np.ndarray,
                  cols: np.ndarray) -> np.ndarray:
    """The filtered ``P`` at every pair of ``rows`` x ``cols`` (any frames, not a block).

    Same formula as :func:`~vss_core.similarity.transitions.transition_block`.

    Parameters
    ----------
    y : (F, K) float32
    sess : (F,) int32
    rows, cols : (R,), (C,) int

    Returns
    -------
    (R, C) float32
    """
    n = len(y)
    h = len(taps) // 2
    rows, cols = np.asarray(rows, np.int64), np.asarray(cols, np.int64)
    num = np.zeros((len(rows), len(cols)))
    den = np.zeros((len(rows), len(cols)))

    def has_next(a):
        ok = (a >= 0) & (a < n - 1)
        ok[ok] &= sess[a[ok]] == sess[a[ok] + 1]
        return ok

    centre_a, centre_b = sess[rows], sess[cols]
    for k, w in zip(range(-h, h + 1), taps):
        a, b = rows + k, cols + k
        a_ok = has_next(a) & (sess[np.clip(a, 0, n - 1)] == centre_a)
        b_ok = (b >= 0) & (b < n) & (sess[np.clip(b, 0, n - 1)] == centre_b)
        valid = a_ok[:, None] & b_ok[None, :]
        if not valid.any():
            continue
        d = _cdist(y[np.clip(a + 1, 0, n - 1)], y[np.clip(b, 0, n - 1)])
        d[(a + 1)[:, None] == b[None, :]] = 0.0
        num += w * np.where(valid, np.exp(-d / sigma), 0.0)
        den += w * valid
    out = np.divide(num, den, out=np.zeros_like(num), where=den > 0)
    out[~has_next(rows)] = 0.0
    return out.astype(np.float32)


def point_thumbnail(y: np.ndarray, sessions, sigma: float, taps,
                    thumb_size: int = 768) -> tuple[np.ndarray, int]:
    """A ``(t, t)`` float32 picture of ``P`` sampled at the middle frame of every pixel.

    Parameters
    ----------
    y : (F, K) float32
    sessions : list of dict
    sigma : float
    taps : sequence of float
    thumb_size : int
        At most this many pixels a side.

    Returns
    -------
    thumbnail : (t, t) float32
    pool : int
        Frames per pixel (``t = ceil(F / pool)``).
    """
    n = len(y)
    pool = max(1, -(-n // thumb_size))
    frames = np.minimum(np.arange(0, n, pool) + pool // 2, n - 1)
    sess = session_ids(sessions, n)
    return transition_at(y, sess, sigma, taps, frames, frames), pool
