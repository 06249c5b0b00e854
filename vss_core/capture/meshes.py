"""Mesh sequences on disk: what ``vss import-meshes`` reads, checked frame by frame.

Two layouts of a source folder ``SRC`` are read (meshes through trimesh):

* **scans** -- one mesh file per frame, ``*.obj`` (with its ``.mtl`` and texture image)
  or ``*.ply`` (texture image, vertex colours or none), numbered by the last run of
  digits in the name (``frame_0001.obj`` ...), consecutive.  Every frame has its own
  topology.  With ``registered=True`` the files share one topology (VOCASET ships its
  sequences so), which every frame must keep.
* **registered** -- one template mesh (topology, UVs, texture) plus a ``(T, V, 3)``
  vertex array ``*.npy`` (read memory-mapped: frames are streamed), optionally with
  per-frame texture images ``texture/<n>.png|.jpg|.exr``.

The frame rate is ``fps`` (``--fps``) or ``SRC/session.json``'s ``"fps"``; frame ``n``
is at ``n / fps``.  Mesh coordinates follow the usual mesh convention -- ``y`` up, the
face looking towards ``+z`` -- in mm, cm or m (:mod:`vss_core.capture.meshimport`
converts them).  Every error is a :class:`~vss_core.errors.MeshFormatError` naming the
file and the value found.
"""

from __future__ import annotations

import json
import math
import os
import re
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import MeshFormatError

__all__ = ["MeshFrame", "MeshSequence", "open_mesh_sequence", "read_mesh", "read_image",
           "check_image", "MESH_SUFFIXES", "IMAGE_SUFFIXES"]

MESH_SUFFIXES = (".obj", ".ply")
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".exr")
_NUMBER = re.compile(r"(\d+)(?!.*\d)")


@dataclass(frozen=True)
class MeshFrame:
    """One mesh as read.

    Attributes
    ----------
    vertices : (V, 3) float64
        File units and axes.
    faces : (F, 3) int64
    uv : (V, 2) float32 or None
        Texture coordinates (OBJ convention: ``v`` up from the image's bottom).
    image : (h, w, 3) float32 or None
        The texture image, linear RGB, row 0 at the top.
    colors : (V, 3) float32 or None
        Linear RGB per vertex.
    path : str
    """

    vertices: np.ndarray
    faces: np.ndarray
    uv: np.ndarray | None
    image: np.ndarray | None
    colors: np.ndarray | None
    path: str

    @property
    def textured(self) -> bool:
        return (self.uv is not None and self.image is not None) or self.colors is not None


def _err(msg: str, path) -> MeshFormatError:
    return MeshFormatError(msg, path=str(path))


def read_image(path, *, encoded: bool = False) -> np.ndarray:
    """A texture image as linear RGB.

    PNG and JPEG are taken as sRGB-encoded (8 or 16 bits), EXR as linear.

    Parameters
    ----------
    path : path-like
    encoded : bool
        Return an 8-bit sRGB image as stored, uint8, for
        :meth:`~vss_core.render.meshcam.MeshCamera.set_image` to decode as it samples
        (other images are returned linear as without it).

    Returns
    -------
    (h, w, 3) float32, or uint8 (sRGB-encoded) with ``encoded``

    Raises
    ------
    MeshFormatError
        Missing or unreadable file.
    """
    from ..render.meshcam import srgb_to_linear

    path = Path(path)
    if not path.is_file():
        raise _err(f"{path}: texture image not found", path)
    if path.suffix.lower() == ".exr":
        from .exr import read_texture
        try:
            return read_texture(path, dtype=np.float32)
        except Exception as err:
            raise _err(f"{path}: not a readable texture image ({err})", path) from None
    from PIL import Image
    try:
        with Image.open(path) as im:
            if im.mode in ("I;16", "I;16B", "I"):
                a = np.asarray(im).astype(np.uint16)
                a = np.repeat(a[..., None], 3, axis=2)
            else:
                im.load()
                a = np.asarray(im if im.mode == "RGB" else im.convert("RGB"))  # no copy
    except Exception as err:
        raise _err(f"{path}: not a readable texture image ({type(err).__name__}: {err}); "
                   f"expected one of {list(IMAGE_SUFFIXES)}", path) from None
    return a if encoded and a.dtype == np.uint8 else srgb_to_linear(a)


#: PNG colour type -> (channels, the bit depths it allows).
_PNG_TYPES = {0: (1, (1, 2, 4, 8, 16)), 2: (3, (8, 16)), 3: (1, (1, 2, 4, 8)),
              4: (2, (8, 16)), 6: (4, (8, 16))}


