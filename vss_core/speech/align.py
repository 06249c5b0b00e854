"""Forced alignment of a transcript to its audio with pocketsphinx (>= 5).

:func:`align` finds where each word and phone of a transcript is in a recording:
the transcript is normalised (:func:`vss_core.speech.text.normalise`), every word's
pronunciations come from the :class:`~vss_core.speech.text.Lexicon` (CMUdict plus
the user's dictionary), and pocketsphinx's English acoustic model (in its wheel)
aligns them in two passes: a finite-state grammar of the words in order, each
pronunciation an alternative and an optional silence at every word boundary, then
phone- and state-level Viterbi alignment of the result (``set_alignment``).  Audio of
any rate and channel count is resampled to the model's 16 kHz here; the file itself is
never touched.

A transcript that does not match the audio is refused rather than forced: the grammar
must reach its end, and no more than 40 % of the audio's loud frames may be left to
silence, nor more than half the phones squeezed to their 30 ms minimum.

:func:`label_capture` is the labeller that ingest uses for a capture session with
``audio.wav`` and ``transcript.txt`` but no label file.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from ..capture.labels import PhoneIntervals
from ..capture.phones import SILENCE, inventory
from ..errors import AlignmentError, AudioError
from .audio import Audio, check_speech, read_audio, resample, to_pcm16
from .intervals import cover
from .text import Lexicon, normalise, words_of

__all__ = ["Alignment", "align", "aligner_name", "label_capture", "decoder_pcm",
           "loud_frames", "frame_time", "MODEL_RATE", "FRAME_S", "WINDOW_OFFSET_S"]

MODEL_RATE = 16_000        # the en-us acoustic model's sample rate
FRAME_S = 0.01             # pocketsphinx frames: 100 per second
_MIN_PHONE_FRAMES = 3      # three emitting states, no skips
_PAD_S = 0.3               # silence added around the audio (speech may start at 0)
_MAX_SPEECH_AS_SILENCE = 0.4
_MAX_SQUEEZED = 0.5
# Beams tried in turn: the narrowest that lets the words reach the end of the audio
_BEAMS = ({"beam": 1e-80, "wbeam": 1e-60, "pbeam": 1e-80},
          {"beam": 1e-120, "wbeam": 1e-100, "pbeam": 1e-120},
          {"beam": 1e-160, "wbeam": 1e-140, "pbeam": 1e-160})
# Frame k is the analysis window starting at k * 10 ms (25.625 ms long): the change
# between frames k-1 and k lies between their window centres, (window - hop) / 2 =
# 7.8 ms after k * 10 ms.
WINDOW_OFFSET_S = (0.025625 - FRAME_S) / 2


@dataclass(frozen=True)
class Alignment:
    """A transcript aligned to audio.

    Attributes
    ----------
    phones : PhoneIntervals
        Internal symbols, seconds from the start of the audio; covers the audio.
    words : tuple of (float, float, str)
        Start, end and word, in transcript order.
    aligner : str
        :func:`aligner_name`.
    seconds : float
        Wall time of the two decoding passes (decoder set-up excluded).
    """

    phones: PhoneIntervals
    words: tuple
    aligner: str
    seconds: float


@lru_cache(maxsize=1)
def aligner_name() -> str:
    """``"pocketsphinx 5.1.1 (en-us)"``: the aligner and its acoustic model."""
    from importlib.metadata import version

    return f"pocketsphinx {version('pocketsphinx')} (en-us)"


def decoder_pcm(audio: Audio) -> tuple[bytes, int]:
    """The audio as the decoder takes it: 16 kHz int16 bytes with silence around.

    Returns
    -------
    pcm : bytes
    pad_frames : int
        Decoder frames of silence added before the audio.
    """
    x = resample(audio.samples, audio.rate, MODEL_RATE)
    pad = np.zeros(int(_PAD_S * MODEL_RATE), dtype=np.float32)
    return to_pcm16(np.concatenate([pad, x, pad])).tobytes(), int(round(_PAD_S / FRAME_S))


def loud_frames(audio: Audio) -> np.ndarray:
    """Which 10 ms frames of the audio are loud (within 35 dB of its loudest frame).

    Returns
    -------
    (n_frames,) bool
    """
    hop = max(1, int(round(audio.rate * FRAME_S)))
    n = len(audio.samples) // hop
    if n == 0:
        return np.zeros(0, bool)
    fr = audio.samples[:n * hop].astype(np.float64).reshape(n, hop)
    energy = 10 * np.log10((fr ** 2).mean(axis=1) + 1e-12)
    return energy > energy.max() - 35.0


def _grammar_decoder(names: dict, n_words: int, beams: dict):
    """A decoder whose search is the transcript's grammar (words in order, each of its
    pronunciations an alternative, optional silence at every word boundary)."""
    from pocketsphinx import Decoder

    dec = Decoder(loglevel="FATAL", lm=None, fsgusefiller=False, bestpath=False, **beams)
    for n, (name, (_, pron)) in enumerate(names.items()):
        dec.add_word(name, " ".join(pron), n == len(names) - 1)  # the last one updates
    transitions = [(i, i + 1, 1.0, name) for name, (i, _) in names.items()]
    transitions += [(i, i, 0.5, "<sil>") for i in range(n_words + 1)]
    dec.add_fsg("vss_align", dec.create_fsg("vss_align", 0, n_words, transitions))
    dec.activate_search("vss_align")
    return dec


def _decode(dec, pcm: bytes) -> None:
    dec.start_utt()
    dec.process_raw(pcm, no_search=False, full_utt=True)
    dec.end_utt()


def align(audio, transcript: str, *, lexicon: Lexicon | None = None,
          source: str | None = None) -> Alignment:
    """Align a transcript to audio.

    Parameters
    ----------
    audio : Audio or path-like
        A WAV file (any rate, any channels) or what :func:`~vss_core.speech.audio.read_audio`
        read from one.
    transcript : str
        What is said, as written (normalised here).
    lexicon : Lexicon, optional
        Pronunciations (default: CMUdict alone).
    source : str, optional
        Where the transcript came from, for messages (default ``--transcript``).

    Returns
    -------
    Alignment

    Raises
    ------
    AudioError
        Not a WAV file, silent, clipped, or shorter than the transcript can be spoken in.
    PronunciationError
        A token that cannot be spoken, only punctuation, or words no dictionary has.
    AlignmentError
        The transcript does not match the audio (names the file; suggests recognition).
    """
    audio = audio if isinstance(audio, Audio) else read_audio(audio)
    source = source or "--transcript"
    lexicon = lexicon or Lexicon()
    check_speech(audio)
    words = words_of(normalise(transcript, source=source))
    lexicon.require(words, source)
    prons = [[[p.rstrip("012") for p in pron] for pron in lexicon.pronunciations(w)]
             for w in words]
    least = sum(min(len(p) for p in alts) for alts in prons) * _MIN_PHONE_FRAMES * FRAME_S
    if audio.duration < least:
        raise AudioError(
            f"{audio.path}: the audio lasts {audio.duration:.2f} s, shorter than the "
            f"transcript ({len(words)} words) could be spoken in (at least {least:.2f} s); "
            "expected the recording of that transcript")

    names = {f"w{i}_{k}": (i, pron) for i, alts in enumerate(prons)
             for k, pron in enumerate(alts)}
    pcm, pad = decoder_pcm(audio)
    mismatch = (f"{source}: the transcript does not match the audio {audio.path}: it could "
                "not be aligned ({why}); check the transcript, or give --audio alone (no "
                "transcript) to recognise the phones instead")
    t0 = time.perf_counter()
    why = ""
    for beams in _BEAMS:
        dec = _grammar_decoder(names, len(words), beams)
        try:
            _decode(dec, pcm)
            if dec.seg() is None or dec.hyp() is None:
                why = "the words never reach the end of the audio"
                continue
            dec.set_alignment()
            _decode(dec, pcm)
            break
        except RuntimeError as err:
            why = f"pocketsphinx: {err}"
    else:
        raise AlignmentError(mismatch.format(why=why))
    seconds = time.perf_counter() - t0
    al = dec.get_alignment()
    phones = [(p.name, p.start - pad, p.duration) for p in al.phones()]
    word_rows = [(w.start - pad, w.duration, names[w.name][0]) for w in al.words()
                 if w.name in names]
    if [i for _, _, i in word_rows] != list(range(len(words))):
        raise AlignmentError(mismatch.format(why="words are missing from the alignment"))

    loud = loud_frames(audio)
    silent = np.zeros(len(loud), bool)
    for name, start, dur in phones:
        if name == "SIL":
            silent[max(start, 0):max(start + dur, 0)] = True
    left = float(silent[loud].mean()) if loud.any() else 0.0
    speech = [d for n, _, d in phones if n != "SIL"]
    squeezed = float(np.mean(np.array(speech) <= _MIN_PHONE_FRAMES)) if speech else 1.0
    if left > _MAX_SPEECH_AS_SILENCE:
        raise AlignmentError(mismatch.format(
            why=f"{100 * left:.0f} % of the speech is left unexplained"))
    if squeezed > _MAX_SQUEEZED:
        raise AlignmentError(mismatch.format(
            why=f"{100 * squeezed:.0f} % of the phones are squeezed to their shortest"))

    target = _intervals(phones, audio.duration, f"{audio.path} aligned to {source}")
    word_tuples = tuple((max(frame_time(s), 0.0), min(frame_time(s + d), audio.duration), words[i])
                        for s, d, i in word_rows)
    return Alignment(phones=target, words=word_tuples, aligner=aligner_name(), seconds=seconds)


def frame_time(frame) -> float:
    """Seconds of a boundary before decoder frame ``frame`` (padding removed first)."""
    return frame * FRAME_S + WINDOW_OFFSET_S


def _intervals(phones, duration: float, source: str) -> PhoneIntervals:
    """Decoder phones (name, start frame, frames) -> PhoneIntervals covering the audio."""
    inv = inventory()
    rows = [(frame_time(start), frame_time(start + dur),
             inv.to_internal(name, "arpabet", where=f"pocketsphinx phone {name!r}"), name)
            for name, start, dur in phones]
    return cover(rows, duration, source)


def label_capture(audio_path, transcript_path, *, duration: float,
                  session: str = "") -> tuple[PhoneIntervals, dict]:
    """Label a capture session by aligning its ``transcript.txt`` to its ``audio.wav``.

    Trailing silence past the session's frames (``duration``) is cut; speech past
    them is an error (the audio does not belong to these frames).

    Parameters
    ----------
    audio_path, transcript_path : path-like
    duration : float
        Seconds of video (frames / fps).
    session : str

    Returns
    -------
    intervals : PhoneIntervals
    provenance : dict
        ``{"labels_source": "aligned", "aligner": aligner_name()}``.

    Raises
    ------
    SpeechInputError
        Any of :func:`align`'s errors, with the session named.
    """
    transcript_path = Path(transcript_path)
    try:
        text = transcript_path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as err:
        raise AlignmentError(f"session {session!r}: {transcript_path}: cannot read the "
                             f"transcript ({err}); expected UTF-8 text") from None
    try:
        res = align(audio_path, text, source=str(transcript_path))
    except (AudioError, AlignmentError) as err:
        raise type(err)(f"session {session!r}: {err}") from None
    iv = res.phones
    keep = iv.start < duration - 1e-9
    speech_after = [p for p, s, e in zip(iv.phone, iv.start, iv.end)
                    if p != SILENCE and e > duration + 1e-6]
    if speech_after:
        raise AlignmentError(f"session {session!r}: {audio_path}: speech continues after "
                             f"the last frame ({duration:.3f} s); expected the audio of "
                             "these frames")
    end = np.minimum(iv.end[keep], duration)
    cut = PhoneIntervals(start=iv.start[keep], end=end,
                         phone=tuple(np.asarray(iv.phone, dtype=object)[keep]),
                         label=tuple(np.asarray(iv.label, dtype=object)[keep]),
                         source=iv.source)
    return cut, {"labels_source": "aligned", "aligner": res.aligner}
