"""``vss import-meshes``: a mesh sequence plus its audio and labels as a capture session.

The meshes (:mod:`vss_core.capture.meshes`) are placed in the capture camera's frame,
retimed to the session rate, rendered along the optical axis into a depth map (mm) and a
texture (linear RGB) per frame (:class:`vss_core.render.meshcam.MeshCamera`), and
written in the session format (:mod:`vss_core.capture.session`) that ``vss ingest``
takes unchanged.

Placement (one rigid map for the whole sequence, so the session starts stabilised and
keeps the capture's own head motion after that, which the build's stabilisation
removes):

1. units: mm, cm or m (``units="auto"``: from the size of the first frame -- a face is
   ~0.2 m, ~20 cm or ~200 mm across); axes: mesh ``y`` up and the face towards ``+z``
   become camera ``y`` down and depth away from the camera;
2. with a template (``template=``, a mesh in the canonical head frame) the first frame is
   fitted to it rigidly (least squares over corresponding vertices for the same
   topology; trimmed point-to-plane ICP otherwise) and every frame moved by that fit;
3. the reference (the template, or else the first frame) is centred: its bounding box
   centred on the optical axis and its nearest point ``depth_mm`` from the camera
   (``placement="keep"``: the mesh origin on the axis at ``depth_mm``, nothing centred).

Retiming to ``fps_out``: output frame ``k`` is at ``k / fps_out`` within the meshes'
span ``[0, (T - 1) / fps]``; registered meshes are interpolated linearly between the two
frames around it (a per-frame texture image: the nearest frame's), scans take the
nearest frame.  Labels and audio are copied unchanged: their times are seconds.

An untextured sequence gets a shaded grey texture and ``"texture": "shaded"`` in its
``session.json``: the build then weighs texture at 0.

Frames are streamed (a few in flight; memory does not grow with the sequence), written
into a hidden folder beside ``out``, checked as a session, and renamed into place: a
failed import leaves nothing.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import time
from collections import OrderedDict
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import MeshFormatError
from ..params import Params, check_bounded
from ..progress import Progress
from .meshes import MeshFrame, MeshSequence, check_image, open_mesh_sequence, read_image, read_mesh

__all__ = ["MeshImportParams", "MeshImportReport", "import_meshes", "detect_units",
           "rigid_fit", "icp_fit", "retime", "UNITS_MM"]

UNITS_MM = {"mm": 1.0, "cm": 10.0, "m": 1000.0}
_CAMERA_AXES = np.array([1.0, -1.0, -1.0])  # mesh (y up, face to +z) -> camera (y down, z away)


@dataclass(frozen=True)
class MeshImportParams(Params):
    """How a mesh sequence becomes a capture session.

    Attributes
    ----------
    fps_out : float
        Frame rate of the session (the corpus rate), 1..1000.
    depth_shape, texture_shape : (int, int)
        Rows and columns of the depth maps and textures.
    field_mm : (float, float)
        Field of view (rows, cols) in mm of both (``pixel_mm`` = field / shape).
    units : {"auto", "mm", "cm", "m"}
    placement : {"centre", "keep"}
    depth_mm : float
        Depth of the reference's nearest point (``centre``) or of the mesh origin
        (``keep``), mm, 50..10000.
    """

    fps_out: float = 25.0
    depth_shape: tuple = (200, 200)
    texture_shape: tuple = (512, 512)
    field_mm: tuple = (200.0, 200.0)
    units: str = "auto"
    placement: str = "centre"
    depth_mm: float = 550.0

    def __post_init__(self):
        set_ = object.__setattr__
        for name, val in check_bounded("MeshImportParams", {"fps_out": (1.0, 1000.0, True),
                                       "depth_mm": (50.0, 10000.0, True)}, self).items():
            set_(self, name, val)
        for name in ("depth_shape", "texture_shape"):
            v = tuple(getattr(self, name))
            if len(v) != 2 or any(isinstance(x, bool) or int(x) != x or x < 8 for x in v):
                raise ValueError(f"MeshImportParams.{name} is {v!r}; expected (rows, cols), "
                                 "whole numbers >= 8")
            set_(self, name, (int(v[0]), int(v[1])))
        f = tuple(self.field_mm)
        if len(f) != 2 or not all(isinstance(x, int | float) and math.isfinite(x) and x > 0
                                  for x in f):
            raise ValueError(f"MeshImportParams.field_mm is {f!r}; expected (rows, cols) mm > 0")
        set_(self, "field_mm", (float(f[0]), float(f[1])))
        if self.units not in ("auto", *UNITS_MM):
            raise ValueError(f"MeshImportParams.units is {self.units!r}; expected 'auto', "
                             "'mm', 'cm' or 'm'")
        if self.placement not in ("centre", "keep"):
            raise ValueError(f"MeshImportParams.placement is {self.placement!r}; expected "
                             "'centre' or 'keep'")


@dataclass
class MeshImportReport:
    """What an import did.

    Attributes
    ----------
    out : str
    kind : str
    n_source, n_frames : int
        Mesh frames read from, session frames written.
    source_fps, fps : float
    textured : bool
        False: the texture is shaded and the session is flagged ``"texture": "shaded"``.
    units : str
    transform : dict
        ``{"rotation": 3x3, "translation_mm": 3, "fit_rms_mm": float or None}``: mesh
        (converted to mm and camera axes) to camera.
    seconds : float
    n_unused : int
        Source frames the import would not otherwise read (a mesh no output frame
        reads, or a per-frame image no output frame shows).
    unused_checked : bool
        Whether those were read and checked too.
    """

    out: str
    kind: str
    n_source: int
    n_frames: int
    source_fps: float
    fps: float
    textured: bool
    units: str
    transform: dict = field(default_factory=dict)
    seconds: float = 0.0
    n_unused: int = 0
    unused_checked: bool = False

    @property
    def frames_per_second(self) -> float:
        return self.n_frames / self.seconds if self.seconds else 0.0


def detect_units(vertices: np.ndarray) -> str:
    """``"m"``, ``"cm"`` or ``"mm"`` from a face's size: the diagonal of its bounding box
    is under 3 (metres), under 60 (centimetres) or more (millimetres)."""
    v = np.asarray(vertices, dtype=np.float64)
    diag = float(np.linalg.norm(v.max(axis=0) - v.min(axis=0)))
    return "m" if diag < 3.0 else "cm" if diag < 60.0 else "mm"


def rigid_fit(p: np.ndarray, q: np.ndarray, *, trim: float = 0.25,
              iterations: int = 3) -> tuple[np.ndarray, np.ndarray, float]:
    """The rotation and translation moving points ``p`` onto corresponding ``q``.

    Least squares (Kabsch), refit ``iterations`` times on the ``1 - trim`` closest pairs
    (a moving mouth does not tilt the head).

    Parameters
    ----------
    p, q : (N, 3) float

    Returns
    -------
    rot : (3, 3) float64
    shift : (3,) float64
        ``q ~ p @ rot.T + shift``.
    rms : float
        RMS distance of the kept pairs after the fit.
    """
    p, q = np.asarray(p, np.float64), np.asarray(q, np.float64)
    keep = np.ones(len(p), bool)
    for _ in range(max(1, iterations)):
        pc, qc = p[keep].mean(axis=0), q[keep].mean(axis=0)
        h = (p[keep] - pc).T @ (q[keep] - qc)
        u, _, vt = np.linalg.svd(h)
        d = np.sign(np.linalg.det(vt.T @ u.T)) or 1.0
        rot = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
        shift = qc - pc @ rot.T
        r = np.linalg.norm(p @ rot.T + shift - q, axis=1)
        keep = r <= np.quantile(r, 1.0 - trim) if trim > 0 and len(p) > 8 else keep
    rms = float(np.sqrt(np.mean(r[keep] ** 2)))
    return rot, shift, rms


def icp_fit(p: np.ndarray, q: np.ndarray, q_normals: np.ndarray, *, iterations: int = 40,
            trim: float = 0.2, tol_mm: float = 1e-4) -> tuple[np.ndarray, np.ndarray, float]:
    """Trimmed point-to-plane ICP of points ``p`` onto the surface sampled by ``q`` (no
    correspondence), started from aligned centroids.

    Point to plane (each step minimises the distances along the target's normals, the
    rotation linearised) does not pull the fit towards the target's vertices, as point to
    point does when both are sampled a few mm apart.

    Parameters
    ----------
    p : (N, 3) float
    q : (M, 3) float
    q_normals : (M, 3) float
        Unit normals of ``q``'s surface at its points.

    Returns
    -------
    rot, shift : as :func:`rigid_fit`
    rms : float
        RMS point-to-plane distance of the kept points (mm).
    """
    from scipy.spatial import cKDTree

    p, q = np.asarray(p, np.float64), np.asarray(q, np.float64)
    nq = np.asarray(q_normals, np.float64)
    tree = cKDTree(q)
    rot, shift = np.eye(3), q.mean(axis=0) - p.mean(axis=0)
    rms = math.inf
    for _ in range(iterations):
        moved = p @ rot.T + shift
        _, idx = tree.query(moved)
        n = nq[idx]
        d = np.einsum("ij,ij->i", q[idx] - moved, n)  # signed distance along the normal
        keep = np.abs(d) <= np.quantile(np.abs(d), 1.0 - trim)
        a = np.hstack([np.cross(moved[keep], n[keep]), n[keep]])
        x, *_ = np.linalg.lstsq(a, d[keep], rcond=None)
        wx, wy, wz = x[:3]
        step = np.array([[1.0, -wz, wy], [wz, 1.0, -wx], [-wy, wx, 1.0]])
        u, _, vt = np.linalg.svd(step)  # nearest rotation
        step = u @ vt
        rot, shift = step @ rot, step @ shift + x[3:]
        rms = float(np.sqrt(np.mean(d[keep] ** 2)))
        if np.linalg.norm(x[3:]) < tol_mm and np.linalg.norm(x[:3]) < 1e-7:
            break
    return rot, shift, rms


def retime(n_source: int, fps: float, fps_out: float, kind: str):
    """Which source frames make each output frame.

    Parameters
    ----------
    n_source : int
    fps, fps_out : float
    kind : {"scans", "registered"}

    Returns
    -------
    lo, hi : (K,) int64
        Source frames around output frame ``k`` (``lo == hi`` for scans: the nearest).
    weight : (K,) float64
        Weight of ``hi`` (``(1 - w) * lo + w * hi``); 0 for scans.
    nearest : (K,) int64
        The nearest source frame (its texture image).
    """
    span = (n_source - 1) / fps
    n_out = int(math.floor(span * fps_out + 1e-9)) + 1
    s = np.arange(n_out) * (fps / fps_out)
    nearest = np.minimum(np.floor(s + 0.5).astype(np.int64), n_source - 1)
    if kind == "scans":
        return nearest, nearest, np.zeros(n_out), nearest
    lo = np.minimum(np.floor(s + 1e-9).astype(np.int64), n_source - 1)
    hi = np.minimum(lo + 1, n_source - 1)
    w = np.where(hi > lo, s - lo, 0.0)
    w[np.abs(w) < 1e-9] = 0.0
    return lo, hi, w, nearest


class _Frames:
    """Source frames read on demand, the last few kept (interpolation and upsampling
    reuse them); reads are thread-safe (one lock per frame)."""

    def __init__(self, seq: MeshSequence, keep: int = 6, submit=None):
        import threading
        self.seq, self.keep, self.submit = seq, keep, submit
        self._cache: OrderedDict[int, object] = OrderedDict()
        self._lock = threading.Lock()

    def get(self, n: int, texture: bool) -> MeshFrame:
        import concurrent.futures as cf
        with self._lock:
            fut = self._cache.get(n)
            mine = fut is None
            if mine:
                fut = self._cache[n] = cf.Future()
                while len(self._cache) > self.keep:
                    self._cache.popitem(last=False)
        if mine:
            try:
                if self.submit is not None and not self.seq.from_array:  # another process
                    m = self.submit(read_mesh, self.seq.files[n], texture=texture).result()
                    fut.set_result(self.seq.checked(n, m))
                else:
                    fut.set_result(self.seq.frame(n, texture=texture))
            except BaseException as err:
                fut.set_exception(err)
        return fut.result()


def _labels(src: Path, meta: dict, n_out: int, fps_out: float):
    """The label sources to copy (checked against the session's frames)."""
    from .labels import read_labels
    from .session import LABEL_FILES, TRANSCRIPT_FILE

    present = [src / f for f in LABEL_FILES if (src / f).is_file()]
    wav, transcript = src / "audio.wav", src / TRANSCRIPT_FILE
    if len(present) > 1:
        raise MeshFormatError(f"{src}: both {present[0].name} and {present[1].name}; expected "
                              "one label file", path=str(src))
    if present:
        iv = read_labels(present[0], meta.get("phone_set", "arpabet"))
        iv.check_within(n_out, fps_out)
        copy = [present[0]]
    elif wav.is_file() and transcript.is_file():
        copy = [transcript]
    else:
        raise MeshFormatError(
            f"{src}: no phone labels; expected {' or '.join(LABEL_FILES)}, or audio.wav and "
            f"{TRANSCRIPT_FILE} (to label by forced alignment at ingest), beside the meshes",
            path=str(src))
    if wav.is_file():
        copy.append(wav)
    return copy


def _placement(seq: MeshSequence, template, params: MeshImportParams, units: str):
    """(rot, shift, fit_rms) of the map from mesh mm / camera axes to the camera."""
    scale = UNITS_MM[units] * _CAMERA_AXES
    first = seq.vertices(0) * scale
    rot, shift, rms = np.eye(3), np.zeros(3), None
    ref = first
    if template is not None:
        from ..render.meshcam import vertex_normals
        tm = read_mesh(template, texture=False)
        t = tm.vertices * scale
        if len(t) == len(first):
            rot, shift, rms = rigid_fit(first, t)
        else:
            rot, shift, rms = icp_fit(first, t, vertex_normals(t, tm.faces))
        ref = t
    if params.placement == "centre":
        lo, hi = ref.min(axis=0), ref.max(axis=0)
        shift = shift + np.array([-(lo[0] + hi[0]) / 2, -(lo[1] + hi[1]) / 2,
                                  params.depth_mm - lo[2]])
    else:
        shift = shift + np.array([0.0, 0.0, params.depth_mm])
    return rot, shift, rms


def import_meshes(src, out, *, fps: float | None = None, template=None,
                  registered: bool = False, params: MeshImportParams | None = None,
                  progress: Callable[[Progress], None] | None = None,
                  num_workers: int | None = None,
                  processes: bool | None = None,
                  check_unused: bool = True) -> MeshImportReport:
    """Turn a mesh sequence with its audio and labels into a capture session.

    Parameters
    ----------
    src : path-like
        Meshes (:func:`~vss_core.capture.meshes.open_mesh_sequence`), ``audio.wav``,
        and ``phones.TextGrid`` / ``phones.lab`` or ``transcript.txt``; optional
        ``session.json`` (``fps``, ``speaker``, ``phone_set``).
    out : path-like
        The session folder to write; must not exist.
    fps : float, optional
        The meshes' frame rate where ``session.json`` does not give it.
    template : path-like, optional
        A mesh in the canonical head frame to fit the first frame to (for a registered
        sequence also its default topology).
    registered : bool
        Per-frame files share one topology: interpolate instead of nearest frame.
    params : MeshImportParams, optional
    progress : callable, optional
        Receives :class:`~vss_core.progress.Progress` in session frames.
    num_workers : int, optional
        Threads reading meshes and writing EXR files (default: the usable CPUs).
    processes : bool, optional
        Parse per-frame mesh files in ``num_workers`` worker processes (the parsing
        holds the GIL); by default when there are files to parse, more than one worker
        and at least 100 output frames (the processes take ~1 s to start).
    check_unused : bool
        First read what no output frame uses -- scans that retiming to a lower rate
        skips, array rows no instant interpolates with, per-frame images no output
        frame shows -- and refuse the import if one is damaged, as a used one would
        be: a damaged file in a sequence says something is wrong with the export.
        False: read only what is used.

    Returns
    -------
    MeshImportReport

    Raises
    ------
    MeshFormatError
        Bad meshes, no frame rate, no labels; ``out`` exists; a frame whose mesh lies
        outside the field of view.  Nothing is left at ``out``.
    """
    from ..compute import local_workers
    from ..render.meshcam import MeshCamera
    from .exr import write_depth, write_texture
    from .session import open_session

    t0 = time.perf_counter()
    params = params or MeshImportParams()
    src, out = Path(src), Path(out)
    if out.exists():
        raise MeshFormatError(f"{out}: exists already; expected a new session folder (remove "
                              "it or name another)", path=str(out))
    seq = open_mesh_sequence(src, fps=fps, registered=registered,
                             template=template if not registered else None)
    meta = seq.meta or {}
    lo, hi, w, nearest = retime(seq.n_frames, seq.fps, params.fps_out, seq.kind)
    n_out = len(lo)
    copies = _labels(src, meta, n_out, params.fps_out)
    units = params.units if params.units != "auto" else detect_units(seq.vertices(0))
    rot, shift, rms = _placement(seq, template, params, units)
    scale = UNITS_MM[units] * _CAMERA_AXES
    lin = (rot * scale[None, :]).T  # camera = v @ lin + shift
    first = seq.frame(0)
    textured = first.textured
    workers = num_workers or local_workers()
    if processes is None:
        processes = not seq.from_array and workers > 1 and n_out >= 100
    shared = seq.template is not None  # one topology: set once
    unused_meshes, unused_images = _unused(seq, lo, hi, w, nearest, textured)
    n_unused = len(np.union1d(unused_meshes, unused_images))
    tmp = out.parent / f".{out.name}.tmp-{os.getpid()}"
    if tmp.exists():
        shutil.rmtree(tmp)
    camera = procs = None
    try:
        (tmp / "depth").mkdir(parents=True)
        (tmp / "texture").mkdir()
        if processes and not seq.from_array:
            import multiprocessing
            from concurrent.futures import ProcessPoolExecutor
            procs = ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn"))
        frames = _Frames(seq, submit=procs.submit if procs is not None else None)
        # first the source frames no output frame reads: a damaged one fails fast
        if check_unused and n_unused:
            _check_unused(seq, unused_meshes, unused_images, textured, procs, workers,
                          progress, src.name)
        camera = MeshCamera(params.depth_shape, params.texture_shape, params.field_mm)

        def load(k: int):
            i, j, wk = int(lo[k]), int(hi[k]), float(w[k])
            if seq.from_array:  # template + vertex array
                a = seq.vertices(i)
                v = a if wk == 0 else (1.0 - wk) * a + wk * seq.vertices(j)
                img = read_image(seq.textures[int(nearest[k])], encoded=True) \
                    if textured and seq.textures is not None else None
                return v @ lin + shift, seq.template, img
            a = frames.get(i, texture=textured)
            v = a.vertices if wk == 0 else \
                (1.0 - wk) * a.vertices + wk * frames.get(j, texture=textured).vertices
            img = frames.get(int(nearest[k]), texture=textured).image if shared else None
            return v @ lin + shift, a, img

        def write(k: int, depth, tex):
            write_depth(tmp / "depth" / f"{k:05d}.exr", depth)
            write_texture(tmp / "texture" / f"{k:05d}.exr", tex)
            return k

        if shared:
            t = seq.template
            camera.set_mesh(t.faces, len(t.vertices), uv=t.uv, colors=t.colors,
                            image=first.image if textured else None)
        ahead = 2 * workers
        done = 0
        with ThreadPoolExecutor(workers) as pool:
            loads = {k: pool.submit(load, k) for k in range(min(ahead, n_out))}
            writes = []
            for k in range(n_out):
                v, mesh, img = loads.pop(k).result()
                if k + ahead < n_out:
                    loads[k + ahead] = pool.submit(load, k + ahead)
                if not shared:
                    if mesh.textured != textured:
                        raise MeshFormatError(
                            f"{mesh.path}: {'has' if mesh.textured else 'has no'} texture, "
                            f"but the first frame {seq.files[0].name} "
                            f"{'has' if textured else 'has none'}; expected every frame "
                            "alike", path=mesh.path)
                    camera.set_mesh(mesh.faces, len(v), uv=mesh.uv, colors=mesh.colors,
                                    image=mesh.image)
                elif isinstance(img, np.ndarray):
                    camera.set_image(img)
                depth, tex = camera.render(v, mesh.faces)
                if not np.isfinite(depth).any():
                    raise MeshFormatError(
                        f"{mesh.path}: output frame {k} shows no surface: the mesh lies "
                        f"outside the {params.field_mm[0]:g} x {params.field_mm[1]:g} mm field "
                        f"(its camera-space extent is {np.round(v.min(axis=0), 1).tolist()} to "
                        f"{np.round(v.max(axis=0), 1).tolist()} mm, read as {units}); expected "
                        "a face in front of the camera (check --units and the placement)",
                        path=mesh.path)
                writes.append(pool.submit(write, k, depth, tex))
                while writes and (writes[0].done() or len(writes) > ahead):
                    writes.pop(0).result()
                    done += 1
                    if progress and done < n_out:  # 100 % only once the session is in place
                        progress(Progress(f"import {src.name}", done, n_out,
                                          time.perf_counter() - t0))
            for f in writes:
                f.result()
                done += 1
                if progress and done < n_out:
                    progress(Progress(f"import {src.name}", done, n_out,
                                      time.perf_counter() - t0))
        for p in copies:
            shutil.copyfile(p, tmp / p.name)
        px = (params.field_mm[0] / params.depth_shape[0], params.field_mm[1] / params.depth_shape[1])
        transform = {"rotation": rot.tolist(), "translation_mm": shift.tolist(),
                     "fit_rms_mm": rms}
        session_meta = {k: v for k, v in meta.items() if k not in ("fps",)} | {
            "fps": params.fps_out, "pixel_mm": list(px),
            "texture": "captured" if textured else "shaded",
            "imported_from": {"source": str(src.absolute()), "kind": seq.kind,
                              "files": [str(p.name) for p in seq.files[:1]] + (
                                  [seq.files[-1].name] if len(seq.files) > 1 else []),
                              "n_frames": seq.n_frames, "fps": seq.fps, "units": units,
                              "placement": params.placement,
                              "template": str(template) if template else None,
                              "transform": transform, "params": params.to_dict()}}
        (tmp / "session.json").write_text(json.dumps(session_meta, indent=2,
                                                     ensure_ascii=False), encoding="utf-8")
        open_session(tmp)  # what ingest will check: refuse here, not there
        if out.exists():
            raise MeshFormatError(f"{out}: appeared while importing; left as it is",
                                  path=str(out))
        tmp.rename(out)
        if progress:
            progress(Progress(f"import {src.name}", n_out, n_out, time.perf_counter() - t0))
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    finally:
        if camera is not None:
            camera.close()
        if procs is not None:
            procs.shutdown(wait=True, cancel_futures=True)
    return MeshImportReport(out=str(out), kind=seq.kind, n_source=seq.n_frames,
                            n_frames=n_out, source_fps=seq.fps, fps=params.fps_out,
                            textured=textured, units=units, transform=transform,
                            seconds=time.perf_counter() - t0, n_unused=n_unused,
                            unused_checked=bool(check_unused and n_unused))


def _unused(seq: MeshSequence, lo, hi, w, nearest, textured: bool
            ) -> tuple[np.ndarray, np.ndarray]:
    """What the import never reads: ``(meshes, images)`` (N,) int64 source frames.

    ``meshes``: frames whose mesh (a file, or an array row) no output frame reads --
    an output frame reads ``lo`` and, when it interpolates (``w > 0``), ``hi``; per-file
    registered meshes also read the ``nearest`` frame's file for its image.
    ``images``: for a template + array with per-frame texture images, the frames whose
    image no output frame shows (only the ``nearest`` one's is read)."""
    n = seq.n_frames
    lo, hi = np.asarray(lo, np.int64), np.asarray(hi, np.int64)
    used = np.zeros(n, bool)
    used[lo] = True
    used[hi[np.asarray(w) > 0]] = True
    if not seq.from_array and seq.template is not None:
        used[np.asarray(nearest, np.int64)] = True
    images = np.zeros(0, np.int64)
    if seq.from_array and textured and seq.textures is not None:
        shown = np.zeros(n, bool)
        shown[np.asarray(nearest, np.int64)] = True
        images = np.flatnonzero(~shown)
    return np.flatnonzero(~used), images


def _check_unused(seq: MeshSequence, meshes: np.ndarray, images: np.ndarray, textured: bool,
                  procs, workers: int, progress, label: str) -> None:
    """Read every source frame in ``meshes`` (and every texture image in ``images``) as
    an import reads a used one, raising :class:`MeshFormatError` for the first damaged
    one (meshes, then images, each in frame order)."""
    t0 = time.perf_counter()
    jobs = [("mesh", int(i)) for i in meshes] + [("image", int(i)) for i in images]

    def one(job) -> None:
        kind, i = job
        if kind == "image":
            check_image(seq.textures[i])
            return
        if seq.from_array:
            seq.vertices(i)
            return
        if procs is not None:
            m = seq.checked(i, procs.submit(read_mesh, seq.files[i], texture=textured).result())
        else:
            m = seq.frame(i, texture=textured)
        # scans must agree on texture; registered files show the first one's image
        # unless their own is there (as the import draws them)
        if seq.template is None and m.textured != textured:
            raise MeshFormatError(
                f"{m.path}: {'has' if m.textured else 'has no'} texture, but the first frame "
                f"{seq.files[0].name} {'has' if textured else 'has none'}; expected every "
                "frame alike", path=m.path)

    with ThreadPoolExecutor(workers) as pool:
        futs = [pool.submit(one, job) for job in jobs]
        for k, fut in enumerate(futs):
            try:
                fut.result()  # in frame order: the first damaged frame is the one named
            except BaseException:
                for f in futs[k:]:
                    f.cancel()
                raise
            if progress:
                progress(Progress(f"check {label}: unused source frames", k + 1, len(jobs),
                                  time.perf_counter() - t0))
