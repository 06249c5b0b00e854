"""Storage of a version's ``graph`` stage.

``units/{phone, cls, session, start, centre, end, interval, centre_pos, duration}``
(unit); the sparse graph (:class:`~vss_core.graph.csr.SparseGraph`) as compressed rows:
``edges/indptr`` (unit_ptr: U + 1, int64), ``edges/successor`` (edge: int32),
``edges/prob`` (float32), ``edges/from_off``, ``edges/to_off`` (int8, wider where
needed); attributes ``graph_format`` (``"csr"``), ``counts`` and ``graph_meta`` (how the
stitches were made: sigma, diagonal taps, continuation frames).  The stage's parameters
(``GraphParams``, ``top_k`` among them) are in its ``params`` attribute like every
stage's.

**Versions made before the sparse graph** hold the dense arrays ``prob``,
``stitch_from``, ``stitch_to`` (from_unit, to_unit) and ``selection/{order, logw}``, and
no ``graph_format``.  They are still read: :func:`read_sparse_graph` lists their
non-zero weights (every edge the dense graph kept, so selection is unchanged) and the
stitches of unlisted pairs come from their stored arrays.  That costs ``O(U^2)`` reads
once per load; ``vss build`` replaces such a version by a sparse one.
"""

from __future__ import annotations

import logging

import numpy as np

from .csr import SparseGraph
from .edges import Stitches, UnitGraph
from .units import UnitTable

__all__ = ["write_graph", "read_graph", "read_sparse_graph", "read_units", "read_selection",
           "read_stitch_offsets", "graph_format", "edge_weights", "stored_stitches",
           "GRAPH_FORMAT"]

log = logging.getLogger(__name__)

GRAPH_FORMAT = "csr"
_ROWS = 512  # rows of the dense arrays of an old version read at a time

_UNIT_FIELDS = ("phone", "cls", "session", "start", "centre", "end", "interval", "centre_pos",
                "duration")
_EDGE_ARRAYS = (("successor", "indices"), ("prob", "prob"), ("from_off", "from_off"),
                ("to_off", "to_off"))


def graph_format(group) -> str:
    """``"csr"`` (the sparse graph) or ``"dense"`` (a version made before it).

    Raises
    ------
    CorpusError
        A group holding neither.
    """
    from ..errors import CorpusError

    if "edges" in group and group.attrs.get("graph_format") == GRAPH_FORMAT:
        return GRAPH_FORMAT
    if "prob" in group and "stitch_from" in group:
        return "dense"
    raise CorpusError(f"graph group {str(getattr(group, 'store_path', group))!r} holds no unit graph "
                      f"(graph_format {group.attrs.get('graph_format')!r}; expected "
                      f"{GRAPH_FORMAT!r} edges or a dense 'prob'); rebuild it with 'vss build "
                      "--force'")


def write_graph(group, units: UnitTable, gr) -> None:
    """Store the unit table and the sparse graph in ``group``.

    Parameters
    ----------
    group : zarr.Group
    units : UnitTable
    gr : SparseGraph or UnitGraph
        A dense graph is stored as its edges (weight > 0).
    """
    if isinstance(gr, UnitGraph):
        gr = SparseGraph.from_dense(gr, units.centre, units.start)
    u = group.create_group("units")
    for name, values in units.to_dict().items():
        if values.dtype == object:
            arr = u.create_array(name, shape=values.shape, dtype=str, dimension_names=("unit",))
            arr[:] = values
        else:
            u.create_array(name, data=values, dimension_names=("unit",))
    e = group.create_group("edges")
    e.create_array("indptr", data=gr.indptr, dimension_names=("unit_ptr",),
                   attributes={"long_name": "row i's edges are indptr[i]:indptr[i + 1]"})
    for name, attr in _EDGE_ARRAYS:
        e.create_array(name, data=getattr(gr, attr), dimension_names=("edge",))
    e["successor"].attrs["long_name"] = "successor unit (ascending within a row)"
    e["prob"].attrs["long_name"] = "edge weight (best-stitch probability)"
    e["from_off"].attrs["long_name"] = "stitch frame minus the first unit's centre"
    e["to_off"].attrs["long_name"] = "stitch frame minus the second unit's start"
    group.attrs.update({"counts": gr.counts, "graph_format": GRAPH_FORMAT,
                        "graph_meta": gr.meta, "n_edges": gr.n_edges})


def read_units(group) -> UnitTable:
    """The unit table stored in a ``graph`` group."""
    u = group["units"]
    cols = {}
    for name in _UNIT_FIELDS:
        if name == "duration" and name not in u:  # a version made before it was stored
            cols[name] = np.full(len(cols["phone"]), np.nan)
            continue
        v = u[name][:]
        cols[name] = (np.asarray([str(x) for x in v], dtype=object) if name in ("phone", "cls")
                      else np.asarray(v))
    return UnitTable(**cols)


