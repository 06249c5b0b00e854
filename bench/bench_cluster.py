"""The build of a direct-mode corpus on a real dask.distributed cluster, at two sizes.

A cluster is started the way a user starts one -- ``dask scheduler --port 0
--scheduler-file F`` and two ``dask worker --scheduler-file F --nworkers 1 --nthreads 1
--memory-limit ...`` processes, each from this environment's ``bin/`` with its working
directory a fresh temporary folder of its own (not the repository, not the corpus's
folder) -- a fresh cluster for every build, so that each process's peak RSS is that
build's.  The build then runs as a whole process, ``vss build --corpus CORPUS --force
--scheduler ADDR`` (the corpus path absolute), timed from outside; and, at the smallest
size, through the Prefect ``build-corpus`` flow with its ``scheduler`` parameter (the
flow function run in a child process of its own, with an ephemeral Prefect server and
``PREFECT_HOME`` in a temporary folder).

Measured per build: the wall time of each stage (the ``build_seconds`` the version
records), the whole process's wall time, the peak RSS (``VmHWM``) of the scheduler, of
each worker's processes (the nanny and the worker it runs) and of the client (its
``ru_maxrss`` from ``wait4``, and the tree below it polled), and the bytes on disk of
each stage of the version.  From the two sizes: each figure's ratio and the implied
exponent ``log(x2 / x1) / log(n2 / n1)``, and, clearly labelled *extrapolated, not
measured*, the costs at 180,000 frames (which today's dense (F, F) transition matrix
and dense (U, U) unit graph cannot be built in on this machine's disk: float32 F² is
130 GB at 180k) and those of a full-resolution corpus (from the 18,000-frame
full-resolution stage times of ``bench/results/build.json``).

The corpora are rendered at a reduced resolution (40x40 depth, 64x64 texture, as the tests) by
``vss_core.rig.capture.write_direct_corpus(path, n, seed=0)``; writing them is timed on
its own and is not part of any build figure.  Corpora go under ``--workdir`` (default
/tmp/vss-cluster), never in git; ``--keep`` keeps them afterwards.  Figures are printed
and written to ``bench/results/cluster.json``::

    python bench/bench_cluster.py                 # 18,000 and 60,000 frames
    python bench/bench_cluster.py --quick         # 2,000 and 6,000, to check the script
    python bench/bench_cluster.py --parts extrapolate   # again from the builds kept

Parts (``--parts``, default both): ``builds`` (the measurements), ``extrapolate`` (growth
and extrapolations from the smallest and largest builds in the results file).
"""

from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from common import RESULTS_DIR, Bench, print_table

DEPTH_SHAPE, TEXTURE_SHAPE = (40, 40), (64, 64)  # 64: the 6 Haar levels
STAGES = ("pose", "similarity", "transitions", "graph", "selection", "pictures", "total")
BIN = Path(sys.executable).parent
EXTRAPOLATE_TO = 180000


# -- processes and their peak RSS -------------------------------------------------------

def _status_kib(pid: int, key: str) -> int | None:
    """``key`` (``VmHWM``, ``VmRSS``) of ``/proc/<pid>/status`` in KiB; None once gone."""
    try:
        with open(f"/proc/{pid}/status") as fh:
            for line in fh:
                if line.startswith(key + ":"):
                    return int(line.split()[1])
    except (OSError, ValueError):
        return None
    return None


