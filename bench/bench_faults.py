"""The store's fault experiments, re-run as a user would meet the faults: whole ``vss``
processes killed with SIGKILL, run side by side, and read while they write.

On small rig captures (3 sessions, 40x40 depth, 64x64 texture), from a corpus built once
(the reference version ``v0001``):

* ``build``      ``vss build --force`` killed -9 at ``--build-points`` moments spread over
                 a clean rebuild's duration; after each kill: ``vss info`` exits 0
                 without a traceback, ``v0001`` is byte for byte as it was and still
                 serves (``vss synthesize`` from it, every fourth point), and the next
                 ``vss build --force`` ends with a version whose arrays equal ``v0001``'s
                 (same inputs, same parameters: the same metric and graph);
* ``ingest``     ``vss ingest`` of a third session killed -9 at ``--ingest-points``
                 moments; after each: ``vss info`` exits 0, a reader (the committed
                 metadata, as ``xarray.open_zarr`` reads it) sees exactly the sessions
                 committed before (arrays equal to the two-session corpus's, or the
                 three-session one's if the commit had happened), and the re-run ends
                 equal to a clean three-session ingest;
* ``concurrent`` two ``vss build --force`` at once; an ingest and a build at once;
                 ``vss synthesize`` three times while a rebuild runs: every process ends
                 with exit 0 or a one-line refusal (no traceback), and ``vss verify``
                 passes afterwards;
* ``loaded``     three forced rebuilds at once beside two CPU-bound processes: each
                 version's arrays equal to ``v0001``'s, bit for bit (load does not change
                 what a build computes).

Prints what each experiment saw and writes ``bench/results/faults.json``.

    python bench/bench_faults.py [--workdir work/bench-faults]
"""

from __future__ import annotations

import hashlib
import os
import shutil
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

from common import Bench

STAGES = ("pose", "similarity", "transitions", "graph")
VSS = str(Path(sys.executable).parent / "vss")


def vss(*args, timeout: float = 600) -> subprocess.CompletedProcess:
    return subprocess.run([VSS, *map(str, args)], capture_output=True, text=True,
                          timeout=timeout)


def clean_exit(res: subprocess.CompletedProcess) -> bool:
    """Exit 0, or a refusal that is not a Python traceback."""
    return "Traceback (most recent call last)" not in res.stdout + res.stderr


def digest(group_path: Path, consolidated: bool = False) -> dict[str, str]:
    """SHA-256 of every array's data under a zarr group (attributes left out: they hold
    timings and paths); ``consolidated``: through the group's consolidated metadata, as
    ``xarray.open_zarr`` reads it."""
    import numpy as np
    import zarr

    out = {}
    with warnings.catch_warnings():  # vss's own files beside the zarr ones
        warnings.simplefilter("ignore")
        g = zarr.open_group(str(group_path), mode="r", use_consolidated=consolidated)
        members = list(g.members(max_depth=None))
    for name, arr in members:
        if isinstance(arr, zarr.Array):
            out[name] = hashlib.sha256(np.ascontiguousarray(arr[...]).tobytes()).hexdigest()
    return out


def frames_digest(corpus: Path) -> dict[str, str]:
    """Digest of the corpus's own arrays (frames, coordinates, labels), no versions, as
    a reader sees them: through the committed (consolidated) root metadata."""
    d = digest(corpus, consolidated=True)
    return {k: v for k, v in d.items() if not k.startswith("versions")}


def tree_bytes(path: Path) -> str:
    """One hash of every file's bytes under ``path`` (names included)."""
    h = hashlib.sha256()
    for p in sorted(path.rglob("*")):
        if p.is_file():
            h.update(str(p.relative_to(path)).encode())
            h.update(p.read_bytes())
    return h.hexdigest()


