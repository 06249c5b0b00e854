"""Crash consistency of the corpus's writers: every single and double crash point.

On a small built rig corpus (3 sessions, 32x32 depth, 48x48 texture, ``v0001`` built),
each writer is killed (SIGKILL) at every durable step it takes
(:mod:`vss_core.corpus.durable` names them), then the recovery that the next writer runs
first is run -- and killed at every one of *its* steps, then run again.  After every
kill and every recovery: ``verify --version all`` passes, a reader sees exactly the
committed frames (the corpus before the write, or a clean run's result), the served
version is there whenever the committed state has one, and the writer runs again to
the clean result.  Writers: ``vss remove``, ``vss ingest`` (a new session), ``vss ingest
--replace`` (a changed session) and ``vss build --force``.

Prints a table and writes ``bench/results/crash.json``.

    python bench/bench_crash.py [--workdir work/bench-crash] [--every 1] [--double-every 1]
                                [--ops remove,ingest,replace,build]
"""

from __future__ import annotations

import shutil
import time
from pathlib import Path

from common import Bench


def prepare(work: Path) -> dict:
    """The base corpus and the captures each writer uses; returns their paths."""
    from vss_core.build import build
    from vss_core.corpus.ingest import ingest
    from vss_core.params import BuildParams, PCAParams, TransitionParams, WaveletParams
    from vss_core.rig.capture import write_capture_set
    from vss_core.rig.params import RigParams

    rig = RigParams(depth_shape=(32, 32), texture_shape=(48, 48))
    staged = work / "staged"
    write_capture_set(staged, n_sessions=4, sentences_per_session=1, seed=5, params=rig,
                      num_workers=2)
    names = sorted(p.name for p in staged.iterdir() if p.is_dir())
    caps = work / "captures"
    caps.mkdir()
    for name in names[:3]:
        shutil.copytree(staged / name, caps / name)
    base = work / "base.zarr"
    from vss_core.params import IngestParams

    ingest(caps, base, IngestParams(frames_per_chunk=16), num_workers=2)
    params = BuildParams(wavelet=WaveletParams(texture_levels=None),
                         pca=PCAParams(n_components=3), transitions=TransitionParams(block=32))
    build(base, params, num_workers=2)
    more = work / "more"  # the three sessions and a fourth
    shutil.copytree(caps, more)
    shutil.copytree(staged / names[3], more / names[3])
    changed = work / "changed"  # the second session re-exported: its frame 1 is frame 0
    shutil.copytree(caps, changed)
    for kind in ("depth", "texture"):
        first, second = sorted((changed / names[1] / kind).iterdir())[:2]
        shutil.copyfile(first, second)
    return {"base": base, "names": names, "more": more, "changed": changed,
            "build": params.to_dict()}


def main(argv=None) -> dict:
    from vss_core.corpus.crashtest import Operation, sweep

    bench = Bench(__doc__, "crash.json", workdir="work/bench-crash", indent=1,
                  quick={"ops": "remove", "every": 1000, "double_every": 1000})
    bench.add("--every", type=int, default=1, help="every n-th writer crash point")
    bench.add("--double-every", type=int, default=1,
              help="every n-th crash point of each recovery")
    bench.add("--ops", default="remove,ingest,replace,build")
    args = bench.parse(argv)
    # the operations of an earlier run that this one does not sweep are kept (each row
    # has its own commit and date), unless that run sampled other crash points
    old = bench.results.get("operations", {}) if bench.results.get("every") == args.every \
        else {}
    work = args.workdir.absolute()
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir(parents=True)
    t0 = time.perf_counter()
    prep = prepare(work)
    names = prep["names"]
    ops = {"remove": Operation("remove", (names[0],)),
           "ingest": Operation("ingest", (str(prep["more"]),)),
           "replace": Operation("replace", (str(prep["changed"]), names[1])),
           "build": Operation("build", (prep["build"], True))}
    rows = {}

    def write() -> dict:
        out = {"every": args.every, "double_every": args.double_every,
               "operations": old | rows, "seconds": round(time.perf_counter() - t0, 1)}
        bench.save(out)
        return out

    for name in args.ops.split(","):
        t = time.perf_counter()
        rep = sweep(ops[name], prep["base"], work / f"sweep-{name}", every=args.every,
                    double_every=args.double_every,
                    progress=lambda s: print("  " + s, flush=True))
        rows[name] = {"commit": bench.provenance()["commit"],
                      "date": time.strftime("%Y-%m-%d %H:%M:%S"),
                      "writer_steps": rep.writer_steps, "single_crash_points": rep.single,
                      "distinct_crash_states": rep.states, "double_crash_points": rep.double,
                      "failures": rep.failures, "seconds": round(time.perf_counter() - t, 1)}
        print(f"{name:8s} writer steps {rep.writer_steps:4d}  single {rep.single:4d}  "
              f"states {rep.states:4d}  double {rep.double:5d}  failures "
              f"{len(rep.failures)}  ({rows[name]['seconds']} s)", flush=True)
        for f in rep.failures[:10]:
            print("    FAIL " + f)
        write()
    out = write()
    print(f"wrote {bench.out}")
    return out


if __name__ == "__main__":
    main()
