"""The viewer's access to a corpus version: sessions, sentences and units to browse,
and any frame range of one session as a playable clip.

One version is resolved when the viewer starts (``--version``, default the current
one) and everything is read from it: its snapshot (sessions, ``n_frames``, ``fps``),
its unit table (:func:`vss_core.graph.store.read_units`) and the sentences
(:func:`vss_core.evaluation.evaluate.find_sentences`).  A corpus never built can still
be browsed by session and sentence (its committed state), without units.  Frames come
through one :class:`vss_core.corpus.frames.FrameFetcher` (whole zarr chunks, a few
kept), so memory does not depend on the corpus size; the per-frame phone of a clip is
read for the clip's frames only.  A session's audio is ``<source>/audio.wav`` of its
record, when that file exists.
"""

from __future__ import annotations

import threading
from pathlib import Path

import numpy as np
import zarr

from ..capture.phones import SILENCE
from ..corpus.frames import FrameFetcher
from ..corpus.store import no_consolidated_warning, read_corpus_attrs
from ..corpus.versions import current_version, open_stage, version_attrs
from ..errors import ViewerInputError
from ..evaluation.sentences import find_sentences
from ..graph.store import read_units
from ..params import RenderParams
from .synthesis import geometry

__all__ = ["CorpusSource", "MAX_CLIP_FRAMES"]

MAX_CLIP_FRAMES = 25 * 60 * 20
"""Longest clip served in one piece (its timeline is one JSON answer)."""


