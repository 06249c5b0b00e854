"""Incremental rebuild benchmark: add ``--add`` frames (new rig sessions) to a fully
built ``--frames``-frame direct-mode corpus and time the incremental build against the
full build (issue 5: adding 1,000 frames to 18,000 must cost at most 15 % of a full
build).

Steps (each build in a fresh process, timed there, with its peak RSS):

1. the base corpus ``<workdir>/corpus-direct-18k`` (or ``-<frames>``) of
   ``bench_build.py``, generated if missing (~270 s at 18,000 frames);
2. a clone of its frames in ``<workdir>/corpus-incr-<frames>`` (chunk files of depth
   and texture hard-linked, everything else copied, with the frames' checksum
   manifests: the base corpus is never written);
3. a full build of the clone (version v0001);
4. ``--add`` frames appended as new rig sessions (``write_direct_corpus(append=True)``);
5. the incremental build (v0002), and a build with nothing new (unchanged);
6. with ``--full-after``, a full rebuild (``full=True``) of the grown corpus, and with
   ``--check``, a comparison of the incremental result with a rebuild on the same
   metric (``basis_from="v0001"``, small corpora only).

Figures are printed and written to ``bench/results/incremental.json``; corpora stay
under ``--workdir`` (default /tmp/vss-bench), never in git.
"""

from __future__ import annotations

import json
import os
import shutil
import time
from pathlib import Path

from bench_build import direct_corpus
from common import Bench, child  # the same 18k corpus as bench_build.py


def child_build(corpus: str, kw: str) -> dict:
    """One build in a fresh process (run by :func:`common.child`); ``kw`` as JSON."""
    from vss_core.build import build

    t = time.perf_counter()
    kw = json.loads(kw)
    if "drift_threshold" in kw:
        from vss_core.params import BuildParams, IncrementalParams
        kw["params"] = BuildParams(incremental=IncrementalParams(kw.pop("drift_threshold")))
    rep = build(corpus, **kw)
    return {"seconds": time.perf_counter() - t, "mode": rep.mode, "version": rep.version,
            "stages": rep.stages, "stage_seconds": rep.seconds, "drift": rep.drift,
            "frames_added": rep.frames_added, "reason": rep.reason,
            "frames": rep.figures["frames"]}


def child_check(corpus: str) -> dict:
    """Differences between the incremental version (v0002) and a rebuild on its metric."""
    import numpy as np

    from vss_core.corpus.versions import open_stage

    out = {}
    for st, var in (("similarity", "projections"), ("transitions", "P"), ("graph", "prob"),
                    ("graph", "stitch_from"), ("graph", "stitch_to")):
        a, b = open_stage(corpus, st, "v0002")[var][:], open_stage(corpus, st, "v0003")[var][:]
        out[f"{st}/{var}"] = {"max_abs_diff": float(np.abs(a.astype(float) - b).max()),
                              "equal": bool(np.array_equal(a, b))}
    return out


def _build(corpus: Path, **kw) -> dict:
    r = child("bench_incremental:child_build", corpus, json.dumps(kw))
    print(f"  build {kw or ''}: {r['mode']} -> {r['version']} in {r['seconds']:.1f} s "
          f"(drift {r['drift']}, stages {r['stages']}, "
          + ", ".join(f"{k} {v:.1f} s" for k, v in r["stage_seconds"].items()) + ")",
          flush=True)
    return r


