"""Does an aligned transcript match its audio?  A per-word acoustic test.

Forced alignment always finds *some* path through the transcript's words, so a
transcript with one word wrong aligns almost as well as the right one.  This module
scores how well each aligned word explains its own frames, against the best the
acoustic model can do on those frames with no transcript at all:

* the aligner's word sequence is realigned (state-level Viterbi) by a decoder that
  evaluates *every* senone (tied HMM state) of the model in every frame
  (``compallsen``), so each frame's score is normalised by the best senone of the
  whole model -- a free, frame-level phone loop -- not by the best of the few states
  the alignment keeps alive;
* a word's *fit* is its path score per frame under that normalisation (0 would mean
  the transcript's states are the model's best guess in every frame; pocketsphinx's
  scaled log-likelihood units);
* a word that does not match the audio fits much worse than the other words of the
  same utterance: the test statistic is each word's fit minus the mean fit of the
  other words (:func:`word_deficits`), which a uniformly noisy or unusual recording
  shifts for every word alike;
* a pause is scored the same way (the silence model's fit over its frames,
  :func:`fits`): a pause that holds the sound of a word missing from the transcript
  fits silence badly, whatever the recording's background level.

Acoustic scores are computed every second frame (``ds=2``) in this pass: the test
needs the level of the fit, not its timing, and it costs about half as much.
"""

from __future__ import annotations

import threading

import numpy as np

__all__ = ["word_fit", "fits", "word_deficits", "MIN_PAUSE_FRAMES"]

MIN_PAUSE_FRAMES = 20
"""A pause shorter than this many frames gets no fit of its own (:func:`fits`)."""

_local = threading.local()


def _verifier(frate: int):
    """This thread's all-senone decoder at ``frate`` frames per second."""
    cache = getattr(_local, "decoders", None)
    if cache is None:
        cache = _local.decoders = {}
    if frate not in cache:
        from pocketsphinx import Decoder

        cache[frate] = Decoder(loglevel="FATAL", lm=None, fsgusefiller=False,
                               bestpath=False, frate=frate, compallsen=True, ds=2,
                               beam=1e-80, wbeam=1e-60, pbeam=1e-80)
    return cache[frate]


def fits(alignment, pcm: bytes, frate: int, pronunciations: dict) -> tuple:
    """Fit of every non-silence word, and of every pause, of a pocketsphinx alignment.

    Parameters
    ----------
    alignment : pocketsphinx.Alignment
        From the aligner's decoder (``get_alignment()``), same audio, same frame rate.
    pcm : bytes
        The 16 kHz int16 audio the aligner decoded.
    frate : int
        Frames per second of the aligner.
    pronunciations : dict of str to str
        Decoder word -> its phones (space separated), for every word of ``alignment``.

    Returns
    -------
    words : (n_words,) float64
        Path score per frame of each word, normalised by the best senone of every frame
        (<= 0, higher is better), in transcript order.
    pauses : list of (int, int, float)
        Start frame, frames and fit of every pause (silence) of at least
        :data:`MIN_PAUSE_FRAMES` frames, in time order.

    Raises
    ------
    RuntimeError
        pocketsphinx could not realign the words.
    """
    dec = _verifier(frate)
    new = [w for w in pronunciations if dec.lookup_word(w) is None]
    for k, w in enumerate(new):
        dec.add_word(w, pronunciations[w], k == len(new) - 1)
    try:
        dec.reinit_feat()  # a fresh front end: the fit depends on this audio alone
        dec.set_alignment(alignment)
        dec.start_utt()
        dec.process_raw(pcm, no_search=False, full_utt=True)
        dec.end_utt()
    except RuntimeError:
        _local.decoders.pop(frate, None)  # its state is unknown: the next call makes anew
        raise
    al = dec.get_alignment()
    words = np.array([w.score / max(w.duration, 1) for w in al.words() if w.name != "<sil>"],
                     dtype=np.float64)
    pauses = [(p.start, p.duration, p.score / max(p.duration, 1)) for p in al.phones()
              if p.name == "SIL" and p.duration >= MIN_PAUSE_FRAMES]
    return words, pauses


def word_fit(alignment, pcm: bytes, frate: int, pronunciations: dict) -> np.ndarray:
    """Fit of every non-silence word of a pocketsphinx word alignment (the first half
    of :func:`fits`).

    Returns
    -------
    (n_words,) float64
    """
    return fits(alignment, pcm, frate, pronunciations)[0]


def word_deficits(fit: np.ndarray) -> np.ndarray:
    """Each word's fit minus the mean fit of the other words (0 for a lone word).

    Parameters
    ----------
    fit : (n,) float

    Returns
    -------
    (n,) float64
        Negative where a word explains its frames worse than the rest of the utterance.
    """
    fit = np.asarray(fit, dtype=np.float64)
    if len(fit) < 2:
        return np.zeros(len(fit))
    others = (fit.sum() - fit) / (len(fit) - 1)
    return fit - others
