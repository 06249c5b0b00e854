"""The measured figures of the README and the docs, generated from ``bench/results/*.json``.

Every table of figures in ``README.md`` and ``docs/*.md`` sits between
``<!-- bench:NAME -->`` and ``<!-- /bench:NAME -->`` and is written by the function
``NAME`` below from the JSON that the benchmark wrote, so a figure cannot outlive the
run that produced it; each table ends with its source: the JSON file, the first 12 hex
digits of its SHA-256, and the commit, date and machine the JSON records (``git log
bench/results/NAME.json`` gives the commit that wrote it)::

    python bench/readme_tables.py            # rewrite the tables
    python bench/readme_tables.py --check    # exit 1 if a page and the JSON disagree

``tests/test_readme_tables.py`` runs the check in CI.  Each table says whether its
figures are whole-process (a fresh ``vss`` process or child process, timed from
outside) or in-process, and the command that reproduces it.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "bench" / "results"
README = ROOT / "README.md"
PAGES = (README, *sorted((ROOT / "docs").glob("*.md")))
_READ: list[str] = []  # the JSON files a table read (its source line)
_BLOCK = re.compile(r"(<!-- bench:(?P<name>[a-z0-9_]+) -->\n)(?P<body>.*?)(<!-- /bench:(?P=name) -->)",
                    re.S)


def _load(name: str) -> dict:
    if name not in _READ:
        _READ.append(name)
    data = json.loads((RESULTS / f"{name}.json").read_text())
    if isinstance(data, dict):  # "_..." keys are about the file (its provenance), not figures
        data = {k: v for k, v in data.items() if not k.startswith("_")}
    return data


def _records(data) -> list[str]:
    """Every distinct run recorded anywhere in a results document: ``"<hash>, <date>,
    <machine>"`` for each dict holding a ``commit`` (or a ``when``), in document order;
    where the run recorded none, the ``_committed_in`` git gave afterwards, said so."""
    found: list[str] = []

    def walk(node) -> None:
        if isinstance(node, dict):
            commit, when = node.get("commit"), node.get("date") or node.get("when")
            if isinstance(commit, str) or isinstance(when, str):
                parts = [commit.split()[0] if isinstance(commit, str) and commit else None,
                         when if isinstance(when, str) else None,
                         node.get("machine") if isinstance(node.get("machine"), str) else None]
                rec = ", ".join(p for p in parts if p)
                if rec and rec not in found:
                    found.append(rec)
            for k, v in node.items():
                if k == "_committed_in" and isinstance(v, dict):  # no run record: git's
                    rec = f"committed in {v.get('commit')}, {v.get('date')} (from git log)"
                    if rec not in found:
                        found.append(rec)
                    continue
                walk(v)
        elif isinstance(node, list):
            for v in node:
                walk(v)

    walk(data)
    return found


def _source() -> str:
    """Where the figures of the table just made come from: each JSON file's hash and the
    commit, date and machine of every run recorded in it."""
    import hashlib

    out = []
    for name in _READ:
        path = RESULTS / f"{name}.json"
        raw = path.read_bytes()
        rec = _records(json.loads(raw))
        shown = "; ".join(rec[:3]) + (f"; and {len(rec) - 3} more run{'s' if len(rec) > 4 else ''}"
                                       if len(rec) > 3 else "")
        out.append(f"`bench/results/{name}.json` (sha256 {hashlib.sha256(raw).hexdigest()[:12]}"
                   + (f"; runs recorded in it: {shown}" if rec else "; no commit, date or machine recorded "
                      "in it: see `git log` of the file") + ")")
    return "\n*Source: " + "; ".join(out) + ".*\n" if out else ""


def _n(x, digits: int = 1) -> str:
    """A number with thousands separators and ``digits`` decimals."""
    return f"{x:,.{digits}f}"


def _x(x) -> str:
    return f"{x:.2f}×"


def _table(head: list[str], rows: list[list]) -> str:
    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    out += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(out)


def _note(how: str, command: str) -> str:
    return f"\n\n*{how}; reproduce with `{command}`.*\n"


# -- the tables ---------------------------------------------------------------------

def ingest() -> str:
    d = _load("ingest")
    dec, rss = d["decode"], d["rss"]
    rows = []
    if "cli" in d:
        c = d["cli"]
        beside = f"{_n(c['frames'], 0)} frames, median of {len(c['runs_s'])}"
        if "baseline" in c:
            code = c["baseline"]["commit"]
            code = code.split()[0] + (" + uncommitted changes" if "uncommitted" in code else "")
            beside += (f"; previous code ({code}), alternating: "
                       f"{_n(c['baseline_median_s'])} s, ours **{_x(c['speedup_vs_baseline'])}**")
        rows.append(["`vss ingest` whole process (cold start, progress, commit)",
                     f"**{_n(c['median_s'])} s** ({_n(c['fps'])} frames/s)", beside])
    rows += [["`vss ingest`, default layout, in-process", f"**{_n(dec['ingest_fps'])} frames/s**",
             f"{_n(dec['frames'], 0)} frames"],
            ["bare OpenEXR decode loop, 1 thread", f"{_n(dec['bare_decode_serial_fps'])} "
             "frames/s", f"ingest = {_x(dec['ingest_vs_serial_decode'])}"],
            ["bare OpenEXR decode loop, 2 threads", f"{_n(dec['bare_decode_threaded_fps'])} "
             "frames/s", f"ingest = **{_x(dec['ingest_vs_threaded_decode'])}**"],
            ["corpus size vs EXR captures", f"{dec['corpus_bytes'] / 1e9:.2f} GB",
             f"{dec['capture_bytes'] / 1e9:.2f} GB of EXR"]]
    for key, label in (("vss_ingest", "peak RSS, one malloc arena (as `vss ingest` runs)"),
                       ("default_malloc", "peak RSS, glibc's arena per thread")):
        r = rss[key]
        rows.append([f"{label}, {r['small']['frames']} vs {_n(r['large']['frames'], 0)} frames",
                     f"{_n(r['small']['peak_rss_mib'], 0)} vs "
                     f"{_n(r['large']['peak_rss_mib'], 0)} MiB",
                     f"{_x(r['ratio_large_vs_small'])}"])
        if "many" in r:
            rows.append([f"{label}, {r['sessions']} sessions of {_n(r['large']['frames'], 0)} "
                         f"frames in one ingest ({_n(r['many']['frames'], 0)} frames)",
                         f"{_n(r['many']['peak_rss_mib'], 0)} MiB",
                         f"{_x(r['ratio_many_vs_large'])} the one-session peak"])
    if "direct" in d:
        r = d["direct"]
        rows.append([f"direct mode: {_n(r['frames'], 0)}-frame corpus ({r['sessions']} "
                     "sessions)", f"{_n(r['seconds'], 0)} s ({_n(r['frames_per_s'])} frames/s)",
                     f"{r['gb_on_disk']:.1f} GB"])
    out = _table(["figure", "value", "beside"], rows)
    chunks = d.get("chunks", [])
    if chunks:
        out += "\n\n" + _table(
            ["frames/chunk", "codec", "ingest frames/s", "read frames/s", "bytes/frame",
             "files"],
            [[c["frames_per_chunk"], c["codec"] + (f"-{c['clevel']}" if c["codec"] == "zstd"
                                                   else ""),
              _n(c["ingest_fps"]), _n(c["read_fps"], 0), _n(c["bytes_per_frame"], 0),
              _n(c["files"], 0)] for c in chunks])
    return out + _note("in-process (`ingest()` timed by its own clock, beside the decode loops, "
                       "in the benchmark's process), except the whole `vss ingest` processes "
                       "and peak RSS (each ingest a fresh process); the chunk table is from "
                       "an earlier run of its part",
                       "python bench/bench_ingest.py --parts cli,decode,rss,chunks "
                       "--baseline CHECKOUT")


def build() -> str:
    d = _load("build")
    rows = []
    for n, r in sorted(((k, v) for k, v in d.get("scale", {}).items() if k.isdigit()),
                       key=lambda kv: int(kv[0])):
        b, st = r["build"], r["build"]["stages"]
        rows.append([_n(int(n), 0)] + [f"{_n(st[s])} s" if s in st else "—"
                                       for s in ("pose", "similarity", "transitions", "graph",
                                                 "selection")]
                    + [f"**{_n(b['total_s'])} s**", f"{_n(b['peak_rss_mib'], 0)} MiB",
                       f"{100 * b['explained']:.1f} %"])
    out = _table(["frames", "pose", "similarity", "transitions", "graph", "selection tuning",
                  "whole build", "peak RSS", "explained (10 comp.)"], rows)
    if "rss_ratio_18k_vs_2k" in d.get("scale", {}):
        out += f"\n\nPeak RSS at 18,000 frames = **{_x(d['scale']['rss_ratio_18k_vs_2k'])}** " \
               "the peak at 2,000."
    base = [(k, v) for k, v in sorted(((k, v) for k, v in d.get("scale", {}).items()
                                       if k.isdigit()), key=lambda kv: int(kv[0]))
            if "baseline" in v]
    if not base:
        return out + _note("whole process (`build(force=True)` in a fresh child process)",
                           "python bench/bench_build.py --parts scale")

    def short(commit):
        return (commit.split() or ["?"])[0]

    out += "\n\n" + _table(
        ["frames", "this code", "previous code", "similarity, this / previous",
         "whole build, this / previous", "speed-up", "projections"],
        [[_n(int(n), 0), short(r["build"].get("commit", "")) or "?",
          short(r["baseline"]["commit"]),
          f"{_n(r['build']['stages']['similarity'])} s / "
          f"{_n(r['baseline']['build']['stages']['similarity'])} s",
          f"{_n(r['build']['total_s'])} s / {_n(r['baseline']['build']['total_s'])} s",
          f"{_x(r['speedup_vs_baseline'])}",
          "bit for bit the same" if r["same_projections_as_baseline"] else "differ"]
         for n, r in base])
    return out + _note("whole process (`build(force=True)` in a fresh child process; the "
                       "previous code's build right after this code's)",
                       "python bench/bench_build.py --parts scale --baseline CHECKOUT")


def peers() -> str:
    d = _load("build")
    rows = []
    for n, r in sorted(d.get("peers", {}).items(), key=lambda kv: int(kv[0])):
        ours = r.get("ours")
        for label, key in (("ours (hierarchical, streaming)", "ours"),
                           ("dask `da.linalg.svd_compressed`", "dask_svd_compressed"),
                           ("scikit-learn `PCA(svd_solver=\"randomized\")`",
                            "sklearn_randomized_pca")):
            v = r.get(key)
            if not v:
                continue
            if "skipped" in v:
                rows.append([_n(int(n), 0), label, "—", "—", "—", v["skipped"]])
                continue
            ratio = "" if key == "ours" or not ours else \
                (f"ours {_x(v['seconds'] / ours['seconds'])} faster" if
                 v["seconds"] >= ours["seconds"] else
                 f"ours takes {_x(ours['seconds'] / v['seconds'])} its time")
            rows.append([_n(int(n), 0), label, f"{_n(v['seconds'])} s",
                         f"{_n(v['peak_rss_mib'], 0)} MiB", f"{100 * v['explained']:.2f} %",
                         ratio])
    return _table(["frames", "PCA", "time", "peak RSS", "explained", ""], rows) + _note(
        "whole process (each in a fresh child process; ours = the build's similarity stage, "
        "its RSS the whole build's)", "python bench/bench_build.py --parts scale,peers")


def side_by_side() -> str:
    d, m = _load("build"), _load("median")
    rows = []
    for s in m["shapes"]:
        shape = "×".join(str(v) for v in s["shape"])
        rows.append([f"3×3×3 median, ({shape}) float32, 1 thread",
                     f"{s['median3_ns_per_element']:.1f} ns/element",
                     f"`scipy.ndimage.median_filter`: {_n(s['scipy_ns_per_element'])} ns/element",
                     f"**{s['speedup']:.0f}×** faster" + (", bit-identical"
                                                          if s.get("bit_identical") else "")])
    if "pca" in d:
        p = d["pca"]
        rows.append([f"PCA, {p['frames']} frames ({_n(p['coefficients'], 0)} coefficients)",
                     f"{_n(p['ours']['seconds'])} s, {_n(p['ours']['peak_rss_mib'], 0)} MiB, "
                     f"{100 * p['ours']['explained']:.1f} %",
                     f"scikit-learn `IncrementalPCA(10)` (memory-mapped): "
                     f"{_n(p['sklearn_incremental_pca']['seconds'])} s, "
                     f"{_n(p['sklearn_incremental_pca']['peak_rss_mib'], 0)} MiB, "
                     f"{100 * p['sklearn_incremental_pca']['explained']:.1f} %",
                     f"**{_x(p['speedup'])}** faster, {_x(p['rss_ratio_theirs_vs_ours'])} "
                     "less memory"])
    if "transitions" in d:
        t = d["transitions"]
        rows.append([f"transition matrix, {_n(t['frames'], 0)} frames",
                     f"{_n(t['ours']['seconds'])} s, {_n(t['ours']['peak_rss_mib'], 0)} MiB",
                     f"in-memory numpy/cdist: {_n(t['numpy_in_memory']['seconds'])} s, "
                     f"{_n(t['numpy_in_memory']['peak_rss_mib'], 0)} MiB",
                     f"{_x(t['speedup'])} the speed, **{_x(t['rss_ratio_theirs_vs_ours'])} less "
                     "memory**"])
    return _table(["what", "ours", "alternative", "ratio"], rows) + _note(
        "whole process (each side in a fresh child process)",
        "python bench/bench_build.py --parts pca,transitions; python bench/bench_median.py")


def graph() -> str:
    d = _load("graph")
    c = d["counts"]
    rows = [["units", _n(c["units"], 0)], ["ordered unit pairs", _n(c["ordered_pairs"], 0)],
            ["graph stage", f"**{_n(d['graph_stage_s'])} s**"]]
    names = {"edges": "edges with a stitch", "after_threshold": "... after the threshold",
             "after_phonotactics": "... after phonotactics",
             "after_self": "... after removing within-state edges",
             "after_within_state": "... after removing within-state edges"}
    rows += [[names.get(k, k.replace("_", " ")), _n(v, 0)] for k, v in c.items()
             if k.startswith("after_") or k == "edges"]
    for key, label in (("planner_load_s", "planner load (stored selection), once per process"),
                       ("viterbi_context_100_phones_ms_median",
                        "Viterbi with context costs, 100 phones (median)"),
                       ("viterbi_context_100_phones_ms_max", "... worst of 20"),
                       ("viterbi_100_phones_ms_median", "Viterbi without context, 100 phones"),
                       ("greedy_100_phones_ms", "greedy tiles, 100 phones"),
                       ("mean_candidates_per_phone", "candidates per phone")):
        if key in d:
            v = d[key]
            rows.append([label, f"{_n(v)} s" if key.endswith("_s") else
                         (f"{_n(v)} ms" if "ms" in key else _n(v))])
    st = d.get("graph_stage_child")
    if st:
        rows.append(["graph stage alone, fresh process (`--stage-only`)",
                     f"{_n(st['seconds'])} s, peak RSS {_n(st['peak_rss_mib'], 0)} MiB; the "
                     f"graph holds **{_n(st['held_mb'], 0)} MB** (weights + byte stitch "
                     f"offsets) against {_n(st['held_with_int64_stitches_mb'], 0)} MB with "
                     f"int64 stitch frames "
                     f"({_x(st['held_with_int64_stitches_mb'] / st['held_mb'])})"])
    return _table(["figure", "value"], rows) + _note(
        f"in-process unless marked, on the {_n(d['frames'], 0)}-frame corpus",
        "python bench/bench_graph.py")


def incremental() -> str:
    d = _load("incremental")
    full, inc = d["full_build"], d["incremental_build"]
    rows = [[f"full build, {_n(d['frames'], 0)} frames", f"{_n(full['seconds'])} s",
             f"{_n(full['peak_rss_mib'], 0)} MiB"],
            [f"+{_n(d['added'], 0)} frames, incremental", f"**{_n(inc['seconds'])} s** "
             f"= **{100 * inc['seconds'] / full['seconds']:.1f} %** of the full build",
             f"{_n(inc['peak_rss_mib'], 0)} MiB"]]
    rows += [[f"... {k}", f"{_n(v)} s", ""] for k, v in inc["stage_seconds"].items()
             if k != "total"]
    if "unchanged_build" in d:
        rows.append(["a build with nothing new", f"{d['unchanged_build']['seconds']:.2f} s", ""])
    if "full_after" in d:
        fa = d["full_after"]
        rows.append([f"full rebuild at {_n(fa.get('frames', d['frames'] + d['added']), 0)} "
                     "frames", f"{_n(fa['seconds'])} s", f"{_n(fa['peak_rss_mib'], 0)} MiB"])
    rows.append(["drift of the kept metric", f"{inc['drift']:.3f}", ""])
    return _table(["build", "time", "peak RSS"], rows) + _note(
        "whole process (each build in a fresh child process)",
        f"python bench/bench_incremental.py --frames {d['frames']} --add {d['added']}"
        + (" --full-after" if "full_after" in d else ""))


def synthesize() -> str:
    d = _load("synthesize")
    out = []
    if "cold" in d:
        c = d["cold"]
        base = c.get("baseline")
        rows = [[f"`vss synthesize --text` {name}", f"**{_n(v['median_s'], 2)} s**",
                 f"{_x(v['x_real_time'])} real time" if "output_seconds" in v or
                 "--no-tts" not in name else "(a longer utterance: dictionary timing)"]
                + ([f"{_n(v['baseline_median_s'], 2)} s", f"{_x(v['speedup_vs_baseline'])}"]
                   if base else [])
                for name, v in c["variants"].items()]
        rows.append(["python + `import vss_core.cli` alone", f"{_n(c['python_and_cli_import_s'], 2)} s",
                     ""] + (["", ""] if base else []))
        head = [f"cold process, {c['output_seconds']:.2f} s of output "
                f"({c['output_frames']} frames)", "median wall", ""]
        if base:
            head += [f"previous code ({base['commit'].split()[0]}), same runs alternating",
                     "speed-up"]
        out.append(_table(head, rows)
                   + _note(f"whole process (fresh `vss` processes, median of "
                           f"{len(next(iter(c['variants'].values()))['runs_s'])}), on the "
                           f"{_n(d['frames'], 0)}-frame corpus",
                           "python bench/bench_synthesize.py --parts cold"
                           + (" --baseline CHECKOUT" if base else "")))
    if "breakdown" in d:
        b = d["breakdown"]
        ours, base = b["ours"], b.get("baseline")
        head = [f"one cold synthesis, step by step ({ours['frames_played']} frames played, "
                f"{ours['distinct_frames']} distinct)", "this code"]
        if base:
            head.append(f"previous code ({base['commit'].split()[0]})")
        rows = [[k, f"{_n(v, 2)} s"] + ([f"{_n(base['seconds'][k], 2)} s"] if base else [])
                for k, v in ours["seconds"].items()]
        out.append(_table(head, rows) + _note(
            "in-process, each step alone on one thread in a fresh process (the command "
            "overlaps them on two), median of 2, the two codes alternating",
            "python bench/bench_synthesize.py --parts breakdown --baseline CHECKOUT"))
    if "plan" in d:
        p = d["plan"]
        out.append(_table(["plan (selection + timing)", "time"], [
            ["Planner load (graph, stored selection)", f"{_n(p['planner_load_s'], 2)} s"],
            [f"first plan of {p['phones']} phones", f"{_n(1000 * p['first_plan_s'], 0)} ms"],
            ["the same Planner again (median; stitch frames read from the store per plan)",
             f"**{_n(p['warm_plan_ms_median'])} ms**"],
            ["... worst", f"{_n(p['warm_plan_ms_max'])} ms"]])
            + _note(f"in-process, {_n(p['units'], 0)} units", "python bench/bench_synthesize.py "
                    "--parts plan"))
    if "exr" in d:
        e = d["exr"]
        base = e.get("zip", {}).get("write_ms")
        label = {"zip": "zip (zlib level 1: vss's)",
                 "zip level 4": "zip, zlib level 4 (OpenEXR's default; vss's before)",
                 "htj2k256": "htj2k256 (OpenEXR 3.4 and later only; not offered)"}
        rows = [[label.get(name, name), f"{_n(v['write_ms'])} ms", f"{v['mb_per_frame']:.2f} MB",
                 "yes" if v["exact"] else "**no**",
                 ", ".join(k for k, ok in v["readers"].items() if ok) or "—",
                 _x(base / v["write_ms"]) if base else ""] for name, v in e.items()]
        out.append(_table(["EXR compression", "write, 1 thread", "size/frame", "lossless",
                           "read by", "speed vs zip"], rows)
                   + _note("in-process, one 200×200 FLOAT depth + 512×512×3 HALF texture frame",
                           "python bench/bench_synthesize.py --parts exr"))
    if "pipeline" in d:
        p = d["pipeline"]
        out.append(_table(["in-process synthesis", "time"], [
            ["ours (`synthesize`: frames read ahead by 2 threads, decoding only the frames played; preview drawn with the stabilisation as a mesh transform; EXR stabilised and written on 2 threads; streamed encode)",
             f"**{_n(p['ours_s'], 2)} s** ({_x(p['output_seconds'] / p['ours_s'])} real time)"],
            ["serial loop (xarray reads, EXR, render, encode at the end)",
             f"{_n(p['naive_s'], 2)} s (ours **{_x(p['speedup_vs_naive'])}** faster)"]])
            + _note(f"in-process, {p['output_frames']} frames", "python bench/bench_synthesize.py "
                    "--parts pipeline"))
    return "\n".join(out)


def quality() -> str:
    d = _load("quality")
    rows = []
    for _, r in sorted(d.items()):
        if "loo" not in r:
            continue
        s, loo = r["loo"]["summary"], r["loo"]
        for m in ("viterbi", "paper", "greedy", "random"):
            if m in s:
                v = s[m]
                rows.append([f"{_n(r['frames'], 0)} frames, seed {r['seed']}", m,
                             f"**{v['true_mouth_ratio']:.3f}**" if m == "viterbi" else
                             f"{v['true_mouth_ratio']:.3f}",
                             f"{v['mouth_texture_ratio']:.3f}",
                             f"{v['head_jump_mm']:.3f} mm ({v['head_jump_px']:.2f} px)",
                             f"{v['head_jump_captured_mm']:.2f} mm", f"{v['joins_per_s']:.1f}"])
        rows.append(["", f"capture's own step (k = {loo['k']}, w = {loo['context_weight']})",
                     "", "", f"{loo['capture_step_mm']:.3f} mm ({loo['capture_step_px']:.2f} px)",
                     "", ""])
    out = _table(["corpus", "method", "true mouth error / random", "mouth texture / random",
                  "head jump at joins (stabilised)", "... as captured", "joins/s"], rows)
    prow = []
    for _, r in sorted(d.items()):
        if "pose" in r:
            p = r["pose"]
            prow.append([f"{_n(r['frames'], 0)} frames, seed {r['seed']}",
                         "{median:.3f} / {p95:.3f} / {max:.3f} mm".format(
                             **p["translation_error_mm"]),
                         "{median:.3f} / {p95:.3f} / {max:.3f}°".format(**p["rotation_error_deg"]),
                         "{median:.2f} mm, {median_r:.2f}°".format(
                             median=p["true_motion_mm"]["median"],
                             median_r=p["true_rotation_deg"]["median"])])
    out += "\n\n" + _table(["corpus", "pose error, translation (median / p95 / max)",
                            "rotation", "true head motion (median)"], prow)
    prev = []
    for _, r in sorted(d.items()):
        pv = r.get("preview")
        if pv:
            for name, v in pv.items():
                if isinstance(v, dict):
                    prev.append([f"seed {r['seed']}", name, v["joins"],
                                 f"{v['jump_px_median']:.2f}", f"{v['jump_px_max']:.2f}"])
            prev.append([f"seed {r['seed']}", "capture's own frame step", "",
                         f"{pv['capture_step_px_median']:.2f}", ""])
    if prev:
        out += "\n\n" + _table(["corpus", "rendered preview (480×480)", "joins",
                                "face centroid jump, median px", "max px"], prev)
    seeds = "; ".join(f"python bench/bench_quality.py --frames {r['frames']} --seed {r['seed']}"
                      for _, r in sorted(d.items()))
    return out + _note("in-process evaluation of whole-process builds (leave one sentence "
                       "out, ground truth from the rig)", seeds)


def speech() -> str:
    """Alignment, recognition and wrong-transcript refusal on both voices (eSpeak NG,
    the development voice; Festival kal_diphone, never tuned on), held-out test set."""
    d = _load("speech")
    a, m = d["accuracy"], d["mismatch"]
    rows = []
    for voice, label, ref in (("espeak", "eSpeak NG", "vs_exact"),
                              ("festival", "Festival kal_diphone", "vs_segments")):
        if voice not in a:
            continue
        for key, when in (("test_now", "now"), ("test_first_release", "first release")):
            r = a[voice][key]
            v = r[ref]
            bias = v.get("bias_ms")
            rows.append([label, when, f"{r['aligned']} of {r['sentences']}",
                         _n(v["boundaries"], 0), _n(v["median_ms"]),
                         f"{100 * v['within_20ms']:.1f} %",
                         f"{100 * v['within_40ms']:.1f} %" if "within_40ms" in v else "",
                         "" if bias is None else f"{bias:+.1f}"])
    out = _table(["voice", "aligner", "sentences aligned", "phone onsets", "median ms",
                  "within 20 ms", "within 40 ms", "mean bias ms"], rows)
    rec = []
    for voice, label in (("espeak", "eSpeak NG"), ("festival", "Festival kal_diphone")):
        r = a.get(voice, {}).get("recognition")
        mm = m.get(voice, {}).get("now")
        if r is None or mm is None:
            continue
        rf = mm["refused"]
        rec.append([label, f"{100 * r['per_words_then_aligned']:.1f} %",
                    f"{100 * r['per_phone_loop']:.1f} %", f"{100 * r['wer_words']:.1f} %",
                    f"{r['used_words']} / {r['used_phone_loop']}",
                    f"{100 * mm['false_reject']:.1f} %", f"{100 * rf['other']:.0f} %",
                    f"{100 * rf['substituted']:.0f} / {100 * rf['missing']:.0f} / "
                    f"{100 * rf['extra']:.0f} %"])
    out += "\n\n" + _table(["voice", "audio alone: PER, words then aligned",
                             "PER, phone loop", "WER", "used words / phone loop",
                             "right transcript refused", "another sentence's refused",
                             "one word substituted / missing / extra: refused"], rec)
    load = d.get("load_average_at_start")
    if load:
        out += (f"\n\nLoad average when the run started: {load[0]:.1f} (2 cores): speed "
                "figures are from a shared, busy machine.")
    return out + _note("in-process (alignment and recognition timed around the call); "
                       "truth: eSpeak NG's phoneme events, Festival's segment times",
                       "python bench/bench_speech.py --parts accuracy,mismatch,tts --random 20")


def speech_checks() -> str:
    """Wrong-transcript refusal with the pause test off, and with every acoustic test off, on
    both voices (what each test finds, and what it costs in right transcripts)."""
    m = _load("speech")["mismatch"]
    rows = []
    for voice, label in (("espeak", "eSpeak NG"), ("festival", "Festival kal_diphone")):
        for key, what in (("now", "every test"), ("now_without_pause_test", "without the pause test"),
                          ("now_without_word_test", "without any acoustic test (verify=False)")):
            mm = m.get(voice, {}).get(key)
            if mm is None:
                continue
            rf = mm["refused"]
            rows.append([label, what, f"{100 * mm['false_reject']:.1f} %",
                         f"{100 * rf['other']:.0f} %", f"{100 * rf['substituted']:.0f} %",
                         f"{100 * rf['missing']:.0f} %", f"{100 * rf['extra']:.0f} %"])
    return _table(["voice", "aligner", "right refused", "another sentence's refused",
                   "one substituted", "one missing", "one extra"], rows) + _note(
        "share of the test sentences' transcripts refused (same runs as above)",
        "python bench/bench_speech.py --parts mismatch --random 20")


def plan() -> str:
    """Planning time per method at each corpus size: one plan per process (as ``vss
    synthesize`` plans) and with a held planner (as the warm synthesizer holds it)."""
    d = _load("plan")
    rows = []
    for size in sorted((k for k in d if k.isdigit()), key=int):
        e = d[size]
        for m in ("viterbi", "context", "trajectory-only", "paper", "greedy"):
            if m not in e:
                continue
            name = f"{m} (the default: {e['target_cost']} cost)" if m == "viterbi" else m
            held = e.get("held", {}).get(m)
            same = e.get("held_same_plan", {}).get(m)
            rows.append([f"{int(size):,} frames, {e['units']:,} units", name,
                         f"{e[m]['median_ms']:.1f} ms", f"{e[m]['max_ms']:.1f} ms",
                         "" if held is None else f"**{held['median_ms']:.1f} ms**",
                         "" if held is None else f"{held['max_ms']:.1f} ms",
                         "" if same is None else ("yes" if same else "**no**")])
    loads = ", ".join(f"{int(k):,}: planner {d[k]['planner_load_s']:.2f} s, held planner "
                      f"{d[k]['held_load_s']:.2f} s, load average {d[k]['load_average']}"
                      for k in d if k.isdigit() and "held_load_s" in d[k])
    return _table(["corpus", "method", "one plan per process: median", "max",
                   "held planner: median", "max", "same plan"], rows) + (
        f"\n\nLoading ({loads})." if loads else "") + _note(
        f"in-process, a {d[next(k for k in d if k.isdigit())]['phones']}-phone target drawn "
        "from the corpus's units with a seed; a plan per process reads the stitch frames of "
        "its path's pairs from the store, a held planner reads nothing",
        "python bench/bench_plan.py --frames 18000")


def warm() -> str:
    d = _load("warm")
    out = []
    for _, r in sorted(d.items()):
        rows = []
        w = r.get("warm")
        if w:
            rows.append(["`vss view --corpus` started: URL printed / Say ready (whole process)",
                         f"{w['startup_url_s']:.1f} s / {w['startup_ready_s']:.1f} s",
                         f"RSS {_n(w['server_rss_ready_mib'], 0)} MiB"])
            for mode, label in (("tts", "speech (eSpeak NG + alignment)"),
                                ("dictionary", "dictionary durations")):
                m = w[mode]
                rows.append([f"{label}: plan (selection + timing), in-process",
                             f"**{1000 * m['plan_s']['median']:.1f} ms** median",
                             f"max {1000 * m['plan_s']['max']:.1f} ms, n = {m['plan_s']['n']}, "
                             f"{m['utterance_s']:.2f} s utterance"])
                rows.append([f"{label}: text → target", f"{1000 * m['target_s']['median']:.0f} ms",
                             ""])
                rows.append([f"{label}: whole request (client)",
                             f"{1000 * m['request_client_s']['median']:.0f} ms",
                             f"first request {1000 * m['first']['client_s']:.0f} ms"])
        f = r.get("first_frame")
        if f:
            rows.append(["first frame on screen after pressing Say (headless Chromium)",
                         f"{f['first_frame_after_say_ms']['median']:.0f} ms median",
                         f"max {f['first_frame_after_say_ms']['max']:.0f} ms, n = {f['trials']}"])
        c = r.get("cold")
        if c:
            for mode, label in (("tts", ""), ("dictionary", " --no-tts")):
                t = c[mode]["whole_process_s"]
                ratio = c[mode].get("ratio_cold_vs_warm_request")
                rows.append([f"cold `vss synthesize --text{label} --no-preview` (whole process)",
                             f"{t['median']:.2f} s median of {t['n']}",
                             f"{ratio:.1f}× the warm request" if ratio else ""])
        out.append(f"On `{Path(r['corpus']).name}` ({_n(r['frames'], 0)} frames), "
                   f"\"{r['text']}\":\n\n" + _table(["warm path", "time", "beside"], rows))
    return "\n\n".join(out) + _note("whole process where marked, else in-process (the "
                                     "server's own clock)", "python bench/bench_warm.py CORPUS")


def viewer() -> str:
    d = _load("viewer")
    rows = []
    f = d.get("first_frame")
    if f:
        ms = f["first_frame_ms"]
        rows.append(["first frame ≤ 1 s after the page opens",
                     f"median **{_n(f['first_frame_ms_median'], 0)} ms**, {f['trials']} trials "
                     f"{_n(min(ms), 0)}–{_n(max(ms), 0)} ms; a viewer fetching every frame "
                     f"first: median {_n(f['load_all_first_ms_median'] / 1000)} s "
                     f"({_x(f['ratio_load_all_vs_streamed'])} later"
                     + (f"; {_n(f['load_all_cached_ms_median'] / 1000)} s when the server "
                        "has them cached" if "load_all_cached_ms_median" in f else "")
                     + ")"])
    plays = d.get("playback", [])
    kinds = {}  # column group -> its label, in the order measured
    for r in plays:
        kinds.setdefault(_play_kind(r), _play_label(r))
    if plays:
        parts = []
        for k, label in kinds.items():
            for q in ("auto", "full"):
                some = [r for r in plays if _play_kind(r) == k and r["quality"] == q]
                if some:
                    parts.append(f"{label}, {q} resolution"
                                 f"{' (the page default)' if (k, q) == ('buffered', 'auto') else ''}"
                                 f": {sum(r['frames_dropped'] == 0 for r in some)} of "
                                 f"{len(some)} plays dropped none")
        rows.append(["playback at the capture's 25 fps without dropped frames",
                     "; ".join(parts) + " (per play below)"])
    m = d.get("memory")
    if m:
        rows.append(["server memory while scrubbing a full-size corpus",
                     f"{_n(m['requests'], 0)} frames ({_n(m['random'], 0)} random over all "
                     f"{_n(m['corpus_frames'], 0)}, then {_n(m['sequential'], 0)} in a row) at "
                     f"{m['frames_per_s']:.1f} frames/s: RSS {_n(m['rss_first_mib'], 0)} MiB "
                     f"after the first frame, max {_n(m['rss_max_first_half_mib'], 0)} MiB in "
                     f"the first half, {_n(m['rss_max_second_half_mib'], 0)} MiB in the second, "
                     f"against a {m['corpus_gb_on_disk']} GB corpus"])
    out = _table(["target", "measured"], rows)
    if plays:
        head, cells = ["canvas", "resolution"], {}
        for k, label in kinds.items():
            n = max(r["play"] for r in plays if _play_kind(r) == k)
            head += [f"{label}, play {i}" for i in range(1, n + 1)]
        groups = list(dict.fromkeys((r["canvas"], r["quality"]) for r in plays))
        for r in plays:
            cells[(r["canvas"], r["quality"], _play_kind(r), r["play"])] = _play_cell(r)
        body = []
        for canvas, quality in groups:
            row = [canvas.replace("x", "×"), quality]
            for k in kinds:
                n = max(r["play"] for r in plays if _play_kind(r) == k)
                row += [cells.get((canvas, quality, k, i), "–") for i in range(1, n + 1)]
            body.append(row)
        r0 = plays[0]
        out += (f"\n\nEach play: the whole {r0['n_frames']}-frame synthesis at 1×, play pressed "
                "0.5 s after the first frame; frames/s drawn, frames dropped (never drawn), "
                "the wait from the press to the clock's start, the 1-minute load average "
                "before → after.\n\n" + _table(head, body))
    return out + _note(
        "whole process (a cold `vss view` and a fresh headless Chromium each time)",
        "python bench/bench_viewer.py [--baseline CHECKOUT]")


def _play_kind(r: dict) -> str:
    return ("baseline" if r.get("baseline") else "streamed" if r.get("buffer_mb")
            else "buffered")


def _play_label(r: dict) -> str:
    if r.get("baseline"):
        return f"before buffering ({r['baseline'].split()[0]})"
    if r.get("buffer_mb"):
        return f"streamed ({r['buffer_frames']}-frame buffer)"
    return "buffered"


def _play_cell(r: dict) -> str:
    wait = r.get("wait_ms")
    wait = ("" if wait is None else f", after {_n(wait / 1000)} s" if wait >= 50
            else ", at once")
    scale = (f", {r['scale_at_end']:g}× res. at the end"
             if r["quality"] == "auto" and r["scale_at_end"] != 1 else "")
    return (f"**{r['drawn_fps']:.1f}**/s, {r['frames_dropped']} dropped{wait}{scale}; "
            f"load {r['load_avg_1min_before']:.1f} → {r['load_avg_1min_after']:.1f}")


def faults() -> str:
    d = _load("faults")
    rows = []
    b = d.get("build")
    if b:
        syn = [r for r in b["rows"] if "synthesize_exit" in r]
        rows.append([f"`vss build --force` killed -9 at {b['points']} moments over a rebuild "
                     f"of {b['clean_rebuild_s']:.0f} s ({b['killed']} hit it running)",
                     f"**{b['failed']} failed**: `vss info` exit 0 without a traceback "
                     f"{sum(r['info_exit'] == 0 and r['info_clean'] for r in b['rows'])}/"
                     f"{b['points']}; v0001 byte for byte as before "
                     f"{sum(r['served_unchanged'] for r in b['rows'])}/{b['points']}; "
                     f"synthesis from it {sum(r['synthesize_exit'] == 0 for r in syn)}/"
                     f"{len(syn)}; next build equal to v0001 "
                     f"{sum(r['resumed_equal'] for r in b['rows'])}/{b['points']}"])
    i = d.get("ingest")
    if i:
        seen = {k: sum(r["after_kill"] == k for r in i["rows"]) for k in ("two", "three",
                                                                          "other")}
        rows.append([f"`vss ingest` of a third session killed -9 at {i['points']} moments "
                     f"over an ingest of {i['clean_ingest_s']:.1f} s ({i['killed']} hit it "
                     "running)",
                     f"**{i['failed']} failed**: `vss info` exit 0 "
                     f"{sum(r['info_exit'] == 0 and r['info_clean'] for r in i['rows'])}/"
                     f"{i['points']}; a reader saw the two committed sessions "
                     f"{seen['two']} times, all three {seen['three']} times, anything else "
                     f"{seen['other']} times; re-run equal to a clean ingest "
                     f"{sum(r['rerun_equal'] for r in i['rows'])}/{i['points']}"])
    c = d.get("concurrent")
    if c:
        for key, what in (("two_builds", "two `vss build --force` at once"),
                          ("ingest_and_build", "`vss ingest` and `vss build` at once")):
            r = c[key]
            refused = "; ".join(x.split(": ", 1)[-1] for x in r["refusals"])
            rows.append([what, f"exits {r['exits']}, no traceback"
                               + (f"; the other refused: \"{refused}\"" if refused
                                  else "; neither refused")
                               + f"; `vss verify` exit {r['verify_exit']}"])
        s = c["synthesize_during_rebuild"]
        rows.append(["`vss synthesize` three times while `vss build --force` runs",
                     f"exits {[x['exit'] for x in s['runs']]} (build still running: "
                     f"{[x['build_running'] for x in s['runs']]}), build exit "
                     f"{s['build_exit']}"])
    lo = d.get("loaded")
    if lo:
        rows.append([f"{lo['builds']} `vss build --force` at once beside {lo['cpu_hogs']} "
                     "CPU-bound processes (on copies)",
                     f"exits {lo['exits']}; arrays equal to v0001 bit for bit "
                     f"{sum(lo['equal_to_v0001'])}/{lo['builds']}"])
    return _table(["experiment", "result"], rows) + _note(
        "whole process (every step a separate `vss` process, killed with SIGKILL from "
        "outside)", "python bench/bench_faults.py")


def _heldout(key: str) -> str:
    """The held-out protocol's table of one corpus (``bench_quality.py --parts loo``)."""
    run = _load("quality_heldout")[key]
    loo, proto = run["loo"], run["loo"]["protocol"]
    sel = loo["selection"]
    split = loo["split"]

    def iv(d):
        return f"[{d['lo']:+.3f}, {d['hi']:+.3f}]" if d.get("lo") is not None else ""

    rows = []
    for m in ("viterbi", "context", "trajectory", "trajectory-only", "paper", "greedy",
              "random"):
        if m not in proto:
            continue
        r = proto[m]
        name = {"viterbi": f"viterbi (the default: {sel['target_cost']} cost, weight "
                           f"{float(sel.get('trajectory_weight', sel['context_weight'])):g})",
                "context": f"context (weight {float(sel['context_weight']):g})"}.get(m, m)
        dg = r.get("diff_greedy") or {}
        rows.append([name, f"{r['ratio']['mean']:.3f}", iv(r["ratio"]).replace("+", ""),
                     "0" if m == "greedy" else f"{dg.get('mean', float('nan')):+.3f}",
                     "" if m == "greedy" else iv(dg),
                     f"{r.get('rest_silence_mouth', float('nan')):.3f}"])
    b = run.get("bound", {}).get("ratio")
    tail = (f"\n\nLower bound (per target phone the closest same-class tuning-part segment, "
            f"looking at the truth): {b['mean']:.3f} [{b['lo']:.3f}, {b['hi']:.3f}].") if b else ""
    head = (f"{run['generator']} corpus, {run['frames']:,} frames, seed {run['seed']}: test "
            f"sessions {', '.join(split['test_sessions'])} ({proto['viterbi']['ratio']['n']} "
            f"test utterances), selection chosen on the {sel['chosen']}; metric "
            f"{proto['metric'].replace('_', ' ')}, mean ratio to random same-class units, "
            "bootstrap 95 % intervals, the difference to greedy paired by utterance.\n\n")
    return head + _table(["method", "mean ratio to random", "95 % interval",
                          "minus greedy (paired)", "95 % interval", "rest-silence mouth error"],
                         rows) + tail + _note(
        "test split only: nothing selection uses was fitted on its sentences",
        f"python bench/bench_quality.py --generator {run['generator']}"
        + (" --small" if "small" in key else "") + f" --frames {run['frames']} "
        "--parts loo,variants,bound")


