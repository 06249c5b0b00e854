"""The blockwise F x F frame-to-frame transition matrix.

With ``y`` the (F, K) weighted coordinates of every frame in the similarity basis
(:mod:`vss_core.similarity.pca`) and ``dist`` the L2 distance there:

* ``sigma = sigma_scale * mean_{i != j} dist(i, j)``  (paper: half the mean distance),
  a streaming reduction over row blocks, or, where there are more than 16 times
  ``TransitionParams.sigma_pairs`` ordered pairs (F > 8,000 by default), the mean over
  that many seeded uniform pairs (:func:`mean_distance`);
* ``P0(a -> b) = exp(-dist(y[a + 1], y[b]) / sigma)`` (the Video Textures convention:
  a jump from a to b is smooth when a's successor resembles b, so playing on,
  b = a + 1, has P0 = 1 exactly); the last frame of a session has no successor and
  its row is 0;
* the diagonal filter (a 3-frame window by default):
  ``P(a, b) = sum_k w_k P0(a + k, b + k) / sum_k w_k`` over the offsets k whose frames
  ``a + k`` and ``b + k`` stay in the sessions of ``a`` and ``b`` (and where a + k has
  a successor).  Playing on stays exactly 1.

Each block of rows x columns is one dask task computing from ``y`` alone (K = 10, so
``y`` is tiny) and writing its own zarr chunk, so the matrix is never in memory whole.

Incremental builds (:func:`extend_transitions`): with sigma and the old frames'
coordinates unchanged, and the diagonal filter never crossing sessions, the old
block ``P[:F0, :F0]`` is unchanged when sessions are appended.  Its chunks that lie
wholly inside it are hard-linked from the previous version; the chunks on the new
rows and columns are written anew, their old part copied and only the new rows and
columns computed.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path

import numpy as np

from ..compute import run_tasks
from ..params import TransitionParams
from ..progress import Progress

__all__ = ["session_ids", "mean_distance", "sampled_mean_distance", "transition_block", "write_transitions",
           "extend_transitions"]


def session_ids(sessions, n_frames: int) -> np.ndarray:
    """(F,) int32 index of each frame's session."""
    ids = np.full(n_frames, -1, dtype=np.int32)
    for k, s in enumerate(sessions):
        ids[s["frame_start"]:s["frame_start"] + s["n_frames"]] = k
    return ids


