"""Speech input: alignment accuracy and speed, recognised vs aligned labels, and
``vss synthesize --text`` end to end, against real time.

Known timings come from eSpeak NG itself: it reports every phoneme's start as a
sample position of the speech it generates (:func:`vss_core.speech.tts.spoken_phones`).
Its stops start at the burst, the closure before it being exact digital silence in
the previous phoneme; the aligner's model (TIMIT convention) puts a stop's closure
inside the stop.  Both references are scored: ``closure`` (stop onsets moved to the
start of their silent closure) and ``burst`` (eSpeak's raw events).

Boundary error = |onset difference| of every reference speech phone paired with an
aligned one (minimum edit distance pairing, :mod:`vss_core.speech.compare`).  The
obvious alternative is the dictionary timing of ``--no-tts`` (CMUdict phones, each
lasting its mean duration): given here with per-phone means taken from the test set
itself and stretched onto each sentence's true speech span, which is more than it can
know in use.

Prints the figures and writes ``bench/results/speech.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

RESULTS = Path(__file__).parent / "results" / "speech.json"
FIXED = ["The quick brown fox jumps over the lazy dog.",
         "She sells sea shells by the sea shore.",
         "Thank you for the warm welcome, my friends. Shall we begin?",
         "Please call Stella and ask her to bring these things with her from the store.",
         "Six spoons of fresh snow peas, five thick slabs of blue cheese.",
         "We also need a small plastic snake and a big toy frog for the kids.",
         "The birch canoe slid on the smooth planks.",
         "Glue the sheet to the dark blue background.",
         "It is easy to tell the depth of a well.",
         "I have 2 cats and 3 dogs in the garden."]
E2E_TEXT = ("The quick brown fox jumps over the lazy dog, then sleeps in the warm sun "
            "until the evening.")


def test_set(n_random: int, seed: int) -> list[str]:
    """FIXED plus sentences of 5-10 words drawn from the rig's word list."""
    from vss_core.rig.speech import rig_words

    rng = np.random.default_rng(seed)
    words = list(rig_words())
    out = list(FIXED)
    for _ in range(n_random):
        out.append(" ".join(rng.choice(words, rng.integers(5, 11))).capitalize() + ".")
    return out


def dictionary_timing(text: str, ref, means: dict):
    """Dictionary baseline: first pronunciations, test-set mean durations, stretched onto
    the reference's speech span."""
    from vss_core.capture.labels import PhoneIntervals
    from vss_core.capture.phones import SILENCE, inventory
    from vss_core.speech.text import Lexicon, normalise, words_of

    inv, lex = inventory(), Lexicon()
    phones = [inv.to_internal(a, "arpabet") for w in words_of(normalise(text))
              for a in lex.pronunciations(w)[0]]
    d = np.array([means.get(p, means["*"]) for p in phones])
    speech = [k for k, p in enumerate(ref.phone) if p != SILENCE]
    t0, t1 = ref.start[speech[0]], ref.end[speech[-1]]
    ends = t0 + np.cumsum(d) * (t1 - t0) / d.sum()
    starts = np.concatenate([[t0], ends[:-1]])
    return PhoneIntervals(start=starts, end=ends, phone=tuple(phones), label=tuple(phones))


def accuracy(sentences: list[str]) -> dict:
    from vss_core.capture.phones import SILENCE
    from vss_core.speech.align import align
    from vss_core.speech.audio import Audio
    from vss_core.speech.compare import onset_errors, phone_error_rate
    from vss_core.speech.recognise import recognise
    from vss_core.speech.tts import speak, spoken_phones

    os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})  # one core
    items, failures = [], []
    for text in sentences:
        s = speak(text)
        audio = Audio(samples=s.samples.astype(np.float32) / 32768.0, rate=s.rate,
                      channels=1, path=f"<{text[:30]}>")
        t0 = time.perf_counter()
        try:
            res = align(audio, text)
        except Exception as err:  # counted, never hidden
            failures.append({"text": text, "error": str(err)})
            continue
        wall = time.perf_counter() - t0
        t1 = time.perf_counter()
        rec = recognise(audio)
        rec_wall = time.perf_counter() - t1
        items.append({"text": text, "speech": s, "closure": spoken_phones(s),
                      "burst": spoken_phones(s, stop_onset="burst"), "aligned": res.phones,
                      "decode_s": res.seconds, "align_s": wall, "recognised": rec,
                      "recognise_s": rec_wall, "duration": s.duration})
    # per-phone mean durations of the whole test set (for the dictionary baseline)
    durs: dict = {}
    for it in items:
        ref = it["closure"]
        for p, a, b in zip(ref.phone, ref.start, ref.end):
            if p != SILENCE:
                durs.setdefault(p, []).append(b - a)
    means = {p: float(np.mean(v)) for p, v in durs.items()}
    means["*"] = float(np.mean([x for v in durs.values() for x in v]))

    def stats(errs):
        e = np.concatenate(errs) * 1000
        return {"boundaries": int(len(e)), "median_ms": float(np.median(e)),
                "p95_ms": float(np.percentile(e, 95)),
                "within_20ms": float(np.mean(e <= 20)), "mean_ms": float(np.mean(e))}

    n_ref = sum(sum(p != SILENCE for p in it["closure"].phone) for it in items)
    out = {"sentences": len(sentences), "aligned": len(items), "failures": failures,
           "reference_phones": int(n_ref),
           "audio_s": float(sum(it["duration"] for it in items))}
    for ref in ("closure", "burst"):
        out[f"aligned_vs_{ref}"] = stats([onset_errors(it[ref], it["aligned"]) for it in items])
        out[f"dictionary_vs_{ref}"] = stats([onset_errors(it[ref], dictionary_timing(
            it["text"], it[ref], means)) for it in items])
        out[f"recognised_vs_{ref}"] = stats([onset_errors(it[ref], it["recognised"])
                                             for it in items])
    out["recognised_vs_aligned"] = stats([onset_errors(it["aligned"], it["recognised"])
                                          for it in items])
    n = sum(len([p for p in it["aligned"].phone if p != SILENCE]) for it in items)
    out["per"] = {
        "aligned_vs_reference": float(np.sum([phone_error_rate(it["closure"], it["aligned"])
                                              * sum(p != SILENCE for p in it["closure"].phone)
                                              for it in items]) / n_ref),
        "recognised_vs_reference": float(np.sum([phone_error_rate(it["closure"],
                                                                  it["recognised"])
                                                 * sum(p != SILENCE
                                                       for p in it["closure"].phone)
                                                 for it in items]) / n_ref),
        "recognised_vs_aligned": float(np.sum([phone_error_rate(it["aligned"],
                                                                it["recognised"])
                                               * sum(p != SILENCE for p in it["aligned"].phone)
                                               for it in items]) / n),
    }
    audio_s = out["audio_s"]
    out["speed"] = {"one_core": True,
                    "decode_x_real_time": audio_s / sum(it["decode_s"] for it in items),
                    "align_call_x_real_time": audio_s / sum(it["align_s"] for it in items),
                    "recognise_x_real_time": audio_s / sum(it["recognise_s"] for it in items)}
    return out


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


