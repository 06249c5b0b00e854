"""The capture camera for meshes: a triangle mesh rendered into a depth map and a texture.

:class:`~vss_core.render.renderer.FaceRenderer` draws a session's frame (a depth map and
its texture) as a picture through a perspective camera; it cannot go the other way.
:class:`MeshCamera` does: it rasterises a triangle mesh, in the capture camera's
coordinates (mm, ``x`` right, ``y`` down, ``z`` away from the camera), along the optical
axis (orthographic, as the session format's depth maps are, see
:data:`vss_core.capture.session.DEFAULT_PIXEL_MM`) over ``field_mm`` (rows, cols)
centred on the axis, and returns at every depth pixel centre the depth of the nearest
surface (mm, NaN where none) and at every texture pixel centre its albedo (linear RGB):

* sampled from a texture image at the mesh's UV coordinates (bilinear, edges clamped;
  OBJ's convention, ``v`` up from the image's bottom row; texel centres at
  ``(i + 0.5) / size``, as OpenGL samples),
* or interpolated from per-vertex colours,
* or, for an untextured mesh, a shaded grey ``0.75 * (0.25 + 0.75 * |n . z|)`` from the
  interpolated vertex normal ``n`` (a light at the camera, either winding).

A pixel centre is covered by a triangle when it lies inside or on its edges; the
nearest covering triangle wins (a z-buffer).  The rasteriser is a numba kernel (compiled
on first use, cached): an OpenGL version of this camera on Mesa's llvmpipe (the 3D
renderer's context) took 15 ms for a 10,700-triangle face at 200 x 200 and 31 ms at
512 x 512 on the 2-core machine; the kernel draws both in a few ms.  A camera keeps
per-call buffers: give every thread its own.
"""

from __future__ import annotations

import math

import numpy as np

from ..errors import RenderInputError
from ..jit import njit

__all__ = ["MeshCamera", "vertex_normals", "srgb_to_linear"]

_F32 = np.float32
_SRGB_LUT = None


