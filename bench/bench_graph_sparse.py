"""The sparse unit graph against the dense one, and P computed where the graph reads it
against the stored (F, F) matrix, side by side on one corpus in one run.

The corpus: ``--frames`` (default 18,000) frames of the rig's direct mode at reduced
resolution (``--depth`` x ``--depth`` depth, ``--texture`` x ``--texture`` texture: the
unit count depends on the speech, not on the resolution; the F- and U-quadratic stages
see the same F and U as at full resolution), built once (``vss build``'s default
stages; the similarity stage is reused when the corpus exists).  Then, each in a fresh
process (:func:`common.child`: time and peak RSS of that process):

* ``transitions`` dense: today's stage with the whole matrix -- the exact mean over
  all pairs for sigma, P (F, F) written blockwise (``TransitionParams(matrix=True,
  sigma_pairs=0)``); boundary-only: sigma from a seeded sample of 200,000 pairs, no P;
* ``graph`` dense: :func:`vss_core.graph.edges.build_graph` reading the stored P, held
  as (U, U) arrays, written in the format versions had before the sparse graph
  (``prob``, ``stitch_from``, ``stitch_to``, ``selection/logw``);  sparse: the default
  graph stage, P computed in the stitch windows from the projections, K best per unit
  and class each way, stored as compressed rows;
* in the dense graph's process, the sparse graphs of several K from the same P
  (:func:`vss_core.graph.sparse.sparsify`): how many 100-phone Viterbi searches pick the
  same units as on the dense graph, and what the others lose on the dense objective;
* Viterbi of 100 phones (in-process, the median of 20 searches after one warm-up
  that compiles), with and without the context target cost, on each graph.

Prints every figure and writes ``bench/results/graph_sparse.json``.
"""

from __future__ import annotations

import argparse
import json
import shutil
import time
from pathlib import Path

import numpy as np

RESULTS = Path(__file__).parent / "results" / "graph_sparse.json"
N_TARGETS = 40  # 100-phone targets whose selections are compared



SPARSE_K = 3
"""K of the sparse side of the comparison (the build's default, ``GraphParams.top_k``,
is 0 -- every edge -- since K = 3 cost held-out quality; see docs/performance.md)."""

def _load(corpus: str):
    """(y, sessions, units, version attrs) of the current version."""
    from vss_core.corpus.versions import open_stage, version_attrs
    from vss_core.graph.store import read_units

    snap = version_attrs(corpus)
    y = open_stage(corpus, "similarity")["projections"][:]
    units = read_units(open_stage(corpus, "graph"))
    return y, snap["sessions"], units, snap


def _du(path: Path) -> int:
    return sum(p.stat().st_size for p in Path(path).rglob("*") if p.is_file())


def _targets(units, n: int, seed: int = 0) -> list[list[str]]:
    rng = np.random.default_rng(seed)
    return [[str(p) for p in rng.choice(units.phone, size=100)] for _ in range(n)]


def _viterbi_times(search, units, y) -> dict:
    """Median and max ms of 20 searches for a 100-phone target, plain and with the
    context target cost (weight 1), after one warm-up each."""
    from vss_core.graph.context import ContextModel
    from vss_core.graph.selection import candidates

    target = _targets(units, 1)[0]
    cands = candidates(target, units, warn=False).units
    ctx = ContextModel.fit(units, y, np.ones(len(units), bool))
    rows, durations = ctx.target_rows(target), np.full(len(target), 0.12)
    out = {"mean_candidates_per_phone": float(np.mean([len(c) for c in cands]))}
    for name, costs in (("plain", None), ("context", ctx.costs(rows, cands, 1.0, durations))):
        search(cands, costs)  # warm-up (numba compiles or loads its cache)
        times = []
        for _ in range(20):
            t0 = time.perf_counter()
            search(cands, costs)
            times.append(time.perf_counter() - t0)
        out[f"viterbi_{name}_100_phones_ms_median"] = 1000 * float(np.median(times))
        out[f"viterbi_{name}_100_phones_ms_max"] = 1000 * float(np.max(times))
    return out


