"""Recognition from audio alone: words first, the phone loop as a fallback.

With no transcript, :func:`recognise_words` decodes the audio into *words* with
pocketsphinx's own English language model and dictionary (``en-us.lm.bin`` and
``cmudict-en-us.dict``, both in its wheel), then force-aligns those words to the audio
with the same aligner as audio + transcript (:func:`vss_core.speech.align.align`):
the phones are then real pronunciations of real words, in an order a language allows.
Where word decoding finds nothing, or its words cannot be aligned, it falls back to
:func:`recognise`: pocketsphinx's "allphone" search, where any phone may follow any
other, weighted by the phone language model (``en-us-phone.lm.bin``).

Either way the result is a guess, not an alignment of what was said: it is always
reported as *recognised*, with which way was used and the recognised words, so a user
can correct them and give them back as ``--transcript``.  :func:`recognised_phones` is
the one-call form for a WAV file (e.g. for the quality evaluation).
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

from ..capture.labels import PhoneIntervals
from ..capture.phones import SILENCE, inventory
from ..errors import AlignmentError, AudioError, PhoneSymbolError, PronunciationError
from .align import decoder_pcm, frame_time
from .audio import Audio, check_speech, read_audio
from .intervals import cover

__all__ = ["recognise", "recognise_words", "Recognition", "recognised_phones",
           "recogniser_name", "decode_words"]

# pocketsphinx's test settings for phone decoding (language weight, phone insertion
# penalty, beams)
_SETTINGS = {"lw": 2.0, "pip": 0.3, "beam": 1e-200, "pbeam": 1e-20}
_FRAME_S = 0.01  # the model's own 100 frames per second (the phone language model's)
_local = threading.local()


@dataclass(frozen=True)
class Recognition:
    """Phones recognised from audio alone, and how.

    Attributes
    ----------
    phones : PhoneIntervals
        Internal symbols covering the audio.
    method : {"words", "phone loop"}
        Word decoding then forced alignment, or the phone-loop fallback.
    words : tuple of str
        The recognised words (empty for the phone loop).
    recogniser : str
    note : str
        Why the phone loop was used ("" for words).
    """

    phones: PhoneIntervals
    method: str
    words: tuple
    recogniser: str
    note: str = ""

    def provenance(self) -> dict:
        """``synthesis.json``'s ``target_info`` for this target."""
        out = {"labels": "recognised", "recogniser": self.recogniser,
               "recognition": self.method, "recognised_words": list(self.words)}
        if self.note:
            out["recognition_note"] = self.note
        return out


def recogniser_name() -> str:
    """``"pocketsphinx 5.1.1 (en-us) phone loop"``."""
    from .align import aligner_name

    return f"{aligner_name()} phone loop"


def _word_decoder():
    """This thread's word decoder (the wheel's en-us model, LM and dictionary)."""
    dec = getattr(_local, "words", None)
    if dec is None:
        from pocketsphinx import Decoder

        dec = _local.words = Decoder(loglevel="FATAL", bestpath=True)
    return dec


def decode_words(audio) -> tuple[list[str], dict]:
    """The words pocketsphinx hears in audio, with its language model and dictionary.

    Parameters
    ----------
    audio : Audio or path-like

    Returns
    -------
    words : list of str
        Lower case, fillers and silences left out (``"stella"``; a variant
        ``"read(2)"`` is given as ``"read"``).
    pronunciations : dict of str to list of str
        Each word's phones as the decoder's dictionary has them (ARPAbet).
    """
    audio = audio if isinstance(audio, Audio) else read_audio(audio)
    dec = _word_decoder()
    pcm, _ = decoder_pcm(audio, _FRAME_S, dither=True)
    dec.start_utt()
    dec.process_raw(pcm, no_search=False, full_utt=True)
    dec.end_utt()
    words, prons = [], {}
    for seg in dec.seg() or ():
        w = seg.word
        if w.startswith(("<", "[", "+")) or w in ("<s>", "</s>", "<sil>"):
            continue
        base = w.split("(")[0].lower()
        words.append(base)
        phones = dec.lookup_word(w)
        if phones:
            prons.setdefault(base, []).append(phones.split())
    return words, prons