def heldout_summary() -> str:
    """The README's view of the held-out tables: per generator the default, greedy and
    the paper's Viterbi, their paired difference, and the lower bound."""
    return _summary_rows(
        (("rig-small-5400-s7", "the rig (tuned on its tuning split)"),
         ("rig2-5400-s7", "rig2 (a second generator, never tuned on)")),
        "python bench/bench_quality.py --generator rig --small --frames 5400 --parts "
        "loo,variants,bound; the same with --generator rig2")


def heldout_fresh() -> str:
    """The same view on fresh corpora (seed 11) that no figure had been seen on when
    the defaults were last chosen."""
    return _summary_rows(
        (("rig-small-5400-s11", "the rig, a fresh corpus (seed 11)"),
         ("rig2-5400-s11", "rig2, a fresh corpus (seed 11)")),
        "python bench/bench_quality.py --generator rig --small --frames 5400 --seed 11 "
        "--parts loo,bound; the same with --generator rig2")


def _summary_rows(keys, command: str) -> str:
    rows = []
    for key, name in keys:
        run = _load("quality_heldout")[key]
        proto = run["loo"]["protocol"]
        n = proto["viterbi"]["ratio"]["n"]

        def r(m, proto=proto):
            d = proto[m]["ratio"]
            return f"{d['mean']:.3f} [{d['lo']:.3f}, {d['hi']:.3f}]"
        dg = proto["viterbi"]["diff_greedy"]
        bound = run.get("bound", {}).get("ratio", {}).get("mean")
        rows.append([name, str(n), r("viterbi"), r("greedy"), r("paper"),
                     f"{dg['mean']:+.3f} [{dg['lo']:+.3f}, {dg['hi']:+.3f}]",
                     "" if bound is None else f"{bound:.3f}"])
    return _table(["test split of", "utterances", "vss default", "greedy tiles",
                   "paper's Viterbi", "default - greedy (paired)", "lower bound"], rows) + _note(
        "true mouth error of the frames played, as a ratio to random same-class units "
        "(1 = random, lower is better), mean with a bootstrap 95 % interval", command)


