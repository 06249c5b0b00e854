"""The ``similarity`` stage: wavelets + median + hierarchical PCA of the stabilised frames.

Stored as :mod:`vss_core.similarity.store` describes: ``projections (frame, component)``
and the basis (:mod:`vss_core.similarity.pca`).  A kept metric's basis is linked and
only the frames it has not seen are projected.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import zarr

from ..corpus import versions as vs
from ..corpus.layout import open_group
from ..corpus.store import no_consolidated_warning
from ..similarity.pca import fit_hierarchical_pca, project_frames
from ..similarity.pose import track_stabiliser
from ..similarity.store import read_basis, read_pose, write_projections, write_similarity
from .stage import run_stage

if TYPE_CHECKING:
    from .plan import BuildPlan
    from .report import BuildReport

__all__ = ["build_similarity"]


def _stabiliser(plan: BuildPlan, pose: zarr.Group):
    """The stabiliser and the frames with a pose, from a ``pose`` stage group."""
    ref, track = read_pose(pose)
    stab = track_stabiliser(ref, track, plan.params.pose) if ref is not None else None
    return stab, track.valid


def build_similarity(plan: BuildPlan, report: BuildReport, pose: zarr.Group,
                     **kw) -> zarr.Group:
    """The ``similarity`` stage on the frames stabilised by ``pose``: fit the hierarchical
    PCA (on the frames with a pose), or extend a kept metric's projections by the frames
    it has not seen.  ``kw``: ``progress``, ``num_workers``."""
    a, p = plan.attrs, plan.params
    stamp = {"drift": plan.drift, "unexplained_new": plan.unexplained_new,
             "reason": plan.reason}

    def compute(path: Path) -> str:
        stab, valid = _stabiliser(plan, pose)
        if plan.metric is None:
            res = fit_hierarchical_pca(plan.corpus, p.wavelet, p.pca, stab=stab,
                                       fit_mask=valid, **kw)
            g = zarr.open_group(str(path), mode="w", zarr_format=3)
            write_similarity(g, res)
            g.attrs.update(stamp)
            return "built"
        src = open_group(plan.metric_source / "similarity")
        n_known = plan.known_frames()
        parts = [src["projections"][:n_known]]
        added = [s for s in a["sessions"] if s["frame_start"] >= n_known]
        if plan.projected is not None:
            parts.append(plan.projected)
        elif added:
            basis = read_basis(src, a["depth_shape"], a["texture_shape"], p.wavelet)
            parts.append(project_frames(plan.corpus, basis, added, p.wavelet, stab=stab,
                                        **kw)[0])
        vs.link_tree(plan.metric_source / "similarity", path, skip=("projections",))
        with no_consolidated_warning():
            g = zarr.open_group(str(path), mode="r+", use_consolidated=False)
        write_projections(g, np.concatenate(parts))
        g.attrs.update(stamp | {"metric_version": plan.metric["version"]})
        return "incremental" if plan.mode == "incremental" else "built"

    return run_stage(plan, "similarity", report, compute)
