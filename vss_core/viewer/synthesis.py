"""The viewer's access to a synthesis folder (the output of ``vss synthesize``).

:class:`SynthesisSource` checks the folder against the synthesis output format
(``manifest.csv``, ``synthesis.json``, ``frames/<n>.exr``), and gives the page's *clip*
(timeline, head motion, audio, the leave-one-out reference) as JSON-ready data and the
frames one at a time.  Optional parts are used when present:

* ``synthesis.json["head_motion"]`` -- the per-frame ``[yaw, pitch, roll]`` degrees the
  preview applied; without it the motion is recomputed exactly as the preview does
  (:func:`vss_core.render.headmotion.head_motion` with the recorded seed and
  ``render["head_motion_deg"]``); ``["head_translation_mm"]``, the per-frame ``[x, y,
  z]`` mm added after the rotation, when present;
* ``synthesis.json["reference"] = {"session": NAME, "source_frames": [first, stop]}`` --
  the captured frames a leave-one-out resynthesis reproduces, read from the corpus
  version named in ``synthesis.json``;
* the corpus version's unit graph, for the cost ``-ln P`` of every join;
* audio: ``audio.wav`` in the folder, else the ``audio`` file ``synthesis.json`` names.

Nothing is read whole: frames are read on demand, the graph's ``P`` only at the unit
pairs the synthesis joins.
"""

from __future__ import annotations

import csv
import json
import math
import threading
from pathlib import Path

import numpy as np

from ..capture.exr import read_frame
from ..corpus.store import is_corpus
from ..errors import CaptureFormatError, CorpusError, ViewerInputError
from ..params import RenderParams
from ..render.headmotion import head_motion
from ..synthesis.planning import MANIFEST_COLUMNS

__all__ = ["SynthesisSource", "geometry", "joins"]

_FORMAT = ("expected a synthesis folder written by 'vss synthesize' (manifest.csv, "
           "synthesis.json, frames/<n>.exr)")


def geometry(render: RenderParams, depth_shape, texture_shape) -> dict:
    """What the page needs to place and light the surface (JSON-ready).

    Parameters
    ----------
    render : RenderParams
    depth_shape, texture_shape : (int, int)

    Returns
    -------
    dict
        ``depth_shape``, ``texture_shape``, ``field_mm`` (rows, cols), ``fov_deg``,
        ``camera_offset_mm``, ``head_radius_mm``, ``light_dir`` (x right, y down, z
        towards the camera), ``ambient``, ``diffuse``, ``background`` (sRGB grey).
    """
    keys = ("field_mm", "fov_deg", "camera_offset_mm", "head_radius_mm", "light_dir",
            "ambient", "diffuse", "background")
    d = render.to_dict()
    return {"depth_shape": [int(x) for x in depth_shape],
            "texture_shape": [int(x) for x in texture_shape[:2]]} | {k: d[k] for k in keys}


def _bad(path: Path, what: str) -> ViewerInputError:
    return ViewerInputError(f"{path}: {what}; {_FORMAT}")


def _read_json(path: Path) -> dict:
    try:
        info = json.loads(path.read_text())
    except FileNotFoundError:
        raise _bad(path, "missing") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise _bad(path, f"not readable JSON ({err})") from None
    if not isinstance(info, dict):
        raise _bad(path, f"holds a {type(info).__name__}, not an object")
    return info


def _read_manifest(path: Path, n: int) -> dict:
    """Columns of ``manifest.csv`` (checked: n rows, frames 0..n-1 in order)."""
    try:
        with open(path, newline="") as fh:
            reader = csv.DictReader(fh)
            header = reader.fieldnames
            rows = list(reader)
    except FileNotFoundError:
        raise _bad(path, "missing") from None
    except (OSError, UnicodeDecodeError, csv.Error) as err:
        raise _bad(path, f"not readable CSV ({err})") from None
    if header is None or list(header) != list(MANIFEST_COLUMNS):
        raise _bad(path, f"columns {header}; expected {list(MANIFEST_COLUMNS)}")
    if len(rows) != n:
        raise _bad(path, f"{len(rows)} rows, but synthesis.json says n_frames = {n}")
    cols: dict = {"session": [], "source_frame": [], "target_phone": [], "unit": [], "jump": []}
    for k, r in enumerate(rows):
        try:
            if int(r["out_frame"]) != k:
                raise ValueError(f"out_frame {r['out_frame']!r} in row {k + 1}; expected {k}")
            cols["source_frame"].append(int(r["source_frame"]))
            cols["unit"].append(int(r["unit"]))
            jump = int(r["jump"])
            if jump not in (0, 1):
                raise ValueError(f"jump {r['jump']!r} in row {k + 1}; expected 0 or 1")
            cols["jump"].append(jump)
        except (TypeError, ValueError) as err:
            raise _bad(path, str(err) if "row" in str(err) else
                       f"row {k + 1} has a non-integer value ({err})") from None
        cols["session"].append(r["session"])
        cols["target_phone"].append(r["target_phone"])
    return cols


