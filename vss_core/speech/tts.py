"""Text-to-speech with eSpeak NG, and the phone timings it reports.

:func:`speak` calls Debian's ``libespeak-ng.so.1`` (installed with ``espeak-ng`` by
``make setup``) through :mod:`ctypes`, in synchronous mode: the audio and the
synthesiser's own events come back together.  With phoneme events enabled
(``espeakINITIALIZE_PHONEME_EVENTS``) every phoneme's start is reported as a sample
position in the output, so the phone timings of generated speech are known exactly;
:func:`spoken_phones` maps them onto the internal inventory (through ARPAbet).  This
is the benchmark's source of known timings and the audio of ``vss synthesize --text``.

eSpeak NG keeps global state: calls are serialised by a lock.
"""

from __future__ import annotations

import ctypes
import threading
from dataclasses import dataclass

import numpy as np

from ..capture.labels import PhoneIntervals
from ..capture.phones import SILENCE, inventory
from ..errors import TTSError
from .intervals import cover

__all__ = ["Speech", "speak", "speak_words", "engine_version", "spoken_phones",
           "exact_onsets", "espeak_spelling", "ESPEAK_TO_ARPABET", "ARPABET_TO_ESPEAK"]

_LIB = "libespeak-ng.so.1"
_EVENT_WORD, _EVENT_END, _EVENT_PHONEME = 1, 5, 7
_SYNCHRONOUS = 2
_PHONEME_EVENTS = 0x0001
_CHARS_UTF8 = 1
_PHONEME_INPUT = 0x100  # espeakPHONEMES: [[...]] in the text is read as phoneme mnemonics

# eSpeak NG's en-us phoneme mnemonics -> ARPAbet (a diphthong or r-coloured vowel is
# one phone; "_" and "_:" are pauses; "+" joins the previous phone).  Checked against every
# phoneme the voice produced for the rig's word list, the benchmark's sentences and
# 12,000 random CMUdict words (tests/test_speech.py checks 1,500 of them, and CMUdict's
# ARPAbet spelled back through eSpeak's phoneme input).
ESPEAK_TO_ARPABET = {
    "_": "", "_:": "", "_!": "", "_|": "", "_^_": "",
    "p": "P", "b": "B", "t": "T", "d": "D", "k": "K", "g": "G", "t#": "T", "d#": "D",
    "*": "T", "?": "T", "t2": "T", "d2": "D", "tS": "CH", "dZ": "JH",
    "f": "F", "v": "V", "T": "TH", "D": "DH", "s": "S", "z": "Z", "S": "SH", "Z": "ZH",
    "h": "HH", "m": "M", "n": "N", "N": "NG", "l": "L", "l/": "L", "l/2": "L", "r": "R",
    "r-": "R", "w": "W", "j": "Y", "n-": "N", "m-": "M", "l-": "L", "z/2": "Z",
    "a": "AE", "a#": "AE", "aa": "AE", "A:": "AA", "A@": "AA R", "E": "EH", "E2": "EH",
    "e@": "EH R", "I": "IH", "I2": "IH", "I#": "IH", "i": "IY", "i:": "IY", "i@": "IH R",
    "i@3": "IH R", "0": "AA", "O:": "AO", "O@": "AO R", "o@": "AO R", "O": "AO",
    "V": "AH", "U": "UH", "U@": "UH R", "u:": "UW", "u": "UW", "@": "AH", "@2": "AH",
    "@5": "AH", "a2": "AH", "3": "ER", "3:": "ER", "@L": "AH L", "@r": "ER", "eI": "EY",
    "aI": "AY", "aI@": "AY ER", "aI3": "AY ER", "OI": "OY", "oU": "OW", "aU": "AW",
    "aU@": "AW ER", "IR": "IH R", "VR": "AH R", "Ar": "AA R", "ir": "IY R", "O2": "AO",
    ";": "+",  # a linking glide after a word-final vowel: part of that vowel
    "@-": "AH", "l#": "L", "x": "K",  # rare: "invitational", "mishler", "schiltknecht"
}