def _png_intact(data: bytes) -> bool:
    """Whether a PNG file's bytes are certainly intact and plain: the signature; the
    chunks IHDR (valid, not interlaced, at most 2**25 pixels), PLTE (a palette image
    needs it) and one unbroken run of IDAT, then IEND, each with its CRC-32; the zlib
    stream of the IDAT chunks whole (its Adler-32 checked), inflating to exactly
    ``height`` rows of ``1 + ceil(width * bits / 8)`` bytes (never more: inflation
    stops there), each row with filter type 0..4.  What decoding checks, without the
    unfiltering, which cannot fail.  Any other chunk (metadata, transparency,
    animation), whose checks are the decoder's own, makes it False: False says only
    that this check does not vouch for the file."""
    import struct
    import zlib

    if data[:8] != b"\x89PNG\r\n\x1a\n":
        return False
    pos, inflate, raw, palette = 8, zlib.decompressobj(), [], False
    expect = got = 0
    state = "start"  # -> header -> data -> done
    while state != "done":
        if pos + 12 > len(data):
            return False
        n, kind = struct.unpack(">I4s", data[pos:pos + 8])
        if pos + 12 + n > len(data):
            return False
        body = data[pos + 8:pos + 8 + n]
        if zlib.crc32(kind + body) != struct.unpack(">I", data[pos + 8 + n:pos + 12 + n])[0]:
            return False
        if kind == b"IHDR" and state == "start" and n == 13:
            w, h, bits, ctype, method, filters, interlace = struct.unpack(">IIBBBBB", body)
            if ctype not in _PNG_TYPES or bits not in _PNG_TYPES[ctype][1] \
                    or not 0 < w * h <= 2 ** 25 or (method, filters, interlace) != (0, 0, 0):
                return False
            row = 1 + (w * bits * _PNG_TYPES[ctype][0] + 7) // 8
            expect, state = h * row, "header"
        elif kind == b"PLTE" and state == "header":
            palette = True
        elif kind == b"IDAT" and state in ("header", "data"):
            if state == "header" and ctype == 3 and not palette:
                return False
            state = "data"
            try:
                out = inflate.decompress(body, expect - got + 1)
            except zlib.error:
                return False
            got += len(out)
            if got > expect or inflate.unconsumed_tail:
                return False
            raw.append(out)
        elif kind == b"IEND" and state == "data":
            state = "done"
        else:
            return False
        pos += 12 + n
    if not inflate.eof or got != expect:
        return False
    return int(np.frombuffer(b"".join(raw), np.uint8)[::row].max()) <= 4


def check_image(path) -> None:
    """Check that a texture image reads as :func:`read_image` reads it, without
    converting its pixels: a PNG whose chunks, checksums and image data check out
    (:func:`_png_intact`, about a third of the cost of decoding it) is taken as read;
    any other file is read.

    Raises
    ------
    MeshFormatError
        What :func:`read_image` raises for the same file.
    """
    path = Path(path)
    if path.suffix.lower() == ".png" and path.is_file():
        try:
            if _png_intact(path.read_bytes()):
                return
        except OSError:
            pass  # read_image says what is wrong
    read_image(path)


_MTLLIB = re.compile(rb"^[ \t]*mtllib[ \t]+([^\r\n]+)", re.MULTILINE)
_PLY_TEXTURE = re.compile(rb"^comment[ \t]+TextureFile[ \t]+([^\r\n]+)", re.MULTILINE)


def _texture_file(path: Path) -> Path | None:
    """The texture image a mesh names (OBJ: its materials' ``map_Kd``; PLY: its header's
    ``comment TextureFile``), or None.

    Raises
    ------
    MeshFormatError
        A material file or texture image that is not there, or several images.
    """
    with open(path, "rb") as fh:
        head = fh.read() if path.suffix.lower() == ".obj" else fh.read(4096)
    if path.suffix.lower() == ".ply":
        m = _PLY_TEXTURE.search(head.split(b"end_header")[0])
        if not m:
            return None
        img = path.parent / m.group(1).decode("utf-8", "replace").strip()
        if not img.is_file():
            raise _err(f"{path}: the texture image {img} named by its header (comment "
                       f"TextureFile {img.name}) is not there", path)
        return img
    images = []
    for lib in _MTLLIB.findall(head):
        mtl = path.parent / lib.decode("utf-8", "replace").strip()
        if not mtl.is_file():
            raise _err(f"{path}: its material file {mtl} (mtllib) is not there", path)
        for line in mtl.read_text("utf-8", "replace").splitlines():
            f = line.split()
            if f and f[0] == "map_Kd" and len(f) > 1:
                img = mtl.parent / f[-1]
                if not img.is_file():
                    raise _err(f"{path}: the texture image {img} named by {mtl.name} (map_Kd "
                               f"{f[-1]}) is not there", path)
                if img not in images:
                    images.append(img)
    if len(images) > 1:
        raise _err(f"{path}: its materials name {len(images)} texture images "
                   f"({[p.name for p in images][:4]}); expected one texture atlas", path)
    return images[0] if images else None


