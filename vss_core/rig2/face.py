"""The second generator's face: an analytic head, drawn point by point.

Unlike the rig's procedural canvases (:mod:`vss_core.rig.face`), the surface and the
albedo here are closed-form functions of face millimetres (``x`` right, ``y`` down,
origin at the nose): an ellipsoidal head (70 x 95 x 80 mm semi-axes, 600 mm from the
camera at its front), a Gaussian nose, eye sockets with eyelids (blinks), brows that
rise, and a mouth whose lip contours are parabolas set by the mouth state (opening,
width, protrusion, closure) plus a smile that lifts the corners; the chin follows the
jaw.  Head pose is a rigid motion about a centre 90 mm behind the face, rendered
orthographically by a fixed-point inversion of the analytic surface.  The field of
view is 180 mm square.
"""

from __future__ import annotations

import numpy as np

from ..geometry import rotation_matrix

__all__ = ["AnalyticFace", "FIELD_MM", "Z_FRONT_MM"]

FIELD_MM = 180.0
Z_FRONT_MM = 600.0
_A, _B, _C = 70.0, 95.0, 80.0
_MOUTH_Y = 34.0
_EYES = ((-27.0, -28.0), (27.0, -28.0))


def _g(x, y, cx, cy, sx, sy):
    return np.exp(-0.5 * (((x - cx) / sx) ** 2 + ((y - cy) / sy) ** 2))


