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

at ``S`` points ``tau_s`` of the span, with ``r_k`` the regression's residual variance
of component ``k`` summed to one over the components (``sum_k 1/r_k`` normalised so that
the cost of a frame off by one residual spread in every component is 0.5).  Components
are optionally weighed by what a viewer sees: ``component_weight`` (``K``) multiplies
each term (the build derives it from the mouth region; default 1).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..capture.phones import SILENCE, inventory
from ..params import TrajectoryParams
from .units import UnitTable

__all__ = ["TrajectoryModel", "frame_classes", "target_frame_classes"]


def frame_classes(units: UnitTable, n_frames: int, classes: tuple) -> np.ndarray:
    """The class row of the phone under every corpus frame (from the unit table).

    A unit's phone occupies ``centre_pos +- duration * fps / 2``; the unit table has no
    fps, so the phone boundaries are taken halfway between consecutive centres of one
    session, weighted by the phones' durations.

    Parameters
    ----------
    units : UnitTable
    n_frames : int
    classes : tuple of str
        Class order (rows).

    Returns
    -------
    (F,) int64
        Row of ``classes`` (the silence row where no unit lies; -1 if no silence row).
    """
    row = {c: i for i, c in enumerate(classes)}
    sil = row.get(inventory().merge_class(SILENCE), -1)
    out = np.full(int(n_frames), sil, dtype=np.int64)
    cls_rows = np.array([row.get(str(c), sil) for c in units.cls], dtype=np.int64)
    pos = np.asarray(units.centre_pos, np.float64)
    dur = np.maximum(np.asarray(units.duration, np.float64), 1e-6)
    for k in np.unique(units.session):
        idx = np.flatnonzero(units.session == k)
        lo = int(units.start[idx[0]])
        hi = int(units.end[idx[-1]]) + 1
        c = pos[idx]
        d = dur[idx]
        # boundary between phones j and j+1: split the gap between centres by duration
        b = c[:-1] + (c[1:] - c[:-1]) * d[:-1] / (d[:-1] + d[1:])
        frames = np.arange(lo, hi)
        j = np.searchsorted(b, frames, side="right")
        out[lo:hi] = cls_rows[idx[j]]
    return out


def target_frame_classes(phones, start, end, fps: float, classes: tuple) -> np.ndarray:
    """(N,) int64: the class row of the target phone at each output frame ``n / fps``
    (N = ``round(end[-1] * fps)``; unknown classes map to the viseme's class or silence)."""
    inv = inventory()
    row = {c: i for i, c in enumerate(classes)}
    sil = row.get(inv.merge_class(SILENCE), -1)
    rows = []
    for p in phones:
        c = inv.merge_class(str(p))
        if c not in row:
            vis = inv.viseme(str(p))
            c = next((o for o in classes if any(inv.viseme(q.symbol) == vis
                                               for q in inv.phones if q.merge_class == o)),
                     None)
        rows.append(row.get(c, sil))
    rows = np.asarray(rows, dtype=np.int64)
    st = np.asarray(start, np.float64)
    n = max(int(round(float(np.asarray(end)[-1]) * fps)), 1)
    t = (np.arange(n) + 0.0) / fps
    j = np.clip(np.searchsorted(st, t, side="right") - 1, 0, len(rows) - 1)
    return rows[j]


