"""Audio files: reading WAV of any common rate and channel count, resampling, checks.

:func:`read_audio` reads a WAV file (RIFF/RIFX/RF64; 8-bit unsigned, 16/24/32-bit
integer or 32/64-bit float samples; any sample rate and channel count) into mono
float samples; any other format is refused naming what it looks like and what is
accepted.  :func:`resample` converts rates with a polyphase filter (that of :func:`scipy.signal.resample_poly`)
(the aligner works at 16 kHz); :func:`check_speech` refuses silent and clipped audio
before it reaches an aligner or recogniser.  Files are never modified: a synthesis
keeps (and muxes) the original audio.
"""

from __future__ import annotations

import math
import struct
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import AudioError

__all__ = ["Audio", "ACCEPTED", "read_audio", "resample", "to_pcm16", "check_speech",
           "write_wav"]

ACCEPTED = ("WAV files (RIFF, RIFX or RF64) with 8-bit unsigned, 16/24/32-bit integer or "
            "32/64-bit float samples, at any sample rate and channel count")
_SILENT_PEAK = 10 ** (-50 / 20)   # loudest sample under -50 dBFS: nothing to hear
_CLIP_LEVEL = 0.999               # of full scale
_CLIP_FRACTION = 0.002            # more than 0.2 % of samples at full scale: clipped
_MAGIC = ((b"ID3", "an MP3"), (b"\xff\xfb", "an MP3"), (b"\xff\xf3", "an MP3"),
          (b"\xff\xf2", "an MP3"), (b"fLaC", "a FLAC"), (b"OggS", "an Ogg"),
          (b"FORM", "an AIFF"), (b".snd", "an AU"), (b"\x1aE\xdf\xa3", "a WebM/Matroska"))


@dataclass(frozen=True)
class Audio:
    """Audio read from a file, mixed down to one channel.

    Attributes
    ----------
    samples : (n,) float32
        Mono samples, full scale = 1.0 (the mean of the file's channels).
    rate : int
        Sample rate of the file, Hz.
    channels : int
        Channels of the file.
    path : str
    clipped_fraction : float
        Fraction of samples of any channel at full scale.
    """

    samples: np.ndarray
    rate: int
    channels: int
    path: str
    clipped_fraction: float = 0.0

    @property
    def duration(self) -> float:
        """Seconds."""
        return len(self.samples) / self.rate if self.rate else 0.0

    def info(self) -> dict:
        """JSON-serialisable summary: path, rate, channels, samples, duration."""
        return {"path": self.path, "rate": self.rate, "channels": self.channels,
                "samples": len(self.samples), "duration": self.duration}


def _what_is(head: bytes) -> str | None:
    for magic, name in _MAGIC:
        if head.startswith(magic):
            return name
    if head[4:8] == b"ftyp":
        return "an MP4/M4A"
    return None


def _read_plain_pcm(path: Path) -> tuple[int, np.ndarray] | None:
    """``(rate, (n, channels) samples)`` of a plain little-endian PCM WAV of 8-, 16- or
    32-bit samples, read by the standard library (scipy.io costs a third of a second to
    import); None for any other WAV, or one whose data is short of its header's count
    (scipy.io reads those, and names what is wrong)."""
    import wave

    try:
        with wave.open(str(path), "rb") as w:
            ch, width, rate, n = (w.getnchannels(), w.getsampwidth(), w.getframerate(),
                                  w.getnframes())
            raw = w.readframes(n)
    except (wave.Error, EOFError, OSError, struct.error):
        return None
    if ch < 1 or width not in (1, 2, 4) or len(raw) != n * ch * width:
        return None
    dtype = {1: np.uint8, 2: np.dtype("<i2"), 4: np.dtype("<i4")}[width]
    return int(rate), np.frombuffer(raw, dtype).reshape(-1, ch)


def read_audio(path) -> Audio:
    """Read a WAV file as mono float samples.

    Parameters
    ----------
    path : path-like

    Returns
    -------
    Audio

    Raises
    ------
    AudioError
        Missing file, another format (named, with the formats accepted), an unreadable
        or empty WAV file.
    """
    path = Path(path)
    if not path.is_file():
        raise AudioError(f"{path}: audio file not found; expected {ACCEPTED}")
    with open(path, "rb") as fh:
        head = fh.read(12)
    if head[:4] in (b"RIFF", b"RIFX", b"RF64") and head[8:12] != b"WAVE":
        raise AudioError(f"{path}: not a readable PCM WAV file (a RIFF file without a WAVE "
                         f"header, or truncated: {len(head)} header bytes); expected {ACCEPTED}")
    if head[:4] not in (b"RIFF", b"RIFX", b"RF64"):
        kind = _what_is(head)
        found = f"is {kind} file" if kind else "is not a WAV file"
        raise AudioError(f"{path}: {found}; vss reads {ACCEPTED} (convert it first, e.g. "
                         f"'ffmpeg -i {path.name} out.wav')")
    plain = _read_plain_pcm(path)
    if plain is not None:
        rate, data = plain
    else:
        from scipy.io import wavfile

        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", wavfile.WavFileWarning)
                rate, data = wavfile.read(str(path))
        except (ValueError, EOFError, OSError, struct.error) as err:
            raise AudioError(f"{path}: not a readable PCM WAV file ({err}); expected "
                             f"{ACCEPTED}") from None
    if data.ndim == 1:
        data = data[:, None]
    if rate <= 0 or data.shape[0] == 0:
        raise AudioError(f"{path}: WAV file holds no samples (rate {rate} Hz, "
                         f"{data.shape[0]} samples); expected audio")
    if data.dtype == np.uint8:
        x = (data.astype(np.float32) - 128.0) / 128.0
    elif data.dtype.kind == "i":
        x = data.astype(np.float32) / float(2 ** (8 * data.dtype.itemsize - 1))
    elif data.dtype.kind == "f":
        x = data.astype(np.float32)
    else:
        raise AudioError(f"{path}: WAV samples of type {data.dtype} are not supported; "
                         f"expected {ACCEPTED}")
    if not np.isfinite(x).all():
        raise AudioError(f"{path}: WAV file holds non-finite float samples; expected "
                         "finite samples")
    clipped = float(np.mean(np.abs(x) >= _CLIP_LEVEL))
    return Audio(samples=np.ascontiguousarray(x.mean(axis=1), dtype=np.float32),
                 rate=int(rate), channels=int(x.shape[1]), path=str(path),
                 clipped_fraction=clipped)


