"""Resampling frames into the reference head pose (the kernels of head stabilisation).

A frame whose head sits at pose ``(R, t)`` about the centre ``c`` (see
:mod:`vss_core.geometry`) is *stabilised* by moving every surface point back,
``Q = R^T (X - c - t) + c``, and seeing the moved surface along the optical axis again.
Written ``Q = A (X - c) + c + b`` with ``A = R^T`` and ``b = -R^T t``.

Depth: for every output pixel ``p`` the frame point ``X`` with ``Q(X).xy = p`` is found
by a fixed-point iteration on the frame's depth map (bilinear, NaN-aware: a sample is a
surface when at least half of its bilinear weight lies on finite pixels); the output is
``Q(X).z``, NaN where the frame has no surface there.  Where the frame has no surface
the iteration continues on a *fallback* depth (the reference surface), so the mapping
stays smooth.  Texture: the displacement from output pixel to frame position, known at
depth-pixel centres, is interpolated bilinearly at texture-pixel centres and the
texture sampled there (bilinear, edges clamped).

Both kernels are compiled (numba) and take one frame; :class:`Stabiliser` applies them
to runs of corpus frames given their poses, leaving frames that moved less than a
threshold exactly as captured.
"""

from __future__ import annotations

import functools

import numpy as np

from ..jit import njit

__all__ = ["Stabiliser", "warp_depth", "warp_texture", "texture_planes", "inverse_matrices",
           "max_shift_mm"]

_ITERATIONS = 4  # fixed-point steps: on the fallback surface, then the frame's own


@njit(cache=True, nogil=True, inline="always")  # the depth warp 1.15x faster
def _sample_nan(img, r, c):  # pragma: no cover - compiled
    """Bilinear sample of (H, W) float32 at pixel coordinates (r, c), NaN-aware: NaN
    outside the map or where less than half of the bilinear weight is on finite pixels."""
    h, w = img.shape
    inside = (r >= -0.5) & (c >= -0.5) & (r <= h - 0.5) & (c <= w - 0.5)
    r = min(max(r, 0.0), h - 1.0)
    c = min(max(c, 0.0), w - 1.0)
    r0 = min(int(r), max(h - 2, 0))
    c0 = min(int(c), max(w - 2, 0))
    r1 = min(r0 + 1, h - 1)
    c1 = min(c0 + 1, w - 1)
    fr = r - r0
    fc = c - c0
    acc = 0.0
    wsum = 0.0
    for v, wt in ((img[r0, c0], (1.0 - fr) * (1.0 - fc)), (img[r0, c1], (1.0 - fr) * fc),
                  (img[r1, c0], fr * (1.0 - fc)), (img[r1, c1], fr * fc)):
        ok = v == v
        acc += wt * v if ok else 0.0
        wsum += wt if ok else 0.0
    if wsum < 0.5 or not inside:
        return np.nan
    return acc / wsum


@njit(cache=True, nogil=True, inline="always")  # the depth warp 1.15x faster
def _sample(img, r, c):  # pragma: no cover - compiled
    """Bilinear sample of a finite (H, W) float32 image, coordinates clamped."""
    h, w = img.shape
    r = min(max(r, 0.0), h - 1.0)
    c = min(max(c, 0.0), w - 1.0)
    r0 = min(int(r), max(h - 2, 0))
    c0 = min(int(c), max(w - 2, 0))
    r1 = min(r0 + 1, h - 1)
    c1 = min(c0 + 1, w - 1)
    fr = r - r0
    fc = c - c0
    top = img[r0, c0] + (img[r0, c1] - img[r0, c0]) * fc
    bot = img[r1, c0] + (img[r1, c1] - img[r1, c0]) * fc
    return top + (bot - top) * fr


