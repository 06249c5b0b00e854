"""``vss synthesize``: write a synthesis -- EXR frames, provenance manifest, 3D preview.

:func:`synthesize` plans the synthesis (:func:`vss_core.synthesis.planning.plan`), then streams
the played-back frames out of the corpus one chunk at a time -- head-stabilised
(:mod:`vss_core.synthesis.playback`), so joins never show the capture's head jumping --
and writes (the synthesis output format, ``docs/architecture.md``)::

    <out>/frames/<n>.exr     two parts: "depth" (Z, mm) and "texture" (R, G, B): the
                             played frame, head-stabilised (or as captured)
    <out>/manifest.csv       out_frame, time, session, source_frame, target_phone, unit, jump
    <out>/preview.mp4        the textured depth surface rendered in 3D under a head motion
                             of its own (noise rotations, a smooth captured pose track, or
                             none), the input audio muxed
    <out>/contact_sheet.png  evenly spaced preview frames with their provenance
    <out>/synthesis.json     what was asked, the units chosen, substitutions, timings
    <out>/target.TextGrid    the target phones as synthesised (also for --text)
    <out>/audio.wav          a copy of the input audio (when given)

Everything is written into a hidden staging folder beside ``out`` and renamed into
place at the end, so a failed synthesis leaves no half-written output (and, with
``overwrite``, the previous output untouched).

:func:`synthesize` is four steps, each taking and giving small frozen records: the
*target* (the output folder checked, the version pinned and found intact), the *plan*
(units and one source frame per output frame, the version's geometry, a resynthesised
session checked), the *frames* (manifest, TextGrid, EXR frames and the preview video,
streamed) and the *outputs* (contact sheet, ``synthesis.json``, the audio copy), then
the staging folder is published.
"""

from __future__ import annotations

import json
import os
import shutil
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from ..capture.exr import FRAME_COMPRESSIONS, write_frame
from ..capture.labels import PhoneIntervals, write_textgrid
from ..errors import SynthesisInputError
from ..params import RenderParams
from ..progress import Progress
from ..render.headmotion import head_motion
from ..render.renderer import FaceRenderer
from ..render.video import encode_mp4
from .planning import Plan, write_manifest
from .planning import plan as make_plan
from .playback import HEAD_POSES, PlaybackFrames, captured_motion

__all__ = ["SynthesisResult", "check_out_dir", "synthesize"]


@dataclass
class SynthesisResult:
    """What :func:`synthesize` wrote.

    Attributes
    ----------
    out : Path
    n_frames : int
    duration : float
        Seconds of output.
    files : dict of str to Path
    seconds : dict of str to float
        Wall time per step.
    substitutions : list
        (position, wanted class, used class) where the corpus lacked a class.
    plan : vss_core.synthesis.planning.Plan
    """

    out: Path
    n_frames: int
    duration: float
    files: dict = field(default_factory=dict)
    seconds: dict = field(default_factory=dict)
    substitutions: list = field(default_factory=list)
    plan: object = None


def _inside(path: Path, folder: Path) -> bool:
    return path == folder or folder in path.parents


