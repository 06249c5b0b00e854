"""Ingest benchmarks at full resolution (200x200 depth + 512x512x3 HALF texture).

Parts (``--parts``, default all but ``direct``):

* ``decode``  ingest throughput vs a bare OpenEXR decode loop over the same files
              (serial, and with one thread per core), frames/s and their ratio;
* ``cli``     whole ``vss ingest`` processes as a user runs them (cold start, progress,
              commit; a fresh corpus each time) of the same 2,000-frame captures,
              median of ``--repeat``; with ``--baseline DIR`` the same runs of another
              checkout's code alternate with ours (compare only side by side);
* ``rss``     peak RSS of an ingest (fresh process) at 200 vs 2,000 frames, as
              ``vss ingest`` runs it (one malloc arena) and with glibc's default
              arenas, and of ``--sessions`` 2,000-frame sessions in one ``vss ingest``;
* ``chunks``  ingest and read throughput, store size and file count for several
              frames-per-chunk and codecs (the measurement behind the defaults);
* ``direct``  the rig's direct mode writing an 18,000-frame corpus: time and size.

Captures and corpora are generated under ``--workdir`` (default /tmp/vss-bench),
never in git.  Figures are printed and written to ``bench/results/ingest.json``
(merged with figures of earlier runs of other parts).

    python bench/bench_ingest.py                       # cli, decode, rss, chunks
    python bench/bench_ingest.py --parts direct        # 18,000-frame direct corpus
    python bench/bench_ingest.py --parts cli --baseline /tmp/base   # beside older code
"""

from __future__ import annotations

import json
import shutil
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import OpenEXR
from common import Bench, baseline_info, child, run_vss

from vss_core.compute import local_workers
from vss_core.corpus.ingest import ingest
from vss_core.evaluation.report import store_bytes
from vss_core.params import IngestParams
from vss_core.rig.capture import write_capture_set, write_direct_corpus
from vss_core.rig.params import RigParams


def captures(workdir: Path, n_frames: int) -> Path:
    """A full-resolution capture set of at least ``n_frames`` frames (cached)."""
    out = workdir / f"captures-{n_frames}"
    done = out / ".complete"
    if done.exists():
        return out
    shutil.rmtree(out, ignore_errors=True)
    # one session; the rig's sentences average ~70 frames
    sentences = max(1, round(n_frames / 70))
    t0 = time.perf_counter()
    write_capture_set(out, n_sessions=1, sentences_per_session=sentences, seed=1, audio=False)
    print(f"  rendered {count_frames(out)} EXR frame pairs in {time.perf_counter() - t0:.1f} s",
          flush=True)
    done.touch()
    return out


def repeated(workdir: Path, copies: int) -> Path:
    """``copies`` sessions, each the 2,000-frame capture's one session under another name
    (symbolic links to its files: a long capture day without its disk)."""
    src = next(p for p in captures(workdir, 2000).iterdir() if p.is_dir())
    out = workdir / f"captures-2000x{copies}"
    shutil.rmtree(out, ignore_errors=True)
    for k in range(copies):
        (out / f"{src.name}-copy{k}").mkdir(parents=True)
        for f in src.iterdir():
            (out / f"{src.name}-copy{k}" / f.name).symlink_to(f)
    return out


def count_frames(root: Path) -> int:
    return sum(1 for _ in root.glob("*/depth/*.exr"))


def bare_decode(root: Path, threads: int) -> float:
    """Frames/s of decoding every depth+texture file with OpenEXR and nothing else."""
    depth = sorted(root.glob("*/depth/*.exr"))
    texture = sorted(root.glob("*/texture/*.exr"))

    def one(i):
        OpenEXR.File(str(depth[i]), separate_channels=True, num_threads=1).channels()
        OpenEXR.File(str(texture[i]), separate_channels=True, num_threads=1).channels()

    t0 = time.perf_counter()
    if threads == 1:
        for i in range(len(depth)):
            one(i)
    else:
        with ThreadPoolExecutor(threads) as pool:
            list(pool.map(one, range(len(depth))))
    return len(depth) / (time.perf_counter() - t0)


