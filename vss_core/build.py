"""``vss build``: the similarity stages of a corpus, published as one atomic version.

Stages (zarr groups of a corpus version, see :mod:`vss_core.versions`):

* ``similarity`` -- wavelets + median + hierarchical PCA (:mod:`vss_core.pca`,
  stored as :mod:`vss_core.stages` describes): ``projections (frame, component)``
  and the basis.
* ``transitions`` -- ``P (from_frame, to_frame)`` (:mod:`vss_core.transitions`).
* ``graph`` -- the unit table and the pruned unit graph (:mod:`vss_core.graph`).

Read them through :func:`vss_core.versions.open_stage` or, with xarray, from the
current version ``v = vss_core.versions.current_version(DIR)``::

    xarray.open_zarr(DIR, group=f"versions/{v}/similarity")   # or transitions, graph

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

**The metric** is the similarity basis (per-block means and components, the global
components, the modality scale and the depth fill) together with the transition
sigma.  A *full* build fits both on all frames.  When sessions were appended since
the current version, an *incremental* build keeps the metric: it projects only the
new sessions' frames on the kept basis, computes only the new rows and columns of
P (with the kept sigma) and of the unit graph, and hard-links the rest.  Its result
equals a full build on the same metric (``basis_from=``, which recomputes every stage
but takes the metric of the given version).  The drift
(:class:`~vss_core.params.IncrementalParams`) decides: when the new frames are
poorly explained by the kept basis, the build refits everything instead.
``full=True`` always refits.

Every build writes pictures and a Markdown report to ``<corpus>.report/``.
"""

from __future__ import annotations

import hashlib
import json
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import zarr

from . import versions as vs
from .compute import Progress
from .corpus import _no_consolidated_warning, consolidate, corpus_lock, read_corpus_attrs
from .graph import build_graph, extend_graph
from .params import (
    GraphParams,
    IncrementalParams,
    PCAParams,
    TransitionParams,
    WaveletParams,
)
from .pca import fit_hierarchical_pca, project_frames
from .report import build_markdown
from .stages import (
    read_basis,
    read_graph,
    read_units,
    write_graph,
    write_projections,
    write_similarity,
)
from .transitions import extend_transitions, write_transitions

__all__ = ["BuildParams", "BuildReport", "build", "load_units", "report_dir",
           "stage_fingerprint", "stage_fingerprints", "corpus_fingerprint"]

STAGES = vs.STAGES
_DRIFT_EPS = 1e-6


@dataclass(frozen=True)
class BuildParams:
    """All parameters of the similarity build."""

    wavelet: WaveletParams = field(default_factory=WaveletParams)
    pca: PCAParams = field(default_factory=PCAParams)
    transitions: TransitionParams = field(default_factory=TransitionParams)
    graph: GraphParams = field(default_factory=GraphParams)
    incremental: IncrementalParams = field(default_factory=IncrementalParams)

    def to_dict(self) -> dict:
        return {"wavelet": self.wavelet.to_dict(), "pca": self.pca.to_dict(),
                "transitions": self.transitions.to_dict(), "graph": self.graph.to_dict(),
                "incremental": self.incremental.to_dict()}

    @classmethod
    def from_dict(cls, d: dict) -> BuildParams:
        """Inverse of :meth:`to_dict` (missing parts take their defaults)."""
        parts = {"wavelet": WaveletParams, "pca": PCAParams, "transitions": TransitionParams,
                 "graph": GraphParams, "incremental": IncrementalParams}
        unknown = set(d) - set(parts)
        if unknown:
            raise ValueError(f"BuildParams: unknown part(s) {sorted(unknown)}; expected "
                             f"{sorted(parts)}")
        return cls(**{k: parts[k].from_dict(v) for k, v in d.items()})

    def metric_dict(self) -> dict:
        """The parameters that define the metric (basis and sigma)."""
        return {"wavelet": self.wavelet.to_dict(), "pca": self.pca.to_dict(),
                "sigma_scale": self.transitions.sigma_scale}

    def with_metric(self, metric_params: dict) -> BuildParams:
        """These parameters with the metric's (wavelet, PCA, sigma scale) replaced."""
        return replace(self, wavelet=WaveletParams.from_dict(metric_params["wavelet"]),
                       pca=PCAParams.from_dict(metric_params["pca"]),
                       transitions=replace(self.transitions,
                                           sigma_scale=metric_params["sigma_scale"]))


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