class PeakWatch:
    """Polls the peak RSS (``VmHWM``) of some processes and of every process below them.

    Parameters
    ----------
    interval : float
        Seconds between polls; a process's ``VmHWM`` only grows, so the last poll before
        it ends gives its peak, short of growth in its last ``interval``.
    """

    def __init__(self, interval: float = 0.25):
        import psutil

        self.psutil, self.interval = psutil, interval
        self.roots: dict[str, int] = {}
        self.peak: dict[int, int] = {}
        self.cmd: dict[int, str] = {}
        self.parent: dict[int, int] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, daemon=True)

    def watch(self, name: str, pid: int) -> None:
        """Watch ``pid`` (and the processes it starts) under ``name``."""
        self.roots[name] = pid
        self.poll()

    def poll(self) -> None:
        """Read every watched process's ``VmHWM`` once."""
        for root in list(self.roots.values()):
            try:
                proc = self.psutil.Process(root)
                procs = [proc, *proc.children(recursive=True)]
            except self.psutil.Error:
                continue
            for p in procs:
                hwm = _status_kib(p.pid, "VmHWM")
                if hwm is None:
                    continue
                self.peak[p.pid] = max(self.peak.get(p.pid, 0), hwm)
                if p.pid not in self.cmd:
                    try:
                        self.cmd[p.pid] = " ".join(p.cmdline())[:160]
                        self.parent[p.pid] = p.ppid()
                    except self.psutil.Error:
                        self.cmd[p.pid] = "?"

    def _loop(self):
        while not self._stop.wait(self.interval):
            self.poll()

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join()
        return False

    def tree(self, name: str) -> list[dict]:
        """``[{"pid", "cmd", "peak_rss_mib"}]`` of ``name``'s process and those below it
        (the root first)."""
        root = self.roots[name]
        below, frontier = [root], [root]
        while frontier:
            frontier = [p for p, pp in self.parent.items() if pp in frontier and p not in below]
            below += frontier
        return [{"pid": p, "cmd": self.cmd.get(p, "?"),
                 "peak_rss_mib": round(self.peak.get(p, 0) / 1024, 1)} for p in below
                if p in self.peak]


class Cluster:
    """A ``dask scheduler`` and ``n`` ``dask worker`` processes on loopback, started from
    the command line as a user starts them, each in a fresh temporary working directory.

    Parameters
    ----------
    n_workers : int
    memory_limit : str
        Each worker's ``--memory-limit``.
    watch : PeakWatch
        Gets the scheduler (``scheduler``) and each worker (``worker-<i>``).
    """

    def __init__(self, n_workers: int, memory_limit: str, watch: PeakWatch):
        self.n, self.memory_limit, self.watch = n_workers, memory_limit, watch
        self.procs: list[subprocess.Popen] = []
        self.dirs: list[str] = []
        self.address = None
        self.logs: list[Path] = []

    def _start(self, name: str, args: list[str]) -> subprocess.Popen:
        cwd = tempfile.mkdtemp(prefix=f"vss-{name}-")
        self.dirs.append(cwd)
        log = Path(cwd) / f"{name}.log"
        self.logs.append(log)
        with open(log, "w") as fh:
            proc = subprocess.Popen([str(BIN / "dask"), *args], cwd=cwd, stdout=fh,
                                    stderr=subprocess.STDOUT, start_new_session=True)
        self.procs.append(proc)
        self.watch.watch(name, proc.pid)
        return proc

    def __enter__(self):
        self.scheduler_file = Path(tempfile.mkdtemp(prefix="vss-scheduler-file-")) / "s.json"
        self.dirs.append(str(self.scheduler_file.parent))
        self._start("scheduler", ["scheduler", "--host", "127.0.0.1", "--port", "0",
                                  "--no-dashboard", "--scheduler-file", str(self.scheduler_file)])
        t0 = time.monotonic()
        while not self.scheduler_file.exists():
            if time.monotonic() - t0 > 60 or self.procs[0].poll() is not None:
                self.__exit__()
                raise RuntimeError(f"no scheduler file after 60 s: {self.logs[0].read_text()[-2000:]}")
            time.sleep(0.1)
        time.sleep(0.2)  # the file is written whole, but be sure
        self.address = json.loads(self.scheduler_file.read_text())["address"]
        for i in range(self.n):
            self._start(f"worker-{i}", ["worker", "--scheduler-file", str(self.scheduler_file),
                                        "--nworkers", "1", "--nthreads", "1", "--memory-limit",
                                        self.memory_limit, "--host", "127.0.0.1",
                                        "--no-dashboard"])
        from distributed import Client

        with Client(self.address, timeout=60) as client:
            client.wait_for_workers(self.n, timeout=120)
        return self

    def __exit__(self, *exc):
        self.watch.poll()  # the last reading, while every process is still there
        for p in self.procs[::-1]:
            p.terminate()
        for p in self.procs:
            try:
                p.wait(timeout=30)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        for d in self.dirs:
            shutil.rmtree(d, ignore_errors=True)
        return False

    def peaks(self) -> dict:
        """Peak RSS of the scheduler and of each worker's processes (nanny, worker)."""
        out = {}
        for name in ["scheduler", *(f"worker-{i}" for i in range(self.n))]:
            tree = self.watch.tree(name)
            if name == "scheduler":
                out[name] = {"peak_rss_mib": max(t["peak_rss_mib"] for t in tree),
                             "processes": tree}
            else:  # the nanny started by `dask worker`, and the worker process it runs
                kids = tree[1:]
                out[name] = {"nanny_peak_rss_mib": tree[0]["peak_rss_mib"],
                             "worker_peak_rss_mib": max((t["peak_rss_mib"] for t in kids),
                                                        default=0.0),
                             "processes": tree}
        return out