def part_decode(workdir: Path, res: dict):
    root = captures(workdir, 2000)
    n = count_frames(root)
    serial = bare_decode(root, 1)
    threaded = bare_decode(root, local_workers())
    corpus = workdir / "corpus-decode"
    shutil.rmtree(corpus, ignore_errors=True)
    rep = ingest(root, corpus)
    res["decode"] = {
        "frames": n, "cores": local_workers(),
        "bare_decode_serial_fps": round(serial, 1),
        "bare_decode_threaded_fps": round(threaded, 1),
        "ingest_fps": round(rep.fps, 1),
        "ingest_vs_threaded_decode": round(rep.fps / threaded, 3),
        "ingest_vs_serial_decode": round(rep.fps / serial, 3),
        "corpus_bytes": store_bytes(corpus),
        "capture_bytes": store_bytes(root),
    }
    print(json.dumps(res["decode"], indent=2), flush=True)
    shutil.rmtree(corpus, ignore_errors=True)


def part_cli(workdir: Path, res: dict, repeat: int = 3, baseline: Path | None = None):
    root = captures(workdir, 2000)
    n = count_frames(root)
    codes = [None] if baseline is None else [None, baseline]
    info = None if baseline is None else baseline_info(baseline)
    runs = {code: [] for code in codes}
    corpus = workdir / "corpus-cli"
    for _ in range(repeat):
        for code in codes:  # alternating, each ingest into a fresh corpus
            shutil.rmtree(corpus, ignore_errors=True)
            runs[code].append(round(run_vss(["ingest", str(root), "--corpus", str(corpus)],
                                            code), 2))
    shutil.rmtree(corpus, ignore_errors=True)
    med = float(np.median(runs[None]))
    res["cli"] = {"frames": n, "runs_s": runs[None], "median_s": med, "fps": round(n / med, 1)}
    if baseline is not None:
        base = float(np.median(runs[baseline]))
        res["cli"] |= {"baseline": info, "baseline_runs_s": runs[baseline],
                       "baseline_median_s": base,
                       "speedup_vs_baseline": round(base / med, 3)}
    print(json.dumps(res["cli"], indent=2), flush=True)


def child_ingest(root: str, corpus: str, arenas: str = "one") -> dict:
    """One whole ingest in a fresh process (run by :func:`common.child`): ``arenas``
    ``"one"`` as ``vss ingest`` runs it (:func:`vss_core.malloc.one_malloc_arena`
    first), ``"default"`` with glibc's arena per thread (a library caller's process)."""
    from vss_core.corpus.ingest import ingest
    from vss_core.malloc import one_malloc_arena

    if arenas == "one":
        one_malloc_arena()
    t = time.perf_counter()
    r = ingest(root, corpus)
    return {"frames": r.frames_added, "seconds": round(time.perf_counter() - t, 2)}


def ingest_rss(root: Path, corpus: Path, arenas: str) -> dict:
    shutil.rmtree(corpus, ignore_errors=True)
    out = child("bench_ingest:child_ingest", root, corpus, arenas)
    shutil.rmtree(corpus, ignore_errors=True)
    return out | {"peak_rss_mib": round(out["peak_rss_mib"], 1)}


def part_rss(workdir: Path, res: dict, sessions: int = 3):
    out = {}
    # glibc keeps per-thread malloc arenas at their high-water mark; with one arena the
    # peak shows what the data needs
    for label, arenas in (("vss_ingest", "one"), ("default_malloc", "default")):
        small = ingest_rss(captures(workdir, 200), workdir / "corpus-rss", arenas)
        large = ingest_rss(captures(workdir, 2000), workdir / "corpus-rss", arenas)
        out[label] = {"small": small, "large": large, "ratio_large_vs_small":
                      round(large["peak_rss_mib"] / small["peak_rss_mib"], 3)}
    # several sessions in one process: what an ingest of a whole capture day holds (an
    # 18,000-frame EXR capture set and its corpus would need about 45 GB of disk)
    many = ingest_rss(repeated(workdir, sessions), workdir / "corpus-rss", "one")
    shutil.rmtree(workdir / f"captures-2000x{sessions}", ignore_errors=True)
    out["vss_ingest"] |= {"sessions": sessions, "many": many, "ratio_many_vs_large": round(
        many["peak_rss_mib"] / out["vss_ingest"]["large"]["peak_rss_mib"], 3)}
    res["rss"] = out
    print(json.dumps(res["rss"], indent=2), flush=True)


