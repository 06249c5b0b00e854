"""Hierarchical streaming PCA of the wavelet features and the global similarity basis.

Every block (one Haar level of one modality, see :mod:`vss_core.features`) gets its
own PCA over time by a randomized SVD (Halko, Martinsson & Tropp 2011) whose every
product with the data is a streaming pass over the corpus: the F x D feature matrix
of a block is never formed; each pass visits every frame once, chunk by chunk, and
keeps only F x s and s x D sketches (s = per_level + oversample).  All blocks share
each pass, so the whole PCA costs 2 + 2 x power_iterations reads of the frames.

    pass 1   means, sums of squares, Y = X Omega         (Omega: D x s Gaussian, seeded)
    pass 2   B = Q^T (X - mean)                          (Q = orth(Y - 1 mean^T Omega))
    pass 3.. power iterations: Y = (X - mean) B^T, then B again
    SVD      B = U S V^T: components V, variances S^2 / (F - 1), projections Q U S

The global basis then takes the ``n_components`` largest components of all blocks by
weighted variance, where each modality is scaled so that its total variance equals
its weight (:class:`~vss_core.params.PCAParams`).  Components are sign-fixed (the
loading of largest magnitude is positive), so the output is deterministic.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from .compute import Progress, run_tasks
from .errors import CorpusError
from .features import (
    Block,
    block_layout,
    depth_fill_partial,
    finish_depth_fill,
    iter_features,
    session_spans,
)
from .params import PCAParams, WaveletParams

__all__ = ["BlockPCA", "HierarchicalPCA", "fit_hierarchical_pca", "select_basis"]

_SPAN = 96  # frames per task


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
    selection : list of (str, int)
        (block name, component index) of the similarity basis, by decreasing
        weighted variance.
    weighted_variance : (n_components,) float64
        Weighted variance of each selected component.
    explained : float
        Fraction of the weighted total variance the selection explains.
    modality_scale : dict of str to float
        Factor each modality's coefficients were scaled by (weight / total variance,
        applied to variances; its square root to coordinates).
    projections : (F, n_components) float32
        Weighted coordinates of every frame in the basis; the metric is L2 here.
    depth_fill : (H, W) float32
    """

    blocks: list
    selection: list
    weighted_variance: np.ndarray
    explained: float
    modality_scale: dict
    projections: np.ndarray
    depth_fill: np.ndarray


# -- the passes ----------------------------------------------------------------

def _pass_task(kind, depth_arr, texture_arr, fill, span, wparams, chunk, mats):
    """One span of one pass.  ``mats[name]`` is the pass's matrix per block."""
    lo, hi, slo, shi = span
    out = {}
    for a, b, feats in iter_features(depth_arr, texture_arr, fill, lo, hi, slo, shi, wparams,
                                     chunk):
        for name, x in feats.items():
            if kind == "moments":  # pass 1: sums, squares, X @ Omega
                acc = out.setdefault(name, [np.zeros(x.shape[1]), 0.0, []])
                acc[0] += x.sum(axis=0, dtype=np.float64)
                acc[1] += float(np.einsum("ij,ij->", x, x, dtype=np.float64))
                acc[2].append((a, x @ mats[name]))
            elif kind == "project_t":  # B += Q[a:b]^T X[a:b]
                q = mats[name][a:b]
                acc = out.get(name)
                contrib = q.T.astype(np.float32) @ x
                out[name] = contrib if acc is None else acc + contrib
            elif kind == "project":  # Y[a:b] = X[a:b] @ B^T
                out.setdefault(name, []).append((a, x @ mats[name]))
    return out


def _adder(acc: dict):
    def add(_, r):
        for name, contrib in r.items():
            acc[name] += contrib
    return add


def _row_writer(ys: dict):
    def write(_, r):
        for name, rows in r.items():
            for a, y in rows:
                ys[name][a:a + len(y)] = y
    return write


def _orth(y: np.ndarray) -> np.ndarray:
    q, _ = np.linalg.qr(y.astype(np.float64))
    return q


