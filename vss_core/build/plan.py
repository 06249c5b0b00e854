"""What a build does, decided once under the corpus lock: :func:`plan_build`.

The plan says whether the build is full or incremental, the metric it keeps (if any),
the effective parameters and the fingerprint of every stage (:func:`stage_fingerprints`:
its inputs and parameters; a stage whose fingerprint equals the current version's is
linked, not recomputed).  An incremental candidate is settled here: the new sessions'
frames are projected on the kept basis and, when they drift too far from it
(:class:`~vss_core.params.IncrementalParams`), the plan becomes a full refit.
"""

from __future__ import annotations

import hashlib
import json
import logging
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import zarr

from ..corpus import versions as vs
from ..corpus.layout import open_group
from ..params import BuildParams
from ..progress import Progress
from ..similarity.pca import project_frames
from ..similarity.pose import (
    PoseReference,
    PoseTrack,
    concat_tracks,
    estimate_poses,
    identity_track,
    track_stabiliser,
)
from ..similarity.store import read_basis, read_pose

if TYPE_CHECKING:
    from .report import BuildReport

__all__ = ["BuildPlan", "plan_build", "stage_fingerprints", "corpus_fingerprint",
           "kept_poses", "texture_weight"]

log = logging.getLogger(__name__)
_DRIFT_EPS = 1e-6


def _digest(obj) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True).encode()).hexdigest()[:32]


def _frames_key(s: dict) -> str:
    # records from before the frames/labels split have only the combined fingerprint
    return s.get("frames_fingerprint", s["fingerprint"])


def _labels_key(s: dict) -> tuple:
    return (s["name"], s.get("labels_fingerprint", s["fingerprint"]), s.get("interval_start"),
            s.get("n_intervals"))


def corpus_fingerprint(attrs: dict) -> str:
    """Fingerprint of a corpus's frames: sessions, sizes and layout (not the labels: a
    labels-only change keeps the pose, the metric and the transitions)."""
    return _digest({"sessions": [(s["name"], _frames_key(s), s["n_frames"], s["frame_start"])
                                 for s in attrs["sessions"]],
                    "depth": attrs["depth_shape"], "texture": attrs["texture_shape"],
                    "ingest": attrs["ingest_params"]})


def stage_fingerprints(attrs: dict, params: BuildParams, metric: str | None = None) -> dict:
    """Fingerprints of every stage's inputs and parameters.

    Parameters
    ----------
    attrs : dict
        Corpus (or version) attributes.
    params : BuildParams
    metric : str, optional
        Fingerprint of a kept metric (None: the metric is fit on these frames).

    Returns
    -------
    dict of str to str
        One 32-hex-digit fingerprint per stage (and for the choice of the context
        weight, ``selection``, which depends on the graph and its own parameters).
    """
    p = params.to_dict()
    pose = _digest({"corpus": corpus_fingerprint(attrs), "pose": p["pose"], "metric": metric})
    sim = _digest({"pose": pose, "wavelet": p["wavelet"], "pca": p["pca"], "metric": metric})
    tr = _digest({"similarity": sim, "transitions": p["transitions"]})
    graph = _digest({"transitions": tr, "graph": p["graph"],
                     "labels": [_labels_key(s) for s in attrs["sessions"]]})
    return {"pose": pose, "similarity": sim, "transitions": tr, "graph": graph,
            "selection": _digest({"graph": graph, "selection": p["selection"]})}


def _session_key(s: dict) -> tuple:
    return (s["name"], _frames_key(s), s["frame_start"], s["n_frames"])


def _drift(unexplained_new: float, unexplained_fit: float) -> float:
    return (unexplained_new + _DRIFT_EPS) / (unexplained_fit + _DRIFT_EPS)


def texture_weight(params: BuildParams, attrs: dict, report: BuildReport) -> BuildParams:
    """``params`` with texture weighed 0 when a session's texture is shaded, not captured
    (an untextured mesh import, ``"texture": "shaded"``): its grey says nothing about
    the mouth, and one metric over the corpus cannot weigh texture for some sessions
    only.  Noted in ``report.figures["texture"]``."""
    shaded = [s["name"] for s in attrs.get("sessions", []) if s.get("texture") == "shaded"]
    if not shaded or params.pca.texture_weight == 0:
        return params
    note = (f"texture weighed 0 (was {params.pca.texture_weight:g}): {len(shaded)} "
            f"session(s) have shaded, not captured, texture ({', '.join(shaded[:3])}"
            f"{' ...' if len(shaded) > 3 else ''}; imported from untextured meshes)")
    log.warning("%s", note)
    report.figures["texture"] = {"weight": 0.0, "shaded_sessions": shaded, "note": note}
    return replace(params, pca=replace(params.pca, texture_weight=0.0))


