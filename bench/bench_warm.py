"""Warm synthesis: the viewer's "Say:" (``vss view --corpus``) against a cold ``vss synthesize``.

Ours: one ``vss view --corpus CORPUS`` process, started as a user starts it (a cold
CLI); it loads the version's planner once, in the background, and every "Say:" is a
``POST /api/say`` to it.  The obvious alternative, in the same run on the same
corpus and sentence: a fresh ``vss synthesize --text ... --no-preview`` process per
utterance (whole process, from outside).  Figures:

* **startup**: seconds until the viewer prints its URL, and until "Say:" is ready
  (planner loaded, warm-up done), from the process start;
* **plan** (selection + timing) of a ~5-second sentence in the warm server: the
  server's own in-process clock (``say.seconds.plan``) over ``--requests`` requests
  after the first; with speech (eSpeak NG + alignment) and with dictionary durations;
* **text -> target** (``say.seconds.target``): TTS + alignment, and dictionary;
* **whole request**: wall time of ``POST /api/say`` seen by the client (HTTP, JSON, the
  first frame encoded for the pivot), and the server's own ``say.seconds.request``;
* **first frame on screen after pressing Say**: headless Chromium (Debian's, software
  WebGL), the page's own clock from the click to the animation frame after the new
  clip's first frame was drawn (as ``bench_viewer.py`` measures a page's first frame);
* **cold process**: ``vss synthesize --text S --no-preview`` (EXR frames, manifest),
  with speech and with ``--no-tts``, whole process wall time; ratios cold / warm.

Prints the figures and writes ``bench/results/warm.json`` (one entry per corpus).  The
machine's load average is recorded with each part (the machine may be shared).
"""

from __future__ import annotations

import json
import os
import shutil
import statistics
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_viewer import Viewer  # noqa: E402
from common import Bench, run_vss_output  # noqa: E402

SENTENCE = "The quick brown fox jumps over the lazy dog, then sleeps in the warm afternoon sun."


def post(url: str, obj: dict) -> tuple[float, dict]:
    """(client wall seconds, answer) of a POST /api/say."""
    req = urllib.request.Request(url + "api/say", data=json.dumps(obj).encode(), method="POST",
                                 headers={"Content-Type": "application/json"})
    t0 = time.perf_counter()
    with urllib.request.urlopen(req, timeout=300) as r:
        body = json.loads(r.read())
    return time.perf_counter() - t0, body


def wait_ready(viewer: Viewer, timeout: float = 600) -> float:
    """Seconds from the viewer's process start until its "Say:" is loaded."""
    while True:
        info = json.loads(urllib.request.urlopen(viewer.url + "api/info").read())
        if info["say"].get("ready"):
            return time.perf_counter() - viewer.t0
        if time.perf_counter() - viewer.t0 > timeout:
            raise RuntimeError(f"'Say:' not ready after {timeout} s")
        time.sleep(0.05)


def _stats(xs) -> dict:
    return {"median": statistics.median(xs), "min": min(xs), "max": max(xs), "n": len(xs),
            "all": xs}


def warm(corpus: Path, requests: int, text: str) -> dict:
    """Startup, then ``requests`` + 1 requests with speech and without."""
    out = {}
    with Viewer("--corpus", corpus) as v:
        out["startup_url_s"] = v.startup_s
        out["startup_ready_s"] = wait_ready(v)
        out["server_rss_ready_mib"] = v.rss_mib()
        out["load_avg_1min_before"] = os.getloadavg()[0]
        for tts in (True, False):
            runs = []
            for _ in range(requests + 1):
                wall, clip = post(v.url, {"text": text, "tts": tts})
                runs.append({"client_s": wall, "n_frames": clip["n_frames"],
                             "seconds": clip["say"]["seconds"]})
            after = runs[1:]
            out["tts" if tts else "dictionary"] = {
                "first": runs[0], "n_frames": after[-1]["n_frames"],
                "utterance_s": after[-1]["n_frames"] / clip["fps"],
                "plan_s": _stats([r["seconds"]["plan"] for r in after]),
                "target_s": _stats([r["seconds"]["target"] for r in after]),
                "request_server_s": _stats([r["seconds"]["request"] for r in after]),
                "request_client_s": _stats([r["client_s"] for r in after])}
        out["server_rss_after_mib"] = v.rss_mib()
        out["load_avg_1min_after"] = os.getloadavg()[0]
    return out