def read_sparse_graph(group, units: UnitTable | None = None) -> SparseGraph:
    """The unit graph of a ``graph`` group as a :class:`SparseGraph` (either format)."""
    units = read_units(group) if units is None else units
    if graph_format(group) == GRAPH_FORMAT:
        e = group["edges"]
        arrays = {attr: e[name][:] for name, attr in _EDGE_ARRAYS}
        return SparseGraph(e["indptr"][:], centre=units.centre, start=units.start,
                           counts=dict(group.attrs.get("counts", {})),
                           meta=dict(group.attrs.get("graph_meta", {})), **arrays)
    log.warning("graph %s was made before the sparse graph: reading its dense (U, U) arrays "
                "(%d units); 'vss build' replaces it by a sparse one",
                getattr(group, "store_path", group.path), len(units))
    n = len(units)
    parts = []
    for r0 in range(0, n, _ROWS):
        r = slice(r0, min(r0 + _ROWS, n))
        p = np.asarray(group["prob"][r])
        rr, cc = np.nonzero(p > 0)
        fa = np.asarray(group["stitch_from"][r], np.int64)[rr, cc]
        fb = np.asarray(group["stitch_to"][r], np.int64)[rr, cc]
        rr = rr + r0
        parts.append((rr, cc, p[rr - r0, cc], fa - units.centre[rr], fb - units.start[cc]))
    cat = [np.concatenate([p[k] for p in parts]) if parts else np.zeros(0, np.int64)
           for k in range(5)]
    counts = dict(group.attrs.get("counts", {}))
    return SparseGraph.from_coo(*cat, units.centre, units.start,
                                counts=counts | {"kept": int(len(cat[0]))},
                                meta={"dense_stitches": True})


def read_graph(group) -> UnitGraph:
    """The unit graph of a ``graph`` group as a dense :class:`UnitGraph` (for inspection
    and tests: ``6 U^2`` bytes; pairs not listed weigh 0).  A version made before the
    sparse graph gives its stored arrays, the stitches of pruned pairs included."""
    if graph_format(group) == "dense":
        units = read_units(group)
        return UnitGraph(prob=group["prob"][:], stitches=read_stitch_offsets(group, units),
                         counts=dict(group.attrs["counts"]))
    return read_sparse_graph(group).to_dense()


def read_selection(group, units: UnitTable | None = None, graph: SparseGraph | None = None):
    """The graph of a ``graph`` group prepared for Viterbi searches
    (:class:`~vss_core.graph.search.SparseSelectionGraph`)."""
    from .search import SparseSelectionGraph

    units = read_units(group) if units is None else units
    graph = read_sparse_graph(group, units) if graph is None else graph
    return SparseSelectionGraph(graph, units)


def read_stitch_offsets(group, units: UnitTable, rows: int = _ROWS) -> Stitches:
    """The stitch frames of every pair as dense :class:`~vss_core.graph.edges.Stitches`
    (``2 U^2`` bytes: inspection and tests).  For the sparse format the pairs not listed
    hold offset 0; an old version's arrays are read in blocks of ``rows`` rows."""
    if graph_format(group) == GRAPH_FORMAT:
        return read_sparse_graph(group, units).to_dense().stitches
    n = len(units)
    out = Stitches(units.centre, units.start)
    for r0 in range(0, n, rows):
        r = slice(r0, min(r0 + rows, n))
        a = np.asarray(group["stitch_from"][r], dtype=np.int64)
        b = np.asarray(group["stitch_to"][r], dtype=np.int64)
        out.put(r, slice(None), *out.offsets(np.arange(n)[r], np.arange(n), a, b))
    return out


def stored_stitches(group, a, b) -> tuple[np.ndarray, np.ndarray] | None:
    """An old (dense) version's stored stitch frames of the pairs ``(a[k], b[k])``, read
    at those pairs only; None for the sparse format (which stores kept edges only)."""
    if graph_format(group) == GRAPH_FORMAT:
        return None
    pairs = (np.asarray(a, np.int64), np.asarray(b, np.int64))
    return (np.asarray(group["stitch_from"].get_coordinate_selection(pairs), np.int64),
            np.asarray(group["stitch_to"].get_coordinate_selection(pairs), np.int64))


def edge_weights(group, a, b) -> np.ndarray:
    """(J,) float64 edge weights of the pairs ``(a[k], b[k])`` of a ``graph`` group, either
    format (0 where there is no edge)."""
    a, b = np.asarray(a, np.int64), np.asarray(b, np.int64)
    if not len(a):
        return np.zeros(0)
    if graph_format(group) == "dense":
        return np.asarray(group["prob"].get_coordinate_selection((a, b)), np.float64)
    return read_sparse_graph(group).weights(a, b).astype(np.float64)
