"""Building the sparse unit graph: best stitches, pruned, the best few kept per class.

Each task takes a block of units (rows) and reads the transition matrix only in their
stitch windows -- the rows of their offsets against the columns of the other units'
onsets, a piece of columns at a time -- from the stored matrix or computed on the spot
(:class:`~vss_core.similarity.windows.TransitionWindows`).  It finds every pair's best
stitch (:func:`~vss_core.graph.edges.best_stitches`), joins consecutive units by
playing on and applies the pruning rules of :mod:`vss_core.graph.edges` (threshold,
phonotactics, a unit to itself, the within-class weight): exactly the dense graph's
rectangle of those rows.

**Sparsity** (``GraphParams.top_k`` = K > 0).  The dense graph keeps about 95 % of all
pairs; a search reads, between two target phones, only the edges from the candidates of
one class to those of the next.  An edge stays when it is among the K best out of its
unit into its successor's class, *or* among the K best into its successor from its
unit's class -- so every unit keeps a few good ways into each class and a few good ways
in from each class (a target cost may prefer any unit of a class) -- and playing on
always stays.  Ties go to the lower unit index.  Out-edges are chosen per row; the best
in-edges of every (class, unit) are merged row block by row block, in task order, into
``(C, K, U)`` arrays.  Everything held is ``O(U K C)``, nothing ``O(U^2)`` except one
task's rectangle of rows.  K = 0 keeps every edge the rules keep (the dense graph's
edges exactly).

Incremental builds (:func:`extend_sparse_graph`): with units appended, the candidates
are the old graph's kept edges plus the new pairs (new rows, and old rows to new
columns); the K best of a row or a column over those are the K best over all its pairs,
because the old kept edges hold the old K best of every row and column.  So the result
equals :func:`build_sparse_graph` on the whole table.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from ..jit import njit
from ..params import GraphParams
from ..progress import Progress
from .csr import SparseGraph
from .edges import _narrowest, _prune, best_stitches, stitch_offsets
from .units import UnitTable

__all__ = ["build_sparse_graph", "extend_sparse_graph", "sparsify", "pair_stitches"]

_COL_FRAMES = 4096  # columns of P read (or computed) at a time


# -- kernels --------------------------------------------------------------------------

@njit(cache=True, nogil=True)
def _out_topk(indptr, cols, prob, col_cls, n_cls, k, keep):  # pragma: no cover
    """Per row (edges ``indptr[r]:indptr[r + 1]``, columns ascending) flag in ``keep``
    the ``k`` best edges into each class ``col_cls[col]`` (earlier edge wins a tie)."""
    best_p = np.empty((n_cls, k), np.float32)
    best_e = np.empty((n_cls, k), np.int64)
    for r in range(indptr.shape[0] - 1):
        best_p[:] = 0.0
        best_e[:] = -1
        for e in range(indptr[r], indptr[r + 1]):
            p = prob[e]
            c = col_cls[cols[e]]
            if p > best_p[c, k - 1]:
                q = k - 1
                while q > 0 and p > best_p[c, q - 1]:
                    best_p[c, q] = best_p[c, q - 1]
                    best_e[c, q] = best_e[c, q - 1]
                    q -= 1
                best_p[c, q] = p
                best_e[c, q] = e
        for c in range(n_cls):
            for q in range(k):
                if best_e[c, q] >= 0:
                    keep[best_e[c, q]] = True


@njit(cache=True, nogil=True)
def _in_merge(indptr, row_ids, row_cls, cols, prob, fo, to, in_p, in_i, in_fo,
              in_to):  # pragma: no cover
    """Merge edges (rows in ascending unit order) into the running ``k`` best in-edges of
    every (row class, column unit): ``in_*[class, rank, column]`` (earlier row wins a
    tie)."""
    k = in_p.shape[1]
    for r in range(indptr.shape[0] - 1):
        c = row_cls[r]
        u = row_ids[r]
        for e in range(indptr[r], indptr[r + 1]):
            p = prob[e]
            j = cols[e]
            if p > in_p[c, k - 1, j]:
                q = k - 1
                while q > 0 and p > in_p[c, q - 1, j]:
                    in_p[c, q, j] = in_p[c, q - 1, j]
                    in_i[c, q, j] = in_i[c, q - 1, j]
                    in_fo[c, q, j] = in_fo[c, q - 1, j]
                    in_to[c, q, j] = in_to[c, q - 1, j]
                    q -= 1
                in_p[c, q, j] = p
                in_i[c, q, j] = u
                in_fo[c, q, j] = fo[e]
                in_to[c, q, j] = to[e]


# -- one task: a rectangle of the dense graph -------------------------------------------

def _col_pieces(units: UnitTable, cols: np.ndarray, max_frames: int) -> list[np.ndarray]:
    """Consecutive column units whose onsets span at most about ``max_frames`` frames."""
    out, s = [], 0
    lo = units.start[cols].astype(np.int64)
    hi = units.centre[cols].astype(np.int64) + 1
    for e in range(1, len(cols) + 1):
        if e == len(cols) or hi[e] - lo[s] > max_frames:
            out.append(cols[s:e])
            s = e
    return out


def _rectangle(p_arr, units: UnitTable, us: list[int], cols: np.ndarray | None,
               params: GraphParams) -> tuple:
    """Rows ``us`` x columns ``cols`` (default: every unit) of the pruned dense graph.

    Returns
    -------
    us : list of int
    cols : (N,) int64
    prob : (R, N) float32
        Pruned weights (0: no edge).
    from_off, to_off : (R, N) int8 (wider where needed)
    counts : dict
    """
    n = len(units)
    us_a = np.asarray(us, np.int64)
    cols = np.arange(n, dtype=np.int64) if cols is None else np.asarray(cols, np.int64)
    lo = int(units.centre[us_a].min())
    hi = int(units.end[us_a].max()) + 1
    gap = params.continuation_frames
    parts = []
    for piece in _col_pieces(units, cols, _COL_FRAMES):
        c0 = int(units.start[piece].min())
        c1 = int(units.centre[piece].max()) + 1
        p, a, b = best_stitches(np.asarray(p_arr[lo:hi, c0:c1]), lo, units, us_a, piece, c0,
                                continuation_frames=gap)
        parts.append((p, *stitch_offsets(units.centre, units.start, us_a, piece, a, b)))
    prob = np.concatenate([q[0] for q in parts], axis=1) if parts else \
        np.zeros((len(us_a), 0), np.float32)
    # offsets in the narrowest type that holds them (a byte: 6 bytes a pair travel back)
    fo, to = (np.concatenate([q[k] for q in parts], axis=1).astype(
        np.result_type(np.int8, *[q[k].dtype for q in parts])) if parts else
        np.zeros((len(us_a), 0), np.int8) for k in (1, 2))
    # playing on: the next unit of the same session, through the next captured frame
    nxt = us_a + 1
    pos = np.searchsorted(cols, nxt)
    ok = (nxt < n) & (pos < len(cols))
    ok[ok] &= cols[pos[ok]] == nxt[ok]
    ok[ok] &= units.session[us_a[ok]] == units.session[nxt[ok]]
    playon = np.zeros(prob.shape, bool)
    for r in np.flatnonzero(ok):
        i, j, c = int(us_a[r]), int(nxt[r]), int(pos[r])
        m = max(int(units.centre[i]), (int(units.centre[i]) + int(units.centre[j]) - 1) // 2)
        prob[r, c] = 1.0
        da, db = m - int(units.centre[i]), min(m + 1, int(units.end[j])) - int(units.start[j])
        fo, to = (v if _narrowest(d, d, v.dtype) == v.dtype else v.astype(_narrowest(d, d, v.dtype))
                  for v, d in ((fo, da), (to, db)))
        fo[r, c], to[r, c] = da, db
        playon[r, c] = True
    rr, cc = np.nonzero(us_a[:, None] == cols[None, :])
    pruned, counts = _prune(prob, units.cls[us_a], units.cls[cols], playon, params, (rr, cc))
    return us, cols, pruned, fo, to, counts


# -- the selection of kept edges ---------------------------------------------------------

class _Selector:
    """Collects a graph's kept edges from rectangles (rows ascending, task order)."""

    def __init__(self, units: UnitTable, params: GraphParams):
        self.units, self.k = units, params.top_k
        self.n = n = len(units)
        names = sorted({str(c) for c in units.cls})
        self.cls = np.searchsorted(names, units.cls.astype(str)).astype(np.int32)
        self.n_cls = len(names)
        self.kept: list[tuple] = []
        self.counts: dict = {}
        if self.k:
            shape = (self.n_cls, self.k, n)
            self.in_p = np.zeros(shape, np.float32)
            self.in_i = np.full(shape, -1, np.int32)
            self.in_fo = np.zeros(shape, np.int32)
            self.in_to = np.zeros(shape, np.int32)

    def add_counts(self, counts: dict) -> None:
        for key, v in counts.items():
            self.counts[key] = self.counts.get(key, 0) + int(v)

    def add(self, rows: np.ndarray, indptr: np.ndarray, cols: np.ndarray, prob: np.ndarray,
            fo: np.ndarray, to: np.ndarray) -> None:
        """Candidate edges of rows ``rows`` (ascending, after every row added before),
        CSR over those rows, columns ascending within a row."""
        rows = np.asarray(rows, np.int64)
        if not self.k:
            keep = np.ones(len(cols), bool)
        else:
            keep = np.zeros(len(cols), bool)
            _out_topk(indptr, cols, prob, self.cls, self.n_cls, self.k, keep)
            r_of = np.repeat(rows, np.diff(indptr))
            keep |= (cols == r_of + 1) & (prob == 1.0) & \
                (self.units.session[r_of] == self.units.session[np.minimum(cols, self.n - 1)])
            _in_merge(indptr, rows, self.cls[rows], cols, prob, fo, to, self.in_p, self.in_i,
                      self.in_fo, self.in_to)
        r_of = np.repeat(rows, np.diff(indptr))
        self.kept.append((r_of[keep], cols[keep], prob[keep], fo[keep], to[keep]))

    def add_rectangle(self, us, cols, prob, fo, to) -> None:
        r, c = np.nonzero(prob > 0)
        indptr = np.zeros(len(us) + 1, np.int64)
        np.cumsum(np.bincount(r, minlength=len(us)), out=indptr[1:])
        self.add(np.asarray(us, np.int64), indptr, np.asarray(cols, np.int64)[c],
                 prob[r, c], fo[r, c], to[r, c])

    def graph(self, meta: dict) -> SparseGraph:
        parts = list(self.kept)
        if self.k:
            c, q, j = np.nonzero(self.in_i >= 0)
            parts.append((self.in_i[c, q, j].astype(np.int64), j.astype(np.int64),
                          self.in_p[c, q, j], self.in_fo[c, q, j], self.in_to[c, q, j]))
        cat = [np.concatenate([p[k] for p in parts]) if parts else np.zeros(0, np.int64)
               for k in range(5)]
        rows, cols = cat[0].astype(np.int64), cat[1].astype(np.int64)
        order = np.lexsort((cols, rows))
        first = np.ones(len(order), bool)  # an edge kept both ways is listed once
        first[1:] = (rows[order][1:] != rows[order][:-1]) | (cols[order][1:] != cols[order][:-1])
        sel = order[first]
        counts = {"units": self.n, "ordered_pairs": self.n * self.n} | self.counts | \
            {"top_k": self.k, "kept": int(len(sel))}
        return SparseGraph.from_coo(rows[sel], cols[sel], cat[2][sel], cat[3][sel],
                                    cat[4][sel], self.units.centre, self.units.start,
                                    counts=counts, meta=meta)