def _frame_files(folder: Path, n: int) -> list[Path]:
    """``frames/<k>.exr`` for k = 0..n-1 (any zero padding)."""
    frames = folder / "frames"
    if not frames.is_dir():
        raise _bad(frames, "missing (a synthesis written with --no-frames cannot be viewed)")
    found = {}
    for p in frames.iterdir():
        if p.suffix == ".exr" and p.stem.isdigit():
            found[int(p.stem)] = p
    missing = [k for k in range(n) if k not in found]
    if missing:
        raise _bad(frames, f"{len(missing)} of {n} frames missing "
                           f"(the first: frame {missing[0]})")
    return [found[k] for k in range(n)]


def _per_frame(value, path: Path, name: str, n: int, what: str) -> list:
    """A per-frame ``(n, 3)`` list of finite numbers from synthesis.json, checked."""
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        a = np.asarray(value, dtype=object)
    if a.dtype != np.float64 or a.shape != (n, 3) or not np.isfinite(a).all():
        raise _bad(path, f"{name} has shape {np.shape(a)}; expected {n} rows of {what}")
    return a.tolist()


def _translation(info: dict, path: Path, n: int) -> list | None:
    """``head_translation_mm`` of synthesis.json: per frame ``[x, y, z]`` mm (camera axes)
    added after the rotation, as the preview does; None when absent."""
    shift = info.get("head_translation_mm")
    return None if shift is None else \
        _per_frame(shift, path, "head_translation_mm", n, "[x, y, z] finite mm")


def _head_motion(info: dict, path: Path, n: int, fps: float, render: RenderParams) -> list:
    motion = info.get("head_motion")
    if motion is None:
        seed = info.get("seed", 0)
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise _bad(path, f"seed is {seed!r}; expected an integer >= 0")
        return head_motion(n, fps, seed, render.head_motion_deg).round(6).tolist()
    return _per_frame(motion, path, "head_motion", n, "[yaw, pitch, roll] finite degrees")


def joins(unit, jump, unit_session, prob_at) -> tuple[list, dict]:
    """The joins of a synthesis and their cost ``-ln P``.

    A join is a unit switch where the frame shown does not follow its predecessor
    (``jump``) and the units are not the capture's own continuation (the next phone's
    unit of the same session, as :mod:`vss_core.evaluation` counts them).

    Parameters
    ----------
    unit : sequence of int, length N
        Unit of each output frame (the manifest's ``unit``).
    jump : sequence of int, length N
        The manifest's ``jump`` (1: the frame does not follow its predecessor).
    unit_session : (U,) int
        Session index of every unit (``UnitTable.session``).
    prob_at : callable
        ``prob_at(a, b)`` with ``a, b`` ``(J,) int64`` unit indices gives the unit
        graph's ``P`` at those pairs, ``(J,)`` float (read only there).

    Returns
    -------
    joins : list of int
        Output frames that start after a join.
    costs : dict of int to float or None
        ``-ln P`` of each join, rounded to 4 digits (None where ``P = 0``).
    """
    switches = [k for k in range(1, len(unit)) if unit[k] != unit[k - 1]]
    a = np.array([unit[k - 1] for k in switches], dtype=np.int64)
    b = np.array([unit[k] for k in switches], dtype=np.int64)
    play_on = (unit_session[a] == unit_session[b]) & (b == a + 1)
    keep = ~play_on & np.array([bool(jump[k]) for k in switches], dtype=bool)
    found = [k for k, j in zip(switches, keep) if j]
    p = np.asarray(prob_at(a[keep], b[keep]), dtype=np.float64) if keep.any() \
        else np.zeros(0)
    with np.errstate(divide="ignore"):
        cost = -np.log(p)
    return found, {k: (round(float(c), 4) + 0.0 if np.isfinite(c) else None)
                   for k, c in zip(found, cost)}


