"""The viewer's "Say:": text spoken by the corpus version a ``vss view --corpus`` shows.

:class:`Speaker` holds one :class:`~vss_core.synthesis.warm.WarmSynthesizer` of that
version, loaded once (in the background from :meth:`Speaker.warm_up`, which the CLI
calls at start, else on the first request), and turns a request body into the
page's *clip* of the utterance: the manifest rows (which captured frame every output
frame shows), unit starts, joins with their cost ``-ln P``, the head motion the
preview would apply (seeded noise rotations, as ``vss synthesize``), the generated
speech, and how long the target and the plan took.  Frames are not made here: the
page fetches them as it plays (:meth:`Speaker.corpus_frame` maps an output frame to
the corpus frame to play, the server encodes it).

The request (``POST /api/say``, a JSON object; :func:`parse_request`)::

    {"text": "Hello there.",     required: plain English, at most MAX_TEXT_CHARS
     "tts": true,                optional (default true): eSpeak NG speech, aligned;
                                 false: dictionary pronunciations, the corpus's mean
                                 phone durations, no audio
     "method": "viterbi"}        optional: viterbi, paper, greedy or random

The generated speech lives in a temporary folder of the speaker's own
(``vss-say-*`` in the system's temp folder) that :meth:`Speaker.close` removes; the
last :data:`KEEP` utterances stay playable.
"""

from __future__ import annotations

import tempfile
import threading
import time
from pathlib import Path

from ..errors import SynthesisInputError, ViewerInputError
from ..params import RenderParams
from ..render.headmotion import head_motion
from ..synthesis.planning import METHODS
from ..synthesis.warm import MAX_TEXT_CHARS, Utterance, WarmSynthesizer
from .synthesis import joins

__all__ = ["KEEP", "MAX_BODY_BYTES", "Speaker", "parse_request", "utterance_clip"]

KEEP = 4
"""Utterances kept playable (with their audio) by one viewer."""

MAX_BODY_BYTES = 16 * 1024
"""Largest request body accepted."""

_FIELDS = {"text": str, "tts": bool, "method": str}
_EXPECTED = ('expected a JSON object {"text": "...", "tts": true|false, "method": '
             f'one of {list(METHODS)}}}')


def parse_request(body: bytes) -> dict:
    """The keyword arguments of :meth:`WarmSynthesizer.say` in a request body.

    Parameters
    ----------
    body : bytes
        UTF-8 JSON.

    Returns
    -------
    dict
        ``text``, ``tts`` (default True), ``method`` (default ``"viterbi"``).

    Raises
    ------
    ViewerInputError
        Not JSON, not an object, unknown keys, no ``text``, or a value of the wrong
        type (the message names it).
    """
    import json

    try:
        req = json.loads(body.decode("utf-8"))
    except (UnicodeDecodeError, ValueError) as err:
        raise ViewerInputError(f"/api/say: the body is not JSON ({err}); {_EXPECTED}") from None
    if not isinstance(req, dict):
        raise ViewerInputError(f"/api/say: the body is a JSON {type(req).__name__}; {_EXPECTED}")
    unknown = sorted(set(req) - set(_FIELDS))
    if unknown:
        raise ViewerInputError(f"/api/say: unknown keys {unknown}; {_EXPECTED}")
    if "text" not in req:
        raise ViewerInputError(f"/api/say: no \"text\"; {_EXPECTED}")
    for key, kind in _FIELDS.items():
        if key in req and not isinstance(req[key], kind):
            raise ViewerInputError(f"/api/say: \"{key}\" is {json.dumps(req[key])}; expected "
                                   f"a JSON {'boolean' if kind is bool else 'string'}")
    return {"text": req["text"], "tts": req.get("tts", True),
            "method": req.get("method", "viterbi")}


