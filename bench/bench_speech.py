"""Speech input on two voices: alignment accuracy and bias, recognition from audio
alone, transcript-mismatch detection, the ``--text`` speech stage, and ``vss synthesize
--text`` end to end.

Two synthetic voices give speech with known phone timings:

* **eSpeak NG** (the voice of ``vss synthesize --text``; every aligner setting was
  chosen on it): every phoneme's start is an event at a sample position
  (:func:`vss_core.speech.tts.spoken_phones`).  Three references: ``closure`` (each
  stop's onset moved to the start of the digital silence of its closure: the
  aligner's model, TIMIT convention, puts the closure inside the stop), ``burst``
  (the raw events) and ``exact`` (the ``closure`` onsets where eSpeak's synthesis
  itself changes segment, :func:`vss_core.speech.tts.exact_onsets`).
* **Festival kal_diphone** (:mod:`vss_core.speech.festival`), which nobody tuned
  anything on: the truth is its ``Segment`` relation (``segments``).

Boundary error = onset difference (aligned - truth) of every reference speech phone
paired with an aligned one (minimum edit distance pairing,
:mod:`vss_core.speech.compare`); the signed mean is the bias.

Two sentence sets, never mixed: the *development* set (``DEV_FIXED`` and random
rig-word sentences with seed 1, a comma in some), on which every setting was chosen
(eSpeak NG only), and the held-out *test* set (``FIXED`` and random rig-word sentences
with seed 0) that gives the headline figures.  Alignment runs with today's settings and
the first release's (:data:`vss_core.speech.align.FIRST_RELEASE`), side by side.

Recognition (audio alone): pocketsphinx word decoding + forced alignment of the words
(:func:`vss_core.speech.recognise.recognise_words`, today) beside the phone loop
(:func:`vss_core.speech.recognise.recognise`, the previous way): phone error rate
against the truth, word error rate against the words said.

Mismatch detection, on each voice: every test sentence's audio aligned to its own
transcript and to four wrong ones (one word substituted, one spoken word missing, one
extra word, another sentence's transcript).

Speech stage of ``--text`` (``--parts tts``): a fresh process imports and makes the
target of ``E2E_TEXT``, today's code (eSpeak NG's own events) beside ``--baseline DIR``
(a checkout of the previous code: eSpeak NG speech re-aligned by pocketsphinx), run
alternately; ``--parts e2e`` times whole ``vss synthesize --text`` processes of both.

Prints the figures and writes ``bench/results/speech.json``.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np
from common import Bench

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


VOICES = ("espeak", "festival")


def _audio(samples, rate, name: str):
    from vss_core.speech.audio import Audio

    return Audio(samples=np.asarray(samples).astype(np.float32) / 32768.0, rate=rate,
                 channels=1, path=name)


def _spoken_text(text: str) -> str:
    """The normalised words of ``text``, punctuation kept on the word before it."""
    from vss_core.speech.text import PAUSES, normalise

    out = ""
    for tok in normalise(text):
        out += tok if tok in PAUSES else (" " if out else "") + tok
    return out


def voice_items(voice: str, sentences: list[str]) -> list[dict]:
    """Each sentence spoken by ``voice``, with its references (the first is the main one).

    eSpeak NG speaks the normaliser's words (as ``vss synthesize --text`` does);
    Festival speaks the same words."""
    items = []
    if voice == "espeak":
        from vss_core.speech.text import normalise
        from vss_core.speech.tts import exact_onsets, speak_words, spoken_phones

        for text in sentences:
            s = speak_words(normalise(text))
            closure = spoken_phones(s)
            items.append({"text": text, "audio": _audio(s.samples, s.rate, "espeak"),
                          "duration": s.duration, "exact": exact_onsets(s),
                          "refs": {"closure": closure,
                                   "burst": spoken_phones(s, stop_onset="burst")}})
    else:
        from vss_core.speech.festival import festival_speak

        for text, v in zip(sentences, festival_speak([_spoken_text(t) for t in sentences])):
            items.append({"text": text, "audio": _audio(v.samples, v.rate, "festival"),
                          "duration": v.duration, "exact": None,
                          "refs": {"segments": v.phones}})
    return items


def _stats(deltas) -> dict:
    d = np.concatenate(deltas) * 1000 if len(deltas) else np.zeros(0)
    e = np.abs(d)
    if not len(e):
        return {"boundaries": 0}
    return {"boundaries": int(len(e)), "median_ms": float(np.median(e)),
            "p95_ms": float(np.percentile(e, 95)), "within_20ms": float(np.mean(e <= 20)),
            "within_40ms": float(np.mean(e <= 40)), "mean_ms": float(np.mean(e)),
            "bias_ms": float(np.mean(d)), "median_signed_ms": float(np.median(d))}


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


def align_set(items: list[dict], params) -> dict:
    """Align every item's speech to its text; score against each reference."""
    from vss_core.speech.align import align
    from vss_core.speech.compare import paired_onsets

    done, failures, by_pair = [], [], {}
    deltas: dict = {name: [] for name in items[0]["refs"]}
    if items[0]["exact"] is not None:
        deltas["exact"] = []
    for it in items:
        w0, c0 = time.perf_counter(), time.process_time()
        try:
            res = align(it["audio"], it["text"], params=params)
        except Exception as err:  # counted, never hidden
            failures.append({"text": it["text"], "error": str(err)})
            continue
        wall, cpu = time.perf_counter() - w0, time.process_time() - c0
        main = next(iter(it["refs"].values()))
        for name, ref in it["refs"].items():
            idx, d = paired_onsets(ref, res.phones)
            deltas[name].append(d)
            if ref is main:
                if it["exact"] is not None:
                    deltas["exact"].append(d[it["exact"][idx]])
                for k, dk in zip(idx, d):
                    key = (_phone_class(ref.phone[k - 1]) if k else "silence",
                           _phone_class(ref.phone[k]))
                    by_pair.setdefault(key, []).append(float(dk))
        done.append({**it, "aligned": res, "wall_s": wall, "cpu_s": cpu})
    audio_s = float(sum(it["duration"] for it in done))
    out = {"sentences": len(items), "aligned": len(done), "failures": failures,
           "audio_s": audio_s, "params": params.to_dict(),
           "reference_phones": int(sum(sum(p != "sil" for p in next(iter(
               it["refs"].values())).phone) for it in done)),
           "misses_by_class": _classes(by_pair)[:10]}
    for ref, v in deltas.items():
        out[f"vs_{ref}"] = _stats(v)
    out["speed"] = {
        "align_call_x_real_time_wall": audio_s / sum(it["wall_s"] for it in done),
        "align_call_x_real_time_cpu": audio_s / sum(it["cpu_s"] for it in done)}
    out["_items"] = done
    return out