def srgb_to_linear(img: np.ndarray) -> np.ndarray:
    """sRGB-encoded image to linear RGB.

    Parameters
    ----------
    img : (h, w, 3) uint8 or uint16, or float in 0..1

    Returns
    -------
    (h, w, 3) float32
    """
    global _SRGB_LUT
    if img.dtype == np.uint8:
        if _SRGB_LUT is None:
            _SRGB_LUT = srgb_to_linear(np.arange(256, dtype=np.float64) / 255.0)
        return _SRGB_LUT[img]
    c = img.astype(np.float64) / 65535.0 if img.dtype == np.uint16 else img.astype(np.float64)
    c = np.clip(c, 0.0, 1.0)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4).astype(_F32)


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Unit vertex normals, the area-weighted mean of the adjacent faces' normals.

    Parameters
    ----------
    vertices : (V, 3) float
    faces : (F, 3) int

    Returns
    -------
    (V, 3) float32
        Oriented by the faces' winding; zero for a vertex on no face.
    """
    v = np.asarray(vertices, dtype=np.float64)
    a, b, c = v[faces[:, 0]], v[faces[:, 1]], v[faces[:, 2]]
    fn = np.cross(b - a, c - a)
    n = np.zeros_like(v)
    for k in range(3):
        for j in range(3):
            n[:, j] += np.bincount(faces[:, k], weights=fn[:, j], minlength=len(v))
    norm = np.linalg.norm(n, axis=1, keepdims=True)
    return (n / np.where(norm > 0, norm, 1.0)).astype(_F32)


@njit(cache=True, nogil=True)
def _rasterise(px, py, z, faces, zbuf, tri, b1, b2):  # pragma: no cover - compiled
    """Z-buffer rasterisation at pixel centres: per pixel the nearest covering triangle
    and the barycentric weights of its 2nd and 3rd vertex.

    px, py : (V,) float64 vertex positions in pixels (pixel centre ``(c + 0.5, r + 0.5)``)
    z : (V,) float64; faces : (F, 3) int64
    zbuf : (H, W) float32, +inf; tri : (H, W) int32, -1; b1, b2 : (H, W) float32
    """
    H, W = zbuf.shape
    for f in range(faces.shape[0]):
        i, j, k = faces[f, 0], faces[f, 1], faces[f, 2]
        x0, y0, x1, y1, x2, y2 = px[i], py[i], px[j], py[j], px[k], py[k]
        area = (x1 - x0) * (y2 - y0) - (x2 - x0) * (y1 - y0)
        if area == 0.0 or not math.isfinite(area):
            continue
        inv = 1.0 / area
        eps = 1e-9 * abs(area)
        c0 = max(int(math.ceil(min(x0, x1, x2) - 0.5)), 0)
        c1 = min(int(math.floor(max(x0, x1, x2) - 0.5)), W - 1)
        r0 = max(int(math.ceil(min(y0, y1, y2) - 0.5)), 0)
        r1 = min(int(math.floor(max(y0, y1, y2) - 0.5)), H - 1)
        for r in range(r0, r1 + 1):
            yc = r + 0.5
            for c in range(c0, c1 + 1):
                xc = c + 0.5
                w1 = ((xc - x0) * (y2 - y0) - (x2 - x0) * (yc - y0))
                w2 = ((x1 - x0) * (yc - y0) - (xc - x0) * (y1 - y0))
                w0 = area - w1 - w2
                if area > 0:
                    if w0 < -eps or w1 < -eps or w2 < -eps:
                        continue
                elif w0 > eps or w1 > eps or w2 > eps:
                    continue
                u1, u2 = w1 * inv, w2 * inv
                d = z[i] + u1 * (z[j] - z[i]) + u2 * (z[k] - z[i])
                if d < zbuf[r, c]:
                    zbuf[r, c] = d
                    tri[r, c] = f
                    b1[r, c] = u1
                    b2[r, c] = u2


@njit(cache=True, nogil=True)
def _interpolate(tri, b1, b2, faces, attr, out):  # pragma: no cover - compiled
    """``out[r, c] = attr`` interpolated over the covering triangle (0 where none)."""
    H, W = tri.shape
    for r in range(H):
        for c in range(W):
            f = tri[r, c]
            if f < 0:
                for ch in range(out.shape[2]):
                    out[r, c, ch] = 0.0
                continue
            i, j, k = faces[f, 0], faces[f, 1], faces[f, 2]
            u1, u2 = b1[r, c], b2[r, c]
            u0 = 1.0 - u1 - u2
            for ch in range(out.shape[2]):
                out[r, c, ch] = u0 * attr[i, ch] + u1 * attr[j, ch] + u2 * attr[k, ch]


@njit(cache=True, nogil=True, inline="always")
def _texel_at(tri, b1, b2, faces, uv, h, w, r, c):  # pragma: no cover - compiled
    """Bilinear taps of pixel ``(r, c)`` in an ``h x w`` image: the interpolated
    ``(u, 1 - v)``, texel centres at ``(i + 0.5) / size``, edges clamped."""
    f = tri[r, c]
    i, j, k = faces[f, 0], faces[f, 1], faces[f, 2]
    u1, u2 = b1[r, c], b2[r, c]
    u0 = 1.0 - u1 - u2
    u = u0 * uv[i, 0] + u1 * uv[j, 0] + u2 * uv[k, 0]
    v = u0 * uv[i, 1] + u1 * uv[j, 1] + u2 * uv[k, 1]
    x = min(max(u * w - 0.5, 0.0), w - 1.0)
    y = min(max((1.0 - v) * h - 0.5, 0.0), h - 1.0)
    xi, yi = min(int(x), w - 2) if w > 1 else 0, min(int(y), h - 2) if h > 1 else 0
    return xi, yi, min(xi + 1, w - 1), min(yi + 1, h - 1), x - xi, y - yi


@njit(cache=True, nogil=True)
def _sample(tri, b1, b2, faces, uv, image, lut, out):  # pragma: no cover - compiled
    """``out[r, c]``: ``image`` (h, w, 3) bilinear at the interpolated ``(u, 1 - v)``
    (:func:`_texel_at`); 0 where no triangle.  ``image`` is float with ``lut`` None, or a
    uint8 sRGB-encoded image with ``lut`` (256,) float32 decoding each texel as it is
    read: the same values as sampling ``lut[image]``."""
    H, W = tri.shape
    h, w = image.shape[0], image.shape[1]
    for r in range(H):
        for c in range(W):
            if tri[r, c] < 0:
                for ch in range(3):
                    out[r, c, ch] = 0.0
                continue
            xi, yi, xj, yj, fx, fy = _texel_at(tri, b1, b2, faces, uv, h, w, r, c)
            for ch in range(3):
                if lut is None:  # (numba compiles only the branch the types allow)
                    p00, p01 = image[yi, xi, ch], image[yi, xj, ch]
                    p10, p11 = image[yj, xi, ch], image[yj, xj, ch]
                else:
                    p00, p01 = lut[image[yi, xi, ch]], lut[image[yi, xj, ch]]
                    p10, p11 = lut[image[yj, xi, ch]], lut[image[yj, xj, ch]]
                top = p00 * (1.0 - fx) + p01 * fx
                bot = p10 * (1.0 - fx) + p11 * fx
                out[r, c, ch] = top * (1.0 - fy) + bot * fy


class MeshCamera:
    """Renders triangle meshes into depth maps and textures of one size each.

    Parameters
    ----------
    depth_shape : (int, int)
        Rows and columns of the depth map.
    texture_shape : (int, int)
        Rows and columns of the texture.
    field_mm : (float, float)
        Field of view (rows, cols) in mm of both, centred on the optical axis.
    """

    def __init__(self, depth_shape, texture_shape, field_mm=(200.0, 200.0)):
        self.depth_shape = tuple(int(v) for v in depth_shape)
        self.texture_shape = tuple(int(v) for v in texture_shape)[:2]
        self.field_mm = (float(field_mm[0]), float(field_mm[1]))
        if len(self.depth_shape) != 2 or min(self.depth_shape + self.texture_shape) < 1 \
                or min(self.field_mm) <= 0:
            raise RenderInputError(f"MeshCamera: depth_shape {depth_shape!r}, texture_shape "
                                   f"{texture_shape!r}, field_mm {field_mm!r}; expected "
                                   "positive (rows, cols) pairs")
        self._faces = np.zeros((0, 3), np.int64)
        self._uv = self._colors = self._image = None
        self._bufs = {}

    def set_mesh(self, faces: np.ndarray, n_vertices: int, *, uv: np.ndarray | None = None,
                 colors: np.ndarray | None = None, image: np.ndarray | None = None) -> None:
        """Set the topology and what colours it (kept until the next call).

        Parameters
        ----------
        faces : (F, 3) int
            Vertex indices, all ``< n_vertices``.
        n_vertices : int
        uv : (n_vertices, 2) float, optional
            With ``image``: texture coordinates (OBJ convention).
        colors : (n_vertices, 3) float, optional
            Linear RGB per vertex (used when there is no image).
        image : (h, w, 3) float or uint8, optional
            Texture image, row 0 at the top (as :meth:`set_image` takes it).
        """
        faces = np.ascontiguousarray(faces, dtype=np.int64)
        if faces.ndim != 2 or faces.shape[1] != 3 or (faces.size and (
                faces.min() < 0 or faces.max() >= n_vertices)):
            raise RenderInputError(f"MeshCamera.set_mesh: faces {faces.shape} must be (F, 3) "
                                   f"indices below {n_vertices}")
        self._faces = faces
        self._uv = self._colors = self._image = None
        if image is not None and uv is not None:
            self._uv = np.ascontiguousarray(uv, dtype=np.float64).reshape(n_vertices, 2)
            self.set_image(image)
        elif colors is not None:
            self._colors = np.ascontiguousarray(colors, dtype=np.float64).reshape(n_vertices, 3)

    def set_image(self, image: np.ndarray) -> None:
        """Replace the texture image (same topology and UVs).

        Parameters
        ----------
        image : (h, w, 3) float or uint8
            Linear RGB; or, uint8, sRGB-encoded as an 8-bit PNG stores it (decoded
            texel by texel as it is sampled: the same texture as :func:`srgb_to_linear`
            of it, without making the float image).
        """
        if isinstance(image, np.ndarray) and image.dtype == np.uint8:
            srgb_to_linear(image[:0])  # makes the table
            self._image = np.ascontiguousarray(image)
        else:
            self._image = np.ascontiguousarray(image, dtype=np.float32)

    def _raster(self, vertices: np.ndarray, shape):
        H, W = shape
        fy, fx = self.field_mm
        px = (vertices[:, 0] + fx / 2) * (W / fx)
        py = (vertices[:, 1] + fy / 2) * (H / fy)
        bufs = self._bufs.get(shape)
        if bufs is None:  # reused: allocating 4 fresh maps a frame costs more than drawing
            bufs = self._bufs[shape] = (np.empty((H, W), _F32), np.empty((H, W), np.int32),
                                        np.empty((H, W), _F32), np.empty((H, W), _F32))
        zbuf, tri, b1, b2 = bufs
        zbuf.fill(np.inf)
        tri.fill(-1)
        _rasterise(px, py, np.ascontiguousarray(vertices[:, 2]), self._faces, zbuf, tri, b1, b2)
        return zbuf, tri, b1, b2

    def render(self, vertices: np.ndarray, faces: np.ndarray | None = None
               ) -> tuple[np.ndarray, np.ndarray]:
        """Depth and texture of the mesh with these vertex positions.

        Parameters
        ----------
        vertices : (V, 3) float
            Capture camera coordinates, mm.
        faces : (F, 3) int, optional
            Ignored (the topology is :meth:`set_mesh`'s); kept for callers that pass it.

        Returns
        -------
        depth : (H, W) float32
            mm, NaN where no triangle covers the pixel centre.
        texture : (TH, TW, 3) float32
            Linear RGB; 0 where no triangle covers the pixel centre.
        """
        v = np.ascontiguousarray(vertices, dtype=np.float64)
        if v.ndim != 2 or v.shape[1] != 3:
            raise RenderInputError(f"MeshCamera.render: vertices are {v.shape}; expected (V, 3)")
        zbuf, _, _, _ = self._raster(v, self.depth_shape)
        depth = np.where(zbuf < np.inf, zbuf, np.float32(np.nan))
        _, tri, b1, b2 = self._raster(v, self.texture_shape)
        tex = np.empty((*self.texture_shape, 3), np.float32)
        if self._image is not None:
            _sample(tri, b1, b2, self._faces, self._uv, self._image,
                    _SRGB_LUT if self._image.dtype == np.uint8 else None, tex)
        elif self._colors is not None:
            _interpolate(tri, b1, b2, self._faces, self._colors, tex)
        else:
            n = vertex_normals(v, self._faces).astype(np.float64)
            _interpolate(tri, b1, b2, self._faces, n, tex)
            norm = np.linalg.norm(tex, axis=2)
            grey = 0.75 * (0.25 + 0.75 * np.abs(tex[..., 2]) / np.maximum(norm, 1e-12))
            tex[:] = np.where(tri >= 0, grey, 0.0)[..., None]
        return depth, tex

    def close(self) -> None:
        """Nothing to release (kept for the context-manager protocol)."""

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
