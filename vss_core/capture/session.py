"""Capture sessions on disk: discovery and validation of the session format.

A session is a folder::

    <session>/session.json      {"fps": 25, "speaker": "...", "phone_set": "arpabet",
                                 "pixel_mm": 1.0, "texture": "captured" or "shaded"}
    <session>/depth/<n>.exr     channel Z, millimetres, NaN = no surface
    <session>/texture/<n>.exr   channels R, G, B
    <session>/phones.TextGrid   or phones.lab
    <session>/audio.wav         optional
    <session>/transcript.txt    optional: with audio.wav and no label file, the labels
                                are made by forced alignment (a labeller, given by ingest)

:func:`open_session` checks everything that can be checked without decoding pixels
(JSON, frame numbering, every file's header and size, the labels against the
frames), so that a bad session is refused before anything is written.
"""

from __future__ import annotations

import hashlib
import json
import math
import re
import unicodedata
import wave
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import CaptureFormatError, LabelError
from .exr import exr_size, read_depth, read_texture
from .labels import PhoneIntervals, read_labels
from .phones import PHONE_SETS

__all__ = ["CaptureSession", "open_session", "discover_sessions", "session_fingerprints",
           "read_session_labels", "combined_fingerprint", "LABEL_FILES", "DEFAULT_PIXEL_MM",
           "parse_pixel_mm", "TRANSCRIPT_FILE", "normalised_name", "TEXTURE_KINDS"]

LABEL_FILES = ("phones.TextGrid", "phones.lab")
TEXTURE_KINDS = ("captured", "shaded")
"""``session.json``'s ``"texture"``: captured albedo (the default), or a shaded grey made
for an untextured mesh sequence (``vss import-meshes``), which the build weighs at 0."""
TRANSCRIPT_FILE = "transcript.txt"
DEFAULT_PIXEL_MM = (1.0, 1.0)
"""Capture geometry when ``session.json`` gives none: 1 mm per depth pixel (rows, cols).

The depth map is a height field seen along the optical axis (orthographic): depth pixel
``(r, c)`` is the point ``x = (c + 0.5 - W / 2) * pixel_mm[1]``, ``y = (r + 0.5 - H / 2) *
pixel_mm[0]`` mm from the optical axis (x right, y down), at depth ``z`` mm; the texture
covers the same field at its own resolution.  Head stabilisation and the 3D renderer
use this geometry; a 200 x 200 depth map at the default covers 200 x 200 mm."""


def normalised_name(folder) -> str:
    """A session's identity: its folder's name in Unicode NFC.

    File systems keep names as the bytes they were given: ``café`` typed on one
    machine is ``'caf\\xe9'`` (NFC), copied from macOS it may be ``'cafe\\u0301'`` (NFD),
    and the two look identical.  Every session name vss stores or compares is NFC, so
    both spellings are one session.

    Parameters
    ----------
    folder : path-like or str
        The session folder (its last component is used) or a name.

    Returns
    -------
    str
    """
    name = folder.name if isinstance(folder, Path) else str(folder)
    return unicodedata.normalize("NFC", name)


_FRAME_RE = re.compile(r"^(\d+)\.exr$", re.IGNORECASE)


