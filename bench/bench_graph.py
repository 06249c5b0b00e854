"""Unit-graph stage and Viterbi timing on a built corpus (default: the 18,000-frame
direct-mode corpus of bench_build.py, whose similarity and transitions stages are
reused if unchanged).

Prints the graph stage's time next to the similarity build's (from
bench/results/build.json), the graph stage alone in a fresh process (time, peak RSS, the
bytes the graph holds against the same graph with int64 stitch frames; ``--stage-only``
runs just that), the planner's load, and Viterbi's time for a 100-phone
target with and without the context target cost (in-process); writes
bench/results/graph.json.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
from common import RESULTS_DIR, Bench, child


def child_graph_stage(corpus: str) -> dict:
    """The graph stage alone (``build_graph`` on the current version's P, its params),
    in a fresh process (:func:`common.child` adds the peak RSS): seconds, and the bytes
    the graph holds against the same graph with int64 stitch frames (what it held
    before the stitches became byte offsets)."""
    import zarr

    from vss_core.corpus.versions import current_version, open_stage
    from vss_core.graph.edges import build_graph
    from vss_core.graph.store import read_units
    from vss_core.params import GraphParams

    v = current_version(corpus)
    g = open_stage(corpus, "graph", v)
    units = read_units(g)
    params = GraphParams.from_dict(g.attrs["params"]["graph"]) \
        if "graph" in g.attrs.get("params", {}) else GraphParams()
    p_arr = zarr.open_array(str(Path(corpus) / "versions" / v / "transitions" / "P"), mode="r")
    t0 = time.perf_counter()
    gr = build_graph(p_arr, units, params)
    n = len(units)
    return {"units": n, "seconds": time.perf_counter() - t0,
            "held_mb": (gr.prob.nbytes + gr.stitches.nbytes) / 1e6,
            "stitch_dtypes": [str(gr.stitches.from_off.dtype), str(gr.stitches.to_off.dtype)],
            "held_with_int64_stitches_mb": (gr.prob.nbytes + 2 * 8 * n * n) / 1e6}


def main(argv=None):
    bench = Bench(__doc__, "graph.json")
    bench.add("--corpus", type=Path, default=Path("/tmp/vss-bench/corpus-direct-18k"))
    bench.add("--stage-only", action="store_true",
              help="Only the graph stage in a fresh process (time, memory held, peak "
              "RSS), merged into the results.")
    args = bench.parse(argv)
    stage = child("bench_graph:child_graph_stage", args.corpus.resolve())
    print(f"graph stage alone, fresh process: {stage['seconds']:.1f} s, peak RSS "
          f"{stage['peak_rss_mib']:.0f} MiB; the graph holds {stage['held_mb']:.0f} MB "
          f"({stage['stitch_dtypes']} stitch offsets) against "
          f"{stage['held_with_int64_stitches_mb']:.0f} MB with int64 stitch frames "
          f"({stage['held_with_int64_stitches_mb'] / stage['held_mb']:.2f}x)", flush=True)
    if args.stage_only:
        bench.results["graph_stage_child"] = stage
        bench.save()
        return
    from vss_core.build import build
    from vss_core.corpus.versions import open_stage, version_attrs
    from vss_core.graph.selection import (
        SelectionGraph,
        candidates,
        greedy_tiles,
        log_weights,
        viterbi,
    )
    from vss_core.graph.units import load_units

    rep = build(args.corpus)
    g = open_stage(args.corpus, "graph", rep.version)  # one version throughout
    snap = version_attrs(args.corpus, rep.version)
    prob = g["prob"][:]
    units = load_units(args.corpus, snap)
    rng = np.random.default_rng(0)
    target = [str(p) for p in rng.choice(units.phone, size=100)]
    cands = candidates(target, units).units
    t0 = time.perf_counter()
    logw = log_weights(prob)
    log_s = time.perf_counter() - t0
    viterbi(prob, cands, logw=logw)  # compile
    plain = []
    for _ in range(20):
        t0 = time.perf_counter()
        viterbi(prob, cands, logw=logw)
        plain.append(time.perf_counter() - t0)
    t0 = time.perf_counter()
    sg = SelectionGraph(prob, units)
    sg_s = time.perf_counter() - t0
    times = []
    for _ in range(20):
        t0 = time.perf_counter()
        sg.viterbi(cands)
        times.append(time.perf_counter() - t0)
    t0 = time.perf_counter()
    greedy_tiles(prob, cands, units)
    greedy_s = time.perf_counter() - t0
    # the paper's scale: about 1,300 units (ours has ~4.7x more, fast synthetic speech);
    # keep a random 1,300 of them and time the same target on that subgraph
    keep = np.sort(rng.choice(len(units), size=min(1300, len(units)), replace=False))
    sub_cands = [np.intersect1d(c, keep) for c in cands]
    sub_cands = [c if len(c) else keep[:1] for c in sub_cands]
    sub_times = []
    for _ in range(20):
        t0 = time.perf_counter()
        sg.viterbi(sub_cands)
        sub_times.append(time.perf_counter() - t0)
    # what synthesis runs: the Planner (stored selection graph, context model) and the
    # context target cost of every candidate in the same search
    from vss_core.synthesis.planning import Planner

    t0 = time.perf_counter()
    planner = Planner(args.corpus, rep.version)
    sel = planner._selection_graph()
    load_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    ctx = planner._context_model()
    ctx_fit_s = time.perf_counter() - t0
    weight = planner.context_weight or 1.0
    durations = np.full(len(target), 0.12)
    rows = ctx.target_rows(target)
    sel.viterbi(cands, ctx.costs(rows, cands, weight, durations))
    ctx_times, cost_times = [], []
    for _ in range(20):
        t0 = time.perf_counter()
        costs = ctx.costs(rows, cands, weight, durations)
        t1 = time.perf_counter()
        sel.viterbi(cands, costs)
        ctx_times.append(time.perf_counter() - t0)
        cost_times.append(t1 - t0)
    graph_s = float(g.attrs.get("build_seconds", rep.seconds["graph"]))
    build_json = RESULTS_DIR / "build.json"
    sim_s = None
    if build_json.exists():
        sim_s = json.loads(build_json.read_text()).get("scale", {}).get("18000", {}) \
            .get("build", {}).get("stages", {}).get("similarity")
    out = {"frames": int(snap["n_frames"]), "version": rep.version, "stages": rep.stages,
           "graph_stage_s": graph_s, "similarity_stage_s_from_build_json": sim_s,
           "counts": rep.figures["graph"],
           "log_weights_once_per_graph_ms": 1000 * log_s,
           "selection_graph_once_per_corpus_ms": 1000 * sg_s,
           "viterbi_plain_order_100_phones_ms_median": 1000 * float(np.median(plain)),
           "viterbi_100_phones_ms_median": 1000 * float(np.median(times)),
           "viterbi_100_phones_ms_max": 1000 * float(np.max(times)),
           "planner_load_s": load_s, "context_model_fit_s": ctx_fit_s,
           "context_weight": weight,
           "viterbi_context_100_phones_ms_median": 1000 * float(np.median(ctx_times)),
           "viterbi_context_100_phones_ms_max": 1000 * float(np.max(ctx_times)),
           "context_costs_100_phones_ms_median": 1000 * float(np.median(cost_times)),
           "greedy_100_phones_ms": 1000 * greedy_s,
           "viterbi_100_phones_1300_units_ms_median": 1000 * float(np.median(sub_times)),
           "mean_candidates_per_phone_1300_units": float(np.mean([len(c) for c in sub_cands])),
           "mean_candidates_per_phone": float(np.mean([len(c) for c in cands])),
           "graph_stage_child": stage}
    print(json.dumps(out, indent=1))
    bench.save(out)  # afresh: every figure is of this run


if __name__ == "__main__":
    main()