def heldout_rig() -> str:
    return _heldout("rig-small-5400-s7")


def heldout_rig2() -> str:
    return _heldout("rig2-5400-s7")


def _mib(x) -> str:
    return f"{_n(x, 0)} MiB"


def _bytes(x) -> str:
    return f"{x / 1e9:,.2f} GB" if x >= 1e8 else f"{x / 1e6:,.1f} MB"


def cluster() -> str:
    d = _load("cluster")
    stages = ("pose", "similarity", "transitions", "graph", "selection")
    rows = []
    for n, r in sorted(d.get("builds", {}).items(), key=lambda kv: int(kv[0])):
        for label, key in (("`vss build --scheduler`", "vss_build"),
                           ("Prefect flow, `scheduler=`", "flow")):
            b = r.get(key)
            if not b:
                continue
            c, st = b["cluster"], b["stages"]
            workers = sorted(k for k in c if k.startswith("worker-"))
            units = b["figures"].get("graph", {}).get("units")
            rows.append([_n(int(n), 0), "—" if units is None else _n(units, 0), label]
                        + [_n(st[s]) if s in st else "—" for s in stages]
                        + [f"**{_n(b['client']['wall_s'])}**", _mib(b["client"]["peak_rss_mib"]),
                           _mib(c["scheduler"]["peak_rss_mib"]),
                           " / ".join(_n(c[w]["worker_peak_rss_mib"], 0) for w in workers)
                           + " MiB",
                           _bytes(b["disk_bytes"].get("transitions", 0)),
                           _bytes(b["disk_bytes"].get("graph", 0))])
    out = _table(["frames", "units", "run", *(f"{s} s" for s in stages), "whole process s",
                  "client peak RSS", "scheduler", "workers", "P on disk", "graph on disk"],
                 rows)
    g, ex = d.get("growth"), d.get("extrapolated")
    if g and ex:
        n1, n2, n3 = g["from_frames"], g["to_frames"], ex["frames"]
        key = f"at_{n3}_extrapolated"
        grow = []
        for part, fmt in (("stages", lambda v: f"{_n(v)} s"),
                          ("peak_rss_mib", _mib), ("disk_bytes", _bytes)):
            for k, r in g[part].items():
                if part == "stages" and k == "total":
                    k = "total (the version's stages)"
                if part == "disk_bytes" and k not in ("transitions", "graph"):
                    continue
                if part == "peak_rss_mib" and k.endswith("nanny"):
                    continue
                label = {"stages": "", "peak_rss_mib": "peak RSS, ",
                         "disk_bytes": "on disk, "}[part] + k
                e = r["exponent"]
                grow.append([label, fmt(r["small"]), fmt(r["large"]), _x(r["ratio"]),
                             "—" if e is None else f"{e:.2f}",
                             "—" if r.get(key) is None else fmt(r[key])])
        out += "\n\n" + _table(["figure", f"{_n(n1, 0)}", f"{_n(n2, 0)}", "ratio",
                                 f"exponent log(ratio)/log({n2 // 1000}/{n1 // 1000})",
                                 f"{_n(n3, 0)}: *extrapolated, not measured*"], grow)
        out += (f"\n\nThe {_n(n3, 0)}-frame total and wall are the sums of the stages' "
                "extrapolations (the total's own exponent would give "
                f"{_n(g['stages']['total'].get('by_own_exponent', 0), 0)} s).  A dense float32 "
                f"(F, F) transition matrix at {_n(n3, 0)} frames is "
                f"{_bytes(ex['dense_P_float32_bytes'])} (*not built*).")
        full = ex.get("full_resolution", {}).get("stages", {})
        if full:
            out += "\n\n" + _table(
                ["stage, full resolution", "18,000 measured (build.json, local)",
                 "60,000 by the exponent", "180,000 by the exponent", "60,000 per frame",
                 "180,000 per frame"],
                [[s, f"{_n(r['full_res_18000_measured_s'])} s",
                  f"{_n(r['full_res_60000_extrapolated_s'], 0)} s",
                  f"{_n(r[f'full_res_{n3}_extrapolated_s'], 0)} s",
                  f"{_n(r['full_res_60000_linear_s'], 0)} s",
                  f"{_n(r[f'full_res_{n3}_linear_s'], 0)} s"]
                 for s, r in full.items()])
            out += ("\n\nThe last four columns are *extrapolated, not measured*: the "
                    "full-resolution 18,000-frame stage time of `bench/results/build.json` "
                    "(a local build, no cluster) times (n / 18,000) to the exponent measured "
                    "here, or times n / 18,000.")
            _load("build")
    la = d.get("load_average_at_start")
    busy = f"; 1-minute load average at the start {la[0]:.1f}" if la else ""
    made = d.get("provenance", {}).get("builds", {}).get("commit", "")
    if made:
        busy += f"; the builds measured with commit {made.split()[0]}"
    return out + _note("whole process (`vss build` and the flow's child process timed from "
                       "outside; stage seconds as the version records them; peak RSS "
                       "`VmHWM` of each process, the client's from `wait4`), a fresh cluster "
                       f"of a `dask scheduler` and {d['cluster_setup']['workers']} single-thread "
                       "`dask worker` processes for each build, 40×40 depth, 64×64 texture"
                       + busy, "python bench/bench_cluster.py")