def _check_finite(v: np.ndarray, where, what="vertex") -> None:
    bad = ~np.isfinite(v).all(axis=1)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise _err(f"{where}: {int(bad.sum())} {what}(s) not finite, the first is {what} "
                   f"{i} = {v[i].tolist()}; expected finite coordinates", where)


def read_mesh(path, *, texture: bool = True) -> MeshFrame:
    """Read and check one OBJ or PLY mesh.

    Parameters
    ----------
    path : path-like
    texture : bool
        Read its texture image / vertex colours (False: geometry only).

    Returns
    -------
    MeshFrame

    Raises
    ------
    MeshFormatError
        Missing, unreadable, no vertices, no faces, non-finite vertices, faces naming
        vertices that are not there, a texture image its material names that is
        missing.
    """
    import trimesh

    path = Path(path)
    if not path.is_file():
        raise _err(f"{path}: mesh file not found", path)
    try:
        with warnings.catch_warnings():  # trimesh warns about what we check below
            warnings.simplefilter("ignore")
            # materials are read here (one image, named in the messages): trimesh's
            # loading of them costs more than the geometry
            mesh = trimesh.load(str(path), force="mesh", process=False, skip_materials=True)
    except Exception as err:
        raise _err(f"{path}: not a readable {path.suffix.lstrip('.').upper()} mesh "
                   f"({type(err).__name__}: {err})", path) from None
    v = np.asarray(getattr(mesh, "vertices", np.zeros((0, 3))), dtype=np.float64)
    f = np.asarray(getattr(mesh, "faces", np.zeros((0, 3))), dtype=np.int64)
    if v.ndim != 2 or len(v) == 0:
        try:  # a point cloud reads as an empty mesh: say what it is
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                n = len(getattr(trimesh.load(str(path), process=False), "vertices", ()))
        except Exception:
            n = 0
        if n:
            raise _err(f"{path}: mesh has no faces ({n} vertices, 0 faces: a point cloud); "
                       "expected a triangle mesh", path)
        fmt = path.suffix.lstrip(".").upper()
        raise _err(f"{path}: no vertices read (an empty file, or not {'an' if fmt == 'OBJ' else 'a'} "
                   f"{fmt} mesh); expected a triangle mesh", path)
    if f.ndim != 2 or len(f) == 0:
        raise _err(f"{path}: mesh has no faces ({len(v)} vertices, 0 faces: a point "
                   "cloud?); expected a triangle mesh", path)
    _check_finite(v, path)
    if f.min() < 0 or f.max() >= len(v):
        raise _err(f"{path}: a face names vertex {int(f.max())} of {len(v)}", path)
    uv = image = colors = None
    if texture:
        visual = getattr(mesh, "visual", None)
        kind = getattr(visual, "kind", None)
        img = _texture_file(path)
        if img is not None and kind == "texture" and getattr(visual, "uv", None) is not None \
                and len(visual.uv) == len(v):
            uv = np.asarray(visual.uv, dtype=np.float32)
            image = read_image(img)
        elif img is not None:
            raise _err(f"{path}: names the texture image {img.name} but has no texture "
                       "coordinates for its vertices (vt / u v)", path)
        elif kind == "vertex":
            c = np.asarray(visual.vertex_colors)[:, :3]
            if c.dtype == np.uint8 and not (c == c[0]).all():
                from ..render.meshcam import srgb_to_linear
                colors = srgb_to_linear(c[None])[0]
    return MeshFrame(v, f, uv, image, colors, str(path))


def _numbered(files: list[Path], what: str, where: Path) -> list[Path]:
    """``files`` sorted by the last number in their names, checked consecutive."""
    numbered = {}
    for p in files:
        m = _NUMBER.search(p.stem)
        if not m:
            raise _err(f"{p}: {what} file name {p.name!r} holds no frame number; expected "
                       "names such as frame_0000" + p.suffix, p)
        n = int(m.group(1))
        if n in numbered:
            raise _err(f"{p}: frame {n} appears twice ({numbered[n].name} and {p.name})", p)
        numbered[n] = p
    keys = sorted(numbered)
    for a, b in zip(keys, keys[1:]):
        if b != a + 1:
            raise _err(f"{where}: gap in the {what} numbering: {numbered[a].name} is followed "
                       f"by {numbered[b].name}; expected frame {a + 1}", where)
    return [numbered[k] for k in keys]


