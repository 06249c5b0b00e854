"""Planning time of one synthesis per selection method, on a built corpus (in-process).

What ``vss synthesize`` runs between reading the target and reading frames: a
:class:`~vss_core.synthesis.planning.Planner` on the corpus's current version and its
``plan`` of a 100-phone target (phones drawn from the corpus's units with a seed,
100-150 ms each), for every method -- the default (the version's target cost: the
trajectory cost where the build chose it), the context cost, the trajectory cost alone
(no joins), the paper's transition-only Viterbi, greedy tiles.  The first plan of each
method pays the one-off loads (selection graph, models) and is reported apart; then the
median and maximum of ``--repeat`` plans.  Twice: as ``vss synthesize`` plans (one plan
per process: the stitch frames of the chosen path's pairs are read from the store), and
as a long-lived planner plans (``Planner(hold=True)``, as the warm synthesizer and the
viewer's service hold it: everything loaded once, a plan reads nothing from disk), with
the held planner's load time.  Prints the figures and writes ``bench/results/plan.json``
(one entry per corpus size).

    python bench/bench_plan.py --frames 18000      # writes the corpus if missing
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np
from common import Bench

METHODS = ("viterbi", "context", "trajectory-only", "paper", "greedy")


def corpus_path(workdir: Path, frames: int, seed: int) -> Path:
    from vss_core.build import build
    from vss_core.rig.capture import write_direct_corpus
    from vss_core.rig.params import RigParams

    path = workdir / f"corpus-plan-small-{frames}-s{seed}"
    if not (path / "zarr.json").exists():
        t = time.perf_counter()
        write_direct_corpus(path, frames, seed=seed,
                            params=RigParams(depth_shape=(60, 60), texture_shape=(64, 64)),
                            sentences_per_session=10)
        print(f"  wrote a {frames}-frame corpus in {time.perf_counter() - t:.0f} s", flush=True)
        t = time.perf_counter()
        build(path)
        print(f"  built it in {time.perf_counter() - t:.0f} s", flush=True)
    return path


def _time_methods(planner, target, repeat: int, label: str) -> dict:
    out = {}
    for m in METHODS:
        t0 = time.perf_counter()
        planner.plan(target, m, warn=False)
        first = time.perf_counter() - t0
        times = []
        for _ in range(repeat):
            t0 = time.perf_counter()
            planner.plan(target, m, warn=False)
            times.append(time.perf_counter() - t0)
        out[m] = {"first_ms": round(1000 * first, 2),
                  "median_ms": round(1000 * float(np.median(times)), 2),
                  "max_ms": round(1000 * float(np.max(times)), 2)}
        print(f"  {label:6s} {m:16s} first {out[m]['first_ms']:8.1f} ms   median "
              f"{out[m]['median_ms']:7.1f} ms   max {out[m]['max_ms']:7.1f} ms", flush=True)
    return out


def measure(corpus: Path, n_phones: int, repeat: int, seed: int) -> dict:
    from vss_core.capture.labels import PhoneIntervals
    from vss_core.synthesis.planning import Planner

    t0 = time.perf_counter()
    planner = Planner(corpus)
    load_s = time.perf_counter() - t0
    rng = np.random.default_rng(seed)
    phones = tuple(str(p) for p in rng.choice(planner.units.phone, size=n_phones))
    dur = rng.uniform(0.10, 0.15, size=n_phones)
    end = np.cumsum(dur)
    target = PhoneIntervals(start=end - dur, end=end, phone=phones, label=phones,
                            source="bench_plan")
    out = {"frames": int(planner.attrs["n_frames"]), "units": int(len(planner.units)),
           "phones": n_phones, "target_s": round(float(end[-1]), 3),
           "target_cost": planner.target_cost, "planner_load_s": round(load_s, 4)}
    out.update(_time_methods(planner, target, repeat, "cold"))
    plans = {m: planner.plan(target, m, warn=False, seed=0) for m in METHODS}
    del planner
    t0 = time.perf_counter()
    held = Planner(corpus, hold=True)
    out["held_load_s"] = round(time.perf_counter() - t0, 4)
    out["held"] = _time_methods(held, target, repeat, "held")
    # held or not, the same planner: the same units and the same frames played
    again = {m: held.plan(target, m, warn=False, seed=0) for m in METHODS}
    out["held_same_plan"] = {m: bool(list(again[m].path) == list(plans[m].path)
                                     and np.array_equal(again[m].source, plans[m].source))
                             for m in METHODS}
    return out


def main(argv=None):
    bench = Bench(__doc__, "plan.json", workdir="/tmp/vss-bench",
                  quick={"frames": 400, "phones": 10, "repeat": 2})
    bench.add("--frames", type=int, default=18000)
    bench.add("--corpus", type=Path, help="a built corpus (default: generated)")
    bench.add("--phones", type=int, default=100)
    bench.add("--repeat", type=int, default=20)
    bench.add("--seed", type=int, default=0)
    args = bench.parse(argv)
    from vss_core.compute import one_blas_thread

    corpus = args.corpus or corpus_path(args.workdir, args.frames, 7)
    with one_blas_thread():
        res = measure(corpus, args.phones, args.repeat, args.seed)
    res["load_average"] = round(os.getloadavg()[0], 2)
    print(f"  planner load {res['planner_load_s']:.2f} s, held {res['held_load_s']:.2f} s; "
          f"{res['units']} units, "
          f"default target cost {res['target_cost']} (in-process)")
    bench.results[str(res["frames"])] = res  # one entry per corpus size
    print(f"results: {bench.save()}")


if __name__ == "__main__":
    main()
