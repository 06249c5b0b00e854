"""Selection's target cost and weight, chosen once per build on the staged stages.

The parameters' own when given, else the one that resynthesis of the tuning split's
sentences finds best (:mod:`vss_core.evaluation.tuning`; the test split is never
used), with the mouth-region metric (:mod:`vss_core.graph.mouth`) and the trajectory
predictor of the whole corpus recorded so that a synthesis reads them, not fits them.
The choice is not a zarr group: it goes into the version's record.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from .plan import BuildPlan

__all__ = ["choose_selection"]


def choose_selection(plan: BuildPlan, groups: dict) -> dict:
    """Selection's target cost and weight: the parameters' own, or the one resynthesis of
    the tuning split's sentences finds best on the staged stages
    (:mod:`vss_core.evaluation.tuning`; the test split is never used)."""
    from ..evaluation.tuning import tune_selection
    from ..synthesis.planning import Planner

    sp = plan.params.selection
    if sp.context_weight is not None and sp.target_cost is None:
        return {"context_weight": float(sp.context_weight), "chosen": "given"}
    if sp.target_cost is not None and (sp.context_weight if sp.target_cost == "context"
                                       else sp.trajectory_weight) is not None:
        return {"target_cost": sp.target_cost, "chosen": "given",
                "context_weight": float(sp.context_weight if sp.context_weight is not None
                                        else 1.0),
                "trajectory_weight": float(sp.trajectory_weight
                                           if sp.trajectory_weight is not None else 1.0)}
    planner = Planner.from_groups(plan.corpus, plan.attrs | {"params": plan.params.to_dict()},
                                  groups["graph"], groups["similarity"], groups["pose"])
    mouth = _mouth_metric(plan, planner, groups["pose"], sp)
    if mouth is not None:
        planner.mouth_metric = np.asarray(mouth["mouth_metric"])
    res = tune_selection(planner, sp)
    # the predictor of the whole corpus, recorded so that a synthesis reads it, not fits it
    _, traj = planner.models(planner.usable, planner.posed)
    return res | (mouth or {}) | {"trajectory_model": traj.to_dict(),
                                  "chosen": "tuning split" if res["sentences"] else "default"}


def _mouth_metric(plan: BuildPlan, planner, pose_group, sp) -> dict | None:
    """The mouth-region metric of the staged version (:mod:`vss_core.graph.mouth`), from
    frames of the tuning part only; None when the mouth cannot be located."""
    from ..errors import CorpusError
    from ..evaluation.evaluate import mouth_box
    from ..evaluation.protocol import make_split
    from ..evaluation.sentences import read_intervals
    from ..graph.mouth import mouth_metric
    from ..synthesis.playback import PlaybackFrames

    play = PlaybackFrames(plan.corpus, None, pose_group=pose_group, cache=4)
    try:
        box = mouth_box(play, planner.units)
    except CorpusError:
        return None
    snap = planner.attrs
    split = make_split(snap, read_intervals(plan.corpus, snap["n_intervals"]),
                       test_every=sp.test_every)
    frames = planner.posed & ~split.is_test_frame(len(planner.y))
    m = mouth_metric(play, planner.y, box, frames, depth_share=sp.mouth_depth_share)
    return {"mouth_metric": [[float(v) for v in row] for row in m], "mouth_box": list(box)}