def run_client(cmd: list[str], watch: PeakWatch, env: dict | None = None,
               log: Path | None = None) -> dict:
    """Run the client process ``cmd`` to its end: wall seconds, its exact peak RSS
    (``ru_maxrss`` from ``wait4``) and that of the processes below it (polled).

    Raises
    ------
    RuntimeError
        It failed (the end of its output is in the message).
    """
    out = tempfile.NamedTemporaryFile("w+", suffix=".log", delete=False)
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, env=env,
                            cwd=tempfile.gettempdir())
    watch.watch("client", proc.pid)
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    proc.returncode = os.waitstatus_to_exitcode(status)
    out.seek(0)
    text = out.read()
    out.close()
    os.unlink(out.name)
    if log is not None:
        log.write_text(text)
    if proc.returncode:
        raise RuntimeError(f"{' '.join(cmd)} failed ({proc.returncode}):\n{text[-4000:]}")
    tree = watch.tree("client")
    said = [ln for ln in text.splitlines() if ln.startswith("RESULT ")]
    return {"wall_s": wall, "peak_rss_mib": round(usage.ru_maxrss / 1024, 1),
            "below": [t for t in tree if t["pid"] != proc.pid],
            "dask_line": next((ln.strip() for ln in text.splitlines() if "dask cluster" in ln
                               or "dask runs on" in ln), ""),
            "result": json.loads(said[-1][len("RESULT "):]) if said else None,
            "output_tail": text[-1500:]}


# -- corpora and what a build leaves -----------------------------------------------------

def corpus_path(workdir: Path, frames: int) -> tuple[Path, float | None]:
    """The reduced-resolution direct-mode corpus of ``frames`` frames (absolute), written
    when missing; and the seconds its writing took (None: it was there)."""
    from vss_core.rig.capture import write_direct_corpus
    from vss_core.rig.params import RigParams

    path = (workdir / f"corpus-cluster-{frames}").resolve()
    if (path / "zarr.json").exists():
        return path, None
    shutil.rmtree(path, ignore_errors=True)
    shutil.rmtree(path.parent / (path.name + ".ground_truth"), ignore_errors=True)
    t0 = time.perf_counter()
    write_direct_corpus(path, frames, seed=0,
                        params=RigParams(depth_shape=DEPTH_SHAPE, texture_shape=TEXTURE_SHAPE))
    dt = time.perf_counter() - t0
    print(f"  wrote the {frames}-frame corpus in {dt:.1f} s ({frames / dt:.0f} frames/s; "
          "not part of the build figures)", flush=True)
    return path, dt


def tree_bytes(path: Path) -> int:
    """Bytes of the files under ``path`` (their sizes; links not followed)."""
    total = 0
    for root, _, files in os.walk(path):
        for f in files:
            p = os.path.join(root, f)
            if not os.path.islink(p):
                total += os.stat(p).st_size
    return total


def version_figures(corpus: Path) -> dict:
    """The current version's stage seconds (``build_seconds``), stage statuses, sizes
    (frames, units) and the bytes on disk of each of its stages."""
    from vss_core.corpus.versions import current_version, version_attrs

    v = current_version(corpus)
    a = version_attrs(corpus, v)
    folder = corpus / "versions" / v
    disk = {p.name: tree_bytes(p) for p in sorted(folder.iterdir()) if p.is_dir()}
    fig = a.get("figures", {})
    return {"version": v, "stages": {k: float(s) for k, s in a["build_seconds"].items()},
            "stage_status": a.get("stages", {}), "n_frames": int(a.get("n_frames", 0)),
            "units": fig.get("graph", {}).get("units"), "disk_bytes": disk, "figures": fig}


