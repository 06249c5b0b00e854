"""Trajectory target cost: how far a candidate unit's frames are from the trajectory the
corpus predicts for the target.

A predictor learned from the corpus (trajectory-guided sample selection, Wang et al.
2010; sliding-window regression from phone-label windows, Taylor et al. 2017) maps a
window of phone classes around a frame to that frame's coordinates in the similarity
space (head-stabilised, so it describes the face, not the head).  Here it is ridge
regression on one-hot classes at offsets ``-H, -H + s, ..., H`` frames
(:class:`~vss_core.params.TrajectoryParams`), fitted on the frames selection may use
only (a left-out sentence's frames never reach its own prediction).

For a target, the predicted trajectory ``yhat`` is computed frame by frame from the
target's phones and timing.  Candidate unit ``u`` at target position ``t`` covers the
target from the previous phone's centre to the next one's (the unit runs centre to
centre); its frames are mapped onto that span linearly on each side of its own centre,
as playback maps them (:mod:`vss_core.synthesis.timing`), and its cost is

    cost = w * mean_s  0.5 * sum_k (y[f_u(tau_s)]_k - yhat(tau_s)_k)^2 / r_k

at ``S`` points ``tau_s`` of the span -- written above with the default metric, each
component over its residual variance ``r_k``; the build passes the mouth region's
metric instead (:func:`vss_core.graph.mouth.mouth_metric`: what a viewer sees).  Either
is scaled so that the predictor's own mean residual costs 0.5 a frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..capture.phones import SILENCE, inventory
from ..params import TrajectoryParams
from .units import UnitTable

__all__ = ["TrajectoryModel", "corpus_phones", "design", "frame_classes", "target_phones",
           "target_frame_classes"]


def _rows_of(classes: tuple, cls_names) -> np.ndarray:
    row = {c: i for i, c in enumerate(classes)}
    sil = row.get(inventory().merge_class(SILENCE), -1)
    return np.array([row.get(str(c), sil) for c in cls_names], dtype=np.int64)


def corpus_phones(units: UnitTable, classes: tuple) -> list:
    """Per session, its phones as a sequence: ``[(lo, hi, rows (P,), edges (P+1,))]``.

    ``lo:hi`` are the session's corpus frames; ``rows`` the class row of every phone
    (its unit's class); ``edges`` the phone boundaries as frame positions from ``lo``.
    A unit's phone is centred on ``centre_pos``; the boundary between two phones splits
    the gap between their centres in proportion to their durations (the unit table holds
    no fps).
    """
    cls_rows = _rows_of(classes, units.cls)
    pos = np.asarray(units.centre_pos, np.float64)
    dur = np.maximum(np.asarray(units.duration, np.float64), 1e-6)
    out = []
    for k in np.unique(units.session):
        idx = np.flatnonzero(units.session == k)
        lo = int(units.start[idx[0]])
        hi = int(units.end[idx[-1]]) + 1
        c, d = pos[idx], dur[idx]
        b = c[:-1] + (c[1:] - c[:-1]) * d[:-1] / (d[:-1] + d[1:])
        edges = np.concatenate([[lo], b, [hi]]) - lo
        out.append((lo, hi, cls_rows[idx], edges))
    return out


def frame_classes(units: UnitTable, n_frames: int, classes: tuple) -> np.ndarray:
    """(F,) int64: the class row of the phone under every corpus frame (the silence row
    where no unit lies; -1 if no silence row), from :func:`corpus_phones`."""
    sil = _rows_of(classes, [SILENCE])[0]
    out = np.full(int(n_frames), sil, dtype=np.int64)
    for lo, hi, rows, edges in corpus_phones(units, classes):
        out[lo:hi] = rows[_phone_at(edges, hi - lo)]
    return out


def _phone_at(edges: np.ndarray, n: int) -> np.ndarray:
    """(n,) int64: the phone under each frame position ``0 .. n - 1``."""
    return np.clip(np.searchsorted(edges, np.arange(n), side="right") - 1, 0,
                   len(edges) - 2)


def target_phones(phones, start, end, fps: float, classes: tuple):
    """A target as a phone sequence: ``(rows (P,), edges (P+1,), n_frames)``; a target
    phone whose class the corpus lacks takes its viseme's class, else silence."""
    inv = inventory()
    names = []
    for p in phones:
        c = inv.merge_class(str(p))
        if c not in classes:
            vis = inv.viseme(str(p))
            c = next((o for o in classes if any(inv.viseme(q.symbol) == vis
                                               for q in inv.phones if q.merge_class == o)),
                     SILENCE)
        names.append(c)
    st, en = np.asarray(start, np.float64), np.asarray(end, np.float64)
    edges = np.concatenate([st[:1], en]) * fps
    edges[0] = 0.0
    n = max(int(round(float(en[-1]) * fps)), 1)
    return _rows_of(classes, names), edges, n


def target_frame_classes(phones, start, end, fps: float, classes: tuple) -> np.ndarray:
    """(N,) int64: the class row of the target phone at each output frame ``n / fps``."""
    rows, edges, n = target_phones(phones, start, end, fps, classes)
    return rows[_phone_at(edges, n)]


def _features(rows: np.ndarray, edges: np.ndarray, n: int, n_classes: int,
              params: TrajectoryParams, sil: int) -> np.ndarray:
    """(n, D) float32 inputs of the frames of one phone sequence (a session or a target).

    Columns, in blocks of ``C`` classes: the class at every frame offset of the window
    (``-H, -H + s, .., H``; silence beyond the ends); with ``params.phone_terms`` also the
    current phone's class times its relative position ``p`` in the phone (-1 at its
    start, 1 at its end) and ``p^2``, the previous phone's class times ``max(0, -p)``
    and the next one's times ``max(0, p)`` (coarticulation in phone time, whatever the
    speaking rate); then a bias column.
    """
    h, st = params.half_window, params.step
    offsets = np.arange(-h, h + 1, st)
    c = n_classes
    blocks = len(offsets) + (4 if params.phone_terms else 0)
    x = np.zeros((n, blocks * c + 1), dtype=np.float32)
    x[:, -1] = 1.0
    j = _phone_at(edges, n)
    fr = rows[j]
    idx = np.arange(n)
    for b, off in enumerate(offsets):
        src = idx + off
        r = np.where((src >= 0) & (src < n), fr[np.clip(src, 0, n - 1)], sil)
        ok = r >= 0
        x[idx[ok], b * c + r[ok]] = 1.0
    if params.phone_terms:
        mid = 0.5 * (edges[j] + edges[j + 1])
        half = np.maximum(0.5 * (edges[j + 1] - edges[j]), 0.5)
        pos = np.clip((idx + 0.0 - mid) / half, -1.0, 1.0)
        prev = np.where(j > 0, rows[np.maximum(j - 1, 0)], sil)
        nxt = np.where(j + 1 < len(rows), rows[np.minimum(j + 1, len(rows) - 1)], sil)
        base = len(offsets) * c
        for b, (r, v) in enumerate(((fr, pos), (fr, pos * pos), (prev, np.maximum(0, -pos)),
                                    (nxt, np.maximum(0, pos)))):
            ok = r >= 0
            x[idx[ok], base + b * c + r[ok]] = v[ok]
    return x


def design(units: UnitTable, n_frames: int, classes: tuple,
           params: TrajectoryParams) -> np.ndarray:
    """(F, D) float32: the inputs of every corpus frame (rows outside any session zero)."""
    sil = _rows_of(classes, [SILENCE])[0]
    x = None
    for lo, hi, rows, edges in corpus_phones(units, classes):
        f = _features(rows, edges, hi - lo, len(classes), params, sil)
        if x is None:
            x = np.zeros((int(n_frames), f.shape[1]), dtype=np.float32)
        x[lo:hi] = f
    return x


@dataclass
class TrajectoryModel:
    """A ridge predictor of frame coordinates from a window of phone classes.

    Attributes
    ----------
    classes : tuple of str
        Class rows of the one-hot inputs.
    coef : (D, K) float64
        Ridge coefficients (``D = n_offsets * C + 1``, the last row the bias).
    resid_var : (K,) float64
        Residual variance of each component on the fitted frames.
    metric : (K, K) float64
        The cost's metric: the given one (the mouth region's,
        :func:`vss_core.graph.mouth.mouth_metric`) or ``diag(1 / resid_var)``, scaled so
        that the mean of ``r^T metric r`` over the fitted frames' residuals ``r`` is 1.
    params : TrajectoryParams
    n_fit : int
        Frames the regression was fitted on.
    """

    classes: tuple
    coef: np.ndarray
    resid_var: np.ndarray
    metric: np.ndarray
    params: TrajectoryParams
    n_fit: int

    @classmethod
    def fit(cls, units: UnitTable, y: np.ndarray, fit_frames: np.ndarray, sessions,
            params: TrajectoryParams | None = None, metric=None) -> TrajectoryModel:
        """Fit the predictor on the frames ``fit_frames`` selects.

        Parameters
        ----------
        units : UnitTable
        y : (F, K) float32
            Frame coordinates (similarity space).
        fit_frames : (F,) bool
            Frames the regression may learn from (selection's allowed frames).
        sessions : list of dict
            Session records (``frame_start``, ``n_frames``): windows do not cross them.
        params : TrajectoryParams, optional
        metric : (K, K) float, optional
            What a coordinate difference is worth to a viewer (default: each component
            over its residual variance).
        """
        params = params or TrajectoryParams()
        y = np.asarray(y, dtype=np.float64)
        classes = tuple(sorted({str(c) for c in units.cls}))
        x = design(units, len(y), classes, params)
        ok = np.asarray(fit_frames, dtype=bool)
        xs, ys = x[ok].astype(np.float64), y[ok]
        gram = xs.T @ xs
        gram[np.diag_indices_from(gram)] += params.ridge
        gram[-1, -1] -= params.ridge  # no shrinkage of the bias
        coef = np.linalg.solve(gram, xs.T @ ys)
        resid = ys - xs @ coef
        rv = np.maximum(resid.var(axis=0), 1e-9 * max(float(ys.var(axis=0).sum()), 1e-12))
        m = np.diag(1.0 / rv) if metric is None else np.asarray(metric, np.float64)
        scale = float(np.mean(np.einsum("ik,kl,il->i", resid, m, resid)))
        m = m / scale if scale > 0 else m
        return cls(classes=classes, coef=coef, resid_var=rv, metric=m, params=params,
                   n_fit=int(ok.sum()))

    def to_dict(self) -> dict:
        """JSON record of the fitted model (what :meth:`from_dict` reads back)."""
        return {"classes": list(self.classes), "coef": self.coef.tolist(),
                "resid_var": self.resid_var.tolist(), "metric": self.metric.tolist(),
                "params": self.params.to_dict(), "n_fit": self.n_fit}

    @classmethod
    def from_dict(cls, d: dict) -> TrajectoryModel:
        """The model :meth:`to_dict` recorded."""
        return cls(classes=tuple(d["classes"]), coef=np.asarray(d["coef"], np.float64),
                   resid_var=np.asarray(d["resid_var"], np.float64),
                   metric=np.asarray(d["metric"], np.float64),
                   params=TrajectoryParams.from_dict(d["params"]), n_fit=int(d["n_fit"]))

    def predict(self, phones, start, end, fps: float) -> np.ndarray:
        """(N, K) float64: the predicted trajectory of a target (frame ``n`` at ``n / fps``)."""
        rows, edges, n = target_phones(phones, start, end, fps, self.classes)
        sil = _rows_of(self.classes, [SILENCE])[0]
        x = _features(rows, edges, n, len(self.classes), self.params, sil)
        return x.astype(np.float64) @ self.coef

    def costs(self, yhat: np.ndarray, y: np.ndarray, units: UnitTable, cands: list,
              start, end, fps: float, weight: float) -> list:
        """Trajectory target cost of every candidate at every position.

        Parameters
        ----------
        yhat : (N, K) float64
            From :meth:`predict`.
        y : (F, K) float32
            Corpus frame coordinates.
        units : UnitTable
        cands : list of (k_t,) int64
        start, end : (T,) float
            Target phone intervals, seconds.
        fps : float
        weight : float

        Returns
        -------
        list of (k_t,) float64
        """
        st, en = np.asarray(start, np.float64), np.asarray(end, np.float64)
        n_t = len(cands)
        lens = np.array([len(c) for c in cands], dtype=np.int64)
        if weight <= 0 or not lens.sum():
            return [np.zeros(k) for k in lens]
        centre_t = 0.5 * (st + en)
        a = np.r_[st[:1], centre_t[:-1]]  # each position's span: previous centre ..
        b = np.r_[centre_t[1:], en[-1:]]  # .. next centre (the target's ends at the ends)
        s = self.params.samples
        half = (np.arange(s) + 0.5) / s  # fractions inside each half-span
        tau = np.concatenate([a[:, None] + half * (centre_t - a)[:, None],
                              centre_t[:, None] + half * (b - centre_t)[:, None]], axis=1)
        chol = self._chol()
        zhat = (yhat @ chol)[np.clip(np.round(tau * fps).astype(np.int64), 0,
                                     len(yhat) - 1)]  # (T, 2S, K)
        flat = np.concatenate([np.asarray(c, dtype=np.int64) for c in cands])
        cu = np.asarray(units.centre_pos, np.float64)[flat]
        lo = np.minimum(np.asarray(units.start, np.float64)[flat], cu)
        hi = np.maximum(np.asarray(units.end, np.float64)[flat], cu)
        pos = np.concatenate([lo[:, None] + half * (cu - lo)[:, None],
                              cu[:, None] + half * (hi - cu)[:, None]], axis=1)
        f = np.clip(np.round(pos).astype(np.int64), lo[:, None].astype(np.int64),
                    hi[:, None].astype(np.int64))
        d = self._z(y)[f] - zhat[np.repeat(np.arange(n_t), lens)]  # (N, 2S, K)
        cost = (0.5 * weight) * np.einsum("ijk,ijk->i", d, d) / d.shape[1]
        return np.split(cost, np.cumsum(lens)[:-1])

    def _chol(self) -> np.ndarray:
        """(K, K) ``C`` with ``C C^T = metric``: distances become Euclidean after ``@ C``."""
        if getattr(self, "_c", None) is None:
            m = self.metric
            self._c = np.linalg.cholesky(m + 1e-12 * np.trace(m) * np.eye(len(m)))
        return self._c

    def _z(self, y: np.ndarray) -> np.ndarray:
        """(F, K) float64: ``y @ C``, kept for the array last given."""
        cache = getattr(self, "_zc", None)
        if cache is None or cache[0] is not y:
            self._zc = (y, np.asarray(y, np.float64) @ self._chol())
        return self._zc[1]