def _meta(p_arr, params: GraphParams) -> dict:
    """How the stitches were made (for pairs not listed, :func:`pair_stitches`)."""
    out = {"continuation_frames": params.continuation_frames}
    sigma = getattr(p_arr, "sigma", None)
    if sigma is None and hasattr(p_arr, "attrs"):
        sigma = p_arr.attrs.get("sigma")
    if sigma is not None:
        out["sigma"] = float(sigma)
    if hasattr(p_arr, "taps"):
        out["diagonal_taps"] = list(p_arr.taps)
    return out


def _blocks(n0: int, n: int, size: int) -> list[list[int]]:
    return [list(range(i, min(i + size, n))) for i in range(n0, n, size)]


def build_sparse_graph(p_arr, units: UnitTable, params: GraphParams | None = None, *,
                       progress: Callable[[Progress], None] | None = None,
                       num_workers: int | None = None, meta: dict | None = None
                       ) -> SparseGraph:
    """Compute, prune and sparsify the unit graph.

    Parameters
    ----------
    p_arr : zarr array, ndarray or TransitionWindows (F, F) float32
        The transition matrix, read a block at a time.
    units : UnitTable
    params : GraphParams, optional
    meta : dict, optional
        Recorded with the graph (``sigma``, ``diagonal_taps``: what the stitches of
        pairs not listed are computed with); taken from ``p_arr`` where it says.

    Returns
    -------
    SparseGraph
        With ``top_k = 0`` exactly the edges (weights and stitch frames) of
        :func:`vss_core.graph.edges.build_graph`.
    """
    params = params or GraphParams()
    sel = _Selector(units, params)

    def put(_, r):
        us, cols, prob, fo, to, counts = r
        sel.add_counts(counts)
        sel.add_rectangle(us, cols, prob, fo, to)

    blocks = _blocks(0, len(units), params.block_units)
    from ..compute import run_tasks  # dask: imported when a stage runs
    run_tasks(_rectangle, [(p_arr, units, us, None, params) for us in blocks],
              [len(us) for us in blocks], stage="graph", progress=progress,
              num_workers=num_workers, combine=put)
    return sel.graph(_meta(p_arr, params) | dict(meta or {}))


