"""3×3×3 median filter: vss_core.similarity.median.median3 against scipy.ndimage.median_filter.

Both run on one thread (scipy's filter is single-threaded; median3 uses no numba
parallelism).  For each shape: best-of-N wall time of scipy ``median_filter(size=3,
mode="reflect")`` and of ``median3`` (public call: validation, allocation, kernel) and
of ``median3`` into a preallocated ``out``; ns per element, the speed-up, and an
exact-equality check of the outputs.  The cold numba compile time is measured in a
fresh process with an empty numba cache, and the first call of this process (which
may load the on-disk cache) is reported beside it.  Figures are printed and written to
``bench/results/median.json``.

    python bench/bench_median.py
    python bench/bench_median.py --shapes 64x200x200 32x256x256 --repeat 7
"""

from __future__ import annotations

import os
import platform
import sys
import tempfile
import time

import numpy as np
import scipy
import scipy.ndimage as ndi
from common import Bench, child


def child_cold() -> dict:
    """Import and first-call seconds of the median (run in a fresh process)."""
    t0 = time.perf_counter()
    from vss_core.similarity.median import median3
    t1 = time.perf_counter()
    median3(np.zeros((3, 4, 5), np.float32))
    return {"import_s": t1 - t0, "first_call_s": time.perf_counter() - t1}


def cold_compile_seconds() -> tuple[float, float]:
    """(import s, first-call s) in a fresh process whose numba cache is empty."""
    with tempfile.TemporaryDirectory() as cache:
        r = child("bench_median:child_cold", env={"NUMBA_CACHE_DIR": cache})
    return r["import_s"], r["first_call_s"]


def best_time(fn, repeat: int) -> float:
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def parse_shape(text: str) -> tuple[int, int, int]:
    t, h, w = (int(v) for v in text.lower().split("x"))
    return t, h, w


def main(argv=None) -> dict:
    bench = Bench(__doc__, "median.json", keep=False,
                  quick={"shapes": [(8, 20, 20)], "repeat": 1, "scipy_repeat": 1})
    bench.add("--shapes", nargs="+", type=parse_shape,
              default=[(64, 200, 200), (32, 256, 256)], help="TxHxW, e.g. 64x200x200")
    bench.add("--repeat", type=int, default=5, help="timed runs of median3 (best of)")
    bench.add("--scipy-repeat", type=int, default=2, help="timed runs of scipy")
    bench.add("--seed", type=int, default=0)
    args = bench.parse(argv)

    print("cold compile (fresh process, empty numba cache) ...", flush=True)
    cold_import, cold_first = cold_compile_seconds()
    print(f"  import {cold_import:.2f} s, first call (compile) {cold_first:.2f} s")

    t0 = time.perf_counter()
    from vss_core.similarity.median import median3
    warm = np.zeros((3, 4, 5), np.float32)
    median3(warm)
    first_call = time.perf_counter() - t0
    print(f"this process: import + first call {first_call:.2f} s (on-disk cache if present)")

    rng = np.random.default_rng(args.seed)
    rows = []
    for shape in args.shapes:
        x = rng.standard_normal(shape).astype(np.float32)
        n = x.size
        ref = ndi.median_filter(x, size=3, mode="reflect")
        got = median3(x)
        identical = bool(np.array_equal(got, ref))
        bit_identical = bool(np.array_equal(got.view(np.int32), ref.view(np.int32)))
        t_scipy = best_time(lambda x=x: ndi.median_filter(x, size=3, mode="reflect"),
                            args.scipy_repeat)
        t_vss = best_time(lambda x=x: median3(x), args.repeat)
        out = np.empty_like(x)
        t_out = best_time(lambda x=x, out=out: median3(x, out=out), args.repeat)
        row = {
            "shape": list(shape),
            "elements": n,
            "scipy_ns_per_element": t_scipy / n * 1e9,
            "median3_ns_per_element": t_vss / n * 1e9,
            "median3_out_ns_per_element": t_out / n * 1e9,
            "speedup": t_scipy / t_vss,
            "speedup_out": t_scipy / t_out,
            "identical": identical,
            "bit_identical": bit_identical,
        }
        rows.append(row)
        print(f"{'x'.join(map(str, shape)):>12}: scipy {row['scipy_ns_per_element']:7.1f} ns/el"
              f" | median3 {row['median3_ns_per_element']:5.2f} ns/el"
              f" (into out {row['median3_out_ns_per_element']:5.2f})"
              f" | speed-up {row['speedup']:5.1f}x ({row['speedup_out']:5.1f}x)"
              f" | identical {identical} (bits {bit_identical})", flush=True)
        if not identical:
            print("  OUTPUTS DIFFER", file=sys.stderr)

    import numba
    result = {
        "benchmark": "median3 vs scipy.ndimage.median_filter(size=3, mode='reflect')",
        "threads": 1,
        "cold_import_s": cold_import,
        "cold_first_call_compile_s": cold_first,
        "first_call_this_process_s": first_call,
        "repeat": args.repeat,
        "scipy_repeat": args.scipy_repeat,
        "shapes": rows,
        "environment": {"processor": platform.processor() or platform.machine(),
                        "cpu_count": os.cpu_count(), "python": platform.python_version(),
                        "numpy": np.__version__, "scipy": scipy.__version__,
                        "numba": numba.__version__},
    }
    print(f"written {bench.save(result)}")
    if not all(r["identical"] for r in rows):
        raise SystemExit(1)
    return result


if __name__ == "__main__":
    main()