# ARPAbet -> the eSpeak NG en-us mnemonic that maps back to it (a user dictionary's
# pronunciations are spoken through eSpeak's [[...]] phoneme input).  AH and ER take
# their reduced forms ("@", "3") when unstressed (stress digit 0), as eSpeak writes them.
ARPABET_TO_ESPEAK = {
    "P": "p", "B": "b", "T": "t", "D": "d", "K": "k", "G": "g", "CH": "tS", "JH": "dZ",
    "F": "f", "V": "v", "TH": "T", "DH": "D", "S": "s", "Z": "z", "SH": "S", "ZH": "Z",
    "HH": "h", "M": "m", "N": "n", "NG": "N", "L": "l", "R": "r", "W": "w", "Y": "j",
    "AA": "A:", "AE": "a", "AH": "V", "AO": "O:", "AW": "aU", "AY": "aI", "EH": "E",
    "ER": "3:", "EY": "eI", "IH": "I", "IY": "i:", "OW": "oU", "OY": "OI", "UH": "U",
    "UW": "u:",
}
_UNSTRESSED = {"AH": "@", "ER": "3"}

_lock = threading.Lock()
_state: dict = {}


class _EventId(ctypes.Union):
    _fields_ = [("number", ctypes.c_int), ("name", ctypes.c_char_p),
                ("string", ctypes.c_char * 8)]


class _Event(ctypes.Structure):
    _fields_ = [("type", ctypes.c_int), ("unique_identifier", ctypes.c_uint),
                ("text_position", ctypes.c_int), ("length", ctypes.c_int),
                ("audio_position", ctypes.c_int), ("sample", ctypes.c_int),
                ("user_data", ctypes.c_void_p), ("id", _EventId)]


_CALLBACK = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.POINTER(ctypes.c_short), ctypes.c_int,
                             ctypes.POINTER(_Event))


@dataclass(frozen=True)
class Speech:
    """Generated speech and its events.

    Attributes
    ----------
    samples : (n,) int16
    rate : int
        Hz (22,050 for eSpeak NG's voices).
    phonemes : tuple of (float, str)
        Start (s) and eSpeak mnemonic of every phoneme, in order; each lasts until the
        next one starts (the last until the end).
    words : tuple of (float, int)
        Start (s) and 1-based character position in the text of every word.
    voice : str
    engine : str
    text : str
        What eSpeak NG was given (word positions index it).
    """

    samples: np.ndarray
    rate: int
    phonemes: tuple
    words: tuple
    voice: str
    engine: str
    text: str = ""

    def word_at(self, t: float) -> str:
        """The word of :attr:`text` being spoken at ``t`` s ("" before the first)."""
        pos = [p for s, p in self.words if s <= t + 1e-9]
        if not pos or not self.text:
            return ""
        rest = self.text[pos[-1] - 1:]
        return rest.split()[0] if rest.split() else ""

    @property
    def duration(self) -> float:
        return len(self.samples) / self.rate


def _library():
    if "lib" in _state:
        return _state["lib"]
    try:
        lib = ctypes.CDLL(_LIB)
    except OSError as err:
        raise TTSError(f"eSpeak NG is not installed ({_LIB}: {err}); install Debian's "
                       "espeak-ng ('make setup' does), or give --audio, or --no-tts for "
                       "dictionary durations without sound") from None
    lib.espeak_Initialize.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.c_char_p, ctypes.c_int]
    lib.espeak_SetVoiceByName.argtypes = [ctypes.c_char_p]
    lib.espeak_SetParameter.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.c_int]
    lib.espeak_Synth.argtypes = [ctypes.c_char_p, ctypes.c_size_t, ctypes.c_uint, ctypes.c_int,
                                 ctypes.c_uint, ctypes.c_uint, ctypes.c_void_p, ctypes.c_void_p]
    lib.espeak_Info.argtypes = [ctypes.POINTER(ctypes.c_char_p)]
    lib.espeak_Info.restype = ctypes.c_char_p
    rate = lib.espeak_Initialize(_SYNCHRONOUS, 0, None, _PHONEME_EVENTS)
    if rate <= 0:
        raise TTSError(f"eSpeak NG failed to initialise ({_LIB} returned {rate}); is "
                       "espeak-ng-data installed?")
    _state.update(lib=lib, rate=rate, collect=None)

    def callback(wav, n, events):
        sink = _state["collect"]
        k = 0
        while events[k].type != 0:
            e = events[k]
            if e.type == _EVENT_PHONEME:
                sink["phonemes"].append((e.sample, bytes(e.id.string).split(b"\0")[0]
                                         .decode("utf-8", "replace")))
            elif e.type == _EVENT_WORD and e.text_position > 0:  # 0: no word of the text
                sink["words"].append((e.sample, e.text_position))
            k += 1
        if wav and n > 0:
            sink["chunks"].append(np.ctypeslib.as_array(wav, shape=(n,)).copy())
        return 0

    _state["callback"] = _CALLBACK(callback)  # kept alive as long as the library
    lib.espeak_SetSynthCallback(_state["callback"])
    return lib


