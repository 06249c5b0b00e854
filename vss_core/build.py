"""``vss build``: the similarity stages of a corpus, published as one atomic version.

Stages (zarr groups of a corpus version, see :mod:`vss_core.corpus.versions`):

* ``pose`` -- the rigid head pose of every frame against a reference pose found from
  the data (:mod:`vss_core.similarity.pose`); every later stage sees the frames with
  the head motion removed.
* ``similarity`` -- wavelets + median + hierarchical PCA (:mod:`vss_core.similarity.pca`,
  stored as :mod:`vss_core.similarity.store` describes): ``projections (frame,
  component)`` and the basis.
* ``transitions`` -- ``P (from_frame, to_frame)`` (:mod:`vss_core.similarity.transitions`).
* ``graph`` -- the unit table and the pruned unit graph (:mod:`vss_core.graph.edges`).

Read them through :func:`vss_core.corpus.versions.open_stage` or, with xarray, from the
current version ``v = vss_core.corpus.versions.current_version(DIR)``::

    xarray.open_zarr(DIR, group=f"versions/{v}/similarity")   # or pose, transitions, graph

**A plan, then one function per stage.**  :func:`plan_build` decides once, under the
corpus lock, what the build is: full or incremental, the metric it keeps (if any), the
fingerprint of every stage and why.  The stage functions (:func:`build_pose`,
:func:`build_similarity`, :func:`build_transitions`, :func:`build_graph_stage`) only
carry the plan out, and
:func:`publish_version` publishes it.

**Versions.**  A build assembles a complete version in ``<corpus>/.vss-build/next``
and publishes it by one rename to ``<corpus>/versions/<id>`` followed by an atomic
replace of the pointer ``versions/CURRENT``; readers resolve the pointer once, so
they never see half of a build, even while one runs.  The last two versions are
kept.  A stage whose fingerprint (its inputs and parameters) equals the current
version's is hard-linked, not recomputed; if nothing changed, nothing is published
and the build reports ``unchanged``.  A killed or failed build leaves the previous
version serving; the next build keeps the stages it finished in the staging folder
(a stage is complete once its consolidated metadata, written last, holds its
fingerprint) and redoes only the rest.

**The metric** is the reference head pose (surface, rigid region, centre), the
similarity basis (per-block means and components, the global components, the modality
scale and the depth fill) and the transition sigma.  A *full* build fits both on all frames.  When sessions were appended since
the current version, an *incremental* build keeps the metric: it projects only the
new sessions' frames on the kept reference and basis, computes only the new rows and columns of
P (with the kept sigma) and of the unit graph, and hard-links the rest.  Its result
equals a full build on the same metric (``basis_from=``, which recomputes every stage
but takes the metric of the given version).  The drift
(:class:`~vss_core.params.IncrementalParams`) decides, at planning time: the new
frames are projected on the kept basis first, and when they are poorly explained the
plan is a full refit instead.  ``full=True`` always refits.

Every build writes pictures and a Markdown report to ``<corpus>.report/``.
"""

from __future__ import annotations

import hashlib
import json
import logging
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import zarr

from .corpus import durable
from .corpus import versions as vs
from .corpus.journal import recover
from .corpus.store import (
    corpus_lock,
    no_consolidated_warning,
    pixel_mm,
    read_corpus_attrs,
    report_dir,
)
from .evaluation.report import build_markdown
from .graph.sparse import build_sparse_graph, extend_sparse_graph
from .graph.store import read_sparse_graph, read_units, write_graph
from .graph.units import load_units
from .params import BuildParams, PCAParams
from .progress import Progress
from .similarity.pca import fit_hierarchical_pca, project_frames
from .similarity.pose import (
    PoseTrack,
    concat_tracks,
    estimate_poses,
    fit_poses,
    identity_track,
    pose_summary,
    track_stabiliser,
)
from .similarity.store import (
    read_basis,
    read_pose,
    write_pose,
    write_projections,
    write_similarity,
)
from .similarity.transitions import extend_transitions, write_transitions
from .similarity.windows import transition_source

log = logging.getLogger(__name__)

__all__ = ["BuildPlan", "BuildReport", "build", "plan_build", "build_pose", "build_similarity",
           "build_transitions", "build_graph_stage", "publish_version", "stage_fingerprints",
           "corpus_fingerprint"]

STAGES = vs.STAGES
log = logging.getLogger(__name__)
_DRIFT_EPS = 1e-6


