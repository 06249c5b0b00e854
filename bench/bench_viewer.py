"""The web viewer (``vss view``) in headless Chromium: first frame, playback, server memory.

Every figure is measured against a ``vss view`` started as its own process (a cold
CLI, as a user runs it) and a fresh headless Chromium (Debian's, software WebGL on
SwiftShader), on a full-size synthesis (200x200 depth mesh, 512x512 texture):

* **first frame**: ms from the page's navigation start to the animation frame after
  the first surface was drawn (the page's own clock), over fresh browsers and servers;
  beside it, in the same page, the time to fetch every frame of the synthesis -- what
  a viewer that loads a synthesis before showing it would make you wait -- and to
  fetch them again, from the server's cache;
* **playback**: the whole synthesis played at 1x with its audio on a 480x480 canvas
  (the preview's frame size) and a 240x240 one, play pressed 0.5 s after the first
  frame: with the page's default buffer (the clip loaded before the clock starts) and
  with a 16 MiB one (streamed from the server as it plays); the wait from the press to
  the clock's start, frames drawn, frames never drawn (dropped), the drawn frame rate
  against the capture's;
* **memory**: the server's RSS while a client scrubs a full-size corpus
  (``vss view --corpus``): random frames all over it, then a sequential run, sampled
  every 100 frames.

Prints the figures and writes ``bench/results/viewer.json``.  The machine's load
average is recorded with each part (the machine may be shared).
"""

from __future__ import annotations

import os
import re
import statistics
import subprocess
import time
import urllib.request
from pathlib import Path

from common import Bench, baseline_info, vss_command

CORPUS_18K = Path("/work/bench-data/corpus-18k")
STREAMED_MB = 16  # the page buffer of the streamed rows: 12 frames of the rig


def make_synthesis(work: Path) -> Path:
    """A full-size rig corpus (3 sessions of 3 sentences) and a leave-one-out
    resynthesis of session rig-s001 with its audio (reused when present)."""
    from vss_core.build import build
    from vss_core.corpus.ingest import ingest
    from vss_core.rig.capture import write_capture_set
    from vss_core.synthesis.output import synthesize
    from vss_core.synthesis.targets import prepare_target

    out = work / "synthesis"
    if (out / "synthesis.json").exists():
        return out
    caps, corpus = work / "captures", work / "corpus.zarr"
    if not caps.exists():
        write_capture_set(caps, n_sessions=3, sentences_per_session=3, seed=2)
    ingest(caps, corpus)
    build(corpus)
    sess = caps / "rig-s001"
    version, target, _, _ = prepare_target(corpus, phones=sess / "phones.TextGrid",
                                        audio=sess / "audio.wav")
    synthesize(corpus, target, out, audio=sess / "audio.wav", version=version,
               exclude_sessions=("rig-s001",), overwrite=True)
    return out


class Viewer:
    """``vss view ARGS`` as a process (the code of ``checkout`` when given, run as
    :func:`common.run_vss` runs a baseline); its URL once it serves."""

    def __init__(self, *args, checkout: Path | None = None):
        self.t0 = time.perf_counter()
        cmd, env, cwd = vss_command(["view", *map(str, args), "--no-open"], checkout)
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                     text=True, env=env, cwd=cwd)
        line = self.proc.stdout.readline()
        m = re.search(r"(http://127\.0\.0\.1:\d+/)", line)
        if not m:
            raise RuntimeError(f"vss view did not start: {line}{self.proc.stderr.read()}")
        self.url = m.group(1)
        self.startup_s = time.perf_counter() - self.t0

    def rss_mib(self) -> float:
        import psutil

        return psutil.Process(self.proc.pid).memory_info().rss / 2**20

    def close(self):
        self.proc.terminate()
        self.proc.wait(30)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def ready(page, url):
    page.goto(url)
    page.wait_for_function("['ready', 'error'].includes(document.body.dataset.state)",
                           timeout=60_000)
    if page.evaluate("document.body.dataset.state") != "ready":
        raise RuntimeError(page.inner_text("#error"))


def first_frame(synthesis: Path, trials: int) -> dict:
    from vss_core.viewer.headless import browser_page

    firsts, startups, alls, cached = [], [], [], []
    for _ in range(trials):
        with Viewer(synthesis) as v, browser_page(960, 720) as (page, _msgs):
            startups.append(v.startup_s)
            ready(page, v.url)
            firsts.append(page.evaluate("window.vss.firstFrameMs"))
            n = page.evaluate("window.vss.clip.n_frames")
            # the page's own buffering held (and what it has in flight let land), so that
            # the timing below is of these fetches alone, the server's cache cold
            page.evaluate("""async () => { const s = window.vss.store; s.maxInflight = 0;
                await Promise.allSettled([...s.pending.values()]); }""")
            # the alternative: every frame fetched before anything is shown (the server
            # reading and packing them); then again, from the server's cache
            for times in (alls, cached):
                times.append(page.evaluate("""async () => {
                    const n = window.vss.clip.n_frames, t0 = performance.now();
                    for (let k = 0; k < n; k += 4) {
                      await Promise.all([0, 1, 2, 3].filter((j) => k + j < n).map((j) =>
                        fetch(`/api/frame/main/${k + j}`).then((r) => r.arrayBuffer())));
                    }
                    return performance.now() - t0; }"""))
    med = statistics.median(firsts)
    return {"trials": trials, "first_frame_ms": firsts, "first_frame_ms_median": med,
            "first_frame_ms_max": max(firsts), "cli_startup_s": startups,
            "load_all_first_ms": alls, "load_all_first_ms_median": statistics.median(alls),
            "ratio_load_all_vs_streamed": statistics.median(alls) / med,
            "load_all_cached_ms": cached, "load_all_cached_ms_median": statistics.median(cached),
            "n_frames": n}


