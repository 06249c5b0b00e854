"""Viterbi over the sparse unit graph: only the edges between consecutive candidate sets.

:class:`SparseSelectionGraph` renumbers the units class by class (as
:class:`~vss_core.graph.selection.SelectionGraph` does), so the candidates of one
target phone -- usually a whole class -- are a run of ranks, and holds the kept edges as
compressed rows in that order with their log weights.  One step of the search reads,
for every candidate of position ``t - 1``, the part of its row that falls in the ranks
of position ``t``'s candidates (found by bisection): ``O(k_{t-1} (log E_row + K))``
instead of the dense ``k_{t-1} x k_t`` block.

A pair that is not listed weighs the floor (1e-12, as a pruned edge of the dense graph
does): a last-resort join, so a path always exists.  It costs nothing to look for: the
best floor join into any candidate is the best previous score plus ``log(floor)``.  The
search is the dense one's arithmetic on the same float32 log weights, with its tie rules
(the first best predecessor, the first best end), so on a graph holding every edge the
dense graph keeps it returns the same path and score bit for bit
(``tests/test_sparse_graph.py``).
"""

from __future__ import annotations

import numpy as np

from ..jit import njit
from .csr import SparseGraph
from .selection import FLOOR, class_order, log_weights
from .units import UnitTable

__all__ = ["SparseSelectionGraph"]


@njit(cache=True, nogil=True)
def _sparse_viterbi(indptr, indices, logw, logfloor, flat, offsets, unary,
                    pos):  # pragma: no cover - compiled
    """Best path over the candidates ``flat`` (ranks, ascending in each run
    ``offsets[t]:offsets[t + 1]``): (local indices per position, score)."""
    n = offsets.shape[0] - 1
    m = flat.shape[0]
    score = np.empty(m, np.float64)
    back = np.zeros(m, np.int64)
    src = np.empty(m, np.int64)
    for j in range(offsets[0], offsets[1]):
        score[j] = -unary[j]
    ninf = -np.inf
    for t in range(1, n):
        p0, p1, c0, c1 = offsets[t - 1], offsets[t], offsets[t], offsets[t + 1]
        lo, hi = flat[c0], flat[c1 - 1]
        for j in range(c0, c1):  # a repeated candidate shares its first copy's column
            if pos[flat[j]] < 0:
                pos[flat[j]] = j - c0
            src[j] = pos[flat[j]]
        kc = c1 - c0
        best = np.full(kc, ninf)
        bk = np.full(kc, -1, np.int64)
        ms, i_f = ninf, 0
        for ii in range(p0, p1):
            s = score[ii]
            if s > ms:
                ms, i_f = s, ii - p0
        for ii in range(p0, p1):
            s = score[ii]
            if not s > ninf:  # NaN or -inf: never beats anything
                continue
            r = flat[ii]
            a, b = indptr[r], indptr[r + 1]
            while a < b:  # first edge into rank >= lo
                mid = (a + b) // 2
                if indices[mid] < lo:
                    a = mid + 1
                else:
                    b = mid
            for e in range(a, indptr[r + 1]):
                c = indices[e]
                if c > hi:
                    break
                j = pos[c]
                if j < 0:
                    continue
                tot = s + logw[e]
                if tot > best[j]:
                    best[j] = tot
                    bk[j] = ii - p0
        fl = ms + logfloor  # the best join at the floor weight: from the best score
        for j in range(kc):
            if bk[j] < 0 or fl > best[j]:
                best[j] = fl
                bk[j] = i_f
            elif fl == best[j] and i_f < bk[j]:
                bk[j] = i_f
        for j in range(c0, c1):
            q = src[j]
            back[j] = bk[q]
            score[j] = best[q] - unary[j]
        for j in range(c0, c1):
            pos[flat[j]] = -1
    k, bv = 0, ninf
    for j in range(offsets[n - 1], offsets[n]):
        if score[j] > bv:
            bv, k = score[j], j - offsets[n - 1]
    total = score[offsets[n - 1] + k]
    path = np.empty(n, np.int64)
    for t in range(n - 1, -1, -1):
        path[t] = k
        if t > 0:
            k = back[offsets[t] + k]
    return path, total


class SparseSelectionGraph:
    """The sparse unit graph prepared for repeated Viterbi searches.

    Parameters
    ----------
    graph : SparseGraph
    units : UnitTable
    floor : float
        Weight of a pair that is not listed.

    Attributes
    ----------
    perm : (U,) int64
        Units in class order (rank -> unit); ``inv`` is its inverse.
    indptr : (U + 1,) int64
    indices : (E,) int32
        Successor ranks, ascending within a row of ranks.
    logw : (E,) float32
        ``log(max(prob, floor))`` of each edge.
    """

    def __init__(self, graph: SparseGraph, units: UnitTable, floor: float = FLOOR):
        n = graph.n_units
        if len(units) != n:
            raise ValueError(f"SparseSelectionGraph: {len(units)} units for a graph of {n}")
        self.perm = class_order(units).astype(np.int64)
        self.inv = np.empty_like(self.perm)
        self.inv[self.perm] = np.arange(n)
        rows = self.inv[graph.rows()]
        cols = self.inv[graph.indices.astype(np.int64)]
        order = np.lexsort((cols, rows))
        self.indptr = np.zeros(n + 1, np.int64)
        np.cumsum(np.bincount(rows, minlength=n), out=self.indptr[1:])
        self.indices = cols[order].astype(np.int32)
        self.logw = log_weights(graph.prob, floor)[order]
        # the floor's log weight as the dense search has it (float32 log of an array)
        self.logfloor = float(log_weights(np.zeros(64, np.float32), floor)[0])

    @property
    def nbytes(self) -> int:
        return int(self.indptr.nbytes + self.indices.nbytes + self.logw.nbytes
                   + self.perm.nbytes + self.inv.nbytes)

    def viterbi(self, cands: list, costs: list | None = None) -> tuple[list[int], float]:
        """Best unit path: most probable joins, least target cost.

        Parameters
        ----------
        cands : list of (k_t,) int arrays
            Candidate units per position (non-empty).
        costs : list of (k_t,) float arrays, optional
            Target cost of each candidate (in the units of ``-ln P``).

        Returns
        -------
        path : list of int
            One unit per position.
        score : float
            Sum of log edge weights along the path minus the sum of its target costs.
        """
        if not cands:
            return [], 0.0
        local, local_costs = [], []
        for t, c in enumerate(cands):
            idx = self.inv[np.asarray(c, dtype=np.int64)]
            order = np.argsort(idx, kind="stable")
            local.append(idx[order])
            if costs is not None:
                local_costs.append(np.asarray(costs[t], dtype=np.float64)[order])
        flat = np.concatenate(local)
        offsets = np.cumsum([0] + [len(c) for c in local]).astype(np.int64)
        unary = (np.zeros(len(flat)) if costs is None else np.concatenate(local_costs))
        if len(unary) != len(flat):
            raise ValueError(f"viterbi: {len(unary)} target costs for {len(flat)} candidates")
        pos = np.full(len(self.perm), -1, np.int64)
        k, score = _sparse_viterbi(self.indptr, self.indices, self.logw, self.logfloor, flat,
                                   offsets, unary, pos)
        return [int(self.perm[flat[offsets[t] + k[t]]]) for t in range(len(local))], float(score)
