"""The versions a build touches: publishing the staged one, removing damaged ones.

:func:`publish_version` publishes the staging folder as the next version with the
build's record (the metric it was made on, its fingerprints, parameters, stages and
figures) by one rename and an atomic replace of the pointer
(:func:`vss_core.corpus.versions.publish`).  :func:`remove_damaged` runs before a forced
build: a version that fails verification cannot be served.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import TYPE_CHECKING

from ..corpus import versions as vs
from ..corpus.store import read_corpus_attrs
from .report import figures

if TYPE_CHECKING:
    from .plan import BuildPlan
    from .report import BuildReport

__all__ = ["publish_version", "remove_damaged"]

log = logging.getLogger(__name__)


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
    report.figures = figures(a, pose, sim, tr, gr, plan.drift) | {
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


def remove_damaged(corpus: Path) -> dict:
    """Remove every version that fails the full check (unless a reader holds it); repoint
    and re-consolidate.  Returns ``{version: first problem}``."""
    from ..corpus.verify import damaged_versions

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
        from ..corpus.store import write_root

        attrs = read_corpus_attrs(corpus)  # ids are never reused: record the last one
        last = max([int(v[1:]) for v in gone] + [int(attrs.get("last_version_id", 0))])
        write_root(corpus, attrs | {"last_version_id": last})
    return gone