def _cdist(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Euclidean distances (len(a), len(b)) float64 by the expanded square, clipped at 0."""
    a = a.astype(np.float64)
    b = b.astype(np.float64)
    d2 = (a * a).sum(1)[:, None] + (b * b).sum(1)[None, :] - 2.0 * (a @ b.T)
    return np.sqrt(np.maximum(d2, 0.0))


def _distance_sum(y: np.ndarray, r0: int, r1: int) -> float:
    return float(_cdist(y[r0:r1], y).sum())


SAMPLE_ABOVE = 16
"""The sample replaces the exact mean only above ``SAMPLE_ABOVE * pairs`` ordered pairs:
a sampled pair costs about 14 times an exact one (97 against 7 ns at 18,000 frames,
``bench/bench_build.py --parts sigma``), so below that the exact sum is the faster."""


def sampled_mean_distance(y: np.ndarray, pairs: int, seed: int = 0) -> float:
    """Mean L2 distance over ``pairs`` ordered pairs ``i != j`` drawn uniformly (with
    replacement) by a generator seeded with ``(seed, F)``.

    Independent pairs, not whole rows: a frame's mean distance to the others varies
    with how far it lies from the rest, so a sample of rows is far noisier for the
    same number of pairs (2.6e-3 off with 222 rows against 3.2e-4 with 4 M pairs at
    18,000 frames, measured).

    Parameters
    ----------
    y : (F, K) float32
        F >= 2.
    pairs : int
        >= 1.
    seed : int

    Returns
    -------
    float

    Raises
    ------
    ValueError
        ``pairs < 1`` or fewer than 2 frames.
    """
    n = len(y)
    if isinstance(pairs, bool) or not isinstance(pairs, int | np.integer) or pairs < 1:
        raise ValueError(f"pairs is {pairs!r}; expected an integer >= 1")
    if n < 2:
        raise ValueError(f"{n} frame(s); a mean distance between frames needs at least 2")
    rng = np.random.default_rng([int(seed), n])
    total, done, step = 0.0, 0, 1 << 20
    while done < pairs:
        m = min(step, pairs - done)
        i = rng.integers(0, n, m)
        j = rng.integers(0, n - 1, m)
        j += j >= i  # uniform over j != i
        d = y[i].astype(np.float64) - y[j].astype(np.float64)
        total += float(np.sqrt(np.einsum("ij,ij->i", d, d)).sum())
        done += m
    return total / pairs


def mean_distance(y: np.ndarray, block: int, *, pairs: int = 0, seed: int = 0,
                  num_workers=None, progress=None) -> float:
    """Mean L2 distance over all ordered pairs i != j, summed over row blocks; with
    ``pairs`` > 0 and more than :data:`SAMPLE_ABOVE` times as many ordered pairs, the
    seeded sample's mean (:func:`sampled_mean_distance`) instead.

    Parameters
    ----------
    y : (F, K) float32
    block : int
        Rows per task of the exact sum.
    pairs : int
        0: always exact.
    seed : int
        Of the sample.
    num_workers : int, optional
        Threads of the exact sum.
    progress : callable, optional
        Receives :class:`~vss_core.progress.Progress` of the exact sum.

    Returns
    -------
    float
    """
    n = len(y)
    if pairs and n * (n - 1) > SAMPLE_ABOVE * pairs:
        return sampled_mean_distance(y, pairs, seed)
    spans = [(r, min(r + block, n)) for r in range(0, n, block)]
    parts = run_tasks(_distance_sum, [(y, a, b) for a, b in spans], [b - a for a, b in spans],
                      stage="sigma", num_workers=num_workers, progress=progress)
    return float(sum(parts)) / (n * (n - 1))


def transition_block(y: np.ndarray, sess: np.ndarray, sigma: float, taps, r0: int, r1: int,
                     c0: int, c1: int) -> np.ndarray:
    """Rows ``r0:r1`` x columns ``c0:c1`` of the filtered transition matrix.

    Parameters
    ----------
    y : (F, K) float32
    sess : (F,) int32
        Session index of each frame.
    sigma : float
    taps : sequence of float
        Diagonal filter weights for offsets ``-h .. h``.

    Returns
    -------
    (r1 - r0, c1 - c0) float32
    """
    n = len(y)
    h = len(taps) // 2
    a = np.arange(r0 - h, r1 + h)  # every row a + k needed
    b = np.arange(c0 - h, c1 + h)
    a_ok = (a >= 0) & (a < n - 1)
    a_ok[a_ok] &= sess[a[a_ok]] == sess[a[a_ok] + 1]  # has a successor
    b_ok = (b >= 0) & (b < n)
    e = np.zeros((len(a), len(b)))
    rows = np.flatnonzero(a_ok)
    cols = np.flatnonzero(b_ok)
    if rows.size and cols.size:
        d = _cdist(y[a[rows] + 1], y[b[cols]])
        d[(a[rows] + 1)[:, None] == b[cols][None, :]] = 0.0  # a frame to itself: exactly 0
        e[np.ix_(rows, cols)] = np.exp(-d / sigma)
    sa = np.where((a >= 0) & (a < n), sess[np.clip(a, 0, n - 1)], -1)
    sb = np.where(b_ok, sess[np.clip(b, 0, n - 1)], -1)
    nr, nc = r1 - r0, c1 - c0
    num = np.zeros((nr, nc))
    den = np.zeros((nr, nc))
    centre_a, centre_b = sa[h:h + nr], sb[h:h + nc]
    for k, w in zip(range(-h, h + 1), taps):
        ra, cb = slice(h + k, h + k + nr), slice(h + k, h + k + nc)
        valid = ((a_ok[ra] & (sa[ra] == centre_a))[:, None]
                 & (b_ok[cb] & (sb[cb] == centre_b))[None, :])
        num += w * np.where(valid, e[ra, cb], 0.0)
        den += w * valid
    out = np.divide(num, den, out=np.zeros_like(num), where=den > 0)
    out[~a_ok[h:h + nr]] = 0.0  # no successor: no transition out of this frame
    return out.astype(np.float32)


def _write_block(arr, y, sess, sigma, taps, r0, r1, c0, c1, pool):
    return _store_block(arr, transition_block(y, sess, sigma, taps, r0, r1, c0, c1),
                        r0, r1, c0, c1, pool)


def _store_block(arr, p, r0, r1, c0, c1, pool):
    """Write one block of P; return its place and mean-pooled thumbnail (for pictures)."""
    arr[r0:r1, c0:c1] = p
    rb = np.arange(0, r1 - r0, pool)
    cb = np.arange(0, c1 - c0, pool)
    thumb = np.add.reduceat(np.add.reduceat(p.astype(np.float64), rb, axis=0), cb, axis=1)
    counts = np.outer(np.diff(np.append(rb, r1 - r0)), np.diff(np.append(cb, c1 - c0)))
    return r0 // pool, c0 // pool, (thumb / counts).astype(np.float32)


def _create_p(group, n: int, block: int, sigma: float):
    """The (F, F) float32 array ``P`` in ``group``, one chunk per block of rows x columns."""
    return group.create_array("P", shape=(n, n), chunks=(block, block), dtype="float32",
                              fill_value=0.0, dimension_names=("from_frame", "to_frame"),
                              attributes={"long_name": "transition probability P(a -> b)",
                                          "sigma": sigma})


def _thumbnail(n: int, pool: int):
    """An empty (t, t) float32 thumbnail and the ``combine`` that places block thumbnails."""
    tsize = -(-n // pool)
    thumb = np.zeros((tsize, tsize), dtype=np.float32)

    def place(_, r):
        i, j, t = r
        thumb[i:i + t.shape[0], j:j + t.shape[1]] = t

    return thumb, place


def write_transitions(group, y: np.ndarray, sessions, params: TransitionParams | None = None,
                      *, sigma: float | None = None,
                      progress: Callable[[Progress], None] | None = None,
                      num_workers: int | None = None, thumb_size: int = 768) -> dict:
    """Compute the transition matrix into ``group["P"]`` (F x F float32, chunked).

    Parameters
    ----------
    group : zarr.Group
        Where to create the array ``P``.
    y : (F, K) float32
    sessions : list of dict
        Corpus session records (``frame_start``, ``n_frames``).
    params : TransitionParams, optional
    sigma : float, optional
        Use this sigma (a kept metric's) instead of computing it from ``y``.
    thumb_size : int
        Side of the mean-pooled thumbnail returned for pictures (at most).

    Returns
    -------
    dict
        ``sigma``, ``mean_distance`` (None when ``sigma`` was given), ``thumbnail``
        ((t, t) float32, mean-pooled P) and ``pool`` (frames per thumbnail pixel).
    """
    params = params or TransitionParams()
    n = len(y)
    pool = max(1, -(-n // thumb_size))
    block = max(pool, (params.block // pool) * pool)
    mean = None
    if sigma is None:
        mean = mean_distance(y, block, pairs=params.sigma_pairs, num_workers=num_workers,
                             progress=progress)
        sigma = params.sigma_scale * mean if mean > 0 else 1.0
    sess = session_ids(sessions, n)
    arr = _create_p(group, n, block, sigma)
    spans = [(r, min(r + block, n)) for r in range(0, n, block)]
    jobs = [(arr, y, sess, sigma, params.diagonal_taps, r0, r1, c0, c1, pool)
            for r0, r1 in spans for c0, c1 in spans]
    thumb, place = _thumbnail(n, pool)
    run_tasks(_write_block, jobs, [(r1 - r0) for _, _, _, _, _, r0, r1, c0, c1, _ in jobs],
              stage="transitions", progress=_rows_progress(progress, len(spans)),
              num_workers=num_workers, combine=place)
    return {"sigma": sigma, "mean_distance": mean, "thumbnail": thumb, "pool": pool}


def _rows_progress(progress, per_row: int):
    """Report transition progress in rows done (each block of rows spans per_row tasks)."""
    if progress is None:
        return None

    def show(p: Progress):
        progress(Progress(p.stage, p.done // per_row, p.total // per_row, p.elapsed))
    return show


def _extend_block(arr, old_p, y, sess, sigma, taps, n_old, r0, r1, c0, c1, pool):
    """A chunk on the new rows or columns: the old part copied, the new part computed."""
    p = np.zeros((r1 - r0, c1 - c0), dtype=np.float32)
    ro, co = min(r1, n_old), min(c1, n_old)
    if ro > r0 and co > c0:
        p[:ro - r0, :co - c0] = old_p[r0:ro, c0:co]
    a = max(r0, n_old)
    if r1 > a:  # new rows, every column
        p[a - r0:] = transition_block(y, sess, sigma, taps, a, r1, c0, c1)
    b = max(c0, n_old)
    if ro > r0 and c1 > b:  # old rows, new columns
        p[:ro - r0, b - c0:] = transition_block(y, sess, sigma, taps, r0, ro, b, c1)
    return _store_block(arr, p, r0, r1, c0, c1, pool)


def _chunk_file(arr, coords) -> Path:
    key = arr.metadata.chunk_key_encoding.encode_chunk_key(coords)
    return Path(arr.store.root) / arr.path / key


def extend_transitions(group, old, y: np.ndarray, sessions, n_old: int, sigma: float,
                       params: TransitionParams | None = None, *,
                       progress: Callable[[Progress], None] | None = None,
                       num_workers: int | None = None) -> dict:
    """Extend the previous version's F0 x F0 matrix to F x F (sessions appended).

    Only the new rows ``F0:F`` and columns ``F0:F`` are computed; the result equals
    :func:`write_transitions` with the same ``sigma`` (to float rounding).  The chunk
    grid and the thumbnail's pooling are the old ones.

    Parameters
    ----------
    group : zarr.Group
        Where to create ``P`` (a local store).
    old : zarr.Group
        The previous ``transitions`` group (``P`` and ``thumbnail``; a local store).
    y : (F, K) float32
        All frames' coordinates; ``y[:F0]`` those the old matrix was made from.
    sessions : list of dict
    n_old : int
        F0.
    sigma : float
        The old matrix's sigma.
    params : TransitionParams, optional
        Those of the old matrix (its diagonal taps).

    Returns
    -------
    dict
        As :func:`write_transitions`, plus ``linked_chunks`` and ``written_chunks``.
    """
    params = params or TransitionParams()
    n = len(y)
    old_p = old["P"]
    block = int(old_p.chunks[0])
    pool = int(old["thumbnail"].attrs["frames_per_pixel"])
    sess = session_ids(sessions, n)
    arr = _create_p(group, n, block, sigma)
    first = n_old // block  # chunks (i, j) with i, j < first lie wholly in the old block
    linked = 0
    for i in range(first):
        for j in range(first):
            src = _chunk_file(old_p, (i, j))
            if src.is_file():  # an all-zero chunk is not stored
                dst = _chunk_file(arr, (i, j))
                dst.parent.mkdir(parents=True, exist_ok=True)
                os.link(src, dst)
                linked += 1
    nb = -(-n // block)
    edges = [(k * block, min((k + 1) * block, n)) for k in range(nb)]
    jobs = [(arr, old_p, y, sess, sigma, params.diagonal_taps, n_old, r0, r1, c0, c1, pool)
            for i, (r0, r1) in enumerate(edges) for j, (c0, c1) in enumerate(edges)
            if i >= first or j >= first]
    thumb, place = _thumbnail(n, pool)
    clean = first * block // pool
    thumb[:clean, :clean] = old["thumbnail"][:clean, :clean]
    run_tasks(_extend_block, jobs, [1] * len(jobs), stage="transitions", progress=progress,
              num_workers=num_workers, combine=place)
    return {"sigma": sigma, "mean_distance": None, "thumbnail": thumb, "pool": pool,
            "linked_chunks": linked, "written_chunks": len(jobs)}
