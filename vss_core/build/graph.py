"""The ``graph`` stage: the unit table and the pruned unit graph from ``P``
(:mod:`vss_core.graph.edges`), extended from the current version's when only units
were appended."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import zarr

from ..corpus.layout import open_group
from ..graph.edges import build_graph, extend_graph
from ..graph.store import read_graph, read_units, write_graph
from ..graph.units import load_units
from .stage import run_stage

if TYPE_CHECKING:
    from .plan import BuildPlan
    from .report import BuildReport

__all__ = ["build_graph_stage"]


def build_graph_stage(plan: BuildPlan, report: BuildReport, tr: zarr.Group,
                      **kw) -> zarr.Group:
    """The ``graph`` stage: units and the pruned unit graph from ``tr["P"]``, extended
    from the current version's when only units were appended."""

    def compute(path: Path) -> str:
        units = load_units(plan.corpus, plan.attrs)
        gr = None
        if plan.extends("graph"):
            old_g = open_group(plan.current_path / "graph")
            old_units = read_units(old_g)
            n0 = len(old_units)
            if n0 <= len(units) and all(np.array_equal(v, getattr(units, k)[:n0])
                                        for k, v in old_units.to_dict().items()):
                gr = extend_graph(tr["P"], units, read_graph(old_g), plan.params.graph, **kw)
        status = "incremental" if gr is not None else "built"
        if gr is None:
            gr = build_graph(tr["P"], units, plan.params.graph, **kw)
        g = zarr.open_group(str(path), mode="w", zarr_format=3)
        write_graph(g, units, gr)
        return status

    return run_stage(plan, "graph", report, compute)
