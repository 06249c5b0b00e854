"""``vss build``: the similarity stages of a corpus, each published atomically.

Stages (each a zarr group inside the corpus folder, readable with
``xarray.open_zarr(DIR, group=...)``):

* ``similarity`` -- wavelets + median + hierarchical PCA (:mod:`vss_core.pca`):
  ``projections (frame, component)``, per-block ``mean``/``components``/``variance``,
  ``depth_fill``, the global level ``global_components``/``global_variance``;
  attributes: the variance the basis explains.
* ``transitions`` -- ``P (from_frame, to_frame)`` (:mod:`vss_core.transitions`).

A stage is written to ``<corpus>/.vss-build/<stage>`` and renamed into place when
complete, so an interrupted build leaves the previous complete result in place.
Each stage records in its attributes its parameters and a fingerprint of its
inputs; a stage whose fingerprint is unchanged is not recomputed.  Every build
writes pictures and a Markdown report to ``<corpus>.report/``.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import zarr

from .compute import Progress
from .corpus import _no_consolidated_warning, consolidate, corpus_lock, read_corpus_attrs
from .graph import build_graph
from .params import GraphParams, PCAParams, TransitionParams, WaveletParams
from .pca import fit_hierarchical_pca
from .transitions import write_transitions

__all__ = ["BuildParams", "BuildReport", "build", "load_units", "report_dir",
           "stage_fingerprint"]

STAGES = ("similarity", "transitions", "graph")
_STAGING = ".vss-build"


@dataclass(frozen=True)
class BuildParams:
    """All parameters of the similarity build."""

    wavelet: WaveletParams = field(default_factory=WaveletParams)
    pca: PCAParams = field(default_factory=PCAParams)
    transitions: TransitionParams = field(default_factory=TransitionParams)
    graph: GraphParams = field(default_factory=GraphParams)

    def to_dict(self) -> dict:
        return {"wavelet": self.wavelet.to_dict(), "pca": self.pca.to_dict(),
                "transitions": self.transitions.to_dict(), "graph": self.graph.to_dict()}


@dataclass
class BuildReport:
    """What a build did: per stage ``"built"`` or ``"unchanged"``, seconds, figures."""

    corpus: str
    stages: dict = field(default_factory=dict)
    seconds: dict = field(default_factory=dict)
    figures: dict = field(default_factory=dict)
    pictures: list = field(default_factory=list)
    report: str = ""
    built: dict = field(default_factory=dict)


def _digest(obj) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True).encode()).hexdigest()[:32]


def corpus_fingerprint(attrs: dict) -> str:
    """Fingerprint of a corpus's frames: sessions, sizes and layout."""
    return _digest({"sessions": [(s["name"], s["fingerprint"], s["n_frames"], s["frame_start"])
                                 for s in attrs["sessions"]],
                    "depth": attrs["depth_shape"], "texture": attrs["texture_shape"],
                    "ingest": attrs["ingest_params"]})


def stage_fingerprint(stage: str, attrs: dict, params: BuildParams) -> str:
    """Fingerprint of a stage's inputs and parameters."""
    p = params.to_dict()
    parts = {"corpus": corpus_fingerprint(attrs), "wavelet": p["wavelet"], "pca": p["pca"]}
    if stage in ("transitions", "graph"):
        parts["transitions"] = p["transitions"]
    if stage == "graph":
        parts["graph"] = p["graph"]
    return _digest(parts)


def report_dir(corpus) -> Path:
    """Where a build's pictures and report go: ``<corpus>.report/`` beside the corpus."""
    corpus = Path(corpus)
    return corpus.parent / (corpus.name + ".report")


def _current(corpus: Path, stage: str) -> dict | None:
    meta = corpus / stage / "zarr.json"
    if not meta.is_file():
        return None
    return json.loads(meta.read_text()).get("attributes", {})


