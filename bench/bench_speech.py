"""Speech input: alignment accuracy and speed, transcript-mismatch detection,
recognised vs aligned labels, and ``vss synthesize --text`` end to end.

Known timings come from eSpeak NG itself: it reports every phoneme's start as a
sample position of the speech it generates (:func:`vss_core.speech.tts.spoken_phones`).
Three references are scored:

* ``closure`` -- eSpeak's events, with each stop's onset moved to the start of the
  digital silence of its closure (eSpeak reports a stop at its burst; the aligner's
  model, TIMIT convention, puts the closure inside the stop);
* ``burst`` -- eSpeak's raw events;
* ``exact`` -- the ``closure`` onsets where eSpeak's synthesis itself changes segment
  (:func:`vss_core.speech.tts.exact_onsets`): leaving out a vowel after a liquid or
  nasal (eSpeak synthesises the start of that vowel before it reports it), a liquid
  after a vowel (synthesised as the ending of that vowel) and the second half of a
  phoneme split in two (an equal-halves guess).

Boundary error = |onset difference| of every reference speech phone paired with an
aligned one (minimum edit distance pairing, :mod:`vss_core.speech.compare`).

Two sentence sets, never mixed: the *development* set (``DEV_FIXED`` and random
rig-word sentences with seed 1, a comma in some) is the one every setting of the
aligner was chosen on, including the word test's threshold; the *test* set
(``FIXED`` and random rig-word sentences with seed 0) is held out and gives the
headline figures.  Each is aligned with today's settings and with the first release's
(:data:`vss_core.speech.align.FIRST_RELEASE`), side by side.  The obvious alternative
to alignment is the dictionary timing of ``--no-tts`` (CMUdict phones, each lasting
its mean duration): given here with per-phone means taken from the test set itself and
stretched onto each sentence's true speech span, which is more than it can know in use.

Mismatch detection: every sentence's audio is aligned to its own transcript and to
four wrong ones (one word substituted, one spoken word missing from the transcript,
one extra word in it, another sentence's transcript); the false-reject rate is the
share of correct transcripts refused, the false-accept rate the share of wrong ones
accepted.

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
DEV_FIXED = ["The boy was there when the sun rose.", "A rod is used to catch pink salmon.",
             "The source of the huge river is the clear spring.",
             "Kick the ball straight and follow through.",
             "Help the woman get back to her feet.", "A pot of tea helps to pass the evening.",
             "Smoky fires lack flame and heat.", "The soft cushion broke the man's fall.",
             "When the sun rose, the boy was there.", "Yes, we can go now, but take the map.",
             "The salt breeze came across from the sea.", "The girl at the booth sold 50 bonds."]
E2E_TEXT = ("The quick brown fox jumps over the lazy dog, then sleeps in the warm sun "
            "until the evening.")
MISMATCHES = ("substituted", "missing", "extra", "other")


def test_set(n_random: int, seed: int) -> list[str]:
    """FIXED plus sentences of 5-10 words drawn from the rig's word list."""
    from vss_core.rig.speech import rig_words

    rng = np.random.default_rng(seed)
    words = list(rig_words())
    out = list(FIXED)
    for _ in range(n_random):
        out.append(" ".join(rng.choice(words, rng.integers(5, 11))).capitalize() + ".")
    return out


def dev_set(n_random: int, seed: int) -> list[str]:
    """DEV_FIXED plus sentences of 5-10 rig words, 40 % of them with a comma."""
    from vss_core.rig.speech import rig_words

    rng = np.random.default_rng(seed)
    words = list(rig_words())
    out = list(DEV_FIXED)
    for _ in range(n_random):
        w = list(rng.choice(words, rng.integers(5, 11)))
        if rng.random() < 0.4:
            k = int(rng.integers(1, len(w) - 1))
            w[k] = w[k] + ","
        out.append(" ".join(w).capitalize() + ".")
    return out


def mismatched(text: str, kind: str, others: list[str], rng) -> str:
    """A wrong transcript of ``text``'s audio (``kind`` of :data:`MISMATCHES`)."""
    from vss_core.rig.speech import rig_words

    words = text.rstrip(".").replace(",", "").split()
    k = int(rng.integers(len(words)))
    vocab = [w for w in rig_words() if w.lower() != words[k].lower()]
    if kind == "substituted":
        words[k] = str(rng.choice(vocab))
    elif kind == "missing":
        del words[k]
    elif kind == "extra":
        words.insert(k, str(rng.choice(vocab)))
    else:
        return others[int(rng.integers(len(others)))]
    return " ".join(words) + "."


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


def _audio(speech, name: str):
    from vss_core.speech.audio import Audio

    return Audio(samples=speech.samples.astype(np.float32) / 32768.0, rate=speech.rate,
                 channels=1, path=name)