@njit(cache=True, nogil=True)
def _warp_depth_kernel(depth, fallback, a, b, cen, py, px, out, disp):  # pragma: no cover
    h, w = depth.shape
    a00, a01, a02 = a[0, 0], a[0, 1], a[0, 2]
    a10, a11, a12 = a[1, 0], a[1, 1], a[1, 2]
    a20, a21, a22 = a[2, 0], a[2, 1], a[2, 2]
    c0, c1, c2 = cen[0], cen[1], cen[2]
    b0, b1, b2 = b[0], b[1], b[2]
    iy, ix = 1.0 / py, 1.0 / px
    qx = np.empty(w)
    qy = np.empty(w)
    xs = np.empty(w)
    for k in range(w):
        xs[k] = (k + 0.5 - 0.5 * w) * px
    for r in range(h):
        y = (r + 0.5 - 0.5 * h) * py
        for k in range(w):
            qx[k] = xs[k]
            qy[k] = y
        # iterations outside, pixels inside: the pixels of a row are independent, so
        # their (latency-bound) iterations overlap
        for it in range(_ITERATIONS):
            last = it == _ITERATIONS - 1
            for k in range(w):
                rr = qy[k] * iy + 0.5 * h - 0.5
                cc = qx[k] * ix + 0.5 * w - 0.5
                if last:  # a final step on the frame's own surface where it has one
                    zz = _sample_nan(depth, rr, cc)
                    if zz != zz:
                        zz = _sample(fallback, rr, cc)
                else:  # converge on the smooth fallback surface first
                    zz = _sample(fallback, rr, cc)
                ux = qx[k] - c0
                uy = qy[k] - c1
                uz = zz - c2
                qx[k] -= a00 * ux + a01 * uy + a02 * uz + c0 + b0 - xs[k]
                qy[k] -= a10 * ux + a11 * uy + a12 * uz + c1 + b1 - y
        for k in range(w):
            z = _sample_nan(depth, qy[k] * iy + 0.5 * h - 0.5, qx[k] * ix + 0.5 * w - 0.5)
            disp[0, r, k] = (qy[k] - y) * iy
            disp[1, r, k] = (qx[k] - xs[k]) * ix
            if z == z:
                out[r, k] = (a20 * (qx[k] - c0) + a21 * (qy[k] - c1) + a22 * (z - c2)
                             + c2 + b2)
            else:
                out[r, k] = np.nan


@njit(cache=True, nogil=True)
def _warp_texture_kernel(tex, lut, disp, out, i_out):  # pragma: no cover - compiled
    """Warp ``tex (TH, TW, C)`` into ``out[:, i_out] (C, TH, TW)`` float32.

    ``tex`` is float32 with ``lut`` None, or a float16 texture's bits (uint16) with
    ``lut`` the (65536,) float32 value of every bit pattern (:func:`_half_table`): the
    exact conversion, done as each texel is read.  ``out`` is (C, N, TH, TW) -- any
    strides, e.g. a pixel-major (TH, TW, C) array seen as ``transpose(2, 0, 1)[:, None]``.
    """
    th, tw, ch = tex.shape
    h, w = disp.shape[1], disp.shape[2]
    sy = h / th
    sx = w / tw
    col0 = np.empty(tw, np.int64)
    colf = np.empty(tw)
    for j in range(tw):
        dc = min(max((j + 0.5) * sx - 0.5, 0.0), w - 1.0)
        c0 = min(int(dc), max(w - 2, 0))
        col0[j] = c0
        colf[j] = dc - c0
    c1_off = 1 if w > 1 else 0
    rdy = np.empty(w)
    rdx = np.empty(w)
    for i in range(th):
        dr = min(max((i + 0.5) * sy - 0.5, 0.0), h - 1.0)
        r0 = min(int(dr), max(h - 2, 0))
        r1 = min(r0 + 1, h - 1)
        fr = dr - r0
        for k in range(w):  # the displacement (texture pixels) interpolated to this row
            rdy[k] = (disp[0, r0, k] + (disp[0, r1, k] - disp[0, r0, k]) * fr) / sy
            rdx[k] = (disp[1, r0, k] + (disp[1, r1, k] - disp[1, r0, k]) * fr) / sx
        for j in range(tw):
            c0 = col0[j]
            fc = colf[j]
            ti = i + rdy[c0] + (rdy[c0 + c1_off] - rdy[c0]) * fc
            tj = j + rdx[c0] + (rdx[c0 + c1_off] - rdx[c0]) * fc
            if ti < 0.0:
                ti = 0.0
            if ti > th - 1.0:
                ti = th - 1.0
            if tj < 0.0:
                tj = 0.0
            if tj > tw - 1.0:
                tj = tw - 1.0
            a0 = int(ti)
            b0 = int(tj)
            if a0 > th - 2:
                a0 = max(th - 2, 0)
            if b0 > tw - 2:
                b0 = max(tw - 2, 0)
            a1 = min(a0 + 1, th - 1)
            b1 = min(b0 + 1, tw - 1)
            gi = np.float32(ti - a0)
            gj = np.float32(tj - b0)
            for q in range(ch):
                if lut is None:  # (numba compiles only the branch the types allow)
                    p00 = tex[a0, b0, q]
                    p01 = tex[a0, b1, q]
                    p10 = tex[a1, b0, q]
                    p11 = tex[a1, b1, q]
                else:
                    p00 = lut[tex[a0, b0, q]]
                    p01 = lut[tex[a0, b1, q]]
                    p10 = lut[tex[a1, b0, q]]
                    p11 = lut[tex[a1, b1, q]]
                top = p00 + (p01 - p00) * gj
                bot = p10 + (p11 - p10) * gj
                out[q, i_out, i, j] = top + (bot - top) * gi


