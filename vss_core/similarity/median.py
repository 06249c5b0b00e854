"""Exact 3×3×3 median filter (frames × rows × columns) for float32 volumes.

:func:`median3` equals ``scipy.ndimage.median_filter(x, size=3, mode="reflect")``
element for element, at about 5 ns an element on one core (scipy: ~400-700 ns).
:func:`median3_halo` filters one chunk of a longer segment along the frame axis, so a
caller can stream a session in blocks of frames (one halo frame on each inner side)
and never mix frames across a session boundary (frame f + 1 of one session is not
the successor of its last frame).

Method
------
Only ``min`` and ``max`` are used, so the result is always one of the 27 window values
(never an average) and the loops vectorise (SIMD across a row of pixels):

1. per output frame ``t``, each pixel's three frames ``t-1, t, t+1`` are sorted
   (3 compare-exchanges) into ``lo ≤ mid ≤ hi`` planes, padded by one edge column on
   each side;
2. per output row ``h``, for every padded column the three sorted triples of rows
   ``h-1, h, h+1`` are merged into a sorted column of 9 (Batcher odd-even merges,
   36 min/max);
3. per output pixel ``w``, the 14th smallest of the three sorted 9-columns
   ``w-1, w, w+1`` is ``min(AB[13], max(AB[13-j], C[j-1]) for j = 1..9)``, where ``AB`` holds
   the ranks 4..13 (0-based) of the merge of columns ``w`` and ``w+1`` and ``C`` is column
   ``w-1`` (66 min/max).

Each triple is reused by 9 outputs and each 9-column by 3, about 110 min/max per output
against ~300 for forgetful selection on the raw 27 values.  The networks (generated from
Batcher merges and pruned to the outputs used) are verified exhaustively through the
0-1 principle in ``tests/test_median.py``.

Borders follow scipy's ``mode="reflect"`` (``d c b a | a b c d``): with a 3-wide window
that repeats the edge sample, so indices are clamped.

Exactness: on finite input the output equals scipy's under ``==`` (``np.array_equal``)
and is bit-identical whenever the input holds no ``-0.0``; where ``-0.0`` and ``+0.0``
tie for the median either zero may be returned.  Non-finite input (NaN, ±inf) is
rejected: scipy's result there depends on its selection order.
"""

from __future__ import annotations

import numpy as np

from ..errors import MedianInputError
from ..jit import njit

__all__ = ["MedianInputError", "median3", "median3_halo"]


def _check_input(x, name="x") -> np.ndarray:
    """Validate a (T, H, W) float32 finite array; return it C-contiguous."""
    if not isinstance(x, np.ndarray):
        raise MedianInputError(f"{name} must be a numpy.ndarray, got {type(x).__name__}")
    if x.ndim != 3:
        raise MedianInputError(f"{name} must be 3-D (T, H, W), got ndim={x.ndim} "
                               f"with shape {x.shape}")
    if x.dtype != np.float32:
        raise MedianInputError(f"{name} must be float32, got dtype {x.dtype}")
    x = np.ascontiguousarray(x)
    if x.size:
        bad = _first_nonfinite_frame(x)
        if bad >= 0:
            raise MedianInputError(f"{name} must be finite: frame {bad} of shape {x.shape} "
                                   f"holds NaN or inf")
    return x


def _check_out(out, shape, x) -> np.ndarray:
    """Validate or allocate the output array of ``shape``."""
    if out is None:
        return np.empty(shape, np.float32)
    if not isinstance(out, np.ndarray) or out.dtype != np.float32 or out.shape != shape:
        found = (f"{out.dtype} {out.shape}" if isinstance(out, np.ndarray)
                 else type(out).__name__)
        raise MedianInputError(f"out must be a float32 array of shape {shape}, got {found}")
    if not out.flags.c_contiguous or not out.flags.writeable:
        raise MedianInputError("out must be C-contiguous and writeable")
    if np.may_share_memory(out, x):
        raise MedianInputError("out must not overlap the input (the filter is not in-place)")
    return out


