"""Rendering of the synthetic capture rig: a procedural head that talks.

:class:`FaceModel` builds, once per speaker seed, a head-like depth surface (mm from
the camera, ~550 mm at the nose tip), a ragged face mask (NaN outside) and a base
skin texture; :meth:`FaceModel.render` then draws the mouth (lips as raised ridges
around an elliptical opening, a cavity behind it, upper teeth, jaw shading), applies
a cheap head-pose approximation and adds sensor noise.

Geometry lives in face millimetres: ``x`` to the right, ``y`` down, origin near the
nose, a field of view of :data:`FIELD_MM` (rows, cols) mapped onto both the depth map
and the texture, so that the two cover the same area at different resolutions.

Head pose is an exact rigid motion of the face surface: a point ``X`` of the head at
rest moves to ``R (X - c) + c + t`` (``c``: :attr:`FaceModel.rotation_centre`), and the
depth map is the moved surface seen along the optical axis (orthographic, the pixel
pitch of the field of view), the texture its albedo at the same places.  Each output
pixel finds the rest-pose surface point that lands on it by a fixed-point iteration
on the rest-pose depth canvas (:func:`scipy.ndimage.map_coordinates`, bilinear).

Speed: per frame only the fixed mouth bounding box is redrawn on padded rest-pose
canvases kept by the model; then the pose resampling and noise.  A model is therefore
not thread-safe: give every worker its own.
"""

from __future__ import annotations

import math

import numpy as np
from scipy import ndimage, special

from ..geometry import rotation_matrix
from .params import RigParams
from .speech import max_pose_extent

__all__ = ["FaceModel", "FIELD_MM", "HEAD_RADIUS_MM"]

FIELD_MM = (200.0, 200.0)
"""Field of view (rows, cols) in mm covered by both the depth map and the texture."""
HEAD_RADIUS_MM = 95.0
"""Distance from the nose tip to the head's rotation centre, along the optical axis."""
_POSE_ITERATIONS = 5  # fixed-point steps of the inverse rigid mapping (converged to ~1e-4 mm)

_F32 = np.float32
_MOUTH_BOX = (-40.0, 40.0, -22.0, 46.0)  # dx0, dx1, dy0, dy1 around the mouth centre, mm
_CAVITY_MM = 25.0
_TEETH_MM = 7.0


def _smoothstep(x):
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def _gauss(x, y, cx, cy, sx, sy):
    return np.exp(-0.5 * (((x - cx) / sx) ** 2 + ((y - cy) / sy) ** 2))


def _linear_weights(n_out: int, n_in: int) -> np.ndarray:
    """(n_out, n_in) float64 bilinear weights from ``n_in`` pixel centres onto ``n_out``
    pixel centres covering the same extent (edges clamped)."""
    pos = np.clip((np.arange(n_out) + 0.5) * n_in / n_out - 0.5, 0.0, n_in - 1.0)
    lo = np.minimum(np.floor(pos).astype(int), n_in - 2) if n_in > 1 else np.zeros(n_out, int)
    w = np.zeros((n_out, n_in))
    if n_in == 1:
        w[:, 0] = 1.0
        return w
    frac = pos - lo
    w[np.arange(n_out), lo] = 1.0 - frac
    w[np.arange(n_out), lo + 1] += frac
    return w