def _stats(deltas) -> dict:
    e = np.abs(np.concatenate(deltas)) * 1000 if len(deltas) else np.zeros(0)
    if not len(e):
        return {"boundaries": 0}
    return {"boundaries": int(len(e)), "median_ms": float(np.median(e)),
            "p95_ms": float(np.percentile(e, 95)), "within_20ms": float(np.mean(e <= 20)),
            "mean_ms": float(np.mean(e))}


def _classes(deltas_by_pair) -> list[dict]:
    """Where the misses (> 20 ms) are: by reference (previous, this) phone class."""
    out = []
    for (a, b), v in deltas_by_pair.items():
        v = np.array(v) * 1000
        out.append({"from": a, "to": b, "boundaries": int(len(v)),
                    "misses": int(np.sum(np.abs(v) > 20)),
                    "median_signed_ms": float(np.median(v)),
                    "within_20ms": float(np.mean(np.abs(v) <= 20))})
    return sorted(out, key=lambda r: -r["misses"])


def _phone_class(sym: str) -> str:
    from vss_core.capture.phones import SILENCE, inventory

    if sym == SILENCE:
        return "silence"
    a = inventory().to_arpabet(sym)
    for name, members in (("stop", "P B T D K G CH JH"), ("fricative", "F V TH DH S Z SH ZH HH"),
                          ("nasal", "M N NG"), ("liquid/glide", "L R W Y")):
        if a in members.split():
            return name
    return "vowel"


def align_set(sentences: list[str], params) -> dict:
    """Align every sentence's eSpeak NG speech; score against the three references."""
    from vss_core.speech.align import align
    from vss_core.speech.compare import paired_onsets
    from vss_core.speech.tts import exact_onsets, speak, spoken_phones

    items, failures = [], []
    deltas = {"closure": [], "burst": [], "exact": []}
    by_pair: dict = {}
    for text in sentences:
        s = speak(text)
        audio = _audio(s, f"<{text[:30]}>")
        w0, c0 = time.perf_counter(), time.process_time()
        try:
            res = align(audio, text, params=params)
        except Exception as err:  # counted, never hidden
            failures.append({"text": text, "error": str(err)})
            continue
        wall, cpu = time.perf_counter() - w0, time.process_time() - c0
        closure = spoken_phones(s)
        idx, d = paired_onsets(closure, res.phones)
        deltas["closure"].append(d)
        deltas["exact"].append(d[exact_onsets(s)[idx]])
        deltas["burst"].append(paired_onsets(spoken_phones(s, stop_onset="burst"),
                                             res.phones)[1])
        for k, dk in zip(idx, d):
            key = (_phone_class(closure.phone[k - 1]) if k else "silence",
                   _phone_class(closure.phone[k]))
            by_pair.setdefault(key, []).append(float(dk))
        items.append({"text": text, "speech": s, "closure": closure, "aligned": res,
                      "wall_s": wall, "cpu_s": cpu, "duration": s.duration})
    audio_s = float(sum(it["duration"] for it in items))
    out = {"sentences": len(sentences), "aligned": len(items), "failures": failures,
           "audio_s": audio_s, "params": params.to_dict(),
           "reference_phones": int(sum(sum(p != "sil" for p in it["closure"].phone)
                                       for it in items)),
           "misses_by_class": _classes(by_pair)[:10]}
    for ref, v in deltas.items():
        out[f"vs_{ref}"] = _stats(v)
    out["speed"] = {
        "first_call_wall_s": items[0]["wall_s"] if items else None,
        "decode_x_real_time": audio_s / sum(it["aligned"].seconds for it in items[1:])
        if len(items) > 1 else None,
        "align_call_x_real_time_wall": audio_s / sum(it["wall_s"] for it in items),
        "align_call_x_real_time_cpu": audio_s / sum(it["cpu_s"] for it in items),
        "align_call_x_real_time_wall_after_first": (audio_s - items[0]["duration"]) / sum(
            it["wall_s"] for it in items[1:]) if len(items) > 1 else None}
    out["_items"] = items
    return out