@dataclass
class MeshSequence:
    """A checked mesh sequence (frames read on demand).

    Attributes
    ----------
    src : Path
    kind : {"scans", "registered"}
        Scans are retimed by nearest frame, registered meshes by interpolation.
    fps : float
    n_frames : int
    files : list of Path
        Per-frame meshes (scans), or ``[template, vertex array]``.
    textures : list of Path or None
        Per-frame texture images of a registered sequence.
    meta : dict
        ``SRC/session.json`` (empty when there is none).
    """

    src: Path
    kind: str
    fps: float
    n_frames: int
    files: list
    textures: list | None = None
    meta: dict | None = None
    _template: MeshFrame | None = None
    _array: np.ndarray | None = None
    _fd: int | None = None  # the array's file, opened on the first row read

    def __del__(self):
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None

    @property
    def from_array(self) -> bool:
        """A template mesh plus a vertex array (not per-frame files)."""
        return self._array is not None

    @property
    def template(self) -> MeshFrame | None:
        """The shared topology (registered; per-frame files with ``registered=True``: the
        first frame)."""
        return self._template

    def vertices(self, n: int) -> np.ndarray:
        """Frame ``n``'s vertices ``(V, 3) float64``, checked finite and of the template's
        count (registered)."""
        if self._array is not None:
            a = self._array
            if not 0 <= n < a.shape[0]:
                raise _err(f"{self.files[1]}: frame {n} asked of its {a.shape[0]} frames",
                           self.files[1])
            if isinstance(a, np.memmap) and a.flags.c_contiguous:
                # one row read from the file, not paged in through the map: the map's
                # pages would count to the process's memory frame after frame
                row = a.dtype.itemsize * a.shape[1] * a.shape[2]
                if self._fd is None:
                    self._fd = os.open(a.filename, os.O_RDONLY)
                buf = os.pread(self._fd, row, a.offset + n * row)
                if len(buf) != row:
                    raise _err(f"{self.files[1]}: frame {n} is cut short ({len(buf)} of "
                               f"{row} bytes); expected the file as it was opened",
                               self.files[1])
                v = np.frombuffer(buf, a.dtype).reshape(a.shape[1:]).astype(np.float64)
            else:
                v = np.asarray(a[n], dtype=np.float64)
            _check_finite(v, f"{self.files[1]} frame {n}")
            return v
        return self.frame(n, texture=False).vertices

    def frame(self, n: int, *, texture: bool = True) -> MeshFrame:
        """Frame ``n`` as a :class:`MeshFrame` (a registered frame: the template's
        topology, UVs and image -- or frame ``n``'s own image -- with its vertices)."""
        if self._array is not None:
            t = self._template
            image = t.image
            if texture and self.textures is not None:
                image = read_image(self.textures[n])
            return MeshFrame(self.vertices(n), t.faces, t.uv, image, t.colors,
                             f"{self.files[1]} frame {n}")
        return self.checked(n, read_mesh(self.files[n], texture=texture))

    def checked(self, n: int, m: MeshFrame) -> MeshFrame:
        """``m`` (frame ``n``'s file as read) checked against the shared topology."""
        t = self._template
        if t is not None and len(m.vertices) != len(t.vertices):
            raise _err(f"{self.files[n]}: {len(m.vertices)} vertices, but the registered "
                       f"sequence's first frame {self.files[0].name} has {len(t.vertices)}; "
                       "expected the same topology in every frame (or import the files as "
                       "scans, without --registered)", self.files[n])
        return m


