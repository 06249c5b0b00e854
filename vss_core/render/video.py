"""MP4 files from rendered frames: H.264 (yuv420p) video with optional AAC audio.

Uses the ffmpeg binary that ships with :mod:`imageio_ffmpeg`.  Frames are streamed to
ffmpeg's stdin one at a time, so a clip never has to fit in memory.  The file appears
atomically: ffmpeg writes a hidden temporary file next to ``path`` that replaces
``path`` only once ffmpeg has exited successfully.

The video stream has exactly the frames given (no ``-shortest``: a shorter audio track
simply ends early).  With ``duration`` (the frames' ``n_frames / fps``) a longer audio
track is cut there; without it the audio is muxed whole and the file may outlast its
video.
"""

from __future__ import annotations

import itertools
import math
import os
import re
import subprocess
import tempfile
import uuid
from collections.abc import Iterable
from fractions import Fraction
from numbers import Real
from pathlib import Path

import numpy as np

from ..errors import VideoError, VideoInputError

__all__ = ["encode_mp4", "probe_mp4", "VideoError", "VideoInputError"]

_STDERR_TAIL = 2000


def _ffmpeg() -> str:
    try:
        import imageio_ffmpeg
    except ImportError as err:  # pragma: no cover - a declared dependency
        raise VideoError(f"imageio-ffmpeg is not installed ({err})") from err
    try:
        return imageio_ffmpeg.get_ffmpeg_exe()
    except RuntimeError as err:
        raise VideoError(f"no ffmpeg binary found ({err})") from err


def _tail(text: str) -> str:
    text = text.strip()
    return text if len(text) <= _STDERR_TAIL else "..." + text[-_STDERR_TAIL:]


def _check_frame(frame, size, k: int, path: Path) -> np.ndarray:
    a = np.asarray(frame)
    w, h = size
    if a.dtype != np.uint8 or a.shape != (h, w, 3):
        raise VideoInputError(f"{path}: frame {k} is {a.shape} {a.dtype}; expected "
                              f"({h}, {w}, 3) uint8")
    return np.ascontiguousarray(a)


def encode_mp4(frames: Iterable[np.ndarray], path, fps: float, *, audio=None, size=None,
               duration: float | None = None,
               crf: int = 18, preset: str = "veryfast") -> Path:
    """Encode frames (and an audio file) into an MP4.

    Parameters
    ----------
    frames : iterable of (h, w, 3) uint8
        sRGB frames, row 0 at the top; consumed once, one at a time.
    path : path-like
        The MP4 file to write (replaced if it exists; its folder must exist).
    fps : float
        Frame rate (> 0), stored as the nearest small fraction.
    audio : path-like, optional
        An audio file ffmpeg can read (e.g. WAV), encoded as AAC.
    duration : float, optional
        Seconds of output (the frames' duration): longer audio is cut there.
    size : (int, int), optional
        ``(width, height)``, even numbers; by default that of the first frame.  Every
        frame must have it.
    crf : int
        x264 constant rate factor, 0 (lossless) .. 51 (worst).
    preset : str
        x264 speed/size preset (``"ultrafast"`` .. ``"veryslow"``).

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    VideoInputError
        For no frames, a frame of another shape or dtype, an odd or non-positive size,
        a bad ``fps``/``crf``, or a missing audio file.
    VideoError
        When ffmpeg fails (the message names the file and quotes ffmpeg's error);
        ``path`` is then left as it was.
    """
    path = Path(path)
    if isinstance(fps, bool) or not isinstance(fps, Real) or not (
            math.isfinite(fps) and fps > 0):
        raise VideoInputError(f"{path}: fps is {fps!r}; expected a finite number > 0")
    if isinstance(crf, bool) or not isinstance(crf, int) or not 0 <= crf <= 51:
        raise VideoInputError(f"{path}: crf is {crf!r}; expected an integer 0..51")
    if audio is not None:
        audio = Path(audio)
        if not audio.is_file():
            raise VideoInputError(f"{path}: audio file {audio} does not exist")
    if not path.parent.is_dir():
        raise VideoInputError(f"{path}: folder {path.parent} does not exist")
    it = iter(frames)
    try:
        first = next(it)
    except StopIteration:
        raise VideoInputError(f"{path}: no frames to encode") from None
    if size is None:
        a = np.asarray(first)
        size = (a.shape[1], a.shape[0]) if a.ndim == 3 else (0, 0)
    try:
        w, h = (int(v) for v in size)
    except (TypeError, ValueError):
        raise VideoInputError(f"{path}: size is {size!r}; expected (width, height)") from None
    if w <= 0 or h <= 0 or w % 2 or h % 2:
        raise VideoInputError(f"{path}: frame size is {w}x{h}; yuv420p needs even, positive "
                              "width and height")
    size = (w, h)
    first = _check_frame(first, size, 0, path)

    rate = Fraction(fps).limit_denominator(1001)
    tmp = path.with_name(f".{path.name}.{os.getpid()}-{uuid.uuid4().hex[:8]}.tmp.mp4")
    cmd = [_ffmpeg(), "-y", "-hide_banner", "-nostdin", "-loglevel", "error",
           "-f", "rawvideo", "-pix_fmt", "rgb24", "-s", f"{w}x{h}", "-r", str(rate),
           "-i", "pipe:0"]
    if audio is not None:
        cmd += ["-i", str(audio)]
    cmd += ["-map", "0:v:0"]
    if audio is not None:
        cmd += ["-map", "1:a:0", "-c:a", "aac", "-b:a", "128k"]
        if duration is not None:  # the audio stops with the frames
            cmd += ["-t", f"{float(duration):.6f}"]
    cmd += ["-c:v", "libx264", "-preset", str(preset), "-crf", str(crf),
            "-pix_fmt", "yuv420p", "-movflags", "+faststart", "-f", "mp4", str(tmp)]
    with tempfile.TemporaryFile(mode="w+b") as err_file:
        proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.DEVNULL,
                                stderr=err_file)
        ok = False
        written, broken = 0, False
        try:
            for k, frame in enumerate(itertools.chain([first], it)):
                if k:
                    frame = _check_frame(frame, size, k, path)
                try:
                    proc.stdin.write(memoryview(frame).cast("B"))
                except OSError:  # ffmpeg died: its exit status and message follow
                    broken = True
                    break
                written += 1
            try:
                proc.stdin.close()
            except OSError:
                broken = True
            rc = proc.wait()
            if rc != 0 or broken:
                err_file.seek(0)
                msg = _tail(err_file.read().decode("utf-8", "replace"))
                raise VideoError(f"{path}: ffmpeg failed with exit status {rc} after {written} "
                                 f"frame(s): {msg or '(no message)'}")
            os.replace(tmp, path)
            ok = True
        finally:
            if proc.poll() is None:  # an exception while streaming: stop ffmpeg
                proc.kill()
                proc.wait()
            if not ok:
                tmp.unlink(missing_ok=True)
    return path