def playback(synthesis: Path, size: str, buffer_mb: float | None = None,
             quality: str = "full", plays: int = 1, checkout: Path | None = None) -> list[dict]:
    """Play the whole synthesis ``plays`` times in one page, play pressed 0.5 s after the
    first frame is on screen.  ``buffer_mb`` is the page's frame buffer (None: the
    default, which holds the whole clip, so a play starts once every frame is loaded;
    16 MiB: 12 frames, a play starts after them and streams the rest as it plays);
    ``quality`` is the page's playback resolution ("full", or "auto": lowered while
    playing when frames are dropped, the scale learned kept for the next play).  ``checkout``: the page and server of another vss
    checkout instead (a baseline: its own default buffering)."""
    from vss_core.viewer.headless import browser_page, errors

    out = []
    query = f"?size={size}" + (f"&buffer_mb={buffer_mb:g}" if buffer_mb else "")
    with Viewer(synthesis, checkout=checkout) as v, \
            browser_page(1000, 760) as (page, msgs):
        ready(page, v.url + query)
        page.select_option("#quality", quality)
        n = page.evaluate("window.vss.clip.n_frames")
        fps = page.evaluate("window.vss.clip.fps")
        for play in range(plays):
            page.wait_for_timeout(500)
            load0 = os.getloadavg()[0]
            loaded0 = page.evaluate("window.vss.state().loaded ?? window.vss.store.done.size")
            page.click("#play")
            page.wait_for_function("window.vss.state().playing", timeout=60_000, polling=20)
            page.wait_for_function("!window.vss.state().playing",
                                   timeout=int(1000 * (n / fps + 30)), polling=250)
            st = page.evaluate("window.vss.state()")
            if errors(msgs):
                raise RuntimeError(f"console errors: {errors(msgs)}")
            r = _played(st, n, fps)
            r.update(canvas=size, buffer_mb=buffer_mb, buffer_frames=st.get("bufferSize"),
                     loaded_at_click=loaded0, wait_ms=st.get("bufferWaitMs"),
                     whole_clip_buffered=st.get("playWhole"), draw_ms=st["drawMs"],
                     quality=quality, play=play + 1,
                     scale_at_end=st["playScale"] if quality == "auto" else 1.0,
                     load_avg_1min_before=load0, load_avg_1min_after=os.getloadavg()[0])
            out.append(r)
    return out


def _played(st: dict, n: int, fps: float) -> dict:
    """Frames drawn and dropped in one play, from the page's log."""
    log = [(k, t) for k, t in st["log"] if k >= 0]
    drawn = sorted({k for k, _ in log})
    dropped = [k for k in range(drawn[0], n) if k not in set(drawn)]
    runs, run = [], 0
    for k in range(drawn[0], n):
        run = run + 1 if k in set(dropped) else 0
        runs.append(run)
    span_s = (log[-1][1] - log[0][1]) / 1000
    return {"n_frames": n, "fps": fps, "frames_drawn": len(drawn),
            "frames_dropped": len(dropped), "dropped": dropped, "longest_drop_run": max(runs),
            "drawn_fps": (len(drawn) - 1) / span_s, "audio_end_s": st["audioTime"]}


