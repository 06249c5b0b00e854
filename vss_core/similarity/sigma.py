"""Sigma of the transition probabilities: the mean pairwise distance, exact or sampled.

``sigma = sigma_scale * mean_{i != j} dist(y_i, y_j)`` (the paper: half the mean
distance).  The exact mean reads every ordered pair -- ``F (F - 1)``, quadratic in the
frames (:func:`vss_core.similarity.transitions.mean_distance`).  A mean is estimated to
within a small, known error from a uniform sample of pairs: with ``n`` pairs drawn with
replacement its standard error is ``std(dist) / sqrt(n)`` -- for the rig's corpora
``std / mean`` is about 0.3, so 200,000 pairs give a relative standard error of about
0.07 %, and sigma enters P only as ``exp(-d / sigma)``.  The sample is drawn from an
explicit seed, so the same frames give the same sigma on every run and machine.
"""

from __future__ import annotations

import numpy as np

from ..params import TransitionParams

__all__ = ["sample_pairs", "sampled_mean_distance", "estimate_sigma"]

_CHUNK = 1 << 18  # pairs whose distances are held at a time


def sample_pairs(n_frames: int, n_pairs: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """``n_pairs`` ordered pairs ``(i, j)``, ``i != j``, uniform over the ``F (F - 1)``
    ordered pairs of ``n_frames`` frames, drawn with replacement from ``seed``.

    Returns
    -------
    i, j : (n_pairs,) int64
    """
    if n_frames < 2:
        raise ValueError(f"sample_pairs: {n_frames} frames; expected at least 2")
    rng = np.random.default_rng(seed)
    i = rng.integers(0, n_frames, size=n_pairs, dtype=np.int64)
    j = rng.integers(0, n_frames - 1, size=n_pairs, dtype=np.int64)
    j += j >= i  # skip the diagonal: uniform over j != i
    return i, j


def sampled_mean_distance(y: np.ndarray, n_pairs: int, seed: int) -> tuple[float, float]:
    """The mean L2 distance over ``n_pairs`` sampled ordered pairs, and its standard error.

    Parameters
    ----------
    y : (F, K) float32
        Frame coordinates.
    n_pairs : int
        At least 1.
    seed : int

    Returns
    -------
    mean, stderr : float
        ``stderr = std(dist) / sqrt(n_pairs)`` (the sample's own estimate).
    """
    y = np.asarray(y)
    i, j = sample_pairs(len(y), int(n_pairs), int(seed))
    total = sq = 0.0
    for s in range(0, len(i), _CHUNK):  # float64 differences, chunk by chunk, in order
        d = np.sqrt(((y[i[s:s + _CHUNK]].astype(np.float64)
                      - y[j[s:s + _CHUNK]].astype(np.float64)) ** 2).sum(axis=1))
        total += float(d.sum())
        sq += float((d * d).sum())
    n = len(i)
    mean = total / n
    var = max(sq / n - mean * mean, 0.0) * n / max(n - 1, 1)
    return mean, float(np.sqrt(var / n))


def estimate_sigma(y: np.ndarray, params: TransitionParams | None = None, *,
                   block: int = 2048, num_workers=None, progress=None) -> dict:
    """Sigma from the frames' coordinates, as ``params`` ask (sampled or exact).

    Parameters
    ----------
    y : (F, K) float32
    params : TransitionParams, optional
        ``sigma_scale``, ``sigma_pairs`` (0: exact), ``sigma_seed``.
    block : int
        Rows per task of the exact mean.

    Returns
    -------
    dict
        ``sigma``, ``mean_distance``, ``estimate`` ("sample" or "exact"), ``pairs``
        (the pairs the mean is over), ``seed`` (None when exact) and ``stderr`` (the
        mean's standard error; 0 when exact) -- what the transitions stage records.
    """
    from .transitions import mean_distance

    params = params or TransitionParams()
    n = len(y)
    all_pairs = n * (n - 1)
    if params.sigma_pairs == 0 or params.sigma_pairs >= all_pairs or n < 2:
        mean = mean_distance(y, block, num_workers=num_workers, progress=progress) \
            if n >= 2 else 0.0
        info = {"estimate": "exact", "pairs": int(all_pairs), "seed": None, "stderr": 0.0}
    else:
        mean, err = sampled_mean_distance(y, params.sigma_pairs, params.sigma_seed)
        info = {"estimate": "sample", "pairs": int(params.sigma_pairs),
                "seed": int(params.sigma_seed), "stderr": err}
    sigma = params.sigma_scale * mean if mean > 0 else 1.0
    return {"sigma": float(sigma), "mean_distance": float(mean)} | info