def _recover(corpus: Path):
    """Undo what a killed build left: finish or revert a half-done swap."""
    staging = corpus / _STAGING
    if not staging.exists():
        return
    for stage in STAGES:
        old = staging / f"{stage}.old"
        if old.exists() and not (corpus / stage).exists():
            os.replace(old, corpus / stage)  # killed between the two renames
    shutil.rmtree(staging)


def _publish(corpus: Path, stage: str, tmp: Path):
    staging = corpus / _STAGING
    live = corpus / stage
    if live.exists():
        os.replace(live, staging / f"{stage}.old")
    os.replace(tmp, live)
    old = staging / f"{stage}.old"
    if old.exists():
        shutil.rmtree(old)
    consolidate(corpus)


def load_units(corpus, attrs: dict):
    """The unit table of a corpus, from its interval table."""
    from .units import make_units

    with _no_consolidated_warning():
        root = zarr.open_group(str(corpus), mode="r", use_consolidated=False)
        m = attrs["n_intervals"]
        cols = [root[k][:m] for k in ("interval_session", "interval_start", "interval_end",
                                      "interval_phone")]
    return make_units(attrs["sessions"], *cols, attrs["fps"])


def _write_graph(group, units, gr):
    """Store the unit table and the graph in ``group``."""
    u = group.create_group("units")
    for name, values in units.to_dict().items():
        if values.dtype == object:
            arr = u.create_array(name, shape=values.shape, dtype=str, dimension_names=("unit",))
            arr[:] = values
        else:
            u.create_array(name, data=values, dimension_names=("unit",))
    for name in ("prob", "stitch_from", "stitch_to"):
        data = getattr(gr, name)
        group.create_array(name, data=data if name == "prob" else data.astype(np.int32),
                           dimension_names=("from_unit", "to_unit"))
    group.attrs.update({"counts": gr.counts})


def _write_similarity(group, res, attrs_extra: dict):
    """Store a :class:`~vss_core.pca.HierarchicalPCA` in ``group``."""
    n, k = res.projections.shape
    group.create_array("projections", data=res.projections, chunks=(min(n, 65536), k),
                       dimension_names=("frame", "component"),
                       attributes={"long_name": "weighted coordinates in the similarity basis"})
    fill = res.depth_fill
    group.create_array("depth_fill", data=fill, dimension_names=("y", "x"),
                       attributes={"units": "mm", "long_name": "depth used for NaN holes"})
    blocks = {}
    for bp in res.blocks:
        key = bp.block.name.replace("/", "-")
        sub = group.create_group(f"blocks/{key}")
        sub.create_array("mean", data=bp.mean, dimension_names=("coefficient",))
        sub.create_array("components", data=bp.components,
                         chunks=(bp.components.shape[0], min(bp.block.size, 1 << 16)),
                         dimension_names=("rank", "coefficient"))
        sub.create_array("variance", data=bp.variance.astype(np.float64),
                         dimension_names=("rank",))
        within = float(bp.variance.sum() / bp.total_variance) if bp.total_variance > 0 else 0.0
        sub.attrs.update({"block": bp.block.name, "modality": bp.block.modality,
                          "level": bp.block.level, "total_variance": bp.total_variance,
                          "explained_within_block": within})
        blocks[bp.block.name] = {"total_variance": bp.total_variance,
                                 "explained_within_block": within,
                                 "variance": [float(v) for v in bp.variance]}
    group.create_array("global_components", data=res.global_components,
                       dimension_names=("score", "component"),
                       attributes={"long_name": "similarity basis over the stacked block scores",
                                   "score_index": [[b, int(j)] for b, j in res.score_index]})
    group.create_array("global_variance", data=res.global_variance, dimension_names=("score",))
    k = res.global_components.shape[1]
    group.attrs.update(attrs_extra | {
        "n_components": k,
        "component_variance": [float(v) for v in res.global_variance[:k]],
        "global_variance": [float(v) for v in res.global_variance],
        "explained": res.explained,
        "modality_scale": res.modality_scale,
        "blocks": blocks,
    })


