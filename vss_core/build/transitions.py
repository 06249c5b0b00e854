"""The ``transitions`` stage: ``P (from_frame, to_frame)`` from the frames' coordinates
(:mod:`vss_core.similarity.transitions`), extended from the current version's when the
build is incremental."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import zarr

from ..corpus.layout import open_group
from ..similarity.transitions import extend_transitions, write_transitions
from .stage import run_stage

if TYPE_CHECKING:
    from .plan import BuildPlan
    from .report import BuildReport

__all__ = ["build_transitions"]


def build_transitions(plan: BuildPlan, report: BuildReport, y: np.ndarray,
                      **kw) -> zarr.Group:
    """The ``transitions`` stage: P from the frames' coordinates ``y (F, K) float32``,
    extended from the current version's when the build is incremental."""

    def compute(path: Path) -> str:
        g = zarr.open_group(str(path), mode="w", zarr_format=3)
        a, tp = plan.attrs, plan.params.transitions
        status = "built"
        if plan.metric is None:
            info = write_transitions(g, y, a["sessions"], tp, **kw)
        elif plan.extends("transitions"):
            old = open_group(plan.current_path / "transitions")
            info = extend_transitions(g, old, y, a["sessions"], plan.current_attrs["n_frames"],
                                      plan.metric["sigma"], tp, **kw)
            status = "incremental"
        else:
            info = write_transitions(g, y, a["sessions"], tp, sigma=plan.metric["sigma"], **kw)
        g.create_array("thumbnail", data=info["thumbnail"],
                       dimension_names=("from_pixel", "to_pixel"),
                       attributes={"frames_per_pixel": info["pool"]})
        mean = info["mean_distance"]
        g.attrs.update({"sigma": info["sigma"],
                        "mean_distance": plan.metric["mean_distance"] if mean is None else mean,
                        "linked_chunks": info.get("linked_chunks", 0)})
        return status

    return run_stage(plan, "transitions", report, compute)