# -- the builds ---------------------------------------------------------------------------

def cli_build(corpus: Path, memory_limit: str, workers: int) -> dict:
    """``vss build --corpus CORPUS --force --scheduler ADDR`` on a fresh cluster."""
    with PeakWatch() as watch, Cluster(workers, memory_limit, watch) as cluster:
        cmd = [str(BIN / "vss"), "build", "--corpus", str(corpus), "--force",
               "--scheduler", cluster.address]
        client = run_client(cmd, watch, log=corpus.parent / (corpus.name + ".build.log"))
        procs = cluster.peaks()
    return {"command": " ".join(cmd[1:]).replace(cluster.address, "ADDR"),
            "client": client, "cluster": procs} | version_figures(corpus)


def child_flow(corpus: str, inbox: str, scheduler: str) -> dict:
    """The ``build-corpus`` flow (run by :func:`flow_build` in a process of its own)."""
    from vss_core.flows.build_corpus import build_corpus

    t0 = time.perf_counter()
    res = build_corpus(inbox, corpus, scheduler=scheduler)
    return {"flow_s": time.perf_counter() - t0, "result": res}


def flow_build(copy: Path, memory_limit: str, workers: int, work: Path) -> dict:
    """The Prefect flow on ``copy`` (an unbuilt copy of the corpus), on a fresh cluster.

    The flow ingests the inbox's new sessions before it builds, and returns early when
    the inbox is empty and nothing is built yet; its inbox here holds one empty folder
    named after the corpus's first session, which the ingest task reports as changed
    and leaves alone, so that the build task builds the same frames as ``vss build``.
    """
    from vss_core.corpus.store import read_corpus_attrs
    from vss_core.corpus.versions import current_version

    if current_version(copy) is not None:
        raise RuntimeError(f"{copy}: built already; the flow must build it")
    inbox = Path(tempfile.mkdtemp(prefix="vss-inbox-"))
    (inbox / read_corpus_attrs(copy)["sessions"][0]["name"]).mkdir()
    home = Path(tempfile.mkdtemp(prefix="vss-prefect-home-"))
    env = {k: v for k, v in os.environ.items() if k != "PREFECT_API_URL"}
    # no telemetry row in the ephemeral server's SQLite at start (as deploy/env.sh sets it):
    # under load that insert met "database is locked" and failed the run before it built
    env |= {"PREFECT_HOME": str(home), "PREFECT_SERVER_ALLOW_EPHEMERAL_MODE": "true",
            "PREFECT_SERVER_ANALYTICS_ENABLED": "false",
            # the ephemeral server's 20 s default start-up wait timed out at load 4-6
            "PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS": "120"}
    try:
        with PeakWatch() as watch, Cluster(workers, memory_limit, watch) as cluster:
            cmd = [sys.executable, str(Path(__file__).resolve().parent / "common.py"),
                   "bench_cluster:child_flow", str(copy), str(inbox), cluster.address]
            client = run_client(cmd, watch, env=env, log=work / (copy.name + ".flow.log"))
            procs = cluster.peaks()
        out = {"command": "build_corpus(INBOX, CORPUS, scheduler=ADDR) in a child process, "
                          "ephemeral Prefect server, PREFECT_HOME in a temporary folder",
               "client": client, "cluster": procs} | version_figures(copy)
    finally:
        shutil.rmtree(inbox, ignore_errors=True)
        shutil.rmtree(home, ignore_errors=True)
    return out


# -- growth and extrapolation -------------------------------------------------------------

def _exp(a: float, b: float, n1: int, n2: int) -> float | None:
    if not a or not b or a <= 0 or b <= 0:
        return None
    return math.log(b / a) / math.log(n2 / n1)


def _peaks(row: dict) -> dict:
    c = row["cluster"]
    out = {"scheduler": c["scheduler"]["peak_rss_mib"], "client": row["client"]["peak_rss_mib"]}
    for k, v in c.items():
        if k.startswith("worker-"):
            out[k] = v["worker_peak_rss_mib"]
            out[k + " nanny"] = v["nanny_peak_rss_mib"]
    return out


