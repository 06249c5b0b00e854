"""The cold-process parts of ``bench/bench_speech.py``: the ``--text`` speech stage and
whole ``vss synthesize --text`` processes, today's code beside a baseline checkout, and
one cold alignment.

Today's code always runs from this checkout (``PYTHONPATH`` and cwd here, ``-P``), never
from whatever ``vss_core`` the interpreter has installed; a baseline runs the same way
from its own checkout (:func:`common.baseline_info` checks both first).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from bench_speech import E2E_TEXT

__all__ = ["tts_stage", "cold_align", "end_to_end", "HERE"]

_STAGE = ("import sys, time, tempfile\n"
          "t0 = time.perf_counter()\n"
          "from vss_core.speech.text import Lexicon\n"
          "from vss_core.synthesis.targets import _speech_target\n"
          "with tempfile.TemporaryDirectory() as d:\n"
          "    target, prov = _speech_target(None, None, Lexicon(), '--transcript', d, sys.argv[1])\n"
          "print('STAGE', time.perf_counter() - t0, len(target), prov['labels'])\n")


HERE = Path(__file__).resolve().parent.parent
"""This checkout: today's code runs from here (``PYTHONPATH``), never from whatever
``vss_core`` the interpreter has installed."""


def _stage(checkout: Path, text: str) -> dict:
    """A fresh process's ``--text`` speech stage (imports included): wall of the whole
    process and of the stage from its first import."""
    t0 = time.perf_counter()
    res = subprocess.run([sys.executable, "-P", "-c", _STAGE, text], capture_output=True,
                         text=True, env={**os.environ, "PYTHONPATH": str(checkout)},
                         cwd=str(checkout))
    wall = time.perf_counter() - t0
    if res.returncode:
        raise RuntimeError(res.stderr[-2000:])
    stage, n, labels = res.stdout.split("STAGE", 1)[1].split()
    return {"process_wall_s": wall, "stage_s": float(stage), "phones": int(n), "labels": labels}


def tts_stage(baseline: Path | None, repeat: int) -> dict:
    """Today's --text speech stage beside the baseline's, alternately, cold processes."""
    from common import baseline_info

    codes = {"now": HERE} | ({"baseline": baseline} if baseline else {})
    info = baseline_info(baseline) if baseline else None
    baseline_info(HERE)  # today's runs import this checkout's code
    runs: dict = {k: [] for k in codes}
    for _ in range(repeat):
        for name, code in codes.items():
            runs[name].append(_stage(code, E2E_TEXT))
    med = {k: {m: float(np.median([r[m] for r in v])) for m in ("process_wall_s", "stage_s")}
           for k, v in runs.items()}
    out = {"text": E2E_TEXT, "runs": runs, "median": med, "baseline": info,
           "labels": {k: v[0]["labels"] for k, v in runs.items()}}
    if baseline:
        out["speedup_stage"] = med["baseline"]["stage_s"] / med["now"]["stage_s"]
        out["speedup_process"] = med["baseline"]["process_wall_s"] / med["now"]["process_wall_s"]
    return out


def child_align(wav: str, text: str) -> dict:
    """A cold process's one alignment (imports and model loads included by the caller)."""
    from vss_core.speech.align import align

    t0 = time.perf_counter()
    res = align(wav, text)
    return {"align_call_s": time.perf_counter() - t0, "phones": len(res.phones.phone)}


def cold_align(root: Path) -> dict:
    """Wall time of a fresh Python process that aligns E2E_TEXT's speech once."""
    from common import timed_child

    from vss_core.speech.audio import write_wav
    from vss_core.speech.text import normalise
    from vss_core.speech.tts import speak_words

    s = speak_words(normalise(E2E_TEXT))
    wav = write_wav(root / "e2e.wav", s.samples, s.rate)
    runs = []
    for _ in range(3):
        r, wall, _ = timed_child("speech_cold:child_align", wav, E2E_TEXT)
        runs.append({"process_wall_s": wall, **r})
    med = float(np.median([r["process_wall_s"] for r in runs]))
    return {"audio_s": s.duration, "runs": runs, "median_process_wall_s": med,
            "process_x_real_time": s.duration / med}


def _corpus(root: Path) -> Path:
    """A demo-sized full-resolution rig corpus (4 sessions x 5 sentences), built once."""
    from vss_core.build import build
    from vss_core.corpus.ingest import ingest
    from vss_core.corpus.versions import current_version
    from vss_core.rig.capture import write_capture_set

    corpus = root / "corpus.zarr"
    if not corpus.exists() or current_version(corpus) is None:
        caps = root / "captures"
        if not caps.exists():
            write_capture_set(caps, n_sessions=4, sentences_per_session=5, seed=0)
        ingest(caps, corpus)
        build(corpus)
    return corpus


def _import_s(checkout: Path) -> float:
    """Seconds a fresh process takes to import ``vss_core.cli`` (what every command pays)."""
    res = subprocess.run([sys.executable, "-P", "-c", "import time; t = time.perf_counter(); "
                          "import vss_core.cli; print(time.perf_counter() - t)"],
                         capture_output=True, text=True, cwd=str(checkout),
                         env={**os.environ, "PYTHONPATH": str(checkout)})
    return float(res.stdout.strip().splitlines()[-1])


def end_to_end(root: Path, repeat: int, baseline: Path | None) -> dict:
    """Whole ``vss synthesize --text`` processes: all outputs, and without frames and
    preview; today's code and the baseline's, alternately."""
    from common import baseline_info, run_vss

    corpus = _corpus(root)
    baseline_info(HERE)  # today's runs import this checkout's code
    codes = {"now": HERE} | ({"baseline": baseline} if baseline else {})
    modes = {"all_outputs": [], "no_frames_no_preview": ["--no-frames", "--no-preview"]}
    runs: dict = {f"{c}/{m}": [] for c in codes for m in modes}
    parts: dict = {k: [] for k in runs}
    for _ in range(repeat):
        for m, extra in modes.items():
            for c, code in codes.items():
                out = root / f"synth-{c}-{m}"
                wall = run_vss(["synthesize", "--corpus", str(corpus), "--text", E2E_TEXT,
                                "--out", str(out), "--overwrite", *extra], code)
                runs[f"{c}/{m}"].append(wall)
                info = json.loads((out / "synthesis.json").read_text())
                sec = info["seconds"]
                parts[f"{c}/{m}"].append({
                    "whole_process_s": wall, "imports_s": _import_s(code),
                    "speech_s": info["target_info"].get("seconds"), "plan_s": sec["plan"],
                    "frames_and_preview_s": sec.get("frames", 0.0)})
    info = json.loads((root / "synth-now-all_outputs" / "synthesis.json").read_text())
    med = {k: float(np.median(v)) for k, v in runs.items()}
    breakdown = {k: {f: float(np.median([r[f] for r in v])) if v[0][f] is not None else None
                     for f in v[0]} for k, v in parts.items()}
    out = {"text": E2E_TEXT, "output_s": info["n_frames"] / info["fps"], "runs": runs,
           "median_wall_s": med, "breakdown_median": breakdown,
           "baseline": baseline_info(baseline) if baseline else None}
    if baseline:
        out["speedup"] = {m: med[f"baseline/{m}"] / med[f"now/{m}"] for m in modes}
    return out