@njit(cache=True, nogil=True)
def _planes_kernel(tex, lut, out, i_out):  # pragma: no cover - compiled
    """``tex (TH, TW, C)`` as captured into ``out[:, i_out] (C, TH, TW)`` float32
    (``tex`` and ``lut`` as for :func:`_warp_texture_kernel`)."""
    th, tw, ch = tex.shape
    for i in range(th):
        for j in range(tw):
            for q in range(ch):
                if lut is None:
                    out[q, i_out, i, j] = tex[i, j, q]
                else:
                    out[q, i_out, i, j] = lut[tex[i, j, q]]


@functools.cache
def _half_table() -> np.ndarray:
    """(65536,) float32, read-only: the value of every float16 bit pattern (exact)."""
    table = np.arange(65536, dtype=np.uint16).view(np.float16).astype(np.float32)
    table.setflags(write=False)  # shared by every warp: nobody may change it
    return table


def _texels(texture: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
    """``(tex, lut)`` for the texture kernels: a float16 texture as its uint16 bits and
    :func:`_half_table` (numba has no float16, and numpy's float16 conversion costs
    more than the warp), anything else as float32 and None."""
    t = np.asarray(texture)
    if t.dtype == np.float16:
        return np.ascontiguousarray(t).view(np.uint16), _half_table()
    return np.ascontiguousarray(t, dtype=np.float32), None


def texture_planes(texture: np.ndarray) -> np.ndarray:
    """Textures as channel planes, as captured.

    Parameters
    ----------
    texture : (n, TH, TW, C) float16 or float32

    Returns
    -------
    (C, n, TH, TW) float32
        Equal to ``np.moveaxis(texture, -1, 0).astype(np.float32)``, in 0.35-0.6x its
        time for float16 (measured on 512x512 frames).
    """
    tex, lut = _texels(texture)
    n, th, tw, ch = tex.shape
    out = np.empty((ch, n, th, tw), dtype=np.float32)
    for i in range(n):
        _planes_kernel(tex[i], lut, out, i)
    return out


def inverse_matrices(rot: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(A, b)`` of the stabilising map ``Q = A (X - c) + c + b`` for a pose ``(R, t)``.

    Parameters
    ----------
    rot : (3, 3) float
    t : (3,) float

    Returns
    -------
    A : (3, 3) float64
    b : (3,) float64
    """
    a = np.asarray(rot, dtype=np.float64).T
    return np.ascontiguousarray(a), -a @ np.asarray(t, dtype=np.float64)


def warp_depth(depth: np.ndarray, a: np.ndarray, b: np.ndarray, centre, pixel_mm,
               fallback: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Stabilise one depth map.

    Parameters
    ----------
    depth : (H, W) float32
        mm, NaN where there is no surface.
    a, b : (3, 3), (3,) float64
        The stabilising map (:func:`inverse_matrices`).
    centre : (3,) float
        Rotation centre, mm.
    pixel_mm : (float, float)
        Pitch (rows, cols).
    fallback : (H, W) float32
        Finite depth to iterate on where the frame has no surface.

    Returns
    -------
    depth : (H, W) float32
        The stabilised map.
    disp : (2, H, W) float64
        Per output pixel, the offset (rows, cols, in depth pixels) to the frame
        position it shows (for :func:`warp_texture`).
    """
    d = np.ascontiguousarray(depth, dtype=np.float32)
    out = np.empty_like(d)
    disp = np.empty((2, *d.shape), dtype=np.float64)
    _warp_depth_kernel(d, np.ascontiguousarray(fallback, dtype=np.float32),
                       np.ascontiguousarray(a, dtype=np.float64),
                       np.ascontiguousarray(b, dtype=np.float64),
                       np.ascontiguousarray(centre, dtype=np.float64), float(pixel_mm[0]),
                       float(pixel_mm[1]), out, disp)
    return out, disp


def warp_texture(texture: np.ndarray, disp: np.ndarray, out: np.ndarray | None = None
                 ) -> np.ndarray:
    """Stabilise one texture with the displacement :func:`warp_depth` found.

    Parameters
    ----------
    texture : (TH, TW, 3) float16 or float32
    disp : (2, H, W) float64
    out : (3, TH, TW) float32, optional
        Write the result here as channel planes (what the wavelet stage reads).

    Returns
    -------
    (TH, TW, 3) float32, or ``out``
    """
    tex, lut = _texels(texture)
    if out is not None:
        _warp_texture_kernel(tex, lut, disp, out[:, None], 0)
        return out
    pixels = np.empty(tex.shape, dtype=np.float32)
    _warp_texture_kernel(tex, lut, disp, pixels.transpose(2, 0, 1)[:, None], 0)
    return pixels


def max_shift_mm(a: np.ndarray, b: np.ndarray, centre, box: np.ndarray) -> float:
    """Largest displacement of the stabilising map over the corners of ``box``.

    Parameters
    ----------
    box : (8, 3) float
        Corners of the face's bounding box, mm.
    """
    c = np.asarray(centre, dtype=np.float64)
    moved = (box - c) @ np.asarray(a).T + c + np.asarray(b)
    return float(np.abs(moved - box).max())


class Stabiliser:
    """Stabilise runs of corpus frames with their stored poses.

    Parameters
    ----------
    rotation : (F, 3, 3) float64
        Per corpus frame, the head rotation ``R`` (reference -> frame).
    translation : (F, 3) float64
        Per frame, ``t`` (mm).
    centre : (3,) float
    pixel_mm : (float, float)
    fallback : (H, W) float32, or a callable returning it
        The reference surface with its holes filled (see :func:`warp_depth`); a
        callable is called when a depth map is first warped (drawing frames with
        :meth:`surface_map` never needs it).
    box : (8, 3) float
        Corners of the face's bounding box (mm): frames whose map moves no corner by
        ``min_shift_mm`` or more are returned as captured.
    min_shift_mm : float
    """

    def __init__(self, rotation, translation, centre, pixel_mm, fallback, box,
                 min_shift_mm: float, *, offset: int = 0):
        self.centre = np.asarray(centre, dtype=np.float64)
        self.pixel_mm = (float(pixel_mm[0]), float(pixel_mm[1]))
        self._fallback = fallback if callable(fallback) else \
            np.ascontiguousarray(fallback, dtype=np.float32)
        self.offset = int(offset)
        # every frame's map at once, (F, 3, 3) and (F, 3): the per-frame form of
        # inverse_matrices / max_shift_mm, without a Python loop over the corpus
        rot = np.asarray(rotation, dtype=np.float64).reshape(-1, 3, 3)
        self._a = np.ascontiguousarray(np.swapaxes(rot, 1, 2))
        self._b = -np.einsum("fij,fj->fi", self._a,
                             np.asarray(translation, dtype=np.float64).reshape(-1, 3))
        self._box, self._min_shift = np.asarray(box, dtype=np.float64), float(min_shift_mm)
        rel = self._box - self.centre  # (8, 3)
        moved = np.einsum("pj,fij->fpi", rel, self._a) + self._b[:, None, :]
        self.moves = np.abs(moved - rel).max(axis=(1, 2), initial=0.0) >= self._min_shift

    @property
    def fallback(self) -> np.ndarray:
        """(H, W) float32: the reference surface with its holes filled."""
        fb = self._fallback  # one read: two threads may both make it, never half of it
        if callable(fb):
            fb = np.ascontiguousarray(fb(), dtype=np.float32)
            self._fallback = fb
        return fb

    def __len__(self) -> int:
        return len(self._a)

    def _map(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        return self._a[k], self._b[k]

    def subset(self, lo: int, hi: int) -> Stabiliser:
        """The same stabiliser for corpus frames ``lo:hi`` only (small to ship to a task)."""
        lo, hi = max(lo, self.offset), min(hi, self.offset + len(self))
        out = object.__new__(Stabiliser)
        out.centre, out.pixel_mm, out._fallback = self.centre, self.pixel_mm, self.fallback
        out.offset, out._box, out._min_shift = lo, self._box, self._min_shift
        out._a = self._a[lo - self.offset:hi - self.offset]
        out._b = self._b[lo - self.offset:hi - self.offset]
        out.moves = self.moves[lo - self.offset:hi - self.offset]
        return out

    def surface_map(self, f: int) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """The rigid map that stabilises corpus frame ``f``'s surface points, ``Q = A (X -
        c) + c + b``: ``(A (3, 3), b (3,), c (3,))`` float64, or None for a frame left as
        captured.  Applied to the frame's mesh (a renderer), it shows what
        :meth:`frame` resamples into the depth grid, without resampling."""
        k = f - self.offset
        if not self.moves[k]:
            return None
        a, b = self._map(k)
        return a, b, self.centre

    def frame(self, f: int, depth: np.ndarray, texture: np.ndarray | None = None):
        """Stabilise corpus frame ``f``: ``(depth (H, W) float32, texture or None)``.

        A frame that does not move is returned unchanged (the same arrays)."""
        k = f - self.offset
        if not self.moves[k]:
            return depth, texture
        a, b = self._map(k)
        d, disp = warp_depth(depth, a, b, self.centre, self.pixel_mm, self.fallback)
        return d, (None if texture is None else warp_texture(texture, disp))

    def span(self, f0: int, depth: np.ndarray, texture: np.ndarray) -> tuple:
        """Frames ``f0 .. f0 + n - 1`` stabilised, ready for the wavelet stage.

        Parameters
        ----------
        depth : (n, H, W) float32
        texture : (n, TH, TW, 3) float16 or float32

        Returns
        -------
        depth : (n, H, W) float32
            A new array (frames that do not move copied as they are).
        planes : (3, n, TH, TW) float32
            The textures as channel planes (channel-major, then frame).
        """
        n = len(depth)
        d_out = np.array(depth, dtype=np.float32, copy=True)
        tex, lut = _texels(texture)
        planes = np.empty((tex.shape[3], n, tex.shape[1], tex.shape[2]), dtype=np.float32)
        for i in range(n):
            k = f0 + i - self.offset
            if k < 0 or k >= len(self.moves) or not self.moves[k]:
                _planes_kernel(tex[i], lut, planes, i)
                continue
            a, b = self._map(k)
            d_out[i], disp = warp_depth(depth[i], a, b, self.centre, self.pixel_mm,
                                        self.fallback)
            _warp_texture_kernel(tex[i], lut, disp, planes, i)
        return d_out, planes

    def frames(self, f0: int, depth: np.ndarray, texture: np.ndarray | None = None):
        """Stabilise frames ``f0 .. f0 + n - 1`` given as ``(n, H, W)`` (and
        ``(n, TH, TW, 3)``); returns new arrays (float32 texture when any frame moved)."""
        n = len(depth)
        moving = self.moves[f0 - self.offset:f0 - self.offset + n]
        if not moving.any():
            return depth, texture
        d_out = np.array(depth, dtype=np.float32, copy=True)
        t_out = None if texture is None else np.array(texture, dtype=np.float32, copy=True)
        for i in np.flatnonzero(moving):
            d, t = self.frame(f0 + int(i), depth[i], None if texture is None else texture[i])
            d_out[i] = d
            if t_out is not None:
                t_out[i] = t
        return d_out, t_out