def _read_src_meta(src: Path) -> dict:
    p = src / "session.json"
    if not p.is_file():
        return {}
    try:
        meta = json.loads(p.read_text("utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise _err(f"{p}: malformed session.json ({err}); expected a JSON object", p) from None
    if not isinstance(meta, dict):
        raise _err(f"{p}: session.json holds a {type(meta).__name__}; expected an object", p)
    return meta


def _frame_rate(src: Path, fps, meta: dict) -> float:
    given = meta.get("fps")
    where = src / "session.json"
    if fps is None and given is None:
        raise _err(f"{src}: no frame rate: neither --fps nor {where}'s \"fps\" gives the "
                   "meshes' frames per second; expected one of them (e.g. --fps 60)", src)
    for value, name in ((fps, "--fps"), (given, f"{where}: fps")):
        if value is not None and (isinstance(value, bool) or not isinstance(value, int | float)
                                  or not math.isfinite(value) or value <= 0):
            raise _err(f"{name} is {value!r}; expected a positive number of frames per "
                       "second", where if name != "--fps" else src)
    if fps is not None and given is not None and abs(float(fps) - float(given)) > 1e-9:
        raise _err(f"{src}: --fps {fps:g} contradicts {where}'s fps {given!r}; give one",
                   src)
    return float(fps if fps is not None else given)


def open_mesh_sequence(src, *, fps: float | None = None, template=None,
                       registered: bool = False) -> MeshSequence:
    """Find and check a mesh sequence (the first frame read, the others on demand).

    Parameters
    ----------
    src : path-like
        The source folder.
    fps : float, optional
        Frames per second of the meshes, where ``SRC/session.json`` does not say.
    template : path-like, optional
        The template mesh of a registered sequence (default: the one mesh file in
        ``src`` beside the ``.npy``).
    registered : bool
        Per-frame files share one topology (retimed by interpolation).

    Returns
    -------
    MeshSequence

    Raises
    ------
    MeshFormatError
    """
    src = Path(src)
    if not src.is_dir():
        raise _err(f"{src}: mesh source folder does not exist or is not a folder", src)
    meta = _read_src_meta(src)
    rate = _frame_rate(src, fps, meta)
    arrays = sorted(p for p in src.iterdir() if p.suffix.lower() == ".npy")
    meshes = [p for p in src.iterdir() if p.suffix.lower() in MESH_SUFFIXES
              and not p.name.startswith(".")]
    if len(arrays) > 1:
        raise _err(f"{src}: {len(arrays)} vertex arrays ({[p.name for p in arrays]}); "
                   "expected one (T, V, 3) .npy", src)
    if arrays:
        npy = arrays[0]
        tpl = Path(template) if template is not None else None
        if tpl is None:
            if len(meshes) != 1:
                raise _err(f"{src}: a vertex array {npy.name} and {len(meshes)} mesh files "
                           f"({sorted(p.name for p in meshes)[:5]}); expected one template "
                           "mesh beside it (or --template)", src)
            tpl = meshes[0]
        t = read_mesh(tpl)
        try:
            arr = np.load(npy, mmap_mode="r", allow_pickle=False)
        except Exception as err:
            raise _err(f"{npy}: not a readable .npy vertex array ({type(err).__name__}: "
                       f"{err}); expected a (T, V, 3) float array", npy) from None
        if arr.ndim != 3 or arr.shape[2] != 3 or arr.shape[0] < 1 or arr.dtype.kind != "f":
            raise _err(f"{npy}: vertex array is {arr.shape} {arr.dtype}; expected (T, V, 3) "
                       "float (frames, vertices, xyz)", npy)
        if arr.shape[1] != len(t.vertices):
            raise _err(f"{npy}: {arr.shape[1]} vertices per frame, but the template {tpl} "
                       f"has {len(t.vertices)}; expected the template's topology (an OBJ "
                       "whose UV seams split vertices reads with more, one with vertices on "
                       "no face with fewer: export it with one UV per vertex, every vertex "
                       "on a face)", npy)
        textures = None
        tex_dir = src / "texture"
        if tex_dir.is_dir():
            imgs = [p for p in tex_dir.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES]
            if imgs:
                textures = _numbered(imgs, "texture image", tex_dir)
                if len(textures) != arr.shape[0]:
                    raise _err(f"{tex_dir}: {len(textures)} texture images for "
                               f"{arr.shape[0]} frames of {npy.name}; expected one per "
                               "frame", tex_dir)
                if t.uv is None:
                    raise _err(f"{tpl}: per-frame texture images in {tex_dir}, but the "
                               "template has no texture coordinates", tpl)
        seq = MeshSequence(src, "registered", rate, int(arr.shape[0]), [tpl, npy], textures,
                           meta, t, arr)
        seq.vertices(0)
        return seq
    if not meshes:
        raise _err(f"{src}: no meshes: expected per-frame {'/'.join(MESH_SUFFIXES)} files, or "
                   "a template mesh and a (T, V, 3) .npy vertex array", src)
    kinds = {p.suffix.lower() for p in meshes}
    if len(kinds) > 1:
        raise _err(f"{src}: both {sorted(kinds)} frames; expected one mesh format", src)
    files = _numbered(meshes, "mesh", src)
    first = read_mesh(files[0])
    return MeshSequence(src, "registered" if registered else "scans", rate, len(files), files,
                        None, meta, first if registered else None)