def _wer(ref: list[str], hyp: list[str]) -> int:
    from vss_core.speech.compare import pair_phones

    return pair_phones(ref, hyp)[1]


def recognition(items: list[dict]) -> dict:
    """Audio alone: words + alignment (today) and the phone loop (before), per item."""
    from vss_core.capture.phones import SILENCE
    from vss_core.speech.compare import phone_error_rate
    from vss_core.speech.recognise import recognise, recognise_words
    from vss_core.speech.text import normalise, words_of

    n_ph = n_w = 0
    err = {"words": 0.0, "phone_loop": 0.0}
    wrong_words, methods, secs, worst = 0, [], {"words": 0.0, "phone_loop": 0.0}, []
    examples = []
    for it in items:
        ref = next(iter(it["refs"].values()))
        k = sum(p != SILENCE for p in ref.phone)
        t0 = time.perf_counter()
        rec = recognise_words(it["audio"])
        t1 = time.perf_counter()
        loop = recognise(it["audio"])
        t2 = time.perf_counter()
        secs["words"] += t1 - t0
        secs["phone_loop"] += t2 - t1
        per = phone_error_rate(ref, rec.phones)
        err["words"] += per * k
        err["phone_loop"] += phone_error_rate(ref, loop) * k
        worst.append(per)
        said = words_of(normalise(it["text"]))
        wrong_words += _wer(said, list(rec.words)) if rec.words else len(said)
        n_ph, n_w = n_ph + k, n_w + len(said)
        methods.append(rec.method)
        if len(examples) < 5:
            examples.append({"said": " ".join(said), "recognised": " ".join(rec.words),
                             "method": rec.method})
    audio_s = float(sum(it["duration"] for it in items))
    return {"sentences": len(items), "phones": n_ph, "words": n_w,
            "per_words_then_aligned": err["words"] / n_ph,
            "per_phone_loop": err["phone_loop"] / n_ph,
            "wer_words": wrong_words / n_w, "worst_sentence_per": float(max(worst)),
            "used_words": methods.count("words"), "used_phone_loop": methods.count("phone loop"),
            "x_real_time_words": audio_s / secs["words"],
            "x_real_time_phone_loop": audio_s / secs["phone_loop"], "examples": examples}


