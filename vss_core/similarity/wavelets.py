"""Non-standard 2-D Haar decomposition (Stollnitz, DeRose & Salesin 1995).

Each level applies one orthonormal Haar step to the rows and then to the columns
of the current approximation only (the "non-standard" scheme: alternate row and
column passes level by level), giving a half-size approximation and three detail
sub-bands.

Normalisation
    Orthonormal: ``a = (x0 + x1) / sqrt(2)``, ``d = (x0 - x1) / sqrt(2)``, so the
    transform preserves the sum of squares (Parseval) and the coefficients equal
    PyWavelets' ``wavedec2(x, "haar")`` exactly, with sub-bands in PyWavelets'
    order ``(H, V, D)``: H differences vertically adjacent pixels, V horizontally
    adjacent ones, D both.

Sizes that are not powers of two
    No padding: a level exists only while both sides are even, so a side of
    200 = 8 * 25 gives at most 3 levels and a 25 x 25 approximation (512 gives 9
    and a 1 x 1 one).  The coarsest approximation is kept as its own block
    ("level 0"); the transform of the unpadded image stays exact and invertible.

Levels are numbered from the finest: level 1 has sub-bands of half the frame's
size.  Arrays keep any leading axes (frames, channels) untouched.
"""

from __future__ import annotations

import numpy as np

from ..jit import njit

__all__ = ["max_levels", "haar2d", "haar_step", "ihaar2d", "level_shapes"]

_S = np.float32(1.0 / np.sqrt(2.0))
_HALF = np.float32(0.5)  # two orthonormal steps: (1 / sqrt 2) ** 2


@njit(cache=True, nogil=True)
def _haar_planes(x, ll, det):  # pragma: no cover - compiled
    n_planes, rows, cols = x.shape
    for k in range(n_planes):
        for i in range(rows // 2):
            r0 = x[k, 2 * i]
            r1 = x[k, 2 * i + 1]
            for j in range(cols // 2):
                a = r0[2 * j]
                b = r0[2 * j + 1]
                c = r1[2 * j]
                d = r1[2 * j + 1]
                ll[k, i, j] = ((a + b) + (c + d)) * _HALF
                det[0, k, i, j] = ((a + b) - (c + d)) * _HALF
                det[1, k, i, j] = ((a - b) + (c - d)) * _HALF
                det[2, k, i, j] = ((a - b) - (c - d)) * _HALF


def haar_step(planes: np.ndarray):
    """One non-standard Haar level of a stack of images (compiled kernel).

    Parameters
    ----------
    planes : (K, H, W) float32
        H and W even.

    Returns
    -------
    approx : (K, H / 2, W / 2) float32
    details : (3, K, H / 2, W / 2) float32
        Sub-bands (H, V, D), each plane contiguous.
    """
    x = np.ascontiguousarray(planes, dtype=np.float32)
    if x.ndim != 3 or x.shape[1] % 2 or x.shape[2] % 2:
        raise ValueError(f"haar_step needs (K, H, W) with even H and W, got {x.shape}")
    k, h, w = x.shape
    ll = np.empty((k, h // 2, w // 2), dtype=np.float32)
    det = np.empty((3, k, h // 2, w // 2), dtype=np.float32)
    _haar_planes(x, ll, det)
    return ll, det


def max_levels(shape) -> int:
    """Levels a (H, W) image allows: how often both sides can be halved evenly."""
    h, w = (int(s) for s in shape)
    n = 0
    while h % 2 == 0 and w % 2 == 0 and h >= 2 and w >= 2:
        h, w, n = h // 2, w // 2, n + 1
    return n


def level_shapes(shape, levels: int) -> list[tuple[int, int]]:
    """Sub-band (h, w) of levels 1..levels, then the approximation's (h, w)."""
    h, w = (int(s) for s in shape)
    out = []
    for _ in range(levels):
        h, w = h // 2, w // 2
        out.append((h, w))
    out.append((h, w))
    return out


def _check(x: np.ndarray, levels: int | None) -> int:
    if x.ndim < 2:
        raise ValueError(f"haar2d needs an array of at least 2 dimensions, got shape {x.shape}")
    most = max_levels(x.shape[-2:])
    if levels is None:
        return most
    if not 0 <= levels <= most:
        raise ValueError(f"{levels} Haar levels requested for {x.shape[-2]}x{x.shape[-1]} "
                         f"images; at most {most} fit without padding")
    return int(levels)


def _step(a: np.ndarray):
    lead, (h, w) = a.shape[:-2], a.shape[-2:]
    ll, det = haar_step(a.reshape(-1, h, w))
    return (ll.reshape(*lead, h // 2, w // 2),
            np.moveaxis(det, 0, 1).reshape(*lead, 3, h // 2, w // 2))


def haar2d(x: np.ndarray, levels: int | None = None):
    """Non-standard orthonormal Haar decomposition over the last two axes.

    Parameters
    ----------
    x : (..., H, W) float32
        Images (any leading axes, e.g. frames or frames x channels); must be finite.
    levels : int, optional
        Number of levels (default: all that fit, see :func:`max_levels`).

    Returns
    -------
    approx : (..., H / 2**L, W / 2**L) float32
        The coarsest approximation ("level 0").
    details : list of (..., 3, H / 2**m, W / 2**m) float32
        ``details[m - 1]`` is level ``m`` (1 = finest), sub-bands (H, V, D).
    """
    x = np.asarray(x, dtype=np.float32)
    levels = _check(x, levels)
    details = []
    a = x
    for _ in range(levels):
        a, det = _step(a)
        details.append(det)
    return a, details


def ihaar2d(approx: np.ndarray, details) -> np.ndarray:
    """Inverse of :func:`haar2d`.

    Parameters
    ----------
    approx : (..., h, w) float32
    details : list of (..., 3, h_m, w_m) float32
        As returned by :func:`haar2d` (finest first).

    Returns
    -------
    (..., H, W) float32
    """
    a = np.asarray(approx, dtype=np.float32)
    for det in reversed(details):
        h, v, d = det[..., 0, :, :], det[..., 1, :, :], det[..., 2, :, :]
        lo = np.empty(a.shape[:-1] + (2 * a.shape[-1],), dtype=np.float32)
        hi = np.empty_like(lo)
        lo[..., 0::2], lo[..., 1::2] = (a + v) * _S, (a - v) * _S
        hi[..., 0::2], hi[..., 1::2] = (h + d) * _S, (h - d) * _S
        out = np.empty(lo.shape[:-2] + (2 * lo.shape[-2], lo.shape[-1]), dtype=np.float32)
        out[..., 0::2, :], out[..., 1::2, :] = (lo + hi) * _S, (lo - hi) * _S
        a = out
    return a