def accuracy(dev: list[str], test: list[str]) -> dict:
    from vss_core.capture.phones import SILENCE
    from vss_core.speech.align import FIRST_RELEASE, AlignerParams
    from vss_core.speech.compare import onset_errors, phone_error_rate
    from vss_core.speech.recognise import recognise

    os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})  # one core
    out = {}
    for set_name, sentences in (("development", dev), ("test", test)):
        for label, params in (("first_release", FIRST_RELEASE), ("now", AlignerParams())):
            out[f"{set_name}_{label}"] = align_set(sentences, params)
    items = out["test_now"]["_items"]
    for it in items:
        t0 = time.perf_counter()
        it["recognised"] = recognise(_audio(it["speech"], "rec"))
        it["recognise_s"] = time.perf_counter() - t0
    durs: dict = {}
    for it in items:
        ref = it["closure"]
        for p, a, b in zip(ref.phone, ref.start, ref.end):
            if p != SILENCE:
                durs.setdefault(p, []).append(b - a)
    means = {p: float(np.mean(v)) for p, v in durs.items()}
    means["*"] = float(np.mean([x for v in durs.values() for x in v]))
    out["dictionary_vs_closure"] = _stats([onset_errors(it["closure"], dictionary_timing(
        it["text"], it["closure"], means)) for it in items])
    out["recognised_vs_closure"] = _stats([onset_errors(it["closure"], it["recognised"])
                                           for it in items])
    out["recognised_vs_aligned"] = _stats([onset_errors(it["aligned"].phones,
                                                        it["recognised"]) for it in items])

    def per(pairs):
        n = sum(sum(p != SILENCE for p in ref.phone) for ref, _ in pairs)
        return float(sum(phone_error_rate(ref, hyp) * sum(p != SILENCE for p in ref.phone)
                         for ref, hyp in pairs) / n)

    out["per"] = {
        "aligned_vs_reference": per([(it["closure"], it["aligned"].phones) for it in items]),
        "recognised_vs_reference": per([(it["closure"], it["recognised"]) for it in items]),
        "recognised_vs_aligned": per([(it["aligned"].phones, it["recognised"])
                                      for it in items])}
    audio_s = float(sum(it["duration"] for it in items))
    out["recognise_x_real_time"] = audio_s / sum(it["recognise_s"] for it in items)
    for v in out.values():
        if isinstance(v, dict):
            v.pop("_items", None)
    return out


def mismatch(dev: list[str], test: list[str], seed: int) -> dict:
    """False rejects of correct transcripts and false accepts of wrong ones."""
    from vss_core.errors import AlignmentError
    from vss_core.speech.align import FIRST_RELEASE, AlignerParams, align
    from vss_core.speech.tts import speak
    from vss_core.speech.verify import word_deficits

    os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
    out: dict = {}
    # development: the statistic of correct transcripts (where the threshold comes from)
    collect = AlignerParams(max_word_deficit=1e4)
    worst = []
    for text in dev:
        res = align(_audio(speak(text), "dev"), text, params=collect)
        worst.append(float(word_deficits(res.word_fit).min()))
    w = np.array(worst)
    out["development_correct_worst_word_deficit"] = {
        "mean": float(w.mean()), "sd": float(w.std()), "worst": float(w.min()),
        "mean_minus_4sd": float(w.mean() - 4 * w.std()), "sentences": len(w)}
    configs = {"first_release": FIRST_RELEASE,
               "now_without_word_test": AlignerParams(verify=False), "now": AlignerParams()}
    rng = np.random.default_rng(seed)
    cases = []
    for text in test:
        others = [t for t in test if t != text]
        cases.append((text, "correct", text))
        cases += [(text, kind, mismatched(text, kind, others, rng)) for kind in MISMATCHES]
    for name, params in configs.items():
        refused: dict = {}
        examples = []
        for text, kind, transcript in cases:
            try:
                align(_audio(speak(text), "<audio>"), transcript, params=params)
                ok = False
            except AlignmentError as err:
                ok = True
                if kind == "correct":
                    examples.append({"text": text, "error": str(err)})
            refused.setdefault(kind, []).append(ok)
        out[name] = {"false_reject": float(np.mean(refused["correct"])),
                     "false_accept": {k: float(1 - np.mean(refused[k])) for k in MISMATCHES},
                     "false_accept_all_wrong": float(1 - np.mean(
                         [x for k in MISMATCHES for x in refused[k]])),
                     "pairs": len(cases), "false_reject_examples": examples}
    return out


def child_align(wav: str, text: str) -> dict:
    """A cold process's one alignment (imports and model loads included by the caller)."""
    from vss_core.speech.align import align

    t0 = time.perf_counter()
    res = align(wav, text)
    return {"align_call_s": time.perf_counter() - t0, "phones": len(res.phones.phone)}


def cold_align(root: Path) -> dict:
    """Wall time of a fresh Python process that aligns E2E_TEXT's speech once."""
    from common import child

    from vss_core.speech.audio import write_wav
    from vss_core.speech.text import normalise
    from vss_core.speech.tts import speak

    s = speak(" ".join(normalise(E2E_TEXT)))
    wav = write_wav(root / "e2e.wav", s.samples, s.rate)
    runs = []
    for _ in range(3):
        t0 = time.perf_counter()
        r = child("bench_speech:child_align", wav, E2E_TEXT)
        runs.append({"process_wall_s": time.perf_counter() - t0, **r})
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


