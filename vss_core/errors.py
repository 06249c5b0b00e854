"""The one exception hierarchy of vss.

Every error raised on purpose by :mod:`vss_core` derives from :class:`VSSError` and
from the builtin it most resembles, so callers may catch either.  Messages name the
file, the value that was found and what was expected.
"""

from __future__ import annotations

__all__ = [
    "AlignmentError",
    "AudioError",
    "ClusterError",
    "PronunciationError",
    "SpeechInputError",
    "TTSError",
    "VideoInputError",
    "VideoError",
    "RenderInputError",
    "RenderError",
    "SynthesisInputError",
    "SynthesisBusyError",
    "VSSError",
    "CaptureFormatError",
    "LabelError",
    "MeshFormatError",
    "PhoneSymbolError",
    "CorpusError",
    "CorpusMismatchError",
    "CorpusLockedError",
    "CorpusVersionError",
    "CorpusIntegrityError",
    "StorageError",
    "storage_error",
    "IngestError",
    "MedianInputError",
    "ViewerInputError",
    "ViewerServerError",
]


class VSSError(Exception):
    """Base class of every error vss raises on purpose."""


class CaptureFormatError(VSSError, ValueError):
    """A capture session on disk does not follow the session format.

    Parameters
    ----------
    message : str
        What is wrong, naming the file and the value found.
    session : str, optional
        The session folder's name, when known.
    path : str, optional
        The offending file, when there is one.
    """

    def __init__(self, message: str, *, session: str | None = None, path: str | None = None):
        prefix = f"session {session!r}: " if session and f"{session!r}" not in message else ""
        super().__init__(prefix + message)
        self.session = session
        self.path = path


class LabelError(CaptureFormatError):
    """Phone labels that cannot be read or that contradict the frames."""


class MeshFormatError(CaptureFormatError):
    """A mesh sequence that cannot be imported as a capture session (``vss
    import-meshes``): a missing or unreadable mesh, texture image or vertex array,
    non-finite vertices, a registered sequence whose vertex count changes, no faces, no
    frame rate.  The message names the file and the value found."""


class PhoneSymbolError(LabelError):
    """A phone symbol that maps onto nothing in the inventory."""


class CorpusError(VSSError, ValueError):
    """A corpus store that is missing, not a corpus, or inconsistent."""


class CorpusMismatchError(CorpusError):
    """A session that cannot join a corpus (other fps or frame size)."""


class CorpusVersionError(CorpusError):
    """A corpus version that does not exist (the message lists the available ones)."""


class CorpusIntegrityError(CorpusError):
    """A committed chunk file of a corpus that is missing or damaged (the message names
    the file, the array, the chunk and the frames it holds)."""


class StorageError(VSSError, OSError):
    """The file system refused a write or a read (no space left, read-only, permission,
    I/O error); the message names the file, what happened and what to do."""

    def __str__(self) -> str:
        return str(self.args[0]) if self.args else ""


class CorpusLockedError(VSSError, RuntimeError):
    """Another process holds the corpus write lock."""


class IngestError(VSSError, RuntimeError):
    """Ingest finished, but some sessions were rejected.

    Parameters
    ----------
    failures : dict of str to Exception
        Session name to the error that rejected it.
    """

    def __init__(self, failures: dict[str, Exception]):
        lines = [f"{len(failures)} session(s) rejected:"]
        lines += [f"  {err}" if f"{name!r}" in str(err) else f"  {name}: {err}"
                  for name, err in failures.items()]
        super().__init__("\n".join(lines))
        self.failures = failures


class MedianInputError(VSSError, ValueError):
    """An array handed to the median filter has the wrong shape, dtype or values."""


class SynthesisInputError(VSSError, ValueError):
    """A synthesis request that cannot be served as given: a target, audio or output
    folder that is unreadable, inconsistent or in the way."""


class SynthesisBusyError(VSSError, RuntimeError):
    """A long-lived synthesizer is making another utterance (one at a time): send the
    request again when that one is done."""


class RenderError(VSSError, RuntimeError):
    """The OpenGL context or its resources could not be created or used."""


class RenderInputError(VSSError, ValueError):
    """A depth map, texture or angle handed to the renderer has the wrong shape or type."""


class VideoError(VSSError, RuntimeError):
    """ffmpeg failed to write or read a video file."""


class VideoInputError(VSSError, ValueError):
    """Frames, frame size, frame rate or audio file unfit for encoding."""


class ClusterError(VSSError, ConnectionError):
    """A dask scheduler that cannot be reached or has no workers."""


class SpeechInputError(VSSError, ValueError):
    """Speech input (audio, transcript or text) that cannot be turned into phones."""


class AudioError(SpeechInputError):
    """An audio file that is missing, not a WAV file, silent, clipped or too short."""


class PronunciationError(SpeechInputError):
    """Words no pronunciation dictionary knows, a token that cannot be spoken, or a bad
    user pronunciation dictionary file."""


class AlignmentError(SpeechInputError):
    """A transcript that could not be aligned to its audio (they do not match)."""


class TTSError(VSSError, RuntimeError):
    """The text-to-speech engine (eSpeak NG) is missing or failed."""


class ViewerInputError(VSSError, ValueError):
    """A synthesis folder or corpus the viewer cannot show: missing, or a file that does
    not follow the synthesis output format, or a frame, clip or session out of range."""


class ViewerServerError(VSSError, OSError):
    """The viewer cannot serve: its port is taken or not allowed, or its browser-side
    files (three.js from ``npm ci``) are missing."""


_ADVICE = {
    "ENOSPC": "free space on that file system and run the command again",
    "EDQUOT": "free space within your disk quota and run the command again",
    "EROFS": "the file system is mounted read-only: remount it writable or work on a "
             "writable copy",
    "EACCES": "check the permissions of that file and its folder",
    "EPERM": "check the permissions of that file and its folder",
    "EIO": "the device reported an I/O error: check the disk (dmesg) and run 'vss verify'",
}


def storage_error(err: OSError, doing: str = "", path=None) -> StorageError:
    """A :class:`StorageError` for an ``OSError`` met while ``doing`` something: the
    file, what happened and what to do.  Whatever vss had committed is unchanged (an
    interrupted ingest is rolled back, an interrupted build resumed, by the next run)."""
    import errno as _errno

    name = _errno.errorcode.get(err.errno or 0, "")
    where = err.filename or (f"{path} (a file below it)" if path else "(file not reported)")
    what = err.strerror or str(err)
    advice = _ADVICE.get(name, "fix the cause and run the command again")
    out = StorageError(f"{where}: {what}{f' while {doing}' if doing else ''} ({name or 'I/O'}); "
                       f"{advice}.  Nothing committed was changed.")
    out.errno, out.filename, out.strerror = err.errno, err.filename, err.strerror
    return out