def import_meshes() -> str:
    """``vss import-meshes`` rates per route and sequence length, the rig's direct render
    beside them, and the previous code's runs where the benchmark had a baseline."""
    d = _load("import")
    rows = []
    for r in d["rows"]:
        rows.append([r["what"], _n(r["source_frames"], 0), _n(r["n_frames"], 0),
                     _n(r["seconds"], 2), f"**{_n(r['frames_per_s'])}**",
                     _n(r["cpu_ms_per_frame"]), _n(r["frames_per_s_2_idle_cores"]),
                     _n(r["peak_rss_mib"], 0)])
    out = _table(["what", "source frames (60 fps)", "session frames (25 fps)", "wall s",
                  "frames/s", "CPU ms/frame", "frames/s if both cores were free",
                  "peak RSS MiB"], rows)
    base = d.get("baseline")
    if base:
        out += "\n\n" + _table(
            ["`vss import-meshes` (the CLI)", "this code, median wall", "previous code "
             f"({base['commit'].split()[0]}), alternating", "speed-up"],
            [[c["what"], f"{_n(c['ours_s'], 2)} s", f"{_n(c['baseline_s'], 2)} s",
              _x(c["baseline_s"] / c["ours_s"])] for c in base["runs"]])
    la = d.get("load_average", [0.0])[0]
    return out + _note(
        f"whole processes, {_n(d['vertices'], 0)}-vertex face with 512×512 PNG textures "
        f"(per frame for scans and for the registered array), {d['workers']} workers, "
        f"1-minute load average {la:.1f} at the end; the rate of a longer sequence spreads "
        "the process's start (imports, the compiled kernels) over more frames",
        "python bench/bench_import.py --frames 120,480,1200"
        + (" --baseline CHECKOUT" if base else ""))