def accuracy(dev: list[str], test: list[str], voices) -> dict:
    from vss_core.capture.phones import SILENCE
    from vss_core.speech.align import FIRST_RELEASE, AlignerParams
    from vss_core.speech.compare import onset_errors

    os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})  # one core
    out: dict = {}
    for voice in voices:
        v: dict = {}
        for set_name, sentences in (("development", dev), ("test", test)):
            items = voice_items(voice, sentences)
            for label, params in (("first_release", FIRST_RELEASE), ("now", AlignerParams())):
                v[f"{set_name}_{label}"] = align_set(items, params)
        items = v["test_now"]["_items"]
        v["recognition"] = recognition(items)
        if voice == "espeak":  # the dictionary timing of the old --no-tts, for scale
            durs: dict = {}
            for it in items:
                ref = it["refs"]["closure"]
                for p, a, b in zip(ref.phone, ref.start, ref.end):
                    if p != SILENCE:
                        durs.setdefault(p, []).append(b - a)
            means = {p: float(np.mean(x)) for p, x in durs.items()}
            means["*"] = float(np.mean([x for y in durs.values() for x in y]))
            v["dictionary_vs_closure"] = _stats([onset_errors(it["refs"]["closure"],
                                                              dictionary_timing(
                it["text"], it["refs"]["closure"], means)) for it in items])
        for x in v.values():
            if isinstance(x, dict):
                x.pop("_items", None)
        out[voice] = v
    return out


def mismatch(dev: list[str], test: list[str], seed: int, voices) -> dict:
    """False rejects of correct transcripts and false accepts of wrong ones, per voice."""
    from vss_core.errors import AlignmentError
    from vss_core.speech.align import FIRST_RELEASE, AlignerParams, align
    from vss_core.speech.verify import word_deficits

    os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
    out: dict = {}
    collect = AlignerParams(max_word_deficit=1e4)  # the threshold's statistic (eSpeak dev)
    worst = [float(word_deficits(align(it["audio"], it["text"], params=collect).word_fit).min())
             for it in voice_items("espeak", dev)]
    w = np.array(worst)
    out["development_correct_worst_word_deficit"] = {
        "mean": float(w.mean()), "sd": float(w.std()), "worst": float(w.min()),
        "mean_minus_4sd": float(w.mean() - 4 * w.std()), "sentences": len(w)}
    configs = {"first_release": FIRST_RELEASE,
               "now_without_word_test": AlignerParams(verify=False),
               "now_without_pause_test": AlignerParams(min_pause_fit=-1e4),
               "now": AlignerParams()}
    for voice in voices:
        rng = np.random.default_rng(seed)
        items = voice_items(voice, test)
        cases = []
        for it in items:
            others = [t for t in test if t != it["text"]]
            cases.append((it, "correct", it["text"]))
            cases += [(it, kind, mismatched(it["text"], kind, others, rng))
                      for kind in MISMATCHES]
        res: dict = {}
        for name, params in configs.items():
            refused: dict = {}
            examples = []
            for it, kind, transcript in cases:
                try:
                    align(it["audio"], transcript, params=params)
                    ok = False
                except AlignmentError as err:
                    ok = True
                    if kind == "correct":
                        examples.append({"text": it["text"], "error": str(err)})
                refused.setdefault(kind, []).append(ok)
            res[name] = {"false_reject": float(np.mean(refused["correct"])),
                         "refused": {k: float(np.mean(refused[k])) for k in MISMATCHES},
                         "false_accept": {k: float(1 - np.mean(refused[k])) for k in MISMATCHES},
                         "pairs": len(cases), "false_reject_examples": examples}
        out[voice] = res
    return out


def _print_accuracy(acc: dict) -> None:
    for voice, v in acc.items():
        for key in ("development_first_release", "development_now", "test_first_release",
                    "test_now"):
            a = v[key]
            print(f"{voice} {key}: {a['aligned']} of {a['sentences']} sentences aligned, "
                  f"{a['audio_s']:.1f} s of speech, {a['reference_phones']} phones")
            for f in a["failures"]:
                print(f"  alignment failed: {f['text']!r}: {f['error'][:160]}")
            for ref in [k[3:] for k in a if k.startswith("vs_")]:
                x = a[f"vs_{ref}"]
                print(f"  vs {ref:8s} {x['boundaries']:5d} onsets: within 20 ms "
                      f"{100 * x['within_20ms']:5.1f} %, 40 ms {100 * x['within_40ms']:5.1f} %,"
                      f" median {x['median_ms']:5.1f} ms, bias {x['bias_ms']:+5.1f} ms")
        print(f"  {voice} test, misses by class (now): " + "; ".join(
            f"{c['from']}->{c['to']} {c['misses']}/{c['boundaries']} "
            f"({c['median_signed_ms']:+.0f} ms)" for c in v["test_now"]["misses_by_class"][:6]))
        r = v["recognition"]
        print(f"  {voice} audio alone: PER words+aligned {100 * r['per_words_then_aligned']:.1f} "
              f"% (WER {100 * r['wer_words']:.1f} %, worst sentence PER "
              f"{100 * r['worst_sentence_per']:.1f} %, words used {r['used_words']}/"
              f"{r['sentences']}); phone loop {100 * r['per_phone_loop']:.1f} %; "
              f"{r['x_real_time_words']:.1f}x real time")


