"""``vss import-meshes`` benchmark (issue 25): a ~5,000-vertex textured mesh sequence.

The rig's face is exported at 60 fps (:mod:`vss_core.rig.meshes`, depth grid ``--grid``
pixels, 512x512 texture images) two ways -- per-frame OBJ scans (+MTL+PNG) and a template
OBJ + ``(T, V, 3)`` vertex array + per-frame PNG textures -- at two sequence lengths,
then imported into 200x200 / 512x512 capture sessions at 25 fps, each as a whole fresh
process (imports, GL context, reading, rendering, EXR writing, the final session check).
Beside it the rig's direct render of the same number of 25 fps frames into a capture
session (``write_capture_set``'s render and EXR writes, same threads).  Peak RSS at both
lengths shows whether memory stays flat.  Scans are imported as by default (the source
frames that 25 fps skips read and checked too) and with ``--used-only``.

    python bench/bench_import.py                     # figures, bench/results/import.json
    python bench/bench_import.py --frames 120,480,1200 --grid 96 --workers 2
    python bench/bench_import.py --baseline ../old   # + the CLI of another checkout beside

With ``--baseline CHECKOUT``, whole ``vss import-meshes`` processes of this code and of
the other checkout's alternate (3 each, median) on the middle length's registered array
and scans (``--used-only``).

Generated data lives under ``--workdir`` (default /tmp/vss-bench-import), never in git.
"""

from __future__ import annotations

import os
import shutil
import sys
import time
from pathlib import Path

BENCH = Path(__file__).resolve().parent
ROOT = BENCH.parent
sys.path.insert(0, str(BENCH))
sys.path.insert(0, str(ROOT))

from common import Bench, baseline_info, print_table, run_vss, timed_child  # noqa: E402

RIG_SEED, SESSION_SEED = 0, 1


def _rig(grid: int, fps: float = 60.0):
    from vss_core.rig.face import FaceModel
    from vss_core.rig.params import RigParams
    from vss_core.rig.session import make_session

    params = RigParams(depth_shape=(grid, grid), texture_shape=(512, 512), fps=fps)
    return FaceModel(params, RIG_SEED), make_session(params, SESSION_SEED, 12)


def prepare(work: Path, grid: int, lengths: list[int]) -> dict:
    """Exports of the longest length, and shorter ones made of its first frames."""
    import numpy as np

    from vss_core.rig.meshes import (
        _session_files,
        grid_mesh,
        write_mesh_registered,
        write_mesh_scans,
    )

    model, script = _rig(grid)
    n = max(lengths)
    if n > script.n_frames:
        raise SystemExit(f"--frames {n}: the rig session has {script.n_frames} frames")
    srcs = {}
    for route, write in (("scans", write_mesh_scans), ("registered", write_mesh_registered)):
        full = work / f"{route}-{n}"
        if not (full / "session.json").is_file():
            shutil.rmtree(full, ignore_errors=True)
            t0 = time.perf_counter()
            write(full, script, model, n_frames=n)
            print(f"exported {n} {route} frames in {time.perf_counter() - t0:.0f} s", flush=True)
        srcs[(route, n)] = full
        for m in lengths:
            if m == n:
                continue
            part = work / f"{route}-{m}"
            shutil.rmtree(part, ignore_errors=True)
            part.mkdir()
            if route == "scans":
                for k in range(m):
                    for ext in ("obj", "mtl", "png"):
                        os.symlink(full / f"frame_{k:05d}.{ext}", part / f"frame_{k:05d}.{ext}")
            else:
                os.symlink(full / "template.obj", part / "template.obj")
                os.symlink(full / "template.mtl", part / "template.mtl")
                os.symlink(full / "template.png", part / "template.png")
                np.save(part / "vertices.npy", np.load(full / "vertices.npy", mmap_mode="r")[:m])
                (part / "texture").mkdir()
                for k in range(m):
                    os.symlink(full / "texture" / f"{k:05d}.png", part / "texture" / f"{k:05d}.png")
            _session_files(part, script, m, 60.0, {})
            srcs[(route, m)] = part
    d, _ = next(script.frames(0, 1, model))
    return {"srcs": srcs, "vertices": int(len(grid_mesh(d)[0]))}


def child_import(src: str, out: str, workers: str, check_unused: str = "1") -> dict:
    """In a fresh process: ``import_meshes`` as ``vss import-meshes`` runs it (with
    ``check_unused="0"``, as ``--used-only`` does)."""
    from vss_core.capture.meshimport import import_meshes

    rep = import_meshes(src, out, num_workers=int(workers), check_unused=check_unused == "1")
    return {"n_frames": rep.n_frames, "n_source": rep.n_source, "seconds_in": rep.seconds,
            "n_unused": rep.n_unused, "unused_checked": rep.unused_checked}


def child_rig(n_frames: str, workers: str, out: str) -> dict:
    """In a fresh process: the rig's own render of ``n_frames`` 25 fps frames (200x200
    depth, 512x512 texture) into EXR files, as ``write_capture_set`` does it."""
    from vss_core.compute import run_tasks
    from vss_core.rig.capture import _BLOCK, _render_exr_block
    from vss_core.rig.face import FaceModel
    from vss_core.rig.params import RigParams
    from vss_core.rig.session import make_session

    n = int(n_frames)
    params = RigParams()
    model, script = FaceModel(params, RIG_SEED), make_session(params, SESSION_SEED, 12)
    folder = Path(out)
    (folder / "depth").mkdir(parents=True)
    (folder / "texture").mkdir()
    t0 = time.perf_counter()
    blocks = [(lo, min(lo + _BLOCK, n)) for lo in range(0, n, _BLOCK)]
    run_tasks(_render_exr_block, [(script, model, folder, lo, hi, False) for lo, hi in blocks],
              [hi - lo for lo, hi in blocks], stage="rig", num_workers=int(workers))
    return {"n_frames": n, "seconds_in": time.perf_counter() - t0}


