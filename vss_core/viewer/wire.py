"""One frame on the wire: what the viewer's page needs to draw a textured depth surface.

The page draws the surface the preview renderer draws
(:func:`vss_core.render.renderer.surface_arrays`, a vertex per depth pixel), so the
server sends what that kernel computes, packed little-endian into one binary body::

    offset 0      4 bytes   magic b"VSF1"
           4      4 x u16   H, W (depth rows, cols), TH, TW (texture rows, cols)
           12     f32       median depth of the frame (mm; 0 when it has no surface)
           16     H*W f32   vertex depth (mm; 0 where the vertex has no depth)
           ...    H*W*4 u8  surface: unit normal as (n + 1) / 2 * 255 (camera coordinates,
                            x right, y down, z away from the camera), validity 255 / 0
           ...    TH*TW*4 u8  albedo: the texture sRGB-encoded (R, G, B, 255)

The albedo goes as 8-bit sRGB (the page samples it as an ``SRGB8_ALPHA8`` texture, so
filtering and lighting happen on linear values, as in the preview): a quarter of the
half-float texture's bytes, decoded by a table on the half-float bit patterns.
"""

from __future__ import annotations

import struct

import numpy as np

from ..errors import ViewerInputError
from ..render.renderer import surface_arrays

__all__ = ["MAGIC", "HEADER_BYTES", "encode_frame", "decode_frame", "srgb8", "frame_bytes",
           "frame_median"]

MAGIC = b"VSF1"
HEADER_BYTES = 16
_HEADER = struct.Struct("<4s4Hf")


def _srgb_table() -> np.ndarray:
    """sRGB-encoded uint8 of every float16 bit pattern (NaN and negatives -> 0)."""
    v = np.arange(65536, dtype=np.uint32).astype(np.uint16).view(np.float16).astype(np.float64)
    v = np.clip(np.nan_to_num(v, nan=0.0, posinf=1.0, neginf=0.0), 0.0, 1.0)
    s = np.where(v <= 0.0031308, 12.92 * v, 1.055 * np.power(v, 1 / 2.4) - 0.055)
    return np.round(s * 255.0).astype(np.uint8)


_SRGB = _srgb_table()
# one uint32 table per channel: R | G << 8 | B << 16 | 255 << 24 is the RGBA byte order
_LUT32 = (_SRGB.astype(np.uint32), _SRGB.astype(np.uint32) << 8,
          (_SRGB.astype(np.uint32) << 16) | np.uint32(0xFF000000))


def srgb8(texture: np.ndarray) -> np.ndarray:
    """Linear RGB -> sRGB-encoded RGBA ``uint8`` (alpha 255).

    Parameters
    ----------
    texture : (TH, TW, 3) float16 or float32
        Linear RGB in 0..1 (values outside are clipped, NaN becomes 0).  float32 is
        rounded to the nearest half first (a texture read from a HALF EXR is exact).

    Returns
    -------
    (TH, TW, 4) uint8
    """
    t = np.asarray(texture)
    if t.ndim != 3 or t.shape[2] != 3 or t.dtype.kind != "f":
        raise ViewerInputError(f"srgb8: texture is {t.shape} {t.dtype}; expected (TH, TW, 3) "
                               "float16 or float32")
    bits = np.asarray(t, dtype=np.float16).view(np.uint16)
    out = np.take(_LUT32[0], bits[..., 0])
    out |= np.take(_LUT32[1], bits[..., 1])
    out |= np.take(_LUT32[2], bits[..., 2])
    return out.astype("<u4", copy=False).view(np.uint8).reshape(t.shape[:2] + (4,))


def frame_bytes(depth_shape, texture_shape) -> int:
    """Size in bytes of one encoded frame."""
    H, W = depth_shape
    TH, TW = texture_shape[:2]
    return HEADER_BYTES + H * W * 8 + TH * TW * 4


def frame_median(buf: bytes) -> float:
    """The median depth (mm) in an encoded frame's header; 0 when it has no surface."""
    return float(_HEADER.unpack_from(buf, 0)[5])


def encode_frame(depth: np.ndarray, texture: np.ndarray, spacing, smooth_px: float) -> bytes:
    """Pack one frame for the page (layout in the module docstring).

    Parameters
    ----------
    depth : (H, W) float32
        mm, NaN where there is no surface.
    texture : (TH, TW, 3) float16 or float32
        Linear RGB.
    spacing : (float, float)
        mm between depth rows and between columns (``field_mm / (H, W)``).
    smooth_px : float
        ``RenderParams.normal_smooth_px``.

    Returns
    -------
    bytes
        :func:`frame_bytes` long.
    """
    d = np.asarray(depth, dtype=np.float32)
    if d.ndim != 2:
        raise ViewerInputError(f"encode_frame: depth is {d.shape}; expected (H, W)")
    H, W = d.shape
    TH, TW = np.shape(texture)[:2]
    surface, vz = surface_arrays(d, spacing, smooth_px, 1)
    valid = np.isfinite(d)
    median = float(np.median(d[valid])) if valid.any() else 0.0
    buf = bytearray(frame_bytes((H, W), (TH, TW)))
    _HEADER.pack_into(buf, 0, MAGIC, H, W, TH, TW, median)
    o = HEADER_BYTES
    out_z = np.frombuffer(buf, "<f4", H * W, o).reshape(H, W)
    np.copyto(out_z, vz)
    out_z[~np.isfinite(vz)] = 0.0
    o += H * W * 4
    out_s = np.frombuffer(buf, np.uint8, H * W * 4, o).reshape(H, W, 4)
    surface[..., 3] *= 2.0  # validity 0 / 1 -> -1 / 1, so that it ends as 0 / 255
    surface[..., 3] -= 1.0
    surface += 1.0  # (n + 1) * 127.5, rounded
    surface *= 127.5
    np.rint(surface, out=surface)
    out_s[...] = surface
    o += H * W * 4
    np.frombuffer(buf, np.uint8, TH * TW * 4, o).reshape(TH, TW, 4)[...] = srgb8(texture)
    return bytes(buf)


def decode_frame(buf: bytes) -> dict:
    """Inverse of :func:`encode_frame` (for tests and tools).

    Returns
    -------
    dict
        ``median`` (float), ``vertex_depth`` (H, W) float32 (0: none), ``normal``
        (H, W, 3) float32 in -1..1, ``valid`` (H, W) bool, ``albedo`` (TH, TW, 3) uint8.
    """
    magic, H, W, TH, TW, median = _HEADER.unpack_from(buf, 0)
    if magic != MAGIC or len(buf) != frame_bytes((H, W), (TH, TW)):
        raise ViewerInputError(f"decode_frame: {len(buf)} bytes with magic {magic!r}; "
                               f"expected {MAGIC!r} and {frame_bytes((H, W), (TH, TW))} bytes")
    o = HEADER_BYTES
    vz = np.frombuffer(buf, "<f4", H * W, o).reshape(H, W)
    o += H * W * 4
    surf = np.frombuffer(buf, np.uint8, H * W * 4, o).reshape(H, W, 4)
    o += H * W * 4
    alb = np.frombuffer(buf, np.uint8, TH * TW * 4, o).reshape(TH, TW, 4)
    return {"median": median, "vertex_depth": vz,
            "normal": surf[..., :3].astype(np.float32) / 127.5 - 1.0,
            "valid": surf[..., 3] == 255, "albedo": alb[..., :3]}
