"""Phone recognition from audio alone: pocketsphinx's phone-loop decoding.

With no transcript, :func:`recognise` decodes the audio with pocketsphinx's
"allphone" search: any phone may follow any other, weighted by the phone language
model that ships in its wheel (``en-us-phone.lm.bin``).  The result is a guess, not
an alignment: phones can be missed, inserted or confused (the benchmark measures how
often against aligned labels), and it is always reported as *recognised*.
:func:`recognised_phones` is the one-call form for a WAV file (e.g. for the quality
evaluation).
"""

from __future__ import annotations

from ..capture.labels import PhoneIntervals
from ..capture.phones import SILENCE, inventory
from ..errors import PhoneSymbolError
from .align import decoder_pcm, frame_time
from .audio import Audio, check_speech, read_audio
from .intervals import cover

__all__ = ["recognise", "recognised_phones", "recogniser_name"]

# pocketsphinx's test settings for phone decoding (language weight, phone insertion
# penalty, beams)
_SETTINGS = {"lw": 2.0, "pip": 0.3, "beam": 1e-200, "pbeam": 1e-20}
_FRAME_S = 0.01  # the model's own 100 frames per second (the phone language model's)


def recogniser_name() -> str:
    """``"pocketsphinx 5.1.1 (en-us) phone loop"``."""
    from .align import aligner_name

    return f"{aligner_name()} phone loop"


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
    """Recognised phone intervals of a WAV file (:func:`recognise` of the file).

    Parameters
    ----------
    wav : path-like

    Returns
    -------
    PhoneIntervals
    """
    return recognise(read_audio(wav))