@dataclass(frozen=True)
class BuildPlan:
    """What one build does, decided once under the corpus lock.

    Attributes
    ----------
    corpus : Path
    attrs : dict
        The corpus's committed state the build is made from.
    params : BuildParams
        The effective parameters (a kept metric's wavelet, PCA and sigma-scale
        parameters replace the requested ones).
    mode : {"full", "incremental"}
    reason : str
    current : str or None
        The serving version when the build started.
    current_attrs : dict or None
    metric : dict or None
        The kept metric's record (None: the build fits a new one).
    metric_source : Path or None
        The version folder holding the kept basis.
    fingerprints : dict of str to str
        Per stage.
    force : bool
        Recompute every stage (nothing linked or resumed).
    projected : (n, K) float32 or None
        Coordinates of the frames a kept metric has not seen, when planning already
        projected them (to measure the drift).
    new_poses : PoseTrack or None
        The head poses of those frames on the kept reference (found while planning).
    drift, unexplained_new : float or None
        The new frames' drift against the kept basis and the fraction of their
        variance it leaves unexplained (None when nothing was projected).
    """

    corpus: Path
    attrs: dict
    params: BuildParams
    mode: str
    reason: str
    current: str | None
    current_attrs: dict | None
    metric: dict | None
    metric_source: Path | None
    fingerprints: dict
    force: bool
    projected: np.ndarray | None = None
    new_poses: PoseTrack | None = None
    drift: float | None = None
    unexplained_new: float | None = None

    @property
    def staging(self) -> Path:
        return vs.staging_path(self.corpus)

    @property
    def current_path(self) -> Path | None:
        return vs.version_path(self.corpus, self.current) if self.current else None

    @property
    def unchanged(self) -> bool:
        """Whether the current version already is this build's result."""
        return (not self.force and self.current_attrs is not None
                and self.current_attrs["fingerprints"] == self.fingerprints)

    def known_frames(self) -> int:
        """Frames whose coordinates the kept metric already holds."""
        if self.mode == "incremental":
            return int(self.current_attrs["n_frames"])
        return int(self.metric["n_fit_frames"])

    def extends(self, stage: str) -> bool:
        """Whether this (incremental) build can extend the current version's ``stage``."""
        if self.mode != "incremental":
            return False
        mine = getattr(self.params, stage)
        # the current version's parameters read as this code reads them: a field added
        # since (such as TransitionParams.sigma_pairs) takes its default, so an
        # upgrade alone does not stop an extension (the kept metric's sigma is used)
        theirs = type(mine).from_dict(self.current_attrs["params"][stage]).to_dict()
        return theirs == mine.to_dict() and (stage == "transitions"
                                             or self.extends("transitions"))


def _metadata_decision(attrs: dict, params: BuildParams, cur: dict | None, *,
                       full: bool, force: bool) -> tuple[str, str, dict | None]:
    """Mode, reason and kept metric from the metadata alone (no frames read)."""
    if cur is None:
        return "full", "first build", None
    if full or force:
        return "full", "full rebuild requested", None
    metric = cur["metric"]
    if metric["params"] != params.metric_dict():
        return "full", "metric parameters changed", None
    old, new = cur["sessions"], attrs["sessions"]
    if len(new) < len(old) or [_session_key(s) for s in new[:len(old)]] != \
            [_session_key(s) for s in old]:
        return "full", "sessions differ from those of the current version", None
    if len(new) == len(old):
        if metric["fingerprint"] == cur["fingerprints"]["similarity"]:
            return "full", "no new sessions", None  # refitting reproduces it
        return "full", f"no new sessions; metric of {metric['version']} kept", metric
    return "incremental", (f"{len(new) - len(old)} new session(s); metric of "
                           f"{metric['version']} kept"), metric