def growth(small: dict, large: dict) -> dict:
    """Each figure's ratio from the small build to the large one, its exponent, and its
    value at :data:`EXTRAPOLATE_TO` frames by that exponent (extrapolated)."""
    n1, n2 = small["n_frames"], large["n_frames"]
    out = {"from_frames": n1, "to_frames": n2, "stages": {}, "peak_rss_mib": {},
           "disk_bytes": {}}

    def one(a, b):
        e = _exp(a, b, n1, n2)
        r = {"small": a, "large": b, "ratio": None if not a else round(b / a, 3),
             "exponent": None if e is None else round(e, 3)}
        if e is not None:
            r[f"at_{EXTRAPOLATE_TO}_extrapolated"] = b * (EXTRAPOLATE_TO / n2) ** e
        return r

    for s in STAGES:
        if s in small["stages"] and s in large["stages"]:
            out["stages"][s] = one(small["stages"][s], large["stages"][s])
    out["stages"]["wall (whole vss build process)"] = one(small["client"]["wall_s"],
                                                         large["client"]["wall_s"])
    ps, pl = _peaks(small), _peaks(large)
    for k in ps:
        if k in pl:
            out["peak_rss_mib"][k] = one(ps[k], pl[k])
    for k in small["disk_bytes"]:
        if k in large["disk_bytes"]:
            out["disk_bytes"][k] = one(small["disk_bytes"][k], large["disk_bytes"][k])
    return out


def extrapolations(g: dict, build_json: Path) -> dict:
    """The 180k costs from the measured exponents, and full-resolution costs from
    ``build.json``; every figure here is extrapolated, not measured."""
    n = EXTRAPOLATE_TO
    key = f"at_{n}_extrapolated"
    out = {"label": "extrapolated, not measured",
           "frames": n,
           "how": f"x({n}) = x({g['to_frames']}) * ({n} / {g['to_frames']}) ** e, e the exponent "
                  f"measured between {g['from_frames']} and {g['to_frames']} frames",
           "stage_seconds": {s: r.get(key) for s, r in g["stages"].items()},
           "disk_bytes": {s: r.get(key) for s, r in g["disk_bytes"].items()},
           "peak_rss_mib": {s: r.get(key) for s, r in g["peak_rss_mib"].items()},
           "dense_P_float32_bytes": 4 * n * n,
           "note": "not built: the dense (F, F) float32 transition matrix alone is "
                   f"{4 * n * n / 1e9:.0f} GB at {n:,} frames, more than this machine's free "
                   "disk, and the unit graph is a dense (U, U) matrix"}
    parts = [s for s in STAGES[:5] if out["stage_seconds"].get(s) is not None]
    if "total" in g["stages"]:  # the sum of the stages, each by its own exponent
        rest = g["stages"]["total"]["large"] - sum(g["stages"][s]["large"] for s in parts)
        out["stage_seconds"]["total"] = sum(out["stage_seconds"][s] for s in parts) + rest
        out["total_how"] = ("total: the sum of the stages' extrapolations, plus the measured "
                            f"rest at {g['to_frames']} (unscaled); the total's own exponent "
                            f"would give {g['stages']['total'][key]:.0f} s")
    if build_json.exists():
        scale = json.loads(build_json.read_text()).get("scale", {})
        if "18000" in scale:
            full = scale["18000"]["build"]["stages"]
            small = scale.get("2000", {}).get("build", {}).get("stages", {})
            rows = {}
            for s, t18 in full.items():
                e = g["stages"].get(s, {}).get("exponent")
                e_local = _exp(small.get(s), t18, 2000, 18000) if small else None
                r = {"full_res_18000_measured_s": t18, "per_frame_s_at_18000": t18 / 18000,
                     "full_res_2000_to_18000_exponent_local":
                         None if e_local is None else round(e_local, 3),
                     "cluster_exponent_used": e}
                if e is None:
                    continue  # not a stage the version records (pictures)
                for m in (60000, n):
                    r[f"full_res_{m}_extrapolated_s"] = t18 * (m / 18000) ** e
                    r[f"full_res_{m}_linear_s"] = t18 * m / 18000
                rows[s] = r
            if "total" in rows:  # the sum of the stages, each by its own exponent
                parts = [s for s in STAGES[:5] if s in rows]
                rest = full["total"] - sum(full[s] for s in parts)
                for m in (60000, n):
                    rows["total"][f"full_res_{m}_extrapolated_s"] = rest + sum(
                        rows[s][f"full_res_{m}_extrapolated_s"] for s in parts)
                rows["total"]["cluster_exponent_used"] = "sum of the stages"
            out["full_resolution"] = {
                "label": "extrapolated, not measured",
                "how": "bench/results/build.json's full-resolution 18,000-frame stage time "
                       "(a local build, 2 threads, no cluster) times (n / 18000) ** e, e this "
                       "stage's exponent measured here on the cluster at reduced resolution "
                       "(_extrapolated_s), and times n / 18000 (_linear_s: its per-frame "
                       "figure); the local full-resolution 2,000 -> 18,000 exponent beside it",
                "stages": rows}
    return out