def utterance_clip(utt: Utterance, synth: WarmSynthesizer,
                   render: RenderParams | None = None) -> dict:
    """The page's clip of an utterance (the ``/api/clip`` layout of a synthesis folder).

    Parameters
    ----------
    utt : Utterance
    synth : WarmSynthesizer
        The synthesizer that made it (its units and unit graph give the joins).
    render : RenderParams, optional
        Its ``head_motion_deg`` bounds the noise rotations (default: ``vss
        synthesize``'s).

    Returns
    -------
    dict
        ``n_frames``, ``fps``, ``frame_url`` (``frame/say/<id>/``), ``rows`` (session,
        source_frame, phone, unit, jump per output frame), ``unit_starts``, ``joins``,
        ``costs``, ``notes``, ``head_motion``, ``audio`` (``audio/say/<id>``, or None
        without speech), and ``say``: ``id``, ``text``, ``method``, ``labels``, ``units``
        (the unit per target phone), ``corpus_frames`` (the corpus frame of each output
        frame), ``target`` (the planned phones: ``phone``, ``start``, ``end`` seconds)
        and ``seconds`` (``target``, ``plan``).  No ``pivot_mm`` (the server adds
        it from the frames it encodes).
    """
    render = render or RenderParams()
    p, n = utt.plan, utt.n_frames
    rows = p.rows
    unit = [r["unit"] for r in rows]
    jump = [r["jump"] for r in rows]
    found, costs = joins(unit, jump, synth.planner.units.session, synth.planner.prob_at)
    notes = [f"target phone {pos} /{want}/ is not in the corpus: used /{used}/"
             for pos, want, used in p.substitutions]
    if utt.audio is None:
        notes.append("dictionary durations: no audio")
    return {
        "n_frames": n, "fps": p.fps, "frame_url": f"frame/say/{utt.id}/", "first": 0,
        "rows": {"session": [r["session"] for r in rows],
                 "source_frame": [r["source_frame"] for r in rows],
                 "phone": [r["target_phone"] for r in rows], "unit": unit, "jump": jump},
        "unit_starts": [0] + [k for k in range(1, n) if unit[k] != unit[k - 1]],
        "joins": found, "costs": {str(k): v for k, v in costs.items()}, "notes": notes,
        "head_motion": head_motion(n, p.fps, 0, render.head_motion_deg).round(6).tolist(),
        "head_translation": None,
        "audio": {"url": f"audio/say/{utt.id}", "offset": 0.0} if utt.audio else None,
        "reference": None,
        "say": {"id": utt.id, "text": utt.text, "method": utt.method,
                "labels": utt.provenance.get("labels"), "units": [int(u) for u in p.path],
                "corpus_frames": [int(f) for f in p.source],
                "target": {"phone": [str(x) for x in utt.target.phone],
                           "start": [float(x) for x in utt.target.start],
                           "end": [float(x) for x in utt.target.end]},
                "seconds": {k: round(v, 6) for k, v in utt.seconds.items()}},
    }