def _beside(srcs: dict, m: int, work: Path, workers: int, baseline: Path,
            repeat: int = 3) -> list[dict]:
    """Median wall of whole ``vss import-meshes`` processes, this code and ``baseline``
    alternating, on the registered array and the scans (``--used-only``) of length m."""
    import statistics

    runs = []
    for route, extra in (("registered", []), ("scans", ["--used-only"])):
        times = {"ours": [], "baseline": []}
        for k in range(repeat + 1):  # the first of each untimed (compiled-kernel caches)
            for who, checkout in (("ours", None), ("baseline", baseline)):
                out = work / f"beside-{route}-{who}"
                shutil.rmtree(out, ignore_errors=True)
                t = run_vss(["import-meshes", str(srcs[(route, m)]), str(out),
                             "--workers", str(workers), *extra], checkout)
                if k:
                    times[who].append(t)
                shutil.rmtree(out, ignore_errors=True)
        runs.append({"what": f"{route}, {m} source frames" + (" --used-only" if extra else ""),
                     "ours_s": statistics.median(times["ours"]),
                     "baseline_s": statistics.median(times["baseline"]), "times": times})
        print(f"  beside {runs[-1]['what']}: ours {runs[-1]['ours_s']:.2f} s, baseline "
              f"{runs[-1]['baseline_s']:.2f} s", flush=True)
    return runs


def _timed(target: str, *args) -> dict:
    """Wall seconds and CPU seconds of a whole fresh process running ``target``."""
    res, wall, cpu = timed_child(target, *args, env={"PYTHONPATH": str(ROOT)})
    return res | {"seconds": wall, "cpu_seconds": cpu}


def main(argv=None) -> dict:
    bench = Bench(__doc__, "import.json", workdir="/tmp/vss-bench-import", keep=False,
                  quick={"frames": "10,20", "grid": 24},
                  baseline="Another vss checkout: its `vss import-meshes` alternates with "
                           "this code's.")
    bench.add("--frames", default="120,480", help="Source frame counts at 60 fps.")
    bench.add("--grid", type=int, default=96, help="Depth grid of the exported face "
              "(96: ~5,000 vertices).")
    bench.add("--workers", type=int, default=2)
    a = bench.parse(argv)
    lengths = sorted(int(x) for x in a.frames.split(","))
    prep = prepare(a.workdir, a.grid, lengths)
    rows = []
    for route, check in (("scans", "1"), ("scans", "0"), ("registered", "1")):
        for m in lengths:
            out = a.workdir / f"out-{route}-{m}"
            shutil.rmtree(out, ignore_errors=True)
            r = _timed("bench_import:child_import", prep["srcs"][(route, m)], out, a.workers,
                       check)
            what = f"import-meshes {route}" + (" --used-only" if check == "0" else "")
            rows.append({"what": what, "source_frames": m} | r
                        | {"frames_per_s": r["n_frames"] / r["seconds"]})
            shutil.rmtree(out, ignore_errors=True)
    for m in lengths:
        n = next(r["n_frames"] for r in rows if r["source_frames"] == m)
        out = a.workdir / f"rig-{m}"
        shutil.rmtree(out, ignore_errors=True)
        r = _timed("bench_import:child_rig", n, a.workers, out)
        rows.append({"what": "rig direct render", "source_frames": m} | r
                    | {"frames_per_s": r["n_frames"] / r["seconds"]})
        shutil.rmtree(out, ignore_errors=True)
    res = {"vertices": prep["vertices"], "texture_image": [512, 512], "session": [200, 512],
           "workers": a.workers, "cpus": os.cpu_count(), "load_average": os.getloadavg(),
           "rows": rows}
    if a.baseline is not None:
        res["baseline"] = baseline_info(a.baseline) | {
            "runs": _beside(prep["srcs"], lengths[len(lengths) // 2], a.workdir, a.workers,
                            a.baseline)}
    print(f"{prep['vertices']} vertices per frame, 512x512 texture images, 60 -> 25 fps, "
          f"{a.workers} workers, load average {res['load_average'][0]:.1f} on "
          f"{os.cpu_count()} CPUs")
    for r in rows:
        r["cpu_ms_per_frame"] = 1000 * r["cpu_seconds"] / r["n_frames"]
        # what 2 idle cores would give if the work spread over both (an upper bound)
        r["frames_per_s_2_idle_cores"] = 2 * r["n_frames"] / r["cpu_seconds"]
    print_table(["what", "source", "frames", "wall s", "frames/s", "in-call/s",
                 "CPU ms/frame", "2 idle cores/s", "peak RSS MiB"],
                [[r["what"], r["source_frames"], r["n_frames"], r["seconds"],
                  r["frames_per_s"], r["n_frames"] / r["seconds_in"], r["cpu_ms_per_frame"],
                  r["frames_per_s_2_idle_cores"], r["peak_rss_mib"]] for r in rows])
    res["note"] = ("frames/s: whole processes (wall clock) on this machine as loaded at the "
                   "time (load_average); '2 idle cores': 2 x frames per CPU-second of the "
                   "whole process, the rate if both cores were free and busy")
    bench.save(res)
    return res


if __name__ == "__main__":
    main()
