"""``vss build``: the similarity stages of a corpus, published as one atomic version.

Stages (zarr groups of a corpus version, see :mod:`vss_core.corpus.versions`), in the
order :data:`STAGES` lists and :func:`build` runs them, one module each:

* ``pose`` (:mod:`~vss_core.build.pose`) -- the rigid head pose of every frame against a
  reference pose found from the data (:mod:`vss_core.similarity.pose`); every later
  stage sees the frames with the head motion removed.
* ``similarity`` (:mod:`~vss_core.build.similarity`) -- wavelets + median + hierarchical
  PCA (:mod:`vss_core.similarity.pca`, stored as :mod:`vss_core.similarity.store`
  describes): ``projections (frame, component)`` and the basis.
* ``transitions`` (:mod:`~vss_core.build.transitions`) -- ``P (from_frame, to_frame)``
  (:mod:`vss_core.similarity.transitions`).
* ``graph`` (:mod:`~vss_core.build.graph`) -- the unit table and the pruned unit graph
  (:mod:`vss_core.graph.edges`).

Read them through :func:`vss_core.corpus.versions.open_stage` or, with xarray, from the
current version ``v = vss_core.corpus.versions.current_version(DIR)``::

    xarray.open_zarr(DIR, group=f"versions/{v}/similarity")   # or pose, transitions, graph

**A plan, then one function per stage.**  :func:`~vss_core.build.plan.plan_build`
decides once, under the corpus lock, what the build is: full or incremental, the metric
it keeps (if any), the fingerprint of every stage and why.  The stage functions only
carry the plan out (each through :func:`vss_core.build.stage.run_stage`: reuse, resume
or compute), :func:`~vss_core.build.selection.choose_selection` chooses selection's
target cost on the staged stages, and :func:`~vss_core.build.publish.publish_version`
publishes the version; :mod:`~vss_core.build.report` draws its pictures and report.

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

import shutil
import time
from collections.abc import Callable
from pathlib import Path

import zarr

from ..corpus import versions as vs
from ..corpus.journal import recover
from ..corpus.store import corpus_lock, read_corpus_attrs
from ..params import BuildParams
from ..progress import Progress
from .graph import build_graph_stage
from .plan import BuildPlan, corpus_fingerprint, plan_build, stage_fingerprints, texture_weight
from .pose import build_pose
from .publish import publish_version, remove_damaged
from .report import BuildReport, draw_pictures, write_report
from .selection import choose_selection
from .similarity import build_similarity
from .transitions import build_transitions

__all__ = ["BuildPlan", "BuildReport", "STAGES", "build", "plan_build", "build_pose",
           "build_similarity", "build_transitions", "build_graph_stage", "choose_selection",
           "publish_version", "stage_fingerprints", "corpus_fingerprint"]

_texture_weight = texture_weight  # its name before the build became a package

#: One step of :data:`STAGES`: ``step(plan, report, done, **kw) -> zarr.Group``, where
#: ``done`` holds the groups of the stages before it by name and ``kw`` is
#: ``progress`` and ``num_workers``.
Step = Callable[..., zarr.Group]


def _pose(plan: BuildPlan, report: BuildReport, done: dict, **kw) -> zarr.Group:
    return build_pose(plan, report, **kw)


def _similarity(plan: BuildPlan, report: BuildReport, done: dict, **kw) -> zarr.Group:
    return build_similarity(plan, report, done["pose"], **kw)


def _transitions(plan: BuildPlan, report: BuildReport, done: dict, **kw) -> zarr.Group:
    return build_transitions(plan, report, done["similarity"]["projections"][:], **kw)


def _graph(plan: BuildPlan, report: BuildReport, done: dict, **kw) -> zarr.Group:
    return build_graph_stage(plan, report, done["transitions"], **kw)


#: The stages of a version in the order a build runs them: ``(name, step)``; the names
#: are :data:`vss_core.corpus.versions.STAGES`.
STAGES: tuple[tuple[str, Step], ...] = (
    ("pose", _pose),                    # head pose per frame
    ("similarity", _similarity),        # projections and basis of the stabilised frames
    ("transitions", _transitions),      # P from the projections
    ("graph", _graph),                  # units and the pruned unit graph from P
)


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
    from ..compute import one_blas_thread  # dask: imported when a build runs
    from ..corpus.verify import require_intact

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
        params = texture_weight(params, attrs, report)
        cur = vs.current_version(corpus)
        if force:  # versions that fail verification cannot be served: removed first
            report.removed = remove_damaged(corpus)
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
            where = _keep_current(plan, report)
        else:
            where = _run_stages(plan, report, t_start, t_plan, **kw)
        stage_attrs = draw_pictures(corpus, report, where)
    report.seconds["total"] = time.perf_counter() - t_start
    write_report(corpus, report, *stage_attrs)
    return report


def _keep_current(plan: BuildPlan, report: BuildReport) -> Path:
    """Nothing changed: the report of the current version, whose folder is returned."""
    shutil.rmtree(plan.corpus / vs.STAGING, ignore_errors=True)
    report.mode, report.version, report.reason = "unchanged", plan.current, "nothing changed"
    report.metric_from = plan.current_attrs["metric"]["version"]
    report.drift = plan.current_attrs.get("drift")
    report.figures = plan.current_attrs["figures"]
    for name, _ in STAGES:
        report.stages[name], report.seconds[name] = "unchanged", 0.0
    return plan.current_path


def _run_stages(plan: BuildPlan, report: BuildReport, t_start: float, t_plan: float,
                **kw) -> Path:
    """Carry ``plan`` out: every stage of :data:`STAGES` into the staging folder, the
    selection, then publish; returns the published version's folder.  ``t_plan``: the
    planning's seconds, counted as the similarity stage's when planning projected the
    new frames; ``t_start``: when the build started."""
    names = [name for name, _ in STAGES]
    plan.staging.mkdir(parents=True, exist_ok=True)
    for entry in plan.staging.iterdir():  # leftovers that are not stages
        if entry.name not in names:
            shutil.rmtree(entry) if entry.is_dir() else entry.unlink()
    done: dict[str, zarr.Group] = {}
    for name, step in STAGES:
        done[name] = step(plan, report, done, **kw)
    if plan.projected is not None:  # planning's pose + projection of the new frames
        report.seconds["similarity"] += t_plan
    t_sel = time.perf_counter()
    selection = choose_selection(plan, done)
    report.seconds["selection"] = time.perf_counter() - t_sel
    report.mode, report.reason, report.drift = plan.mode, plan.reason, plan.drift
    report.seconds["total"] = time.perf_counter() - t_start
    report.version = publish_version(plan, report, *(dict(done[n].attrs) for n in names),
                                     selection)
    shutil.rmtree(plan.corpus / vs.STAGING, ignore_errors=True)
    return vs.version_path(plan.corpus, report.version)