def child_transitions(corpus: str, mode: str, out_dir: str) -> dict:
    """The transitions stage alone: ``dense`` (exact sigma, P stored in ``out_dir``) or
    ``sparse`` (sampled sigma, no P)."""
    import zarr

    from vss_core.compute import one_blas_thread
    from vss_core.params import TransitionParams
    from vss_core.similarity.transitions import write_transitions

    y, sessions, _, _ = _load(corpus)
    tp = TransitionParams(matrix=True, sigma_pairs=0) if mode == "dense" else TransitionParams()
    g = zarr.open_group(str(Path(out_dir) / f"transitions-{mode}"), mode="w", zarr_format=3)
    with one_blas_thread():
        t0 = time.perf_counter()
        info = write_transitions(g, y, sessions, tp)
        dt = time.perf_counter() - t0
    g.create_array("thumbnail", data=info["thumbnail"])
    return {"seconds": dt, "sigma": info["sigma"], "mean_distance": info["mean_distance"],
            "sigma_estimate": dict(g.attrs["sigma_estimate"]),
            "disk_bytes": _du(Path(out_dir) / f"transitions-{mode}")}


def _write_dense_graph(group, units, gr) -> None:
    """The graph group in the format of versions made before the sparse graph."""
    import zarr

    from vss_core.graph.selection import class_order, log_weights

    u = group.create_group("units")
    for name, values in units.to_dict().items():
        if values.dtype == object:
            u.create_array(name, shape=values.shape, dtype=str, dimension_names=("unit",))[:] = \
                values
        else:
            u.create_array(name, data=values, dimension_names=("unit",))
    group.create_array("prob", data=gr.prob, dimension_names=("from_unit", "to_unit"))
    n = len(units)
    arrays = [group.create_array(name, shape=(n, n), dtype=np.int32,
                                 dimension_names=("from_unit", "to_unit"))
              for name in ("stitch_from", "stitch_to")]
    step = max(1, int(arrays[0].chunks[0])) * max(1, 512 // max(1, int(arrays[0].chunks[0])))
    for r0 in range(0, n, step):
        r = slice(r0, min(r0 + step, n))
        for arr, frames in zip(arrays, gr.stitches.frames(r)):
            arr[r] = frames.astype(np.int32)
    perm = class_order(units)
    sel = group.create_group("selection")
    sel.create_array("order", data=perm.astype(np.int64), dimension_names=("rank",))
    logw = log_weights(np.ascontiguousarray(gr.prob[np.ix_(perm, perm)]))
    sel.create_array("logw", data=logw, chunks=(max(1, min(n, 1024)), max(1, n)),
                     compressors=(zarr.codecs.BloscCodec(cname="lz4", clevel=1,
                                                         shuffle="shuffle"),),
                     dimension_names=("from_rank", "to_rank"))
    group.attrs.update({"counts": gr.counts})


def child_graph_dense(corpus: str, out_dir: str, ks: str) -> dict:
    """The dense graph from the stored P; its bytes, its Viterbi; and the selections of
    sparse graphs of each K (made from the same P values) against it."""
    import zarr

    from vss_core.compute import one_blas_thread
    from vss_core.graph.context import ContextModel
    from vss_core.graph.edges import build_graph
    from vss_core.graph.search import SparseSelectionGraph
    from vss_core.graph.selection import SelectionGraph, candidates, path_log_prob
    from vss_core.graph.sparse import build_sparse_graph, sparsify
    from vss_core.params import GraphParams, TransitionParams
    from vss_core.similarity.windows import TransitionWindows

    y, sessions, units, _ = _load(corpus)
    p = zarr.open_array(str(Path(out_dir) / "transitions-dense" / "P"), mode="r")
    with one_blas_thread():
        t0 = time.perf_counter()
        gr = build_graph(p, units, GraphParams())
        dt = time.perf_counter() - t0
    g = zarr.open_group(str(Path(out_dir) / "graph-dense"), mode="w", zarr_format=3)
    _write_dense_graph(g, units, gr)
    t0 = time.perf_counter()
    sg = SelectionGraph(gr.prob, units)
    sg_s = time.perf_counter() - t0
    out = {"seconds": dt, "counts": gr.counts, "graph_bytes": gr.prob.nbytes + gr.stitches.nbytes,
           "selection_bytes": int(sg.logw.nbytes + sg.perm.nbytes + sg.inv.nbytes),
           "disk_bytes": _du(Path(out_dir) / "graph-dense"), "selection_graph_s": sg_s}
    out |= _viterbi_times(sg.viterbi, units, y)
    # selections of sparse graphs of several K from this P, against the dense graph's
    ks = sorted({int(k) for k in ks.split(",")}, reverse=True)
    # (P in the windows from the projections with this P's sigma: the stored values,
    # tests/test_sparse_graph.py; faster than decompressing the stored chunks again)
    win = TransitionWindows(y, sessions, float(p.attrs["sigma"]), TransitionParams().diagonal_taps)
    t0 = time.perf_counter()
    with one_blas_thread():
        biggest = build_sparse_graph(win, units, GraphParams(top_k=ks[0]))
    out["sparse_k_max_from_windows_s"] = time.perf_counter() - t0
    ctx = ContextModel.fit(units, y, np.ones(len(units), bool))
    targets = _targets(units, N_TARGETS, seed=1)
    cands = [candidates(t, units, warn=False).units for t in targets]
    costs = [ctx.costs(ctx.target_rows(t), c, 1.0, np.full(len(t), 0.12))
             for t, c in zip(targets, cands)]

    def objective(path, cost, cand):
        unary = sum(float(k[list(c).index(u)]) for u, k, c in zip(path, cost, cand)) \
            if cost is not None else 0.0
        return path_log_prob(gr.prob, path) - unary

    ref = {kind: [sg.viterbi(c, k if kind == "context" else None) for c, k in zip(cands, costs)]
           for kind in ("plain", "context")}
    agree = {}
    for k in ks:
        sp = biggest if k == ks[0] else sparsify(biggest, units, k)
        ss = SparseSelectionGraph(sp, units)
        row = {"edges": sp.n_edges, "graph_bytes": sp.nbytes, "selection_bytes": ss.nbytes}
        for kind in ("plain", "context"):
            same_paths, same_units, regret = 0, 0, []
            for c, cost, (rp, _) in zip(cands, costs, ref[kind]):
                cost = cost if kind == "context" else None
                path, _ = ss.viterbi(c, cost)
                same_paths += path == rp
                same_units += sum(a == b for a, b in zip(path, rp))
                regret.append((objective(rp, cost, c) - objective(path, cost, c)) / (len(rp) - 1))
            row[kind] = {"same_paths": same_paths, "targets": len(cands),
                         "same_units": same_units / (100 * len(cands)),
                         "dense_objective_loss_per_join_mean": float(np.mean(regret)),
                         "dense_objective_loss_per_join_max": float(np.max(regret))}
        agree[str(k)] = row
    return out | {"sparse_vs_dense_selections": agree}


def child_graph_sparse(corpus: str, out_dir: str, sigma: str) -> dict:
    """The default graph stage: P in the stitch windows (computed from the projections
    with the boundary-only transitions stage's sigma), K best per unit and class."""
    import zarr

    from vss_core.compute import one_blas_thread
    from vss_core.graph.search import SparseSelectionGraph
    from vss_core.graph.sparse import build_sparse_graph
    from vss_core.graph.store import read_selection, write_graph
    from vss_core.params import GraphParams, TransitionParams
    from vss_core.similarity.windows import TransitionWindows

    y, sessions, units, _ = _load(corpus)
    win = TransitionWindows(y, sessions, float(sigma), TransitionParams().diagonal_taps)
    with one_blas_thread():
        t0 = time.perf_counter()
        gr = build_sparse_graph(win, units, GraphParams(top_k=SPARSE_K))
        dt = time.perf_counter() - t0
    g = zarr.open_group(str(Path(out_dir) / "graph-sparse"), mode="w", zarr_format=3)
    write_graph(g, units, gr)
    t0 = time.perf_counter()
    ss = read_selection(zarr.open_group(str(Path(out_dir) / "graph-sparse"), mode="r"))
    load_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    SparseSelectionGraph(gr, units)
    prep_s = time.perf_counter() - t0
    out = {"seconds": dt, "counts": gr.counts, "graph_bytes": gr.nbytes,
           "selection_bytes": ss.nbytes, "disk_bytes": _du(Path(out_dir) / "graph-sparse"),
           "read_and_prepare_s": load_s, "selection_graph_s": prep_s,
           "offset_dtypes": [str(gr.from_off.dtype), str(gr.to_off.dtype)]}
    return out | _viterbi_times(ss.viterbi, units, y)


def corpus_for(workdir: Path, frames: int, depth: int, texture: int) -> tuple[Path, dict]:
    """The direct-mode corpus, built with the default stages (once)."""
    from vss_core.build import build
    from vss_core.corpus.versions import current_version
    from vss_core.params import BuildParams, SelectionParams, WaveletParams
    from vss_core.rig.capture import write_direct_corpus
    from vss_core.rig.params import RigParams

    path = workdir / f"corpus-sparse-{frames}-{depth}x{texture}"
    info = {}
    if not (path / "zarr.json").exists():
        shutil.rmtree(path, ignore_errors=True)
        t0 = time.perf_counter()
        write_direct_corpus(path, frames, seed=0,
                            params=RigParams(depth_shape=(depth, depth),
                                             texture_shape=(texture, texture)))
        info["generate_s"] = time.perf_counter() - t0
        print(f"  wrote {frames}-frame direct corpus ({depth}x{depth} depth, {texture}x{texture} "
              f"texture) in {info['generate_s']:.0f} s", flush=True)
    if current_version(path) is None:
        t0 = time.perf_counter()
        rep = build(path, BuildParams(wavelet=WaveletParams(texture_levels=None),
                                      selection=SelectionParams(context_weight=1.0)))
        info["build_s"] = time.perf_counter() - t0
        info["build_stages_s"] = rep.seconds
        print(f"  built it in {info['build_s']:.0f} s: " + ", ".join(
            f"{k} {v:.1f} s" for k, v in rep.seconds.items()), flush=True)
    return path, info


def run(frames: int, workdir: Path, depth: int, texture: int, ks: str) -> dict:
    from common import child

    corpus, info = corpus_for(workdir, frames, depth, texture)
    scratch = workdir / f"graph-sparse-scratch-{frames}"
    shutil.rmtree(scratch, ignore_errors=True)
    scratch.mkdir(parents=True)
    try:
        tr = {m: child("bench_graph_sparse:child_transitions", corpus, m, scratch)
              for m in ("dense", "sparse")}
        for m, r in tr.items():
            print(f"  transitions {m}: {r['seconds']:.1f} s, peak RSS {r['peak_rss_mib']:.0f} MiB, "
                  f"{r['disk_bytes'] / 1e6:.1f} MB on disk", flush=True)
        gd = child("bench_graph_sparse:child_graph_dense", corpus, scratch, ks)
        print(f"  graph dense: {gd['seconds']:.1f} s, peak RSS {gd['peak_rss_mib']:.0f} MiB",
              flush=True)
        gs = child("bench_graph_sparse:child_graph_sparse", corpus, scratch,
                   tr["sparse"]["sigma"])
        print(f"  graph sparse: {gs['seconds']:.1f} s, peak RSS {gs['peak_rss_mib']:.0f} MiB",
              flush=True)
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    exact, est = tr["dense"]["mean_distance"], tr["sparse"]["sigma_estimate"]
    sampled = tr["sparse"]["mean_distance"]
    units = gd["counts"]["units"]
    out = {"frames": frames, "units": units, "depth": depth, "texture": texture,
           "corpus": str(corpus), "corpus_info": info, "transitions": tr,
           "graph_dense": gd, "graph_sparse": gs,
           "sigma": {"exact_mean_distance": exact, "sampled_mean_distance": sampled,
                     "pairs": est["pairs"], "seed": est["seed"],
                     "relative_error": abs(sampled - exact) / exact,
                     "relative_stderr": est["stderr"] / exact},
           "ratios": {
               "graph_memory_sparse_over_dense": gs["graph_bytes"] / gd["graph_bytes"],
               "graph_and_selection_memory_sparse_over_dense":
                   (gs["graph_bytes"] + gs["selection_bytes"])
                   / (gd["graph_bytes"] + gd["selection_bytes"]),
               "graph_disk_sparse_over_dense": gs["disk_bytes"] / gd["disk_bytes"],
               "transitions_time_boundary_over_dense":
                   tr["sparse"]["seconds"] / tr["dense"]["seconds"],
               "transitions_peak_rss_boundary_over_dense":
                   tr["sparse"]["peak_rss_mib"] / tr["dense"]["peak_rss_mib"],
               "transitions_plus_graph_time_boundary_over_dense":
                   (tr["sparse"]["seconds"] + gs["seconds"])
                   / (tr["dense"]["seconds"] + gd["seconds"]),
               "graph_stage_peak_rss_sparse_over_dense":
                   gs["peak_rss_mib"] / gd["peak_rss_mib"],
               "viterbi_context_sparse_over_dense":
                   gs["viterbi_context_100_phones_ms_median"]
                   / gd["viterbi_context_100_phones_ms_median"]}}
    return out


def report(r: dict) -> None:
    gd, gs, tr, rt = r["graph_dense"], r["graph_sparse"], r["transitions"], r["ratios"]
    print(f"\n{r['frames']} frames ({r['depth']}x{r['depth']} depth, {r['texture']}x"
          f"{r['texture']} texture), {r['units']} units; one run, side by side")
    c = gs["counts"]
    print(f"edges: dense {gd['counts']['after_self']} of {gd['counts']['ordered_pairs']} pairs "
          f"({100 * gd['counts']['after_self'] / gd['counts']['ordered_pairs']:.1f} %); sparse "
          f"(K = {c['top_k']}) {c['kept']} ({c['kept'] / r['units']:.0f} per unit)")
    print(f"graph in memory: dense {gd['graph_bytes'] / 1e6:.1f} MB (+ selection "
          f"{gd['selection_bytes'] / 1e6:.1f} MB), sparse {gs['graph_bytes'] / 1e6:.2f} MB "
          f"(+ selection {gs['selection_bytes'] / 1e6:.2f} MB): "
          f"{rt['graph_memory_sparse_over_dense']:.4f} (1/"
          f"{1 / rt['graph_memory_sparse_over_dense']:.1f}); with the selection graphs "
          f"1/{1 / rt['graph_and_selection_memory_sparse_over_dense']:.1f}")
    print(f"graph on disk: dense {gd['disk_bytes'] / 1e6:.1f} MB, sparse "
          f"{gs['disk_bytes'] / 1e6:.2f} MB: 1/{1 / rt['graph_disk_sparse_over_dense']:.1f}")
    for kind in ("plain", "context"):
        print(f"Viterbi 100 phones, {kind} (in-process, median of 20): dense "
              f"{gd[f'viterbi_{kind}_100_phones_ms_median']:.2f} ms, sparse "
              f"{gs[f'viterbi_{kind}_100_phones_ms_median']:.2f} ms (max "
              f"{gs[f'viterbi_{kind}_100_phones_ms_max']:.2f} ms); "
              f"{gs['mean_candidates_per_phone']:.0f} candidates a phone")
    s = r["sigma"]
    print(f"sigma: mean distance from {s['pairs']} pairs (seed {s['seed']}) "
          f"{s['sampled_mean_distance']:.6g} vs exact {s['exact_mean_distance']:.6g}: relative "
          f"error {s['relative_error']:.2e} (standard error {s['relative_stderr']:.2e})")
    print(f"transitions stage: dense (exact sigma + P written) {tr['dense']['seconds']:.1f} s, "
          f"peak RSS {tr['dense']['peak_rss_mib']:.0f} MiB, {tr['dense']['disk_bytes'] / 1e6:.0f} "
          f"MB; boundary-only {tr['sparse']['seconds']:.2f} s, peak RSS "
          f"{tr['sparse']['peak_rss_mib']:.0f} MiB, {tr['sparse']['disk_bytes'] / 1e6:.2f} MB "
          f"(time x{rt['transitions_time_boundary_over_dense']:.3f}, peak "
          f"x{rt['transitions_peak_rss_boundary_over_dense']:.2f})")
    print(f"graph stage: dense (reads stored P) {gd['seconds']:.1f} s, peak RSS "
          f"{gd['peak_rss_mib']:.0f} MiB; sparse (P computed in the windows) {gs['seconds']:.1f} "
          f"s, peak RSS {gs['peak_rss_mib']:.0f} MiB; transitions + graph "
          f"x{rt['transitions_plus_graph_time_boundary_over_dense']:.2f} in time")
    for k, row in gd["sparse_vs_dense_selections"].items():
        parts = [f"{kind}: {row[kind]['same_paths']}/{row[kind]['targets']} paths, "
                 f"{100 * row[kind]['same_units']:.1f} % units, dense objective "
                 f"-{row[kind]['dense_objective_loss_per_join_mean']:.3f}/join (max "
                 f"{row[kind]['dense_objective_loss_per_join_max']:.3f})"
                 for kind in ("plain", "context")]
        print(f"K = {k} ({row['edges']} edges, {row['graph_bytes'] / 1e6:.1f} MB) as dense: "
              + "; ".join(parts))


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, nargs="+", default=[18000])
    ap.add_argument("--workdir", type=Path, default=Path("/tmp/vss-bench"))
    ap.add_argument("--depth", type=int, default=40, help="Depth map side (reduced).")
    ap.add_argument("--texture", type=int, default=48, help="Texture side (reduced).")
    ap.add_argument("--ks", default="8,4,3,2", help="K of the sparse graphs whose selections "
                    "are compared with the dense graph's.")
    args = ap.parse_args()
    out = json.loads(RESULTS.read_text()) if RESULTS.exists() else {}
    for f in args.frames:
        print(f"{f} frames:", flush=True)
        r = run(f, args.workdir, args.depth, args.texture, args.ks)
        report(r)
        out[str(f)] = r
        RESULTS.parent.mkdir(parents=True, exist_ok=True)
        RESULTS.write_text(json.dumps(out, indent=2) + "\n")


if __name__ == "__main__":
    main()
