"""Storage of a version's ``graph`` stage.

``units/{phone, cls, session, start, centre, end, interval, centre_pos, duration}`` (unit);
``selection/{order (unit), logw (from_unit, to_unit)}``: the units in class order and the
log edge weights in that order, what a Viterbi search reads (:class:`SelectionGraph`);
``prob``, ``stitch_from``, ``stitch_to`` (from_unit, to_unit); attribute ``counts``.
"""

from __future__ import annotations

import numpy as np
import zarr

from .edges import Stitches, UnitGraph
from .selection import SelectionGraph, class_order, log_weights
from .units import UnitTable

__all__ = ["write_graph", "read_graph", "read_units", "read_selection", "read_stitch_offsets"]

_ROWS = 512  # rows of the stitch arrays written or read at a time

_UNIT_FIELDS = ("phone", "cls", "session", "start", "centre", "end", "interval", "centre_pos",
                "duration")


def write_graph(group, units: UnitTable, gr: UnitGraph) -> None:
    """Store the unit table and the graph in ``group``."""
    u = group.create_group("units")
    for name, values in units.to_dict().items():
        if values.dtype == object:
            arr = u.create_array(name, shape=values.shape, dtype=str, dimension_names=("unit",))
            arr[:] = values
        else:
            u.create_array(name, data=values, dimension_names=("unit",))
    group.create_array("prob", data=gr.prob, dimension_names=("from_unit", "to_unit"))
    n = len(units)
    arrays = [group.create_array(name, shape=(n, n), dtype=np.int32,
                                 dimension_names=("from_unit", "to_unit"))
              for name in ("stitch_from", "stitch_to")]
    step = max(1, int(arrays[0].chunks[0])) * max(1, _ROWS // max(1, int(arrays[0].chunks[0])))
    for r0 in range(0, n, step):  # corpus frames, whole chunk rows at a time
        r = slice(r0, min(r0 + step, n))
        for arr, frames in zip(arrays, gr.stitches.frames(r)):
            arr[r] = frames.astype(np.int32)
    perm = class_order(units)
    sel = group.create_group("selection")
    sel.create_array("order", data=perm.astype(np.int64), dimension_names=("rank",),
                     attributes={"long_name": "units sorted by class"})
    u_n = len(perm)
    rows = max(1, min(u_n, 1024))
    logw = sel.create_array("logw", shape=(u_n, u_n), dtype=np.float32,
                            chunks=(rows, max(1, u_n)),
                            compressors=(zarr.codecs.BloscCodec(cname="lz4", clevel=1,
                                                                shuffle="shuffle"),),
                            dimension_names=("from_rank", "to_rank"),
                            attributes={"long_name": "log edge weight, class order"})
    for r0 in range(0, u_n, rows):  # a chunk row at a time: never a second (U, U) copy
        r = perm[r0:r0 + rows]
        logw[r0:r0 + len(r)] = log_weights(gr.prob[r][:, perm])
    group.attrs.update({"counts": gr.counts})


def read_selection(group) -> SelectionGraph | None:
    """The stored :class:`SelectionGraph` of a ``graph`` group (None: made before it was
    stored)."""
    if "selection" not in group:
        return None
    sel = group["selection"]
    return SelectionGraph.from_stored(sel["order"][:], sel["logw"][:])


def read_stitch_offsets(group, units: UnitTable, rows: int = _ROWS) -> Stitches:
    """The stitch frames of a ``graph`` group as :class:`~vss_core.graph.edges.Stitches`
    (``2 U^2`` bytes where offsets fit a byte), read in blocks of ``rows`` rows (the
    stored ``int32`` arrays are never whole in memory)."""
    n = len(units)
    out = Stitches(units.centre, units.start)
    for r0 in range(0, n, rows):
        r = slice(r0, min(r0 + rows, n))
        a = np.asarray(group["stitch_from"][r], dtype=np.int64)
        b = np.asarray(group["stitch_to"][r], dtype=np.int64)
        out.put(r, slice(None), *out.offsets(np.arange(n)[r], np.arange(n), a, b))
    return out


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


def read_graph(group) -> UnitGraph:
    """The (pruned) unit graph stored in a ``graph`` group."""
    return UnitGraph(prob=group["prob"][:],
                     stitches=read_stitch_offsets(group, read_units(group)),
                     counts=dict(group.attrs["counts"]))
