"""OpenEXR frame files: depth (channel ``Z``) and texture (``R``, ``G``, ``B``).

Thin validating readers and writers over the OpenEXR 3 Python API
(:class:`OpenEXR.File`).  Depth is millimetres, NaN where there is no surface;
texture is linear RGB.  Files are written ZIP-compressed so that Debian's OpenEXR
3.1 tools (``exrheader``) can read them, at zlib level :data:`ZIP_LEVEL`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import OpenEXR

from ..errors import CaptureFormatError
from ..jit import njit

__all__ = [
    "FRAME_COMPRESSIONS",
    "read_depth",
    "read_texture",
    "write_depth",
    "write_texture",
    "write_frame",
    "read_frame",
    "exr_size",
]

_FLOAT_TYPES = {OpenEXR.HALF: "HALF", OpenEXR.FLOAT: "FLOAT"}

#: zlib level of the ZIP-compressed files written in this process.  1, the fastest:
#: a 512 x 512 HALF texture takes 11.8 ms against 16.8 ms at OpenEXR's default (4),
#: for files 5 % larger; the format is the same, so every reader reads them.
ZIP_LEVEL = 1


def _set_zip_level(level: int) -> bool:
    """Set OpenEXR's process-wide default ZIP level.

    The Python API has no setting for it (a header's ``zipCompressionLevel`` is
    ignored); the library's C function ``exr_set_default_zip_compression_level`` is
    called in the extension module already loaded.  Returns False (the library's own
    default stays) where the library does not have it.
    """
    import ctypes
    try:
        fn = ctypes.CDLL(OpenEXR.__file__).exr_set_default_zip_compression_level
    except (OSError, AttributeError):
        return False
    fn.argtypes, fn.restype = [ctypes.c_int], None
    fn(int(level))
    return True


#: Whether :data:`ZIP_LEVEL` is in effect.
ZIP_LEVEL_SET = _set_zip_level(ZIP_LEVEL)


def _open(path: Path, session: str, header_only: bool = False) -> OpenEXR.File:
    if not path.is_file():
        raise CaptureFormatError(f"{path}: file is missing", session=session, path=str(path))
    try:
        exr = OpenEXR.File(str(path), separate_channels=True, header_only=header_only,
                           num_threads=1)
        if not header_only:
            exr.channels()  # forces the pixel read: truncated files fail here
    except Exception as err:  # the bindings raise RuntimeError/ValueError
        raise CaptureFormatError(
            f"{path}: not a readable OpenEXR file ({type(err).__name__}: {err}); expected a "
            "complete scan-line or tiled EXR image", session=session, path=str(path)) from None
    return exr


def _size(exr: OpenEXR.File) -> tuple[int, int]:
    lo, hi = exr.header()["dataWindow"]
    return int(hi[1] - lo[1] + 1), int(hi[0] - lo[0] + 1)


def exr_size(path, *, session: str = "") -> tuple[int, int]:
    """(height, width) of an EXR file's data window, reading only its header."""
    return _size(_open(Path(path), session, header_only=True))


def _channels(path: Path, exr: OpenEXR.File, names, shape, session: str) -> list[np.ndarray]:
    size = _size(exr)
    if shape is not None and size != tuple(shape):
        raise CaptureFormatError(
            f"{path}: frame is {size[0]}x{size[1]} (height x width); expected "
            f"{shape[0]}x{shape[1]} like the rest of the corpus", session=session, path=str(path))
    chans = exr.channels()
    missing = [n for n in names if n not in chans]
    if missing:
        raise CaptureFormatError(
            f"{path}: channel(s) {missing} missing; found {sorted(chans)}, expected "
            f"{list(names)}", session=session, path=str(path))
    out = []
    for n in names:
        ch = chans[n]
        if ch.type() not in _FLOAT_TYPES:
            raise CaptureFormatError(
                f"{path}: channel {n!r} has pixel type {ch.type().name}; expected HALF or FLOAT",
                session=session, path=str(path))
        if ch.xSampling != 1 or ch.ySampling != 1:
            raise CaptureFormatError(
                f"{path}: channel {n!r} is subsampled ({ch.xSampling}x{ch.ySampling}); "
                "expected full resolution", session=session, path=str(path))
        out.append(ch.pixels)
    return out