_LONG_S = 20.0  # seconds of audio above which scipy.signal is worth importing


def _lowpass(numtaps: int, cutoff: float) -> np.ndarray:
    """Kaiser-windowed (beta 5) sinc low-pass of unit DC gain; ``cutoff`` relative to
    Nyquist (the design of :func:`scipy.signal.firwin` with ``window=("kaiser", 5.0)``)."""
    m = np.arange(numtaps) - 0.5 * (numtaps - 1)
    h = cutoff * np.sinc(cutoff * m) * np.kaiser(numtaps, 5.0)
    return h / h.sum()


def resample(samples: np.ndarray, rate: int, to: int) -> np.ndarray:
    """Resample by a rational factor ``up / down`` with a polyphase FIR.

    The filter and the alignment are those of :func:`scipy.signal.resample_poly`
    (Kaiser beta 5, ``10 * max(up, down)`` taps each side, zero-phase), computed here
    with numpy so that synthesis from text does not pay for importing
    ``scipy.signal`` (about a second of a cold start); audio longer than 20 s goes
    through ``resample_poly`` itself (the same result within float rounding).

    Parameters
    ----------
    samples : (n,) float
    rate, to : int
        From and to, Hz.

    Returns
    -------
    (ceil(n * to / rate),) float32
    """
    x = np.asarray(samples, dtype=np.float64)
    if rate == to:
        return x.astype(np.float32)
    g = math.gcd(int(rate), int(to))
    up, down = int(to) // g, int(rate) // g
    if len(x) > _LONG_S * rate:  # minutes of audio: scipy's compiled filter pays its import
        from scipy.signal import resample_poly

        return resample_poly(x, up, down).astype(np.float32)
    half = 10 * max(up, down)
    taps = -(-(2 * half + 1) // up)  # filter taps under one output sample
    h = np.zeros(taps * up)
    h[:2 * half + 1] = _lowpass(2 * half + 1, 1.0 / max(up, down)) * up
    phases = h.reshape(taps, up).T[:, ::-1]  # (up, taps): phase p, newest input last
    n_out = -(-len(x) * up // down)
    # output n sits at filter index n * down + half of x[0]: input m0 = that // up is
    # under tap (that % up); pad so every window of `taps` inputs ending at m0 exists
    xp = np.concatenate([np.zeros(taps - 1), x, np.zeros(taps)])
    windows = np.lib.stride_tricks.sliding_window_view(xp, taps)  # windows[m] ends at x[m]
    out = np.empty(n_out)
    step = 1 << 14
    for lo in range(0, n_out, step):  # blocks of outputs: bounded memory
        t = np.arange(lo, min(lo + step, n_out)) * down + half
        m0 = np.minimum(t // up, len(x) + taps - 1)
        out[lo:lo + len(t)] = np.einsum("nj,nj->n", windows[m0], phases[t % up])
    return out.astype(np.float32)


def to_pcm16(samples: np.ndarray) -> np.ndarray:
    """Float samples (full scale 1.0) as int16, rounded and saturated.

    Returns
    -------
    (n,) int16
    """
    return np.clip(np.round(np.asarray(samples, dtype=np.float64) * 32768.0),
                   -32768, 32767).astype(np.int16)


def check_speech(audio: Audio) -> None:
    """Refuse audio an aligner or recogniser cannot use: silent or clipped.

    Raises
    ------
    AudioError
        Naming the file and the level found.
    """
    peak = float(np.max(np.abs(audio.samples))) if len(audio.samples) else 0.0
    if peak < _SILENT_PEAK:
        level = f"{20 * math.log10(peak):.1f} dBFS" if peak > 0 else "digital silence"
        raise AudioError(f"{audio.path}: the audio is silent (loudest sample {level}); "
                         "expected speech louder than -50 dBFS")
    if audio.clipped_fraction > _CLIP_FRACTION:
        raise AudioError(
            f"{audio.path}: the audio is clipped ({100 * audio.clipped_fraction:.1f} % of "
            f"samples at full scale, more than {100 * _CLIP_FRACTION:.1f} %); record it "
            "again at a lower level")


def write_wav(path, samples: np.ndarray, rate: int) -> Path:
    """Write mono 16-bit PCM WAV.

    Parameters
    ----------
    path : path-like
    samples : (n,) int16, or float (full scale 1.0)
    rate : int

    Returns
    -------
    Path
    """
    import wave

    x = np.atleast_1d(np.asarray(samples))
    if x.ndim != 1:
        raise ValueError(f"write_wav {path}: samples have shape {x.shape}; expected (n,) mono")
    if x.dtype != np.int16:
        x = to_pcm16(x)
    with wave.open(str(path), "wb") as w:
        w.setnchannels(1)
        w.setsampwidth(2)
        w.setframerate(int(rate))
        w.writeframes(np.ascontiguousarray(x, dtype="<i2").tobytes())
    return Path(path)