@dataclass(frozen=True)
class CaptureSession:
    """A validated capture session (headers read, pixels not decoded).

    Attributes
    ----------
    name : str
        Folder name in Unicode NFC (:func:`normalised_name`); the session's identity in a
        corpus.
    path : Path
    fps : float
    phone_set : str
    speaker : str
    depth_files, texture_files : tuple of Path, length n_frames
        Frame ``n``'s files at index ``n``.
    depth_shape, texture_shape : (int, int)
    intervals : PhoneIntervals or None
        None only for a session to be labelled by alignment when no labeller was given
        (:func:`open_session`).
    labels_path : Path
        The label file, or ``transcript.txt`` for labels made by alignment.
    audio : dict or None
        ``{"path", "rate", "duration"}`` of ``audio.wav`` when present.
    pixel_mm : (float, float)
        Depth pixel pitch (rows, cols) in mm (:data:`DEFAULT_PIXEL_MM` when
        ``session.json`` gives no ``pixel_mm``).
    pixel_mm_default : bool
        Whether ``pixel_mm`` is the default.
    meta : dict
        The whole ``session.json``.
    fingerprint : str
        Digest of the two below (changes when either does).
    frames_fingerprint : str
        Digest of ``fps``, ``pixel_mm`` and the frame file names and sizes (what the
        frames are).
    labels_fingerprint : str
        Digest of ``phone_set`` and the label file's bytes, or of the transcript and the
        audio's name and size (what the labels are made from).
    labels_source : dict
        ``{"labels_source": "file"}``, or ``{"labels_source": "aligned", "aligner": ...}``.
    """

    name: str
    path: Path
    fps: float
    phone_set: str
    speaker: str
    depth_files: tuple[Path, ...]
    texture_files: tuple[Path, ...]
    depth_shape: tuple[int, int]
    texture_shape: tuple[int, int]
    intervals: PhoneIntervals
    labels_path: Path
    audio: dict | None
    pixel_mm: tuple[float, float] = DEFAULT_PIXEL_MM
    pixel_mm_default: bool = True
    meta: dict = field(repr=False, default_factory=dict)
    fingerprint: str = ""
    frames_fingerprint: str = ""
    labels_fingerprint: str = ""
    labels_source: dict = field(default_factory=lambda: {"labels_source": "file"})

    @property
    def n_frames(self) -> int:
        return len(self.depth_files)

    def read_frames(self, lo: int, hi: int, texture_dtype="float16"):
        """Decode frames ``lo:hi``.

        Returns
        -------
        depth : (hi - lo, H, W) float32
        texture : (hi - lo, TH, TW, 3) ``texture_dtype``

        Raises
        ------
        CaptureFormatError
            A truncated or otherwise unreadable frame, naming its file.
        """
        n = hi - lo
        depth = np.empty((n, *self.depth_shape), dtype=np.float32)
        texture = np.empty((n, *self.texture_shape, 3), dtype=texture_dtype)
        for i in range(n):
            depth[i] = read_depth(self.depth_files[lo + i], self.depth_shape, session=self.name)
            texture[i] = read_texture(self.texture_files[lo + i], self.texture_shape,
                                      dtype=texture_dtype, session=self.name)
            _check_finite(self.name, self.depth_files[lo + i], self.texture_files[lo + i],
                          depth[i], texture[i])
        return depth, texture

    def record(self) -> dict:
        """JSON-serialisable summary stored in the corpus attributes."""
        return {
            "name": self.name,
            "source": str(self.path),
            "fps": self.fps,
            "speaker": self.speaker,
            "phone_set": self.phone_set,
            "n_frames": self.n_frames,
            "labels": self.labels_path.name,
            "audio": self.audio,
            "pixel_mm": list(self.pixel_mm),
            "pixel_mm_default": self.pixel_mm_default,
            "fingerprint": self.fingerprint,
            "frames_fingerprint": self.frames_fingerprint,
            "labels_fingerprint": self.labels_fingerprint,
        } | self.labels_source | ({"texture": "shaded"} if self.texture_shaded else {})

    @property
    def texture_shaded(self) -> bool:
        """Whether the texture is a shaded grey, not captured (``session.json``'s
        ``"texture": "shaded"``; the build then weighs texture at 0)."""
        return self.meta.get("texture") == "shaded"


def _all_finite(a: np.ndarray) -> bool:
    """Whether every value of ``a`` is finite.  For float16, from the bits: NaN and
    ±inf are exactly the patterns whose exponent bits are all set (18x faster than
    ``np.isfinite``, which converts every half-float first)."""
    if a.dtype == np.float16:
        bits = np.ascontiguousarray(a).view(np.uint16)
        return a.size == 0 or int(np.bitwise_and(bits, 0x7FFF).max()) < 0x7C00
    return bool(np.isfinite(a).all())


def _check_finite(name: str, depth_path: Path, texture_path: Path, depth: np.ndarray,
                  texture: np.ndarray) -> None:
    """Refuse texture that is not finite where the corpus stores it (NaN, inf, or FLOAT
    above 65504, the largest float16) and infinite depth (NaN depth is a hole)."""
    if not _all_finite(texture):
        k = int((~np.isfinite(texture)).any(axis=-1).sum())
        raise CaptureFormatError(
            f"{texture_path}: {k} texture pixel(s) are NaN or infinite as stored "
            f"({texture.dtype}; HALF/float16 holds at most 65504); expected finite linear RGB "
            "- fix or drop this frame's texture and ingest again", session=name,
            path=str(texture_path))
    inf = np.isinf(depth)
    if inf.any():
        raise CaptureFormatError(
            f"{depth_path}: {int(inf.sum())} depth pixel(s) are infinite; expected "
            "millimetres, NaN where there is no surface", session=name, path=str(depth_path))