def first_frame(corpus: Path, trials: int, text: str) -> dict:
    """Click "Say" ``trials`` times in one page of a warm viewer (speech on)."""
    from vss_core.viewer.headless import browser_page, errors

    with Viewer("--corpus", corpus) as v, browser_page(960, 720) as (page, msgs):
        wait_ready(v)
        page.goto(v.url + "?size=480x480")
        page.wait_for_function("['ready', 'error'].includes(document.body.dataset.state)",
                               timeout=60_000)
        page.fill("#say-text", text)
        load0 = os.getloadavg()[0]
        logs = []
        for k in range(trials + 1):
            page.click("#say-go")
            page.wait_for_function(f"window.vss.sayLog.length === {k + 1} && "
                                   f"window.vss.sayLog[{k}].firstFrame !== null",
                                   timeout=120_000)
            logs.append(page.evaluate(f"window.vss.sayLog[{k}]"))
            page.wait_for_function("document.body.dataset.say === 'done'", timeout=60_000)
            page.click("#play")  # pause before the next
        if errors(msgs):
            raise RuntimeError(f"console errors: {errors(msgs)}")
    after = logs[1:]
    return {"trials": trials,
            "first_frame_after_say_ms": _stats([e["firstFrame"] - e["pressed"] for e in after]),
            "answer_after_say_ms": _stats([e["answered"] - e["pressed"] for e in after]),
            "first_trial_ms": logs[0]["firstFrame"] - logs[0]["pressed"],
            "load_avg_1min_before": load0, "load_avg_1min_after": os.getloadavg()[0]}


def cold(corpus: Path, repeat: int, text: str) -> dict:
    """``vss synthesize --text`` as a fresh process, whole process wall time."""
    out = {}
    work = Path(tempfile.mkdtemp(prefix="vss-bench-warm-"))
    try:
        for tts in (True, False):
            times = []
            for _ in range(repeat):
                wall, stdout = run_vss_output(
                    ["synthesize", "--corpus", str(corpus), "--out", str(work / "out"),
                     "--text", text, "--no-preview", "--overwrite"] + ([] if tts else
                                                                        ["--no-tts"]))
                times.append(wall)
            out["tts" if tts else "dictionary"] = {"whole_process_s": _stats(times),
                                                   "last_stdout": stdout[-600:]}
        out["load_avg_1min"] = os.getloadavg()[0]
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return out


def main(argv=None):
    bench = Bench(__doc__, "warm.json", parts="warm,first,cold", indent=1, stamp=False)
    bench.add("corpora", nargs="+", type=Path, help="built corpora to measure on")
    bench.add("--requests", type=int, default=12, help="requests after the first")
    bench.add("--trials", type=int, default=5, help="Say clicks after the first")
    bench.add("--repeat", type=int, default=3, help="cold processes per mode")
    bench.add("--text", default=SENTENCE)
    a = bench.parse(argv)
    parts, res = bench.parts, bench.results
    for corpus in a.corpora:
        from vss_core.corpus.versions import current_version, version_attrs

        snap = version_attrs(corpus, current_version(corpus))
        r = res.setdefault(corpus.name, {})
        r.update({"corpus": str(corpus), "frames": snap["n_frames"],
                  "depth_shape": snap["depth_shape"], "texture_shape": snap["texture_shape"],
                  "text": a.text} | bench.provenance())
        name = f"{corpus.name} ({snap['n_frames']} frames, depth {snap['depth_shape']})"
        if "warm" in parts:
            w = r["warm"] = warm(corpus, a.requests, a.text)
            print(f"{name}: vss view --corpus: URL after {w['startup_url_s']:.1f} s, 'Say:' "
                  f"ready after {w['startup_ready_s']:.1f} s (whole process), RSS "
                  f"{w['server_rss_ready_mib']:.0f} MiB")
            for mode in ("tts", "dictionary"):
                m = w[mode]
                print(f"  {mode:10s} {m['utterance_s']:.2f} s utterance ({m['n_frames']} frames): "
                      f"plan median {1000 * m['plan_s']['median']:.1f} ms (max "
                      f"{1000 * m['plan_s']['max']:.1f}, n={m['plan_s']['n']}, in-process); "
                      f"text -> target {1000 * m['target_s']['median']:.0f} ms; whole request "
                      f"{1000 * m['request_client_s']['median']:.0f} ms (client), "
                      f"{1000 * m['request_server_s']['median']:.0f} ms (server); first "
                      f"request {1000 * m['first']['client_s']:.0f} ms")
            print(f"  load average {w['load_avg_1min_before']:.1f} -> "
                  f"{w['load_avg_1min_after']:.1f}")
        if "first" in parts:
            f = r["first_frame"] = first_frame(corpus, a.trials, a.text)
            print(f"  first frame on screen after pressing Say: median "
                  f"{f['first_frame_after_say_ms']['median']:.0f} ms (max "
                  f"{f['first_frame_after_say_ms']['max']:.0f}, n={a.trials}; answer "
                  f"{f['answer_after_say_ms']['median']:.0f} ms); load average "
                  f"{f['load_avg_1min_before']:.1f} -> {f['load_avg_1min_after']:.1f}")
        if "cold" in parts:
            c = r["cold"] = cold(corpus, a.repeat, a.text)
            for mode in ("tts", "dictionary"):
                t = c[mode]["whole_process_s"]["median"]
                line = f"  cold vss synthesize --text{'' if mode == 'tts' else ' --no-tts'} " \
                       f"--no-preview: {t:.2f} s whole process (median of {a.repeat})"
                if "warm" in r:
                    warm_s = r["warm"][mode]["request_client_s"]["median"]
                    r["cold"][mode]["ratio_cold_vs_warm_request"] = t / warm_s
                    line += f" = {t / warm_s:.1f}x the warm request"
                print(line)
        bench.save()  # each corpus as it is done
    print(f"results: {bench.out}")


if __name__ == "__main__":
    main()