def engine_version() -> str:
    """``"eSpeak NG 1.51"`` (the library's own version string)."""
    with _lock:
        lib = _library()
        return "eSpeak NG " + lib.espeak_Info(None).decode().split()[0]


def speak(text: str, *, voice: str = "en-us", words_per_minute: int = 175) -> Speech:
    """Speak ``text`` and report every phoneme's start.

    Parameters
    ----------
    text : str
        Plain text (normalise it first: :func:`vss_core.speech.text.normalise`, or use
        :func:`speak_words`); ``[[...]]`` holds eSpeak NG phoneme mnemonics.
    voice : str
        eSpeak NG voice name.
    words_per_minute : int
        Speaking rate, 80..450.

    Returns
    -------
    Speech

    Raises
    ------
    TTSError
        eSpeak NG missing, an unknown voice, or a synthesis error.

    Notes
    -----
    eSpeak NG's synthesiser carries state from one utterance to the next within a
    process (switching voices does not reset it), so the same text spoken twice in one
    process differs by a few samples (the sequence of outputs is the same in every fresh
    process); a fresh process always speaks the first of them.
    """
    if not 80 <= words_per_minute <= 450:
        raise TTSError(f"speaking rate {words_per_minute} words per minute; expected 80..450")
    with _lock:
        lib = _library()
        if lib.espeak_SetVoiceByName(voice.encode()) != 0:
            raise TTSError(f"eSpeak NG has no voice {voice!r}; expected e.g. 'en-us'")
        lib.espeak_SetParameter(1, int(words_per_minute), 0)  # espeakRATE, absolute
        sink = {"chunks": [], "phonemes": [], "words": []}
        _state["collect"] = sink
        raw = text.encode("utf-8")
        rv = lib.espeak_Synth(raw, len(raw) + 1, 0, 1, 0, _CHARS_UTF8 | _PHONEME_INPUT,
                              None, None)
        lib.espeak_Synchronize()
        _state["collect"] = None
        if rv != 0:
            raise TTSError(f"eSpeak NG failed to speak {text[:60]!r} (error {rv})")
        version = lib.espeak_Info(None).decode().split()[0]
    rate = _state["rate"]
    samples = np.concatenate(sink["chunks"]) if sink["chunks"] else np.zeros(0, np.int16)
    return Speech(samples=samples.astype(np.int16), rate=rate,
                  phonemes=tuple((s / rate, name) for s, name in sink["phonemes"]),
                  words=tuple((s / rate, pos) for s, pos in sink["words"]),
                  voice=voice, engine=f"eSpeak NG {version}", text=text)


def espeak_spelling(pron) -> str:
    """An ARPAbet pronunciation as eSpeak NG phoneme input: ``[[h@l'oU]]``.

    Stress digits become eSpeak's stress marks (1 -> ``'``, 2 -> ``,``; unstressed AH
    and ER are ``@`` and ``3``).  Where two mnemonics written together would read as a
    third (``t`` + ``S`` is ``tS``), ``%`` (an unstressed-syllable mark) keeps them
    apart.

    Parameters
    ----------
    pron : sequence of str
        ARPAbet phones, stress digits allowed (``["HH", "AH0", "L", "OW1"]``).

    Raises
    ------
    TTSError
        A phone that is not ARPAbet (named).
    """
    parts = []
    for ph in pron:
        base, stress = ph.rstrip("012").upper(), ph[len(ph.rstrip("012")):]
        if base not in ARPABET_TO_ESPEAK:
            raise TTSError(f"phone {ph!r} of {' '.join(pron)!r} has no eSpeak NG phoneme; "
                           f"expected ARPAbet ({' '.join(sorted(ARPABET_TO_ESPEAK))})")
        m = _UNSTRESSED.get(base, ARPABET_TO_ESPEAK[base]) if stress == "0" else \
            ARPABET_TO_ESPEAK[base]
        mark = {"1": "'", "2": ","}.get(stress, "")
        if parts and not mark and any((parts[-1] + m)[:n] in ESPEAK_TO_ARPABET
                                      for n in range(len(parts[-1]) + 1,
                                                     len(parts[-1]) + len(m) + 1)):
            mark = "%"
        parts.append(mark + m)
    return "[[" + "".join(parts) + "]]"


