"""The synthetic rig's face as mesh sequences, the inputs of ``vss import-meshes``.

Two exports of one rig session, in the usual mesh convention (``y`` up, the face
towards ``+z``; :func:`camera_to_mesh`), with the session's ``audio.wav``,
``phones.TextGrid`` and a ``session.json`` giving the frame rate:

* :func:`write_mesh_scans` -- per frame an OBJ, its MTL and a PNG texture (sRGB, 8 bits):
  a grid mesh with a vertex at every valid depth pixel of the rig's frame (head pose,
  mouth, holes as rendered), UVs mapping the texture over the field of view, as a
  multi-view stereo rig exports per-frame scans;
* :func:`write_mesh_registered` -- one template (the rest-pose grid of the face, fixed
  topology) and a ``(T, V, 3)`` vertex array: every frame's rest-pose surface with its
  mouth, moved by its head pose; optionally per-frame texture images (its unposed
  albedo) or untextured, as registered 4D sets are distributed.

Positions are the rig's capture camera coordinates mapped by :func:`camera_to_mesh`, so
``import-meshes`` with ``placement="keep"`` and ``depth_mm=DEPTH_MM`` puts every vertex
back where the rig had it.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..capture.labels import write_textgrid
from .face import FIELD_MM, FaceModel
from .session import SessionScript

__all__ = ["write_mesh_scans", "write_mesh_registered", "registered_vertices", "grid_mesh",
           "camera_to_mesh", "DEPTH_MM", "to_srgb8"]

DEPTH_MM = 550.0
"""Camera depth of the mesh origin in the exports (``placement="keep"``)."""


def camera_to_mesh(xyz: np.ndarray, unit_mm: float = 1.0) -> np.ndarray:
    """Camera coordinates (mm; ``y`` down, ``z`` away) to mesh coordinates (``y`` up, the
    face towards ``+z``, origin ``DEPTH_MM`` in front of the camera), in units of
    ``unit_mm``: ``(x, -y, DEPTH_MM - z) / unit_mm``."""
    out = np.array(xyz, dtype=np.float64, copy=True)
    out[..., 1] *= -1.0
    out[..., 2] = DEPTH_MM - out[..., 2]
    return out / unit_mm


def grid_mesh(depth: np.ndarray, field_mm=FIELD_MM):
    """A triangle mesh with a vertex at every finite depth pixel centre.

    Parameters
    ----------
    depth : (H, W) float
        mm, NaN where there is no surface.

    Returns
    -------
    vertices : (V, 3) float64
        Camera coordinates, mm.
    faces : (F, 3) int64
        Two triangles per 2 x 2 block of valid pixels, counter-clockwise seen from the
        camera side of the mesh convention.
    uv : (V, 2) float32
        The pixel's place in the field (OBJ convention, ``v`` up).
    index : (H, W) int64
        Vertex of each pixel, -1 where none (no surface, or on no whole 2 x 2 block of
        valid pixels).
    """
    H, W = depth.shape
    py, px = field_mm[0] / H, field_mm[1] / W
    ok = np.isfinite(depth)
    index = np.full((H, W), -1, np.int64)
    index[ok] = np.arange(int(ok.sum()))
    r, c = np.nonzero(ok)
    x = (c + 0.5) * px - field_mm[1] / 2
    y = (r + 0.5) * py - field_mm[0] / 2
    vertices = np.stack([x, y, depth[ok]], axis=1).astype(np.float64)
    uv = np.stack([(c + 0.5) / W, 1.0 - (r + 0.5) / H], axis=1).astype(np.float32)
    a, b, cc, e = index[:-1, :-1], index[1:, :-1], index[:-1, 1:], index[1:, 1:]
    quad = (a >= 0) & (b >= 0) & (cc >= 0) & (e >= 0)
    faces = np.concatenate([np.stack([a[quad], b[quad], cc[quad]], 1),
                            np.stack([cc[quad], b[quad], e[quad]], 1)])
    used = np.zeros(len(vertices), bool)  # a pixel on no whole 2 x 2 block: no vertex
    used[faces.ravel()] = True
    remap = np.cumsum(used) - 1
    index[ok] = np.where(used, remap, -1)
    return vertices[used], remap[faces], uv[used], index


def to_srgb8(texture: np.ndarray) -> np.ndarray:
    """Linear RGB in 0..1 to 8-bit sRGB: ``(h, w, 3) uint8``."""
    c = np.clip(np.asarray(texture, np.float64), 0.0, 1.0)
    s = np.where(c <= 0.0031308, 12.92 * c, 1.055 * c ** (1 / 2.4) - 0.055)
    return np.round(s * 255.0).astype(np.uint8)


def _write_obj(path: Path, v: np.ndarray, f: np.ndarray, uv: np.ndarray | None,
               mtl: str | None) -> None:
    parts = []
    if mtl:
        parts.append(f"mtllib {mtl}\nusemtl face\n")
    parts.append("".join(f"v {a:.5f} {b:.5f} {c:.5f}\n" for a, b, c in v.tolist()))
    if uv is not None:
        parts.append("".join(f"vt {a:.6f} {b:.6f}\n" for a, b in uv.tolist()))
        parts.append("".join(f"f {a}/{a} {b}/{b} {c}/{c}\n" for a, b, c in (f + 1).tolist()))
    else:
        parts.append("".join(f"f {a} {b} {c}\n" for a, b, c in (f + 1).tolist()))
    path.write_text("".join(parts))


def _write_png(path: Path, texture: np.ndarray) -> None:
    from PIL import Image
    Image.fromarray(to_srgb8(texture)).save(path, compress_level=1)


def _write_textured_obj(folder: Path, stem: str, v, f, uv, texture) -> None:
    (folder / f"{stem}.mtl").write_text(f"newmtl face\nKd 1 1 1\nmap_Kd {stem}.png\n")
    _write_png(folder / f"{stem}.png", texture)
    _write_obj(folder / f"{stem}.obj", v, f, uv, f"{stem}.mtl")


def _session_files(out: Path, script: SessionScript, n: int, fps: float | None,
                   extra: dict) -> None:
    """Labels and audio of the first ``n`` frames (cut there), and ``session.json``."""
    from scipy.io import wavfile
    duration = n / script.params.fps
    timings = [(a, min(b, duration), p) for a, b, p in script.timings if a < duration - 1e-9]
    if timings and timings[-1][2] == "sil":
        timings[-1] = (timings[-1][0], max(timings[-1][1], duration), "sil")
    write_textgrid(out / "phones.TextGrid", timings, "arpabet", duration=duration)
    audio = script.audio()[:int(round(duration * script.params.audio_rate))]
    wavfile.write(out / "audio.wav", script.params.audio_rate, audio)
    meta = ({"fps": fps} if fps is not None else {}) | {
        "speaker": "rig", "phone_set": "arpabet",
        "generator": "vss synthetic rig, mesh export"} | extra
    (out / "session.json").write_text(json.dumps(meta, indent=2))


def _fresh(out) -> Path:
    out = Path(out)
    if out.exists():
        raise FileExistsError(f"{out}: exists already; write the export to a new folder")
    out.mkdir(parents=True)
    return out


def write_mesh_scans(out, script: SessionScript, model: FaceModel, *, n_frames=None,
                     unit_mm: float = 1.0, with_fps: bool = True) -> Path:
    """Export a rig session as per-frame textured OBJ scans (``frame_<n>.obj``).

    Parameters
    ----------
    out : path-like
        New folder.
    script : SessionScript
    model : FaceModel
    n_frames : int, optional
        Only the first frames.
    unit_mm : float
        Mesh unit in mm (1: mm, 1000: m).
    with_fps : bool
        Write the frame rate into ``session.json`` (False: none, for the error case).

    Returns
    -------
    Path
    """
    out = _fresh(out)
    n = script.n_frames if n_frames is None else int(n_frames)
    for k, (depth, tex) in enumerate(script.frames(0, n, model)):
        v, f, uv, _ = grid_mesh(depth)
        _write_textured_obj(out, f"frame_{k:05d}", camera_to_mesh(v, unit_mm), f, uv, tex)
    _session_files(out, script, n, script.params.fps if with_fps else None, {})
    return out


def registered_vertices(script: SessionScript, model: FaceModel, lo: int, hi: int,
                        index: np.ndarray):
    """Frames ``lo:hi`` of the rig's registered face: the rest-pose surface with each
    frame's mouth at the pixels of ``index`` (a :func:`grid_mesh` of the rest mask),
    moved by the frame's head pose.

    Yields
    ------
    vertices : (V, 3) float64
        Camera coordinates, mm.
    texture : (TH, TW, 3) float32
        The frame's unposed albedo.
    """
    from ..geometry import rotation_matrix
    H, W = model.params.depth_shape
    ok = index >= 0
    r, c = np.nonzero(ok)
    x = (c + 0.5) * FIELD_MM[1] / W - FIELD_MM[1] / 2
    y = (r + 0.5) * FIELD_MM[0] / H - FIELD_MM[0] / 2
    order = np.argsort(index[ok])
    x, y, r, c = x[order], y[order], r[order], c[order]
    centre = np.asarray(model.rotation_centre, dtype=np.float64)
    for n in range(lo, hi):
        depth, tex = model.rest_frame(script.mouth[n])
        p = np.stack([x, y, depth[r, c]], axis=1)
        pose = np.asarray(script.pose[n], dtype=np.float64)
        rot = rotation_matrix(pose[3:])
        yield (p - centre) @ rot.T + centre + pose[:3], tex


def write_mesh_registered(out, script: SessionScript, model: FaceModel, *, n_frames=None,
                          textures: bool = True, unit_mm: float = 1000.0,
                          template_format: str = "obj") -> Path:
    """Export a rig session as a template mesh plus a ``(T, V, 3)`` vertex array.

    Parameters
    ----------
    out : path-like
        New folder: ``template.obj`` (or ``.ply``), ``vertices.npy`` (float32, in units
        of ``unit_mm``, default metres as VOCASET), ``texture/<n>.png`` when
        ``textures``.
    script, model, n_frames : as :func:`write_mesh_scans`
    textures : bool
        Per-frame texture images (False: untextured, a plain PLY template).
    unit_mm : float
    template_format : {"obj", "ply"}

    Returns
    -------
    Path
    """
    import trimesh

    out = _fresh(out)
    n = script.n_frames if n_frames is None else int(n_frames)
    rest, rest_tex = model.rest_frame(script.mouth[0])
    v0, f, uv, index = grid_mesh(rest)
    if textures:
        _write_textured_obj(out, "template", camera_to_mesh(v0, unit_mm), f, uv, rest_tex)
        (out / "texture").mkdir()
    elif template_format == "ply":
        trimesh.Trimesh(camera_to_mesh(v0, unit_mm), f, process=False).export(out / "template.ply")
    else:
        _write_obj(out / "template.obj", camera_to_mesh(v0, unit_mm), f, None, None)
    arr = np.lib.format.open_memmap(out / "vertices.npy", mode="w+", dtype=np.float32,
                                    shape=(n, len(v0), 3))
    for k, (v, tex) in enumerate(registered_vertices(script, model, 0, n, index)):
        arr[k] = camera_to_mesh(v, unit_mm)
        if textures:
            _write_png(out / "texture" / f"{k:05d}.png", tex)
    arr.flush()
    del arr
    _session_files(out, script, n, script.params.fps, {})
    return out