def print_growth(g: dict, ex: dict) -> None:
    key = f"at_{EXTRAPOLATE_TO}_extrapolated"
    n1, n2 = g["from_frames"], g["to_frames"]
    for title, part, unit in (("stage seconds", "stages", "s"), ("peak RSS", "peak_rss_mib", "MiB"),
                              ("disk bytes", "disk_bytes", "B")):
        rows = [[k, float(r["small"]), float(r["large"]), r["ratio"] or 0.0,
                 r["exponent"] if r["exponent"] is not None else float("nan"),
                 float(r.get(key) or float("nan"))] for k, r in g[part].items()]
        print(f"  {title} ({unit}); the last column is extrapolated, not measured")
        print_table([title, f"{n1}", f"{n2}", "ratio", "exponent",
                     f"{EXTRAPOLATE_TO} (extrap.)"], rows)
    print(f"  dense float32 P at {EXTRAPOLATE_TO}: {ex['dense_P_float32_bytes'] / 1e9:.0f} GB "
          "(extrapolated, not measured)")
    for s, r in ex.get("full_resolution", {}).get("stages", {}).items():
        print(f"  full resolution {s}: 18k measured {r['full_res_18000_measured_s']:.1f} s; "
              f"by the cluster exponent 60k {r['full_res_60000_extrapolated_s']:.0f} s, "
              f"180k {r[f'full_res_{EXTRAPOLATE_TO}_extrapolated_s']:.0f} s; per frame "
              f"60k {r['full_res_60000_linear_s']:.0f} s, 180k "
              f"{r[f'full_res_{EXTRAPOLATE_TO}_linear_s']:.0f} s (extrapolated, not measured)")


def print_build(name: str, r: dict) -> None:
    p = _peaks(r)
    st = "  ".join(f"{k} {v:.1f}" for k, v in r["stages"].items())
    print(f"  {name}: wall {r['client']['wall_s']:.1f} s; stages (s) {st}", flush=True)
    print("    peak RSS MiB: " + ", ".join(f"{k} {v:.0f}" for k, v in p.items()), flush=True)
    print("    disk bytes: " + ", ".join(f"{k} {v:,}" for k, v in r["disk_bytes"].items()),
          flush=True)