def speak_words(tokens, *, user: dict | None = None, source: str = "text",
                voice: str = "en-us", words_per_minute: int = 175) -> Speech:
    """Speak normalised words (:func:`vss_core.speech.text.normalise`'s tokens).

    eSpeak NG is given exactly these words and pause marks, so its own normaliser has
    nothing left to decide: the words, the audio and the phone events agree.  A word
    of ``user`` (a user dictionary) is spoken with its first pronunciation there
    (:func:`espeak_spelling`); every other word with eSpeak NG's own.

    Parameters
    ----------
    tokens : sequence of str
        Lower-case words and pause marks.
    user : dict of str to list of list of str, optional
        Word -> ARPAbet pronunciations (:attr:`vss_core.speech.text.Lexicon.user`).
    source : str
        Where the text came from, for messages.
    voice, words_per_minute
        As :func:`speak`.

    Returns
    -------
    Speech

    Raises
    ------
    TTSError
        eSpeak NG missing or failing, or speech whose words are not the given ones
        (a word event that starts no given word).
    """
    user = user or {}
    spoken = [espeak_spelling(user[t][0]) if t in user else t for t in tokens]
    text = " ".join(spoken)
    starts, pos = {}, 1
    for tok, said in zip(tokens, spoken):
        if tok[:1].isalpha():  # [[...]] is reported at its first phoneme
            starts[pos + 2 if said.startswith("[[") else pos] = tok
        pos += len(said) + 1
    speech = speak(text, voice=voice, words_per_minute=words_per_minute)
    # each word event must fall on (or just before) one of the given words (eSpeak NG
    # speaks a few pairs such as "in the" as one word of its dictionary: one event for
    # both; it may report an extra event at the space after the last word)
    first = sorted(starts)
    odd = [p for _, p in speech.words if not any(s - 1 <= p <= s + len(starts[s]) for s in first)]
    if odd or not speech.phonemes or not speech.words:
        raise TTSError(f"{source}: eSpeak NG did not speak the words "
                       f"{' '.join(starts.values())!r} as given (word events at characters "
                       f"{[p for _, p in speech.words]}, expected word starts "
                       f"{first}); expected each word spoken in order")
    return speech


_STOPS = frozenset(["P", "B", "T", "D", "K", "G", "CH", "JH"])
_VOWELS = frozenset(["AA", "AE", "AH", "AO", "AW", "AY", "EH", "ER", "EY", "IH", "IY", "OW",
                     "OY", "UH", "UW"])
# eSpeak NG's liquids and nasals (its phoneme types phLIQUID, phNASAL) in en-us
_LIQUIDS = frozenset(["l", "l/", "l/2", "l-", "r", "r-", "w", "j"])
_NASALS = frozenset(["m", "n", "N", "n-", "m-"])
_CLOSURE_MIN_S = 0.01


def _closure_start(samples: np.ndarray, rate: int, t: float, floor: float) -> float:
    """Start of the run of exactly silent samples that ends at ``t`` (not before
    ``floor``); ``t`` itself when the run is shorter than 10 ms."""
    k = int(round(t * rate))
    lo = int(round(floor * rate))
    j = k
    while j > lo and samples[j - 1] == 0:
        j -= 1
    return j / rate if (k - j) / rate >= _CLOSURE_MIN_S else t