def read_depth(path, shape=None, *, session: str = "") -> np.ndarray:
    """Read a depth frame.

    Parameters
    ----------
    path : path-like
    shape : (int, int), optional
        Expected (height, width).
    session : str, optional
        Session name for error messages.

    Returns
    -------
    depth : (H, W) float32
        Millimetres, NaN where there is no surface (HALF is widened exactly).

    Raises
    ------
    CaptureFormatError
        Missing, truncated or non-EXR file; no ``Z`` channel; wrong size.
    """
    path = Path(path)
    exr = _open(path, session)
    (z,) = _channels(path, exr, ("Z",), shape, session)
    return np.ascontiguousarray(z, dtype=np.float32)


def read_texture(path, shape=None, dtype=np.float16, *, session: str = "") -> np.ndarray:
    """Read a texture frame.

    Parameters
    ----------
    path : path-like
    shape : (int, int), optional
        Expected (height, width).
    dtype : numpy dtype
        Output dtype (float16 or float32). FLOAT input read as float16 is rounded
        to the nearest half.
    session : str, optional

    Returns
    -------
    texture : (TH, TW, 3) ``dtype``
        Linear RGB.

    Raises
    ------
    CaptureFormatError
        Missing, truncated or non-EXR file; missing ``R``/``G``/``B``; wrong size.
    """
    path = Path(path)
    exr = _open(path, session)
    r, g, b = _channels(path, exr, ("R", "G", "B"), shape, session)
    out = np.empty(r.shape + (3,), dtype=dtype)
    with np.errstate(over="ignore"):  # FLOAT above 65504 becomes inf in float16: the
        out[..., 0], out[..., 1], out[..., 2] = r, g, b  # session reader refuses it
    return out


@njit(cache=True, nogil=True)
def _half_planes_kernel(bits, out):  # pragma: no cover - compiled
    """``out[ch, r, c]``: the IEEE half (as uint16 bits) nearest ``bits[r, c, ch]``
    (float32 bits), ties to even -- numpy's float32 -> float16 cast, written channel
    by channel; NaN stays NaN, overflow is infinity."""
    H, W, C = bits.shape
    for ch in range(C):
        for r in range(H):
            for c in range(W):
                f = bits[r, c, ch]
                sgn = (f >> 16) & 0x8000
                e = f & 0x7F800000
                if e >= 0x47800000:  # too large, infinite or NaN
                    sig = f & 0x007FFFFF
                    if e == 0x7F800000 and sig != 0:
                        h = 0x7C00 + (sig >> 13)
                        out[ch, r, c] = sgn | (h if h != 0x7C00 else 0x7C01)
                    else:
                        out[ch, r, c] = sgn | 0x7C00
                elif e <= 0x38000000:  # a subnormal half, or zero
                    if e < 0x33000000:
                        out[ch, r, c] = sgn
                    else:
                        ex = e >> 23
                        sig = (0x00800000 + (f & 0x007FFFFF)) >> (113 - ex)
                        if (sig & 0x3FFF) != 0x1000 or (f & 0x7FF) != 0:
                            sig += 0x1000
                        out[ch, r, c] = sgn + (sig >> 13)
                else:
                    sig = f & 0x007FFFFF
                    if (sig & 0x3FFF) != 0x1000:
                        sig += 0x1000
                    out[ch, r, c] = sgn + (((e - 0x38000000) >> 13) + (sig >> 13))


#: Values below which numpy converts to half (the kernel's start costs more).
_KERNEL_VALUES = 1 << 16


def half_planes(texture: np.ndarray) -> np.ndarray:
    """A ``(TH, TW, 3)`` texture as three contiguous float16 planes ``(3, TH, TW)``.

    numpy's float32 -> float16 cast, bit for bit; large float32 textures are converted
    by a compiled kernel that writes the planes directly (numpy's cast of the channels
    of a 512 x 512 texture took 2.4 ms of its 13 ms EXR write, the kernel 1.35 ms).
    """
    t = np.asarray(texture)
    if t.dtype != np.float32 or t.size < _KERNEL_VALUES or t.ndim != 3:
        h = np.asarray(t, dtype=np.float16)
        return np.ascontiguousarray(np.moveaxis(h, -1, 0))
    out = np.empty((t.shape[2], t.shape[0], t.shape[1]), np.uint16)
    _half_planes_kernel(np.ascontiguousarray(t).view(np.uint32), out)
    return out.view(np.float16)


def _header() -> dict:
    return {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}


def write_depth(path, depth: np.ndarray, *, half: bool = False) -> None:
    """Write a depth frame as channel ``Z``.

    Parameters
    ----------
    path : path-like
    depth : (H, W) float
        Millimetres, NaN where there is no surface.
    half : bool
        Store as HALF instead of FLOAT.
    """
    z = np.ascontiguousarray(depth, dtype=np.float16 if half else np.float32)
    OpenEXR.File(_header(), {"Z": z}, num_threads=1).write(str(path))