def recognise_words(audio, *, lexicon=None) -> Recognition:
    """Recognise speech with no transcript: words, then their forced alignment.

    Parameters
    ----------
    audio : Audio or path-like
        A WAV file of any rate and channel count.
    lexicon : Lexicon, optional
        Pronunciations for the alignment (CMUdict by default; a recognised word it
        lacks takes the decoder dictionary's pronunciation).

    Returns
    -------
    Recognition
        ``method="words"``, or ``"phone loop"`` where no words were heard or they did
        not align (``note`` says which).

    Raises
    ------
    AudioError
        Not a WAV file, silent or clipped.
    """
    from .align import AlignerParams, align, aligner_name
    from .text import Lexicon

    audio = audio if isinstance(audio, Audio) else read_audio(audio)
    check_speech(audio)
    words, prons = decode_words(audio)
    note = "no words were heard" if not words else ""
    if words:
        lexicon = lexicon or Lexicon()
        extra = {w: prons[w] for w in dict.fromkeys(words)
                 if not lexicon.pronunciations(w) and w in prons}
        lex = Lexicon({**extra, **lexicon.user}, lexicon.source) if extra else lexicon
        try:  # the decoder's own words: no test of them against their sound
            res = align(audio, " ".join(words), lexicon=lex, source="recognised words",
                        params=AlignerParams(verify=False))
        except (AlignmentError, AudioError, PronunciationError) as err:
            note = f"the recognised words {' '.join(words)!r} did not align ({err})"
        else:
            iv = res.phones
            return Recognition(
                phones=PhoneIntervals(start=iv.start, end=iv.end, phone=iv.phone,
                                      label=iv.label,
                                      source=f"{audio.path} (words recognised, no "
                                             f"transcript: {' '.join(words)!r})"),
                method="words", words=tuple(words),
                recogniser=f"{aligner_name()} words (en-us language model) + alignment")
    return Recognition(phones=recognise(audio), method="phone loop", words=(),
                       recogniser=recogniser_name(), note=note)


def recognise(audio) -> PhoneIntervals:
    """Recognise the phones of speech with no transcript.

    Parameters
    ----------
    audio : Audio or path-like
        A WAV file of any rate and channel count.

    Returns
    -------
    PhoneIntervals
        Internal symbols covering the audio (fillers and pauses are silence).

    Raises
    ------
    AudioError
        Not a WAV file, silent or clipped.
    """
    from pocketsphinx import Decoder, get_model_path

    audio = audio if isinstance(audio, Audio) else read_audio(audio)
    check_speech(audio)
    dec = Decoder(loglevel="FATAL", allphone=get_model_path("en-us/en-us-phone.lm.bin"),
                  bestpath=False, **_SETTINGS)
    pcm, pad = decoder_pcm(audio, _FRAME_S)
    dec.start_utt()
    dec.process_raw(pcm, no_search=False, full_utt=True)
    dec.end_utt()
    inv = inventory()
    rows = []
    for seg in dec.seg() or ():
        try:
            sym = inv.to_internal(seg.word, "arpabet")
        except PhoneSymbolError:  # fillers: +NSN+, +SPN+, ... are not speech phones
            sym = SILENCE
        rows.append((frame_time(seg.start_frame - pad, _FRAME_S),
                     frame_time(seg.end_frame + 1 - pad, _FRAME_S),
                     sym, seg.word))
    return cover(rows, audio.duration, f"{audio.path} (phones recognised, no transcript)")


def recognised_phones(wav) -> PhoneIntervals:
    """Recognised phone intervals of a WAV file (:func:`recognise_words` of the file).

    Parameters
    ----------
    wav : path-like

    Returns
    -------
    PhoneIntervals
    """
    return recognise_words(read_audio(wav)).phones
