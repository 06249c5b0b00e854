"""Where an ``import-meshes`` frame's CPU goes (issue 25): CPU time of every call of
each step, measured in the thread that makes it (``time.thread_time``), during one
in-process import of a mesh sequence ``bench_import.py`` exported.

    python bench/import_profile.py                 # registered-480; figures, import_profile.json
    python bench/import_profile.py --src /tmp/vss-bench-import/scans-480
"""

from __future__ import annotations

import shutil
import sys
import threading
import time
from collections import defaultdict
from pathlib import Path

BENCH = Path(__file__).resolve().parent
sys.path.insert(0, str(BENCH))
sys.path.insert(0, str(BENCH.parent))

from common import Bench, print_table  # noqa: E402


def main(argv=None) -> dict:
    bench = Bench(__doc__, "import_profile.json")
    bench.add("--src", type=Path, default=Path("/tmp/vss-bench-import/registered-480"),
              help="A sequence bench_import.py exported (run it first).")
    bench.add("--workers", type=int, default=2)
    a = bench.parse(argv)
    if not a.src.is_dir():
        raise SystemExit(f"{a.src}: not there; run bench/bench_import.py first")
    from vss_core.capture import exr, meshimport
    from vss_core.render import meshcam

    cpu, calls, lock = defaultdict(float), defaultdict(int), threading.Lock()

    def timed(owner, name: str, label: str) -> None:
        real = getattr(owner, name)

        def wrapper(*args, **kw):
            t = time.thread_time()
            try:
                return real(*args, **kw)
            finally:
                with lock:
                    cpu[label] += time.thread_time() - t
                    calls[label] += 1
        setattr(owner, name, wrapper)

    for owner, name, label in ((exr, "write_texture", "texture EXR write"),
                               (exr, "write_depth", "depth EXR write"),
                               (meshcam.MeshCamera, "render", "render depth and texture"),
                               (meshimport, "read_image", "decode a texture shown"),
                               (meshimport, "check_image", "check a texture not shown"),
                               (meshimport, "open_mesh_sequence", "open the sequence")):
        timed(owner, name, label)
    out = a.src.parent / f"profile-out-{a.src.name}"
    shutil.rmtree(out, ignore_errors=True)
    c0, w0 = time.process_time(), time.perf_counter()
    rep = meshimport.import_meshes(a.src, out, num_workers=a.workers)
    total_cpu, wall = time.process_time() - c0, time.perf_counter() - w0
    shutil.rmtree(out, ignore_errors=True)
    n = rep.n_frames
    steps = {k: {"cpu_s": cpu[k], "calls": calls[k], "ms_per_call": 1e3 * cpu[k] / calls[k],
                 "ms_per_session_frame": 1e3 * cpu[k] / n} for k in cpu}
    res = {"src": str(a.src), "session_frames": n, "source_frames": rep.n_source,
           "workers": a.workers, "in_call_wall_s": wall, "in_call_cpu_s": total_cpu,
           "cores_busy": total_cpu / wall, "steps": steps}
    print_table(["step", "calls", "CPU ms a call", "CPU ms a session frame"],
                [[k, v["calls"], v["ms_per_call"], v["ms_per_session_frame"]]
                 for k, v in sorted(steps.items(), key=lambda kv: -kv[1]["cpu_s"])])
    print(f"{n} session frames: {wall:.2f} s wall, {total_cpu:.2f} s CPU "
          f"({total_cpu / wall:.2f} cores busy), in-process")
    bench.results = res
    bench.save()
    return res


if __name__ == "__main__":
    main()
