"""Storage of a version's ``graph`` stage.

``units/{phone, cls, session, start, centre, end, interval, centre_pos}`` (unit);
``prob``, ``stitch_from``, ``stitch_to`` (from_unit, to_unit); attribute ``counts``.
"""

from __future__ import annotations

import numpy as np

from .edges import UnitGraph
from .units import UnitTable

__all__ = ["write_graph", "read_graph", "read_units"]

_UNIT_FIELDS = ("phone", "cls", "session", "start", "centre", "end", "interval", "centre_pos")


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
    group.attrs.update({"counts": gr.counts})


def read_units(group) -> UnitTable:
    """The unit table stored in a ``graph`` group."""
    u = group["units"]
    cols = {}
    for name in _UNIT_FIELDS:
        v = u[name][:]
        cols[name] = (np.asarray([str(x) for x in v], dtype=object) if name in ("phone", "cls")
                      else np.asarray(v))
    return UnitTable(**cols)


def read_graph(group) -> UnitGraph:
    """The (pruned) unit graph stored in a ``graph`` group."""
    return UnitGraph(prob=group["prob"][:], stitch_from=group["stitch_from"][:],
                     stitch_to=group["stitch_to"][:], counts=dict(group.attrs["counts"]))
