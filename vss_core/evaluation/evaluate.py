"""``vss evaluate``: held-out resynthesis of the test split, scored as a viewer sees it.

The corpus is split into tuning and test parts (:mod:`vss_core.evaluation.protocol`;
the split the build tuned selection on, recorded in the version).  Each test sentence
(a run of speech between pauses of at least ``min_pause_s``, with the pauses around
it) is synthesised from the *tuning part alone* -- every unit and frame of the test
part is excluded, and the models selection uses are fitted without them -- with its
own phone timings, by each method (:data:`~vss_core.synthesis.planning.METHODS`: the
default, the context and trajectory costs, the trajectory alone, the paper's
transition-only Viterbi, greedy tile matching, random units of the right class), and
compared frame by frame with what was captured:

* ``true_mouth`` (the headline, on the synthetic rig): the error of the *true* mouth
  state (opening, width, protrusion, closure from the rig's ``ground_truth.csv``, each
  in units of its spread over the corpus) of the played frames against the left-out
  sentence's own, and ``true_mouth_ratio``: that error over random selection's;
* ``mouth_texture`` / ``mouth_depth``: texture RMSE (linear RGB) and depth RMSE (mm)
  in the mouth region of the head-stabilised frames -- the box where open vowels and
  lip closures differ most (:func:`mouth_box`, found from the data) -- on any corpus;
* ``head_jump_mm``: at every join, how far the head moves between the two output
  frames (the rigid region registered from one onto the other,
  :func:`vss_core.similarity.pose.rigid_jump_mm`), on the frames as played (head
  stabilised); ``head_jump_px`` the same in pixels of the 480-pixel preview at the
  face's depth; ``head_jump_captured_mm`` what the joins would show with the frames
  played as captured (the difference of their captured head poses);
* ``joins_per_s`` and ``join_cost`` (mean ``-ln P`` of the joins);
* ``pca_error_rel``: distance to the captured frame in the similarity space over the
  mean pairwise distance (the metric's own space: secondary).

The capture's own frame-to-frame head motion (median, mm and preview px) is reported
beside the head jumps.  Random selection is averaged over ``random_seeds`` seeds.
``protocol`` holds the headline: per method the mean per-utterance ratio to random
(true mouth, or mouth texture without truth) with a seeded bootstrap 95 % interval,
the paired per-utterance difference to greedy with its interval, and the true mouth
error in rest silences (target silences at the ends or of at least
:data:`~vss_core.synthesis.planning.REST_PAUSE_S`) and in all silences.
Results go to ``evaluation.md``, ``evaluation.json`` and ``evaluation.png``.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from ..corpus.store import report_dir
from ..corpus.versions import open_stage
from ..errors import CorpusError
from ..params import RenderParams
from ..progress import Progress
from ..similarity.pose import rigid_displacement, rigid_jump_mm
from ..synthesis.planning import METHODS, REST_PAUSE_S, Planner
from ..synthesis.playback import PlaybackFrames
from .protocol import bootstrap_mean, make_split
from .sentences import Sentence, read_intervals, sentence_target, spread_pick
from .truth import load_ground_truth

__all__ = ["mouth_box", "evaluate", "markdown", "METRICS", "preview_px_per_mm",
           "protocol_summary"]

METRICS = ("true_mouth", "true_mouth_ratio", "rest_silence_mouth", "silence_mouth",
           "mouth_texture", "mouth_texture_ratio", "mouth_depth", "head_jump_mm", "head_jump_px", "head_jump_captured_mm",
           "joins_per_s", "join_cost", "pca_error_rel")


def preview_px_per_mm(depth_mm: float, render: RenderParams | None = None) -> float:
    """Preview pixels per mm of lateral motion at ``depth_mm`` from the camera."""
    r = render or RenderParams()
    return (r.height / 2) / ((depth_mm + r.camera_offset_mm) * math.tan(math.radians(r.fov_deg)
                                                                        / 2))


def mouth_box(fetch, units, max_frames: int = 150, level: float = 0.3) -> tuple:
    """The mouth in texture pixels, found from the data: the box around the pixels
    whose mean luminance differs most between open vowels and lip closures.

    Frames at the centres of units of viseme ``open`` and of viseme ``bilabial`` are
    averaged (up to ``max_frames`` each, evenly spread); head motion averages out (and
    is removed first when ``fetch`` stabilises), the jaw and lips do not.  Only pixels
    that are face in every frame read count (depth finite there): where an opening jaw
    moves the chin's outline across the background, the luminance changes most of all,
    but that is the face's silhouette, not its mouth.

    Parameters
    ----------
    fetch : callable
        Corpus frame -> (depth, texture), e.g. :class:`PlaybackFrames`.
    units : UnitTable
    max_frames : int
    level : float
        Pixels above this fraction of the largest difference define the box.

    Returns
    -------
    (r0, r1, c0, c1) int
        Half-open box in texture pixels.

    Raises
    ------
    CorpusError
        The corpus has no open-vowel or no bilabial units.
    """
    from scipy.ndimage import binary_erosion, uniform_filter

    from ..capture.phones import inventory

    inv = inventory()
    vis = np.array([inv.viseme(p) for p in units.phone], dtype=object)
    means = []
    face = None  # (H, W) bool: depth finite in every frame read
    for v in ("open", "bilabial"):
        centres = units.centre[vis == v]
        if not len(centres):
            raise CorpusError(f"no {v!r} units in the corpus: cannot locate the mouth")
        pick = np.unique(centres[np.linspace(0, len(centres) - 1, min(max_frames, len(centres)))
                                 .round().astype(int)])
        acc = None
        for f in np.sort(pick):
            depth, tex = fetch(int(f))
            lum = np.asarray(tex, dtype=np.float32).mean(axis=-1)
            acc = lum if acc is None else acc + lum
            ok = np.isfinite(np.asarray(depth))
            face = ok if face is None else face & ok
        means.append(acc / len(pick))
    diff = np.abs(means[0] - means[1])
    th, tw = diff.shape
    h, w = face.shape
    inside = face[(np.arange(th) * h // th)[:, None], (np.arange(tw) * w // tw)[None, :]]
    # away from the outline by two depth pixels: depth and texture sample it differently
    inside = binary_erosion(inside, iterations=2 * -(-tw // w))
    if inside.any():
        diff = np.where(inside, diff, 0.0)
    diff = uniform_filter(diff, size=5)
    rows, cols = np.nonzero(diff >= level * diff.max())
    return int(rows.min()), int(rows.max()) + 1, int(cols.min()), int(cols.max()) + 1


def _joins(path, units, prob) -> list[float]:
    """``P`` of every unit join (consecutive units that do not play on)."""
    return [float(prob[a, b]) for a, b in zip(path, path[1:])
            if not (b == a + 1 and units.session[a] == units.session[b])]


class _Scorer:
    """Per-run metrics of one sentence (its captured frames read once)."""

    def __init__(self, ev, s: Sentence, target):
        self.ev, self.s, self.target = ev, s, target
        lo, hi = s.frame0, s.frame0 + s.n_frames
        r0, r1, c0, c1 = ev.box
        d0, d1, e0, e1 = ev.dbox
        cap = [ev.play(f) for f in range(lo, hi)]
        self.cap_t = [np.asarray(t[r0:r1, c0:c1], np.float32) for _, t in cap]
        self.cap_d = [d[d0:d1, e0:e1] for d, _ in cap]

    def silence_masks(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """(n,) bool each: output frames in the target's rest silences, in any silence."""
        from ..capture.phones import SILENCE, inventory

        inv = inventory()
        tg = self.target
        t = np.arange(n) / self.ev.fps
        j = np.clip(np.searchsorted(np.asarray(tg.start), t, side="right") - 1, 0, len(tg) - 1)
        sil_pos = np.array([inv.merge_class(str(p)) == inv.merge_class(SILENCE)
                            for p in tg.phone])
        dur = np.asarray(tg.end) - np.asarray(tg.start)
        rest_pos = sil_pos & ((np.arange(len(tg)) == 0) | (np.arange(len(tg)) == len(tg) - 1)
                              | (dur >= REST_PAUSE_S))
        return rest_pos[j], sil_pos[j]

    def run(self, p) -> dict:
        ev, s = self.ev, self.s
        n = min(len(p.source), s.n_frames)
        src = p.source[:n]
        truth = np.arange(s.frame0, s.frame0 + n)
        r0, r1, c0, c1 = ev.box
        d0, d1, e0, e1 = ev.dbox
        mse_t, mse_d, frames = [], [], {}
        for j, a in enumerate(src):
            d, t = ev.play(int(a))
            frames[j] = d
            dt = np.asarray(t[r0:r1, c0:c1], np.float32) - self.cap_t[j]
            mse_t.append(float(np.mean(dt * dt)))
            dd = d[d0:d1, e0:e1] - self.cap_d[j]
            ok = np.isfinite(dd)
            mse_d.append(float(np.mean(dd[ok] ** 2)) if ok.any() else math.nan)
        out = {"frames": n, "mouth_texture": math.sqrt(np.mean(mse_t)),
               "mouth_depth": math.sqrt(np.nanmean(mse_d)) if np.isfinite(mse_d).any()
               else math.nan,
               "pca_error_rel": float(np.linalg.norm(ev.planner.y[src] - ev.planner.y[truth],
                                                     axis=1).mean() / ev.mean_d)}
        if ev.truth is not None:
            out["true_mouth"] = ev.truth.mouth_error(src, truth)
            tm = ev.truth
            err = np.sqrt((((tm.mouth[src] - tm.mouth[truth]) / tm.scale) ** 2).mean(axis=1))
            rest, sil = self.silence_masks(n)
            out["rest_silence_mouth"] = float(err[rest].mean()) if rest.any() else math.nan
            out["silence_mouth"] = float(err[sil].mean()) if sil.any() else math.nan
        joins = _joins(p.path, ev.planner.units, ev.planner.prob)
        out["joins_per_s"] = len(joins) / (n / ev.fps)
        out["join_cost"] = float(np.mean([-math.log(max(q, 1e-12)) for q in joins])) \
            if joins else 0.0
        at = [j for j in range(1, n) if p.rows[j]["jump"]]
        if ev.play.reference is not None and at:
            jumps = [rigid_jump_mm(frames[j - 1], frames[j], ev.play.reference) for j in at]
            jumps = [v for v in jumps if np.isfinite(v)]
            out["head_jump_mm"] = float(np.mean(jumps)) if jumps else math.nan
            out["head_jump_px"] = out["head_jump_mm"] * ev.px_per_mm
            pos = ev.rigid_pos
            out["head_jump_captured_mm"] = float(np.mean(
                [np.linalg.norm(pos[src[j]] - pos[src[j - 1]], axis=1).mean() for j in at]))
        return out