_DURATION = re.compile(r"Duration:\s*(\d+):(\d+):(\d+(?:\.\d+)?)")
_VIDEO = re.compile(r"Stream #\d+:\d+[^:]*: Video: (\w+).*?\b(\d{1,5})x(\d{1,5})\b")
_FPS = re.compile(r"Stream #\d+:\d+[^:]*: Video: .*?([\d.]+(?:k)?) fps")
_AUDIO = re.compile(r"Stream #\d+:\d+[^:]*: Audio: (\w+)")


def probe_mp4(path) -> dict:
    """Frame count, frame rate, size, duration and audio of a video file.

    Parameters
    ----------
    path : path-like

    Returns
    -------
    dict
        ``n_frames`` (int, counted by decoding), ``fps`` (float, the stream's rate),
        ``width``, ``height`` (int), ``duration`` (float seconds, of the container),
        ``video_codec`` (str), ``has_audio`` (bool), ``audio_codec`` (str or None).

    Raises
    ------
    VideoInputError
        When the file does not exist.
    VideoError
        When ffmpeg cannot read it as a video.
    """
    path = Path(path)
    if not path.is_file():
        raise VideoInputError(f"{path}: no such video file")
    import imageio_ffmpeg

    res = subprocess.run([_ffmpeg(), "-hide_banner", "-nostdin", "-i", str(path)],
                         stdin=subprocess.DEVNULL, capture_output=True)
    info = res.stderr.decode("utf-8", "replace")
    video = _VIDEO.search(info)
    if video is None:
        raise VideoError(f"{path}: ffmpeg finds no video stream: {_tail(info)}")
    try:
        n_frames, _ = imageio_ffmpeg.count_frames_and_secs(str(path))
    except (RuntimeError, OSError) as err:
        raise VideoError(f"{path}: ffmpeg cannot decode the video ({err})") from err
    fps_m = _FPS.search(info)
    fps = float("nan")
    if fps_m:
        txt = fps_m.group(1)
        fps = float(txt[:-1]) * 1000 if txt.endswith("k") else float(txt)
    dur_m = _DURATION.search(info)
    duration = (int(dur_m.group(1)) * 3600 + int(dur_m.group(2)) * 60
                + float(dur_m.group(3))) if dur_m else float("nan")
    audio = _AUDIO.search(info)
    return {
        "n_frames": int(n_frames),
        "fps": fps,
        "width": int(video.group(2)),
        "height": int(video.group(3)),
        "duration": duration,
        "video_codec": video.group(1),
        "has_audio": audio is not None,
        "audio_codec": audio.group(1) if audio else None,
    }