def extend_sparse_graph(p_arr, units: UnitTable, old: SparseGraph,
                        params: GraphParams | None = None, *,
                        progress: Callable[[Progress], None] | None = None,
                        num_workers: int | None = None, meta: dict | None = None
                        ) -> SparseGraph:
    """Extend a sparse graph to units appended at the end (sessions appended).

    Equals :func:`build_sparse_graph` on the whole table, computing only the pairs with
    a new unit.

    Parameters
    ----------
    p_arr : zarr array, ndarray or TransitionWindows (F, F) float32
        The (extended) transition matrix.
    units : UnitTable
        All units; the first ``U0 = old.n_units`` are the old graph's, unchanged.
    old : SparseGraph
        Built with the same ``params``.
    params : GraphParams, optional

    Returns
    -------
    SparseGraph
    """
    params = params or GraphParams()
    n, n0 = len(units), old.n_units
    new = np.arange(n0, n, dtype=np.int64)
    if not len(new):
        return old
    sel = _Selector(units, params)
    sel.add_counts({k: v for k, v in old.counts.items()
                    if k not in ("units", "ordered_pairs", "top_k", "kept")})
    # old rows x new columns (few columns: many rows a task), then the new rows; the
    # results are combined in this order, so rows arrive ascending
    old_blocks = _blocks(0, n0, max(params.block_units, 512))
    jobs = [(p_arr, units, us, new, params) for us in old_blocks]
    jobs += [(p_arr, units, us, None, params) for us in _blocks(n0, n, params.block_units)]

    def put_old_rows(us, cols, prob, fo, to):
        """Old rows: their kept edges (old columns), then the new columns."""
        r0, r1 = us[0], us[-1] + 1
        a, b = old.indptr[r0], old.indptr[r1]
        o_cnt = np.diff(old.indptr[r0:r1 + 1])
        rr, cc = np.nonzero(prob > 0)
        n_cnt = np.bincount(rr, minlength=len(us))
        indptr = np.zeros(len(us) + 1, np.int64)
        np.cumsum(o_cnt + n_cnt, out=indptr[1:])
        o_pos = np.repeat(indptr[:-1], o_cnt) + (np.arange(b - a) - np.repeat(
            old.indptr[r0:r1] - a, o_cnt))
        n_pos = np.repeat(indptr[:-1] + o_cnt, n_cnt) + (np.arange(len(rr)) - np.repeat(
            np.cumsum(n_cnt) - n_cnt, n_cnt))
        e = int(indptr[-1])
        c_all, p_all = np.empty(e, np.int64), np.empty(e, np.float32)
        f_all, t_all = np.empty(e, np.int32), np.empty(e, np.int32)
        c_all[o_pos], p_all[o_pos] = old.indices[a:b], old.prob[a:b]
        f_all[o_pos], t_all[o_pos] = old.from_off[a:b], old.to_off[a:b]
        c_all[n_pos], p_all[n_pos] = np.asarray(cols)[cc], prob[rr, cc]
        f_all[n_pos], t_all[n_pos] = fo[rr, cc], to[rr, cc]
        sel.add(np.asarray(us, np.int64), indptr, c_all, p_all, f_all, t_all)

    def put(i, r):
        us, cols, prob, fo, to, counts = r
        sel.add_counts(counts)
        if i < len(old_blocks):
            put_old_rows(us, cols, prob, fo, to)
        else:
            sel.add_rectangle(us, cols, prob, fo, to)

    from ..compute import run_tasks  # dask: imported when a stage runs
    run_tasks(_rectangle, jobs, [len(j[2]) for j in jobs], stage="graph", progress=progress,
              num_workers=num_workers, combine=put)
    return sel.graph(old.meta | _meta(p_arr, params) | dict(meta or {}))