def write_texture(path, texture: np.ndarray, *, half: bool = True) -> None:
    """Write a texture frame as channels ``R``, ``G``, ``B``.

    Parameters
    ----------
    path : path-like
    texture : (TH, TW, 3) float
        Linear RGB.
    half : bool
        Store as HALF (default) instead of FLOAT.
    """
    if half:
        planes = half_planes(texture)
        chans = {c: planes[i] for i, c in enumerate("RGB")}
    else:
        chans = {c: np.ascontiguousarray(texture[..., i], dtype=np.float32)
                 for i, c in enumerate("RGB")}
    OpenEXR.File(_header(), chans, num_threads=1).write(str(path))


#: Lossless EXR compressions a synthesised frame may be written with (``--exr-compression``).
FRAME_COMPRESSIONS = {"none": OpenEXR.NO_COMPRESSION, "rle": OpenEXR.RLE_COMPRESSION,
                      "zips": OpenEXR.ZIPS_COMPRESSION, "zip": OpenEXR.ZIP_COMPRESSION,
                      "piz": OpenEXR.PIZ_COMPRESSION}


def write_frame(path, depth: np.ndarray, texture: np.ndarray, *, half: bool = True,
                compression: str = "zip") -> None:
    """Write one synthesised frame as a two-part EXR: part ``depth`` (channel ``Z``,
    FLOAT) and part ``texture`` (channels ``R``, ``G``, ``B``).

    OpenEXR requires the parts of one file to share a display window: both use the
    texture's; the depth part's data window is its own (smaller) size, and both
    cover the same field of view (as in the capture).

    Parameters
    ----------
    path : path-like
    depth : (H, W) float
        Millimetres, NaN where there is no surface.
    texture : (TH, TW, 3) float
        Linear RGB.
    half : bool
        Texture as HALF (default) instead of FLOAT.
    compression : str
        One of :data:`FRAME_COMPRESSIONS` (all lossless).

    Raises
    ------
    ValueError
        An unknown compression.
    """
    if compression not in FRAME_COMPRESSIONS:
        raise ValueError(f"EXR compression is {compression!r}; expected one of "
                         f"{sorted(FRAME_COMPRESSIONS)}")
    head = {"compression": FRAME_COMPRESSIONS[compression], "type": OpenEXR.scanlineimage}
    th, tw = texture.shape[:2]
    display = (np.zeros(2, np.int32), np.array([tw - 1, th - 1], np.int32))
    planes = half_planes(texture) if half else np.ascontiguousarray(
        np.moveaxis(np.asarray(texture, dtype=np.float32), -1, 0))
    parts = [
        OpenEXR.Part(head | {"name": "depth", "displayWindow": display},
                     {"Z": np.ascontiguousarray(depth, dtype=np.float32)}),
        OpenEXR.Part(head | {"name": "texture", "displayWindow": display},
                     {c: planes[i] for i, c in enumerate("RGB")}),
    ]
    OpenEXR.File(parts).write(str(path))


def read_frame(path, texture_dtype=np.float32) -> tuple[np.ndarray, np.ndarray]:
    """Read a frame written by :func:`write_frame`.

    Parameters
    ----------
    path : path-like
    texture_dtype : numpy dtype
        Of the returned texture (float16 keeps a HALF texture as stored, no conversion).

    Returns
    -------
    depth : (H, W) float32
    texture : (TH, TW, 3) texture_dtype

    Raises
    ------
    CaptureFormatError
        Unreadable file, or no ``depth``/``texture`` parts with the expected channels.
    """
    path = Path(path)
    try:
        exr = OpenEXR.File(str(path), separate_channels=True)
        parts = {p.name(): p.channels for p in exr.parts}
    except Exception as err:
        raise CaptureFormatError(f"{path}: not a readable OpenEXR file ({err})",
                                 path=str(path)) from None
    if "depth" not in parts or "texture" not in parts:
        raise CaptureFormatError(f"{path}: parts {sorted(parts)}; expected 'depth' and "
                                 "'texture'", path=str(path))
    depth = parts["depth"]["Z"].pixels.astype(np.float32)
    tex = np.stack([parts["texture"][c].pixels for c in "RGB"], axis=-1).astype(
        texture_dtype, copy=False)
    return depth, tex
