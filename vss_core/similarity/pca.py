"""Hierarchical streaming PCA of the wavelet features and the global similarity basis.

Every block (one Haar level of one modality, see :mod:`vss_core.similarity.features`) gets its
own PCA over time by a randomized subspace iteration (Halko, Martinsson & Tropp
2011) on its covariance, whose every product with the data is a streaming pass over
the corpus: the F x D feature matrix of a block is never formed; each pass visits
every frame once, span by span, and keeps only D x s sketches and F x s coordinates
(s = per_level + oversample).  All blocks share each pass, so the whole PCA costs
2 + power_iterations reads of the frames (plus one of depth alone for the hole fill)::

    pass 1   means, sums of squares, A = X^T (X Omega)   (Omega: D x s Gaussian, seeded)
             V = orth(C Omega) with (F - 1) C Omega = A - F mean (mean^T Omega)
    pass 2.. (power_iterations) the same with V in place of Omega: V = orth(C V)
    last     P = (X - mean) V, the exact coordinates of every frame on V
    SVD      P = U S W^T: components V W, variances S^2 / (F - 1), projections U S

One covariance product weighs the spectrum by S^2, as one power iteration does for
a plain randomized SVD, at the cost of a single pass.

The global level of the hierarchy is an exact PCA of all blocks' scores side by
side (:func:`select_basis`), each modality scaled so that its total variance equals
its weight (:class:`~vss_core.params.PCAParams`): its first ``n_components``
directions are the similarity basis.  Components are sign-fixed (the loading of
largest magnitude is positive), so the output is deterministic.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ..errors import CorpusError
from ..params import PCAParams, WaveletParams
from ..progress import Progress
from .features import (
    Block,
    block_layout,
    depth_fill_partial,
    finish_depth_fill,
    session_spans,
    span_features,
)

__all__ = ["BlockPCA", "HierarchicalPCA", "SimilarityBasis", "fit_hierarchical_pca",
           "project_frames", "select_basis"]

_SPAN = 64  # frames per task (~0.5 GB of float32 coefficients at full resolution)


@dataclass
class BlockPCA:
    """PCA of one block.

    Attributes
    ----------
    block : Block
    mean : (D,) float32
    components : (k, D) float32
        Orthonormal rows, sign-fixed.
    variance : (k,) float64
        Variance along each component (``S**2 / (F - 1)``).
    total_variance : float
        Sum of the variances of all D coefficients.
    projections : (F, k) float32
        Every frame's coordinates on the components.
    """

    block: Block
    mean: np.ndarray
    components: np.ndarray
    variance: np.ndarray
    total_variance: float
    projections: np.ndarray


@dataclass
class HierarchicalPCA:
    """All blocks' PCAs and the chosen global basis.

    Attributes
    ----------
    blocks : list of BlockPCA
    score_index : list of (str, int)
        (block name, rank) of each column of the stacked block scores ``Z``.
    global_components : (sum k, n_components) float32
        The similarity basis in terms of the block scores (orthonormal columns).
    global_variance : (sum k,) float64
        Variance along every global direction, decreasing (the first
        ``n_components`` are the basis).
    explained : float
        Fraction of the weighted total variance (of all coefficients, not only of
        the blocks' components) the basis explains.
    modality_scale : dict of str to float
        Factor each modality's coefficients were scaled by (weight / total variance,
        applied to variances; its square root to coordinates).
    projections : (F, n_components) float32
        Weighted coordinates of every frame in the basis; the metric is L2 here.
    depth_fill : (H, W) float32
    score_mean : (sum k,) float64
        Mean of the weighted block scores (subtracted before the global level).
    """

    blocks: list
    score_index: list
    global_components: np.ndarray
    global_variance: np.ndarray
    explained: float
    modality_scale: dict
    projections: np.ndarray
    depth_fill: np.ndarray
    score_mean: np.ndarray | None = None
    n_used: int = 0
    """Frames the basis was fit on (frames without a head pose are left out)."""


# -- the passes ----------------------------------------------------------------

def _pass_task(kind, depth_arr, texture_arr, fill, span, wparams, mats, centres=None,
               stab=None, keep=None):
    """One span of one pass.  ``mats[name]`` is the pass's (D, s) matrix per block.

    Features come as ``(G, n, m)`` groups (see :func:`vss_core.similarity.features.span_features`);
    every product is a sum of contiguous GEMMs over the groups, so the span's data is
    never copied into one (n, D) matrix.

    ``"gram"``: per block ``(sums (D,), sum of squares, A = X^T (X V) (D, s))``;
    ``"project"``: per block ``(lo, rows X V (n, s) float64, s2)`` with ``s2`` the sum of
    ``|x - centres[name]|^2`` over the span's frames (None without ``centres``).
    ``stab`` stabilises the frames (:class:`~vss_core.similarity.warp.Stabiliser`);
    ``keep`` (n,) bool: the frames a ``"gram"`` pass sums over (default all).
    """
    lo, hi, slo, shi = span
    feats = span_features(depth_arr, texture_arr, fill, lo, hi, slo, shi, wparams, stab)
    out = {}
    for name in list(feats):
        x = feats.pop(name)
        if kind == "gram" and keep is not None and not keep.all():
            x = np.ascontiguousarray(x[:, keep])
        g, n, m = x.shape
        v = mats[name].reshape(g, m, -1)
        y = np.zeros((n, v.shape[-1]), dtype=np.float32)
        for k in range(g):
            y += x[k] @ v[k]
        if kind == "project":
            s2 = None
            if centres is not None:
                mu = centres[name].reshape(g, m)
                s2 = 0.0
                for k in range(g):
                    dev = (x[k] - mu[k]).reshape(-1)
                    s2 += float(np.dot(dev, dev))
            out[name] = (lo, y.astype(np.float64), s2)
            continue
        s1 = np.empty((g, m), dtype=np.float64)
        s2 = 0.0
        a = np.empty((g, m, v.shape[-1]), dtype=np.float32)
        ones = np.ones(n, dtype=np.float32)
        for k in range(g):
            xk = x[k]
            a[k] = xk.T @ y
            s1[k] = ones @ xk
            if name.endswith("/A") and n:
                # approximations have large means: square the span-centred values so
                # float32 sees only small deviations and nothing cancels later
                # (a span with no fit frame adds nothing)
                mk = s1[k] / n
                dev = (xk - mk.astype(np.float32)).reshape(-1)
                s2 += float(np.dot(dev, dev)) + n * float(mk @ mk)
            else:  # details have means near 0: a float32 dot of <= 4 M values is exact
                flat = xk.reshape(-1)  # to ~1e-6, far below the sampling error
                s2 += float(np.dot(flat, flat))
        out[name] = (s1.reshape(-1), s2, a.reshape(g * m, -1))
        del x
    return out


def _orth(y: np.ndarray) -> np.ndarray:
    """Orthonormal basis (D, s) float64 of the columns of ``y``."""
    q, _ = np.linalg.qr(y.astype(np.float64))
    return q


def fit_hierarchical_pca(corpus, wparams: WaveletParams | None = None,
                         params: PCAParams | None = None, *, stab=None, fit_mask=None,
                         progress: Callable[[Progress], None] | None = None,
                         num_workers: int | None = None) -> HierarchicalPCA:
    """Fit the per-block PCAs and choose the similarity basis, streaming the corpus.

    Parameters
    ----------
    corpus : xarray.Dataset or path-like
        The corpus (only its zarr arrays and attributes are used).
    wparams : WaveletParams, optional
    params : PCAParams, optional
    stab : Stabiliser, optional
        Head stabilisation of every corpus frame (:mod:`vss_core.similarity.warp`).
    fit_mask : (F,) bool, optional
        Frames the basis is fit on (default all); every frame is projected.
    progress : callable, optional
        Receives :class:`~vss_core.progress.Progress` in frames per pass.
    num_workers : int, optional

    Returns
    -------
    HierarchicalPCA

    Raises
    ------
    CorpusError
        Fewer frames than components, or no variance at all.
    """
    from ..corpus.store import open_verified, read_corpus_attrs

    wparams, params = wparams or WaveletParams(), params or PCAParams()
    attrs = read_corpus_attrs(corpus)
    n_all = int(attrs["n_frames"])
    fit_mask = np.ones(n_all, bool) if fit_mask is None else np.asarray(fit_mask, bool)
    n = int(fit_mask.sum())
    if n < max(params.n_components, 2):
        which = "" if n == n_all else f" with a head pose (of {n_all})"
        raise CorpusError(f"{corpus}: {n} frames{which}; the PCA needs at least as many "
                          f"frames as components ({params.n_components}) and at least 2")
    from ..compute import run_tasks  # dask: imported when a stage runs

    frames = open_verified(corpus)  # a missing or damaged chunk is an error, not zeros
    depth_arr, texture_arr = frames["depth"], frames["texture"]
    chunk = int(depth_arr.chunks[0])
    blocks = block_layout(attrs["depth_shape"], attrs["texture_shape"], wparams)
    spans = session_spans(attrs["sessions"], _SPAN)
    weights = [hi - lo for lo, hi, _, _ in spans]

    # pass 0: depth hole fill
    sums = [np.zeros(depth_arr.shape[1:]), np.zeros(depth_arr.shape[1:], dtype=np.int64)]

    def add_fill(_, r):
        sums[0] += r[0]
        sums[1] += r[1]

    def sub(lo, hi):  # the stabiliser of a span and its halo (small to ship)
        return None if stab is None else stab.subset(lo - 1, hi + 1)

    run_tasks(depth_fill_partial, [(depth_arr, lo, hi, chunk, sub(lo, hi))
                                   for lo, hi, _, _ in spans],
              weights, stage="pca depth fill", progress=progress, num_workers=num_workers,
              combine=add_fill)
    fill = finish_depth_fill(*sums)

    sketch = {b.name: min(params.per_level + params.oversample, n, b.size) for b in blocks}
    basis = {b.name: np.random.default_rng([params.seed, i]).standard_normal(
        (b.size, sketch[b.name]), dtype=np.float32) for i, b in enumerate(blocks)}
    n_pass = 2 + params.power_iterations
    common = (depth_arr, texture_arr, fill)

    def run(kind, mats, label, combine, tree=None):
        run_tasks(_pass_task, [(kind, *common, sp, wparams, mats, None, sub(sp[0], sp[1]),
                                fit_mask[sp[0]:sp[1]]) for sp in spans],
                  weights, stage=label, progress=progress, num_workers=num_workers,
                  combine=combine, tree=tree)

    means = total_var = None
    for it in range(1 + params.power_iterations):
        # a pass of the covariance on the current basis: V <- orth(C V)
        acc = {b.name: [np.zeros(b.size), 0.0, np.zeros((b.size, sketch[b.name]))]
               for b in blocks}

        def add(_, r, acc=acc):
            for name, (s1, s2, a) in r.items():
                acc[name][0] += s1
                acc[name][1] += s2
                acc[name][2] += a

        run("gram", basis, f"pca {it + 1}/{n_pass}", add, tree=_sum_gram)
        means = {k: v[0] / n for k, v in acc.items()}
        total_var = {k: max(float(v[1] - n * (means[k] @ means[k])) / (n - 1), 0.0)
                     for k, v in acc.items()}
        # (n - 1) C V = X^T X V - n mean (mean^T V)
        basis = {k: _orth(v[2] - n * np.outer(means[k], means[k] @ basis[k])).astype(np.float32)
                 for k, v in acc.items()}
        del acc

    # last pass: every frame's coordinates on the basis, then a small SVD per block
    rows = {b.name: np.zeros((n_all, sketch[b.name])) for b in blocks}

    def put(_, r):
        for name, (lo, y, _s2) in r.items():
            rows[name][lo:lo + len(y)] = y

    run("project", basis, f"pca {n_pass}/{n_pass}", put)

    results = []
    for b in blocks:
        p = rows[b.name] - means[b.name] @ basis[b.name]  # centred coordinates on V
        _, sv, wt = np.linalg.svd(p[fit_mask], full_matrices=False)
        k = min(params.per_level, len(sv))
        comps = (basis[b.name] @ wt[:k].T).T  # (k, D), orthonormal rows
        proj = p @ wt[:k].T  # every frame's coordinates (U S on the fit frames)
        flip = np.sign(comps[np.arange(k), np.abs(comps).argmax(axis=1)])
        flip[flip == 0] = 1.0
        comps, proj = comps * flip[:, None], proj * flip[None, :]
        results.append(BlockPCA(block=b, mean=means[b.name].astype(np.float32),
                                components=comps.astype(np.float32),
                                variance=(sv[:k] ** 2) / (n - 1),
                                total_variance=total_var[b.name],
                                projections=proj.astype(np.float32)))
    return select_basis(results, params, fill, fit_mask)


def _sum_gram(a: dict, b: dict) -> dict:
    """The sum of two gram tasks' results (per block: sum, sum of squares, ``X^T X V``),
    for the tree reduction on a cluster's workers.

    In float64, as the local sum (``acc += r`` into float64 zeros): a task's ``X^T X V``
    is float32, and a float32 sum would lose bits the local build keeps."""
    return {k: tuple(np.add(x, y, dtype=np.float64) for x, y in zip(a[k], b[k])) for k in a}


def select_basis(blocks: list, params: PCAParams, depth_fill=None,
                 fit_mask=None) -> HierarchicalPCA:
    """The global level of the hierarchy: PCA of all blocks' weighted scores.

    Each block's scores (its frames' coordinates on its own components) are scaled
    by the square root of its modality's factor and put side by side, ``Z (F, sum k)``;
    as every block basis is orthonormal, distances in ``Z`` are distances in the
    weighted coefficient space restricted to the blocks' components.  An exact PCA of
    ``Z`` (small: sum k columns) gives the ``n_components`` directions "across all
    frequencies": one global component gathers the same motion seen at every level.

    Parameters
    ----------
    blocks : list of BlockPCA
    params : PCAParams
    depth_fill : (H, W) float32, optional
    fit_mask : (F,) bool, optional
        Frames the global PCA is fit on (default all); every frame is projected.

    Returns
    -------
    HierarchicalPCA

    Raises
    ------
    CorpusError
        If nothing varies (all frames identical, or all weights zero).
    """
    weight = {"depth": params.depth_weight, "texture": params.texture_weight}
    tv = {m: sum(b.total_variance for b in blocks if b.block.modality == m) for m in weight}
    scale = {m: (weight[m] / tv[m] if tv[m] > 0 else 0.0) for m in weight}
    total = sum(weight[m] for m in weight if tv[m] > 0 and weight[m] > 0)
    if total <= 0:
        raise CorpusError("the corpus has no variance: every frame is identical (or the "
                          "weights are zero); a similarity metric cannot be made")
    index = [(b.block.name, j) for b in blocks for j in range(b.projections.shape[1])]
    z = np.concatenate([b.projections.astype(np.float64) * np.sqrt(scale[b.block.modality])
                        for b in blocks], axis=1)
    zf = z if fit_mask is None else z[np.asarray(fit_mask, bool)]
    zmean = zf.mean(axis=0)
    z -= zmean
    zf = z if fit_mask is None else z[np.asarray(fit_mask, bool)]
    n = len(zf)
    evals, evecs = np.linalg.eigh(zf.T @ zf / (n - 1))
    order = np.argsort(evals)[::-1]
    evals, evecs = np.clip(evals[order], 0.0, None), evecs[:, order]
    k = min(params.n_components, int(np.sum(evals > 1e-12 * max(evals[0], 1e-300))))
    if k == 0:
        raise CorpusError("the corpus has no variance: every frame is identical (or the "
                          "weights are zero); a similarity metric cannot be made")
    w = evecs[:, :k]
    flip = np.sign(w[np.abs(w).argmax(axis=0), np.arange(k)])
    flip[flip == 0] = 1.0
    w = w * flip
    return HierarchicalPCA(
        blocks=blocks,
        score_index=index,
        global_components=w.astype(np.float32),
        global_variance=evals,
        explained=float(evals[:k].sum() / total),
        modality_scale=scale,
        projections=(z @ w).astype(np.float32),
        depth_fill=depth_fill,
        score_mean=zmean,
        n_used=n,
    )


# -- projecting frames on a kept basis (incremental builds) ----------------------------

@dataclass
class SimilarityBasis:
    """A stored similarity basis: what projecting further frames needs.

    Together with the transition sigma this is "the metric" an incremental build
    keeps (see :mod:`vss_core.build`).

    Attributes
    ----------
    blocks : list of Block
    means : dict of str to (D,) float32
        Per-block mean of the frames the basis was fit on.
    components : dict of str to (k, D) float32
        Per-block components (orthonormal rows).
    modality_scale : dict of str to float
    score_mean : (sum k,) float64
        Mean of the weighted block scores of the fit frames.
    global_components : (sum k, K) float32
    depth_fill : (H, W) float32
    unexplained : float
        Fraction of the fit frames' weighted variance the basis leaves unexplained
        (``1 - explained``).
    """

    blocks: list
    means: dict
    components: dict
    modality_scale: dict
    score_mean: np.ndarray
    global_components: np.ndarray
    depth_fill: np.ndarray
    unexplained: float


def project_frames(corpus, basis: SimilarityBasis, sessions, wparams: WaveletParams | None = None,
                   *, stab=None, progress: Callable[[Progress], None] | None = None,
                   num_workers: int | None = None) -> tuple[np.ndarray, float]:
    """Weighted coordinates of some sessions' frames in a kept similarity basis.

    One streaming pass over those frames only (wavelets, median, block products);
    sessions are whole, so the temporal median sees exactly what a full build sees.
    The arithmetic is that of the fit's last pass, so the coordinates agree with a
    fit's own to float32 rounding.

    Parameters
    ----------
    corpus : path-like
    basis : SimilarityBasis
    sessions : list of dict
        Corpus session records, contiguous in frame order.
    wparams : WaveletParams, optional
        Those the basis was fit with.
    stab : Stabiliser, optional
        Head stabilisation of the frames (:mod:`vss_core.similarity.warp`).

    Returns
    -------
    projections : (n, K) float32
        Frames ``sessions[0]["frame_start"]`` onwards, in order.
    unexplained : float
        Fraction of these frames' weighted variance about the basis's means that the
        basis leaves unexplained (compare ``basis.unexplained``).
    """
    from ..compute import run_tasks  # dask: imported when a stage runs
    from ..corpus.store import open_verified

    wparams = wparams or WaveletParams()
    frames = open_verified(corpus)  # a missing or damaged chunk is an error, not zeros
    depth_arr, texture_arr = frames["depth"], frames["texture"]
    f0 = int(sessions[0]["frame_start"])
    n = sum(int(s["n_frames"]) for s in sessions)
    spans = session_spans(sessions, _SPAN)
    mats, offset = {}, {}
    for b in basis.blocks:
        c = basis.components[b.name]
        mats[b.name] = np.ascontiguousarray(c.T)
        offset[b.name] = basis.means[b.name].astype(np.float64) @ c.T.astype(np.float64)
    rows = {b.name: np.zeros((n, basis.components[b.name].shape[0])) for b in basis.blocks}
    ss = dict.fromkeys(rows, 0.0)

    def put(_, r):
        for name, (lo, y, s2) in r.items():
            rows[name][lo - f0:lo - f0 + len(y)] = y
            ss[name] += s2

    run_tasks(_pass_task, [("project", depth_arr, texture_arr, basis.depth_fill, sp, wparams,
                            mats, basis.means,
                            None if stab is None else stab.subset(sp[0] - 1, sp[1] + 1))
                           for sp in spans],
              [hi - lo for lo, hi, _, _ in spans], stage="projection", progress=progress,
              num_workers=num_workers, combine=put)
    scale = basis.modality_scale
    z = np.concatenate([(rows[b.name] - offset[b.name]) * np.sqrt(scale[b.modality])
                        for b in basis.blocks], axis=1)
    rows.clear()
    z -= basis.score_mean
    y = z @ basis.global_components.astype(np.float64)
    total = sum(scale[b.modality] * ss[b.name] for b in basis.blocks)
    unexplained = max(0.0, 1.0 - float((y * y).sum()) / total) if total > 0 else 0.0
    return y.astype(np.float32), unexplained