class Speaker:
    """A viewer's text-to-face synthesis of one corpus version.

    Parameters
    ----------
    corpus : path-like
    version : str
        The version the viewer shows.
    dictionary : path-like, optional
        User pronunciations before CMUdict.
    stabilise : bool
        Play frames head-stabilised (as ``vss synthesize`` writes them).
    """

    def __init__(self, corpus, version: str, *, dictionary=None, stabilise: bool = True):
        self.corpus, self.version = Path(corpus), version
        self.dictionary, self.stabilise = dictionary, stabilise
        self._lock = threading.Lock()
        self._loader: threading.Thread | None = None
        self._synth: WarmSynthesizer | None = None
        self._error: BaseException | None = None
        self._tmp: Path | None = None
        self._closed = False
        self.seconds: dict = {}

    def describe(self) -> dict:
        """What the page needs to offer "Say:" (JSON-ready): ``available``,
        ``max_chars``, ``methods``, ``version``, ``ready`` (loaded) and ``tts_error`` (why
        speech cannot be made, once the warm-up found it; else None)."""
        synth = self._synth
        return {"available": True, "max_chars": MAX_TEXT_CHARS, "methods": list(METHODS),
                "version": self.version, "ready": synth is not None,
                "tts_error": synth.tts_error if synth is not None else None}

    # -- loading ----------------------------------------------------------------------
    def _load(self) -> None:
        t0 = time.perf_counter()
        try:
            tmp = Path(tempfile.mkdtemp(prefix="vss-say-"))
            with self._lock:
                if self._closed:
                    tmp.rmdir()
                    return
                self._tmp = tmp
            synth = WarmSynthesizer(self.corpus, self.version, workdir=tmp,
                                    stabilise=self.stabilise, dictionary=self.dictionary,
                                    keep=KEEP)
        except BaseException as err:  # kept, and raised by every request
            self._error = err
            return
        with self._lock:
            closed = self._closed
            if not closed:
                self._synth = synth
                self.seconds = dict(synth.seconds) | {"ready": time.perf_counter() - t0}
        if closed:
            synth.close()

    def warm_up(self) -> None:
        """Start loading in the background (idempotent)."""
        with self._lock:
            if self._loader is None and not self._closed:
                self._loader = threading.Thread(target=self._load, daemon=True,
                                                name="vss-say-load")
                self._loader.start()

    def synthesizer(self) -> WarmSynthesizer:
        """The loaded synthesizer (loading it now, or waiting for :meth:`warm_up`).

        Raises
        ------
        SynthesisInputError
            The speaker is closed.
        CorpusError, ...
            Whatever loading raised (every call raises it again).
        """
        self.warm_up()
        loader = self._loader
        if loader is None:
            raise SynthesisInputError(f"{self.corpus}: the viewer is shutting down")
        loader.join()
        if self._error is not None:
            raise self._error
        if self._synth is None:
            raise SynthesisInputError(f"{self.corpus}: the viewer is shutting down")
        return self._synth

    # -- requests ---------------------------------------------------------------------
    def say(self, body: bytes) -> tuple[Utterance, dict]:
        """Make the utterance a request body asks for; returns it and its clip.

        Raises
        ------
        ViewerInputError
            A malformed body (:func:`parse_request`).
        SynthesisInputError, PronunciationError, AlignmentError, TTSError,
        SynthesisBusyError
            From :meth:`WarmSynthesizer.say`.
        """
        req = parse_request(body)
        synth = self.synthesizer()
        utt = synth.say(**req)
        return utt, utterance_clip(utt, synth)

    def corpus_frame(self, uid: int, k: int) -> int:
        """The corpus frame output frame ``k`` of utterance ``uid`` plays.

        Raises
        ------
        ViewerInputError
            No such utterance kept, or ``k`` out of range.
        """
        try:
            utt = self.synthesizer().utterance(uid)
        except SynthesisInputError as err:
            raise ViewerInputError(str(err)) from None
        if not 0 <= k < utt.n_frames:
            raise ViewerInputError(f"utterance {uid}: frame {k} out of range; expected "
                                   f"0..{utt.n_frames - 1}")
        return int(utt.plan.source[k])

    def audio_path(self, uid: int) -> Path | None:
        """The generated speech of utterance ``uid`` (None: made without speech)."""
        try:
            return self.synthesizer().utterance(uid).audio
        except SynthesisInputError as err:
            raise ViewerInputError(str(err)) from None

    def close(self) -> None:
        """Release the version and remove the temporary folder (idempotent; waits for a
        load under way)."""
        with self._lock:
            self._closed = True
            loader = self._loader
        if loader is not None:
            loader.join()
        with self._lock:
            synth, self._synth = self._synth, None
            tmp, self._tmp = self._tmp, None
        if synth is not None:
            synth.close()
        if tmp is not None:
            import shutil

            shutil.rmtree(tmp, ignore_errors=True)
