"""The ``pose`` stage: every frame's rigid head pose (:mod:`vss_core.similarity.pose`).

A full build fits a reference pose found from the data and every frame's pose against
it; a kept metric keeps its reference and adds the new sessions' poses.  Every later
stage sees the frames with this head motion removed.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import zarr

from ..corpus.store import pixel_mm
from ..similarity.pose import fit_poses, identity_track, pose_summary
from ..similarity.store import write_pose
from .plan import kept_poses
from .stage import run_stage

if TYPE_CHECKING:
    from .plan import BuildPlan
    from .report import BuildReport

__all__ = ["build_pose"]


def build_pose(plan: BuildPlan, report: BuildReport, **kw) -> zarr.Group:
    """The ``pose`` stage: every frame's head pose (fit a reference, or keep the metric's
    and add the new sessions' poses).  ``kw``: ``progress``, ``num_workers``."""
    a, pp = plan.attrs, plan.params.pose

    def compute(path: Path) -> str:
        status = "built"
        if plan.metric is not None:
            _, track, ref = kept_poses(plan, None, **kw)
            status = "incremental" if plan.mode == "incremental" else "built"
        elif pp.enabled:
            depth = zarr.open_array(f"{plan.corpus}/depth", mode="r")
            ref, track = fit_poses(depth, a["sessions"], pixel_mm(a), pp, **kw)
        else:
            ref, track = None, identity_track(int(a["n_frames"]))
        summary = pose_summary(ref, track, a["sessions"])
        if ref is None and pp.enabled:
            summary["note"] = ("head stabilisation skipped: no rigid face region found in "
                               "the frames; frames used as captured")
        g = zarr.open_group(str(path), mode="w", zarr_format=3)
        write_pose(g, ref, track, pp, summary)
        return status

    return run_stage(plan, "pose", report, compute)