def _all_arrays(group):
    """Every array below ``group`` (recursively), as (path, array)."""
    for name, arr in group.arrays():
        yield name, arr
    for name, sub in group.groups():
        for sub_name, arr in _all_arrays(sub):
            yield f"{name}/{sub_name}", arr


def _stage(corpus: Path, stage: str, attrs: dict, params: BuildParams, force: bool,
           report: BuildReport, compute: Callable):
    """Run one stage unless its fingerprint is unchanged; return its (read-only) group.

    ``compute(group)`` fills a new group in the staging area; it is published only
    when complete, with the fingerprint and parameters in its attributes.
    """
    fp = stage_fingerprint(stage, attrs, params)
    cur = _current(corpus, stage)
    t0 = time.perf_counter()
    if force or cur is None or cur.get("fingerprint") != fp:
        tmp = corpus / _STAGING / stage
        g = zarr.open_group(str(tmp), mode="w", zarr_format=3)
        compute(g)
        stamp = {"fingerprint": fp, "params": params.to_dict(), "n_frames": attrs["n_frames"],
                 "build_seconds": time.perf_counter() - t0,
                 "built_at": time.strftime("%Y-%m-%d %H:%M:%S")}
        with _no_consolidated_warning():
            for _path, arr in _all_arrays(g):
                arr.attrs.update(stamp | {"stage": stage})
        g.attrs.update(stamp)
        _publish(corpus, stage, tmp)
        report.stages[stage] = "built"
    else:
        report.stages[stage] = "unchanged"
        if "build_seconds" in cur:
            report.built[stage] = f"{cur['build_seconds']:.1f} s at {cur.get('built_at', '?')}"
    report.seconds[stage] = time.perf_counter() - t0
    with _no_consolidated_warning():
        return zarr.open_group(str(corpus / stage), mode="r")


def build(corpus, params: BuildParams | None = None, *, force: bool = False,
          progress: Callable[[Progress], None] | None = None,
          num_workers: int | None = None) -> BuildReport:
    """Build (or bring up to date) the similarity stages of a corpus.

    Parameters
    ----------
    corpus : path-like
    params : BuildParams, optional
    force : bool
        Recompute every stage even if its fingerprint is unchanged.
    progress : callable, optional
    num_workers : int, optional

    Returns
    -------
    BuildReport

    Raises
    ------
    CorpusError
        Not a corpus, too few frames, no variance.
    CorpusLockedError
        Another ingest or build holds the corpus.
    """
    from .pictures import explained_variance_png, transitions_png

    params = params or BuildParams()
    corpus = Path(corpus)
    read_corpus_attrs(corpus)  # clear errors for a missing path or a non-corpus
    report = BuildReport(corpus=str(corpus))
    out_dir = report_dir(corpus)
    with corpus_lock(corpus):
        attrs = read_corpus_attrs(corpus)  # under the lock: no ingest commits meanwhile
        _recover(corpus)
        (corpus / _STAGING).mkdir()
        try:
            def similarity(g):
                res = fit_hierarchical_pca(corpus, params.wavelet, params.pca,
                                           progress=progress, num_workers=num_workers)
                _write_similarity(g, res, {})

            sim = _stage(corpus, "similarity", attrs, params, force, report, similarity)
            y = sim["projections"][:]
            sim_attrs = dict(sim.attrs)

            def transitions(g):
                info = write_transitions(g, y, attrs["sessions"], params.transitions,
                                         progress=progress, num_workers=num_workers)
                g.create_array("thumbnail", data=info["thumbnail"],
                               dimension_names=("from_pixel", "to_pixel"),
                               attributes={"frames_per_pixel": info["pool"]})
                g.attrs.update({"sigma": info["sigma"], "mean_distance": info["mean_distance"]})

            tr = _stage(corpus, "transitions", attrs, params, force, report, transitions)
            thumb, pool = tr["thumbnail"][:], tr["thumbnail"].attrs["frames_per_pixel"]
            tr_attrs = dict(tr.attrs)

            def graph(g):
                units = load_units(corpus, attrs)
                gr = build_graph(tr["P"], units, params.graph, progress=progress,
                                 num_workers=num_workers)
                _write_graph(g, units, gr)

            gr_attrs = dict(_stage(corpus, "graph", attrs, params, force, report, graph).attrs)
        finally:
            shutil.rmtree(corpus / _STAGING, ignore_errors=True)

    # -- pictures and report (outside the corpus) ----------------------------------
    t0 = time.perf_counter()
    out_dir.mkdir(parents=True, exist_ok=True)
    report.pictures = [
        explained_variance_png(sim_attrs, params.pca, out_dir / "explained_variance.png"),
        transitions_png(thumb, pool, attrs["sessions"], out_dir / "transitions.png"),
    ]
    report.seconds["pictures"] = time.perf_counter() - t0
    report.figures = {"frames": attrs["n_frames"], "sessions": len(attrs["sessions"]),
                      "graph": gr_attrs["counts"],
                      "explained": sim_attrs["explained"],
                      "n_components": sim_attrs["n_components"], "sigma": tr_attrs["sigma"]}
    report.report = _markdown(report, sim_attrs, tr_attrs, gr_attrs)
    (out_dir / "build_report.md").write_text(report.report)
    return report