def end_to_end(root: Path, repeat: int) -> dict:
    from vss_core.speech.text import normalise
    from vss_core.speech.tts import speak

    corpus = _corpus(root)
    vss = str(Path(sys.executable).parent / "vss")
    spoken = speak(" ".join(normalise(E2E_TEXT))).duration
    runs = {"tts": [], "no_tts": []}
    for _ in range(repeat):
        for kind, extra in (("tts", []), ("no_tts", ["--no-tts"])):
            out = root / f"synth-{kind}"
            t0 = time.perf_counter()
            res = subprocess.run([vss, "synthesize", "--corpus", str(corpus), "--text",
                                  E2E_TEXT, "--out", str(out), "--overwrite", *extra],
                                 capture_output=True, text=True)
            wall = time.perf_counter() - t0
            if res.returncode:
                raise RuntimeError(res.stdout + res.stderr)
            info = json.loads((out / "synthesis.json").read_text())
            runs[kind].append({"wall_s": wall, "output_s": info["n_frames"] / info["fps"]})
    med = {k: float(np.median([r["wall_s"] for r in v])) for k, v in runs.items()}
    return {"text": E2E_TEXT, "spoken_s": spoken, "runs": runs, "median_wall_s": med,
            "tts_x_real_time": spoken / med["tts"],
            "no_tts_output_s": runs["no_tts"][0]["output_s"],
            "tts_output_s": runs["tts"][0]["output_s"]}


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--random", type=int, default=40, help="random rig-word sentences")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--parts", default="accuracy,e2e")
    ap.add_argument("--root", type=Path, default=Path("/tmp/vss-bench/speech"))
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    results = json.loads(RESULTS.read_text()) if RESULTS.exists() else {}
    if "accuracy" in args.parts:
        acc = accuracy(test_set(args.random, args.seed))
        results["accuracy"] = acc
        print(f"test set: {acc['aligned']} of {acc['sentences']} sentences aligned, "
              f"{acc['audio_s']:.1f} s of eSpeak NG speech, {acc['reference_phones']} phones")
        for f in acc["failures"]:
            print(f"  alignment failed: {f['text']!r}: {f['error'][:120]}")
        for key in ("aligned_vs_closure", "aligned_vs_burst", "dictionary_vs_closure",
                    "dictionary_vs_burst", "recognised_vs_closure", "recognised_vs_aligned"):
            v = acc[key]
            print(f"  {key:22s} {v['boundaries']:5d} onsets: median {v['median_ms']:6.1f} ms, "
                  f"p95 {v['p95_ms']:6.1f} ms, within 20 ms {100 * v['within_20ms']:5.1f} %")
        print("  phone error rate: " + ", ".join(f"{k} {100 * v:.1f} %"
                                                 for k, v in acc["per"].items()))
        print("  speed, one core: " + ", ".join(f"{k} {v:.1f}x" for k, v in acc["speed"].items()
                                                if k != "one_core"))
    if "e2e" in args.parts:
        args.root.mkdir(parents=True, exist_ok=True)
        e2e = end_to_end(args.root, args.repeat)
        results["end_to_end"] = e2e
        print(f"vss synthesize --text (cold process, median of {args.repeat}): "
              f"{e2e['median_wall_s']['tts']:.2f} s for {e2e['spoken_s']:.2f} s of speech "
              f"= {e2e['tts_x_real_time']:.2f}x real time; --no-tts "
              f"{e2e['median_wall_s']['no_tts']:.2f} s ({e2e['no_tts_output_s']:.2f} s of "
              "output)")
    RESULTS.write_text(json.dumps(results, indent=1))
    print(f"wrote {RESULTS}")


if __name__ == "__main__":
    main()