@dataclass
class BuildReport:
    """What a build did.

    Attributes
    ----------
    mode : {"full", "incremental", "unchanged"}
    version : str
        The version published (or, when unchanged, the current one).
    stages : dict
        Per stage ``"built"``, ``"incremental"`` (extended), ``"unchanged"``
        (hard-linked from the current version) or ``"resumed"`` (finished by an
        interrupted build).
    seconds : dict
        Per stage (and ``"pictures"``, ``"total"``).
    drift : float or None
        The new frames' drift against the kept basis (None when nothing was projected).
    frames_added : int
        Frames the corpus gained since the previous version.
    metric_from : str or None
        Version the metric was fit in.
    reason : str
        Why this mode.
    warnings : list of str
        What went wrong after the version was published (a full disk while drawing the
        pictures or writing the report): the version serves; the report is incomplete.
    removed : dict
        Versions that failed verification and were removed before a forced build
        (id -> first problem).
    """

    corpus: str
    mode: str = ""
    version: str | None = None
    stages: dict = field(default_factory=dict)
    seconds: dict = field(default_factory=dict)
    figures: dict = field(default_factory=dict)
    pictures: list = field(default_factory=list)
    report: str = ""
    built: dict = field(default_factory=dict)
    drift: float | None = None
    frames_added: int = 0
    metric_from: str | None = None
    reason: str = ""
    warnings: list = field(default_factory=list)
    removed: dict = field(default_factory=dict)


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


def _open(path: Path):
    with no_consolidated_warning():
        return zarr.open_group(str(path), mode="r")


def _drift(unexplained_new: float, unexplained_fit: float) -> float:
    return (unexplained_new + _DRIFT_EPS) / (unexplained_fit + _DRIFT_EPS)


# -- the plan ----------------------------------------------------------------------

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
        return (self.mode == "incremental"
                and self.current_attrs["params"][stage] == getattr(self.params, stage).to_dict()
                and (stage == "transitions" or self.extends("transitions")))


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
        a = _open(staged).attrs
        return replace(plan, mode="full", reason=a.get("reason", "refit"), metric=None,
                       metric_source=None, fingerprints=refit, drift=a.get("drift"),
                       unexplained_new=a.get("unexplained_new"))
    if vs.stage_complete(staged, plan.fingerprints["similarity"]):
        a = _open(staged).attrs
        return replace(plan, drift=a.get("drift"), unexplained_new=a.get("unexplained_new"))
    basis = read_basis(_open(plan.metric_source / "similarity"), attrs["depth_shape"],
                       attrs["texture_shape"], params.wavelet)
    added = [s for s in attrs["sessions"] if s["frame_start"] >= plan.known_frames()]
    kw = {"progress": progress, "num_workers": num_workers}
    new_poses, track, ref = _kept_poses(plan, added, **kw)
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


def _kept_poses(plan: BuildPlan, added, **kw):
    """Poses on a kept metric: the new sessions' (found on the kept reference), and the
    whole corpus's track (the source version's poses for the frames it had)."""
    ref, old = read_pose(_open(plan.metric_source / "pose"))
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


# -- the stages ----------------------------------------------------------------------

def _reuse(plan: BuildPlan, stage: str, report: BuildReport) -> str | None:
    """Link the current version's stage, or keep a finished one from staging."""
    if plan.force:
        return None
    dst = plan.staging / stage
    if plan.current_attrs is not None and \
            plan.current_attrs["fingerprints"][stage] == plan.fingerprints[stage]:
        shutil.rmtree(dst, ignore_errors=True)
        vs.link_tree(plan.current_path / stage, dst)
        cur = _open(dst).attrs
        if "build_seconds" in cur:
            report.built[stage] = f"{cur['build_seconds']:.1f} s at {cur.get('built_at', '?')}"
        return "unchanged"
    if vs.stage_complete(dst, plan.fingerprints[stage]):
        return "resumed"
    return None


def _run_stage(plan: BuildPlan, stage: str, report: BuildReport,
               compute: Callable[[Path], str]) -> zarr.Group:
    """Reuse, resume or compute one stage into the staging folder, and stamp it."""
    t0 = time.perf_counter()
    durable.step(f"stage {stage}")
    status = _reuse(plan, stage, report)
    if status is None:
        path = plan.staging / stage
        shutil.rmtree(path, ignore_errors=True)
        status = compute(path)
        durable.step(f"computed {stage}")
        vs.finish_stage(path, {
            "stage": stage, "fingerprint": plan.fingerprints[stage],
            "params": plan.params.to_dict(), "n_frames": plan.attrs["n_frames"],
            "mode": plan.mode, "build_seconds": time.perf_counter() - t0,
            "built_at": time.strftime("%Y-%m-%d %H:%M:%S")})
    report.stages[stage] = status
    report.seconds[stage] = time.perf_counter() - t0
    return _open(plan.staging / stage)