def part_builds(args, res: dict, save) -> None:
    sizes = [int(s) for s in args.sizes.split(",")]
    out = res.setdefault("builds", {})
    res["resolution"] = {"depth_shape": list(DEPTH_SHAPE), "texture_shape": list(TEXTURE_SHAPE)}
    res["cluster_setup"] = {"workers": args.workers, "threads_per_worker": 1,
                            "memory_limit": args.memory_limit,
                            "scheduler": "dask scheduler --host 127.0.0.1 --port 0 "
                                         "--no-dashboard --scheduler-file F",
                            "worker": "dask worker --scheduler-file F --nworkers 1 --nthreads 1 "
                                      f"--memory-limit {args.memory_limit} --host 127.0.0.1 "
                                      "--no-dashboard",
                            "cwd": "each process a fresh temporary folder"}
    res["load_average_at_start"] = [round(x, 2) for x in os.getloadavg()]
    res["note"] = ("the load averages (1, 5, 15 min) before and after each build are "
                   "recorded; the build's own processes (client, scheduler, 2 workers) load "
                   "the 2 cores too")
    for i, n in enumerate(sizes):
        corpus, write_s = corpus_path(args.workdir, n)
        row = {"frames": n, "load_average_before": [round(x, 2) for x in os.getloadavg()]}
        if write_s is not None:
            row["corpus_write_s"] = write_s
        row["corpus_bytes"] = tree_bytes(corpus) - (tree_bytes(corpus / "versions")
                                                    if (corpus / "versions").exists() else 0)
        flow_copy = None
        if i == 0 and not args.no_flow:  # an unbuilt copy, for the flow to build
            flow_copy = corpus.parent / (corpus.name + "-flow")
            shutil.rmtree(flow_copy, ignore_errors=True)
            shutil.copytree(corpus, flow_copy, ignore=shutil.ignore_patterns("versions"))
            if (corpus / "versions").exists():
                raise SystemExit(f"{corpus}: built already; remove it (the flow needs an "
                                 "unbuilt copy)")
        print(f"-- {n} frames: vss build --scheduler", flush=True)
        row["vss_build"] = cli_build(corpus, args.memory_limit, args.workers)
        row["load_average_after"] = [round(x, 2) for x in os.getloadavg()]
        print_build("vss build", row["vss_build"])
        out[str(n)] = row
        save()
        if flow_copy is not None:
            print(f"-- {n} frames: the build-corpus flow, scheduler=ADDR", flush=True)
            try:
                row["flow"] = flow_build(flow_copy, args.memory_limit, args.workers,
                                         args.workdir)
            finally:
                for p in (flow_copy, *(flow_copy.parent.glob(flow_copy.name + ".*"))):
                    if p.is_dir():
                        shutil.rmtree(p, ignore_errors=True)
            row["load_average_after_flow"] = [round(x, 2) for x in os.getloadavg()]
            print_build("flow", row["flow"])
            save()
        if not args.keep:
            shutil.rmtree(corpus, ignore_errors=True)
            shutil.rmtree(corpus.parent / (corpus.name + ".ground_truth"), ignore_errors=True)
            shutil.rmtree(corpus.parent / (corpus.name + ".report"), ignore_errors=True)


def part_extrapolate(res: dict) -> None:
    """Growth from the smallest to the largest build in the results, and the
    extrapolations (``--parts extrapolate`` re-derives them from the builds kept)."""
    builds = res.get("builds", {})
    done = [builds[n]["vss_build"] for n in sorted(builds, key=int)
            if "vss_build" in builds[n]]
    if len(done) < 2:
        print("  fewer than two builds: nothing to extrapolate from")
        return
    g = res["growth"] = growth(done[0], done[-1])
    ex = res["extrapolated"] = extrapolations(g, RESULTS_DIR / "build.json")
    key = f"at_{EXTRAPOLATE_TO}_extrapolated"
    if "total" in g["stages"]:  # the total and the wall as the sum of the stages
        tot, wall = g["stages"]["total"], g["stages"]["wall (whole vss build process)"]
        for r in (tot, wall):
            r["by_own_exponent"] = r[key]
        tot[key] = ex["stage_seconds"]["total"]
        wall[key] = tot[key] + wall["large"] - tot["large"]
        ex["stage_seconds"]["wall (whole vss build process)"] = wall[key]
        tot["how"] = wall["how"] = ex["total_how"]
    print_growth(res["growth"], res["extrapolated"])


def main(argv=None):
    bench = Bench(__doc__, "cluster.json", parts="builds,extrapolate", workdir="/tmp/vss-cluster",
                  quick={"sizes": "2000,6000"})
    bench.add("--sizes", default="18000,60000", help="corpus sizes, smallest first "
              "(the flow runs at the first)")
    bench.add("--workers", type=int, default=2)
    bench.add("--memory-limit", default="8GiB", help="each worker's --memory-limit")
    bench.add("--no-flow", action="store_true", help="skip the Prefect flow build")
    bench.add("--keep", action="store_true", help="keep the corpora afterwards")
    args = bench.parse(argv)
    bench.run_parts({"builds": lambda: part_builds(args, bench.results, bench.save),
                     "extrapolate": lambda: part_extrapolate(bench.results)})


if __name__ == "__main__":
    main()
