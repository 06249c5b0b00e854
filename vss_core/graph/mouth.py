"""What a viewer sees: a metric on the similarity space that weighs the mouth region.

The similarity coordinates ``y`` (:mod:`vss_core.similarity`) describe the whole
head-stabilised face; blinks, brow raises and texture noise move them as much as the
mouth does.  :func:`mouth_metric` regresses the mouth region's pixels (texture and depth
of the stabilised frames in the box where open vowels and lip closures differ,
:func:`vss_core.evaluation.evaluate.mouth_box`) on ``y`` over a sample of frames: with
``B`` the (K, D) least-squares map from centred coordinates to centred pixels, a
difference ``d`` of coordinates changes the mouth region by ``d B`` and

    M = B B^T        (K, K)

is the metric under which ``d^T M d`` is that change's squared size in pixels.  The
trajectory target cost measures distances with it (:mod:`vss_core.graph.trajectory`),
so what the mouth does not show does not count.
"""

from __future__ import annotations

import numpy as np

__all__ = ["mouth_metric"]

_MAX_PIXELS = 900  # texture pixels of the box kept (evenly subsampled)


def mouth_metric(play, y: np.ndarray, box: tuple, frames: np.ndarray, *,
                 n_sample: int = 600, depth_share: float = 0.5) -> np.ndarray:
    """The mouth-region metric of a corpus.

    Parameters
    ----------
    play : callable
        Corpus frame -> (depth (H, W), texture (TH, TW, 3)) as played (stabilised),
        e.g. :class:`~vss_core.synthesis.playback.PlaybackFrames`.
    y : (F, K) float32
        Similarity coordinates of every frame.
    box : (r0, r1, c0, c1) int
        Mouth box in texture pixels.
    frames : (F,) bool
        Frames the sample may come from (the tuning part).
    n_sample : int
        Frames read (evenly spread over ``frames``).
    depth_share : float
        Share of the mouth region's depth in the metric, 0..1: the texture and the
        depth pixels (each centred) are scaled so that depth holds this fraction of
        their total variance (0: the texture alone; 0.5: the two alike), so the
        weight means the same on corpora whose depth noise or units differ.

    Returns
    -------
    (K, K) float64
        Symmetric positive semi-definite, scaled to trace 1.
    """
    idx = np.flatnonzero(np.asarray(frames, bool))
    if len(idx) < 2:
        return np.eye(y.shape[1]) / y.shape[1]
    pick = idx[np.unique(np.linspace(0, len(idx) - 1, min(n_sample, len(idx)))
                         .round().astype(int))]
    r0, r1, c0, c1 = box
    rows = []
    for f in pick:
        d, t = play(int(f))
        tex = np.asarray(t[r0:r1, c0:c1], np.float64).reshape(-1)
        th, tw = np.asarray(t).shape[:2]
        h, w = d.shape
        dd = np.asarray(d[r0 * h // th:max(r1 * h // th, r0 * h // th + 1),
                          c0 * w // tw:max(c1 * w // tw, c0 * w // tw + 1)], np.float64)
        rows.append((tex, dd.reshape(-1)))
    depth = np.asarray([r[1] for r in rows], np.float64)
    holes = np.isnan(depth)
    if holes.any():  # a hole is that pixel's mean over the sample: no deviation (read as
        seen = (~holes).sum(axis=0)  # 0 mm, one hole outweighed the whole mouth's motion)
        fill = np.where(holes, 0.0, depth).sum(axis=0) / np.maximum(seen, 1)
        depth = np.where(holes, np.where(seen > 0, fill, 0.0), depth)
    p = _blocks([r[0] for r in rows], list(depth), depth_share)
    yc = np.asarray(y[pick], np.float64)
    yc = yc - yc.mean(axis=0)
    b, *_ = np.linalg.lstsq(yc, p, rcond=None)
    m = b @ b.T
    m = 0.5 * (m + m.T)
    tr = float(np.trace(m))
    return m / tr if tr > 0 else np.eye(y.shape[1]) / y.shape[1]


def _blocks(tex: list, depth: list, share: float) -> np.ndarray:
    """(N, P) centred texture and depth pixels, depth holding ``share`` of the variance
    (at most :data:`_MAX_PIXELS` columns of each block, evenly subsampled)."""
    out = []
    for block, w in ((np.asarray(tex, np.float64), 1.0 - share),
                     (np.asarray(depth, np.float64), share)):
        if w <= 0 or block.size == 0:
            continue
        if block.shape[1] > _MAX_PIXELS:
            block = block[:, np.linspace(0, block.shape[1] - 1, _MAX_PIXELS).round()
                          .astype(int)]
        block = block - block.mean(axis=0)
        var = float((block * block).sum())
        if var > 0:
            out.append(block * np.sqrt(w / var))
    return np.concatenate(out, axis=1) if out else np.zeros((len(tex), 1))