def _rows(speech: Speech, stop_onset: str) -> list[list]:
    """[start, end, internal symbol, ARPAbet label, onset exact?] of every phone."""
    if stop_onset not in ("closure", "burst"):
        raise ValueError(f"stop_onset is {stop_onset!r}; expected 'closure' or 'burst'")
    inv = inventory()
    times = [t for t, _ in speech.phonemes] + [speech.duration]
    rows: list[list] = []
    prev = ""
    for (t0, name), t1 in zip(speech.phonemes, times[1:]):
        if t1 <= t0:
            continue
        name = name.lstrip("',")  # stress marks, if any
        if name not in ESPEAK_TO_ARPABET:
            word = speech.word_at(t0)
            raise TTSError(f"eSpeak NG phoneme {name!r}" + (f" (in {word!r})" if word else "")
                           + f" at {t0:.3f} s has no phone of the corpus's inventory; "
                           f"expected one of {sorted(ESPEAK_TO_ARPABET)} (add it to "
                           "vss_core.speech.tts.ESPEAK_TO_ARPABET)")
        if ESPEAK_TO_ARPABET[name] == "+" and rows:
            rows[-1][1] = t1
            continue
        parts = ESPEAK_TO_ARPABET[name].replace("+", "").split() or [""]
        if stop_onset == "closure" and parts[0] in _STOPS and rows:
            t0 = _closure_start(speech.samples, speech.rate, t0, rows[-1][0] + 0.01)
            rows[-1][1] = t0
        prev_vowel = ESPEAK_TO_ARPABET.get(prev, "").split()[-1:] and \
            ESPEAK_TO_ARPABET[prev].split()[-1] in _VOWELS
        exact = not ((parts[0] in _VOWELS and (prev in _LIQUIDS or prev in _NASALS))
                     or (name in _LIQUIDS and prev_vowel))
        step = (t1 - t0) / len(parts)
        for k, arpa in enumerate(parts):
            sym = inv.to_internal(arpa, "arpabet", where=f"eSpeak NG phoneme {name!r}")
            rows.append([t0 + k * step, t0 + (k + 1) * step, sym, arpa or "sil",
                         exact and k == 0])
        prev = name
    return rows


def spoken_phones(speech: Speech, *, stop_onset: str = "closure") -> PhoneIntervals:
    """The phones of generated speech with their exact timings, internal symbols.

    A phoneme eSpeak spells as two ARPAbet phones (``A@`` = AA R) is split in equal
    halves; pauses and the gaps before the first phoneme and after the last become
    silence; consecutive silences merge.

    eSpeak NG reports a stop (or affricate) at its burst and renders the closure before
    it as exact digital silence inside the previous phoneme.  With
    ``stop_onset="closure"`` (the TIMIT convention, which the aligner's acoustic model
    follows: a stop's interval holds its closure) the stop starts where that silent run
    begins; ``"burst"`` keeps eSpeak's own event times.

    Parameters
    ----------
    speech : Speech
    stop_onset : {"closure", "burst"}

    Raises
    ------
    TTSError
        A phoneme mnemonic missing from :data:`ESPEAK_TO_ARPABET`.
    """
    return cover([r[:4] for r in _rows(speech, stop_onset)], speech.duration,
                 f"{speech.engine} ({speech.voice})")


def exact_onsets(speech: Speech, *, stop_onset: str = "closure") -> np.ndarray:
    """Which phones of :func:`spoken_phones` start where eSpeak NG's synthesis changes
    segment, so that the reported onset is the acoustic one.

    Not exact: the second half of a phoneme split in two (an equal-halves guess); a
    vowel after a liquid or nasal (eSpeak NG synthesises the start of such a vowel
    before it reports the vowel); a liquid (l, r, w, j) after a vowel (eSpeak NG
    synthesises its transition as the ending of that vowel).  Silences are False.

    Parameters
    ----------
    speech : Speech
    stop_onset : {"closure", "burst"}

    Returns
    -------
    (n_intervals,) bool
        Aligned with ``spoken_phones(speech, stop_onset=stop_onset)``.
    """
    rows = _rows(speech, stop_onset)
    iv = cover([r[:4] for r in rows], speech.duration, "")
    flag = {(round(r[0] * 1e9), r[2]): r[4] for r in rows}
    return np.array([flag.get((round(t * 1e9), p), False) if p != SILENCE else False
                     for t, p in zip(iv.start, iv.phone)], dtype=bool)