def evaluate(corpus, *, k: int = 40, methods=METHODS, version: str | None = None,
             min_pause_s: float = 0.25, seed: int = 0, random_seeds: int = 3, out=None,
             test_every: int | None = None,
             progress: Callable[[Progress], None] | None = None) -> dict:
    """Held-out evaluation of the unit-selection methods on the test split.

    Parameters
    ----------
    corpus : path-like
        A built corpus.
    k : int
        Test sentences evaluated at most (evenly spread over the test part).
    methods : sequence of str
    version : str, optional
    min_pause_s : float
        Shortest silence that separates sentences.
    seed : int
        Of the random baseline (sentence ``i``, repetition ``j`` uses
        ``seed + 1000 j + i``) and of the bootstrap.
    random_seeds : int
        Repetitions of the random baseline, averaged.
    out : path-like, optional
        Folder for ``evaluation.md/.json/.png`` (default: ``<corpus>.report``).
    test_every : int, optional
        The split (:func:`~vss_core.evaluation.protocol.make_split`); default: the one
        the version's selection was tuned with (3 when it records none).
    progress : callable, optional

    Returns
    -------
    dict
        ``protocol`` (per method the mean ratio to random with its bootstrap interval,
        the paired difference to greedy, silence errors), ``summary`` (per method the
        mean of every metric), ``sentences`` (every run), ``split``, ``mouth_box``,
        ``capture_step_mm`` / ``capture_step_px``, ``files`` ...

    Raises
    ------
    CorpusError
        Unbuilt corpus, or no test sentence.
    ValueError
        ``k`` or ``random_seeds`` below 1, or an unknown method.
    """
    if isinstance(k, bool) or not isinstance(k, int) or k < 1:
        raise ValueError(f"k is {k!r}; expected the number of sentences to evaluate, >= 1")
    if isinstance(random_seeds, bool) or not isinstance(random_seeds, int) or random_seeds < 1:
        raise ValueError(f"random_seeds is {random_seeds!r}; expected an integer >= 1")
    bad = [m for m in methods if m not in METHODS]
    if bad:
        raise ValueError(f"unknown method(s) {bad}; expected some of {list(METHODS)}")
    methods = tuple(methods)
    corpus = Path(corpus)
    ev = _Eval(corpus, version, min_pause_s, test_every)
    chosen = spread_pick(list(ev.split.test), k)
    exclude = list(ev.split.test_frames)
    results, curves = [], {}
    t0 = time.perf_counter()
    total = len(chosen) * len(methods)
    done = 0
    for si, s in enumerate(chosen):
        target = sentence_target(s, ev.ivs)
        scorer = _Scorer(ev, s, target)
        for m in methods:
            reps = range(random_seeds) if m == "random" else range(1)
            runs = []
            for j in reps:
                p = ev.planner.plan(target, m, seed=seed + 1000 * j + si,
                                    exclude_frames=exclude, warn=False)
                runs.append(scorer.run(p))
            keys = sorted(set().union(*runs), key=list(runs[0]).index)
            r = {key: float(np.nanmean([x.get(key, math.nan) for x in runs])) for key in keys}
            results.append({"sentence": si, "session": s.name, "start_s": s.start,
                            "method": m} | r)
            if si == 0:
                curves[m] = p
            done += 1
            if progress is not None:
                progress(Progress("evaluate", done, total, time.perf_counter() - t0))
    summary = _summary(results, methods)
    res = ev.record(chosen) | {"summary": summary, "sentences": results,
                               "protocol": protocol_summary(results, methods, seed=seed),
                               "seconds": time.perf_counter() - t0}
    out = Path(out) if out is not None else report_dir(corpus)
    out.mkdir(parents=True, exist_ok=True)
    files = {"json": out / "evaluation.json", "markdown": out / "evaluation.md",
             "picture": out / "evaluation.png"}
    files["json"].write_text(json.dumps(res, indent=1))
    files["markdown"].write_text(markdown(res))
    _picture(ev, curves, chosen[0], files["picture"])
    res["files"] = {k2: str(v) for k2, v in files.items()}
    return res