def setup(work: Path) -> dict:
    from vss_core.rig.capture import write_capture_set
    from vss_core.rig.params import RigParams

    caps = work / "captures"
    if not caps.exists():
        write_capture_set(caps, n_sessions=3, sentences_per_session=2, seed=5,
                          params=RigParams(depth_shape=(40, 40), texture_shape=(64, 64)),
                          num_workers=2)
    two = work / "captures-two"
    if not two.exists():
        two.mkdir()
        for s in sorted(caps.iterdir())[:2]:
            os.symlink(s, two / s.name)
    paths = {"caps": caps, "two": two}
    for name, src in (("corpus-two", two), ("corpus-three", caps)):
        c = work / name
        if not (c / "zarr.json").exists():
            shutil.rmtree(c, ignore_errors=True)
            r = vss("ingest", src, "--corpus", c)
            assert r.returncode == 0, r.stderr
        paths[name] = c
    built = work / "corpus-built"
    if not (built / "versions").exists():
        shutil.rmtree(built, ignore_errors=True)
        shutil.copytree(paths["corpus-three"], built, symlinks=True)
        r = vss("build", "--corpus", built)
        assert r.returncode == 0, r.stderr
    paths["built"] = built
    return paths


def _killed(args, after_s: float) -> tuple[bool, float]:
    """Start ``vss args``; SIGKILL it ``after_s`` seconds in (if still running)."""
    t0 = time.perf_counter()
    proc = subprocess.Popen([VSS, *map(str, args)], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    try:
        proc.wait(timeout=after_s)
        return False, time.perf_counter() - t0
    except subprocess.TimeoutExpired:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
        return True, time.perf_counter() - t0


def part_build(work: Path, paths: dict, points: int) -> dict:
    built = paths["built"]
    ref = digest(built / "versions" / "v0001")
    served_bytes = tree_bytes(built / "versions" / "v0001")
    probe = work / "probe"
    shutil.rmtree(probe, ignore_errors=True)
    shutil.copytree(built, probe, symlinks=True)
    t0 = time.perf_counter()
    r = vss("build", "--corpus", probe, "--force")
    clean_s = time.perf_counter() - t0
    assert r.returncode == 0, r.stderr
    clean_equal = digest(probe / "versions" / "v0002") == ref
    phones = sorted(paths["caps"].iterdir())[0] / "phones.TextGrid"
    rows = []
    for i in range(points):
        at = clean_s * (i + 0.5) / points
        k = work / "kill-build"
        shutil.rmtree(k, ignore_errors=True)
        shutil.copytree(built, k, symlinks=True)
        killed, _ = _killed(["build", "--corpus", k, "--force"], at)
        info = vss("info", "--corpus", k)
        row = {"kill_at_s": round(at, 2), "killed": killed,
               "info_exit": info.returncode, "info_clean": clean_exit(info),
               "served_unchanged": tree_bytes(k / "versions" / "v0001") == served_bytes}
        if info.returncode:
            row["info_error"] = info.stderr.strip()[-400:]
        if i % 4 == 0:
            out = work / "kill-build-synth"
            s = vss("synthesize", "--corpus", k, "--phones", phones, "--out", out,
                    "--overwrite", "--no-preview", "--version", "v0001")
            row["synthesize_exit"] = s.returncode
        staged = sorted(p.name for p in (k / ".vss-build" / "next").iterdir()) \
            if (k / ".vss-build" / "next").is_dir() else []
        again = vss("build", "--corpus", k, "--force")
        newest = sorted(p.name for p in (k / "versions").iterdir()
                        if p.is_dir() and p.name.startswith("v"))[-1]
        got = digest(k / "versions" / newest)
        row.update(rebuild_exit=again.returncode, rebuild_clean=clean_exit(again),
                   resumed_equal=got == ref, staged_after_kill=staged,
                   stages=[ln.split()[:2] for ln in again.stdout.splitlines()
                           if ln.split()[:1] and ln.split()[0] in STAGES])
        if got != ref:  # say which arrays, and keep the corpus to look at
            row["differ"] = sorted(n for n in set(ref) | set(got) if ref.get(n) != got.get(n))
            keep = work / f"failed-build-{i + 1}"
            shutil.rmtree(keep, ignore_errors=True)
            shutil.copytree(k, keep, symlinks=True)
            row["kept"] = str(keep)
        rows.append(row)
        print(f"  build kill {i + 1}/{points} at {at:.1f} s: {row}", flush=True)
    bad = [r for r in rows if not (r["info_exit"] == 0 and r["info_clean"]
                                   and r["served_unchanged"] and r["rebuild_exit"] == 0
                                   and r["resumed_equal"]
                                   and r.get("synthesize_exit", 0) == 0)]
    return {"clean_rebuild_s": clean_s, "clean_rebuild_equal": clean_equal,
            "points": points, "killed": sum(r["killed"] for r in rows),
            "failed": len(bad), "rows": rows}


def part_ingest(work: Path, paths: dict, points: int) -> dict:
    two, three = frames_digest(paths["corpus-two"]), frames_digest(paths["corpus-three"])
    probe = work / "probe-ingest"
    shutil.rmtree(probe, ignore_errors=True)
    shutil.copytree(paths["corpus-two"], probe, symlinks=True)
    t0 = time.perf_counter()
    r = vss("ingest", paths["caps"], "--corpus", probe)
    clean_s = time.perf_counter() - t0
    assert r.returncode == 0, r.stderr
    rows = []
    for i in range(points):
        at = clean_s * (i + 0.5) / points
        k = work / "kill-ingest"
        shutil.rmtree(k, ignore_errors=True)
        shutil.copytree(paths["corpus-two"], k, symlinks=True)
        killed, _ = _killed(["ingest", paths["caps"], "--corpus", k], at)
        info = vss("info", "--corpus", k)
        seen = frames_digest(k)
        again = vss("ingest", paths["caps"], "--corpus", k)
        row = {"kill_at_s": round(at, 2), "killed": killed, "info_exit": info.returncode,
               "info_clean": clean_exit(info),
               "after_kill": "two" if seen == two else "three" if seen == three else "other",
               "rerun_exit": again.returncode, "rerun_equal": frames_digest(k) == three}
        if info.returncode:
            row["info_error"] = info.stderr.strip()[-400:]
        rows.append(row)
        print(f"  ingest kill {i + 1}/{points} at {at:.2f} s: {row}", flush=True)
    bad = [r for r in rows if not (r["info_exit"] == 0 and r["info_clean"]
                                   and r["after_kill"] != "other" and r["rerun_exit"] == 0
                                   and r["rerun_equal"])]
    return {"clean_ingest_s": clean_s, "points": points,
            "killed": sum(r["killed"] for r in rows), "failed": len(bad), "rows": rows}


def _together(*commands) -> list[subprocess.CompletedProcess]:
    procs = [subprocess.Popen([VSS, *map(str, c)], stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for c in commands]
    out = []
    for c, p in zip(commands, procs):
        so, se = p.communicate(timeout=900)
        out.append(subprocess.CompletedProcess(c, p.returncode, so, se))
    return out


def part_concurrent(work: Path, paths: dict) -> dict:
    res = {}
    ref = digest(paths["built"] / "versions" / "v0001")
    k = work / "concurrent"
    shutil.rmtree(k, ignore_errors=True)
    shutil.copytree(paths["built"], k, symlinks=True)
    a, b = _together(["build", "--corpus", k, "--force"], ["build", "--corpus", k, "--force"])
    newest = sorted(p.name for p in (k / "versions").iterdir()
                    if p.is_dir() and p.name.startswith("v"))[-1]
    res["two_builds"] = {"exits": [a.returncode, b.returncode],
                         "clean": [clean_exit(a), clean_exit(b)],
                         "refusals": [x.stderr.strip().splitlines()[-1][:200]
                                      for x in (a, b) if x.returncode],
                         "newest_equal": digest(k / "versions" / newest) == ref,
                         "verify_exit": vss("verify", "--corpus", k).returncode}
    k2 = work / "concurrent-ingest"
    shutil.rmtree(k2, ignore_errors=True)
    shutil.copytree(paths["corpus-two"], k2, symlinks=True)
    a, b = _together(["ingest", paths["caps"], "--corpus", k2], ["build", "--corpus", k2])
    res["ingest_and_build"] = {"exits": [a.returncode, b.returncode],
                               "clean": [clean_exit(a), clean_exit(b)],
                               "refusals": [x.stderr.strip().splitlines()[-1][:200]
                                            for x in (a, b) if x.returncode],
                               "frames_equal_three": frames_digest(k2)
                               == frames_digest(paths["corpus-three"]),
                               "verify_exit": vss("verify", "--corpus", k2).returncode}
    k3 = work / "synth-during-build"
    shutil.rmtree(k3, ignore_errors=True)
    shutil.copytree(paths["built"], k3, symlinks=True)
    phones = sorted(paths["caps"].iterdir())[0] / "phones.TextGrid"
    proc = subprocess.Popen([VSS, "build", "--corpus", str(k3), "--force"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    synths = []
    for j in range(3):
        s = vss("synthesize", "--corpus", k3, "--phones", phones, "--out", work / f"syn{j}",
                "--overwrite", "--no-preview")
        synths.append({"exit": s.returncode, "clean": clean_exit(s),
                       "build_running": proc.poll() is None})
    _, err = proc.communicate(timeout=900)
    res["synthesize_during_rebuild"] = {"runs": synths, "build_exit": proc.returncode,
                                        "build_clean": "Traceback" not in err}
    for name, r in res.items():
        print(f"  {name}: {r}", flush=True)
    return res


def part_loaded(work: Path, paths: dict, builds: int = 3, hogs: int = 2) -> dict:
    """``builds`` forced rebuilds of copies of the built corpus at once, beside ``hogs``
    CPU-bound processes: does load change what a build computes (each version's arrays
    equal to v0001's, bit for bit)?"""
    ref = digest(paths["built"] / "versions" / "v0001")
    copies = []
    for j in range(builds):
        k = work / f"loaded-{j}"
        shutil.rmtree(k, ignore_errors=True)
        shutil.copytree(paths["built"], k, symlinks=True)
        copies.append(k)
    spin = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(hogs)]
    try:
        runs = _together(*[["build", "--corpus", k, "--force"] for k in copies])
    finally:
        for h in spin:
            h.kill()
            h.wait()
    equal = [digest(k / "versions" / "v0002") == ref for k in copies]
    res = {"builds": builds, "cpu_hogs": hogs, "exits": [r.returncode for r in runs],
           "equal_to_v0001": equal}
    print(f"  loaded: {res}", flush=True)
    return res


def main(argv=None):
    bench = Bench(__doc__, "faults.json", parts="build,ingest,concurrent,loaded",
                  workdir="work/bench-faults", indent=1,
                  quick={"parts": "build,ingest", "build_points": 2, "ingest_points": 2})
    bench.add("--build-points", type=int, default=41)
    bench.add("--ingest-points", type=int, default=19)
    a = bench.parse(argv)
    work = a.workdir.resolve()
    paths = setup(work)

    def build():
        r = part_build(work, paths, a.build_points)
        print(f"build: {r['killed']} of {r['points']} kill points hit a running build "
              f"(clean rebuild {r['clean_rebuild_s']:.1f} s); {r['failed']} failed")
        return r

    def ingest():
        r = part_ingest(work, paths, a.ingest_points)
        print(f"ingest: {r['killed']} of {r['points']} kill points hit a running ingest "
              f"(clean ingest {r['clean_ingest_s']:.1f} s); {r['failed']} failed")
        return r

    bench.run_parts({"build": build, "ingest": ingest,
                     "concurrent": lambda: part_concurrent(work, paths),
                     "loaded": lambda: part_loaded(work, paths)})


if __name__ == "__main__":
    main()