def main(argv=None):
    bench = Bench(__doc__, "speech.json", parts="accuracy,mismatch,tts,cold,e2e", indent=1,
                  baseline="a checkout of the previous code, run beside this one (tts, e2e)")
    bench.add("--random", type=int, default=40, help="random rig-word sentences per set")
    bench.add("--seed", type=int, default=0, help="test set seed")
    bench.add("--dev-seed", type=int, default=1, help="development set seed")
    bench.add("--voices", default=",".join(VOICES))
    bench.add("--root", type=Path, default=Path("/tmp/vss-bench/speech"))
    bench.add("--repeat", type=int, default=3)
    args = bench.parse(argv)
    voices = [v for v in args.voices.split(",") if v]
    results = bench.results
    dev, test = dev_set(args.random, args.dev_seed), test_set(args.random, args.seed)
    args.root.mkdir(parents=True, exist_ok=True)
    results["load_average_at_start"] = os.getloadavg()
    results["sets"] = {"random": args.random, "seed": args.seed, "dev_seed": args.dev_seed}

    def part_accuracy():
        results["accuracy"] = accuracy(dev, test, voices)
        _print_accuracy(results["accuracy"])

    def part_mismatch():
        mm = mismatch(dev, test, args.seed, voices)
        results["mismatch"] = mm
        d = mm["development_correct_worst_word_deficit"]
        print(f"development (eSpeak NG), correct transcripts' worst word deficit: mean "
              f"{d['mean']:.1f}, sd {d['sd']:.1f}, worst {d['worst']:.1f}")
        for voice in voices:
            for name in mm[voice]:
                x = mm[voice][name]
                print(f"  {voice:8s} {name:22s} right transcript refused "
                      f"{100 * x['false_reject']:5.1f} %; wrong refused: "
                      + ", ".join(f"{k} {100 * y:.0f} %" for k, y in x["refused"].items()))
                for ex in x["false_reject_examples"][:3]:
                    print(f"    refused correct: {ex['text']!r}: {ex['error'][-160:]}")

    from speech_cold import cold_align, end_to_end, tts_stage

    def part_tts():
        t = tts_stage(args.baseline, args.repeat)
        results["tts_stage"] = t
        for k, m in t["median"].items():
            print(f"--text speech stage, {k}: {m['stage_s']:.2f} s (whole process "
                  f"{m['process_wall_s']:.2f} s), median of {args.repeat}")
        if args.baseline:
            print(f"  speedup: stage {t['speedup_stage']:.2f}x, process "
                  f"{t['speedup_process']:.2f}x")

    def part_cold():
        c = cold_align(args.root)
        results["cold_align"] = c
        print(f"cold process (python start, imports, model loads, one align() of "
              f"{c['audio_s']:.2f} s): median {c['median_process_wall_s']:.2f} s")

    def part_e2e():
        e2e = end_to_end(args.root, args.repeat, args.baseline)
        results["end_to_end"] = e2e
        for k, v in e2e["median_wall_s"].items():
            b = e2e["breakdown_median"][k]
            print(f"vss synthesize --text, {k}: {v:.2f} s (median of {args.repeat}; "
                  f"{e2e['output_s']:.2f} s of output): imports {b['imports_s']:.2f} s, speech "
                  + (f"{b['speech_s']:.2f} s" if b["speech_s"] is not None else "(not recorded)")
                  + f", plan {b['plan_s']:.2f} s, frames+preview "
                  f"{b['frames_and_preview_s']:.2f} s")
        if args.baseline:
            print("  speedup: " + ", ".join(f"{m} {x:.2f}x" for m, x in e2e["speedup"].items()))

    bench.run_parts({"accuracy": part_accuracy, "mismatch": part_mismatch, "tts": part_tts,
                     "cold": part_cold, "e2e": part_e2e})
    results["load_average_at_end"] = os.getloadavg()
    bench.save()

if __name__ == "__main__":
    main()