def _digest(obj) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True).encode()).hexdigest()[:32]


def corpus_fingerprint(attrs: dict) -> str:
    """Fingerprint of a corpus's frames: sessions, sizes and layout."""
    return _digest({"sessions": [(s["name"], s["fingerprint"], s["n_frames"], s["frame_start"])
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
    """
    p = params.to_dict()
    sim = _digest({"corpus": corpus_fingerprint(attrs), "wavelet": p["wavelet"],
                   "pca": p["pca"], "metric": metric})
    tr = _digest({"similarity": sim, "transitions": p["transitions"]})
    return {"similarity": sim, "transitions": tr,
            "graph": _digest({"transitions": tr, "graph": p["graph"]})}


def stage_fingerprint(stage: str, attrs: dict, params: BuildParams,
                      metric: str | None = None) -> str:
    """Fingerprint of one stage's inputs and parameters (see :func:`stage_fingerprints`)."""
    return stage_fingerprints(attrs, params, metric)[stage]


def report_dir(corpus) -> Path:
    """Where a build's pictures and report go: ``<corpus>.report/`` beside the corpus."""
    corpus = Path(corpus)
    return corpus.parent / (corpus.name + ".report")


def load_units(corpus, attrs: dict | None = None, *, version: str | None = None):
    """The unit table of a corpus (or of a version), from its interval table.

    Parameters
    ----------
    corpus : path-like
    attrs : dict, optional
        Corpus or version attributes (``sessions``, ``n_intervals``, ``fps``) the
        table is for; default: those of ``version``.
    version : str, optional
        Used when ``attrs`` is not given (default: the current version).
    """
    from .units import make_units

    if attrs is None:
        attrs = vs.version_attrs(corpus, version)
    with _no_consolidated_warning():
        root = zarr.open_group(str(corpus), mode="r", use_consolidated=False)
        m = attrs["n_intervals"]
        cols = [root[k][:m] for k in ("interval_session", "interval_start", "interval_end",
                                      "interval_phone")]
    return make_units(attrs["sessions"], *cols, attrs["fps"])


def _session_key(s: dict) -> tuple:
    return (s["name"], s["fingerprint"], s["frame_start"], s["n_frames"])


def _open(path: Path):
    with _no_consolidated_warning():
        return zarr.open_group(str(path), mode="r")


def _drift(unexplained_new: float, unexplained_fit: float) -> float:
    return (unexplained_new + _DRIFT_EPS) / (unexplained_fit + _DRIFT_EPS)


class _Build:
    """One build, under the corpus lock: plan, stages in the staging folder, publish."""

    def __init__(self, corpus: Path, attrs: dict, params: BuildParams, report: BuildReport,
                 *, force: bool, full: bool, basis_from: str | None, progress, num_workers):
        self.corpus, self.attrs, self.report = corpus, attrs, report
        self.force, self.progress, self.workers = force, progress, num_workers
        self.staging = vs.staging_path(corpus)
        self.cur = vs.current_version(corpus)
        self.cur_attrs = vs.version_attrs(corpus, self.cur) if self.cur else None
        self.cur_path = vs.version_path(corpus, self.cur) if self.cur else None
        self.params = params
        self.metric = None  # the kept metric record (None: fit one)
        self.source = None  # version folder holding the kept basis
        self.mode, self.reason = "full", ""
        self.drift = self.unexplained_new = None
        if basis_from is not None:
            src = vs.version_attrs(corpus, basis_from)
            self.metric, self.source = src["metric"], vs.version_path(corpus, basis_from)
            self.params = params.with_metric(self.metric["params"])
            self.reason = f"full rebuild on the metric of {basis_from} (basis_from)"
        else:
            self._plan(full)
        self.fps = stage_fingerprints(attrs, self.params,
                                      self.metric["fingerprint"] if self.metric else None)

    # -- planning ------------------------------------------------------------------
    def _plan(self, full: bool):
        cur = self.cur_attrs
        if cur is None:
            self.reason = "first build"
            return
        if full or self.force:
            self.reason = "full rebuild requested"
            return
        metric = cur["metric"]
        if metric["params"] != self.params.metric_dict():
            self.reason = "metric parameters changed"
            return
        old, new = cur["sessions"], self.attrs["sessions"]
        if len(new) < len(old) or [_session_key(s) for s in new[:len(old)]] != \
                [_session_key(s) for s in old]:
            self.reason = "sessions differ from those of the current version"
            return
        if len(new) == len(old) and metric["fingerprint"] == cur["fingerprints"]["similarity"]:
            self.reason = "no new sessions"  # refitting on the same frames reproduces it
            return
        self.metric, self.source = metric, self.cur_path
        if len(new) > len(old):
            self.mode = "incremental"
            self.reason = f"{len(new) - len(old)} new session(s); metric of " \
                          f"{metric['version']} kept"
        else:
            self.reason = f"no new sessions; metric of {metric['version']} kept"

    def _refit(self, reason: str):
        self.mode, self.reason, self.metric, self.source = "full", reason, None, None
        self.fps = stage_fingerprints(self.attrs, self.params)

    def unchanged(self) -> bool:
        return (not self.force and self.cur_attrs is not None
                and self.cur_attrs["fingerprints"] == self.fps)

    # -- stages --------------------------------------------------------------------
    def _reuse(self, stage: str) -> str | None:
        """Link the current version's stage, or keep a finished one from staging."""
        if self.force:
            return None
        dst = self.staging / stage
        if self.cur_attrs is not None and self.cur_attrs["fingerprints"][stage] == \
                self.fps[stage]:
            shutil.rmtree(dst, ignore_errors=True)
            vs.link_tree(self.cur_path / stage, dst)
            cur = _open(dst).attrs
            if "build_seconds" in cur:
                self.report.built[stage] = (f"{cur['build_seconds']:.1f} s at "
                                            f"{cur.get('built_at', '?')}")
            return "unchanged"
        if vs.stage_complete(dst, self.fps[stage]):
            return "resumed"
        return None

    def _run(self, stage: str, compute: Callable) -> zarr.Group:
        t0 = time.perf_counter()
        status = self._reuse(stage)
        if status is None:
            path = self.staging / stage
            shutil.rmtree(path, ignore_errors=True)
            status = compute(path)
            vs.finish_stage(path, {
                "stage": stage, "fingerprint": self.fps[stage],
                "params": self.params.to_dict(), "n_frames": self.attrs["n_frames"],
                "mode": self.mode, "build_seconds": time.perf_counter() - t0,
                "built_at": time.strftime("%Y-%m-%d %H:%M:%S")})
        self.report.stages[stage] = status
        self.report.seconds[stage] = time.perf_counter() - t0
        return _open(self.staging / stage)

    def similarity(self) -> zarr.Group:
        if self.mode == "incremental" and not self.force:
            fit = stage_fingerprints(self.attrs, self.params)["similarity"]
            if vs.stage_complete(self.staging / "similarity", fit):
                # an interrupted build found the drift too high and refit already
                self._refit(_open(self.staging / "similarity").attrs.get("reason", "refit"))
        g = self._run("similarity", self._similarity)
        if self.report.stages["similarity"] == "resumed":
            self.drift = g.attrs.get("drift")
            self.unexplained_new = g.attrs.get("unexplained_new")
        return g

    def _similarity(self, path: Path) -> str:
        a, p = self.attrs, self.params
        if self.metric is not None:
            src = _open(self.source / "similarity")
            basis = read_basis(src, a["depth_shape"], a["texture_shape"], p.wavelet)
            # the frames the current version holds (incremental), or those the metric
            # was fit on (a rebuild on a kept metric), keep their coordinates: those of
            # the fit itself for the fit frames; every other frame is projected
            n_known = int(self.cur_attrs["n_frames"] if self.mode == "incremental"
                          else self.metric["n_fit_frames"])
            parts = [src["projections"][:n_known]]
            added = [s for s in a["sessions"] if s["frame_start"] >= n_known]
            if added:
                y_new, u = self._project(basis, added)
                parts.append(y_new)
                self.unexplained_new, self.drift = u, _drift(u, basis.unexplained)
            if self.mode == "incremental" and self.drift is not None and \
                    self.drift > p.incremental.drift_threshold:
                self._refit(f"drift {self.drift:.3g} > threshold "
                            f"{p.incremental.drift_threshold:g}: metric refit")
            else:
                vs.link_tree(self.source / "similarity", path, skip=("projections",))
                with _no_consolidated_warning():
                    g = zarr.open_group(str(path), mode="r+", use_consolidated=False)
                write_projections(g, np.concatenate(parts))
                g.attrs.update({"drift": self.drift, "unexplained_new": self.unexplained_new,
                                "metric_version": self.metric["version"],
                                "reason": self.reason})
                return "incremental" if self.mode == "incremental" else "built"
        res = fit_hierarchical_pca(self.corpus, p.wavelet, p.pca, progress=self.progress,
                                   num_workers=self.workers)
        g = zarr.open_group(str(path), mode="w", zarr_format=3)
        write_similarity(g, res)
        g.attrs.update({"drift": self.drift, "unexplained_new": self.unexplained_new,
                        "reason": self.reason})
        return "built"

    def _project(self, basis, sessions):
        return project_frames(self.corpus, basis, sessions, self.params.wavelet,
                              progress=self.progress, num_workers=self.workers)

    def _extends(self, stage: str) -> bool:
        """Whether this incremental build can extend the current version's ``stage``."""
        return (self.mode == "incremental"
                and self.cur_attrs["params"][stage] == getattr(self.params, stage).to_dict()
                and (stage == "transitions" or self._extends("transitions")))

    def transitions(self, y: np.ndarray) -> zarr.Group:
        def compute(path: Path) -> str:
            g = zarr.open_group(str(path), mode="w", zarr_format=3)
            a, tp = self.attrs, self.params.transitions
            kw = {"progress": self.progress, "num_workers": self.workers}
            status = "built"
            if self.metric is None:
                info = write_transitions(g, y, a["sessions"], tp, **kw)
            elif self._extends("transitions"):
                old = _open(self.cur_path / "transitions")
                info = extend_transitions(g, old, y, a["sessions"], self.cur_attrs["n_frames"],
                                          self.metric["sigma"], tp, **kw)
                status = "incremental"
            else:
                info = write_transitions(g, y, a["sessions"], tp, sigma=self.metric["sigma"],
                                         **kw)
            g.create_array("thumbnail", data=info["thumbnail"],
                           dimension_names=("from_pixel", "to_pixel"),
                           attributes={"frames_per_pixel": info["pool"]})
            mean = info["mean_distance"]
            g.attrs.update({"sigma": info["sigma"],
                            "mean_distance": self.metric["mean_distance"] if mean is None
                            else mean,
                            "linked_chunks": info.get("linked_chunks", 0)})
            return status

        return self._run("transitions", compute)

    def graph(self, tr: zarr.Group) -> zarr.Group:
        def compute(path: Path) -> str:
            units = load_units(self.corpus, self.attrs)
            kw = {"progress": self.progress, "num_workers": self.workers}
            gr = None
            if self._extends("graph"):
                old_g = _open(self.cur_path / "graph")
                old_units = read_units(old_g)
                n0 = len(old_units)
                if n0 <= len(units) and all(
                        np.array_equal(v, getattr(units, k)[:n0])
                        for k, v in old_units.to_dict().items()):
                    gr = extend_graph(tr["P"], units, read_graph(old_g), self.params.graph, **kw)
            status = "incremental" if gr is not None else "built"
            if gr is None:
                gr = build_graph(tr["P"], units, self.params.graph, **kw)
            g = zarr.open_group(str(path), mode="w", zarr_format=3)
            write_graph(g, units, gr)
            return status

        return self._run("graph", compute)

    # -- publishing ----------------------------------------------------------------
    def publish(self, sim: dict, tr: dict, gr: dict) -> str:
        vid = vs.next_id(self.corpus)
        a = self.attrs
        if self.metric is not None:
            metric = self.metric
        else:
            cur_metric = self.cur_attrs["metric"] if self.cur_attrs else {}
            linked = self.report.stages["similarity"] == "unchanged"
            metric = {"fingerprint": self.fps["similarity"],
                      "version": cur_metric.get("version", vid) if linked else vid,
                      "n_fit_frames": int(sim["n_fit_frames"]),
                      "unexplained": 1.0 - float(sim["explained"]),
                      "sigma": float(tr["sigma"]), "mean_distance": float(tr["mean_distance"]),
                      "params": self.params.metric_dict()}
        self.report.figures = _figures(a, sim, tr, gr, self.drift)
        record = {k: a[k] for k in vs.SNAPSHOT_KEYS} | {
            "vss_version_format": 1, "fingerprints": self.fps,
            "params": self.params.to_dict(), "mode": self.mode, "reason": self.reason,
            "metric": metric, "drift": self.drift, "unexplained_new": self.unexplained_new,
            "frames_added": self.report.frames_added, "parent": self.cur,
            "stages": dict(self.report.stages), "build_seconds": dict(self.report.seconds),
            "figures": self.report.figures}
        self.report.metric_from = metric["version"]
        return vs.publish(self.corpus, record, vid)


def _figures(attrs: dict, sim: dict, tr: dict, gr: dict, drift) -> dict:
    return {"frames": attrs["n_frames"], "sessions": len(attrs["sessions"]),
            "graph": gr["counts"], "explained": sim["explained"],
            "n_components": sim["n_components"], "sigma": tr["sigma"], "drift": drift}


def _drop_legacy(corpus: Path):
    """Remove stage groups of the pre-version layout (``<corpus>/similarity`` ...)."""
    old = [corpus / s for s in STAGES if (corpus / s / "zarr.json").is_file()]
    for path in old:
        shutil.rmtree(path)
    if old:
        consolidate(corpus)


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
    params = params or BuildParams()
    corpus = Path(corpus)
    read_corpus_attrs(corpus)  # clear errors for a missing path or a non-corpus
    report = BuildReport(corpus=str(corpus))
    with corpus_lock(corpus):
        attrs = read_corpus_attrs(corpus)  # under the lock: no ingest commits meanwhile
        vs.recover(corpus)
        job = _Build(corpus, attrs, params, report, force=force, full=full,
                     basis_from=basis_from, progress=progress, num_workers=num_workers)
        report.frames_added = attrs["n_frames"] - (job.cur_attrs["n_frames"]
                                                   if job.cur_attrs else 0)
        if job.unchanged():
            shutil.rmtree(corpus / vs.STAGING, ignore_errors=True)
            report.mode, report.version, report.reason = "unchanged", job.cur, "nothing changed"
            report.metric_from = job.cur_attrs["metric"]["version"]
            report.drift = job.cur_attrs.get("drift")
            report.figures = job.cur_attrs["figures"]
            for s in STAGES:
                report.stages[s], report.seconds[s] = "unchanged", 0.0
            where = job.cur_path
        else:
            job.staging.mkdir(parents=True, exist_ok=True)
            for entry in job.staging.iterdir():  # leftovers that are not stages
                if entry.name not in STAGES:
                    shutil.rmtree(entry) if entry.is_dir() else entry.unlink()
            sim = job.similarity()
            tr = job.transitions(sim["projections"][:])
            gr = job.graph(tr)
            report.mode, report.reason, report.drift = job.mode, job.reason, job.drift
            report.seconds["total"] = time.perf_counter() - t_start
            report.version = job.publish(dict(sim.attrs), dict(tr.attrs), dict(gr.attrs))
            shutil.rmtree(corpus / vs.STAGING, ignore_errors=True)
            _drop_legacy(corpus)
            where = vs.version_path(corpus, report.version)
        sim_attrs = dict(_open(where / "similarity").attrs)
        tr_g = _open(where / "transitions")
        tr_attrs = dict(tr_g.attrs)
        gr_attrs = dict(_open(where / "graph").attrs)
        t0 = time.perf_counter()
        out_dir = report_dir(corpus)
        report.pictures = [out_dir / "explained_variance.png", out_dir / "transitions.png"]
        if report.mode != "unchanged" or not all(p.exists() for p in report.pictures):
            from .pictures import explained_variance_png, transitions_png

            out_dir.mkdir(parents=True, exist_ok=True)
            explained_variance_png(sim_attrs, PCAParams.from_dict(sim_attrs["params"]["pca"]),
                                   report.pictures[0])
            transitions_png(tr_g["thumbnail"][:], tr_g["thumbnail"].attrs["frames_per_pixel"],
                            vs.version_attrs(corpus, report.version)["sessions"],
                            report.pictures[1])
        report.seconds["pictures"] = time.perf_counter() - t0
    report.seconds["total"] = time.perf_counter() - t_start
    report.report = build_markdown(report, sim_attrs, tr_attrs, gr_attrs)
    (report_dir(corpus) / "build_report.md").write_text(report.report)
    return report
