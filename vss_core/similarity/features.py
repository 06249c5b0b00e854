"""Per-frame wavelet features: the blocks (modality x level) the hierarchical PCA works on.

For a span of frames of one session this module reads the corpus, removes the head
motion (when given a stabiliser, :mod:`vss_core.similarity.warp`), fills depth holes, decomposes depth and each texture channel with the non-standard
Haar transform (:mod:`vss_core.similarity.wavelets`), median-filters the finest level(s) over
3 x 3 x 3 (frames x rows x columns, :mod:`vss_core.similarity.median`) without ever mixing two
sessions, and returns the coefficients of each block as ``(G, n, m)`` float32 groups.

NaN holes in depth
    Before the transform every NaN depth pixel is replaced by that pixel's mean over
    all frames where it is finite (the "fill" map, computed by :func:`depth_fill`
    in one streaming pass; pixels never seen take the mean of the others).  A hole
    therefore looks like the average face there: it adds no coefficient energy of
    its own and never turns the metric into NaN.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..params import WaveletParams
from .median import median3_halo
from .warp import texture_planes
from .wavelets import haar_step, level_shapes, max_levels

__all__ = ["Block", "block_layout", "depth_fill_partial", "depth_offset", "finish_depth_fill",
           "span_features", "session_spans"]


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


def depth_fill_partial(depth_arr, lo: int, hi: int, chunk: int, stab=None):
    """Sums and counts of finite depth per pixel over frames ``lo:hi``.

    Parameters
    ----------
    stab : Stabiliser, optional
        Stabilise the frames first (:class:`vss_core.similarity.warp.Stabiliser`).

    Returns
    -------
    (sum (H, W) float64, count (H, W) int64)
    """
    total = np.zeros(depth_arr.shape[1:], dtype=np.float64)
    count = np.zeros(depth_arr.shape[1:], dtype=np.int64)
    for a in range(lo, hi, chunk):
        d = depth_arr[a:min(a + chunk, hi)]
        if stab is not None:
            d = stab.frames(a, d)[0]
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


def _transform(planes: np.ndarray, channels: int, levels: int, median_levels: int,
               first: bool, last: bool, halo_lo: int, halo_hi: int) -> list[np.ndarray]:
    """Haar + median of frames as planes ``(C * T, H, W)`` (channel-major, with halos).

    Returns one ``(G, n, m)`` array per block, finest level first, then the
    approximation (see :func:`span_features` for the layout).
    """
    t = planes.shape[0] // channels
    n = t - halo_lo - halo_hi
    out = []
    approx = planes
    for m in range(1, levels + 1):
        approx, det = haar_step(approx)  # det (3, C*T, h, w)
        h, w = det.shape[-2:]
        det = det.reshape(3 * channels, t, h, w)  # g = band * C + c
        if m <= median_levels:
            filt = np.empty((3 * channels, n, h, w), dtype=np.float32)
            for g in range(3 * channels):
                median3_halo(det[g], first=first, last=last, out=filt[g])
            out.append(filt.reshape(3 * channels, n, h * w))
        else:
            out.append(det[:, halo_lo:t - halo_hi].reshape(3 * channels, n, h * w))
    h, w = approx.shape[-2:]
    out.append(approx.reshape(channels, t, h * w)[:, halo_lo:t - halo_hi])
    return out


def depth_offset(fill: np.ndarray) -> float:
    """The constant subtracted from depth before the transform (mean of the fill map).

    PCA is blind to it (it only moves the approximation's mean); it keeps float32
    coefficients small, so sums of squares lose no precision.
    """
    return float(np.mean(fill, dtype=np.float64))


def span_features(depth_arr, texture_arr, fill: np.ndarray, lo: int, hi: int,
                  session_lo: int, session_hi: int, params: WaveletParams,
                  stab=None) -> dict:
    """Wavelet features of frames ``lo:hi`` (inside one session).

    Parameters
    ----------
    depth_arr : zarr array (F, H, W) float32
    texture_arr : zarr array (F, TH, TW, 3)
    fill : (H, W) float32
        Depth hole fill (see module notes).
    lo, hi : int
        Corpus frames to produce.
    session_lo, session_hi : int
        Bounds of the session: the temporal median never looks beyond them (one
        frame of halo is read on each side that is not a session boundary).
    params : WaveletParams
    stab : Stabiliser, optional
        Stabilise the frames (head pose removed) before the transform
        (:class:`vss_core.similarity.warp.Stabiliser`, covering the frames read).

    Returns
    -------
    dict of str to (G, n, m) float32
        For each block, ``G`` groups (sub-band x channel, ``g = band * C + c``; for the
        approximation ``g = c``) of ``m`` pixels each, for ``n = hi - lo`` frames.  The
        block's feature vector of frame ``i`` is ``x[:, i, :].ravel()`` (D = G * m).
    """
    dl = _levels(depth_arr.shape[1:], params.depth_levels)
    tl = _levels(texture_arr.shape[1:3], params.texture_levels)
    names = [b.name for b in block_layout(depth_arr.shape[1:], texture_arr.shape[1:3], params)]
    first, last = lo == session_lo, hi == session_hi
    r0, r1 = (lo if first else lo - 1), (hi if last else hi + 1)
    halo_lo, halo_hi = lo - r0, r1 - hi
    med = params.median_levels
    d = depth_arr[r0:r1]
    tex = np.asarray(texture_arr[r0:r1])
    if stab is not None:
        d, t = stab.span(r0, d, tex)  # t: (3, T, TH, TW) planes
    else:
        t = texture_planes(tex)  # (3, T, TH, TW) float32
    del tex
    d = np.where(np.isfinite(d), d, fill[None]).astype(np.float32)
    d -= np.float32(depth_offset(fill))
    blocks = _transform(d, 1, dl, med, first, last, halo_lo, halo_hi)
    del d
    t = t.reshape(-1, *t.shape[2:])  # (3 * T, TH, TW), channel-major planes (a view)
    blocks += _transform(t, 3, tl, med, first, last, halo_lo, halo_hi)
    return dict(zip(names, blocks))