def _err(session: str, msg: str, path=None) -> CaptureFormatError:
    return CaptureFormatError(msg, session=session, path=str(path) if path else None)


def _read_meta(path: Path, name: str) -> dict:
    meta_path = path / "session.json"
    if not meta_path.is_file():
        raise _err(name, f"{meta_path}: session.json is missing; expected a JSON object "
                   'with at least {"fps": <frames per second>}', meta_path)
    try:
        meta = json.loads(meta_path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise _err(name, f"{meta_path}: malformed session.json ({err}); expected a JSON "
                   'object such as {"fps": 25}', meta_path) from None
    if not isinstance(meta, dict):
        raise _err(name, f"{meta_path}: session.json holds a {type(meta).__name__}; expected "
                   "a JSON object", meta_path)
    fps = meta.get("fps")
    if isinstance(fps, bool) or not isinstance(fps, int | float) or not math.isfinite(fps) \
            or fps <= 0:
        raise _err(name, f"{meta_path}: fps is {fps!r}; expected a positive number of frames "
                   "per second", meta_path)
    phone_set = meta.get("phone_set", "arpabet")
    if phone_set not in PHONE_SETS:
        raise _err(name, f"{meta_path}: phone_set is {phone_set!r}; expected one of "
                   f"{list(PHONE_SETS)}", meta_path)
    if "pixel_mm" in meta:
        parse_pixel_mm(meta["pixel_mm"], where=f"session {name!r}: {meta_path}")
    if meta.get("texture", "captured") not in TEXTURE_KINDS:
        raise _err(name, f"{meta_path}: texture is {meta['texture']!r}; expected one of "
                   f"{list(TEXTURE_KINDS)}", meta_path)
    return meta


def parse_pixel_mm(value, *, where: str = "") -> tuple[float, float]:
    """A pixel pitch as (rows, cols) mm: one positive number or two.

    Raises
    ------
    CaptureFormatError
        Anything else (naming ``where`` and the value).
    """
    vals = value if isinstance(value, list | tuple) else [value]
    ok = len(vals) in (1, 2) and all(
        not isinstance(v, bool) and isinstance(v, int | float) and math.isfinite(v) and v > 0
        for v in vals)
    if not ok:
        raise CaptureFormatError(f"{where}: pixel_mm is {value!r}; expected the depth pixel "
                                 "pitch in mm, one positive number or [rows, cols]")
    return (float(vals[0]), float(vals[-1]))


def _frame_files(folder: Path, name: str, kind: str) -> dict[int, Path]:
    if not folder.is_dir():
        raise _err(name, f"{folder}: {kind}/ folder is missing; expected {kind}/<n>.exr files",
                   folder)
    found: dict[int, Path] = {}
    for p in folder.iterdir():
        if p.name.startswith("."):
            continue
        m = _FRAME_RE.match(p.name)
        if not m:
            if p.suffix.lower() == ".exr":
                raise _err(name, f"{p}: frame file name {p.name!r} is not a frame number; "
                           "expected <n>.exr", p)
            continue
        n = int(m.group(1))
        if n in found:
            raise _err(name, f"{p}: frame {n} appears twice ({found[n].name} and {p.name})", p)
        found[n] = p
    return found


def _check_numbering(name: str, path: Path, depth: dict, texture: dict) -> int:
    if not depth and not texture:
        raise _err(name, f"{path}: empty session: no frames in depth/ or texture/", path)
    for n in sorted(set(depth) - set(texture)):
        raise _err(name, f"{depth[n]}: depth frame {n} has no texture "
                   f"(expected {path / 'texture' / depth[n].name})", depth[n])
    for n in sorted(set(texture) - set(depth)):
        raise _err(name, f"{texture[n]}: texture frame {n} has no depth "
                   f"(expected {path / 'depth' / texture[n].name})", texture[n])
    numbers = sorted(depth)
    if numbers[0] != 0:
        raise _err(name, f"{path / 'depth'}: frames start at {numbers[0]}; expected frame 0")
    for a, b in zip(numbers, numbers[1:]):
        if b != a + 1:
            raise _err(name, f"{path / 'depth'}: gap in frame numbering: frame {a} is followed "
                       f"by {b}; expected {a + 1}")
    return len(numbers)


def _audio_info(path: Path, name: str) -> dict | None:
    wav = path / "audio.wav"
    if not wav.exists():
        return None
    try:
        with wave.open(str(wav), "rb") as w:
            rate, n = w.getframerate(), w.getnframes()
    except (wave.Error, EOFError, OSError) as err:
        raise _err(name, f"{wav}: not a readable PCM WAV file ({err})", wav) from None
    return {"path": "audio.wav", "rate": rate, "duration": n / rate if rate else 0.0}


def combined_fingerprint(frames_fp: str, labels_fp: str) -> str:
    """The session record's ``fingerprint``: frames and labels together."""
    return hashlib.sha256(f"{frames_fp}:{labels_fp}".encode()).hexdigest()[:32]


def _frames_fingerprint(meta: dict, files) -> str:
    # the pixel size is part of what the frames are: it sets the head poses fitted to them
    pixel = meta.get("pixel_mm", "default")
    h = hashlib.sha256(f"fps={float(meta['fps'])!r};pixel_mm={pixel!r};".encode())
    for p in files:
        h.update(f"{p.parent.name}/{p.name}:{p.stat().st_size};".encode())
    return h.hexdigest()[:32]


def _labels_fingerprint(meta: dict, labels: Path, extra=()) -> str:
    """Digest of what a session's labels are made from: the label file, or (labels made
    by forced alignment) the transcript plus the audio's name and size (``extra``)."""
    h = hashlib.sha256(f"{labels.name};phone_set={meta.get('phone_set', 'arpabet')};".encode())
    h.update(labels.read_bytes())
    for p in extra:
        h.update(f"{p.name}:{p.stat().st_size};".encode())
    return h.hexdigest()[:32]


def _label_sources(path: Path) -> tuple[Path, tuple] | None:
    """The label file of a session, or ``transcript.txt`` and ``(audio.wav,)`` for a
    session to be labelled by alignment; None if neither (or both label files)."""
    present = [path / f for f in LABEL_FILES if (path / f).is_file()]
    if len(present) == 1:
        return present[0], ()
    wav, transcript = path / "audio.wav", path / "transcript.txt"
    if not present and wav.is_file() and transcript.is_file():
        return transcript, (wav,)
    return None


def session_fingerprints(path) -> tuple[str, str] | None:
    """``(frames_fingerprint, labels_fingerprint)`` of a session folder from file names,
    sizes and the label bytes only -- no EXR header is read, so checking thousands of
    ingested sessions is cheap.  None when the folder is not a readable session
    (:func:`open_session` says why)."""
    path = Path(path)
    try:
        meta = _read_meta(path, path.name)
        files = []
        for kind in ("depth", "texture"):
            found = _frame_files(path / kind, path.name, kind)
            files += [found[n] for n in sorted(found)]
        sources = _label_sources(path)
        if sources is None:
            return None
        return _frames_fingerprint(meta, files), _labels_fingerprint(meta, *sources)
    except (CaptureFormatError, OSError):
        return None


def read_session_labels(path, n_frames: int, fps: float, *,
                        labeller=None) -> tuple[PhoneIntervals, dict]:
    """Read and check a session's labels against frames already ingested.

    Parameters
    ----------
    path : path-like
    n_frames : int
    fps : float
    labeller : callable, optional
        For a session labelled by alignment (``audio.wav`` + ``transcript.txt``, no
        label file): ``labeller(audio, transcript, duration=, session=)`` returning
        ``(intervals, labels_source)``.

    Returns
    -------
    (PhoneIntervals, dict)
        The intervals and ``{"labels", "phone_set", "labels_fingerprint"}`` for the
        session record.

    Raises
    ------
    CaptureFormatError, LabelError
        As :func:`open_session`, naming the file.
    """
    path = Path(path)
    name = normalised_name(path)
    meta = _read_meta(path, name)
    sources = _label_sources(path)
    if sources is None or (sources[1] and labeller is None):
        raise LabelError(f"{path}: expected exactly one of {list(LABEL_FILES)} (or audio.wav "
                         "and transcript.txt to align)", session=name, path=str(path))
    phone_set = meta.get("phone_set", "arpabet")
    labels, extra = sources
    record = {}
    if extra:
        intervals, record = labeller(extra[0], labels, duration=n_frames / fps, session=name)
    else:
        intervals = read_labels(labels, phone_set, session=name)
    intervals.check_within(n_frames, fps, session=name)
    return intervals, record | {"labels": labels.name, "phone_set": phone_set,
                                "labels_fingerprint": _labels_fingerprint(meta, *sources)}


def open_session(path, *, depth_shape=None, texture_shape=None,
                 labeller=None) -> CaptureSession:
    """Validate a capture session folder without decoding its pixels.

    Parameters
    ----------
    path : path-like
        The session folder.
    depth_shape, texture_shape : (int, int), optional
        Sizes every frame must have (those of the corpus it will join); by default
        the first frame's sizes, which all other frames must share.
    labeller : callable, optional
        For a session with ``audio.wav`` and ``transcript.txt`` but no label file:
        ``labeller(audio_path, transcript_path, duration=seconds, session=name)``
        returns ``(PhoneIntervals, provenance dict)`` (ingest passes
        :func:`vss_core.speech.align.label_capture`).  Without one such a session
        opens with ``intervals=None`` (enough to compare its fingerprint).

    Returns
    -------
    CaptureSession

    Raises
    ------
    CaptureFormatError
        Naming the session, the file and what was expected.
    """
    path = Path(path)
    name = normalised_name(path)
    if not path.is_dir():
        raise _err(name, f"{path}: not a folder; expected a capture session folder", path)
    meta = _read_meta(path, name)
    depth = _frame_files(path / "depth", name, "depth")
    texture = _frame_files(path / "texture", name, "texture")
    n = _check_numbering(name, path, depth, texture)
    depth_files = tuple(depth[i] for i in range(n))
    texture_files = tuple(texture[i] for i in range(n))

    shapes = {}
    for kind, files, want in (("depth", depth_files, depth_shape),
                              ("texture", texture_files, texture_shape)):
        want = tuple(want) if want is not None else exr_size(files[0], session=name)
        for p in files:
            size = exr_size(p, session=name)
            if size != want:
                raise _err(name, f"{p}: {kind} frame is {size[0]}x{size[1]} (height x width); "
                           f"expected {want[0]}x{want[1]}", p)
        shapes[kind] = want

    present = [path / f for f in LABEL_FILES if (path / f).is_file()]
    wav, transcript = path / "audio.wav", path / TRANSCRIPT_FILE
    to_align = not present and wav.is_file() and transcript.is_file()
    if not present and not to_align:
        raise LabelError(f"{path}: no phone labels; expected one of {list(LABEL_FILES)}, "
                         f"or audio.wav and {TRANSCRIPT_FILE} to label by forced alignment",
                         session=name, path=str(path))
    if len(present) > 1:
        raise LabelError(f"{path}: both {present[0].name} and {present[1].name} present; "
                         "expected exactly one label file", session=name, path=str(path))
    fps = float(meta["fps"])
    labels_source = {"labels_source": "file"}
    if to_align:
        labels_path, extra = transcript, (wav,)
        intervals = None
        if labeller is not None:
            intervals, labels_source = labeller(wav, transcript, duration=n / fps, session=name)
    else:
        labels_path, extra = present[0], ()
        intervals = read_labels(labels_path, meta.get("phone_set", "arpabet"), session=name)
    if intervals is not None:
        intervals.check_within(n, fps, session=name)

    frames_fp = _frames_fingerprint(meta, depth_files + texture_files)
    labels_fp = _labels_fingerprint(meta, labels_path, extra)
    return CaptureSession(
        name=name,
        path=path,
        fps=fps,
        phone_set=meta.get("phone_set", "arpabet"),
        speaker=str(meta.get("speaker", "")),
        depth_files=depth_files,
        texture_files=texture_files,
        depth_shape=shapes["depth"],
        texture_shape=shapes["texture"],
        intervals=intervals,
        labels_path=labels_path,
        audio=_audio_info(path, name),
        pixel_mm=parse_pixel_mm(meta["pixel_mm"]) if "pixel_mm" in meta else DEFAULT_PIXEL_MM,
        pixel_mm_default="pixel_mm" not in meta,
        meta=meta,
        fingerprint=combined_fingerprint(frames_fp, labels_fp),
        frames_fingerprint=frames_fp,
        labels_fingerprint=labels_fp,
        labels_source=labels_source,
    )


def discover_sessions(captures) -> list[Path]:
    """Session folders under a captures folder, sorted by name.

    ``captures`` itself is the one session when it holds a ``session.json``;
    otherwise every non-hidden sub-folder is a session (and is validated as one, so a
    folder missing its ``session.json`` is reported, not skipped).

    Raises
    ------
    CaptureFormatError
        If ``captures`` is not a folder.
    """
    captures = Path(captures)
    if not captures.is_dir():
        raise CaptureFormatError(f"{captures}: captures folder does not exist or is not a "
                                 "folder", path=str(captures))
    if (captures / "session.json").is_file():
        return [captures]
    return sorted((p for p in captures.iterdir() if p.is_dir() and not p.name.startswith(".")),
                  key=lambda p: (normalised_name(p), p.name))
