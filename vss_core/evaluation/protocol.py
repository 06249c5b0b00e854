"""The held-out protocol shared by the build's tuning, ``vss evaluate`` and the benches.

A corpus is split into a *tuning* part and a *test* part by session: every
``test_every``-th session (the 3rd, 6th, ...) is test.  A corpus of fewer than
``test_every`` sessions is split by sentence instead (every ``test_every``-th
sentence, its frames with it), so no sentence is ever in both parts.

* Tuning (the build): folds of tuning sentences -- one per tuning session, or one per
  sentence when there is a single tuning session -- are resynthesised with the test
  part *and* the fold excluded; the planner fits every model selection uses (class
  statistics, the trajectory predictor) on the frames it may use, so nothing computed
  from a fold's frames reaches the fold's own selection.
* Test (evaluation): each test sentence is synthesised from the tuning part alone,
  with the weights the build chose on the same split (recorded in the version's
  ``selection`` attributes).

Figures are per-utterance ratios to random selection, summarised by their mean with a
seeded percentile-bootstrap 95 % interval, and by the paired per-utterance difference
to greedy tiling with its interval (:func:`bootstrap_mean`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .sentences import find_sentences

__all__ = ["Split", "make_split", "tuning_folds", "bootstrap_mean", "BOOTSTRAP"]

BOOTSTRAP = 4000  # resamples of the percentile bootstrap


@dataclass(frozen=True)
class Split:
    """A tuning/test split of a corpus version.

    Attributes
    ----------
    rule : str
        ``"session"`` or ``"sentence"``.
    test_every : int
    test_sessions, tuning_sessions : tuple of str
        Session names (``"sentence"`` rule: all sessions are in both lists' sense of
        holding sentences; ``test_sessions`` is then empty).
    test : tuple of Sentence
    tuning : tuple of Sentence
    test_frames : tuple of (int, int)
        Corpus frame ranges (half-open) of the test part: what tuning and test
        synthesis exclude.
    """

    rule: str
    test_every: int
    test_sessions: tuple
    tuning_sessions: tuple
    test: tuple
    tuning: tuple
    test_frames: tuple

    def to_dict(self) -> dict:
        """JSON record of the split (for reports and the version's attributes)."""
        return {"rule": self.rule, "test_every": self.test_every,
                "test_sessions": list(self.test_sessions),
                "tuning_sessions": list(self.tuning_sessions),
                "test_sentences": len(self.test), "tuning_sentences": len(self.tuning),
                "test_frames": [list(r) for r in self.test_frames],
                "test_sentence_starts": [[s.name, round(s.start, 4)] for s in self.test]}

    def is_test_frame(self, n_frames: int) -> np.ndarray:
        """(n_frames,) bool: frames of the test part."""
        out = np.zeros(int(n_frames), dtype=bool)
        for lo, hi in self.test_frames:
            out[lo:hi] = True
        return out


def make_split(snapshot: dict, intervals, *, test_every: int = 3,
               min_pause_s: float = 0.25) -> Split:
    """Split a corpus version into tuning and test parts.

    Parameters
    ----------
    snapshot : dict
        Version attributes (``sessions``, ``fps``).
    intervals : tuple
        The interval table (:func:`~vss_core.evaluation.sentences.read_intervals`).
    test_every : int
        Every ``test_every``-th session (1-based: ``test_every``, ``2 test_every``, ..)
        is test; with fewer sessions than that, every ``test_every``-th sentence.
    min_pause_s : float
        Shortest silence between sentences.

    Returns
    -------
    Split
    """
    if isinstance(test_every, bool) or not isinstance(test_every, int) or test_every < 2:
        raise ValueError(f"test_every is {test_every!r}; expected an integer >= 2")
    sentences = find_sentences(snapshot, intervals, min_pause_s)
    names = [s["name"] for s in snapshot["sessions"]]
    if len(names) >= test_every:
        test_s = tuple(n for i, n in enumerate(names) if (i + 1) % test_every == 0)
        tune_s = tuple(n for n in names if n not in test_s)
        frames = tuple((int(s["frame_start"]), int(s["frame_start"]) + int(s["n_frames"]))
                       for s in snapshot["sessions"] if s["name"] in test_s)
        test = tuple(s for s in sentences if s.name in test_s)
        tune = tuple(s for s in sentences if s.name not in test_s)
        return Split("session", test_every, test_s, tune_s, test, tune, frames)
    test = tuple(s for i, s in enumerate(sentences) if (i + 1) % test_every == 0)
    tune = tuple(s for i, s in enumerate(sentences) if (i + 1) % test_every != 0)
    frames = tuple((s.frame0, s.frame0 + s.n_frames) for s in test)
    return Split("sentence", test_every, (), tuple(names), test, tune, frames)


def tuning_folds(split: Split, snapshot: dict, k: int | None = None) -> list:
    """Folds of the tuning part: ``[(sentences, exclude_frames), ...]``.

    One fold per tuning session (its whole frame range excluded with the test part)
    when there are at least two tuning sessions with sentences; otherwise one per
    tuning sentence (its own frames excluded).  ``k`` caps the sentences resynthesised
    (evenly spread over the tuning sentences, fold membership kept).

    Returns
    -------
    list of (list of Sentence, list of (int, int))
    """
    chosen = list(split.tuning)
    if k is not None and len(chosen) > k:
        idx = np.unique(np.linspace(0, len(chosen) - 1, k).round().astype(int))
        chosen = [chosen[i] for i in idx]
    by_session: dict = {}
    for s in chosen:
        by_session.setdefault(s.name, []).append(s)
    test = list(split.test_frames)
    if len(by_session) >= 2:
        rec = {s["name"]: s for s in snapshot["sessions"]}
        out = []
        for name, ss in by_session.items():
            r = rec[name]
            lo = int(r["frame_start"])
            out.append((ss, test + [(lo, lo + int(r["n_frames"]))]))
        return out
    return [([s], test + [(s.frame0, s.frame0 + s.n_frames)]) for s in chosen]


def bootstrap_mean(values, *, seed: int = 0, n: int = BOOTSTRAP, level: float = 0.95) -> dict:
    """Mean of per-utterance values with a percentile-bootstrap interval.

    Parameters
    ----------
    values : (N,) float
        One value per utterance (NaNs dropped).
    seed : int
        Of the resampling.
    n : int
        Resamples.
    level : float

    Returns
    -------
    dict
        ``mean``, ``lo``, ``hi`` (the interval) and ``n`` (utterances).
    """
    v = np.asarray(values, dtype=np.float64)
    v = v[np.isfinite(v)]
    if not len(v):
        return {"mean": float("nan"), "lo": float("nan"), "hi": float("nan"), "n": 0}
    rng = np.random.default_rng(seed)
    means = v[rng.integers(0, len(v), size=(n, len(v)))].mean(axis=1)
    a = (1 - level) / 2
    lo, hi = np.quantile(means, [a, 1 - a])
    return {"mean": float(v.mean()), "lo": float(lo), "hi": float(hi), "n": int(len(v))}

