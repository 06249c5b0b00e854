"""End-to-end synthesis of a ~5-second utterance against real time.

Ours: ``vss_core.synthesis.output.synthesize`` (selection, chunk-cached frame fetch, EXR writes
on two threads overlapping the 3D render, streamed H.264 encode).  The obvious
alternative, in the same run: the same plan and renderer but a plain serial loop
that reads each frame through xarray (``ds.depth[f].values``), writes its EXR,
renders it, and hands all frames to the encoder at the end.

Prints the figures and writes ``bench/results/synthesize.json``.  Default corpus: the
18,000-frame direct-mode corpus of ``bench_build.py`` (built; any built corpus works).
"""

from __future__ import annotations

import argparse
import json
import shutil
import time
from pathlib import Path

import numpy as np

RESULTS = Path(__file__).parent / "results" / "synthesize.json"
TEXT = "The quick brown fox jumps over the lazy dog, then sleeps in the warm sun."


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
    return time.perf_counter() - t0, len(p.source) / p.fps


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--corpus", type=Path, default=Path("/tmp/vss-bench/corpus-direct-18k"))
    ap.add_argument("--out", type=Path, default=Path("/tmp/vss-bench/synth"))
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    from vss_core.compute import peak_rss_mib
    from vss_core.corpus.versions import current_version, version_attrs
    from vss_core.synthesis.output import synthesize
    from vss_core.synthesis.targets import phone_durations, text_target

    version = current_version(args.corpus)
    snap = version_attrs(args.corpus, version)
    target = text_target(TEXT, phone_durations(args.corpus, snap["n_intervals"]))
    ours, theirs = [], []
    for _ in range(args.repeat):
        shutil.rmtree(args.out, ignore_errors=True)
        res = synthesize(args.corpus, target, args.out / "ours", version=version)
        ours.append(res.seconds)
        dt, dur = naive(args.corpus, target, args.out / "naive", version)
        theirs.append(dt)
    tot = np.array([s["total"] for s in ours])
    duration = res.duration
    out = {"corpus": str(args.corpus), "version": version, "frames": int(snap["n_frames"]),
           "text": TEXT, "output_frames": res.n_frames, "output_seconds": duration,
           "ours_total_s": float(np.median(tot)), "ours_runs_s": tot.tolist(),
           "ours_plan_s": float(np.median([s["plan"] for s in ours])),
           "ours_frames_exr_render_encode_s": float(np.median([s["frames"] for s in ours])),
           "real_time_factor": float(duration / np.median(tot)),
           "naive_total_s": float(np.median(theirs)), "naive_runs_s": theirs,
           "naive_real_time_factor": float(duration / np.median(theirs)),
           "speedup_vs_naive": float(np.median(theirs) / np.median(tot)),
           "peak_rss_mib": peak_rss_mib()}
    print(json.dumps(out, indent=1))
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