def protocol_summary(results: list, methods, *, seed: int = 0) -> dict:
    """Per method: the mean per-utterance ratio to random with a bootstrap 95 % interval,
    the paired per-utterance difference to greedy with its interval, and the mean
    silence errors.

    Parameters
    ----------
    results : list of dict
        Rows of :func:`evaluate` (``sentence``, ``method`` and the metrics).
    methods : sequence of str
    seed : int
        Of the bootstrap (each method's interval uses ``seed``; paired differences
        ``seed + 1``).

    Returns
    -------
    dict
        ``metric`` (``true_mouth`` or ``mouth_texture``) and, per method,
        ``{"ratio": {mean, lo, hi, n}, "diff_greedy": {...}, "rest_silence_mouth",
        "silence_mouth"}`` (no ``ratio`` without a random baseline).
    """
    by = {}
    for r in results:
        by.setdefault(r["sentence"], {})[r["method"]] = r
    metric = "true_mouth" if any("true_mouth" in r for r in results) else "mouth_texture"
    out: dict = {"metric": metric}
    if "random" not in methods:
        return out
    ratio = {m: [] for m in methods}
    for runs in by.values():
        base = runs["random"].get(metric, math.nan)
        for m in methods:
            v = runs.get(m, {}).get(metric, math.nan)
            ratio[m].append(v / base if base and math.isfinite(base) else math.nan)
    for m in methods:
        entry = {"ratio": bootstrap_mean(ratio[m], seed=seed)}
        if "greedy" in ratio:
            entry["diff_greedy"] = bootstrap_mean(np.asarray(ratio[m]) -
                                                  np.asarray(ratio["greedy"]), seed=seed + 1)
        for key in ("rest_silence_mouth", "silence_mouth"):
            vals = [runs[m].get(key, math.nan) for runs in by.values() if m in runs]
            if np.isfinite(vals).any():
                entry[key] = float(np.nanmean(vals))
        out[m] = entry
    return out


