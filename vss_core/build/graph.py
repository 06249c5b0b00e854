"""The ``graph`` stage: the unit table and the pruned, sparse unit graph from ``P``
where its stitches read it (:mod:`vss_core.graph.sparse`), extended from the current
version's when only units were appended."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import zarr

from ..graph.sparse import build_sparse_graph, extend_sparse_graph
from ..graph.store import read_sparse_graph, read_units, write_graph
from ..graph.units import load_units
from ..similarity.windows import transition_source
from .stage import open_group, run_stage

if TYPE_CHECKING:
    from .plan import BuildPlan
    from .report import BuildReport

__all__ = ["build_graph_stage"]


def build_graph_stage(plan: BuildPlan, report: BuildReport, tr: zarr.Group,
                      **kw) -> zarr.Group:
    """The ``graph`` stage: units and the pruned, sparse unit graph from P where its
    stitches read it (``tr["P"]`` when stored, else computed from the projections),
    extended from the current version's when only units were appended."""

    def compute(path: Path) -> str:
        units = load_units(plan.corpus, plan.attrs)
        taps = plan.params.transitions.diagonal_taps
        p = transition_source(tr, open_group(plan.staging / "similarity")["projections"][:],
                              plan.attrs["sessions"], taps)
        meta = {"sigma": float(tr.attrs["sigma"]), "diagonal_taps": list(taps)}
        gr = None
        if plan.extends("graph"):
            old_g = open_group(plan.current_path / "graph")
            old_units = read_units(old_g)
            n0 = len(old_units)
            if n0 <= len(units) and all(np.array_equal(v, getattr(units, k)[:n0])
                                        for k, v in old_units.to_dict().items()):
                gr = extend_sparse_graph(p, units, read_sparse_graph(old_g, old_units),
                                         plan.params.graph, meta=meta, **kw)
        status = "incremental" if gr is not None else "built"
        if gr is None:
            gr = build_sparse_graph(p, units, plan.params.graph, meta=meta, **kw)
        g = zarr.open_group(str(path), mode="w", zarr_format=3)
        write_graph(g, units, gr)
        return status

    return run_stage(plan, "graph", report, compute)