def _print_accuracy(acc: dict) -> None:
    for key in ("development_first_release", "development_now", "test_first_release",
                "test_now"):
        a = acc[key]
        print(f"{key}: {a['aligned']} of {a['sentences']} sentences aligned, "
              f"{a['audio_s']:.1f} s of eSpeak NG speech, {a['reference_phones']} phones")
        for f in a["failures"]:
            print(f"  alignment failed: {f['text']!r}: {f['error'][:160]}")
        for ref in ("closure", "burst", "exact"):
            v = a[f"vs_{ref}"]
            print(f"  vs {ref:8s} {v['boundaries']:5d} onsets: median {v['median_ms']:5.1f} ms,"
                  f" p95 {v['p95_ms']:6.1f} ms, within 20 ms {100 * v['within_20ms']:5.1f} %")
        sp = a["speed"]
        print(f"  speed, one core: whole align() {sp['align_call_x_real_time_cpu']:.1f}x real "
              f"time in CPU time, {sp['align_call_x_real_time_wall']:.1f}x in wall time "
              f"(first call of the set {sp['first_call_wall_s']:.2f} s; after it "
              f"{sp['align_call_x_real_time_wall_after_first']:.1f}x wall)")
    print("  test, where the misses are (now, closure reference): " + "; ".join(
        f"{c['from']}->{c['to']} {c['misses']}/{c['boundaries']}"
        for c in acc["test_now"]["misses_by_class"][:6]))
    for key in ("dictionary_vs_closure", "recognised_vs_closure", "recognised_vs_aligned"):
        v = acc[key]
        print(f"  {key:22s} {v['boundaries']:5d} onsets: median {v['median_ms']:6.1f} ms, "
              f"p95 {v['p95_ms']:6.1f} ms, within 20 ms {100 * v['within_20ms']:5.1f} %")
    print("  phone error rate: " + ", ".join(f"{k} {100 * v:.1f} %"
                                             for k, v in acc["per"].items()))
    print(f"  recognition speed, one core: {acc['recognise_x_real_time']:.1f}x real time")


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--random", type=int, default=40, help="random rig-word sentences per set")
    ap.add_argument("--seed", type=int, default=0, help="test set seed")
    ap.add_argument("--dev-seed", type=int, default=1, help="development set seed")
    ap.add_argument("--parts", default="accuracy,mismatch,cold,e2e")
    ap.add_argument("--root", type=Path, default=Path("/tmp/vss-bench/speech"))
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    results = json.loads(RESULTS.read_text()) if RESULTS.exists() else {}
    dev, test = dev_set(args.random, args.dev_seed), test_set(args.random, args.seed)
    args.root.mkdir(parents=True, exist_ok=True)
    results["load_average_at_start"] = os.getloadavg()
    if "accuracy" in args.parts:
        results["accuracy"] = accuracy(dev, test)
        _print_accuracy(results["accuracy"])
    if "mismatch" in args.parts:
        mm = mismatch(dev, test, args.seed)
        results["mismatch"] = mm
        d = mm["development_correct_worst_word_deficit"]
        print(f"development, correct transcripts' worst word deficit: mean {d['mean']:.1f}, "
              f"sd {d['sd']:.1f}, worst {d['worst']:.1f} (mean - 4 sd = "
              f"{d['mean_minus_4sd']:.1f})")
        for name in ("first_release", "now_without_word_test", "now"):
            v = mm[name]
            print(f"  {name:22s} false reject {100 * v['false_reject']:5.1f} %, false accept "
                  + ", ".join(f"{k} {100 * x:.0f} %" for k, x in v["false_accept"].items())
                  + f" (all wrong {100 * v['false_accept_all_wrong']:.0f} %)")
            for ex in v["false_reject_examples"]:
                print(f"    refused correct: {ex['text']!r}: {ex['error'][-200:]}")
    if "cold" in args.parts:
        c = cold_align(args.root)
        results["cold_align"] = c
        print(f"cold process (python start, imports, model loads, one align() of "
              f"{c['audio_s']:.2f} s): median {c['median_process_wall_s']:.2f} s = "
              f"{c['process_x_real_time']:.2f}x real time (align() itself "
              f"{np.median([r['align_call_s'] for r in c['runs']]):.2f} s)")
    if "e2e" in args.parts:
        e2e = end_to_end(args.root, args.repeat)
        results["end_to_end"] = e2e
        print(f"vss synthesize --text (cold process, median of {args.repeat}): "
              f"{e2e['median_wall_s']['tts']:.2f} s for {e2e['spoken_s']:.2f} s of speech "
              f"= {e2e['tts_x_real_time']:.2f}x real time; --no-tts "
              f"{e2e['median_wall_s']['no_tts']:.2f} s ({e2e['no_tts_output_s']:.2f} s of "
              "output)")
    results["load_average_at_end"] = os.getloadavg()
    RESULTS.write_text(json.dumps(results, indent=1))
    print(f"wrote {RESULTS}")


if __name__ == "__main__":
    main()
