"""A second, independent synthetic voice with exact phone timings: Festival.

eSpeak NG is the voice ``vss synthesize --text`` speaks with, and every setting of the
aligner was chosen on its speech.  A figure measured on it alone says little about a
voice nobody tuned on, so the speech benchmark and the tests also score Festival's
``kal_diphone`` voice (Debian ``festival`` and ``festvox-kallpc16k``, installed by
``make setup``): a diphone synthesiser with its own lexicon (CMU), its own duration
model and its own signal processing.  Festival's ``Segment`` relation gives each phone
its end time in the speech it writes, which is the truth here.

:func:`festival_speak` runs ``festival -b`` once for a batch of texts (0.4 s to start)
and reads back each text's WAV file (16 kHz mono) and segment file.  Nothing here is
used to make a synthesis: it is a measuring instrument.
"""

from __future__ import annotations

import shutil
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..capture.labels import PhoneIntervals
from ..errors import TTSError
from .intervals import cover

__all__ = ["Voiced", "festival_speak", "festival_available", "FESTIVAL_TO_ARPABET",
           "FESTIVAL_VOICE"]

FESTIVAL_VOICE = "kal_diphone"

# Festival's "radio" phone set (kal_diphone, cmulex) -> ARPAbet; "pau" and "h#" are
# silence.  dx (a flap) is T, hv is HH, nx is N; the syllabic el/em/en are AH + L/M/N
# (split in equal halves, as eSpeak's two-phone mnemonics are).
FESTIVAL_TO_ARPABET = {
    "pau": "", "h#": "", "brth": "",
    "aa": "AA", "ae": "AE", "ah": "AH", "ao": "AO", "aw": "AW", "ax": "AH", "axr": "ER",
    "ay": "AY", "eh": "EH", "er": "ER", "ey": "EY", "ih": "IH", "ix": "IH", "iy": "IY",
    "ow": "OW", "oy": "OY", "uh": "UH", "uw": "UW",
    "b": "B", "ch": "CH", "d": "D", "dh": "DH", "dx": "T", "f": "F", "g": "G", "hh": "HH",
    "hv": "HH", "jh": "JH", "k": "K", "l": "L", "m": "M", "n": "N", "nx": "N", "ng": "NG",
    "p": "P", "r": "R", "s": "S", "sh": "SH", "t": "T", "th": "TH", "v": "V", "w": "W",
    "y": "Y", "z": "Z", "zh": "ZH", "el": "AH L", "em": "AH M", "en": "AH N",
}

_SCRIPT = """(voice_{voice})
(define (vss_say text wav segs)
  (let ((utt (eval (list (quote Utterance) (quote Text) text))))
    (utt.synth utt)
    (utt.save.wave utt wav (quote riff))
    (utt.save.segs utt segs)))
"""


@dataclass(frozen=True)
class Voiced:
    """Speech of a synthetic voice with its phones' true timings.

    Attributes
    ----------
    text : str
    samples : (n,) int16
    rate : int
        Hz.
    phones : PhoneIntervals
        Internal symbols, seconds, covering the audio.
    engine : str
    """

    text: str
    samples: np.ndarray
    rate: int
    phones: PhoneIntervals
    engine: str

    @property
    def duration(self) -> float:
        return len(self.samples) / self.rate


def festival_available() -> bool:
    """Whether ``festival`` is on the PATH."""
    return shutil.which("festival") is not None


def _scheme_string(text: str) -> str:
    return '"' + text.replace("\\", "\\\\").replace('"', '\\"') + '"'


def _segments(path: Path, duration: float, source: str) -> PhoneIntervals:
    """A Festival segment file (``end_time 100 name`` lines after ``#``) -> intervals."""
    from ..capture.phones import inventory

    inv = inventory()
    rows, t0 = [], 0.0
    body = path.read_text().split("#", 1)[-1].split()
    for k in range(0, len(body) - 2, 3):
        end, name = float(body[k]), body[k + 2]
        if name not in FESTIVAL_TO_ARPABET:
            raise TTSError(f"{source}: Festival phone {name!r} has no ARPAbet mapping; "
                           f"expected one of {sorted(FESTIVAL_TO_ARPABET)}")
        parts = FESTIVAL_TO_ARPABET[name].split() or [""]
        step = (end - t0) / len(parts)
        for j, arpa in enumerate(parts):
            rows.append((t0 + j * step, t0 + (j + 1) * step,
                         inv.to_internal(arpa, "arpabet", where=f"Festival phone {name!r}"),
                         arpa or "sil"))
        t0 = end
    return cover(rows, duration, source)


def festival_speak(texts, *, voice: str = FESTIVAL_VOICE) -> list[Voiced]:
    """Speak each text with Festival, with its phones' timings.

    Parameters
    ----------
    texts : sequence of str
        Plain text (give normalised words, so the transcript and the speech agree).
    voice : str
        A Festival voice (``kal_diphone``).

    Returns
    -------
    list of Voiced
        In the order of ``texts``.

    Raises
    ------
    TTSError
        Festival missing or failing, or a phone with no mapping.
    """
    from scipy.io import wavfile

    if not festival_available():
        raise TTSError("Festival is not installed; install Debian's festival and "
                       "festvox-kallpc16k ('make setup' does)")
    texts = list(texts)
    with tempfile.TemporaryDirectory(prefix="vss-festival-") as tmp:
        root = Path(tmp)
        lines = [_SCRIPT.format(voice=voice)]
        for k, text in enumerate(texts):
            lines.append(f"(vss_say {_scheme_string(text)} \"{root / f'{k}.wav'}\" "
                         f"\"{root / f'{k}.segs'}\")")
        (root / "say.scm").write_text("\n".join(lines) + "\n")
        res = subprocess.run(["festival", "-b", str(root / "say.scm")], capture_output=True,
                             text=True)
        out = []
        for k, text in enumerate(texts):
            wav, segs = root / f"{k}.wav", root / f"{k}.segs"
            if res.returncode or not wav.is_file() or not segs.is_file():
                raise TTSError(f"Festival ({voice}) failed to speak {text[:60]!r}: "
                               f"{(res.stderr or res.stdout)[-300:]}")
            rate, x = wavfile.read(wav)
            x = np.asarray(x, dtype=np.int16).reshape(len(x), -1)[:, 0]
            phones = _segments(segs, len(x) / rate, f"Festival {voice}: {text[:40]!r}")
            out.append(Voiced(text=text, samples=x, rate=int(rate), phones=phones,
                              engine=f"Festival ({voice})"))
    return out
