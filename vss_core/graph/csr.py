"""The sparse unit graph: the kept edges of every unit, compressed sparse rows.

Row ``i`` of the graph lists unit ``i``'s kept successors ``indices[indptr[i]:indptr[i +
1]]`` (ascending) with their edge weights and stitch frames, stored as offsets into the
units as :class:`~vss_core.graph.edges.Stitches` does (a byte each where they fit).  A
pair that is not listed has no edge: it was pruned (threshold, phonotactics, a unit to
itself, or sparsity -- :mod:`vss_core.graph.sparse`), and a search may only cross it as a
last-resort join at the floor weight (:data:`vss_core.graph.selection.FLOOR`), its
stitch then computed on demand (:func:`vss_core.graph.sparse.pair_stitches`).  Playing
on (unit ``i`` to ``i + 1`` of one session, weight 1) is always listed; it is implicit
in the pair, not flagged.

Memory and disk are ``O(E)``: 10 bytes an edge (int32 successor, float32 weight, two
int8 offsets) and 8 bytes a unit, against 6 bytes for every one of the ``U^2`` pairs of
the dense :class:`~vss_core.graph.edges.UnitGraph`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..jit import njit
from .edges import Stitches, UnitGraph, _narrowest

__all__ = ["SparseGraph"]


@njit(cache=True, nogil=True)
def _find(indptr, indices, a, b, out):  # pragma: no cover - compiled
    for k in range(a.shape[0]):
        lo = indptr[a[k]]
        hi = indptr[a[k] + 1]
        t = b[k]
        while lo < hi:
            m = (lo + hi) // 2
            if indices[m] < t:
                lo = m + 1
            else:
                hi = m
        out[k] = lo if lo < indptr[a[k] + 1] and indices[lo] == t else -1


@dataclass
class SparseGraph:
    """Kept edges of the unit graph in CSR form.

    Attributes
    ----------
    indptr : (U + 1,) int64
        Row ``i``'s edges are ``indptr[i]:indptr[i + 1]``.
    indices : (E,) int32
        Successor unit of each edge, ascending within a row.
    prob : (E,) float32
        Edge weight (best-stitch probability, times ``within_class_weight`` between
        two units of one class); 1 for playing on.
    from_off, to_off : (E,) int8 (int16 or int32 where needed)
        The stitch leaves unit ``i`` at ``centre[i] + from_off`` and enters ``j`` at
        ``start[j] + to_off``.
    centre, start : (U,) int64
        The units' centre and first frames.
    counts : dict of str to int
        Edges before and after each pruning step (``kept``: E).
    meta : dict
        How the stitches were made (``sigma``, ``diagonal_taps``,
        ``continuation_frames``), for the stitches of pairs not listed.
    """

    indptr: np.ndarray
    indices: np.ndarray
    prob: np.ndarray
    from_off: np.ndarray
    to_off: np.ndarray
    centre: np.ndarray
    start: np.ndarray
    counts: dict = field(default_factory=dict)
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        self.indptr = np.asarray(self.indptr, dtype=np.int64)
        self.indices = np.asarray(self.indices, dtype=np.int32)
        self.prob = np.asarray(self.prob, dtype=np.float32)
        self.centre = np.asarray(self.centre, dtype=np.int64)
        self.start = np.asarray(self.start, dtype=np.int64)
        n, e = len(self.centre), len(self.indices)
        if self.indptr.shape != (n + 1,) or self.indptr[0] != 0 or self.indptr[-1] != e:
            raise ValueError(f"SparseGraph: indptr of shape {self.indptr.shape} ending at "
                             f"{self.indptr[-1] if len(self.indptr) else None}; expected "
                             f"({n + 1},) from 0 to {e}")
        for name in ("prob", "from_off", "to_off"):
            if getattr(self, name).shape != (e,):
                raise ValueError(f"SparseGraph: {name} has shape {getattr(self, name).shape}; "
                                 f"expected ({e},)")

    # -- construction ---------------------------------------------------------------

    @classmethod
    def from_coo(cls, rows, cols, prob, from_off, to_off, centre, start, *,
                 counts: dict | None = None, meta: dict | None = None) -> SparseGraph:
        """From edges in any order (one per pair; duplicates are an error).

        Parameters
        ----------
        rows, cols : (E,) int
        prob : (E,) float32
        from_off, to_off : (E,) int
        centre, start : (U,) int
        """
        n = len(centre)
        rows, cols = np.asarray(rows, np.int64), np.asarray(cols, np.int64)
        order = np.lexsort((cols, rows))
        rows, cols = rows[order], cols[order]
        if len(rows) > 1 and ((rows[1:] == rows[:-1]) & (cols[1:] == cols[:-1])).any():
            raise ValueError("SparseGraph.from_coo: a pair is listed twice")
        indptr = np.zeros(n + 1, np.int64)
        np.cumsum(np.bincount(rows, minlength=n), out=indptr[1:])
        offs = []
        for v in (from_off, to_off):
            v = np.asarray(v)[order]
            dt = _narrowest(int(v.min()), int(v.max()), np.int8) if v.size else np.int8
            offs.append(v.astype(dt))
        return cls(indptr, cols.astype(np.int32), np.asarray(prob, np.float32)[order], *offs,
                   centre, start, dict(counts or {}), dict(meta or {}))

    @classmethod
    def from_dense(cls, dense: UnitGraph, centre, start, *, rows: int = 512,
                   meta: dict | None = None) -> SparseGraph:
        """The edges of a dense graph (weight > 0), read ``rows`` rows at a time."""
        n = len(dense.prob)
        parts = []
        for r0 in range(0, n, rows):
            p = np.asarray(dense.prob[r0:r0 + rows])
            r, c = np.nonzero(p > 0)
            fo = np.asarray(dense.stitches.from_off[r0:r0 + rows])[r, c]
            to = np.asarray(dense.stitches.to_off[r0:r0 + rows])[r, c]
            parts.append((r + r0, c, p[r, c], fo.astype(np.int32), to.astype(np.int32)))
        cat = [np.concatenate([p[k] for p in parts]) if parts else np.zeros(0)
               for k in range(5)]
        counts = dict(dense.counts) | {"kept": int(len(cat[0]))}
        return cls.from_coo(*cat, centre, start, counts=counts, meta=meta)

    # -- reading --------------------------------------------------------------------

    @property
    def n_units(self) -> int:
        return len(self.centre)

    @property
    def n_edges(self) -> int:
        return len(self.indices)

    @property
    def nbytes(self) -> int:
        """Bytes of the edge arrays and the row pointers."""
        return int(sum(getattr(self, k).nbytes for k in ("indptr", "indices", "prob",
                                                         "from_off", "to_off")))

    def rows(self) -> np.ndarray:
        """(E,) int64: each edge's first unit."""
        return np.repeat(np.arange(self.n_units, dtype=np.int64), np.diff(self.indptr))

    def find(self, a, b) -> np.ndarray:
        """Edge index of every pair ``(a[k], b[k])`` (-1 where not listed).

        Parameters
        ----------
        a, b : (J,) int

        Returns
        -------
        (J,) int64
        """
        a = np.ascontiguousarray(np.atleast_1d(a), dtype=np.int64)
        b = np.ascontiguousarray(np.atleast_1d(b), dtype=np.int32)
        out = np.empty(len(a), np.int64)
        if len(a):
            _find(self.indptr, self.indices, a, b, out)
        return out

    def weights(self, a, b) -> np.ndarray:
        """(J,) float32 edge weights of the pairs (0 where not listed)."""
        e = self.find(a, b)
        return np.where(e >= 0, self.prob[np.maximum(e, 0)], np.float32(0)).astype(np.float32)

    def __getitem__(self, key):
        """``graph[a, b]``: the weight of a pair (a float) or of pairs (an array), as the
        dense ``(U, U)`` matrix would give it (0 where not listed)."""
        a, b = key
        w = self.weights(a, b)
        return float(w[0]) if np.ndim(a) == 0 and np.ndim(b) == 0 else w

    def stitch_frames(self, a, b) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Stitch frames of the pairs: ``(frame_from, frame_to, listed)``, (J,) int64,
        int64 and bool; the frames are -1 where the pair is not listed."""
        a = np.atleast_1d(np.asarray(a, np.int64))
        b = np.atleast_1d(np.asarray(b, np.int64))
        e = self.find(a, b)
        ok = e >= 0
        ee = np.maximum(e, 0)
        fr = np.where(ok, self.centre[a] + self.from_off[ee].astype(np.int64), -1)
        to = np.where(ok, self.start[b] + self.to_off[ee].astype(np.int64), -1)
        return fr, to, ok

    def to_dense(self) -> UnitGraph:
        """The same edges as a dense :class:`~vss_core.graph.edges.UnitGraph` (``6 U^2``
        bytes: for inspection and tests; pairs not listed weigh 0, stitch offset 0)."""
        n = self.n_units
        prob = np.zeros((n, n), np.float32)
        st = Stitches(self.centre, self.start,
                      np.zeros((n, n), self.from_off.dtype), np.zeros((n, n), self.to_off.dtype))
        r = self.rows()
        prob[r, self.indices] = self.prob
        st.from_off[r, self.indices] = self.from_off
        st.to_off[r, self.indices] = self.to_off
        return UnitGraph(prob=prob, stitches=st, counts=dict(self.counts))