def sparsify(graph: SparseGraph, units: UnitTable, top_k: int) -> SparseGraph:
    """The graph with ``top_k`` (> 0) made from a graph holding more edges.

    Equals :func:`build_sparse_graph` with that ``top_k`` when ``graph`` was built with
    the same rules and ``top_k = 0`` or a larger one (it holds the K best of every row
    and column, and K best of its edges are the K best of all pairs).

    Parameters
    ----------
    graph : SparseGraph
    units : UnitTable
    top_k : int

    Returns
    -------
    SparseGraph
    """
    if top_k < 1:
        raise ValueError(f"sparsify: top_k is {top_k!r}; expected >= 1")
    sel = _Selector(units, GraphParams(top_k=top_k))
    sel.add_counts({k: v for k, v in graph.counts.items()
                    if k not in ("units", "ordered_pairs", "top_k", "kept")})
    n, step = graph.n_units, 1024
    for r0 in range(0, n, step):
        r1 = min(r0 + step, n)
        a, b = graph.indptr[r0], graph.indptr[r1]
        sel.add(np.arange(r0, r1), graph.indptr[r0:r1 + 1] - a,
                graph.indices[a:b].astype(np.int64), graph.prob[a:b],
                graph.from_off[a:b].astype(np.int32), graph.to_off[a:b].astype(np.int32))
    return sel.graph(dict(graph.meta))


