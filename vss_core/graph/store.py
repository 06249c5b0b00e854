"""Storage of a version's ``graph`` stage.

``units/{phone, cls, session, start, centre, end, interval, centre_pos, duration}`` (unit);
``selection/{order (unit), logw (from_unit, to_unit)}``: the units in class order and the
log edge weights in that order, what a Viterbi search reads (:class:`SelectionGraph`);
``prob``, ``stitch_from``, ``stitch_to`` (from_unit, to_unit); attribute ``counts``.
"""

from __future__ import annotations

import numpy as np
import zarr

from .edges import UnitGraph
from .selection import SelectionGraph, class_order, log_weights
from .units import UnitTable

__all__ = ["write_graph", "read_graph", "read_units", "read_selection", "StitchOffsets",
           "read_stitch_offsets"]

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
    for name in ("prob", "stitch_from", "stitch_to"):
        data = getattr(gr, name)
        group.create_array(name, data=data if name == "prob" else data.astype(np.int32),
                           dimension_names=("from_unit", "to_unit"))
    perm = class_order(units)
    sel = group.create_group("selection")
    sel.create_array("order", data=perm.astype(np.int64), dimension_names=("rank",),
                     attributes={"long_name": "units sorted by class"})
    u_n = len(perm)
    logw = log_weights(np.ascontiguousarray(gr.prob[np.ix_(perm, perm)]))
    sel.create_array("logw", data=logw, chunks=(max(1, min(u_n, 1024)), max(1, u_n)),
                     compressors=(zarr.codecs.BloscCodec(cname="lz4", clevel=1,
                                                         shuffle="shuffle"),),
                     dimension_names=("from_rank", "to_rank"),
                     attributes={"long_name": "log edge weight, class order"})
    group.attrs.update({"counts": gr.counts})


def read_selection(group) -> SelectionGraph | None:
    """The stored :class:`SelectionGraph` of a ``graph`` group (None: made before it was
    stored)."""
    if "selection" not in group:
        return None
    sel = group["selection"]
    return SelectionGraph.from_stored(sel["order"][:], sel["logw"][:])


class StitchOffsets:
    """Every pair's stitch frames held compactly: offsets into the units, a byte each.

    A stitch from unit ``a`` to unit ``b`` leaves ``a`` at ``stitch_from[a, b]`` (in its
    offset, ``centre[a] .. end[a]``) and enters ``b`` at ``stitch_to[a, b]`` (in its
    onset, ``start[b] .. centre[b]``); held as the distance from ``centre[a]`` and from
    ``start[b]``.  Units run phone centre to phone centre, a few frames to a few tens,
    so a signed byte holds the distance: ``2 U^2`` bytes instead of the stored
    ``8 U^2`` (a wider type where a distance does not fit, so the frames are always
    the stored ones).  For long-lived planners, which cannot afford to decode chunks
    of the stored arrays for every lookup.

    Attributes
    ----------
    from_off, to_off : (U, U) int8 (int16 or int32 where needed)
    """

    def __init__(self, centre: np.ndarray, start: np.ndarray, from_off: np.ndarray,
                 to_off: np.ndarray):
        self.centre = np.asarray(centre, dtype=np.int64)
        self.start = np.asarray(start, dtype=np.int64)
        self.from_off, self.to_off = from_off, to_off

    @property
    def nbytes(self) -> int:
        return int(self.from_off.nbytes + self.to_off.nbytes)

    def lookup(self, a, b) -> tuple[np.ndarray, np.ndarray]:
        """``(stitch_from[a, b], stitch_to[a, b])`` as (J,) int64 corpus frames."""
        a, b = np.asarray(a, dtype=np.int64), np.asarray(b, dtype=np.int64)
        return (self.centre[a] + self.from_off[a, b].astype(np.int64),
                self.start[b] + self.to_off[a, b].astype(np.int64))


def _narrowest(lo: int, hi: int, current):
    for dt in (np.int8, np.int16, np.int32, np.int64):
        if np.iinfo(dt).min <= lo and hi <= np.iinfo(dt).max and \
                np.dtype(dt).itemsize >= np.dtype(current).itemsize:
            return dt
    return np.int64


def read_stitch_offsets(group, units: UnitTable, rows: int = 512) -> StitchOffsets:
    """The stitch frames of a ``graph`` group as :class:`StitchOffsets`, read in blocks
    of ``rows`` rows (the stored ``int32`` arrays are never whole in memory)."""
    n = len(units)
    centre = np.asarray(units.centre, dtype=np.int64)
    start = np.asarray(units.start, dtype=np.int64)
    out = {}
    for name, rows_base, cols_base in (("stitch_from", centre, None),
                                       ("stitch_to", None, start)):
        arr, off = group[name], np.empty((n, n), dtype=np.int8)
        for r0 in range(0, n, rows):
            d = np.asarray(arr[r0:min(r0 + rows, n)], dtype=np.int64)
            d -= rows_base[r0:r0 + len(d), None] if rows_base is not None else cols_base
            if d.size:
                wide = _narrowest(int(d.min()), int(d.max()), off.dtype)
                if wide != off.dtype:
                    off = off.astype(wide)
            off[r0:r0 + len(d)] = d
        out[name] = off
    return StitchOffsets(centre, start, out["stitch_from"], out["stitch_to"])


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
    return UnitGraph(prob=group["prob"][:], stitch_from=group["stitch_from"][:],
                     stitch_to=group["stitch_to"][:], counts=dict(group.attrs["counts"]))
