"""Context-aware selection: the target cost of using a captured unit at a target position.

The paper's Viterbi scores joins only, so it ignores phonetic context: a /t/ captured
between /s/ and /r/ is as good as one between /i:/ and /l/ for the target "street".
Coarticulation makes them look different.  The target cost measures how well a
unit's captured context matches the target's, on each side, in the metric itself:
a unit runs from its captured left neighbour's centre to its right neighbour's centre,
so its first and last frames *are* its captured context.  With ``mu_c`` and ``var_c``
the mean and variance (per component) of the centre frames of class ``c`` in the
corpus, the cost of unit ``u`` at target position ``t`` is

    cost = w * ( (D(y[start_u], c_{t-1}) + D(y[end_u], c_{t+1})) / 2 + ln(d_u / d_t)^2 ),
    D(y, c) = mean_k (y_k - mu_{c,k})^2 / var_{c,k}     (halved: a Gaussian's -ln L)

-- small when the unit's captured neighbours look like the target's neighbours
usually do, whatever their labels (a captured /z/ context serves a target /s/),
large otherwise; classes that vary a lot with context (weak dominance: /h/, /k/)
have a large variance and weigh less.  A target end (no neighbour) costs nothing on
that side.  The last term prefers units spoken at the target's pace: ``d_u`` is the
captured phone's duration, ``d_t`` the target phone's (a phone said fast is
articulated less than the same phone said slowly; linear timing only rescales it).
The weight ``w`` is in the units of the join cost ``-ln P``; the build chooses it by
resynthesis of the tuning split (:mod:`vss_core.evaluation.tuning`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..capture.phones import inventory
from .units import UnitTable

__all__ = ["ContextModel"]

_VAR_FLOOR = 0.05  # of each component's total variance: no class is trusted more than this


@dataclass
class ContextModel:
    """Per-unit boundary frames and per-class statistics for the context target cost.

    Attributes
    ----------
    classes : tuple of str
        Merge classes present in the corpus (rows of ``mean``/``var``).
    start, end : (U, K) float32
        The coordinates of every unit's first and last frame.
    mean, var : (C, K) float32
        Per class, the mean and variance of its units' centre frames.
    duration : (U,) float64
        Every unit's phone duration, seconds (NaN: unknown; no duration term).
    """

    classes: tuple
    start: np.ndarray
    end: np.ndarray
    mean: np.ndarray
    var: np.ndarray
    duration: np.ndarray

    @classmethod
    def fit(cls, units: UnitTable, y: np.ndarray, allowed=None, frames=None) -> ContextModel:
        """The model of a corpus from its units and frame coordinates.

        Parameters
        ----------
        units : UnitTable
        y : (F, K) float32
            Every frame's coordinates in the similarity basis.
        allowed : (U,) bool, optional
            Units whose centre frames count for the class statistics.
        frames : (F,) bool, optional
            Frames whose variance is the total (the floor and the stand-in of a class
            without allowed units); default all.  Nothing outside ``allowed`` and
            ``frames`` enters the statistics.
        """
        y = np.asarray(y, dtype=np.float32)
        ok = np.ones(len(units), bool) if allowed is None else np.asarray(allowed, bool)
        classes = tuple(sorted({str(c) for c in units.cls}))
        k = y.shape[1]
        fy = y if frames is None else y[np.asarray(frames, bool)]
        total = fy.var(axis=0) if len(fy) > 1 else np.ones(k, np.float32)
        floor = np.maximum(_VAR_FLOOR * total, 1e-12)
        mean = np.zeros((len(classes), k), np.float32)
        var = np.tile(total.astype(np.float32), (len(classes), 1))
        cls_arr = units.cls.astype(str)
        for i, c in enumerate(classes):
            sel = (cls_arr == c) & ok
            if not sel.any():  # no allowed unit of the class: the allowed frames' mean
                mean[i] = fy.mean(axis=0) if len(fy) else 0.0
                continue
            pts = y[units.centre[sel]]
            mean[i] = pts.mean(axis=0)
            if len(pts) > 1:
                var[i] = np.maximum(pts.var(axis=0), floor)
        return cls(classes=classes, start=y[units.start], end=y[units.end], mean=mean,
                   var=var, duration=np.asarray(units.duration, np.float64))

    def _row(self, phone: str) -> int:
        """Row of a target phone's class (its viseme's classes if absent; -1: none)."""
        inv = inventory()
        c = inv.merge_class(phone)
        if c in self.classes:
            return self.classes.index(c)
        vis = inv.viseme(phone)
        for i, other in enumerate(self.classes):
            if any(inv.viseme(p.symbol) == vis for p in inv.phones if p.merge_class == other):
                return i
        return -1

    def target_rows(self, target_phones) -> np.ndarray:
        """(T,) int64: the class row of every target phone (-1 where none stands in)."""
        return np.array([self._row(str(p)) for p in target_phones], dtype=np.int64)

    def _distance(self, feats: np.ndarray, row: int) -> np.ndarray:
        if row < 0:
            return np.zeros(len(feats))
        d = feats - self.mean[row]
        return 0.5 * np.mean(d * d / self.var[row], axis=1)

    def costs(self, rows: np.ndarray, cands: list, weight: float, durations=None) -> list:
        """Target costs of every candidate at every position.

        Parameters
        ----------
        rows : (T,) int64
            From :meth:`target_rows`.
        cands : list of (k_t,) int64
            Candidate units per position.
        weight : float
        durations : (T,) float, optional
            The target phones' durations, seconds (no duration term without them).

        Returns
        -------
        list of (k_t,) float64
        """
        n = len(cands)
        out = []
        for t, c in enumerate(cands):
            c = np.asarray(c, dtype=np.int64)
            cost = np.zeros(len(c))
            if weight > 0:
                if t > 0:
                    cost += self._distance(self.start[c], int(rows[t - 1]))
                if t + 1 < n:
                    cost += self._distance(self.end[c], int(rows[t + 1]))
                cost *= 0.5
                if durations is not None and durations[t] > 0:
                    d = self.duration[c]
                    pace = np.log(np.maximum(d, 1e-3) / float(durations[t])) ** 2
                    cost += np.where(np.isfinite(d), pace, 0.0)
                cost *= weight
            out.append(cost)
        return out