def build_pose(plan: BuildPlan, report: BuildReport, **kw) -> zarr.Group:
    """The ``pose`` stage: every frame's head pose (fit a reference, or keep the metric's
    and add the new sessions' poses).  ``kw``: ``progress``, ``num_workers``."""
    a, pp = plan.attrs, plan.params.pose

    def compute(path: Path) -> str:
        status = "built"
        if plan.metric is not None:
            _, track, ref = _kept_poses(plan, None, **kw)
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

    return _run_stage(plan, "pose", report, compute)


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
        src = _open(plan.metric_source / "similarity")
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

    return _run_stage(plan, "similarity", report, compute)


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
            old = _open(plan.current_path / "transitions")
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

    return _run_stage(plan, "transitions", report, compute)


def build_graph_stage(plan: BuildPlan, report: BuildReport, tr: zarr.Group,
                      **kw) -> zarr.Group:
    """The ``graph`` stage: units and the pruned, sparse unit graph from P where its
    stitches read it (``tr["P"]`` when stored, else computed from the projections),
    extended from the current version's when only units were appended."""

    def compute(path: Path) -> str:
        units = load_units(plan.corpus, plan.attrs)
        taps = plan.params.transitions.diagonal_taps
        p = transition_source(tr, _open(plan.staging / "similarity")["projections"][:],
                              plan.attrs["sessions"], taps)
        meta = {"sigma": float(tr.attrs["sigma"]), "diagonal_taps": list(taps)}
        gr = None
        if plan.extends("graph"):
            old_g = _open(plan.current_path / "graph")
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

    return _run_stage(plan, "graph", report, compute)


def choose_selection(plan: BuildPlan, groups: dict) -> dict:
    """Selection's target cost and weight: the parameters' own, or the one resynthesis of
    the tuning split's sentences finds best on the staged stages
    (:mod:`vss_core.evaluation.tuning`; the test split is never used)."""
    from .evaluation.tuning import tune_selection
    from .synthesis.planning import Planner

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
    from .errors import CorpusError
    from .evaluation.evaluate import mouth_box
    from .evaluation.protocol import make_split
    from .evaluation.sentences import read_intervals
    from .graph.mouth import mouth_metric
    from .synthesis.playback import PlaybackFrames

    play = PlaybackFrames(plan.corpus, None, pose_group=pose_group, cache=4)
    try:
        box = mouth_box(play, planner.units)
    except CorpusError:
        return None
    snap = planner.attrs
    split = make_split(snap, read_intervals(plan.corpus, snap["n_intervals"]),
                       test_every=sp.test_every)
    frames = planner.posed & ~split.is_test_frame(len(planner.y))
    m = mouth_metric(play, planner.y, box, frames)
    return {"mouth_metric": [[float(v) for v in row] for row in m], "mouth_box": list(box)}


def publish_version(plan: BuildPlan, report: BuildReport, pose: dict, sim: dict, tr: dict,
                    gr: dict, selection: dict) -> str:
    """Publish the staging folder as the next version, with the build's record."""
    vid = vs.next_id(plan.corpus)
    a = plan.attrs
    if plan.metric is not None:
        metric = plan.metric
    else:
        cur_metric = plan.current_attrs["metric"] if plan.current_attrs else {}
        linked = report.stages["similarity"] == "unchanged"
        metric = {"fingerprint": plan.fingerprints["similarity"],
                  "version": cur_metric.get("version", vid) if linked else vid,
                  "n_fit_frames": int(sim["n_fit_frames"]),
                  "unexplained": 1.0 - float(sim["explained"]),
                  "sigma": float(tr["sigma"]), "mean_distance": float(tr["mean_distance"]),
                  "params": plan.params.metric_dict()}
    report.figures = _figures(a, pose, sim, tr, gr, plan.drift) | {
        "context_weight": selection["context_weight"],
        "selection": {k: selection[k] for k in ("target_cost", "trajectory_weight", "chosen")
                      if k in selection}}
    record = {k: a[k] for k in vs.SNAPSHOT_KEYS if k in a} | {
        "vss_version_format": 1, "fingerprints": plan.fingerprints,
        "params": plan.params.to_dict(), "mode": plan.mode, "reason": plan.reason,
        "metric": metric, "drift": plan.drift, "unexplained_new": plan.unexplained_new,
        "frames_added": report.frames_added, "parent": plan.current, "selection": selection,
        "stages": dict(report.stages), "build_seconds": dict(report.seconds),
        "figures": report.figures}
    report.metric_from = metric["version"]
    return vs.publish(plan.corpus, record, vid)