def pair_stitches(y: np.ndarray, sessions, sigma: float, taps, units: UnitTable, a, b,
                  continuation_frames: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Best stitches of unit pairs computed from the frames' coordinates (for the pairs
    a sparse graph does not list: a search's last-resort joins).

    Parameters
    ----------
    y : (F, K) float32
    sessions : list of dict
    sigma : float
    taps : sequence of float
    units : UnitTable
    a, b : (J,) int
    continuation_frames : int

    Returns
    -------
    prob : (J,) float32
        The best stitch's probability before pruning.
    frame_from, frame_to : (J,) int64
    """
    from ..similarity.windows import TransitionWindows

    win = TransitionWindows(y, sessions, sigma, taps)
    out = [np.zeros(len(a), np.float32), np.zeros(len(a), np.int64), np.zeros(len(a), np.int64)]
    for k, (i, j) in enumerate(zip(np.asarray(a, np.int64), np.asarray(b, np.int64))):
        r0, r1 = int(units.centre[i]), int(units.end[i]) + 1
        c0, c1 = int(units.start[j]), int(units.centre[j]) + 1
        p, fa, fb = best_stitches(win[r0:r1, c0:c1], r0, units, [int(i)], [int(j)], c0,
                                  continuation_frames=continuation_frames)
        out[0][k], out[1][k], out[2][k] = p[0, 0], fa[0, 0], fb[0, 0]
    return tuple(out)