class CorpusSource:
    """A corpus version, browsed on demand.

    Parameters
    ----------
    corpus : path-like
    version : str, optional
        Default: the current version; a corpus never built is browsed as committed
        (no units).
    cache : int
        Zarr chunks of frames kept (:class:`FrameFetcher`).

    Raises
    ------
    CorpusError, CorpusVersionError
        Not a corpus, or no such version (the message lists the available ones).
    """

    kind = "corpus"
    render = RenderParams()  #: how the page draws frames (the preview's defaults)

    def __init__(self, corpus, version: str | None = None, *, cache: int = 3):
        self.corpus = Path(corpus).resolve()
        root_attrs = read_corpus_attrs(self.corpus)
        self.version = version or current_version(self.corpus)
        self.snapshot = version_attrs(self.corpus, self.version) if self.version else root_attrs
        self.n_frames = int(self.snapshot["n_frames"])
        self.fps = float(self.snapshot["fps"])
        self.sessions = list(self.snapshot["sessions"])
        with no_consolidated_warning():
            self._root = zarr.open_group(str(self.corpus), mode="r", use_consolidated=False)
        m = int(self.snapshot["n_intervals"])
        r = self._root
        self.intervals = (np.asarray(r["interval_session"][:m], dtype=object),
                          np.asarray(r["interval_start"][:m], dtype=np.float64),
                          np.asarray(r["interval_end"][:m], dtype=np.float64),
                          np.asarray(r["interval_phone"][:m], dtype=object))
        self.sentences = find_sentences(self.snapshot, self.intervals)
        self.units = read_units(open_stage(self.corpus, "graph", self.version)) \
            if self.version else None
        self._fetch = FrameFetcher(self.corpus, cache=cache)
        self._lock = threading.Lock()
        self.depth_shape = tuple(self._fetch.depth.shape[1:])
        self.texture_shape = tuple(self._fetch.texture.shape[1:3])

    def signature(self) -> tuple:
        """A corpus version never changes once published."""
        return (self.version,)

    # -- frames -----------------------------------------------------------------------
    def _check_frame(self, f) -> int:
        if isinstance(f, bool) or not isinstance(f, int | np.integer) or \
                not 0 <= f < self.n_frames:
            raise ViewerInputError(f"{self.corpus}: corpus frame {f!r} out of range; expected "
                                   f"0..{self.n_frames - 1} (version {self.version})")
        return int(f)

    def read(self, f: int) -> tuple[np.ndarray, np.ndarray]:
        """Depth ``(H, W) float32`` and texture ``(TH, TW, 3)`` of corpus frame ``f``."""
        f = self._check_frame(f)
        with self._lock:  # the fetcher's chunk cache is not thread-safe
            return self._fetch(f)

    def session_of(self, f: int) -> int:
        """Index of the session holding corpus frame ``f``."""
        f = self._check_frame(f)
        for i, s in enumerate(self.sessions):
            if s["frame_start"] <= f < s["frame_start"] + s["n_frames"]:
                return i
        raise ViewerInputError(f"{self.corpus}: corpus frame {f} is in no session")

    def audio_path(self, session: int) -> Path | None:
        """``<source>/audio.wav`` of a session's record, when it exists."""
        if isinstance(session, bool) or not isinstance(session, int) or \
                not 0 <= session < len(self.sessions):
            raise ViewerInputError(f"{self.corpus}: session {session!r} out of range; "
                                   f"expected 0..{len(self.sessions) - 1}")
        src = self.sessions[session].get("source")
        wav = Path(src) / "audio.wav" if src else None
        return wav if wav is not None and wav.is_file() else None

    # -- the page's data --------------------------------------------------------------
    def describe(self) -> dict:
        """The page's ``/api/info``: geometry and the lists to browse (JSON-ready)."""
        sess = [{"index": i, "name": s["name"], "first": int(s["frame_start"]),
                 "n_frames": int(s["n_frames"]), "audio": self.audio_path(i) is not None}
                for i, s in enumerate(self.sessions)]
        ivs_phone = self.intervals[3]
        sentences = [{"session": s.session, "name": s.name, "first": s.frame0,
                      "n_frames": s.n_frames, "start_s": round(s.start, 4),
                      "phones": " ".join(str(p) for p in ivs_phone[s.i0:s.i1 + 1]
                                         if p != SILENCE)}
                     for s in self.sentences]
        units = None
        if self.units is not None:
            u = self.units
            units = {"phone": [str(x) for x in u.phone], "session": u.session.tolist(),
                     "start": u.start.tolist(), "centre": u.centre.tolist(),
                     "end": u.end.tolist()}
        return {"kind": self.kind, "title": self.corpus.name, "path": str(self.corpus),
                "version": self.version, "n_frames": self.n_frames, "fps": self.fps,
                "geometry": geometry(self.render, self.depth_shape, self.texture_shape),
                "sessions": sess, "sentences": sentences, "units": units,
                "notes": [] if self.version else
                ["corpus never built: no units (run 'vss build' for them)"]}

    def clip(self, first: int, stop: int) -> dict:
        """Corpus frames ``first .. stop - 1`` (one session) as a playable clip.

        Raises
        ------
        ViewerInputError
            An empty range, one outside the version or across sessions, or one longer
            than :data:`MAX_CLIP_FRAMES`.
        """
        if isinstance(stop, bool) or not isinstance(stop, int) or stop <= first:
            raise ViewerInputError(f"{self.corpus}: clip [{first!r}, {stop!r}) is empty; "
                                   "expected first < stop")
        k = self.session_of(first)
        s = self.sessions[k]
        s0, s1 = int(s["frame_start"]), int(s["frame_start"]) + int(s["n_frames"])
        if stop > s1:
            raise ViewerInputError(f"{self.corpus}: clip [{first}, {stop}) leaves session "
                                   f"{s['name']!r} (frames {s0}..{s1 - 1}); expected a range "
                                   "inside one session")
        if stop - first > MAX_CLIP_FRAMES:
            raise ViewerInputError(f"{self.corpus}: clip of {stop - first} frames; expected "
                                   f"at most {MAX_CLIP_FRAMES}")
        phone = [str(p) for p in self._root["phone"][first:stop]]
        unit_starts = []
        if self.units is not None:
            u = self.units
            inside = (u.session == k) & (u.start >= first) & (u.start < stop)
            unit_starts = sorted({int(f) - first for f in u.start[inside]})
        pivot = 0.0
        for f in range(first, min(stop, first + 50)):
            d = self.read(f)[0]
            if np.isfinite(d).any():
                pivot = float(np.nanmedian(d))
                break
        n = stop - first
        audio = self.audio_path(k)
        return {
            "n_frames": n, "fps": self.fps, "frame_url": "frame/corpus/", "first": first,
            "pivot_mm": pivot,
            "rows": {"session": [s["name"]] * n,
                     "source_frame": list(range(first - s0, stop - s0)),
                     "phone": phone, "unit": None, "jump": [0] * n},
            "unit_starts": unit_starts, "joins": [], "costs": {}, "notes": [], "head_motion": None, "head_translation": None,
            "audio": {"url": f"audio/session/{k}", "offset": (first - s0) / self.fps}
            if audio else None,
            "reference": None,
        }