def _figures(attrs: dict, pose: dict, sim: dict, tr: dict, gr: dict, drift) -> dict:
    summary = {k: v for k, v in pose.get("summary", {}).items() if k != "sessions"}
    return {"frames": attrs["n_frames"], "sessions": len(attrs["sessions"]), "pose": summary,
            "graph": gr["counts"], "explained": sim["explained"],
            "n_components": sim["n_components"], "sigma": tr["sigma"], "drift": drift}


def _pictures(corpus: Path, report: BuildReport, where: Path) -> tuple[dict, ...]:
    """Draw the build's pictures (unless unchanged and present); the stages' attributes."""
    pose_g = _open(where / "pose")
    sim_attrs = dict(_open(where / "similarity").attrs)
    tr_g = _open(where / "transitions")
    gr_attrs = dict(_open(where / "graph").attrs)
    t0 = time.perf_counter()
    out_dir = report_dir(corpus)
    pics = {"variance": out_dir / "explained_variance.png",
            "transitions": out_dir / "transitions.png", "pose": out_dir / "head_pose.png"}
    report.pictures = list(pics.values())
    snap = vs.version_attrs(corpus, report.version)
    if report.mode != "unchanged" or not all(p.exists() for p in report.pictures):
        from .evaluation.pictures import explained_variance_png, pose_png, transitions_png

        tmp = {k: p.with_name(f".{p.name}.tmp.png") for k, p in pics.items()}
        try:  # each picture drawn aside, then renamed: never half-written
            out_dir.mkdir(parents=True, exist_ok=True)
            explained_variance_png(sim_attrs, PCAParams.from_dict(sim_attrs["params"]["pca"]),
                                   tmp["variance"])
            transitions_png(tr_g["thumbnail"][:], tr_g["thumbnail"].attrs["frames_per_pixel"],
                            snap["sessions"], tmp["transitions"])
            pose_png(pose_g["translation"][:], pose_g["rotation"][:], pose_g["valid"][:],
                     snap["sessions"], dict(pose_g.attrs), float(snap["fps"]), tmp["pose"])
            for k, p in pics.items():
                tmp[k].replace(p)
        except OSError as err:
            report.warnings.append(_after_publish(err, "drawing the build's pictures", out_dir))
        finally:
            for p in tmp.values():
                p.unlink(missing_ok=True)
    report.seconds["pictures"] = time.perf_counter() - t0
    return dict(pose_g.attrs), sim_attrs, dict(tr_g.attrs), gr_attrs


def _remove_damaged(corpus: Path) -> dict:
    """Remove every version that fails the full check (unless a reader holds it); repoint
    and re-consolidate.  Returns ``{version: first problem}``."""
    from .corpus.verify import damaged_versions

    gone = {}
    for v, problems in damaged_versions(corpus).items():
        path = corpus / vs.VERSIONS / v
        if vs.collect_versions(corpus, [v]):
            gone[v] = problems[0]
            log.warning("removed damaged version %s (%s); the forced build replaces it",
                        v, problems[0])
        else:
            log.warning("damaged version %s is being read; left in place (%s)", v, path)
    if gone:
        ids = vs.list_versions(corpus)
        if vs.current_version(corpus) not in ids or vs.pointer_problem(corpus):
            if ids:
                vs.write_pointer(corpus, ids[-1])
        from .corpus.store import write_root

        attrs = read_corpus_attrs(corpus)  # ids are never reused: record the last one
        last = max([int(v[1:]) for v in gone] + [int(attrs.get("last_version_id", 0))])
        write_root(corpus, attrs | {"last_version_id": last})
    return gone


def _texture_weight(params: BuildParams, attrs: dict, report: BuildReport) -> BuildParams:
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