class SynthesisSource:
    """A checked synthesis folder, read on demand.

    Parameters
    ----------
    folder : path-like

    Raises
    ------
    ViewerInputError
        A missing folder, or files that do not follow the synthesis output format (the
        message names the file, what was found and what was expected).
    """

    kind = "synthesis"

    def __init__(self, folder):
        folder = Path(folder)
        if not folder.is_dir():
            what = "is a file, not a folder" if folder.exists() else "does not exist"
            raise ViewerInputError(f"{folder}: {what}; {_FORMAT}")
        if is_corpus(folder):
            raise ViewerInputError(f"{folder}: is a corpus, not a synthesis folder; show it "
                                   f"with 'vss view --corpus {folder}'")
        self.folder = folder.resolve()
        jpath = self.folder / "synthesis.json"
        self.info = info = _read_json(jpath)
        n, fps = info.get("n_frames"), info.get("fps")
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise _bad(jpath, f"n_frames is {n!r}; expected an integer >= 1")
        if isinstance(fps, bool) or not isinstance(fps, int | float) or not (
                math.isfinite(fps) and fps > 0):
            raise _bad(jpath, f"fps is {fps!r}; expected a number > 0")
        try:
            self.render = RenderParams.from_dict(info.get("render") or {})
        except (TypeError, ValueError) as err:
            raise _bad(jpath, f"render parameters unusable ({err})") from None
        self.n_frames, self.fps = n, float(fps)
        self.manifest = _read_manifest(self.folder / "manifest.csv", n)
        self.files = _frame_files(self.folder, n)
        self.head_motion = _head_motion(info, jpath, n, self.fps, self.render)
        self.head_translation = _translation(info, jpath, n)
        d, t = self.read(0)
        self.depth_shape, self.texture_shape = d.shape, t.shape[:2]
        self._pivot = float(np.nanmedian(d)) if np.isfinite(d).any() else None
        self._lock = threading.Lock()
        self._corpus_fetch = None
        self.reference, self.reference_error = self._reference()
        self.joins, self.join_costs, self.costs_error = self._join_costs()

    # -- what changes on disk ---------------------------------------------------------
    def signature(self) -> tuple:
        """Identity of the files read (a re-synthesis replacing the folder changes it)."""
        out = []
        for name in ("synthesis.json", "manifest.csv"):
            try:
                st = (self.folder / name).stat()
                out.append((st.st_ino, st.st_mtime_ns, st.st_size))
            except OSError:
                out.append(None)
        return tuple(out)

    # -- frames -----------------------------------------------------------------------
    def read(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """Depth ``(H, W) float32`` and texture ``(TH, TW, 3) float16`` of output frame k."""
        if isinstance(k, bool) or not isinstance(k, int) or not 0 <= k < self.n_frames:
            raise ViewerInputError(f"{self.folder}: frame {k!r} out of range; expected "
                                   f"0..{self.n_frames - 1}")
        try:
            d, t = read_frame(self.files[k], texture_dtype=np.float16)
        except CaptureFormatError as err:
            raise ViewerInputError(f"{err}; {_FORMAT}") from None
        if k and (d.shape != self.depth_shape or t.shape[:2] != self.texture_shape):
            raise _bad(self.files[k], f"depth {d.shape} and texture {t.shape[:2]}; expected "
                       f"{self.depth_shape} and {self.texture_shape} as in frame 0")
        return d, t

    def read_reference(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """Frame k of the captured sentence a leave-one-out resynthesis reproduces."""
        ref = self.reference
        if ref is None:
            raise ViewerInputError(f"{self.folder}: no reference frames"
                                   + (f" ({self.reference_error})" if self.reference_error
                                      else " (synthesis.json names none)"))
        if isinstance(k, bool) or not isinstance(k, int) or not 0 <= k < ref["n_frames"]:
            raise ViewerInputError(f"{self.folder}: reference frame {k!r} out of range; "
                                   f"expected 0..{ref['n_frames'] - 1}")
        with self._lock:
            return self._corpus_fetch(ref["corpus_frame"] + k)

    def pivot_mm(self) -> float:
        """Median depth of the first frame with a surface (the preview's rotation centre
        lies ``head_radius_mm`` behind it); 0 when no frame has one."""
        if self._pivot is None:
            pivot = 0.0
            for k in range(self.n_frames):
                d = self.read(k)[0]
                if np.isfinite(d).any():
                    pivot = float(np.nanmedian(d))
                    break
            self._pivot = pivot
        return self._pivot

    # -- corpus-side extras -----------------------------------------------------------
    def _version(self):
        from ..corpus.versions import version_attrs

        corpus = self.info.get("corpus")
        if not corpus:
            raise CorpusError("synthesis.json names no corpus")
        return Path(corpus), version_attrs(corpus, self.info.get("version"))

    def _reference(self):
        ref = self.info.get("reference")
        if ref is None:
            return None, None
        jpath = self.folder / "synthesis.json"
        try:
            session, (first, stop) = ref["session"], ref["source_frames"]
            first, stop = int(first), int(stop)
        except (TypeError, KeyError, ValueError):
            raise _bad(jpath, f"reference is {ref!r}; expected {{'session': NAME, "
                              "'source_frames': [first, stop]}") from None
        try:
            corpus, attrs = self._version()
        except (CorpusError, OSError) as err:
            return None, f"corpus unavailable: {err}"
        rec = next((s for s in attrs["sessions"] if s["name"] == session), None)
        if rec is None:
            return None, (f"session {session!r} is not in corpus {corpus} version "
                          f"{attrs['version']}")
        if not 0 <= first < stop <= int(rec["n_frames"]):
            return None, (f"source_frames [{first}, {stop}] outside session {session!r} "
                          f"(0..{rec['n_frames']})")
        from ..corpus.frames import FrameFetcher

        self._corpus_fetch = FrameFetcher(corpus)
        return {"session": session, "first": first, "n_frames": stop - first,
                "corpus_frame": int(rec["frame_start"]) + first}, None

    def _join_costs(self):
        """The joins of the manifest and their costs (:func:`joins`); without the corpus,
        every unit switch whose frame jumps counts as a join, cost unknown."""
        unit, jump = self.manifest["unit"], self.manifest["jump"]
        try:
            from ..corpus.versions import open_stage
            from ..graph.store import read_units

            corpus, attrs = self._version()
            g = open_stage(corpus, "graph", attrs["version"])
            found = joins(unit, jump, read_units(g).session,
                          lambda a, b: g["prob"].get_coordinate_selection((a, b)))
        except (CorpusError, OSError, KeyError, IndexError, ValueError) as err:
            return [k for k in range(1, self.n_frames) if unit[k] != unit[k - 1] and jump[k]], \
                {}, f"join costs unavailable: {err}"
        return (*found, None)

    # -- the page's data --------------------------------------------------------------
    def audio_path(self) -> Path | None:
        """The audio to play: ``audio.wav`` in the folder, else the file synthesis.json
        names (when it exists)."""
        own = self.folder / "audio.wav"
        if own.is_file():
            return own
        named = self.info.get("audio")
        if named and Path(named).is_file():
            return Path(named)
        return None

    def describe(self) -> dict:
        """The page's ``/api/info``: what is shown and how to draw it."""
        return {"kind": self.kind, "title": self.folder.name, "path": str(self.folder),
                "geometry": geometry(self.render, self.depth_shape, self.texture_shape),
                "method": self.info.get("method"), "corpus": self.info.get("corpus"),
                "version": self.info.get("version")}

    def clip(self) -> dict:
        """The page's ``/api/clip``: frames, timeline, head motion, audio, reference."""
        m = self.manifest
        ref = self.reference
        return {
            "n_frames": self.n_frames, "fps": self.fps, "frame_url": "frame/main/",
            "pivot_mm": self.pivot_mm(),
            "rows": {"session": m["session"], "source_frame": m["source_frame"],
                     "phone": m["target_phone"], "unit": m["unit"], "jump": m["jump"]},
            "unit_starts": [0] + [k for k in range(1, self.n_frames)
                                  if m["unit"][k] != m["unit"][k - 1]],
            "joins": self.joins,
            "costs": {str(k): v for k, v in self.join_costs.items()},
            "notes": [e for e in (self.reference_error, self.costs_error) if e],
            "head_motion": self.head_motion, "head_translation": self.head_translation,
            "audio": {"url": "audio/synthesis", "offset": 0.0} if self.audio_path() else None,
            "reference": None if ref is None else {
                "frame_url": "frame/reference/", "n_frames": ref["n_frames"],
                "session": ref["session"], "first": ref["first"]},
        }
