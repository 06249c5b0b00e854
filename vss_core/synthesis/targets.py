"""Synthesis targets: the phones (with timings) to synthesise, and their audio.

A target comes from a label file (:func:`read_target`: Praat TextGrid or HTK
``.lab``, as written by a forced aligner), from audio and its transcript (forced
alignment, :mod:`vss_core.speech.align`), from audio alone (phone recognition,
:mod:`vss_core.speech.recognise`), from text spoken by eSpeak NG at the phone times
eSpeak NG reports (:func:`tts_target`, :mod:`vss_core.speech.tts`), or from text with dictionary durations
(:func:`text_target`: pronunciations from the :class:`~vss_core.speech.text.Lexicon`,
durations from the corpus's own per-phone statistics, :func:`phone_durations`).
:func:`check_audio` checks a WAV file against the target: a readable WAV file of any
rate and channel count, long enough for the phones.  :func:`prepare_target` picks the
way from what it is given and says which it took.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..capture.labels import PhoneIntervals, read_labels
from ..capture.phones import SILENCE, inventory
from ..errors import LabelError, SynthesisInputError
from ..speech.text import ACCENTED, PAUSES, Lexicon, normalise, words_of

__all__ = ["read_target", "text_target", "tts_target", "phone_durations", "audio_info", "check_audio",
           "prepare_target", "LABEL_SOURCES"]

LABEL_SOURCES = ("file", "aligned", "recognised", "tts", "dictionary", "tts+aligned")
"""How a target's labels were made (``synthesis.json``'s ``target_info.labels``);
``tts+aligned`` (eSpeak NG speech re-aligned by pocketsphinx) is what earlier releases
wrote for ``--text``."""


def read_target(path, phone_set: str = "arpabet") -> PhoneIntervals:
    """Read a target phone file (``.TextGrid`` or ``.lab``).

    Parameters
    ----------
    path : path-like
    phone_set : {"arpabet", "ipa"}

    Returns
    -------
    PhoneIntervals
        Internal symbols, seconds.

    Raises
    ------
    LabelError
        Unreadable, malformed or unsorted file, an unknown symbol, or a file with no
        speech in it.
    """
    path = Path(path)
    if not path.is_file():
        raise LabelError(f"{path}: phone file not found; expected a .TextGrid or .lab file",
                         path=str(path))
    target = read_labels(path, phone_set)
    if not any(p != SILENCE for p in target.phone):
        raise LabelError(f"{path}: no phones to synthesise (found {len(target)} interval(s), "
                         "all silence); expected at least one speech phone", path=str(path))
    return target


def phone_durations(corpus, n_intervals: int) -> dict:
    """Mean duration (s) of each internal phone over the corpus's first intervals.

    Parameters
    ----------
    corpus : path-like
    n_intervals : int
        Intervals to use (those of the version being synthesised from).

    Returns
    -------
    dict of str to float
        Phones that occur; ``"*"`` holds the mean over all speech phones.
    """
    import zarr  # here: making a target from speech or text needs no zarr (1 s to import)

    from ..corpus.store import no_consolidated_warning

    with no_consolidated_warning():
        root = zarr.open_group(str(corpus), mode="r", use_consolidated=False)
        phone = np.asarray(root["interval_phone"][:n_intervals], dtype=object)
        dur = root["interval_end"][:n_intervals] - root["interval_start"][:n_intervals]
    out = {}
    for p in set(phone):
        out[str(p)] = float(dur[phone == p].mean())
    speech = phone != SILENCE
    out["*"] = float(dur[speech].mean()) if speech.any() else 0.08
    return out


def text_target(text: str, durations: dict, *, lead_s: float = 0.3,
                tail_s: float = 0.3, lexicon: Lexicon | None = None) -> PhoneIntervals:
    """Phones and timings for plain English text.

    The text is normalised (:func:`vss_core.speech.text.normalise`: numbers become
    words, accents are folded, an unspeakable token is an error); each word takes its
    first pronunciation from ``lexicon`` (CMUdict by default); each phone lasts its mean
    duration in the corpus (``durations``, from :func:`phone_durations`; phones the
    corpus lacks take the mean of its merge class, else the overall mean).  Silence
    leads and trails; punctuation adds a pause.

    Parameters
    ----------
    text : str
    durations : dict of str to float
    lead_s, tail_s : float
        Silence before and after, seconds.
    lexicon : Lexicon, optional

    Returns
    -------
    PhoneIntervals

    Raises
    ------
    PronunciationError
        Text without words, a token that cannot be spoken, or words no dictionary has
        (all named).
    """
    inv = inventory()
    lexicon = lexicon or Lexicon()
    source = f"--text {text!r}"
    tokens = normalise(text, source=source)
    lexicon.require(words_of(tokens), source)
    by_class: dict[str, list[float]] = {}
    for p, d in durations.items():
        if p in inv:
            by_class.setdefault(inv.merge_class(p), []).append(d)

    def duration(p: str) -> float:
        if p in durations:
            return durations[p]
        cls = by_class.get(inv.merge_class(p))
        return float(np.mean(cls)) if cls else durations["*"]

    seq = [(SILENCE, lead_s, "sil")]
    for tok in tokens:
        if tok in PAUSES:
            if seq[-1][0] == SILENCE:
                continue
            seq.append((SILENCE, PAUSES[tok], "sil"))
            continue
        for arpa in lexicon.pronunciations(tok)[0]:
            p = inv.to_internal(arpa, "arpabet", where=f"{source}: {tok}")
            seq.append((p, duration(p), arpa))
    if seq[-1][0] == SILENCE:
        seq[-1] = (SILENCE, max(seq[-1][1], tail_s), "sil")
    else:
        seq.append((SILENCE, tail_s, "sil"))
    ends = np.cumsum([d for _, d, _ in seq])
    starts = np.concatenate([[0.0], ends[:-1]])
    return PhoneIntervals(start=starts, end=ends, phone=tuple(p for p, _, _ in seq),
                          label=tuple(lab for _, _, lab in seq), source=source)


def audio_info(path) -> dict:
    """Sample rate, channels, samples and duration of a WAV file (any common kind).

    Raises
    ------
    AudioError
        Missing file, not a WAV file (the accepted formats are named), unreadable.
    """
    from ..speech.audio import read_audio

    return read_audio(path).info()


def check_audio(path, target: PhoneIntervals, fps: float) -> dict:
    """Check a WAV file against a target: readable, and long enough for the phones.

    Any sample rate and channel count is accepted (the preview keeps the file as it is).

    Parameters
    ----------
    path : path-like
    target : PhoneIntervals
    fps : float
        Output frame rate: the phones may end up to one frame past the audio.

    Returns
    -------
    dict
        :func:`audio_info` of the file.

    Raises
    ------
    AudioError
        Unreadable or not a WAV file.
    SynthesisInputError
        Shorter than the phones.
    """
    info = audio_info(path)
    if target.last_end > info["duration"] + 1.0 / fps + 1e-6:
        raise SynthesisInputError(
            f"{target.source}: the phones end at {target.last_end:.3f} s, after the end of "
            f"the audio {path} ({info['duration']:.3f} s); expected phones within the audio")
    return info


def tts_target(text: str, lexicon: Lexicon, *, source: str | None = None):
    """The target of text spoken by eSpeak NG: its phones at eSpeak NG's own times.

    The text is normalised (:func:`vss_core.speech.text.normalise`) and every word
    must have a pronunciation (CMUdict or the user dictionary: the same words as the
    aligner accepts); eSpeak NG then speaks exactly those words
    (:func:`vss_core.speech.tts.speak_words`, a user dictionary's words with their
    pronunciation there) and its phoneme events are the target
    (:func:`vss_core.speech.tts.spoken_phones`: each phone starts at the sample eSpeak
    reports for it, a stop at the start of the silent closure before its burst).
    Nothing is re-aligned.

    Returns
    -------
    target : PhoneIntervals
    speech : Speech
    words : list of str
        The words spoken.

    Raises
    ------
    PronunciationError
        An unspeakable token, or words no dictionary has (all named).
    TTSError
        eSpeak NG missing or failing, or a phoneme with no phone of the inventory.
    """
    from ..speech.tts import speak_words, spoken_phones

    source = source or f"--text {text!r}"
    tokens = normalise(text, source=source)
    words = words_of(tokens)
    lexicon.require(words, source)  # before speaking it
    speech = speak_words(tokens, user={**ACCENTED, **lexicon.user}, source=source)
    target = spoken_phones(speech)
    return PhoneIntervals(start=target.start, end=target.end, phone=target.phone,
                          label=target.label,
                          source=f"{source} spoken by {speech.engine}"), speech, words


def _speech_target(audio, transcript, lexicon, source, tts_dir, text, keep_audio=True):
    """Target and provenance from speech: align, recognise, or speak."""
    from ..speech.align import align
    from ..speech.audio import read_audio, write_wav

    if text is not None:  # text -> eSpeak NG, its own phone timings
        target, speech, words = tts_target(text, lexicon)
        prov = {"labels": "tts", "tts": {"engine": speech.engine, "voice": speech.voice},
                "timings": "eSpeak NG phoneme events", "words": words,
                "audio_generated": bool(keep_audio)}
        if keep_audio:
            prov["audio"] = str(write_wav(Path(tts_dir) / "tts.wav", speech.samples,
                                          speech.rate))
        return target, prov
    sound = read_audio(audio)
    if transcript is None:
        from ..speech.recognise import recognise_words

        rec = recognise_words(sound, lexicon=lexicon)
        return rec.phones, rec.provenance()
    res = align(sound, transcript, lexicon=lexicon, source=source)
    return res.phones, {"labels": "aligned", "aligner": res.aligner}


def prepare_target(corpus, *, version: str | None = None, phones=None, text: str | None = None,
                   transcript: str | None = None, transcript_source: str | None = None,
                   phone_set: str = "arpabet", audio=None, tts: bool = True,
                   dictionary=None, tts_dir=None, keep_audio: bool = True) -> tuple:
    """Everything a synthesis request needs before planning, from one corpus version.

    Resolves the version once (the current one unless named) and makes the target
    from what is given, in one of five ways (the provenance says which):

    ========================  =============================================  ===============
    given                     target                                         ``labels``
    ========================  =============================================  ===============
    ``phones`` (+ ``audio``)  the phone file                                 ``file``
    ``audio`` + transcript    transcript force-aligned to the audio          ``aligned``
    ``audio`` alone           phones recognised from the audio               ``recognised``
    ``text``                  eSpeak NG speaks it, its phoneme events        ``tts``
    ``text``, ``tts=False``   dictionary pronunciations, corpus durations    ``dictionary``
    ========================  =============================================  ===============

    Parameters
    ----------
    corpus : path-like
    version : str, optional
    phones : path-like, optional
    text : str, optional
        Exactly one of ``phones``, ``text`` and ``audio`` leads.
    transcript : str, optional
        What ``audio`` says (only with ``audio``).
    transcript_source : str, optional
        Where the transcript came from, for messages (a file name).
    phone_set : {"arpabet", "ipa"}
    audio : path-like, optional
        A WAV file of any rate and channel count.
    tts : bool
        With ``text``: speak it (True) or use dictionary durations (False).
    dictionary : path-like, optional
        User pronunciations (``WORD PH1 PH2 ...``, ARPAbet), before CMUdict.
    tts_dir : path-like, optional
        Folder for the generated speech (``tts.wav``); required for ``text`` with ``tts``
        and ``keep_audio``.
    keep_audio : bool
        With ``text`` and ``tts``: keep the generated speech (the preview's sound), or
        only its timings (``vss synthesize --no-tts``).

    Returns
    -------
    version : str
    target : PhoneIntervals
    audio : dict or None
        :func:`audio_info` of the audio to mux (the generated speech for TTS).
    provenance : dict
        ``{"labels": one of LABEL_SOURCES, ...}``: aligner/recogniser/TTS engine, and
        for TTS ``"audio"`` (the generated file) and ``"audio_generated": True``.

    Raises
    ------
    SynthesisInputError
        An unworkable combination of inputs; audio shorter than the phones.
    SpeechInputError
        Bad audio (AudioError), unspeakable or unknown words (PronunciationError), a
        transcript that does not match (AlignmentError).
    LabelError
        A bad phone file.
    TTSError
        eSpeak NG missing or failing.
    CorpusError
        Unbuilt corpus; CorpusVersionError for an unknown version;
        CorpusIntegrityError for missing or damaged chunk files.
    """
    from ..corpus.verify import require_intact
    from ..corpus.versions import current_version, version_attrs
    from ..errors import CorpusError

    leads = [n for n, v in (("--phones", phones), ("--text", text), ("--audio", audio))
             if v is not None]
    if phones is not None and text is not None or not leads:
        raise SynthesisInputError("give exactly one of --phones FILE (.TextGrid/.lab), "
                                  "--audio FILE.wav (with or without --transcript) and "
                                  "--text \"...\"")
    if text is not None and audio is not None:
        raise SynthesisInputError("--text and --audio together: to align a recording to "
                                  "what it says, give the words as --transcript instead")
    if transcript is not None and (audio is None or phones is not None):
        raise SynthesisInputError("--transcript needs --audio (the recording it "
                                  "transcribes), and no --phones")
    if text is not None and tts and keep_audio and tts_dir is None:
        raise SynthesisInputError("text-to-speech needs a folder for the generated audio "
                                  "(tts_dir)")
    version = version or current_version(corpus)
    if version is None:
        raise CorpusError(f"{corpus}: corpus has no published version (unbuilt, or its build "
                          "never finished); run 'vss build' on it first")
    require_intact(corpus, version)  # before any speech work: a damaged corpus is refused
    snap = version_attrs(corpus, version)
    lexicon = Lexicon.from_file(dictionary) if dictionary is not None else Lexicon()
    if phones is not None:
        target, prov = read_target(phones, phone_set), {"labels": "file", "file": str(phones)}
    elif text is not None and not tts:
        target = text_target(text, phone_durations(corpus, snap["n_intervals"]),
                             lexicon=lexicon)
        prov = {"labels": "dictionary"}
    else:
        target, prov = _speech_target(audio, transcript, lexicon,
                                      transcript_source or "--transcript", tts_dir, text,
                                      keep_audio)
    if dictionary is not None:
        prov["dictionary"] = str(dictionary)
    mux = prov.get("audio", audio)
    info = check_audio(mux, target, snap["fps"]) if mux is not None else None
    return version, target, info, prov