def _markdown(rep: BuildReport, sim: dict, tr: dict, gr: dict) -> str:
    lines = [f"# Build report: {rep.corpus}", "",
             f"{rep.figures['frames']} frames in {rep.figures['sessions']} sessions.", "",
             "| stage | result | seconds |", "|---|---|---|"]
    lines += [f"| {s} | {rep.stages.get(s, 'drawn' if s == 'pictures' else '-')}"
              + (f" (built in {rep.built[s]})" if s in rep.built else "")
              + f" | {rep.seconds.get(s, 0):.1f} |" for s in (*STAGES, "pictures")]
    lines += ["", f"Similarity basis: {sim['n_components']} components explain "
              f"{100 * sim['explained']:.1f} % of the weighted variance "
              f"(depth and texture weighted {sim['params']['pca']['depth_weight']:g} : "
              f"{sim['params']['pca']['texture_weight']:g}).", "",
              "| component | share of weighted variance |", "|---|---|"]
    total = sum(w for m, w in (("depth", sim["params"]["pca"]["depth_weight"]),
                               ("texture", sim["params"]["pca"]["texture_weight"]))
                if sim["modality_scale"][m] > 0)
    lines += [f"| {i + 1} | {100 * v / total:.2f} % |"
              for i, v in enumerate(sim["component_variance"])]
    lines += ["", "| block | share of weighted variance | explained by its own components |",
              "|---|---|---|"]
    for name, b in sim["blocks"].items():
        share = sim["modality_scale"][name.split("/")[0]] * b["total_variance"] / total
        lines.append(f"| {name} | {100 * share:.2f} % | {100 * b['explained_within_block']:.1f} % |")
    lines += ["", f"Transitions: sigma = {tr['sigma']:.4g} (half the mean distance "
              f"{tr['mean_distance']:.4g}).", ""]
    c = gr["counts"]
    lines += [f"Unit graph: {c['units']} units, {c['ordered_pairs']} ordered pairs.", "",
              "| step | edges | removed |", "|---|---|---|",
              f"| best stitch > 0 | {c['edges']} | |",
              f"| threshold P >= {gr['params']['graph']['min_prob']:g} | {c['after_threshold']} "
              f"| {c['edges'] - c['after_threshold']} |",
              f"| phonotactics | {c['after_phonotactics']} | "
              f"{c['after_threshold'] - c['after_phonotactics']} |",
              f"| within-state | {c['after_within_state']} | "
              f"{c['after_phonotactics'] - c['after_within_state']} |",
              f"| of which playing on | {c['play_on']} | |", ""]
    return "\n".join(lines)