def check_out_dir(out, corpus, overwrite: bool) -> Path:
    """Refuse an output folder that would damage something.

    Raises
    ------
    SynthesisInputError
        ``out`` inside the corpus (or the corpus inside ``out``), or an existing
        non-empty ``out`` without ``overwrite``, or ``out`` an existing file.
    """
    from ..corpus.paths import holds_corpus, inside

    out, corpus = Path(out).resolve(), Path(corpus).resolve()
    if _inside(out, corpus) or inside(out, corpus):  # also through another name (a mount)
        raise SynthesisInputError(f"--out {out} is inside the corpus {corpus}; expected a "
                                  "folder outside it (the corpus is never written by synthesis)")
    if _inside(corpus, out) or inside(corpus, out):
        raise SynthesisInputError(f"--out {out} contains the corpus {corpus}; expected a "
                                  "folder that does not hold it")
    if out.exists() and not out.is_dir():
        raise SynthesisInputError(f"--out {out} is an existing file; expected a folder")
    held = holds_corpus(out)
    if held:
        raise SynthesisInputError(f"--out {out}: {held}; expected a folder for synthesis "
                                  "output (a corpus or its report is never overwritten)")
    if out.is_dir() and any(out.iterdir()) and not overwrite:
        raise SynthesisInputError(f"--out {out} exists and is not empty; pass --overwrite to "
                                  "replace it, or name a new folder")
    return out


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _sweep(out: Path) -> None:
    """Remove staging folders of ``out`` left by syntheses that were killed."""
    for p in out.parent.glob(f".{out.name}.*-*"):
        kind, _, pid = p.name[len(out.name) + 2:].rpartition("-")
        if kind in ("partial", "old") and pid.isdigit() and not _pid_alive(int(pid)):
            shutil.rmtree(p, ignore_errors=True)


def _publish(stage: Path, out: Path, overwrite: bool) -> None:
    """Rename the finished ``stage`` to ``out``; an existing ``out`` is replaced only now
    (and only with ``overwrite``), and put back if the swap fails."""
    try:
        os.replace(stage, out)  # onto a missing or empty folder: atomic
        return
    except OSError as err:
        if not (overwrite and out.is_dir()):
            raise SynthesisInputError(f"--out {out} appeared meanwhile and is not empty; "
                                      "pass --overwrite to replace it") from err
    trash = out.parent / f".{out.name}.old-{os.getpid()}"
    os.replace(out, trash)
    try:
        os.replace(stage, out)
    except BaseException:
        os.replace(trash, out)
        raise
    shutil.rmtree(trash, ignore_errors=True)


def _font(size: int):
    """DejaVu Sans (it has the IPA letters; matplotlib ships it), else Pillow's own."""
    import importlib.util

    from PIL import ImageFont

    spec = importlib.util.find_spec("matplotlib")
    if spec is not None and spec.submodule_search_locations:
        ttf = Path(spec.submodule_search_locations[0]) / "mpl-data/fonts/ttf/DejaVuSans.ttf"
        if ttf.is_file():
            return ImageFont.truetype(str(ttf), size)
    return ImageFont.load_default(size=size)