def memory(corpus: Path, random_frames: int, sequential: int) -> dict:
    import numpy as np

    from vss_core.corpus.store import read_corpus_attrs

    n = int(read_corpus_attrs(corpus)["n_frames"])
    rng = np.random.default_rng(0)
    frames = list(rng.integers(0, n, random_frames)) + list(range(n // 2, n // 2 + sequential))
    samples = []
    size_gb = sum(p.stat().st_size for p in corpus.rglob("*") if p.is_file()) / 1e9
    with Viewer("--corpus", corpus) as v:
        urllib.request.urlopen(v.url + "api/info").read()
        t0 = time.perf_counter()
        for i, f in enumerate(frames):
            with urllib.request.urlopen(v.url + f"api/frame/corpus/{f}") as r:
                r.read()
            if i % 100 == 0 or i == len(frames) - 1:
                samples.append((i + 1, round(v.rss_mib(), 1)))
        dt = time.perf_counter() - t0
    rss = [r for _, r in samples]
    half = len(rss) // 2
    return {"corpus": str(corpus), "corpus_frames": n, "corpus_gb_on_disk": round(size_gb, 2),
            "requests": len(frames), "random": random_frames, "sequential": sequential,
            "seconds": dt, "frames_per_s": len(frames) / dt, "rss_samples": samples,
            "rss_first_mib": rss[0], "rss_max_mib": max(rss), "rss_last_mib": rss[-1],
            "rss_max_first_half_mib": max(rss[:half]), "rss_max_second_half_mib": max(rss[half:]),
            "load_avg_1min": os.getloadavg()[0]}


def main(argv=None):
    bench = Bench(__doc__, "viewer.json", parts="first,playback,memory",
                  workdir="work/bench-viewer", indent=1,
                  baseline="another vss checkout (with its node_modules): its page and "
                           "server played the same way, after ours, with its own default "
                           "buffering")
    bench.add("--synthesis", type=Path, help="a synthesis folder with audio "
              "(default: one made in --workdir)")
    bench.add("--corpus", type=Path, default=CORPUS_18K,
              help="corpus for the memory part (default: the 18,000-frame one)")
    bench.add("--trials", type=int, default=5)
    bench.add("--random", type=int, default=1500)
    bench.add("--sequential", type=int, default=500)
    bench.add("--canvas", default="480x480,240x240",
              help="canvas sizes (CSS pixels) to play on, comma-separated")
    a = bench.parse(argv)
    parts = bench.parts
    base = None
    if a.baseline and "playback" in parts:  # checked before anything is timed
        base = baseline_info(a.baseline)
        if not (a.baseline / "node_modules/three/build/three.module.js").exists():
            raise SystemExit(f"{a.baseline}: no node_modules/three (run 'npm ci' there, "
                             "or link this checkout's node_modules)")
    res = bench.results
    syn = None
    if "first" in parts or "playback" in parts:
        syn = a.synthesis or make_synthesis(a.workdir)
        res["synthesis"] = str(syn)

    def part_first():
        r = res["first_frame"] = first_frame(syn, a.trials)
        print(f"first frame after the page opens: median {r['first_frame_ms_median']:.0f} ms, "
              f"max {r['first_frame_ms_max']:.0f} ms over {a.trials} fresh servers + browsers "
              f"(target <= 1000 ms); fetching every frame first: median "
              f"{r['load_all_first_ms_median']:.0f} ms "
              f"({r['ratio_load_all_vs_streamed']:.1f}x later), "
              f"{r['load_all_cached_ms_median']:.0f} ms from the server's cache")

    def part_playback():
        res["playback"] = []
        # the page's default buffer (the whole clip loaded before it plays) against a
        # 16 MiB one (streamed as it plays), at full and at auto resolution, played twice
        # in one page (the second play starts at the scale the first one learned)
        runs = [(None, "full", 2, None), (STREAMED_MB, "full", 1, None),
                (None, "auto", 2, None), (STREAMED_MB, "auto", 2, None)]
        res.pop("playback_baseline", None)
        if base:
            res["playback_baseline"] = base
            runs += [(None, "full", 1, a.baseline), (None, "auto", 2, a.baseline)]
        for canvas in a.canvas.split(","):
            for buffer_mb, quality, plays, checkout in runs:
                for r in playback(syn, canvas, buffer_mb, quality, plays, checkout):
                    r["baseline"] = base["commit"] if checkout else None
                    res["playback"].append(r)
                    how = (f"baseline {r['baseline']}" if checkout else
                           f"{'streamed' if buffer_mb else 'buffered'} "
                           f"({r['buffer_frames']}-frame buffer)")
                    wait = (f"started {r['wait_ms']:.0f} ms after play was pressed "
                            if r["wait_ms"] is not None else "")
                    print(f"playback of {r['n_frames']} frames at {r['fps']:g} fps, {canvas} "
                          f"canvas, {quality} resolution, {how}, play {r['play']}: {wait}"
                          f"({r['loaded_at_click']} frames loaded at the press); "
                          f"{r['frames_drawn']} drawn, {r['frames_dropped']} "
                          f"dropped (longest run {r['longest_drop_run']}), "
                          f"{r['drawn_fps']:.2f} frames/s drawn, drawn at "
                          f"{r['scale_at_end']:g}x resolution at the end; load average "
                          f"{r['load_avg_1min_before']:.1f} -> {r['load_avg_1min_after']:.1f}")

    def part_memory():
        if not (a.corpus / "zarr.json").exists():
            print(f"memory: {a.corpus} does not exist; make it with 'vss synth-captures "
                  f"--corpus {a.corpus} --frames 18000'")
            return
        r = res["memory"] = memory(a.corpus, a.random, a.sequential)
        print(f"server RSS scrubbing {r['corpus_frames']} frames ({r['corpus_gb_on_disk']} GB): "
              f"{r['rss_first_mib']:.0f} MiB after the first frame, max "
              f"{r['rss_max_first_half_mib']:.0f} / {r['rss_max_second_half_mib']:.0f} MiB "
              f"in the first / second half of {r['requests']} requests, "
              f"{r['frames_per_s']:.1f} frames/s")

    bench.run_parts({"first": part_first, "playback": part_playback, "memory": part_memory})

if __name__ == "__main__":
    main()