class _Eval:
    """What every sentence of one evaluation shares (one version, loaded once)."""

    def __init__(self, corpus: Path, version, min_pause_s: float, test_every):
        self.planner = Planner(corpus, version)
        snap = self.planner.attrs
        self.fps = float(snap["fps"])
        self.ivs = read_intervals(corpus, snap["n_intervals"])
        sel = snap.get("selection", {})
        tuned = sel.get("split", {}).get("test_every")
        every = int(test_every if test_every is not None else tuned or 3)
        self.split = make_split(snap, self.ivs, test_every=every, min_pause_s=min_pause_s)
        self.sentences = list(self.split.tuning) + list(self.split.test)
        # the weights were chosen without the test part only if the build tuned them on
        # this very split (a given weight chose nothing)
        self.weights_honest = (sel.get("chosen") == "given" or
                               (sel.get("split", {}).get("test_frames") ==
                                self.split.to_dict()["test_frames"]))
        if not self.split.test or not self.split.tuning:
            raise CorpusError(f"{corpus}: the split (every {every}th session or sentence "
                              f"is test) gives {len(self.split.test)} test and "
                              f"{len(self.split.tuning)} tuning sentence(s) (speech between "
                              f"pauses of >= {min_pause_s} s); need at least one of each")
        self.corpus, self.min_pause_s = corpus, min_pause_s
        self.mean_d = float(open_stage(corpus, "transitions", self.planner.version)
                            .attrs["mean_distance"])
        self.truth = load_ground_truth(corpus, snap)
        self.play = PlaybackFrames(corpus, self.planner.version, cache=4)
        self.box = mouth_box(self.play, self.planner.units)
        th, tw = snap["texture_shape"]
        h, w = snap["depth_shape"]
        r0, r1, c0, c1 = self.box
        self.dbox = (r0 * h // th, -(-r1 * h // th), c0 * w // tw, -(-c1 * w // tw))
        ref = self.play.reference
        self.capture_step_mm = self.px_per_mm = math.nan
        if ref is not None:
            self.rigid_pos = rigid_displacement(ref, self.play.track)
            steps = []
            for s in snap["sessions"]:
                a, b = int(s["frame_start"]), int(s["frame_start"]) + int(s["n_frames"])
                steps.append(np.linalg.norm(np.diff(self.rigid_pos[a:b], axis=0),
                                            axis=2).mean(axis=1))
            self.capture_step_mm = float(np.median(np.concatenate(steps)))
            self.px_per_mm = preview_px_per_mm(float(np.nanmedian(ref.depth)))

    def record(self, chosen) -> dict:
        r0, r1, c0, c1 = self.box
        sel = self.planner.attrs.get("selection", {})
        return {"corpus": str(self.corpus), "version": self.planner.version, "k": len(chosen),
                "sentences_available": len(self.split.test), "min_pause_s": self.min_pause_s,
                "split": self.split.to_dict(), "weights_tuned_without_test": self.weights_honest,
                "selection": {key: sel.get(key) for key in ("chosen", "target_cost",
                                                             "context_weight",
                                                             "trajectory_weight")},
                "trajectory_weight": self.planner.trajectory_weight,
                "target_cost": self.planner.target_cost,
                "mouth_box": {"rows": [r0, r1], "cols": [c0, c1]}, "fps": self.fps,
                "mean_distance": self.mean_d, "ground_truth": self.truth is not None,
                "stabilised": self.play.stabilised,
                "context_weight": self.planner.context_weight,
                "capture_step_mm": self.capture_step_mm,
                "capture_step_px": self.capture_step_mm * self.px_per_mm,
                "preview_px_per_mm": self.px_per_mm}


def _summary(results: list, methods) -> dict:
    summary = {}
    for m in methods:
        rows = [r for r in results if r["method"] == m]
        keys = [key for key in METRICS if any(key in r for r in rows)]
        summary[m] = {key: float(np.nanmean([r.get(key, math.nan) for r in rows]))
                      for key in keys}
    if "random" in summary:
        base = summary["random"]
        for v in summary.values():
            for key in ("true_mouth", "mouth_texture"):
                if key in v and base.get(key):
                    v[f"{key}_ratio"] = v[key] / base[key]
    return summary


def _fmt(v, spec=".3f") -> str:
    return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else \
        format(v, spec)


def _ci(d: dict | None, spec=".3f") -> str:
    if not d or not d.get("n"):
        return "-"
    return f"{_fmt(d['mean'], spec)} [{_fmt(d['lo'], spec)}, {_fmt(d['hi'], spec)}]"


def markdown(res: dict) -> str:
    """The evaluation as Markdown: the test-split protocol table, then every metric."""
    truth = ("true mouth state from the rig's ground truth" if res["ground_truth"]
             else "no ground truth (not a synthetic-rig corpus): true mouth columns empty")
    frames = ("head-stabilised frames" if res["stabilised"] else "frames as captured "
              "(the version has no head poses)")
    sp = res["split"]
    nth = {2: "2nd", 3: "3rd"}.get(sp["test_every"], f"{sp['test_every']}th")
    where = (f"sessions {', '.join(sp['test_sessions'])} (every {nth} session)"
             if sp["rule"] == "session" else f"every {nth} sentence")
    honest = ("chosen by the build on the tuning part of this split" if
              res.get("weights_tuned_without_test") else
              "NOT chosen on this split (older build or another split): the weights may "
              "have seen test sentences")
    sel = res.get("selection") or {}
    pr = res.get("protocol", {})
    metric = pr.get("metric", "true_mouth")
    lines = [f"# Held-out evaluation: {res['corpus']} ({res['version']})", "",
             f"**Every figure below is test-only.** Test part: {where}, "
             f"{sp['test_sentences']} sentences ({res['k']} evaluated); tuning part: "
             f"{sp['tuning_sentences']} sentences of {', '.join(sp['tuning_sessions'])}. "
             "Each test sentence is synthesised from the tuning part alone (no unit or frame "
             "of the test part; class statistics and the trajectory predictor fitted "
             f"without it) with its own phone timings ({truth}; mouth region measured in "
             f"{frames}: rows {res['mouth_box']['rows']}, columns "
             f"{res['mouth_box']['cols']} of the texture). Selection's target cost and "
             f"weights ({sel.get('target_cost') or res.get('target_cost')}; context "
             f"{res['context_weight']:g}, trajectory {res.get('trajectory_weight', 1):g}): "
             f"{honest}.", "",
             f"Ratio: per test utterance, the method's {metric.replace('_', ' ')} error over "
             "random selection's (averaged over seeds); mean over utterances with a seeded "
             "bootstrap 95 % interval. Difference: paired per utterance, method minus "
             "greedy (negative: better than greedy).", "",
             "| method | ratio to random [95 %] | minus greedy [95 %] | rest silence "
             "mouth error | all silences |", "|---|---|---|---|---|"]
    for m in res["summary"]:
        e = pr.get(m, {})
        lines.append(f"| {m} | {_ci(e.get('ratio'))} | {_ci(e.get('diff_greedy'), '+.3f')} "
                     f"| {_fmt(e.get('rest_silence_mouth'))} | {_fmt(e.get('silence_mouth'))} |")
    head = ("| method | true mouth error | / random | mouth texture RMSE | / random | "
            "mouth depth RMSE (mm) | head jump at joins (mm / preview px) | "
            "as captured (mm) | joins / s | join cost (-ln P) | similarity error / mean "
            "distance |")
    lines += ["", "Means over the test utterances (ratios here: of the means). Lower is "
              "better in every column.", "",
              f"The capture's own frame-to-frame head motion: median "
              f"{_fmt(res['capture_step_mm'])} mm = {_fmt(res['capture_step_px'], '.2f')} "
              "preview px.", "", head, "|---|---|---|---|---|---|---|---|---|---|---|"]
    for m, v in res["summary"].items():
        jump = (f"{_fmt(v.get('head_jump_mm'))} / {_fmt(v.get('head_jump_px'), '.2f')}"
                if "head_jump_mm" in v else "-")
        lines.append(
            f"| {m} | {_fmt(v.get('true_mouth'), '.4f')} | {_fmt(v.get('true_mouth_ratio'))} "
            f"| {_fmt(v.get('mouth_texture'), '.4f')} | {_fmt(v.get('mouth_texture_ratio'))} "
            f"| {_fmt(v.get('mouth_depth'))} | {jump} | "
            f"{_fmt(v.get('head_jump_captured_mm'))} | {_fmt(v.get('joins_per_s'), '.2f')} | "
            f"{_fmt(v.get('join_cost'))} | {_fmt(v.get('pca_error_rel'))} |")
    return "\n".join(lines) + "\n"


def _picture(ev: _Eval, plans: dict, s: Sentence, path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    from ..render.preview import to_display

    fig, (tx, ax) = plt.subplots(1, 2, figsize=(11, 3.4), width_ratios=[1, 3.2])
    tx.imshow(to_display(ev.play(s.frame0)[1]))
    r0, r1, c0, c1 = ev.box
    tx.add_patch(Rectangle((c0 - 0.5, r0 - 0.5), c1 - c0, r1 - r0, fill=False, ec="yellow",
                           lw=1.5))
    tx.set_title("mouth box (stabilised texture)", fontsize=9)
    tx.set_xticks([])
    tx.set_yticks([])
    styles = {"viterbi": dict(color="tab:blue", lw=2), "paper": dict(color="tab:purple"),
              "context": dict(color="tab:cyan"), "trajectory": dict(color="tab:green"),
              "trajectory-only": dict(color="tab:olive", ls=":"),
              "greedy": dict(color="tab:orange"), "random": dict(color="tab:gray", ls="--")}
    for name, p in plans.items():
        n = min(len(p.source), s.n_frames)
        truth = np.arange(s.frame0, s.frame0 + n)
        if ev.truth is not None:
            a = ev.truth.mouth[p.source[:n]]
            b = ev.truth.mouth[truth]
            err = np.sqrt((((a - b) / ev.truth.scale) ** 2).mean(axis=1))
        else:
            err = np.linalg.norm(ev.planner.y[p.source[:n]] - ev.planner.y[truth], axis=1)
        ax.plot(np.arange(n) / ev.fps, err, label=name, **styles.get(name, {}))
    ax.set_xlabel("time in the sentence (s)")
    ax.set_ylabel("true mouth error (spreads)" if ev.truth is not None
                  else "distance to the captured\nframe (similarity space)")
    ax.set_title(f"test sentence {s.name} at {s.start:.2f} s, from the tuning part",
                 fontsize=10)
    ax.legend(fontsize=8, ncol=4)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
