"""Per-frame wavelet features: the blocks (modality x level) the hierarchical PCA works on.

For a span of frames of one session this module reads the corpus chunk by chunk,
fills depth holes, decomposes depth and each texture channel with the non-standard
Haar transform (:mod:`vss_core.wavelets`), median-filters the finest level(s) over
3 x 3 x 3 (frames x rows x columns, :mod:`vss_core.median`) without ever mixing two
sessions, and yields one ``(n, D_block)`` float32 matrix per block.

NaN holes in depth
    Before the transform every NaN depth pixel is replaced by that pixel's mean over
    all frames where it is finite (the "fill" map, computed by :func:`depth_fill`
    in one streaming pass; pixels never seen take the mean of the others).  A hole
    therefore looks like the average face there: it adds no coefficient energy of
    its own and never turns the metric into NaN.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from .median import median3_halo
from .params import WaveletParams
from .wavelets import haar2d, level_shapes, max_levels

__all__ = ["Block", "block_layout", "depth_fill_partial", "finish_depth_fill", "iter_features",
           "session_spans"]


@dataclass(frozen=True)
class Block:
    """One PCA block: a level (or the approximation) of one modality.

    Attributes
    ----------
    name : str
        ``"depth/L1"`` (finest) ... ``"depth/A"`` (approximation).
    modality : {"depth", "texture"}
    level : int
        1 = finest; 0 = the approximation.
    size : int
        Coefficients per frame.
    """

    name: str
    modality: str
    level: int
    size: int


def _levels(shape, requested):
    most = max_levels(shape)
    if requested is None:
        return most
    if requested > most:
        raise ValueError(f"{requested} Haar levels requested for {shape[0]}x{shape[1]} frames; "
                         f"at most {most} fit without padding")
    return requested


def block_layout(depth_shape, texture_shape, params: WaveletParams) -> list[Block]:
    """The blocks of a corpus, finest first within each modality."""
    out = []
    for modality, shape, req, channels in (("depth", depth_shape, params.depth_levels, 1),
                                           ("texture", texture_shape, params.texture_levels, 3)):
        levels = _levels(shape, req)
        shapes = level_shapes(shape, levels)
        for m in range(1, levels + 1):
            h, w = shapes[m - 1]
            out.append(Block(f"{modality}/L{m}", modality, m, channels * 3 * h * w))
        h, w = shapes[-1]
        out.append(Block(f"{modality}/A", modality, 0, channels * h * w))
    return out


def session_spans(sessions, span: int) -> list[tuple[int, int, int, int]]:
    """Split every session into spans of about ``span`` frames.

    Returns
    -------
    list of (lo, hi, session_lo, session_hi)
        Corpus frame ranges, with the bounds of the session each lies in.
    """
    out = []
    for s in sessions:
        a, n = int(s["frame_start"]), int(s["n_frames"])
        k = max(1, round(n / span))
        edges = np.linspace(a, a + n, k + 1).round().astype(int)
        out += [(int(lo), int(hi), a, a + n) for lo, hi in zip(edges[:-1], edges[1:]) if hi > lo]
    return out


def depth_fill_partial(depth_arr, lo: int, hi: int, chunk: int):
    """Sums and counts of finite depth per pixel over frames ``lo:hi``.

    Returns
    -------
    (sum (H, W) float64, count (H, W) int64)
    """
    total = np.zeros(depth_arr.shape[1:], dtype=np.float64)
    count = np.zeros(depth_arr.shape[1:], dtype=np.int64)
    for a in range(lo, hi, chunk):
        d = depth_arr[a:min(a + chunk, hi)]
        ok = np.isfinite(d)
        total += np.where(ok, d, 0).sum(axis=0)
        count += ok.sum(axis=0)
    return total, count


def finish_depth_fill(total: np.ndarray, count: np.ndarray) -> np.ndarray:
    """Per-pixel mean of finite depth; never-seen pixels get the overall mean.

    Returns
    -------
    (H, W) float32
    """
    seen = count > 0
    fill = np.full(total.shape, total[seen].sum() / max(count[seen].sum(), 1) if seen.any()
                   else 0.0)
    fill[seen] = total[seen] / count[seen]
    return fill.astype(np.float32)


def _transform(frames: np.ndarray, levels: int, median_levels: int, first: bool, last: bool,
               halo_lo: int, halo_hi: int) -> list[np.ndarray]:
    """Haar + median of (T, C, H, W) frames (with halos); list of (n, D) per block."""
    approx, details = haar2d(frames, levels)
    t = frames.shape[0]
    keep = slice(halo_lo, t - halo_hi)
    out = []
    for m, det in enumerate(details, start=1):  # det (T, C, 3, h, w)
        if m <= median_levels:
            filt = np.empty((t - halo_lo - halo_hi, *det.shape[1:]), dtype=np.float32)
            for c in range(det.shape[1]):
                for b in range(3):
                    filt[:, c, b] = median3_halo(np.ascontiguousarray(det[:, c, b]),
                                                 first=first, last=last)
            out.append(filt.reshape(filt.shape[0], -1))
        else:
            out.append(det[keep].reshape(t - halo_lo - halo_hi, -1))
    out.append(approx[keep].reshape(t - halo_lo - halo_hi, -1))
    return out


def iter_features(depth_arr, texture_arr, fill: np.ndarray, lo: int, hi: int,
                  session_lo: int, session_hi: int, params: WaveletParams,
                  chunk: int) -> Iterator[tuple[int, int, dict[str, np.ndarray]]]:
    """Wavelet features of frames ``lo:hi`` (inside one session), chunk by chunk.

    Parameters
    ----------
    depth_arr : zarr array (F, H, W) float32
    texture_arr : zarr array (F, TH, TW, 3)
    fill : (H, W) float32
        Depth hole fill (see module notes).
    lo, hi : int
        Corpus frames to produce.
    session_lo, session_hi : int
        Bounds of the session: the temporal median never looks beyond them.
    params : WaveletParams
    chunk : int
        Frames read per step.

    Yields
    ------
    (a, b, features)
        ``features[block name]`` is ``(b - a, D) float32`` for frames ``a:b``.
    """
    dl = _levels(depth_arr.shape[1:], params.depth_levels)
    tl = _levels(texture_arr.shape[1:3], params.texture_levels)
    names = [b.name for b in block_layout(depth_arr.shape[1:], texture_arr.shape[1:3], params)]
    med = params.median_levels
    for a in range(lo, hi, chunk):
        b = min(a + chunk, hi)
        first, last = a == session_lo, b == session_hi
        r0, r1 = (a if first else a - 1), (b if last else b + 1)
        d = depth_arr[r0:r1]
        d = np.where(np.isfinite(d), d, fill[None]).astype(np.float32)[:, None]
        t = np.moveaxis(np.asarray(texture_arr[r0:r1], dtype=np.float32), -1, 1)
        blocks = _transform(d, dl, med, first, last, a - r0, r1 - b)
        blocks += _transform(np.ascontiguousarray(t), tl, med, first, last, a - r0, r1 - b)
        yield a, b, dict(zip(names, blocks))