def plan_build(corpus, attrs: dict, params: BuildParams, *, force: bool = False,
               full: bool = False, basis_from: str | None = None,
               progress: Callable[[Progress], None] | None = None,
               num_workers: int | None = None) -> BuildPlan:
    """Decide what a build does (call under the corpus lock).

    An incremental candidate is settled here: unless an interrupted build already
    settled it (its finished ``similarity`` stage in the staging folder says how),
    the new sessions' frames are projected on the kept basis and, when their drift
    exceeds the threshold, the plan becomes a full refit.

    Parameters
    ----------
    corpus : path-like
    attrs : dict
        The corpus's root attributes, read under the lock.
    params : BuildParams
    force, full : bool
    basis_from : str, optional
        Keep this version's metric (a full rebuild on it).
    progress : callable, optional
    num_workers : int, optional

    Returns
    -------
    BuildPlan
    """
    corpus = Path(corpus)
    cur = vs.current_version(corpus)
    cur_attrs = vs.version_attrs(corpus, cur) if cur else None
    if basis_from is not None:
        src = vs.version_attrs(corpus, basis_from)
        metric = src["metric"]
        eff = params.with_metric(metric["params"])
        return BuildPlan(corpus, attrs, eff, "full",
                         f"full rebuild on the metric of {basis_from} (basis_from)", cur,
                         cur_attrs, metric, vs.version_path(corpus, basis_from),
                         stage_fingerprints(attrs, eff, metric["fingerprint"]), force)
    mode, reason, metric = _metadata_decision(attrs, params, cur_attrs, full=full, force=force)
    if metric is None:
        return BuildPlan(corpus, attrs, params, mode, reason, cur, cur_attrs, None, None,
                         stage_fingerprints(attrs, params), force)
    plan = BuildPlan(corpus, attrs, params, mode, reason, cur, cur_attrs, metric,
                     vs.version_path(corpus, cur),
                     stage_fingerprints(attrs, params, metric["fingerprint"]), force)
    if mode != "incremental":
        return plan
    staged = plan.staging / "similarity"
    refit = stage_fingerprints(attrs, params)
    if vs.stage_complete(staged, refit["similarity"]):
        # an interrupted build found the drift too high and refit already
        a = open_group(staged).attrs
        return replace(plan, mode="full", reason=a.get("reason", "refit"), metric=None,
                       metric_source=None, fingerprints=refit, drift=a.get("drift"),
                       unexplained_new=a.get("unexplained_new"))
    if vs.stage_complete(staged, plan.fingerprints["similarity"]):
        a = open_group(staged).attrs
        return replace(plan, drift=a.get("drift"), unexplained_new=a.get("unexplained_new"))
    basis = read_basis(open_group(plan.metric_source / "similarity"), attrs["depth_shape"],
                       attrs["texture_shape"], params.wavelet)
    added = [s for s in attrs["sessions"] if s["frame_start"] >= plan.known_frames()]
    kw = {"progress": progress, "num_workers": num_workers}
    new_poses, track, ref = kept_poses(plan, added, **kw)
    stab = track_stabiliser(ref, track, params.pose) if ref is not None else None
    y_new, unexplained = project_frames(corpus, basis, added, params.wavelet, stab=stab, **kw)
    drift = _drift(unexplained, basis.unexplained)
    threshold = params.incremental.drift_threshold
    if drift > threshold:
        return replace(plan, mode="full", reason=f"drift {drift:.3g} > threshold "
                       f"{threshold:g}: metric refit", metric=None, metric_source=None,
                       fingerprints=refit, drift=drift, unexplained_new=unexplained)
    return replace(plan, projected=y_new, new_poses=new_poses, drift=drift,
                   unexplained_new=unexplained)


def kept_poses(plan: BuildPlan, added, **kw) -> tuple[PoseTrack, PoseTrack, PoseReference | None]:
    """Poses on a kept metric: the new sessions' (found on the kept reference), and the
    whole corpus's track (the source version's poses for the frames it had).

    Returns
    -------
    new : PoseTrack
        The poses of the frames the source version lacks.
    track : PoseTrack
        Every frame's pose.
    ref : PoseReference or None
        The kept reference (None: the source version stabilised nothing).
    """
    ref, old = read_pose(open_group(plan.metric_source / "pose"))
    n_have = min(len(old), int(plan.attrs["n_frames"]))
    n_new = int(plan.attrs["n_frames"]) - n_have
    if plan.new_poses is not None:
        new = plan.new_poses
    elif not n_new:
        new = identity_track(0)
    elif ref is None:
        new = identity_track(n_new)
    else:
        depth = zarr.open_array(f"{plan.corpus}/depth", mode="r")
        new = estimate_poses(depth, ref, [s for s in plan.attrs["sessions"]
                                          if s["frame_start"] >= n_have], plan.params.pose, **kw)
    kept = PoseTrack(**{k: getattr(old, k)[:n_have] for k in
                        ("rotation", "translation", "residual", "coverage", "valid")})
    return new, concat_tracks(kept, new), ref
