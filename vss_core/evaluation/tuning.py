"""Choosing the context target cost's weight by leave-one-sentence-out resynthesis.

The build resynthesises up to ``k`` captured sentences, each from the rest of the
corpus with its own phone timing, for every weight of a grid, and measures how close
the played frames come to the captured ones in the similarity metric (the mean
distance between played and captured frame; the metric is computed on head-stabilised
frames, so it measures the face, not the head).  It keeps the *smallest* weight whose
mean error is within one standard error of the best (the one-standard-error rule of
cross-validation): the metric's own space rewards ever larger weights by ever smaller
margins, which on the synthetic rig's true mouth state stopped paying around the
rule's choice.  Only planning runs --
no frame is read -- so the whole search takes seconds even on a large corpus.  The
chosen weight and the table behind it are recorded in the version's attributes
(``selection``).
"""

from __future__ import annotations

import time

import numpy as np

from ..synthesis.planning import Planner
from .sentences import find_sentences, read_intervals, sentence_target, spread_pick

__all__ = ["WEIGHTS", "tune_context_weight"]

WEIGHTS = (0.0, 0.25, 0.5, 1.0, 2.0, 4.0, 8.0)
"""The grid of context weights the build tries (0: the paper's transition-only search)."""


def tune_context_weight(planner: Planner, *, weights=WEIGHTS, k: int = 40,
                        min_pause_s: float = 0.25) -> dict:
    """Leave-one-sentence-out choice of the context weight.

    Parameters
    ----------
    planner : Planner
        On the version being built (:meth:`Planner.from_groups`) or a published one.
    weights : sequence of float
    k : int
        Sentences resynthesised (evenly spread over the corpus's sentences).
    min_pause_s : float
        Shortest silence between sentences.

    Returns
    -------
    dict
        ``context_weight`` (the chosen weight), ``best_weight`` (the lowest mean error),
        ``errors`` (``[[weight, mean error, standard error], ...]``), ``sentences`` (how
        many were resynthesised) and ``seconds``.  With fewer than two sentences nothing
        can be left out: the weight is 1 and ``sentences`` is 0.
    """
    t0 = time.perf_counter()
    snap = planner.attrs
    ivs = read_intervals(planner.corpus, snap["n_intervals"])
    chosen = spread_pick(find_sentences(snap, ivs, min_pause_s), k)
    if len(chosen) < 2:
        return {"context_weight": 1.0, "errors": [], "sentences": 0,
                "seconds": time.perf_counter() - t0}
    errs = {float(w): [] for w in weights}
    y = planner.y
    for s in chosen:
        target = sentence_target(s, ivs)
        lo, hi = s.frame0, s.frame0 + s.n_frames
        for w in errs:
            p = planner.plan(target, "viterbi", exclude_frames=[(lo, hi)], context_weight=w,
                             warn=False)
            n = min(len(p.source), s.n_frames)
            errs[w].append(float(np.linalg.norm(y[p.source[:n]] - y[lo:lo + n], axis=1).mean()))
    mean = {w: float(np.mean(v)) for w, v in errs.items()}
    se = {w: float(np.std(v, ddof=1) / np.sqrt(len(v))) for w, v in errs.items()}
    best = min(mean, key=lambda w: (round(mean[w], 12), w))
    chosen_w = min(w for w in mean if mean[w] <= mean[best] + se[best])
    return {"context_weight": chosen_w, "best_weight": best,
            "errors": [[w, mean[w], se[w]] for w in mean],
            "sentences": len(chosen), "seconds": time.perf_counter() - t0}