def read_fps(corpus: Path) -> float:
    import zarr
    arr_d, arr_t = zarr.open_array(str(corpus / "depth")), zarr.open_array(str(corpus / "texture"))
    c = arr_t.chunks[0]
    t0 = time.perf_counter()
    for lo in range(0, arr_t.shape[0], c):
        arr_d[lo:lo + c]
        arr_t[lo:lo + c]
    return arr_t.shape[0] / (time.perf_counter() - t0)


def part_chunks(workdir: Path, res: dict):
    root = captures(workdir, 400)
    rows = []
    configs = ([(c, "zstd", 1) for c in (1, 4, 8, 16, 32)]
               + [(c, "blosc-lz4", 5) for c in (4, 8, 16, 32)] + [(16, "none", 0), (16, "zstd", 3)])
    for chunk, codec, level in configs:
        corpus = workdir / "corpus-chunks"
        shutil.rmtree(corpus, ignore_errors=True)
        rep = ingest(root, corpus, IngestParams(frames_per_chunk=chunk, codec=codec, clevel=level))
        row = {"frames_per_chunk": chunk, "codec": codec, "clevel": level,
               "ingest_fps": round(rep.fps, 1), "read_fps": round(read_fps(corpus), 1),
               "bytes_per_frame": round(store_bytes(corpus) / rep.frames_added),
               "files": sum(1 for p in corpus.rglob("*") if p.is_file())}
        rows.append(row)
        print(row, flush=True)
        shutil.rmtree(corpus, ignore_errors=True)
    res["chunks"] = rows


def part_direct(workdir: Path, res: dict, frames: int):
    corpus = workdir / "corpus-direct-18k"
    shutil.rmtree(corpus, ignore_errors=True)
    shutil.rmtree(workdir / "corpus-direct-18k.ground_truth", ignore_errors=True)
    last = [0.0]

    def show(p):
        if time.monotonic() - last[0] > 30:
            print(f"  {p}", flush=True)
            last[0] = time.monotonic()

    t0 = time.perf_counter()
    info = write_direct_corpus(corpus, frames, seed=0, params=RigParams(), progress=show)
    dt = time.perf_counter() - t0
    res["direct"] = {"frames": info["n_frames"], "sessions": len(info["sessions"]),
                     "seconds": round(dt, 1), "frames_per_s": round(info["n_frames"] / dt, 1),
                     "gb_on_disk": round(info["bytes"] / 1e9, 2), "corpus": str(corpus)}
    print(json.dumps(res["direct"], indent=2), flush=True)


def main(argv=None):
    bench = Bench(__doc__, "ingest.json", parts="cli,decode,rss,chunks",
                  workdir="/tmp/vss-bench", baseline="another vss checkout, for the cli part")
    bench.add("--frames", type=int, default=18000, help="frames for the direct part")
    bench.add("--sessions", type=int, default=3,
              help="sessions of the rss part's many-session ingest")
    bench.add("--repeat", type=int, default=3, help="runs of each code in the cli part")
    args = bench.parse(argv)
    res, work = bench.results, args.workdir
    res.pop("machine", None)  # once a dict of its own; now the run's provenance says it
    res["environment"] = {"cores": local_workers(), "python": sys.version.split()[0]}
    bench.run_parts({"direct": lambda: part_direct(work, res, args.frames),
                     "cli": lambda: part_cli(work, res, args.repeat, args.baseline),
                     "rss": lambda: part_rss(work, res, args.sessions),
                     "decode": lambda: part_decode(work, res),
                     "chunks": lambda: part_chunks(work, res)})


if __name__ == "__main__":
    main()
