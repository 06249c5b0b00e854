"""Synthesis as users run it: cold ``vss synthesize --text`` processes, the plan alone,
EXR compressions, and the in-process pipeline against a serial alternative.

Parts (``--parts``, default all; default corpus: the 18,000-frame direct-mode corpus of
``bench_build.py``, any built corpus works):

* ``cold``     whole processes, as a user (or a Prefect ``synthesize/on-demand`` run, a
               fresh process each time) waits for them: ``vss synthesize --text`` of a
               ~5-second sentence with every output, with ``--no-frames`` (speech,
               plan, preview with sound), with ``--no-preview --no-frames`` (speech,
               plan, manifest), with ``--exr-compression none`` and ``--no-tts``
               (dictionary timing); median of ``--repeat`` runs each; with
               ``--baseline DIR`` the same runs of another checkout's code alternate
               with ours (the machine's speed drifts: compare only side by side);
* ``breakdown`` the cold synthesis's steps one after another on one thread in a fresh
               process (imports, integrity check, speech, plan, reading, stabilising,
               EXR with ZIP and with none, the preview's preparation, drawing and MP4),
               median of 2, the baseline's beside it;
* ``plan``     in-process: the first plan of a fresh :class:`Planner` (graph read,
               stored selection, context model) and repeated plans of the same
               sentence (selection + timing);
* ``exr``      one output frame written with every lossless compression, single
               thread: ms per frame, MB per frame, and whether ``exrheader`` and
               ``oiiotool`` read it;
* ``pipeline`` in-process: :func:`vss_core.synthesis.output.synthesize` vs the obvious
               serial loop (per-frame xarray reads, EXR, render, encode at the end).

Prints the figures and writes ``bench/results/synthesize.json``.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from common import Bench, baseline_info, child, run_vss

ROOT = Path(__file__).resolve().parent.parent

# the "5-second sentence" of the targets: 5.14 s spoken by eSpeak NG (and bench_speech's)
TEXT = ("The quick brown fox jumps over the lazy dog, then sleeps in the warm sun until the "
        "evening.")


COLD_VARIANTS = {"all outputs (default)": [],
                 "--no-frames (speech, plan, preview with sound)": ["--no-frames"],
                 "--no-preview --no-frames (speech, plan, manifest)": ["--no-preview",
                                                                        "--no-frames"],
                 "--exr-compression none": ["--exr-compression", "none"],
                 "--no-tts (dictionary timing), all outputs": ["--no-tts"]}


def part_cold(corpus: Path, out: Path, repeat: int, baseline: Path | None = None) -> dict:
    """Median wall time of each variant; with ``baseline`` (another checkout), the same
    runs of that code alternate with ours, so both see the same machine."""
    def argv(extra, dest):
        return ["synthesize", "--corpus", str(corpus), "--text", TEXT, "--out", str(dest),
                "--overwrite", *extra]

    run_vss(argv([], out))  # page cache and compiled-kernel cache warm, as on a used machine
    if baseline is not None:
        run_vss(argv([], out.with_name(out.name + "-baseline")), baseline)
    info = json.loads((out / "synthesis.json").read_text())
    res = {"text": TEXT, "output_frames": info["n_frames"],
           "output_seconds": info["n_frames"] / info["fps"], "variants": {}}
    if baseline is not None:
        res["baseline"] = baseline_info(baseline)
    for name, extra in COLD_VARIANTS.items():
        runs, base = [], []
        for _ in range(repeat):
            runs.append(run_vss(argv(extra, out)))
            if baseline is not None:
                base.append(run_vss(argv(extra, out.with_name(out.name + "-baseline")), baseline))
        made = json.loads((out / "synthesis.json").read_text())
        seconds = made["n_frames"] / made["fps"]  # dictionary timing gives another length
        v = {"runs_s": runs, "median_s": float(np.median(runs)), "output_seconds": seconds,
             "x_real_time": seconds / float(np.median(runs))}
        if base:
            v |= {"baseline_runs_s": base, "baseline_median_s": float(np.median(base)),
                  "speedup_vs_baseline": float(np.median(base) / np.median(runs))}
        res["variants"][name] = v
        print(f"  cold {name}: {v['median_s']:.2f} s"
              + (f" (baseline {v['baseline_median_s']:.2f} s)" if base else ""), flush=True)
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", "import vss_core.cli"], check=True)
    res["python_and_cli_import_s"] = time.perf_counter() - t0
    return res


def part_plan(corpus: Path, repeat: int) -> dict:
    from vss_core.corpus.versions import current_version, version_attrs
    from vss_core.synthesis.planning import Planner
    from vss_core.synthesis.targets import phone_durations, text_target

    version = current_version(corpus)
    snap = version_attrs(corpus, version)
    target = text_target(TEXT, phone_durations(corpus, snap["n_intervals"]))
    t0 = time.perf_counter()
    planner = Planner(corpus, version)
    load = time.perf_counter() - t0
    t0 = time.perf_counter()
    p = planner.plan(target)
    first = time.perf_counter() - t0
    warm = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        planner.plan(target, warn=False)
        warm.append(time.perf_counter() - t0)
    return {"phones": len(target), "output_frames": len(p.source), "planner_load_s": load,
            "first_plan_s": first, "warm_plan_ms_median": 1000 * float(np.median(warm)),
            "warm_plan_ms_max": 1000 * float(np.max(warm)), "units": len(planner.units)}


def part_exr(corpus: Path, tmp: Path) -> dict:
    import OpenEXR
    import zarr

    from vss_core.capture import exr
    from vss_core.capture.exr import FRAME_COMPRESSIONS, read_frame, write_frame

    d = zarr.open_array(f"{corpus}/depth", mode="r")[:16]
    t = zarr.open_array(f"{corpus}/texture", mode="r")[:16]
    tmp.mkdir(parents=True, exist_ok=True)
    out = {}
    # beside the choices: ZIP at OpenEXR's own default level (what vss wrote before it
    # set level 1), and HTJ2K (OpenEXR 3.4's lossless JPEG 2000, measured, not offered)
    runs = [(n, n, exr.ZIP_LEVEL) for n in FRAME_COMPRESSIONS] + [("zip level 4", "zip", 4)]
    if hasattr(OpenEXR, "HTJ2K256_COMPRESSION"):
        runs.append(("htj2k256", "htj2k256", exr.ZIP_LEVEL))
    for name, comp, level in runs:
        times, sizes = [], []
        added = comp not in FRAME_COMPRESSIONS
        if added:
            FRAME_COMPRESSIONS[comp] = OpenEXR.HTJ2K256_COMPRESSION
        exr._set_zip_level(level)
        try:
            for k in range(len(d)):
                path = tmp / f"{name}-{k}.exr"
                t0 = time.perf_counter()
                write_frame(path, d[k], t[k], compression=comp)
                times.append(time.perf_counter() - t0)
                sizes.append(path.stat().st_size)
        finally:
            exr._set_zip_level(exr.ZIP_LEVEL)
            if added:
                del FRAME_COMPRESSIONS[comp]
        dd, tt = read_frame(tmp / f"{name}-0.exr", np.float16)
        readers = {tool: subprocess.run([tool, *args, str(tmp / f"{name}-0.exr")],
                                        capture_output=True).returncode == 0
                   for tool, args in (("exrheader", []), ("oiiotool", ["--info"]))
                   if shutil.which(tool)}
        out[name] = {"write_ms": 1000 * float(np.median(times)),
                     "mb_per_frame": float(np.mean(sizes)) / 1e6,
                     "exact": bool(np.array_equal(dd, d[0], equal_nan=True)
                                   and np.array_equal(tt, t[0])), "readers": readers}
        print(f"  exr {name}: {out[name]['write_ms']:.1f} ms, "
              f"{out[name]['mb_per_frame']:.2f} MB", flush=True)
    shutil.rmtree(tmp, ignore_errors=True)
    return out


def breakdown(corpus: str, text: str) -> dict:
    """The steps of one cold synthesis, each alone and on one thread, in this (fresh)
    process: seconds per step (run with ``PYTHONPATH`` of another checkout, that
    checkout's code: ``vss_core`` says which)."""
    import tempfile
    from dataclasses import replace

    t, t0 = {}, time.perf_counter()

    def lap(name, since):
        t[name] = round(time.perf_counter() - since, 4)
        return time.perf_counter()

    s = time.perf_counter()
    import vss_core
    import vss_core.cli  # noqa: F401
    from vss_core.synthesis.output import synthesize  # noqa: F401
    from vss_core.synthesis.targets import prepare_target
    s = lap("imports", s)
    from vss_core.corpus.verify import require_intact
    from vss_core.corpus.versions import current_version

    corpus = Path(corpus)
    v = current_version(corpus)
    require_intact(corpus, v)
    s = lap("integrity check", s)
    work = Path(tempfile.mkdtemp(prefix="vss-breakdown-"))
    v, target, info, _ = prepare_target(corpus, version=v, text=text, tts=True,
                                        keep_audio=True, tts_dir=str(work))
    s = lap("speech (eSpeak NG and its events)", s)
    from vss_core.synthesis.planning import plan

    p = plan(corpus, target, "viterbi", version=v)
    s = lap("plan", s)
    src = [int(f) for f in p.source]
    from vss_core.synthesis.playback import PlaybackFrames

    fetch = PlaybackFrames(corpus, v)
    s = time.perf_counter()
    frames = list(fetch.stream(src, stabilise=False, workers=1))
    s = lap("read the played frames", s)
    stab = [fetch.stabilise(f, d, x) for f, (d, x) in zip(src, frames)]
    s = lap("stabilise every played frame", s)
    from vss_core.capture.exr import write_frame

    out = work / "exr"
    out.mkdir()
    for comp in ("zip", "none"):
        s = time.perf_counter()
        for k, (d, x) in enumerate(stab):
            write_frame(out / f"{k}.exr", d, x, compression=comp)
        s = lap(f"EXR {comp}, every played frame", s)
    from vss_core.corpus.store import pixel_mm
    from vss_core.corpus.versions import version_attrs
    from vss_core.geometry import field_mm
    from vss_core.params import RenderParams
    from vss_core.render.renderer import FaceRenderer
    from vss_core.render.video import encode_mp4

    snap = version_attrs(corpus, v)
    rp = replace(RenderParams(), field_mm=field_mm(snap["depth_shape"], pixel_mm(snap)))
    s = time.perf_counter()
    r = FaceRenderer(fetch.depth.shape[1:], fetch.texture.shape[1:3], rp)
    prep = [r.prepare(d) for d, _ in frames]
    s = lap("preview: surfaces prepared", s)
    pivot = float(np.nanmedian(frames[0][0]))
    imgs = [r.render(d, x, (0.0, 0.0, 0.0), pivot_depth_mm=pivot,
                     surface_map=fetch.surface_map(f), prepared=pp)
            for f, (d, x), pp in zip(src, frames, prep)]
    s = lap("preview: drawn", s)
    encode_mp4(iter(imgs), work / "p.mp4", p.fps, audio=info["path"],
               duration=len(src) / p.fps, size=(rp.width, rp.height))
    s = lap("preview: MP4 encoded", s)
    r.close()
    shutil.rmtree(work, ignore_errors=True)
    return {"seconds": t, "total_s": round(time.perf_counter() - t0, 3),
            "frames_played": len(src), "distinct_frames": len(set(src)),
            "vss_core": vss_core.__file__}


def part_breakdown(corpus: Path, baseline: Path | None, repeat: int = 2) -> dict:
    """:func:`breakdown` in fresh processes, this code and ``baseline`` alternating;
    the median of each step."""
    runs = {"ours": [], "baseline": []}
    for _ in range(repeat):
        runs["ours"].append(child("bench_synthesize:breakdown", corpus, TEXT,
                                  env={"PYTHONPATH": str(ROOT)}))
        if baseline is not None:
            r = child("bench_synthesize:breakdown", corpus, TEXT,
                      env={"PYTHONPATH": str(Path(baseline).resolve())})
            if not Path(r["vss_core"]).resolve().is_relative_to(Path(baseline).resolve()):
                raise RuntimeError(f"the baseline breakdown ran {r['vss_core']}")
            runs["baseline"].append(r)
    out = {}
    for who, rs in runs.items():
        if rs:
            out[who] = {"seconds": {k: float(np.median([r["seconds"][k] for r in rs]))
                                    for k in rs[0]["seconds"]},
                        "frames_played": rs[0]["frames_played"],
                        "distinct_frames": rs[0]["distinct_frames"], "runs": rs}
    if baseline is not None:
        out["baseline"]["commit"] = baseline_info(baseline)["commit"]
    for k, v in out["ours"]["seconds"].items():
        b = out.get("baseline", {}).get("seconds", {}).get(k)
        print(f"  {k:40s} {v:6.2f} s" + (f"   previous code {b:6.2f} s" if b is not None
                                          else ""), flush=True)
    return out


def naive(corpus: Path, target, out: Path, version: str):
    """Serial baseline: per-frame xarray reads, EXR, render, then encode."""
    from vss_core.capture.exr import write_frame
    from vss_core.corpus.store import open_corpus
    from vss_core.params import RenderParams
    from vss_core.render.headmotion import head_motion
    from vss_core.render.renderer import FaceRenderer
    from vss_core.render.video import encode_mp4
    from vss_core.synthesis.planning import plan, write_manifest

    t0 = time.perf_counter()
    p = plan(corpus, target, version=version)
    out.mkdir(parents=True)
    (out / "frames").mkdir()
    write_manifest(p.rows, out / "manifest.csv")
    ds = open_corpus(corpus)
    rp = RenderParams()
    angles = head_motion(len(p.source), p.fps, 0, rp.head_motion_deg)
    images = []
    with FaceRenderer(ds.depth.shape[1:], ds.texture.shape[1:3], rp) as r:
        for k, f in enumerate(p.source):
            d = ds.depth[int(f)].values
            t = ds.texture[int(f)].values
            write_frame(out / "frames" / f"{k:04d}.exr", d, t)
            images.append(r.render(d, t, angles[k]))
    encode_mp4(images, out / "preview.mp4", p.fps)
    return time.perf_counter() - t0


def part_pipeline(corpus: Path, out: Path, repeat: int) -> dict:
    from vss_core.corpus.versions import current_version, version_attrs
    from vss_core.synthesis.output import synthesize
    from vss_core.synthesis.targets import phone_durations, text_target

    version = current_version(corpus)
    snap = version_attrs(corpus, version)
    target = text_target(TEXT, phone_durations(corpus, snap["n_intervals"]))
    ours, theirs = [], []
    for _ in range(repeat):
        shutil.rmtree(out, ignore_errors=True)
        res = synthesize(corpus, target, out / "ours", version=version)
        ours.append(res.seconds)
        theirs.append(naive(corpus, target, out / "naive", version))
    shutil.rmtree(out, ignore_errors=True)
    tot = float(np.median([s["total"] for s in ours]))
    return {"output_frames": res.n_frames, "output_seconds": res.duration,
            "ours_s": tot, "ours_plan_s": float(np.median([s["plan"] for s in ours])),
            "ours_frames_s": float(np.median([s["frames"] for s in ours])),
            "naive_s": float(np.median(theirs)), "speedup_vs_naive": float(np.median(theirs)) / tot}


def main(argv=None):
    bench = Bench(__doc__, "synthesize.json", parts="cold,breakdown,plan,exr,pipeline",
                  indent=1,
                  baseline="another vss checkout (e.g. 'git worktree add /tmp/base <commit>'): "
                           "parts cold and breakdown run its code alternately with ours")
    bench.add("--corpus", type=Path, default=Path("/tmp/vss-bench/corpus-direct-18k"))
    bench.add("--synth-dir", type=Path, default=Path("/tmp/vss-bench/synth"),
              help="where the syntheses are written (default: %(default)s)")
    bench.add("--repeat", type=int, default=3)
    args = bench.parse(argv)
    from vss_core.corpus.versions import current_version, version_attrs

    res = bench.results
    if "variants" not in res.get("cold", {"variants": 0}):  # a file of the older layout
        res.clear()
    version = current_version(args.corpus)
    res |= {"corpus": str(args.corpus), "version": version,
            "frames": int(version_attrs(args.corpus, version)["n_frames"])}
    corpus, synth = args.corpus, args.synth_dir
    bench.run_parts({
        "cold": lambda: part_cold(corpus, synth / "cold", args.repeat, args.baseline),
        "breakdown": lambda: part_breakdown(corpus, args.baseline),
        "plan": lambda: part_plan(corpus, 10 * args.repeat),
        "exr": lambda: part_exr(corpus, synth / "exr"),
        "pipeline": lambda: part_pipeline(corpus, synth / "pipeline", args.repeat)},
        show=True)

if __name__ == "__main__":
    main()