def _sheet(picks: dict, rows: list, fps: float, out: Path, tile: int = 320) -> Path:
    """Contact sheet of the rendered preview frames ``picks`` (out_frame -> image): a grid
    of four columns, each frame labelled with its time, target phone and source frame."""
    from PIL import Image, ImageDraw

    keys = sorted(picks)
    cols = min(len(keys), 4)
    nrows = -(-len(keys) // cols)
    head, label = 34, 38
    font, title = _font(13), _font(16)
    sheet = Image.new("RGB", (cols * tile, head + nrows * (tile + label)), "white")
    draw = ImageDraw.Draw(sheet)
    draw.text((10, 8), f"synthesis preview: {len(rows)} frames at {fps:g} fps", fill="black",
              font=title)
    for i, n in enumerate(keys):
        r = rows[n]
        x, y = (i % cols) * tile, head + (i // cols) * (tile + label)
        prev = rows[n - 1] if n else None
        join = prev is not None and r["unit"] != prev["unit"] and not (
            r["unit"] == prev["unit"] + 1 and r["session"] == prev["session"])
        draw.text((x + 6, y + 2), f"{n / fps:.2f} s  /{r['target_phone']}/  unit {r['unit']}"
                  f"{'  (first frame after a join)' if join else ''}", fill="black", font=font)
        draw.text((x + 6, y + 19), f"{r['session']}:{r['source_frame']}", fill=(70, 70, 70),
                  font=font)
        img = Image.fromarray(np.asarray(picks[n], dtype=np.uint8)).resize((tile, tile),
                                                                           Image.LANCZOS)
        sheet.paste(img, (x, y + label))
    sheet.save(out, optimize=False)
    return out


def _stable_depth(z: float, smap) -> float:
    """Depth of the point ``(0, 0, z)`` of a frame once ``smap`` (``(A, b, c)`` or None)
    has stabilised it."""
    if smap is None:
        return z
    a, b, c = smap
    return float((a @ (np.array([0.0, 0.0, z]) - c) + c + b)[2])


def synthesize(corpus, target: PhoneIntervals, out, *, audio=None, method: str = "viterbi",
               version: str | None = None, render: RenderParams | None = None, seed: int = 0,
               overwrite: bool = False, frames: bool = True, preview: bool = True,
               stabilise: bool = True, head_pose: str = "noise", exclude_sessions=(),
               progress: Callable[[Progress], None] | None = None,
               sheet_frames: int = 8, target_info: dict | None = None,
               reference: str | None = None,
               exr_compression: str = "zip") -> SynthesisResult:
    """Synthesise ``target`` from a built corpus and write the outputs to ``out``.

    Parameters
    ----------
    corpus : path-like
        A built corpus.
    target : PhoneIntervals
        Phones and timings (see :mod:`vss_core.synthesis.targets`).
    out : path-like
        Output folder (created; see :func:`check_out_dir`).
    audio : path-like, optional
        WAV muxed into the preview; check it first with
        :func:`vss_core.synthesis.targets.check_audio`.
    method : {"viterbi", "paper", "greedy", "random"}
    version : str, optional
        Corpus version (default: the current one).
    render : RenderParams, optional
        Its ``field_mm`` is replaced by the corpus's capture geometry.
    seed : int
        Head motion (and the random baseline).
    overwrite : bool
        Replace an existing non-empty ``out``.
    frames, preview : bool
        Write the EXR frames / the preview video and contact sheet.
    stabilise : bool
        Play (and write) the frames with the captured head motion removed; False:
        as captured (joins then show the capture's head jumping).
    head_pose : {"noise", "captured", "none"}
        The head motion applied to the preview: seeded noise rotations of at most
        ``render.head_motion_deg`` (the paper), a smooth captured pose track
        (:func:`~vss_core.synthesis.playback.captured_motion`), or none.
    exclude_sessions : iterable of str
        Sessions whose units may not be used.
    reference : str, optional
        A session this synthesis resynthesises (left out): recorded in
        ``synthesis.json`` as ``reference`` = ``{"session", "source_frames": [0, n]}``
        so viewers can show the capture beside it.
    progress : callable, optional
    sheet_frames : int
    exr_compression : str
        Lossless compression of the EXR frames, one of
        :data:`vss_core.capture.exr.FRAME_COMPRESSIONS` (``"zip"``: the smallest files;
        ``"none"``: the fastest to write, about 1.5x the size).
    target_info : dict, optional
        How the target was made (the provenance of
        :func:`vss_core.synthesis.targets.prepare_target`), stored in ``synthesis.json``.

    Returns
    -------
    SynthesisResult

    Raises
    ------
    SynthesisInputError
        A bad output folder.
    CorpusError
        Unbuilt corpus or unknown version (from planning).
    """
    opts = _Options.checked(audio=audio, method=method, render=render or RenderParams(),
                            seed=seed, overwrite=overwrite, frames=frames, preview=preview,
                            stabilise=stabilise, head_pose=head_pose,
                            exclude_sessions=exclude_sessions, sheet_frames=sheet_frames,
                            target_info=target_info, reference=reference,
                            exr_compression=exr_compression)
    job = _target(corpus, target, out, version, opts)
    planned = _plan(job, opts)
    stage = _staging(job.out, opts.frames)
    try:
        played = _frames(job, planned, opts, stage, progress)
        files = _outputs(job, planned, played, opts, stage)
        _publish(stage, job.out, opts.overwrite)
    except BaseException:
        shutil.rmtree(stage, ignore_errors=True)
        raise
    files = {k: job.out / Path(v).name for k, v in files.items()}
    if opts.frames:
        files["frames"] = job.out / "frames"
    p = planned.plan
    seconds = {"plan": planned.seconds, "frames": played.seconds,
               "total": time.perf_counter() - job.started}
    return SynthesisResult(out=job.out, n_frames=planned.n, duration=planned.n / p.fps,
                           files=files, seconds=seconds, substitutions=p.substitutions, plan=p)


# -- the steps: target -> plan -> frames -> outputs ----------------------------------

@dataclass(frozen=True)
class _Options:
    """The choices of one synthesis: :func:`synthesize`'s keyword arguments, checked
    (see there); ``render`` is the one asked for, before the corpus's geometry."""

    audio: str | os.PathLike | None
    method: str
    render: RenderParams
    seed: int
    overwrite: bool
    frames: bool
    preview: bool
    stabilise: bool
    head_pose: str
    exclude_sessions: object
    sheet_frames: int
    target_info: dict | None
    reference: str | None
    exr_compression: str

    @classmethod
    def checked(cls, **kw) -> _Options:
        """Raises SynthesisInputError for an unknown head pose or EXR compression."""
        if kw["head_pose"] not in HEAD_POSES:
            raise SynthesisInputError(f"head pose is {kw['head_pose']!r}; expected one of "
                                      f"{HEAD_POSES}")
        if kw["exr_compression"] not in FRAME_COMPRESSIONS:
            raise SynthesisInputError(f"EXR compression is {kw['exr_compression']!r}; expected "
                                      f"one of {sorted(FRAME_COMPRESSIONS)}")
        return cls(**kw)


@dataclass(frozen=True)
class _Target:
    """What is synthesised, from what, into where.

    Attributes
    ----------
    corpus : Path
    phones : PhoneIntervals
    out : Path
        Checked (:func:`check_out_dir`), resolved.
    version : str
        The one corpus version everything reads.
    started : float
        ``time.perf_counter()`` when the synthesis started (after the output check).
    """

    corpus: Path
    phones: PhoneIntervals
    out: Path
    version: str
    started: float


@dataclass(frozen=True)
class _Planned:
    """The plan and what the output needs of the version.

    Attributes
    ----------
    plan : vss_core.synthesis.planning.Plan
    n : int
        Output frames.
    snapshot : dict
        The version's attributes.
    render : RenderParams
        The one asked for, with the corpus's capture geometry.
    reference : dict or None
        ``{"session", "source_frames": [0, n]}`` of a resynthesised session.
    seconds : float
        From the start to the plan.
    """

    plan: Plan
    n: int
    snapshot: dict
    render: RenderParams
    reference: dict | None
    seconds: float


@dataclass(frozen=True)
class _Played:
    """What writing the frames gave.

    Attributes
    ----------
    files : dict of str to Path
        ``manifest`` and (with a preview) ``preview``, in the staging folder.
    motion : (N, 6) float64
        The preview's head motion per output frame: rotation (degrees), translation (mm).
    shown : dict of int to (H, W, 3) uint8
        The rendered frames picked for the contact sheet, by output frame.
    stabilised, has_track : bool
        Whether the frames were played head-stabilised; whether the version has a pose
        track.
    seconds : float
    """

    files: dict
    motion: np.ndarray
    shown: dict
    stabilised: bool
    has_track: bool
    seconds: float


def _target(corpus, phones: PhoneIntervals, out, version: str | None,
            opts: _Options) -> _Target:
    """Check the output folder and pin the version (refusing missing chunks)."""
    from ..corpus.verify import require_intact
    from ..corpus.versions import current_version

    corpus = Path(corpus)
    out = check_out_dir(out, corpus, opts.overwrite)
    started = time.perf_counter()
    version = version or current_version(corpus)  # one version for everything below
    require_intact(corpus, version)  # no black frames from missing chunks
    return _Target(corpus, phones, out, version, started)


def _plan(job: _Target, opts: _Options) -> _Planned:
    """Plan the synthesis (:func:`vss_core.synthesis.planning.plan`) and check the
    resynthesised session."""
    from ..corpus.store import pixel_mm
    from ..corpus.versions import version_attrs
    from ..geometry import field_mm

    p = make_plan(job.corpus, job.phones, opts.method, seed=opts.seed,
                  exclude_sessions=opts.exclude_sessions, version=job.version)
    seconds = time.perf_counter() - job.started
    n = len(p.source)
    snap = version_attrs(job.corpus, job.version)
    render = replace(opts.render, field_mm=field_mm(snap["depth_shape"], pixel_mm(snap)))
    ref_info = None
    if opts.reference is not None:
        rec = {r["name"]: r for r in snap["sessions"]}.get(opts.reference)
        if rec is None:
            raise SynthesisInputError(f"--leave-out {opts.reference!r}: no such session in "
                                      f"{job.corpus} version {job.version}; expected one of "
                                      f"{sorted(r['name'] for r in snap['sessions'])[:10]}")
        ref_info = {"session": opts.reference,
                    "source_frames": [0, min(int(rec["n_frames"]), n)]}
    return _Planned(p, n, snap, render, ref_info, seconds)


def _staging(out: Path, frames: bool) -> Path:
    """A fresh staging folder beside ``out`` (after sweeping killed syntheses' ones)."""
    _sweep(out)
    stage = out.parent / f".{out.name}.partial-{os.getpid()}"
    shutil.rmtree(stage, ignore_errors=True)
    stage.mkdir(parents=True)
    if frames:
        (stage / "frames").mkdir()
    return stage


def _motion(opts: _Options, planned: _Planned, fetch: PlaybackFrames) -> np.ndarray:
    """The preview's head motion ``(N, 6) float64``: rotation (degrees), translation (mm)."""
    n, fps = planned.n, planned.plan.fps
    motion = np.zeros((n, 6))
    if opts.head_pose == "noise":
        motion[:, :3] = head_motion(n, fps, opts.seed, planned.render.head_motion_deg)
    elif opts.head_pose == "captured" and fetch.track is not None:
        motion = captured_motion(fetch.track, planned.snapshot["sessions"], n, fps, opts.seed)
    return motion


def _frames(job: _Target, planned: _Planned, opts: _Options, stage: Path,
            progress: Callable[[Progress], None] | None) -> _Played:
    """Write the manifest, the target's TextGrid, the EXR frames and the preview video
    into ``stage``."""
    t1 = time.perf_counter()
    p, n, render = planned.plan, planned.n, planned.render
    files = {"manifest": write_manifest(p.rows, stage / "manifest.csv")}
    write_textgrid(stage / "target.TextGrid",
                   list(zip(job.phones.start, job.phones.end, job.phones.phone)))
    fetch = PlaybackFrames(job.corpus, job.version, stabilise=opts.stabilise)
    motion = _motion(opts, planned, fetch)
    picks = set(np.linspace(0, n - 1, min(opts.sheet_frames, n)).round().astype(int).tolist())
    shown = {}
    width = len(str(max(n - 1, 0)))
    renderer = FaceRenderer(fetch.depth.shape[1:], fetch.texture.shape[1:3], render) \
        if opts.preview else None
    with ThreadPoolExecutor(2, thread_name_prefix="vss-exr") as pool:
        pending = []

        def exr(path: Path, f: int, d, t):
            d, t = fetch.stabilise(f, d, t)
            return write_frame(path, d, t, compression=opts.exr_compression)

        def again(path: Path, first, first_path: Path):
            first.result()  # submitted earlier: running or done when this starts
            shutil.copyfile(first_path, path)  # a held frame: the same file's bytes

        written = {}  # corpus frame -> (future, path) of its first EXR

        # frames are read (and their surfaces prepared for drawing) ahead, in order,
        # by two threads (PlaybackFrames.stream); the EXR threads stabilise the maps
        # they write, while this one draws (the stabilisation as a rigid map of the
        # mesh: nothing resampled) and ffmpeg encodes
        def frames_out():
            pivot = None  # one rotation centre for the whole clip (from the first frame)
            ahead = fetch.stream(p.source, stabilise=False,
                                 prepare=None if renderer is None else renderer.prepare)
            for k, (d, t, *ready) in enumerate(ahead):
                f = int(p.source[k])
                if opts.frames:
                    path = stage / "frames" / f"{k:0{width}d}.exr"
                    if f in written:
                        pending.append(pool.submit(again, path, *written[f]))
                    else:
                        pending.append(pool.submit(exr, path, f, d, t))
                        written[f] = (pending[-1], path)
                    while len(pending) > 8:
                        pending.pop(0).result()
                if renderer is not None:
                    smap = fetch.surface_map(f)
                    if pivot is None and np.isfinite(d).any():  # first frame with a surface
                        pivot = _stable_depth(float(np.nanmedian(d)), smap)
                    img = renderer.render(d, t, motion[k, :3], pivot_depth_mm=pivot,
                                          translation_mm=motion[k, 3:], surface_map=smap,
                                          prepared=ready[0])
                    if k in picks:
                        shown[k] = img
                    yield img
                if progress is not None:
                    progress(Progress("synthesize", k + 1, n, time.perf_counter() - t1))

        try:
            if renderer is not None:
                files["preview"] = encode_mp4(frames_out(), stage / "preview.mp4", p.fps,
                                              audio=opts.audio, duration=n / p.fps,
                                              size=(render.width, render.height))
            elif opts.frames:  # (neither frames nor preview: no frame is read)
                for _ in frames_out():
                    pass
            for fut in pending:
                fut.result()
        finally:
            if renderer is not None:
                renderer.close()
    return _Played(files, motion, shown, fetch.stabilised, fetch.track is not None,
                   time.perf_counter() - t1)


def _outputs(job: _Target, planned: _Planned, played: _Played, opts: _Options,
             stage: Path) -> dict:
    """Write the contact sheet, ``synthesis.json`` and the audio copy into ``stage``;
    every file written so far by name (``manifest``, ``preview``, ``contact_sheet``,
    ``audio``)."""
    p = planned.plan
    files = dict(played.files)
    if opts.preview and played.shown:
        files["contact_sheet"] = _sheet({k: played.shown[k] for k in sorted(played.shown)},
                                        p.rows, p.fps, stage / "contact_sheet.png")
    motion, head_pose = played.motion, opts.head_pose
    info = {"corpus": str(job.corpus.resolve()), "version": job.version,
            "method": opts.method, "seed": opts.seed, "target": job.phones.source,
            "audio": str(opts.audio) if opts.audio else None,
            "n_frames": planned.n, "fps": p.fps, "units": [int(u) for u in p.path],
            "joins": int(sum(r["jump"] for r in p.rows)),
            "substitutions": [list(s) for s in p.substitutions],
            "frames_hold": "head-stabilised" if played.stabilised else "as captured",
            "head_motion_kind": head_pose if head_pose != "captured" or played.has_track
            else "none",
            "head_motion": [[float(v) for v in r[:3]] for r in motion],
            "head_translation_mm": [[float(v) for v in r[3:]] for r in motion],
            "exr_compression": opts.exr_compression if opts.frames else None,
            "render": planned.render.to_dict(),
            "seconds": {"plan": planned.seconds, "frames": played.seconds},
            "target_info": opts.target_info}
    if planned.reference is not None:
        info["reference"] = planned.reference
    (stage / "synthesis.json").write_text(json.dumps(info, indent=1))
    if opts.audio:  # the viewer plays it from here, wherever the input lives
        files["audio"] = Path(shutil.copyfile(opts.audio, stage / "audio.wav"))
    return files
