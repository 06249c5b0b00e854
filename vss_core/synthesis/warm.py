"""Warm synthesis: text in, a planned utterance out, from one corpus version held open.

``vss synthesize --text`` is a fresh process every time: it loads the unit graph, the
context model and the frame coordinates, compiles the selection kernel, plans, and
writes files.  A long-lived process (the viewer's server, a Prefect worker) pays
that once: :class:`WarmSynthesizer` opens one version (a :class:`Planner` holding
everything a plan reads -- ``hold=True`` -- and the version's :class:`PlaybackFrames`,
under a read lease so no cleanup removes the version meanwhile), warms the planner
with one short plan (compiling the selection kernel), and then turns each text
into an :class:`Utterance` -- the target (eSpeak NG speech aligned, or dictionary
durations: :func:`~vss_core.synthesis.targets.prepare_target`) and the plan
(selection + timing: :meth:`Planner.plan`) -- timing both.  Frames are not written
anywhere: the caller reads them as it plays them (:meth:`WarmSynthesizer.frame`, the
stabilised frame of a corpus frame, as ``vss synthesize`` writes it).

Nothing is written into the corpus.  The generated speech of an utterance lives in
``<workdir>/u<id>/tts.wav``; the last ``keep`` utterances are kept (older ones and
their folders are dropped), and :meth:`WarmSynthesizer.close` removes the work
folder.  One utterance is made at a time: a call while another runs raises
:class:`~vss_core.errors.SynthesisBusyError` at once (never queued behind it).
"""

from __future__ import annotations

import shutil
import threading
import time
from collections import OrderedDict
from contextlib import ExitStack
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..capture.labels import PhoneIntervals
from ..corpus.versions import lease_version
from ..errors import SpeechInputError, SynthesisBusyError, SynthesisInputError, TTSError
from .planning import METHODS, Plan, Planner
from .playback import PlaybackFrames
from .targets import prepare_target

__all__ = ["MAX_TEXT_CHARS", "Utterance", "WarmSynthesizer", "WARM_TEXT", "check_text"]

MAX_TEXT_CHARS = 400
"""Longest text one utterance may be (about 30 s of speech: a 5-second sentence is
about 70 characters); longer text is refused, not cut."""

WARM_TEXT = "hello there, how are you today"
"""What the warm-up says: planned with dictionary durations (loads the selection
tables and the context model, compiles the selection kernel), and spoken and aligned
once (loads eSpeak NG and the aligner's models)."""


@dataclass(frozen=True)
class Utterance:
    """One planned text.

    Attributes
    ----------
    id : int
        1, 2, ... in order of making.
    text : str
    method : str
    tts : bool
        Whether the target came from speech (eSpeak NG, aligned) or the dictionary.
    target : PhoneIntervals
    plan : Plan
        ``plan.source`` ``(N,) int64``: the corpus frame shown at each output frame;
        ``plan.rows``: the ``manifest.csv`` rows.
    audio : Path or None
        The generated speech (a WAV file in the work folder), None without TTS.
    provenance : dict
        :func:`~vss_core.synthesis.targets.prepare_target`'s: how the labels were made.
    seconds : dict of str to float
        Wall time of ``target`` (text -> phones with timings) and ``plan`` (selection
        + timing).
    """

    id: int
    text: str
    method: str
    tts: bool
    target: PhoneIntervals
    plan: Plan
    audio: Path | None
    provenance: dict = field(default_factory=dict)
    seconds: dict = field(default_factory=dict)

    @property
    def n_frames(self) -> int:
        return len(self.plan.source)


def check_text(text, max_chars: int = MAX_TEXT_CHARS) -> str:
    """The text of a request, stripped; refuses what cannot be said.

    Raises
    ------
    SynthesisInputError
        Not a string, blank, or longer than ``max_chars`` characters.
    """
    if not isinstance(text, str):
        raise SynthesisInputError(f"text is {type(text).__name__} {text!r}; expected a "
                                  "string of words")
    said = " ".join(text.split())
    if not said:
        raise SynthesisInputError("text is empty; expected words to say")
    if len(said) > max_chars:
        raise SynthesisInputError(f"text is {len(said)} characters long; expected at most "
                                  f"{max_chars} (about 30 s of speech)")
    return said