TABLES = {f.__name__: f for f in (ingest, build, peers, side_by_side, graph, incremental,
                                  synthesize, plan, quality, speech, speech_checks, warm,
                                  viewer, faults, heldout_rig, heldout_rig2, heldout_summary,
                                  heldout_fresh, cluster, import_meshes)}


def render(text: str) -> tuple[str, list[str]]:
    """README text with every ``bench:`` block regenerated; and the names of blocks
    whose table is unknown or whose JSON is missing."""
    problems = []

    def one(m):
        name = m.group("name")
        if name not in TABLES:
            problems.append(f"{name}: no such table (known: {sorted(TABLES)})")
            return m.group(0)
        try:
            _READ.clear()
            body = TABLES[name]().strip() + "\n" + _source()
        except FileNotFoundError as err:
            problems.append(f"{name}: {err.filename} missing; run its benchmark")
            return m.group(0)
        return m.group(1) + body + m.group(4)

    return _BLOCK.sub(one, text), problems


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--check", action="store_true", help="Only compare; exit 1 on a difference.")
    args = ap.parse_args(argv)
    status = 0
    for page in PAGES:
        text = page.read_text()
        new, problems = render(text)
        rel = page.relative_to(ROOT)
        for p in problems:
            print(f"error: {rel}: {p}", file=sys.stderr)
        status |= bool(problems)
        if new == text:
            continue
        if args.check:
            names = [m.group("name") for m in _BLOCK.finditer(text) if m.group(0) not in new]
            print(f"{rel} disagrees with bench/results for: {', '.join(names)}; run "
                  "'python bench/readme_tables.py'", file=sys.stderr)
            status = 1
        else:
            page.write_text(new)
            print(f"{rel}: tables rewritten from {RESULTS}")
    return status


if __name__ == "__main__":
    sys.exit(main())