def clone_frames(base: Path, dst: Path) -> None:
    """A corpus with the base's frames and nothing built: chunk files of depth and
    texture hard-linked (zarr replaces files by rename, so neither store can change
    the other's), all other files copied."""
    from vss_core.corpus.store import consolidate

    shutil.rmtree(dst, ignore_errors=True)
    shutil.rmtree(dst.parent / (dst.name + ".report"), ignore_errors=True)
    dst.mkdir(parents=True)
    shutil.copy2(base / "zarr.json", dst / "zarr.json")
    for entry in base.iterdir():
        if not entry.is_dir() or not (entry / "zarr.json").is_file() or entry.name in (
                "similarity", "transitions", "graph", "versions"):
            continue
        for dirpath, _dirs, files in os.walk(entry):
            rel = Path(dirpath).relative_to(base)
            (dst / rel).mkdir(parents=True, exist_ok=True)
            for f in files:
                src = Path(dirpath) / f
                if f.endswith(".partial"):
                    continue
                if entry.name in ("depth", "texture") and f != "zarr.json":
                    os.link(src, dst / rel / f)
                else:
                    shutil.copy2(src, dst / rel / f)
    # the frames' checksum manifests (the built versions' stay behind with them)
    shutil.copytree(base / ".vss-manifest", dst / ".vss-manifest")
    truth = base.parent / (base.name + ".ground_truth")
    if truth.is_dir():
        shutil.copytree(truth, dst.parent / (dst.name + ".ground_truth"), dirs_exist_ok=True)
    consolidate(dst)


def main(argv=None):
    bench = Bench(__doc__, "incremental.json", workdir="/tmp/vss-bench", keep=False,
                  quick={"frames": 200, "add": 50, "check": True})
    bench.add("--frames", type=int, default=18000)
    bench.add("--add", type=int, default=1000)
    bench.add("--full-after", action="store_true",
              help="also time a full rebuild of the grown corpus")
    bench.add("--check", action="store_true",
              help="compare with a rebuild on the same metric (small corpora)")
    bench.add("--drift-threshold", type=float, default=None,
              help="IncrementalParams.drift_threshold (default: its default)")
    args = bench.parse(argv)
    print(f"== base corpus ({args.frames} frames)", flush=True)
    base = direct_corpus(args.workdir, args.frames)
    clone = args.workdir / f"corpus-incr-{args.frames}"
    t0 = time.perf_counter()
    clone_frames(base, clone)
    print(f"  cloned its frames into {clone} in {time.perf_counter() - t0:.1f} s", flush=True)
    print("== full build", flush=True)
    thr = {} if args.drift_threshold is None else {"drift_threshold": args.drift_threshold}
    full = _build(clone, **thr)
    print(f"== append {args.add} frames (new rig sessions)", flush=True)
    from vss_core.rig.capture import write_direct_corpus
    t0 = time.perf_counter()
    info = write_direct_corpus(clone, args.add, seed=0, append=True)
    append_s = time.perf_counter() - t0
    print(f"  appended {info['sessions']} in {append_s:.1f} s", flush=True)
    print("== incremental build", flush=True)
    inc = _build(clone, **thr)
    print("== build with nothing new", flush=True)
    same = _build(clone, **thr)
    res = {"frames": args.frames, "added": args.add, "drift_threshold": args.drift_threshold, "new_sessions": info["sessions"],
           "full_build": full, "append_seconds": append_s, "incremental_build": inc,
           "unchanged_build": same,
           "incremental_over_full": round(inc["seconds"] / full["seconds"], 4),
           "target": 0.15}
    if args.full_after:
        print("== full rebuild of the grown corpus", flush=True)
        res["full_rebuild_after"] = after = _build(clone, full=True, **thr)
        res["incremental_over_full_after"] = round(inc["seconds"] / after["seconds"], 4)
    if args.check:
        print("== rebuild on the same metric (basis_from=v0001) and compare", flush=True)
        if args.full_after:
            raise SystemExit("--check needs v0001, which --full-after retires")
        _build(clone, basis_from="v0001", force=True, **thr)
        res["check_vs_basis_from"] = child("bench_incremental:child_check", clone)
    print(json.dumps({k: v for k, v in res.items() if not isinstance(v, dict)}, indent=1))
    print(f"incremental {inc['seconds']:.1f} s vs full {full['seconds']:.1f} s: "
          f"{100 * res['incremental_over_full']:.1f} % (target <= 15 %); "
          f"nothing new: {same['seconds']:.1f} s ({same['mode']})")
    print(f"results: {bench.save(res)}")


if __name__ == "__main__":
    main()