def _design(rows: np.ndarray, segments, n_classes: int, offsets: np.ndarray,
            pad: int) -> np.ndarray:
    """(N, len(offsets) * C + 1) float32 one-hot windows of ``rows`` (N,), each segment
    (lo, hi) padded with ``pad`` beyond its ends (a session or a target), plus a bias."""
    n = len(rows)
    x = np.zeros((n, len(offsets) * n_classes + 1), dtype=np.float32)
    x[:, -1] = 1.0
    for lo, hi in segments:
        seg = rows[lo:hi]
        m = hi - lo
        idx = np.arange(m)
        for j, off in enumerate(offsets):
            src = idx + off
            r = np.where((src >= 0) & (src < m), seg[np.clip(src, 0, m - 1)], pad)
            ok = r >= 0
            x[lo + idx[ok], j * n_classes + r[ok]] = 1.0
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
    weight : (K,) float64
        Per-component weights of the cost (``component_weight`` normalised by
        ``resid_var`` and scaled so that ``sum(weight * resid_var) == 1``).
    params : TrajectoryParams
    n_fit : int
        Frames the regression was fitted on.
    """

    classes: tuple
    coef: np.ndarray
    resid_var: np.ndarray
    weight: np.ndarray
    params: TrajectoryParams
    n_fit: int

    @property
    def offsets(self) -> np.ndarray:
        h, s = self.params.half_window, self.params.step
        return np.arange(-h, h + 1, s, dtype=np.int64)

    @classmethod
    def fit(cls, units: UnitTable, y: np.ndarray, fit_frames: np.ndarray, sessions,
            params: TrajectoryParams | None = None, component_weight=None) -> TrajectoryModel:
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
        component_weight : (K,) float, optional
            What each component is worth to a viewer (default: all alike).
        """
        params = params or TrajectoryParams()
        y = np.asarray(y, dtype=np.float64)
        classes = tuple(sorted({str(c) for c in units.cls}))
        rows = frame_classes(units, len(y), classes)
        sil = classes.index(inventory().merge_class(SILENCE)) \
            if inventory().merge_class(SILENCE) in classes else -1
        segs = [(int(s["frame_start"]), int(s["frame_start"]) + int(s["n_frames"]))
                for s in sessions]
        h, st = params.half_window, params.step
        x = _design(rows, segs, len(classes), np.arange(-h, h + 1, st), sil)
        ok = np.asarray(fit_frames, dtype=bool)
        xs, ys = x[ok].astype(np.float64), y[ok]
        gram = xs.T @ xs
        gram[np.diag_indices_from(gram)] += params.ridge
        gram[-1, -1] -= params.ridge  # no shrinkage of the bias
        coef = np.linalg.solve(gram, xs.T @ ys)
        resid = ys - xs @ coef
        rv = np.maximum(resid.var(axis=0), 1e-9 * max(float(ys.var(axis=0).sum()), 1e-12))
        cw = np.ones(y.shape[1]) if component_weight is None else \
            np.asarray(component_weight, np.float64)
        w = cw / rv
        w = w / float(np.sum(w * rv))
        return cls(classes=classes, coef=coef, resid_var=rv, weight=w, params=params,
                   n_fit=int(ok.sum()))

    def predict_rows(self, rows: np.ndarray) -> np.ndarray:
        """(N, K) float64: the predicted coordinates of a frame sequence of class rows."""
        rows = np.asarray(rows, dtype=np.int64)
        sil = self.classes.index(inventory().merge_class(SILENCE)) \
            if inventory().merge_class(SILENCE) in self.classes else -1
        x = _design(rows, [(0, len(rows))], len(self.classes), self.offsets, sil)
        return x.astype(np.float64) @ self.coef

    def predict(self, phones, start, end, fps: float) -> np.ndarray:
        """(N, K) float64: the predicted trajectory of a target (frame ``n`` at ``n / fps``)."""
        return self.predict_rows(target_frame_classes(phones, start, end, fps, self.classes))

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
        centre_t = 0.5 * (st + en)
        n_t = len(cands)
        s = self.params.samples
        half = (np.arange(s) + 0.5) / s  # fractions inside each half-span
        out = []
        for t, c in enumerate(cands):
            c = np.asarray(c, dtype=np.int64)
            if weight <= 0 or not len(c):
                out.append(np.zeros(len(c)))
                continue
            a = st[0] if t == 0 else centre_t[t - 1]
            b = en[-1] if t == n_t - 1 else centre_t[t + 1]
            ct = centre_t[t]
            tau = np.concatenate([a + half * (ct - a), ct + half * (b - ct)])  # (2S,)
            pred = yhat[np.clip(np.round(tau * fps).astype(np.int64), 0, len(yhat) - 1)]
            cu = np.asarray(units.centre_pos[c], np.float64)
            lo = np.asarray(units.start[c], np.float64)
            hi = np.asarray(units.end[c], np.float64)
            lo = np.minimum(lo, cu)
            hi = np.maximum(hi, cu)
            pos = np.concatenate([lo[:, None] + half[None, :] * (cu - lo)[:, None],
                                  cu[:, None] + half[None, :] * (hi - cu)[:, None]], axis=1)
            f = np.clip(np.round(pos).astype(np.int64), lo[:, None].astype(np.int64),
                        hi[:, None].astype(np.int64))
            d = y[f].astype(np.float64) - pred[None, :, :]  # (k, 2S, K)
            cost = 0.5 * np.einsum("ijk,k->ij", d * d, self.weight).mean(axis=1)
            out.append(weight * cost)
        return out
