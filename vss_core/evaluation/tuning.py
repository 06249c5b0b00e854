"""Choosing selection's target cost and its weight on the tuning split.

The corpus is split into tuning and test parts (:mod:`vss_core.evaluation.protocol`);
the test part is never resynthesised here and no unit or frame of it is used.  The
tuning sentences are resynthesised fold by fold (a fold -- a tuning session, or a
sentence -- is excluded together with the test part, and the planner fits the class
statistics and the trajectory predictor without it), with their own phone timing, for
every candidate: the context cost at each of ``weights`` (0: the paper's
transition-only search) and the trajectory cost at each of ``trajectory_weights``.
The error of a resynthesis is the mean distance between played and captured frame in
the similarity space (computed on head-stabilised frames: the face, not the head), under
the mouth-region metric when the planner has one (:mod:`vss_core.graph.mouth`: what a
viewer sees); no ground truth is needed, so real corpora tune the same way.

Per cost the *smallest* weight whose mean error is within one standard error of that
cost's best is kept (the one-standard-error rule); the default cost is the one whose
kept weight has the lower mean error.  Only planning runs -- no frame is read.  The
choice, the split and the tables behind it are recorded in the version's attributes
(``selection``).
"""

from __future__ import annotations

import time

import numpy as np

from ..params import SelectionParams
from ..synthesis.planning import Planner
from .protocol import make_split, tuning_folds
from .sentences import read_intervals, sentence_target

__all__ = ["WEIGHTS", "tune_selection", "tune_context_weight"]

WEIGHTS = SelectionParams().weights
"""The grid of context weights the build tries (0: the paper's transition-only search)."""


def _one_se(errs: dict) -> tuple[float, float, dict, dict]:
    mean = {w: float(np.mean(v)) for w, v in errs.items()}
    se = {w: float(np.std(v, ddof=1) / np.sqrt(len(v))) if len(v) > 1 else 0.0
          for w, v in errs.items()}
    best = min(mean, key=lambda w: (round(mean[w], 12), w))
    chosen = min(w for w in mean if mean[w] <= mean[best] + se[best])
    return chosen, best, mean, se


def tune_selection(planner: Planner, params: SelectionParams | None = None, *,
                   min_pause_s: float = 0.25) -> dict:
    """Choose the target cost and its weight on the tuning split.

    Parameters
    ----------
    planner : Planner
        On the version being built (:meth:`Planner.from_groups`) or a published one.
    params : SelectionParams, optional
        Grids, ``test_every``, ``tune_sentences``; a given ``target_cost`` /
        ``context_weight`` / ``trajectory_weight`` is kept as given.
    min_pause_s : float
        Shortest silence between sentences.

    Returns
    -------
    dict
        ``target_cost``, ``context_weight``, ``trajectory_weight`` (the choice),
        ``best_weight`` (the context weight of lowest mean error), ``errors``
        (``[[weight, mean, standard error], ...]`` of the context cost),
        ``trajectory_errors`` (the same for the trajectory cost), ``split`` (the
        record of :class:`~vss_core.evaluation.protocol.Split`), ``folds``,
        ``sentences`` (tuning sentences resynthesised) and ``seconds``.  With fewer
        than two tuning sentences nothing can be left out: the context cost at
        weight 1, ``sentences`` 0.
    """
    sp = params or SelectionParams()
    t0 = time.perf_counter()
    snap = planner.attrs
    ivs = read_intervals(planner.corpus, snap["n_intervals"])
    split = make_split(snap, ivs, test_every=sp.test_every, min_pause_s=min_pause_s)
    folds = tuning_folds(split, snap, sp.tune_sentences)
    n_sent = sum(len(ss) for ss, _ in folds)
    base = {"split": split.to_dict(), "folds": len(folds)}
    if n_sent < 2:
        return base | {"target_cost": sp.target_cost or "context",
                       "context_weight": float(sp.context_weight if sp.context_weight
                                               is not None else 1.0),
                       "trajectory_weight": float(sp.trajectory_weight if sp.trajectory_weight
                                                  is not None else 1.0),
                       "errors": [], "trajectory_errors": [], "sentences": 0,
                       "seconds": time.perf_counter() - t0}
    grids = {"context": (sp.weights if sp.context_weight is None
                         else (float(sp.context_weight),)),
             "trajectory": (sp.trajectory_weights if sp.trajectory_weight is None
                            else (float(sp.trajectory_weight),))}
    if sp.target_cost is not None:
        grids = {sp.target_cost: grids[sp.target_cost]}
    errs = {(c, float(w)): [] for c, ws in grids.items() for w in ws}
    y = planner.y
    m = planner.mouth_metric
    chol = None if m is None else np.linalg.cholesky(m + 1e-9 * np.eye(len(m))).T

    def dist(a, b):
        d = y[a] - y[b]
        return np.linalg.norm(d if chol is None else d @ chol.T, axis=1).mean()

    for sentences, exclude in folds:
        for s in sentences:
            target = sentence_target(s, ivs)
            lo = s.frame0
            for c, w in errs:
                kw = {"context_weight": w} if c == "context" else {"trajectory_weight": w}
                p = planner.plan(target, c, exclude_frames=exclude, warn=False, **kw)
                n = min(len(p.source), s.n_frames)
                errs[(c, w)].append(float(dist(p.source[:n], np.arange(lo, lo + n))))
    out = dict(base)
    picks = {}
    for c in grids:
        chosen, best, mean, se = _one_se({w: v for (cc, w), v in errs.items() if cc == c})
        picks[c] = (chosen, mean[chosen])
        key = "errors" if c == "context" else "trajectory_errors"
        out[key] = [[w, mean[w], se[w]] for w in mean]
        if c == "context":
            out["best_weight"] = best
        else:
            out["trajectory_best_weight"] = best
    cost = min(picks, key=lambda c: (picks[c][1], c))
    out["target_cost"] = cost
    out["context_weight"] = float(picks["context"][0] if "context" in picks else
                                  sp.context_weight if sp.context_weight is not None else 1.0)
    out["trajectory_weight"] = float(picks["trajectory"][0] if "trajectory" in picks else
                                     sp.trajectory_weight if sp.trajectory_weight is not None
                                     else 1.0)
    out.setdefault("errors", [])
    out.setdefault("trajectory_errors", [])
    out["sentences"] = n_sent
    out["seconds"] = time.perf_counter() - t0
    return out


def tune_context_weight(planner: Planner, *, weights=WEIGHTS, k: int = 40,
                        min_pause_s: float = 0.25) -> dict:
    """The context weight alone, chosen on the tuning split (see :func:`tune_selection`)."""
    sp = SelectionParams(weights=tuple(weights), tune_sentences=max(int(k), 2),
                         target_cost="context")
    return tune_selection(planner, sp, min_pause_s=min_pause_s)