class FaceModel:
    """A procedural speaker: static head and skin, rendered with a moving mouth.

    Parameters
    ----------
    params : RigParams
    seed : int
        Speaker identity (head shape, skin colour, freckles, features).

    Attributes
    ----------
    params : RigParams
    seed : int
    landmarks : dict of str to (float, float)
        Face points in mm ``(x, y)``: ``nose_tip``, ``mouth``, ``left_eye``,
        ``right_eye``, ``left_cheek``, ``right_cheek``, ``chin``.
    mask : (H, W) bool
        Where the unposed depth map has a surface.
    base_depth : (H, W) float32
        Unposed depth without the mouth and without noise (NaN outside the face).
    """

    def __init__(self, params: RigParams, seed: int):
        if not isinstance(params, RigParams):
            raise TypeError(f"FaceModel: params must be RigParams, got {type(params).__name__}")
        self.params = params
        self.seed = int(seed)
        rng = np.random.default_rng([self.seed, 0x5EEDFACE, 1])
        self._identity(rng)
        self._z_off = 0.0
        self._z_off = self._z_nose - float(np.min(self._surface(
            np.linspace(-3, 3, 13)[None, :], self._nose_y + np.linspace(-3, 3, 13)[:, None])))
        H, W = params.depth_shape
        TH, TW = params.texture_shape
        self._dpx = (FIELD_MM[0] / H, FIELD_MM[1] / W)  # mm per depth pixel (y, x)
        self._tpx = (FIELD_MM[0] / TH, FIELD_MM[1] / TW)
        t_max, deg_max = max_pose_extent(params)
        # a rest-pose point is at most ~170 mm from the rotation centre inside the field
        pad_mm = t_max + 170.0 * math.sin(math.radians(deg_max)) + 2.0
        self._pad_mm = pad_mm
        self.rotation_centre = np.array([0.0, self._nose_y, self._z_nose + HEAD_RADIUS_MM])
        self._pd = int(math.ceil(pad_mm / min(self._dpx))) + 1
        self._pt = int(math.ceil(pad_mm / min(self._tpx))) + 1
        # depth canvas
        yd, xd = self._axes((H, W), self._pd, self._dpx)
        surf = self._surface(xd[None, :], yd[:, None]).astype(_F32)
        rho, phi = self._polar(xd[None, :], yd[:, None])
        jitter = ndimage.gaussian_filter(rng.standard_normal(rho.shape), 0.8) * 0.02
        inside = rho < self._edge(phi) + jitter
        self._depth_base = np.where(inside, surf, np.nan).astype(_F32)
        self._depth_canvas = self._depth_base.copy()
        pd = self._pd
        self.base_depth = self._depth_base[pd:pd + H, pd:pd + W].copy()
        self.mask = np.isfinite(self.base_depth)
        band = self.mask & (rho[pd:pd + H, pd:pd + W] > 0.86)
        self._edge_idx = np.flatnonzero(band)
        if self._edge_idx.size == 0:
            self._edge_idx = np.flatnonzero(self.mask)
        self._xo = np.broadcast_to(xd[pd:pd + W][None, :], (H, W)).astype(np.float64)
        self._yo = np.broadcast_to(yd[pd:pd + H][:, None], (H, W)).astype(np.float64)
        # texture canvas
        yt, xt = self._axes((TH, TW), self._pt, self._tpx)
        self._tex_base = self._skin(xt, yt, rng)
        self._tex_canvas = self._tex_base.copy()
        # fixed mouth boxes on both canvases
        self._dbox, self._ddx, self._ddy = self._box(xd, yd)
        self._tbox, self._tdx, self._tdy = self._box(xt, yt)
        self._holes = [self._disc(r) for r in (1, 2, 3)]
        q = (np.arange(65536) + 0.5) / 65536.0
        self._tex_noise_table = (special.ndtri(q) * params.texture_noise).astype(_F32)
        self._tex_xs = self._tdx[0].copy()
        self._tex_ys = self._tdy[:, 0].copy()
        self._tex_prev = (slice(0, 0), slice(0, 0))
        self._upsample = (_linear_weights(TH, H), _linear_weights(TW, W))

    # -- identity ---------------------------------------------------------------
    def _identity(self, rng):
        u = rng.uniform
        self._z_nose = 550.0 + u(-8, 8)
        self._R = (78.0 * u(0.94, 1.06), 108.0 * u(0.95, 1.05), 85.0 * u(0.92, 1.08))
        self._ax, self._ay, self._y0 = 74.0 * u(0.95, 1.05), 97.0 * u(0.96, 1.04), -4.0
        self._eye_y, self._eye_dx = -30.0 + u(-3, 3), 32.0 + u(-2.5, 2.5)
        self._nose_y, self._nose_h = 8.0 + u(-2, 2), 21.0 + u(-3, 3)
        self._mouth_y = 41.0 + u(-2.5, 2.5)
        self._chin_y = 78.0 + u(-3, 3)
        k = np.arange(3, 15)
        self._edge_a = 0.012 * u(0.5, 1.5, k.size) / np.sqrt(k - 2.0)
        self._edge_k, self._edge_ph = k, u(0, 2 * np.pi, k.size)
        tone = u(0.0, 1.0)
        light, dark = np.array([0.62, 0.42, 0.34]), np.array([0.24, 0.13, 0.09])
        self._skin_rgb = (light * (1 - tone) + dark * tone) * u(0.95, 1.05, 3)
        self._lip_rgb = self._skin_rgb * np.array([0.68, 0.38, 0.40]) * u(0.92, 1.05)
        self._hair_rgb = np.array([0.05, 0.032, 0.022]) * u(0.6, 2.0)
        self._iris_rgb = [np.array([0.12, 0.06, 0.03]), np.array([0.1, 0.16, 0.22]),
                          np.array([0.1, 0.12, 0.06])][int(rng.integers(3))]
        self._n_freckles = int(rng.integers(80, 600))
        self.landmarks = {
            "nose_tip": (0.0, self._nose_y), "mouth": (0.0, self._mouth_y),
            "left_eye": (-self._eye_dx, self._eye_y), "right_eye": (self._eye_dx, self._eye_y),
            "left_cheek": (-42.0, self._mouth_y - 18.0),
            "right_cheek": (42.0, self._mouth_y - 18.0), "chin": (0.0, self._chin_y - 6.0),
        }

    # -- static geometry --------------------------------------------------------
    @staticmethod
    def _axes(shape, pad, px):
        """Pixel-centre coordinates (mm) of a canvas padded by ``pad`` pixels."""
        ys = (np.arange(-pad, shape[0] + pad) + 0.5) * px[0] - FIELD_MM[0] / 2
        xs = (np.arange(-pad, shape[1] + pad) + 0.5) * px[1] - FIELD_MM[1] / 2
        return ys, xs

    def _polar(self, x, y):
        xn, yn = x / self._ax, (y - self._y0) / self._ay
        return np.sqrt(xn**2 + yn**2), np.arctan2(yn, xn)

    def _edge(self, phi):
        kphi = np.multiply.outer(phi, self._edge_k) + self._edge_ph
        return 1.0 + np.cos(kphi) @ self._edge_a

    def _surface(self, x, y):
        """Static depth (mm) of the face at broadcastable ``x``, ``y`` (float64)."""
        rx, ry, rz = self._R
        r2 = (x / rx) ** 2 + ((y - self._y0) / ry) ** 2
        z = rz * (1.0 - np.sqrt(np.maximum(1.0 - r2, 0.03)))
        ey, edx, ny = self._eye_y, self._eye_dx, self._nose_y
        s = np.clip((y - (ey + 4.0)) / (ny - ey - 4.0), 0.0, 1.0)
        along = np.where(y <= ny, 0.25 + 0.75 * s**1.6, np.exp(-0.5 * ((y - ny) / 5.0) ** 2))
        along = np.where(y < ey - 2.0, along * np.exp(-0.5 * ((y - ey + 2.0) / 6.0) ** 2), along)
        z = z - self._nose_h * along * np.exp(-0.5 * (x / (4.5 + 5.0 * s)) ** 2)
        for sx in (-1.0, 1.0):
            z = z - 6.0 * _gauss(x, y, sx * 12.0, ny + 2.0, 5.0, 4.5)  # nostril wings
            z = z + 9.0 * _gauss(x, y, sx * edx, ey, 14.0, 9.0)  # eye sockets
            z = z - 5.0 * _gauss(x, y, sx * edx, ey, 7.0, 4.5)  # eyeballs
            z = z - 5.0 * _gauss(x, y, sx * 44.0, ey + 24.0, 13.0, 12.0)  # cheekbones
        z = z - 6.0 * _gauss(x, y, 0.0, ey - 13.0, 40.0, 6.0)  # brow ridge
        z = z - 6.0 * _gauss(x, y, 0.0, self._mouth_y, 24.0, 15.0)  # muzzle
        z = z + 2.0 * _gauss(x, y, 0.0, self._mouth_y + 15.0, 14.0, 3.5)  # labiomental fold
        z = z - 7.0 * _gauss(x, y, 0.0, self._chin_y - 8.0, 15.0, 9.0)  # chin
        return z + self._z_off

    def _skin(self, xs, ys, rng):
        """Base texture on the padded texture canvas, (Hc, Wc, 3) float32."""
        x, y = xs[None, :], ys[:, None]
        shape = (ys.size, xs.size)
        detail = np.zeros(shape)
        for sigma, weight in [(0.7, 0.03), (1.5, 0.025), (3.0, 0.02), (6.0, 0.03),
                              (12.0, 0.04), (24.0, 0.05)]:
            f = ndimage.gaussian_filter(rng.standard_normal(shape), sigma)
            detail += weight * f / (f.std() + 1e-12)
        red = ndimage.gaussian_filter(rng.standard_normal(shape), 18.0)
        red = 0.04 * red / (red.std() + 1e-12)
        for sx in (-1.0, 1.0):
            red = red + 0.08 * _gauss(x, y, sx * 42.0, self._mouth_y - 15.0, 16.0, 14.0)
        tex = self._skin_rgb[None, None, :] * (1.0 + detail[..., None])
        tex = tex * (1.0 + red[..., None] * np.array([0.5, -0.4, -0.4]))
        frk = np.zeros(shape)
        frk.flat[rng.integers(0, frk.size, self._n_freckles)] = 1.0
        frk = ndimage.gaussian_filter(frk, 1.3)
        frk = np.clip(frk / (frk.max() + 1e-12) * 1.5, 0, 1)
        tex = tex * (1.0 - 0.35 * frk[..., None] * np.array([0.8, 1.0, 1.1]))
        # baked shading from the static surface (light from upper left, front)
        z = self._surface(x, y)
        gy, gx = np.gradient(z, ys, xs)
        light = np.array([-0.35, -0.45, 1.0]) / np.linalg.norm([-0.35, -0.45, 1.0])
        lam = (-gx * light[0] - gy * light[1] + light[2]) / np.sqrt(gx**2 + gy**2 + 1.0)
        tex = tex * (0.55 + 0.5 * np.clip(lam, 0, 1))[..., None]
        # eyes, brows, nostrils
        for sx in (-1.0, 1.0):
            dx, dy = x - sx * self._eye_dx, y - self._eye_y
            half = 12.0 * np.sqrt(np.clip(1.0 - (dx / 12.5) ** 2, 0, 1))
            lid = np.where(dy < 0, -dy / 5.5, dy / 4.0)
            eye = _smoothstep((1.0 - lid / np.maximum(half / 12.0, 1e-3)) * 4.0)
            r = np.sqrt(dx**2 + (dy + 0.5) ** 2)
            col = np.where((r < 5.2)[..., None], self._iris_rgb, np.array([0.55, 0.52, 0.48]))
            col = np.where((r < 2.0)[..., None], np.array([0.01, 0.01, 0.01]), col)
            tex = tex * (1 - eye[..., None]) + col * eye[..., None]
            tex = tex * (1.0 - 0.5 * np.exp(-0.5 * ((lid - 1.0) / 0.15) ** 2)
                         * (dy < 0) * (np.abs(dx) < 12.5))[..., None]  # upper lid line
            arc = self._eye_y - 11.0 - 4.0 * np.clip(1.0 - (dx / 18.0) ** 2, 0, 1)
            thick = 3.4 * np.clip(1.0 - sx * dx / 40.0, 0.35, 1.2)
            brow = _smoothstep((thick - np.abs(y - arc)) / 1.2) * (np.abs(dx) < 19.0)
            hair = ndimage.gaussian_filter(rng.standard_normal(shape), (0.4, 2.5))
            brow = brow * np.clip(0.75 + 2.0 * hair / (hair.std() + 1e-12) * 0.15, 0, 1)
            tex = tex * (1 - brow[..., None]) + self._hair_rgb * brow[..., None]
            nost = _gauss(x, y, sx * 6.0, self._nose_y + 7.0, 2.6, 1.5)
            tex = tex * (1.0 - 0.75 * np.clip(nost * 1.6, 0, 1))[..., None]
        rho, phi = self._polar(x, y)
        face = _smoothstep((self._edge(phi) - rho) * 60.0)
        bg = np.array([0.04, 0.04, 0.05])
        tex = tex * face[..., None] + bg * (1.0 - face[..., None])
        return np.clip(tex, 0.0, 1.0).astype(_F32)

    def _box(self, xs, ys):
        """Fixed mouth box on a canvas: slices and its (dx, dy) grids, float32."""
        dx0, dx1, dy0, dy1 = _MOUTH_BOX
        my = self._mouth_y
        c0, c1 = np.searchsorted(xs, dx0), np.searchsorted(xs, dx1)
        r0, r1 = np.searchsorted(ys, my + dy0), np.searchsorted(ys, my + dy1)
        dx = np.broadcast_to(xs[c0:c1].astype(_F32)[None, :], (r1 - r0, c1 - c0))
        dy = np.broadcast_to((ys[r0:r1] - my).astype(_F32)[:, None], (r1 - r0, c1 - c0))
        return (slice(r0, r1), slice(c0, c1)), np.ascontiguousarray(dx), np.ascontiguousarray(dy)

    @staticmethod
    def _disc(r):
        yy, xx = np.mgrid[-r:r + 1, -r:r + 1]
        keep = xx**2 + yy**2 <= r * r + 0.5
        return yy[keep], xx[keep]

    # -- pixel helpers ----------------------------------------------------------
    def depth_pixel(self, x_mm: float, y_mm: float) -> tuple[int, int]:
        """(row, col) of the unposed depth map at face point ``(x_mm, y_mm)``."""
        return (int((y_mm + FIELD_MM[0] / 2) / self._dpx[0]),
                int((x_mm + FIELD_MM[1] / 2) / self._dpx[1]))

    def texture_pixel(self, x_mm: float, y_mm: float) -> tuple[int, int]:
        """(row, col) of the unposed texture at face point ``(x_mm, y_mm)``."""
        return (int((y_mm + FIELD_MM[0] / 2) / self._tpx[0]),
                int((x_mm + FIELD_MM[1] / 2) / self._tpx[1]))

    # -- the mouth ----------------------------------------------------------------
    @staticmethod
    def _mouth(dx, dy, mouth, texture: bool):
        """Mouth fields on a box grid (all ``(h, w) float32``).

        Returns ``(relief, cavity)`` in mm (towards / away from the camera) when
        ``texture`` is false, else ``(lip, inside, teeth, shadow, ridge, gap)``:
        lip weight, inside the opening, teeth, jaw/under-lip shadow (all 0..1), the
        normalised lip ridge and the distance (mm) from the lip edge inside the opening.
        """
        o = float(np.clip(mouth[0], 0.0, 30.0))
        w = float(np.clip(mouth[1], 30.0, 70.0))
        p = float(np.clip(mouth[2], -2.0, 14.0))
        c = float(np.clip(mouth[3], 0.0, 1.0))
        hw = 0.5 * w
        adx = np.abs(dx)
        e = np.sqrt(np.clip(1.0 - (dx * _F32(1.0 / hw)) ** 2, 0.0, 1.0))
        yu, yl = _F32(-0.4 * o) * e, _F32(0.6 * o) * e
        taper = _smoothstep((_F32(hw + 2.0) - adx) * _F32(1.0 / 7.0))
        scale = (1.0 - 0.25 * c) * (1.0 + 0.04 * p)  # pressed lips are thinner
        prof = _F32(0.5) + _F32(0.5) * e
        bow = _F32(1.0) + _F32(0.15) * np.exp(-(((adx - _F32(7.0)) * _F32(1 / 5.0)) ** 2)) - _F32(
            0.12) * np.exp(-((dx * _F32(1 / 3.0)) ** 2))  # cupid's bow
        u = (yu - dy) / (_F32(7.0 * scale) * prof * bow)  # 0 at the opening, 1 at the border
        v = (dy - yl) / (_F32(9.0 * scale) * prof)
        ru = np.exp(-(((u - _F32(0.45)) * _F32(2.5)) ** 2))
        rl = np.exp(-(((v - _F32(0.45)) * _F32(2.5)) ** 2))
        ridge = np.maximum(ru, _F32(1.1) * rl) * taper
        gap = np.minimum(dy - yu, yl - dy)
        inside = np.clip((gap - _F32(0.25)) * _F32(1.5), 0.0, 1.0)  # lips meet below ~0.5 mm
        ht = max(0.0, min(0.45 * (o - 2.0), 8.0)) * (1.0 - 0.05 * max(p, 0.0))
        half_t = min(0.8 * hw, 22.0)
        side = np.clip((_F32(half_t) - adx) * _F32(0.5), 0.0, 1.0)
        teeth = np.clip((yu + _F32(ht) * np.sqrt(e) - dy) * _F32(1.6), 0.0, 1.0) * side
        htl = max(0.0, min(0.2 * (o - 14.0), 2.0))
        if htl > 0:
            teeth = np.maximum(teeth, np.clip((dy - yl + _F32(htl)) * _F32(1.6), 0.0, 1.0)
                               * side)
        teeth *= inside
        if texture:
            lip = np.maximum(
                _smoothstep((_F32(1.0) - u) * _F32(8.0)) * _smoothstep(u * _F32(6.0) + _F32(1)),
                _smoothstep((_F32(1.0) - v) * _F32(8.0)) * _smoothstep(v * _F32(6.0) + _F32(1)))
            lip *= taper
            shadow = (np.exp(-(((v - _F32(1.3)) * _F32(2.5)) ** 2)) * taper
                      * _F32(0.35 + 0.65 * min(o / 15.0, 1.0)))
            return lip, inside, teeth, shadow, ridge, gap
        amp = (3.0 + 0.8 * p) * (1.0 - 0.45 * c)  # pressed lips are flatter
        muzzle = _F32(0.5 * p) * np.exp(-((dx * _F32(1 / 25.0)) ** 2)
                                        - (dy * _F32(1 / 18.0)) ** 2)
        relief = _F32(amp) * ridge + muzzle
        jaw = (_F32(0.15 * o) * _smoothstep((dy - _F32(8.0)) * _F32(0.1))
               * _smoothstep((_F32(46.0) - dy) * _F32(0.12))
               * np.exp(-((dx * _F32(1 / 30.0)) ** 2)))
        cavity = inside * (_F32(_CAVITY_MM) - _F32(_CAVITY_MM - _TEETH_MM) * teeth) + jaw
        return relief, cavity

    # -- rendering ----------------------------------------------------------------
    def render(self, mouth, pose, rng: np.random.Generator):
        """Render one frame.

        Parameters
        ----------
        mouth : (4,) float
            ``open``, ``width``, ``protrusion``, ``closure`` (see
            :data:`vss_core.rig.speech.MOUTH_PARAMS`); clipped to plausible ranges.
        pose : (6,) float
            Translation (mm) and yaw, pitch, roll (degrees) of the head from its rest
            pose (:data:`vss_core.rig.speech.POSE_PARAMS`).
        rng : numpy.random.Generator
            Source of this frame's noise (the only randomness used).

        Returns
        -------
        depth : (H, W) float32
            mm from the camera, NaN where there is no surface.
        texture : (TH, TW, 3) float32
            Linear RGB in 0..1.
        """
        prm = self.params
        mouth = np.asarray(mouth, dtype=np.float64).reshape(4)
        H, W = prm.depth_shape
        TH, TW = prm.texture_shape
        # mouth on both canvases (fixed boxes: independent of earlier frames)
        bd = self._dbox
        relief, cavity = self._mouth(self._ddx, self._ddy, mouth, False)
        np.subtract(self._depth_base[bd], relief, out=self._depth_canvas[bd])
        self._depth_canvas[bd] += cavity
        self._paint(mouth)
        depth, (src_y, src_x) = self._posed_depth(pose)
        # depth noise, spikes, holes
        if prm.depth_noise_mm > 0:
            noise = rng.standard_normal((H, W), dtype=_F32)
            noise *= _F32(prm.depth_noise_mm)
            depth += noise
        n_spk = int(rng.binomial(H * W, prm.spike_rate)) if prm.spike_rate > 0 else 0
        if n_spk:
            idx = rng.integers(0, H * W, n_spk)
            mag = rng.uniform(0.6, 1.4, n_spk) * np.where(rng.random(n_spk) < 0.5, -1.0, 1.0)
            depth.ravel()[idx] += (prm.spike_mm * mag).astype(_F32)
        # holes near the face outline (where the rest-pose outline band lands now)
        for _ in range(int(rng.integers(1, 5))):
            at = self._edge_idx[int(rng.integers(self._edge_idx.size))]
            oy, ox = self._holes[int(rng.integers(3))]
            r0, c0 = at // W, at % W
            dr = int(round(r0 - (src_y[r0, c0] - self._pd)))
            dc = int(round(c0 - (src_x[r0, c0] - self._pd)))
            rr, cc = oy + (r0 + dr), ox + (c0 + dc)
            ok = (rr >= 0) & (rr < H) & (cc >= 0) & (cc < W)
            depth[rr[ok], cc[ok]] = np.nan
        window = self._posed_texture(src_y, src_x)
        if prm.texture_noise > 0:
            # Gaussian noise by inverse-CDF lookup of 16-bit uniforms: the 65536
            # mid-point quantiles of N(0, sigma^2) (exact to 1/65536 in probability,
            # tails cut at 4.3 sigma); ~4x faster than rng.standard_normal here.
            idx = np.frombuffer(rng.bytes(2 * TH * TW * 3), dtype=np.uint16)
            tex = np.take(self._tex_noise_table, idx).reshape(TH, TW, 3)
            tex += window
            np.clip(tex, 0.0, 1.0, out=tex)
        else:
            tex = window.copy()
        return depth, tex

    def rest_frame(self, mouth) -> tuple[np.ndarray, np.ndarray]:
        """A frame in the rest pose without sensor noise (what a registered mesh of the
        rig is made from).

        Parameters
        ----------
        mouth : (4,) float
            As for :meth:`render`.

        Returns
        -------
        depth : (H, W) float32
            The unposed surface with this mouth (NaN outside the face).
        texture : (TH, TW, 3) float32
            Its unposed albedo, linear RGB.
        """
        mouth = np.asarray(mouth, dtype=np.float64).reshape(4)
        bd = self._dbox
        relief, cavity = self._mouth(self._ddx, self._ddy, mouth, False)
        np.subtract(self._depth_base[bd], relief, out=self._depth_canvas[bd])
        self._depth_canvas[bd] += cavity
        self._paint(mouth)
        H, W = self.params.depth_shape
        TH, TW = self.params.texture_shape
        pd, pt = self._pd, self._pt
        return (self._depth_canvas[pd:pd + H, pd:pd + W].copy(),
                self._tex_canvas[pt:pt + TH, pt:pt + TW].copy())

    def _pose(self, pose):
        pose = np.asarray(pose, dtype=np.float64).reshape(6)
        return rotation_matrix(pose[3:]), pose[:3]

    def _posed_depth(self, pose):
        """The rest-pose depth canvas moved rigidly by ``pose``.

        Returns the posed depth map ``(H, W) float32`` and, per output pixel, the
        rest-pose canvas coordinates (rows, cols) it shows (float64).
        """
        rot, t = self._pose(pose)
        c = self.rotation_centre
        x, y = self._xo, self._yo
        pd = self._pd

        def to_canvas(u, v):
            return ((v + FIELD_MM[0] / 2) / self._dpx[0] - 0.5 + pd,
                    (u + FIELD_MM[1] / 2) / self._dpx[1] - 0.5 + pd)

        u, v = x - t[0], y - t[1]
        for _ in range(_POSE_ITERATIONS):
            rows, cols = to_canvas(u, v)
            z = ndimage.map_coordinates(self._depth_canvas, [rows, cols], order=1,
                                        mode="constant", cval=np.nan)
            d = np.stack([u - c[0], v - c[1], z - c[2]])
            moved = np.tensordot(rot, d, 1) + (c + t)[:, None, None]
            ex, ey = moved[0] - x, moved[1] - y
            ex, ey = np.nan_to_num(ex), np.nan_to_num(ey)
            u, v = u - ex, v - ey
        rows, cols = to_canvas(u, v)
        z = ndimage.map_coordinates(self._depth_canvas, [rows, cols], order=1,
                                    mode="constant", cval=np.nan)
        d = np.stack([u - c[0], v - c[1], z - c[2]])
        depth = (np.tensordot(rot[2], d, 1) + c[2] + t[2]).astype(_F32)
        return depth, (rows, cols)

    def _posed_texture(self, src_rows, src_cols):
        """The rest-pose texture canvas seen where ``_posed_depth`` looked, (TH, TW, 3)."""
        TH, TW = self.params.texture_shape
        H, W = self.params.depth_shape
        pd, pt = self._pd, self._pt
        # the displacement field (mm) at depth-pixel centres, bilinear at texture pixels
        dy = (src_rows - pd + 0.5) * self._dpx[0] - (self._yo + FIELD_MM[0] / 2)
        dx = (src_cols - pd + 0.5) * self._dpx[1] - (self._xo + FIELD_MM[1] / 2)
        ly, lx = self._upsample  # separable bilinear interpolation, depth -> texture pixels
        dyt, dxt = ly @ dy @ lx.T, ly @ dx @ lx.T
        rows = np.arange(TH)[:, None] + pt + dyt / self._tpx[0]
        cols = np.arange(TW)[None, :] + pt + dxt / self._tpx[1]
        out = np.empty((TH, TW, 3), dtype=_F32)
        for ch in range(3):
            ndimage.map_coordinates(self._tex_canvas[..., ch], [rows, cols], order=1,
                                    mode="nearest", output=out[..., ch])
        return out

    def _paint(self, mouth):
        """Draw the mouth into the texture canvas, inside its own small box."""
        o = float(np.clip(mouth[0], 0.0, 30.0))
        hw = 0.5 * float(np.clip(mouth[1], 30.0, 70.0))
        scale = (1.0 - 0.25 * float(np.clip(mouth[3], 0.0, 1.0))) * (
            1.0 + 0.04 * float(np.clip(mouth[2], -2.0, 14.0)))
        xs, ys = self._tex_xs, self._tex_ys
        c0, c1 = np.searchsorted(xs, -hw - 3.0), np.searchsorted(xs, hw + 3.0)
        r0 = np.searchsorted(ys, -0.4 * o - 9.5 * scale - 1.0)
        r1 = np.searchsorted(ys, 0.6 * o + 18.5 * scale + 1.0)
        sub = (slice(r0, r1), slice(c0, c1))
        fr, fc = self._tbox  # restore the previous box, then paint the new one
        pr, pc = self._tex_prev
        prev = (slice(fr.start + pr.start, fr.start + pr.stop),
                slice(fc.start + pc.start, fc.start + pc.stop))
        self._tex_canvas[prev] = self._tex_base[prev]
        self._tex_prev = sub
        bt = (slice(fr.start + r0, fr.start + r1), slice(fc.start + c0, fc.start + c1))
        base = self._tex_base[bt]
        lip, inside, teeth, shadow, ridge, gap = self._mouth(
            self._tdx[sub], self._tdy[sub], mouth, True)
        c = float(np.clip(mouth[3], 0.0, 1.0))
        tint = ((self._lip_rgb * (1.0 - 0.3 * c) + self._skin_rgb * 0.3 * c)
                / self._skin_rgb).astype(_F32)
        # out = base * (1 + lip * (tint * shade - 1)) * (1 - 0.3 shadow) * (1 - inside)
        #       + inside * fill
        shade = _F32(0.72) + _F32(0.3) * ridge
        keep = (_F32(1.0) - _F32(0.3) * shadow) * (_F32(1.0) - inside)
        fac = (lip * shade)[..., None] * tint
        fac += (_F32(1.0) - lip)[..., None]
        fac *= keep[..., None]
        out = self._tex_canvas[bt]
        np.multiply(base, fac, out=out)
        dark = _F32(1.0) - _F32(0.5) * np.clip(gap * _F32(1 / 8.0), 0.0, 1.0)
        mouth_rgb = np.array([0.06, 0.018, 0.02], dtype=_F32)
        teeth_rgb = np.array([0.6, 0.56, 0.48], dtype=_F32)
        tw = teeth * (_F32(0.75) + _F32(0.25) * teeth)
        fill = (inside * dark * (_F32(1.0) - teeth))[..., None] * mouth_rgb
        fill += (inside * tw)[..., None] * teeth_rgb
        out += fill