class WarmSynthesizer:
    """Plans utterances from one corpus version, everything loaded once.

    Parameters
    ----------
    corpus : path-like
        A built corpus.
    version : str, optional
        Default: the current one (resolved once, then leased until :meth:`close`).
    workdir : path-like
        A folder of this synthesizer's own for the generated speech (created; removed
        by :meth:`close`).
    stabilise : bool
        Frames as ``vss synthesize`` writes them (head-stabilised) or as captured.
    dictionary : path-like, optional
        User pronunciations before CMUdict (``WORD PH1 PH2 ...``, ARPAbet).
    keep : int
        Utterances kept (with their audio); the oldest goes when a new one is made.
    max_chars : int
        Longest text accepted.
    warm : bool
        Say :data:`WARM_TEXT` once now, so the first request pays no first-use cost.

    Attributes
    ----------
    version : str
    planner : Planner
    frames : PlaybackFrames
    seconds : dict of str to float
        ``load`` (planner and frames) and ``warm`` (the warm-up), wall time.
    tts_error : str or None
        Why speech cannot be made here (eSpeak NG missing, ...), found by the warm-up;
        None when it worked or was not tried.

    Raises
    ------
    CorpusError, CorpusVersionError
        Unbuilt corpus, or no such version.
    PronunciationError
        A bad ``dictionary`` file.
    """

    def __init__(self, corpus, version: str | None = None, *, workdir, stabilise: bool = True,
                 dictionary=None, keep: int = 4, max_chars: int = MAX_TEXT_CHARS,
                 warm: bool = True):
        from ..speech.text import Lexicon

        self.corpus = Path(corpus).resolve()
        self.dictionary = Path(dictionary) if dictionary is not None else None
        if self.dictionary is not None:
            Lexicon.from_file(self.dictionary)  # a bad file is an error now, not per request
        self.keep, self.max_chars = int(keep), int(max_chars)
        self._stack = ExitStack()
        try:
            self.version = self._stack.enter_context(lease_version(self.corpus, version))
            t0 = time.perf_counter()
            self.planner = Planner(self.corpus, self.version, hold=True)
            self.frames = PlaybackFrames(self.corpus, self.version, stabilise=stabilise)
            self.fps = float(self.planner.attrs["fps"])
            self.workdir = Path(workdir)
            self.workdir.mkdir(parents=True, exist_ok=True)
            self.seconds = {"load": time.perf_counter() - t0}
            self.tts_error = None
            if warm:
                self._warm_up()
        except BaseException:
            self._stack.close()
            raise
        self._busy = threading.Lock()
        self._frame_lock = threading.Lock()  # the fetcher's chunk cache has one reader
        self._made: OrderedDict[int, Utterance] = OrderedDict()
        self._next = 1
        self._closed = False

    def _warm_up(self) -> None:
        t1 = time.perf_counter()
        _, target, _, _ = prepare_target(self.corpus, version=self.version, text=WARM_TEXT,
                                         tts=False)
        self.planner.plan(target, "viterbi", warn=False)
        folder = self.workdir / "warm"
        folder.mkdir(exist_ok=True)
        try:
            prepare_target(self.corpus, version=self.version, text=WARM_TEXT, tts=True,
                           tts_dir=folder)
        except TTSError as err:  # no speech here: each request will say so again
            self.tts_error = str(err)
        except SpeechInputError:  # this text did not align: no reason to refuse others
            pass
        finally:
            shutil.rmtree(folder, ignore_errors=True)
        self.seconds["warm"] = time.perf_counter() - t1

    # -- utterances -------------------------------------------------------------------
    def say(self, text, *, tts: bool = True, method: str = "viterbi",
            seed: int = 0) -> Utterance:
        """Make the target of ``text`` and plan it.

        Parameters
        ----------
        text : str
            Plain English (numbers are spoken; at most ``max_chars`` characters).
        tts : bool
            Speak it with eSpeak NG and align the speech (the utterance has audio), or
            take dictionary pronunciations with the corpus's mean phone durations.
        method : {"viterbi", "paper", "greedy", "random"}
        seed : int
            For ``"random"``.

        Returns
        -------
        Utterance

        Raises
        ------
        SynthesisInputError
            Bad text or method (see :func:`check_text`), or the synthesizer is closed.
        PronunciationError
            Words no dictionary has (all named), or an unspeakable token.
        AlignmentError, TTSError
            The speech could not be made or aligned.
        SynthesisBusyError
            Another utterance is being made.
        """
        said = check_text(text, self.max_chars)
        if not isinstance(method, str) or method not in METHODS:
            raise SynthesisInputError(f"method is {method!r}; expected one of {METHODS}")
        if not isinstance(tts, bool):
            raise SynthesisInputError(f"tts is {tts!r}; expected true or false")
        if not self._busy.acquire(blocking=False):
            raise SynthesisBusyError("another utterance is being synthesised; expected one "
                                     "request at a time (send it again when that one is done)")
        try:
            if self._closed:
                raise SynthesisInputError(f"{self.corpus}: the synthesizer is closed")
            uid = self._next
            folder = self.workdir / f"u{uid}"
            t0 = time.perf_counter()
            try:
                if tts:
                    folder.mkdir(parents=True, exist_ok=True)
                _, target, info, prov = prepare_target(
                    self.corpus, version=self.version, text=said, tts=tts,
                    dictionary=self.dictionary, tts_dir=folder if tts else None)
                t1 = time.perf_counter()
                plan = self.planner.plan(target, method, seed=seed, warn=False)
                t2 = time.perf_counter()
            except BaseException:
                shutil.rmtree(folder, ignore_errors=True)
                raise
            utt = Utterance(id=uid, text=said, method=method, tts=tts, target=target,
                            plan=plan, audio=Path(info["path"]) if info else None,
                            provenance=prov, seconds={"target": t1 - t0, "plan": t2 - t1})
            self._next += 1
            self._made[uid] = utt
            while len(self._made) > self.keep:
                old, _ = self._made.popitem(last=False)
                shutil.rmtree(self.workdir / f"u{old}", ignore_errors=True)
            return utt
        finally:
            self._busy.release()

    def utterance(self, uid: int) -> Utterance:
        """A kept utterance.

        Raises
        ------
        SynthesisInputError
            No such utterance (never made, or dropped for a newer one).
        """
        utt = self._made.get(uid) if isinstance(uid, int) else None
        if utt is None:
            kept = list(self._made)
            raise SynthesisInputError(f"utterance {uid!r} is not kept; expected one of {kept} "
                                      f"(the last {self.keep} made)")
        return utt

    # -- frames -----------------------------------------------------------------------
    def frame(self, f: int) -> tuple[np.ndarray, np.ndarray]:
        """Corpus frame ``f`` as played: depth ``(H, W) float32`` and texture
        ``(TH, TW, 3)`` (float32 when stabilised), as ``vss synthesize`` writes it.

        Raises
        ------
        SynthesisInputError
            ``f`` outside the version.
        """
        n = int(self.planner.attrs["n_frames"])
        if isinstance(f, bool) or not isinstance(f, int | np.integer) or not 0 <= f < n:
            raise SynthesisInputError(f"{self.corpus}: corpus frame {f!r} out of range; "
                                      f"expected 0..{n - 1} (version {self.version})")
        with self._frame_lock:
            return self.frames(int(f))

    # -- lifetime ---------------------------------------------------------------------
    def close(self) -> None:
        """Drop the utterances, remove the work folder, release the version (idempotent;
        waits for an utterance being made)."""
        with self._busy:
            if self._closed:
                return
            self._closed = True
            self._made.clear()
            shutil.rmtree(self.workdir, ignore_errors=True)
            self._stack.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