def fit_hierarchical_pca(corpus, wparams: WaveletParams | None = None,
                         params: PCAParams | None = None, *,
                         progress: Callable[[Progress], None] | None = None,
                         num_workers: int | None = None) -> HierarchicalPCA:
    """Fit the per-block PCAs and choose the similarity basis, streaming the corpus.

    Parameters
    ----------
    corpus : xarray.Dataset or path-like
        The corpus (only its zarr arrays and attributes are used).
    wparams : WaveletParams, optional
    params : PCAParams, optional
    progress : callable, optional
        Receives :class:`~vss_core.compute.Progress` in frames per pass.
    num_workers : int, optional

    Returns
    -------
    HierarchicalPCA

    Raises
    ------
    CorpusError
        Fewer frames than components, or no variance at all.
    """
    import zarr

    from .corpus import read_corpus_attrs

    wparams, params = wparams or WaveletParams(), params or PCAParams()
    attrs = read_corpus_attrs(corpus)
    n = int(attrs["n_frames"])
    if n < max(params.n_components, 2):
        raise CorpusError(f"{corpus}: {n} frames; the PCA needs at least as many frames as "
                          f"components ({params.n_components}) and at least 2")
    depth_arr = zarr.open_array(f"{corpus}/depth", mode="r")
    texture_arr = zarr.open_array(f"{corpus}/texture", mode="r")
    chunk = int(depth_arr.chunks[0])
    blocks = block_layout(attrs["depth_shape"], attrs["texture_shape"], wparams)
    spans = session_spans(attrs["sessions"], _SPAN)
    weights = [hi - lo for lo, hi, _, _ in spans]

    # pass 0: depth hole fill
    sums = [np.zeros(depth_arr.shape[1:]), np.zeros(depth_arr.shape[1:], dtype=np.int64)]

    def add_fill(_, r):
        sums[0] += r[0]
        sums[1] += r[1]

    run_tasks(depth_fill_partial, [(depth_arr, lo, hi, chunk) for lo, hi, _, _ in spans],
              weights, stage="pca 0/depth fill", progress=progress, num_workers=num_workers,
              combine=add_fill)
    fill = finish_depth_fill(*sums)

    sketch = {b.name: min(params.per_level + params.oversample, n, b.size) for b in blocks}
    rng = {b.name: np.random.default_rng([params.seed, i]) for i, b in enumerate(blocks)}
    omega = {b.name: rng[b.name].standard_normal((b.size, sketch[b.name]), dtype=np.float32)
             for b in blocks}
    n_pass = 2 + 2 * params.power_iterations
    common = (depth_arr, texture_arr, fill)

    def run(kind, mats, label, combine):
        run_tasks(_pass_task, [(kind, *common, sp, wparams, chunk, mats) for sp in spans],
                  weights, stage=label, progress=progress, num_workers=num_workers,
                  combine=combine)

    # pass 1: moments and the first range sketch
    mom = {b.name: [np.zeros(b.size), 0.0] for b in blocks}
    ys = {b.name: np.zeros((n, sketch[b.name]), dtype=np.float64) for b in blocks}

    def add_moments(_, r):
        for name, (s1, s2, rows) in r.items():
            mom[name][0] += s1
            mom[name][1] += s2
            for a, y in rows:
                ys[name][a:a + len(y)] = y

    run("moments", omega, f"pca 1/{n_pass}", add_moments)
    means = {k: (v[0] / n) for k, v in mom.items()}
    total_var = {k: max(float(v[1] - n * (means[k] @ means[k])) / (n - 1), 0.0)
                 for k, v in mom.items()}
    q = {k: _orth(ys[k] - means[k] @ omega[k]) for k in ys}
    del ys, omega

    pass_no = 2
    while True:
        braw = {b.name: np.zeros((sketch[b.name], b.size), dtype=np.float64) for b in blocks}
        run("project_t", q, f"pca {pass_no}/{n_pass}", _adder(braw))
        pass_no += 1
        bmat = {k: braw[k] - np.outer(q[k].sum(axis=0), means[k]) for k in braw}
        del braw
        if pass_no > n_pass:
            break
        bt = {k: v.T.astype(np.float32) for k, v in bmat.items()}
        ys = {b.name: np.zeros((n, sketch[b.name]), dtype=np.float64) for b in blocks}
        run("project", bt, f"pca {pass_no}/{n_pass}", _row_writer(ys))
        pass_no += 1
        q = {k: _orth(ys[k] - means[k] @ bt[k]) for k in ys}
        del ys, bt

    results = []
    for b in blocks:
        u, s, vt = np.linalg.svd(bmat[b.name], full_matrices=False)
        k = min(params.per_level, len(s))
        comps, proj = vt[:k], (q[b.name] @ u[:, :k]) * s[:k]
        flip = np.sign(comps[np.arange(k), np.abs(comps).argmax(axis=1)])
        flip[flip == 0] = 1.0
        comps, proj = comps * flip[:, None], proj * flip[None, :]
        results.append(BlockPCA(block=b, mean=means[b.name].astype(np.float32),
                                components=comps.astype(np.float32),
                                variance=(s[:k] ** 2) / (n - 1),
                                total_variance=total_var[b.name],
                                projections=proj.astype(np.float32)))
    return select_basis(results, params, fill)


def select_basis(blocks: list, params: PCAParams, depth_fill=None) -> HierarchicalPCA:
    """Choose the similarity basis across blocks by weighted variance.

    Parameters
    ----------
    blocks : list of BlockPCA
    params : PCAParams
    depth_fill : (H, W) float32, optional

    Returns
    -------
    HierarchicalPCA

    Raises
    ------
    CorpusError
        If no block varies at all.
    """
    weight = {"depth": params.depth_weight, "texture": params.texture_weight}
    tv = {m: sum(b.total_variance for b in blocks if b.block.modality == m) for m in weight}
    scale = {m: (weight[m] / tv[m] if tv[m] > 0 else 0.0) for m in weight}
    cands = [(scale[b.block.modality] * float(v), i, j)
             for i, b in enumerate(blocks) for j, v in enumerate(b.variance)]
    cands.sort(key=lambda c: (-c[0], c[1], c[2]))
    chosen = [c for c in cands if c[0] > 0][: params.n_components]
    if not chosen:
        raise CorpusError("the corpus has no variance: every frame is identical (or the "
                          "weights are zero); a similarity metric cannot be made")
    total = sum(weight[m] for m in weight if tv[m] > 0)
    proj = np.stack([blocks[i].projections[:, j] * np.sqrt(scale[blocks[i].block.modality])
                     for _, i, j in chosen], axis=1).astype(np.float32)
    return HierarchicalPCA(
        blocks=blocks,
        selection=[(blocks[i].block.name, j) for _, i, j in chosen],
        weighted_variance=np.array([c[0] for c in chosen]),
        explained=float(sum(c[0] for c in chosen) / total),
        modality_scale=scale,
        projections=proj,
        depth_fill=depth_fill,
    )