def median3(x: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """3×3×3 median filter with reflect borders, equal to scipy's.

    Parameters
    ----------
    x : (T, H, W) float32
        Frames × rows × columns.  Any size ≥ 0 on each axis (1 and 2 included); values
        must be finite.  A non-contiguous array is copied to C order first.
    out : (T, H, W) float32, optional
        C-contiguous array to write into; must not overlap ``x``.

    Returns
    -------
    (T, H, W) float32
        ``scipy.ndimage.median_filter(x, size=3, mode="reflect")`` (``out`` if given).

    Raises
    ------
    MedianInputError
        (a ``ValueError``) ``x`` not 3-D, not float32, or holding NaN/inf; ``out`` of the
        wrong shape, dtype or layout, or overlapping ``x``.
    """
    x = _check_input(x)
    out = _check_out(out, x.shape, x)
    if x.size:
        _median3_kernel(x, out, 0, x.shape[0])
    return out


def median3_halo(x: np.ndarray, first: bool, last: bool,
                 out: np.ndarray | None = None) -> np.ndarray:
    """Filter the interior frames of one chunk of a segment split along T.

    Parameters
    ----------
    x : (n, H, W) float32
        Consecutive frames of one segment (session): the interior frames, preceded by
        one halo frame unless ``first`` and followed by one unless ``last``.  Finite.
    first : bool
        The chunk starts at the segment's first frame (no leading halo; reflect border).
    last : bool
        The chunk ends at the segment's last frame (no trailing halo; reflect border).
    out : (n - (not first) - (not last), H, W) float32, optional
        C-contiguous array to write into; must not overlap ``x``.

    Returns
    -------
    (n - (not first) - (not last), H, W) float32
        The interior frames of :func:`median3` applied to the whole segment.

    Raises
    ------
    MedianInputError
        As :func:`median3`, or ``x`` has fewer frames than its halos.
    """
    x = _check_input(x)
    t0 = 0 if first else 1
    t1 = x.shape[0] - (0 if last else 1)
    if t1 < t0:
        raise MedianInputError(f"x has {x.shape[0]} frame(s), fewer than its halo frames "
                               f"(first={bool(first)}, last={bool(last)})")
    out = _check_out(out, (t1 - t0, *x.shape[1:]), x)
    if out.size:
        _median3_kernel(x, out, t0, t1)
    return out


@njit(cache=True, nogil=True)
def _first_nonfinite_frame(x):
    """Index of the first frame of ``x`` holding NaN or ±inf, or -1."""
    T, H, W = x.shape
    acc = np.zeros(W, np.float32)
    for t in range(T):
        for h in range(H):
            row = x[t, h]
            for w in range(W):
                acc[w] += row[w] * np.float32(0.0)  # NaN iff row[w] is NaN or inf
        for w in range(W):
            if acc[w] != acc[w]:
                return t
    return -1


@njit(cache=True, nogil=True, fastmath=False)
def _median3_kernel(x, out, t0, t1):
    """out[t - t0] = 3×3×3 median at frame t of x, for t0 <= t < t1 (clamped borders).

    x : (T, H, W) float32 C-contiguous, finite, H, W >= 1; out : (t1 - t0, H, W) float32.
    """
    T, H, W = x.shape
    # sorted frame triples, one edge column of padding on each side
    plo = np.empty((H, W + 2), np.float32)
    pmi = np.empty((H, W + 2), np.float32)
    phi = np.empty((H, W + 2), np.float32)
    col = np.empty((9, W + 2), np.float32)  # sorted 9-columns of the current output row
    for t in range(t0, t1):
        prev = x[max(t - 1, 0)]
        cur = x[t]
        nxt = x[min(t + 1, T - 1)]
        # stage 1: sort each pixel's frames t-1, t, t+1
        for h in range(H):
            pr = prev[h]
            cr = cur[h]
            nr = nxt[h]
            lr = plo[h]
            mr = pmi[h]
            hr = phi[h]
            for w in range(W):
                a = pr[w]
                b = cr[w]
                c = nr[w]
                p = min(a, b)
                q = max(a, b)
                r = min(q, c)
                hr[w + 1] = max(q, c)
                lr[w + 1] = min(p, r)
                mr[w + 1] = max(p, r)
            lr[0] = lr[1]
            mr[0] = mr[1]
            hr[0] = hr[1]
            lr[W + 1] = lr[W]
            mr[W + 1] = mr[W]
            hr[W + 1] = hr[W]
        for h in range(H):
            r0 = max(h - 1, 0)
            r1 = h
            r2 = min(h + 1, H - 1)
            # stage 2: merge the triples of rows h-1, h, h+1 into sorted 9-columns
            for w in range(W + 2):
                lo0 = plo[r0, w]
                mi0 = pmi[r0, w]
                hi0 = phi[r0, w]
                lo1 = plo[r1, w]
                mi1 = pmi[r1, w]
                hi1 = phi[r1, w]
                lo2 = plo[r2, w]
                mi2 = pmi[r2, w]
                hi2 = phi[r2, w]
                u0 = min(lo0, lo1)
                u1 = max(lo0, lo1)
                u2 = min(hi0, hi1)
                u3 = max(hi0, hi1)
                u4 = min(u2, u1)
                u5 = max(u2, u1)
                u6 = min(mi0, mi1)
                u7 = max(mi0, mi1)
                u8 = min(u6, u4)
                u9 = max(u6, u4)
                u10 = min(u7, u5)
                u11 = max(u7, u5)
                s0 = min(u0, lo2)
                u12 = max(u0, lo2)
                u13 = min(u11, u12)
                u14 = max(u11, u12)
                u15 = min(u9, hi2)
                u16 = max(u9, hi2)
                u17 = min(u15, u13)
                u18 = max(u15, u13)
                u19 = min(u16, u14)
                u20 = max(u16, u14)
                u21 = min(u8, mi2)
                u22 = max(u8, mi2)
                u23 = min(u3, u22)
                u24 = max(u3, u22)
                u25 = min(u10, u23)
                u26 = max(u10, u23)
                s1 = min(u21, u17)
                s2 = max(u21, u17)
                s3 = min(u25, u18)
                s4 = max(u25, u18)
                s5 = min(u26, u19)
                s6 = max(u26, u19)
                s7 = min(u24, u20)
                s8 = max(u24, u20)
                col[0, w] = s0
                col[1, w] = s1
                col[2, w] = s2
                col[3, w] = s3
                col[4, w] = s4
                col[5, w] = s5
                col[6, w] = s6
                col[7, w] = s7
                col[8, w] = s8
            # stage 3: 14th smallest of the 9-columns w-1 (a), w (b), w+1 (c)
            orow = out[t - t0, h]
            for w in range(W):
                a0 = col[0, w + 0]
                a1 = col[1, w + 0]
                a2 = col[2, w + 0]
                a3 = col[3, w + 0]
                a4 = col[4, w + 0]
                a5 = col[5, w + 0]
                a6 = col[6, w + 0]
                a7 = col[7, w + 0]
                a8 = col[8, w + 0]
                b0 = col[0, w + 1]
                b1 = col[1, w + 1]
                b2 = col[2, w + 1]
                b3 = col[3, w + 1]
                b4 = col[4, w + 1]
                b5 = col[5, w + 1]
                b6 = col[6, w + 1]
                b7 = col[7, w + 1]
                b8 = col[8, w + 1]
                c0 = col[0, w + 2]
                c1 = col[1, w + 2]
                c2 = col[2, w + 2]
                c3 = col[3, w + 2]
                c4 = col[4, w + 2]
                c5 = col[5, w + 2]
                c6 = col[6, w + 2]
                c7 = col[7, w + 2]
                c8 = col[8, w + 2]
                v0 = max(b0, c0)
                v1 = min(b8, c8)
                v2 = min(v1, v0)
                v3 = max(v1, v0)
                v4 = min(b4, c4)
                v5 = max(b4, c4)
                v6 = min(v4, v2)
                v7 = max(v4, v2)
                v8 = min(v5, v3)
                v9 = max(v5, v3)
                v10 = min(b2, c2)
                v11 = max(b2, c2)
                v12 = min(b6, c6)
                v13 = max(b6, c6)
                v14 = min(v12, v11)
                v15 = max(v12, v11)
                v16 = max(v10, v6)
                v17 = min(v14, v7)
                v18 = max(v14, v7)
                v19 = min(v15, v8)
                v20 = max(v15, v8)
                v21 = min(v13, v9)
                v22 = max(b1, c1)
                v23 = min(b5, c5)
                v24 = max(b5, c5)
                v25 = min(v23, v22)
                v26 = max(v23, v22)
                v27 = min(b3, c3)
                v28 = max(b3, c3)
                v29 = min(b7, c7)
                v30 = min(v29, v28)
                v31 = max(v29, v28)
                v32 = min(v27, v25)
                v33 = max(v27, v25)
                v34 = min(v30, v26)
                v35 = max(v30, v26)
                v36 = min(v31, v24)
                v37 = max(v31, v24)
                v38 = max(v32, v16)
                v39 = min(v33, v17)
                v40 = max(v33, v17)
                v41 = min(v34, v18)
                v42 = max(v34, v18)
                v43 = min(v35, v19)
                v44 = max(v35, v19)
                v45 = min(v36, v20)
                v46 = max(v36, v20)
                v47 = min(v37, v21)
                v48 = max(v46, a0)
                v49 = max(v45, a1)
                v50 = max(v44, a2)
                v51 = max(v43, a3)
                v52 = max(v42, a4)
                v53 = max(v41, a5)
                v54 = max(v40, a6)
                v55 = max(v39, a7)
                v56 = max(v38, a8)
                v57 = min(v47, v48)
                v58 = min(v57, v49)
                v59 = min(v58, v50)
                v60 = min(v59, v51)
                v61 = min(v60, v52)
                v62 = min(v61, v53)
                v63 = min(v62, v54)
                v64 = min(v63, v55)
                med = min(v64, v56)
                orow[w] = med