class AnalyticFace:
    """A speaker of the second generator.

    Parameters
    ----------
    depth_shape, texture_shape : (int, int)
    seed : int
        Skin pattern and small identity variations.
    depth_noise_mm, texture_noise : float
    """

    def __init__(self, depth_shape=(60, 60), texture_shape=(64, 64), seed: int = 0,
                 depth_noise_mm: float = 0.3, texture_noise: float = 0.008):
        self.depth_shape, self.texture_shape = tuple(depth_shape), tuple(texture_shape)
        self.seed = int(seed)
        self.depth_noise_mm, self.texture_noise = float(depth_noise_mm), float(texture_noise)
        rng = np.random.default_rng([self.seed, 0xFACE2])
        self._blobs = [(rng.uniform(-60, 60), rng.uniform(-80, 80), rng.uniform(8, 25),
                        rng.uniform(-0.06, 0.06)) for _ in range(14)]
        self._skin = np.array([0.74, 0.55, 0.46]) * rng.uniform(0.9, 1.1, 3)
        self.rotation_centre = np.array([0.0, 0.0, Z_FRONT_MM + 90.0])

    @property
    def pixel_mm(self) -> tuple[float, float]:
        return (FIELD_MM / self.depth_shape[0], FIELD_MM / self.depth_shape[1])

    @staticmethod
    def _grid(shape):
        h, w = shape
        ys = (np.arange(h) + 0.5) / h * FIELD_MM - FIELD_MM / 2 + 10.0
        xs = (np.arange(w) + 0.5) / w * FIELD_MM - FIELD_MM / 2
        return np.meshgrid(xs, ys)

    def _mouth(self, x, y, m, smile):
        """Lip masks and the opening of mouth state ``m`` (open, width, protr., closure)."""
        o, w, p, c = m
        half = 0.5 * (w + 5.0 * smile)
        u = np.clip(x / half, -1.5, 1.5)
        bow = np.clip(1 - u * u, 0, None)
        lift = 4.0 * smile * u * u
        upper = _MOUTH_Y - 0.5 * o * bow - lift
        lower = _MOUTH_Y + 0.5 * o * bow * 1.3 - lift
        thick = (4.5 - 1.5 * c) * np.sqrt(bow + 0.05)
        inside = (np.abs(u) < 1) & (y > upper) & (y < lower)
        ulip = (np.abs(u) < 1.05) & (y <= upper) & (y > upper - thick)
        llip = (np.abs(u) < 1.05) & (y >= lower) & (y < lower + thick * 1.2)
        return inside, ulip | llip, upper

    def surface(self, x, y, m, smile, brow):
        """Depth (mm) of the rest-pose face at face coordinates, NaN off the head."""
        o, _, p, _ = m
        jaw = np.where(y > _MOUTH_Y - 2, 0.55 * o * np.clip((y - _MOUTH_Y + 2) / 20, 0, 1), 0)
        yy = y - jaw
        r2 = (x / _A) ** 2 + (yy / _B) ** 2
        z = Z_FRONT_MM + _C * (1 - np.sqrt(np.clip(1 - r2, 0, None)))
        z = z - 24.0 * _g(x, y, 0, -8, 8, 15) + 3.0 * _g(x, y, 0, 4, 5, 3)
        for ex, ey in _EYES:
            z = z + 7.0 * _g(x, y, ex, ey, 9, 6)
            z = z - 3.0 * _g(x, y, ex, ey - 15 - 4 * brow, 11, 3)
        inside, lips, _ = self._mouth(x, y, m, smile)
        z = z - (2.5 + 0.8 * p) * _g(x, y, 0, _MOUTH_Y, 22, 9)
        z = np.where(lips, z - 1.5 - 0.5 * p, z)
        z = np.where(inside, z + 18.0, z)
        return np.where(r2 < 0.92, z, np.nan)

    def albedo(self, x, y, m, smile, brow, blink):
        """(..., 3) linear RGB of the rest-pose face at face coordinates."""
        o, _, _, c = m
        base = np.ones(x.shape)
        for bx, by, s, a in self._blobs:
            base = base + a * _g(x, y, bx, by, s, s)
        rgb = base[..., None] * self._skin
        for ex, ey in _EYES:
            eye = _g(x, y, ex, ey, 7, 3.2) > 0.5
            lid = (y - (ey - 3.2)) < 6.4 * blink
            rgb = np.where((eye & ~lid)[..., None], np.array([0.85, 0.85, 0.82]), rgb)
            iris = (_g(x, y, ex, ey, 2.6, 2.6) > 0.5) & ~lid
            rgb = np.where(iris[..., None], np.array([0.12, 0.09, 0.07]), rgb)
            by_ = ey - 15 - 4 * brow
            brw = (np.abs(y - by_ + 0.01 * (x - ex) ** 2) < 1.8) & (np.abs(x - ex) < 12)
            rgb = np.where(brw[..., None], np.array([0.2, 0.13, 0.1]), rgb)
        inside, lips, upper = self._mouth(x, y, m, smile)
        lipc = np.array([0.62, 0.28, 0.27]) * (1 - 0.15 * c)
        rgb = np.where(lips[..., None], lipc, rgb)
        teeth = inside & (y < upper + min(3.0, 0.4 * o))
        rgb = np.where(inside[..., None], np.array([0.16, 0.04, 0.04]), rgb)
        rgb = np.where(teeth[..., None], np.array([0.88, 0.87, 0.8]), rgb)
        return rgb

    def _invert(self, shape, pose, m, smile, brow):
        """Rest-pose coordinates (x, y) whose moved surface lands on each output pixel,
        and the moved depth there."""
        xo, yo = self._grid(shape)
        r = rotation_matrix(np.asarray(pose[3:], np.float64))
        t = np.asarray(pose[:3], np.float64)
        c = self.rotation_centre
        x, y = xo - t[0], yo - t[1]
        z = None
        for _ in range(4):
            z = self.surface(x, y, m, smile, brow)
            zf = np.where(np.isfinite(z), z, Z_FRONT_MM + _C)
            pts = np.stack([x, y, zf], axis=-1) - c
            moved = pts @ r.T + c + t
            x = x + (xo - moved[..., 0])
            y = y + (yo - moved[..., 1])
        z = self.surface(x, y, m, smile, brow)
        zf = np.where(np.isfinite(z), z, 0.0)
        moved_z = (np.stack([x, y, zf], axis=-1) - c) @ r.T[:, 2] + c[2] + t[2]
        return x, y, np.where(np.isfinite(z), moved_z, np.nan)

    def render(self, mouth, pose, smile: float, brow: float, blink: float,
               rng: np.random.Generator):
        """One frame.

        Parameters
        ----------
        mouth : (4,) float
            open, width, protrusion (mm), closure (0..1).
        pose : (6,) float
            tx, ty, tz (mm), yaw, pitch, roll (degrees).
        smile, brow, blink : float
            Nuisances, 0..1.
        rng : numpy.random.Generator
            Sensor noise of this frame.

        Returns
        -------
        depth : (H, W) float32
            mm, NaN off the face.
        texture : (TH, TW, 3) float32
        """
        m = np.asarray(mouth, np.float64)
        _, _, depth = self._invert(self.depth_shape, pose, m, smile, brow)
        depth = depth + rng.normal(0, self.depth_noise_mm, depth.shape)
        tx, ty, tz = self._invert(self.texture_shape, pose, m, smile, brow)
        tex = self.albedo(tx, ty, m, smile, brow, blink)
        tex = np.where(np.isfinite(tz)[..., None], tex, 0.05)
        tex = tex + rng.normal(0, self.texture_noise, tex.shape)
        return depth.astype(np.float32), np.clip(tex, 0, 1).astype(np.float32)