def build(corpus, params: BuildParams | None = None, *, force: bool = False,
          full: bool = False, basis_from: str | None = None,
          progress: Callable[[Progress], None] | None = None,
          num_workers: int | None = None) -> BuildReport:
    """Build (or bring up to date) the similarity stages of a corpus as a new version.

    Parameters
    ----------
    corpus : path-like
    params : BuildParams, optional
    force : bool
        Recompute every stage from scratch (implies ``full``), ignoring the current
        version and any interrupted build.
    full : bool
        Refit the metric (basis and sigma) even if new sessions could be added
        incrementally; unchanged stages are still linked.
    basis_from : str, optional
        Recompute every stage that differs, but on the metric of this version (its
        wavelet, PCA and sigma-scale parameters replace those of ``params``).
    progress : callable, optional
    num_workers : int, optional

    Returns
    -------
    BuildReport

    Raises
    ------
    CorpusError
        Not a corpus, too few frames, no variance.
    CorpusVersionError
        ``basis_from`` names no version.
    CorpusLockedError
        Another ingest or build holds the corpus.
    """
    t_start = time.perf_counter()
    from .compute import one_blas_thread  # dask: imported when a build runs
    from .corpus.verify import require_intact

    params = params or BuildParams()
    corpus = Path(corpus).absolute()  # dask workers may run in another directory
    read_corpus_attrs(corpus)  # clear errors for a missing path or a non-corpus
    report = BuildReport(corpus=str(corpus))
    kw = {"progress": progress, "num_workers": num_workers}
    # one BLAS thread in this thread too (its QR, SVDs and products), as in every task:
    # the bits of a product depend on the count (see vss_core.compute), so a build's
    # output does not depend on the machine's cores or on what the caller set
    with corpus_lock(corpus), one_blas_thread():
        recover(corpus)  # a killed ingest or build: finish or undo it first
        attrs = read_corpus_attrs(corpus)  # under the lock: no ingest commits meanwhile
        params = _texture_weight(params, attrs, report)
        cur = vs.current_version(corpus)
        if force:  # versions that fail verification cannot be served: removed first
            report.removed = _remove_damaged(corpus)
            cur = vs.current_version(corpus)
        # refuse missing or truncated chunks of the frames, and a current version that
        # fails the full check (every chunk's CRC-32C) unless everything is recomputed
        require_intact(corpus, None)
        if not force and cur is not None:
            require_intact(corpus, cur, frames=False, full=True)
        cur_frames = vs.version_attrs(corpus, cur)["n_frames"] if cur else 0
        report.frames_added = attrs["n_frames"] - cur_frames
        t_plan = time.perf_counter()
        plan = plan_build(corpus, attrs, params, force=force, full=full,
                          basis_from=basis_from, **kw)
        t_plan = time.perf_counter() - t_plan
        if plan.unchanged:
            shutil.rmtree(corpus / vs.STAGING, ignore_errors=True)
            report.mode, report.version, report.reason = "unchanged", plan.current, \
                "nothing changed"
            report.metric_from = plan.current_attrs["metric"]["version"]
            report.drift = plan.current_attrs.get("drift")
            report.figures = plan.current_attrs["figures"]
            for s in STAGES:
                report.stages[s], report.seconds[s] = "unchanged", 0.0
            where = plan.current_path
        else:
            plan.staging.mkdir(parents=True, exist_ok=True)
            for entry in plan.staging.iterdir():  # leftovers that are not stages
                if entry.name not in STAGES:
                    shutil.rmtree(entry) if entry.is_dir() else entry.unlink()
            pose = build_pose(plan, report, **kw)
            sim = build_similarity(plan, report, pose, **kw)
            if plan.projected is not None:  # planning's pose + projection of the new frames
                report.seconds["similarity"] += t_plan
            tr = build_transitions(plan, report, sim["projections"][:], **kw)
            gr = build_graph_stage(plan, report, tr, **kw)
            t_sel = time.perf_counter()
            selection = choose_selection(plan, {"graph": gr, "similarity": sim, "pose": pose})
            report.seconds["selection"] = time.perf_counter() - t_sel
            report.mode, report.reason, report.drift = plan.mode, plan.reason, plan.drift
            report.seconds["total"] = time.perf_counter() - t_start
            report.version = publish_version(plan, report, dict(pose.attrs), dict(sim.attrs),
                                             dict(tr.attrs), dict(gr.attrs), selection)
            shutil.rmtree(corpus / vs.STAGING, ignore_errors=True)
            where = vs.version_path(corpus, report.version)
        pose_attrs, sim_attrs, tr_attrs, gr_attrs = _pictures(corpus, report, where)
    report.seconds["total"] = time.perf_counter() - t_start
    report.report = build_markdown(report, pose_attrs, sim_attrs, tr_attrs, gr_attrs)
    out = report_dir(corpus) / "build_report.md"
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = out.with_name(".build_report.md.tmp")
        tmp.write_text(report.report)
        tmp.replace(out)
    except OSError as err:
        out.with_name(".build_report.md.tmp").unlink(missing_ok=True)
        report.warnings.append(_after_publish(err, "writing the build report", out.parent))
    return report


def _after_publish(err: OSError, doing: str, where: Path) -> str:
    """The warning for a file-system fault after the version was published."""
    from .errors import storage_error

    msg = str(storage_error(err, doing, where)).replace(
        "Nothing committed was changed.", "The version is published and serves; only the "
        "report is incomplete (the next 'vss build' draws it again).")
    log.warning("%s", msg)
    return msg
