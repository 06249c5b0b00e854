"""Forced alignment of a transcript to its audio with pocketsphinx (>= 5).

:func:`align` finds where each word and phone of a transcript is in a recording:
the transcript is normalised (:func:`vss_core.speech.text.normalise`), every word's
pronunciations come from the :class:`~vss_core.speech.text.Lexicon` (CMUdict plus
the user's dictionary), and pocketsphinx's English acoustic model (in its wheel)
aligns them in two passes: a finite-state grammar of the words in order, each
pronunciation an alternative and an optional pause at every word boundary, then
phone- and state-level Viterbi alignment of the result (``set_alignment``).  Audio of
any rate and channel count is resampled to the model's 16 kHz here; the file itself is
never touched.

Front end and grammar (each measured on a development set of sentences separate from
the benchmark's test set, ``bench/bench_speech.py``):

* frames every 5 ms (:data:`FRAME_S`; the model's default is 10 ms, which quantises
  every boundary to a 10 ms grid);
* dither: -1, 0 or +1 added to every 16-bit sample (seeded afresh on every call, so
  the result is a function of the audio alone), so that digital silence (exact zeros,
  which no recording the model was trained on contains) looks like the quiet of a
  real room;
* a pause between words lasts at least :data:`MIN_PAUSE_S` (a chain of silence
  models).  A shorter silence inside speech is not a pause: it is a stop's closure or
  part of its neighbours, and belongs to the phones (the TIMIT convention the model
  follows: a stop's interval holds its closure).

A transcript that does not match the audio is refused rather than forced: the grammar
must reach its end, no more than 40 % of the audio's loud frames may be left to
silence, nor more than half the phones squeezed to 30 ms or less, and no word may fit
its sound far worse than the other words do (:mod:`vss_core.speech.verify`: each
word's acoustic score against the best the model can do on the same frames).

The decoder (acoustic model, 0.1-0.2 s to load) is made once per thread and beam and
reused: each call adds its pronunciations (named by their phones) and replaces the
grammar.

:func:`label_capture` is the labeller that ingest uses for a capture session with
``audio.wav`` and ``transcript.txt`` but no label file.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from ..capture.labels import PhoneIntervals
from ..capture.phones import SILENCE, inventory
from ..errors import AlignmentError, AudioError
from ..params import Params, check_bounded
from .audio import Audio, check_speech, read_audio, resample, to_pcm16
from .intervals import cover
from .text import Lexicon, normalise, words_of
from .verify import fits, word_deficits

__all__ = ["Alignment", "AlignerParams", "FIRST_RELEASE", "align", "aligner_name",
           "label_capture", "decoder_pcm", "loud_frames", "frame_time", "MODEL_RATE",
           "FRAME_S", "WINDOW_S", "MIN_PAUSE_S", "DITHER_SEED"]

MODEL_RATE = 16_000        # the en-us acoustic model's sample rate
FRAME_S = 0.005            # the aligner's frames: 200 per second
WINDOW_S = 0.025625        # analysis window (the model's)
MIN_PAUSE_S = 0.1          # the shortest pause between words
DITHER_SEED = 1            # dither noise is seeded: the same audio aligns the same
_HMM_STATES = 3            # emitting states of every phone and of silence, no skips
_MIN_PHONE_S = 0.03        # the shortest a phone is spoken in (length and squeeze checks)
_PAD_S = 0.3               # silence added around the audio (speech may start at 0)
_LOUD_HOP_S = 0.01         # frames of loud_frames
_MAX_SPEECH_AS_SILENCE = 0.4
_MAX_SQUEEZED = 0.5
# Beams tried in turn: the narrowest that lets the words reach the end of the audio
_BEAMS = ({"beam": 1e-80, "wbeam": 1e-60, "pbeam": 1e-80},
          {"beam": 1e-120, "wbeam": 1e-100, "pbeam": 1e-120},
          {"beam": 1e-160, "wbeam": 1e-140, "pbeam": 1e-160})
_SEARCH = "vss_align"
_local = threading.local()


@dataclass(frozen=True)
class AlignerParams(Params):
    """The aligner's front end and grammar (the defaults are the measured ones).

    Attributes
    ----------
    frame_s : float
        Decoder frame step, s (:data:`FRAME_S`); 0.0025..0.02.
    min_pause_s : float
        Shortest pause between words, s (:data:`MIN_PAUSE_S`); 0 lets a silence of any
        length (one silence model, 3 frames) sit between any two words.
    dither : bool
        Add seeded +-1 LSB noise to the samples (:func:`decoder_pcm`).
    verify : bool
        Test every aligned word against its sound (:mod:`vss_core.speech.verify`) and
        refuse the transcript when one fits far worse than the rest.
    max_word_deficit : float
        The refusal threshold: a word whose fit is more than this below the mean of the
        other words' (pocketsphinx score units per frame).  On the development
        sentences (``bench/bench_speech.py``), the worst word of a correct transcript
        falls short by 22.0 on average (standard deviation 8.4, worst 43.0): 56 is that
        mean plus 4 standard deviations (55.5), rounded up.
    min_mean_fit : float
        With ``verify``: refuse a transcript whose words fit their sound worse than
        this on average (all words wrong, e.g. another sentence's transcript, shift
        every word alike, which the per-word test cannot see).  On the development
        sentences (eSpeak NG, 40 random + 12 fixed) a correct transcript's mean fit is
        -62.6 (standard deviation 4.7, worst -72.5): -82 is that mean minus 4
        standard deviations (-81.4), rounded down; another sentence's transcript
        scores about -104.
    min_pause_fit : float
        With ``verify``: refuse an alignment with a pause (100 ms or longer) whose
        frames fit the silence model worse than this (the same per-frame fit as a
        word's, :func:`vss_core.speech.verify.fits`) -- the sound of a word missing
        from the transcript, left to a pause.  On the development sentences the worst
        pause of a correct transcript fits at -15.5 on average (standard deviation 7.0,
        worst -36.7): -44 is that mean minus 4 standard deviations (-43.6), rounded
        down.
    """

    frame_s: float = FRAME_S
    min_pause_s: float = MIN_PAUSE_S
    dither: bool = True
    verify: bool = True
    max_word_deficit: float = 56.0
    min_mean_fit: float = -82.0
    min_pause_fit: float = -44.0

    def __post_init__(self):
        vals = check_bounded("AlignerParams", {"frame_s": (0.0025, 0.02, True),
                                               "min_pause_s": (0.0, 1.0, True),
                                               "max_word_deficit": (0.0, 1e4, False),
                                               "min_mean_fit": (-1e4, 0.0, True),
                                               "min_pause_fit": (-1e4, 0.0, True)},
                                self)
        for name, val in vals.items():
            object.__setattr__(self, name, val)
        for name in ("dither", "verify"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"AlignerParams.{name} is {getattr(self, name)!r}; "
                                 "expected True or False")

    @property
    def frate(self) -> int:
        """Frames per second."""
        return int(round(1 / self.frame_s))


FIRST_RELEASE = AlignerParams(frame_s=0.01, min_pause_s=0.0, dither=False, verify=False)
"""The settings vss first aligned with (10 ms frames, no dither, free silences, no word
test): the benchmark's side-by-side baseline."""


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
        Wall time of the decoding passes, verification included (decoder set-up
        excluded).
    word_fit : tuple of float
        Each word's acoustic fit (:func:`vss_core.speech.verify.word_fit`), in
        transcript order; empty when ``AlignerParams.verify`` is off.
    """

    phones: PhoneIntervals
    words: tuple
    aligner: str
    seconds: float
    word_fit: tuple = ()


@lru_cache(maxsize=1)
def aligner_name() -> str:
    """``"pocketsphinx 5.1.1 (en-us)"``: the aligner and its acoustic model."""
    from importlib.metadata import version

    return f"pocketsphinx {version('pocketsphinx')} (en-us)"


def decoder_pcm(audio: Audio, frame_s: float = FRAME_S, *,
                dither: bool = False) -> tuple[bytes, int]:
    """The audio as the decoder takes it: 16 kHz int16 bytes with silence around.

    Parameters
    ----------
    audio : Audio
    frame_s : float
        The decoder's frame step (s).
    dither : bool
        Add -1, 0 or +1 (uniformly, seeded with :data:`DITHER_SEED` on every call) to
        every int16 sample, padding included: no sample stays exactly zero for long.

    Returns
    -------
    pcm : bytes
    pad_frames : int
        Decoder frames of silence added before the audio.
    """
    x = resample(audio.samples, audio.rate, MODEL_RATE)
    pad = np.zeros(int(_PAD_S * MODEL_RATE), dtype=np.float32)
    pcm = to_pcm16(np.concatenate([pad, x, pad]))
    if dither:
        noise = np.random.default_rng(DITHER_SEED).integers(-1, 2, len(pcm))
        pcm = np.clip(pcm.astype(np.int32) + noise, -32768, 32767).astype(np.int16)
    return pcm.tobytes(), int(round(_PAD_S / frame_s))


def loud_frames(audio: Audio) -> np.ndarray:
    """Which 10 ms frames of the audio are loud (within 35 dB of its loudest frame).

    Returns
    -------
    (n_frames,) bool
        Frame k covers ``[k * 0.01, (k + 1) * 0.01)`` s.
    """
    hop = max(1, int(round(audio.rate * _LOUD_HOP_S)))
    n = len(audio.samples) // hop
    if n == 0:
        return np.zeros(0, bool)
    fr = audio.samples[:n * hop].astype(np.float64).reshape(n, hop)
    energy = 10 * np.log10((fr ** 2).mean(axis=1) + 1e-12)
    return energy > energy.max() - 35.0


def _decoder(frate: int, level: int):
    """This thread's decoder for ``frate`` frames per second and beam setting ``level``
    (made on first use)."""
    cache = getattr(_local, "decoders", None)
    if cache is None:
        cache = _local.decoders = {}
    if (frate, level) not in cache:
        from pocketsphinx import Decoder

        cache[frate, level] = Decoder(loglevel="FATAL", lm=None, fsgusefiller=False,
                                      bestpath=False, frate=frate, **_BEAMS[level])
    return cache[frate, level]


def _pron_name(pron) -> str:
    """The decoder's word for a pronunciation: its phones (``vss:HH_AH_L_OW``)."""
    return "vss:" + "_".join(pron)


def _grammar(dec, prons: list, params: AlignerParams) -> None:
    """Make the transcript's grammar the decoder's search: the words in order (each
    pronunciation an alternative), optional leading and trailing silence, and between
    words an optional pause of at least ``params.min_pause_s`` (a chain of silences)."""
    new = [name for name in dict.fromkeys(_pron_name(p) for alts in prons for p in alts)
           if dec.lookup_word(name) is None]
    for k, name in enumerate(new):
        dec.add_word(name, name[4:].replace("_", " "), k == len(new) - 1)  # last updates
    n = len(prons)
    transitions = [(i, i + 1, 1.0, _pron_name(p)) for i, alts in enumerate(prons)
                   for p in alts]
    chain = max(1, math.ceil(params.min_pause_s / (_HMM_STATES * params.frame_s) - 1e-9))
    extra = n + 1
    for i in range(n + 1):
        if i in (0, n) or chain == 1:
            transitions.append((i, i, 0.5, "<sil>"))
            continue
        prev = i
        for _ in range(chain - 1):
            transitions.append((prev, extra, 0.5 if prev == i else 1.0, "<sil>"))
            prev, extra = extra, extra + 1
        transitions.append((prev, i, 1.0, "<sil>"))
    dec.add_fsg(_SEARCH, dec.create_fsg(_SEARCH, 0, n, transitions))
    dec.activate_search(_SEARCH)


def _decode(dec, pcm: bytes) -> None:
    dec.reinit_feat()  # a fresh front end every time: nothing carries over between calls
    dec.start_utt()
    dec.process_raw(pcm, no_search=False, full_utt=True)
    dec.end_utt()


def align(audio, transcript: str, *, lexicon: Lexicon | None = None,
          source: str | None = None, params: AlignerParams | None = None) -> Alignment:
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
    params : AlignerParams, optional
        Front end and grammar (default: ``AlignerParams()``).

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
    params = params or AlignerParams()
    step = params.frame_s
    check_speech(audio)
    words = words_of(normalise(transcript, source=source))
    lexicon.require(words, source)
    prons = [[[p.rstrip("012") for p in pron] for pron in lexicon.pronunciations(w)]
             for w in words]
    prons = [list(dict.fromkeys(tuple(p) for p in alts)) for alts in prons]
    least = sum(min(len(p) for p in alts) for alts in prons) * _MIN_PHONE_S
    if audio.duration < least:
        raise AudioError(
            f"{audio.path}: the audio lasts {audio.duration:.2f} s, shorter than the "
            f"transcript ({len(words)} words) could be spoken in (at least {least:.2f} s); "
            "expected the recording of that transcript")

    pcm, pad = decoder_pcm(audio, step, dither=params.dither)
    mismatch = (f"{source}: the transcript does not match the audio {audio.path}: it could "
                "not be aligned ({why}); check the transcript, or give --audio alone (no "
                "transcript) to recognise the phones instead")
    t0 = time.perf_counter()
    why = ""
    for level in range(len(_BEAMS)):
        dec = _decoder(params.frate, level)
        try:
            _grammar(dec, prons, params)
            _decode(dec, pcm)
            if dec.seg() is None or dec.hyp() is None:
                why = "the words never reach the end of the audio"
                continue
            dec.set_alignment()
            _decode(dec, pcm)
            break
        except RuntimeError as err:
            why = f"pocketsphinx: {err}"
            _local.decoders.pop((params.frate, level), None)  # its state is unknown: the next call makes anew
    else:
        raise AlignmentError(mismatch.format(why=why))
    al = dec.get_alignment()
    phones = [(p.name, p.start - pad, p.duration) for p in al.phones()]
    word_rows = [(w.start - pad, w.duration, w.name) for w in al.words() if w.name != "<sil>"]
    if len(word_rows) != len(words) or any(
            name not in {_pron_name(p) for p in alts}
            for (_, _, name), alts in zip(word_rows, prons)):
        raise AlignmentError(mismatch.format(why="words are missing from the alignment"))
    fit, pauses = (), []
    if params.verify:
        try:
            fit, pauses = fits(al, pcm, params.frate,
                               {n: n[4:].replace("_", " ") for _, _, n in word_rows})
            fit = tuple(float(f) for f in fit)
        except RuntimeError as err:
            raise AlignmentError(mismatch.format(why=f"pocketsphinx: {err}")) from None
        deficit = word_deficits(fit)
        bad = [k for k in np.argsort(deficit) if deficit[k] < -params.max_word_deficit]
        if bad:
            one = len(bad) == 1
            names = ", ".join(f"{words[k]!r} (by {-deficit[k]:.0f})" for k in bad)
            raise AlignmentError(mismatch.format(
                why=f"the word{'' if one else 's'} {names} fit{'s' if one else ''} "
                    f"{'its' if one else 'their'} sound worse than the other words fit "
                    f"theirs (at most {params.max_word_deficit:g} is accepted): the "
                    "transcript is wrong there, or the aligner lost its place"))
        if fit and float(np.mean(fit)) < params.min_mean_fit:
            raise AlignmentError(mismatch.format(
                why=f"its words fit the sound far worse than a right transcript's do (mean "
                    f"fit {float(np.mean(fit)):.0f}, at least {params.min_mean_fit:g} is "
                    "accepted): is it the transcript of another recording?"))
    seconds = time.perf_counter() - t0

    loud = loud_frames(audio)
    silent = np.zeros(len(loud), bool)
    for name, start, dur in phones:
        if name == "SIL":
            lo, hi = (int(round(frame_time(f, step) / _LOUD_HOP_S))
                      for f in (start, start + dur))
            silent[max(lo, 0):max(hi, 0)] = True
    bad_pause = [(s, d, f) for s, d, f in pauses if f < params.min_pause_fit]
    if bad_pause:
        s, d, f = min(bad_pause, key=lambda p: p[2])
        raise AlignmentError(mismatch.format(
            why=f"the pause at {max(frame_time(s - pad, step), 0.0):.2f} s "
                f"({1000 * d * step:.0f} ms) sounds like speech (its fit to silence is "
                f"{f:.0f}, at least {params.min_pause_fit:g} is accepted): a word is "
                "missing from the transcript there?"))
    left = float(silent[loud].mean()) if loud.any() else 0.0
    speech = [d for n, _, d in phones if n != "SIL"]
    squeezed = (float(np.mean(np.array(speech) * step <= _MIN_PHONE_S + 1e-9))
                if speech else 1.0)
    if left > _MAX_SPEECH_AS_SILENCE:
        raise AlignmentError(mismatch.format(
            why=f"{100 * left:.0f} % of the speech is left unexplained"))
    if squeezed > _MAX_SQUEEZED:
        raise AlignmentError(mismatch.format(
            why=f"{100 * squeezed:.0f} % of the phones are squeezed to 30 ms or less"))

    target = _intervals(phones, step, audio.duration, f"{audio.path} aligned to {source}")
    word_tuples = tuple((max(frame_time(s, step), 0.0),
                         min(frame_time(s + d, step), audio.duration), w)
                        for (s, d, _), w in zip(word_rows, words))
    return Alignment(phones=target, words=word_tuples, aligner=aligner_name(), seconds=seconds,
                     word_fit=fit)


def frame_time(frame, frame_s: float = FRAME_S) -> float:
    """Seconds of the boundary before decoder frame ``frame`` (padding removed first).

    Frame k is the analysis window starting at ``k * frame_s`` (:data:`WINDOW_S` long):
    the change between frames k-1 and k lies between their window centres,
    ``(WINDOW_S - frame_s) / 2`` after ``k * frame_s``.
    """
    return frame * frame_s + (WINDOW_S - frame_s) / 2


def _intervals(phones, step: float, duration: float, source: str) -> PhoneIntervals:
    """Decoder phones (name, start frame, frames) -> PhoneIntervals covering the audio."""
    inv = inventory()
    rows = [(frame_time(start, step), frame_time(start + dur, step),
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
