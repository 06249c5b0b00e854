"""Synthesis quality as a viewer sees it, on the held-out protocol, on two generators.

Parts (``--parts``, default all), on a direct-mode corpus of ``--frames`` frames from
``--generator`` (``rig``: the project's rig, full resolution unless ``--small``, head
motion a slow drift of a few mm and degrees plus jitter; ``rig2``: the second,
structurally different generator of :mod:`vss_core.rig2`, never tuned on), built in a
fresh process:

* ``pose``     head-pose recovery against the rig's known motion (rig only): per frame
               the translation error (mm, at the face's centre) and the rotation error
               (degrees) once the reference's own pose is taken out;
* ``loo``      ``vss evaluate`` itself (one code path): the test split's sentences
               (every 3rd session), each synthesised from the tuning part alone, by every
               method; per method the mean per-utterance ratio to random with a seeded
               bootstrap 95 % interval and the paired difference to greedy, rest-silence
               errors, mouth-region errors, head jumps at joins;
* ``variants`` selection variants scored on the *tuning* split only (its folds, each
               resynthesised without itself and without the test part), on the true
               mouth state: how the defaults were chosen (never on test sentences, never
               on ``rig2``);
* ``bound``    the lower bound: per target phone the same-class tuning-part segment
               closest to the truth (looks at the truth), ratio to random;
* ``preview``  the head jump a viewer sees in the 480x480 preview: the face's centroid
               in rendered frames at joins, against the capture's own frame-to-frame
               motion rendered as captured; stabilised playback drawn as ``vss
               synthesize`` draws it (each frame's mesh moved by its stabilising map),
               from the resampled stabilised maps (what the EXR frames hold), and
               playback as captured.

Figures are printed and written to ``bench/results/quality.json`` (full-resolution rig)
or ``bench/results/quality_heldout.json`` (``--small``, ``rig2``); corpora live under
``--workdir`` (default /tmp/vss-bench), never in git.  The tables of docs/quality.md
come from::

    python bench/bench_quality.py --generator rig --small --frames 5400 --parts loo,variants,bound
    python bench/bench_quality.py --generator rig2 --frames 5400 --parts loo,variants,bound
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np
from common import RESULTS_DIR, Bench, child

RESULTS = RESULTS_DIR / "quality.json"
HELD_OUT = RESULTS_DIR / "quality_heldout.json"
"""Runs on --small or rig2 corpora (docs/quality.md); full-resolution rig runs stay in
RESULTS (the README's tables read it)."""
SMALL = {"depth_shape": (60, 60), "texture_shape": (64, 64)}


def corpus_path(workdir: Path, frames: int, seed: int, generator: str = "rig",
                small: bool = False) -> Path:
    tag = "" if generator == "rig" and not small else f"-{generator}{'-small' if small else ''}"
    path = workdir / f"corpus-quality{tag}-{frames}-s{seed}"
    if not (path / "zarr.json").exists():
        t = time.perf_counter()
        if generator == "rig":
            from vss_core.rig.capture import write_direct_corpus
            from vss_core.rig.params import RigParams

            params = RigParams(**SMALL) if small else None
            write_direct_corpus(path, frames, seed=seed, params=params,
                                sentences_per_session=10)
        else:
            from vss_core.rig2.capture import write_direct_corpus as write2

            write2(path, frames, seed=seed, sentences_per_session=10, **SMALL)
        print(f"  wrote {frames}-frame {generator} corpus in {time.perf_counter() - t:.0f} s",
              flush=True)
    return path


def child_build(corpus: str) -> dict:
    """A whole default build (run in a fresh process)."""
    from vss_core.build import build

    t = time.perf_counter()
    rep = build(corpus, force=True)
    return {"seconds": time.perf_counter() - t, "stage_seconds": rep.seconds,
            "pose": rep.figures["pose"], "context_weight": rep.figures["context_weight"],
            "selection": rep.figures.get("selection"), "explained": rep.figures["explained"]}


def part_pose(corpus: Path, seed: int) -> dict:
    """Pose error against the rig's true head poses (the face model of the corpus's
    seed gives the true rotation centre)."""
    from vss_core.corpus.versions import open_stage, version_attrs
    from vss_core.evaluation.truth import load_ground_truth
    from vss_core.geometry import rotation_angles, rotation_matrix
    from vss_core.rig.face import FaceModel
    from vss_core.rig.params import RigParams
    from vss_core.similarity.store import read_pose

    snap = version_attrs(corpus)
    ref, track = read_pose(open_stage(corpus, "pose"))
    truth = load_ground_truth(corpus, snap)
    c_true = FaceModel(RigParams(), seed).rotation_centre
    r_est, c_est = track.matrices(), ref.centre
    rel_r, rel_t = [], []
    for f in range(len(track)):
        rt = rotation_matrix(truth.pose[f, 3:])
        rel_r.append(r_est[f].T @ rt)
        rel_t.append(r_est[f].T @ (c_true + truth.pose[f, :3] - c_est - track.translation[f]
                                   - rt @ c_true) + c_est)
    u, _, vt = np.linalg.svd(np.sum(rel_r, axis=0))
    r0, t0 = u @ vt, np.median(rel_t, axis=0)
    t_err = np.array([np.linalg.norm((rel_r[f] - r0) @ c_est + rel_t[f] - t0)
                      for f in range(len(track))])
    r_err = np.array([np.abs(rotation_angles(rel_r[f] @ r0.T)).max() for f in range(len(track))])
    motion = np.linalg.norm(truth.pose[:, :3] - truth.pose[:, :3].mean(axis=0), axis=1)

    def stats(v):
        return {"median": round(float(np.median(v)), 4), "p95": round(float(np.percentile(v, 95)), 4),
                "max": round(float(v.max()), 4)}

    out = {"frames": len(track), "valid": int(track.valid.sum()),
           "translation_error_mm": stats(t_err), "rotation_error_deg": stats(r_err),
           "true_motion_mm": stats(motion),
           "true_rotation_deg": stats(np.abs(truth.pose[:, 3:] - truth.pose[:, 3:].mean(0)).max(1))}
    print(json.dumps(out, indent=1), flush=True)
    return out


def part_loo(corpus: Path, k: int) -> dict:
    from vss_core.evaluation.evaluate import evaluate

    t = time.perf_counter()
    res = evaluate(corpus, k=k, random_seeds=5, out=corpus.parent / (corpus.name + ".eval"))
    out = {"k": res["k"], "sentences_available": res["sentences_available"],
           "split": {key: v for key, v in res["split"].items()
                     if key not in ("test_frames", "test_sentence_starts")},
           "selection": res["selection"],
           "weights_tuned_without_test": res["weights_tuned_without_test"],
           "context_weight": res["context_weight"], "capture_step_mm": res["capture_step_mm"],
           "capture_step_px": res["capture_step_px"], "protocol": res["protocol"],
           "summary": res["summary"], "seconds": round(time.perf_counter() - t, 1)}
    print(json.dumps({"protocol": out["protocol"], "selection": out["selection"]}, indent=1),
          flush=True)
    return out


VARIANTS = (
    ("paper", {}), ("greedy", {}),
    *(("context", {"context_weight": w}) for w in (0.25, 1.0, 4.0)),
    *(("trajectory", {"trajectory_weight": w}) for w in (0.5, 1.0, 2.0, 4.0, 8.0)),
    *(("trajectory-only", {}),),
    ("viterbi", {}), ("viterbi", {"rest_silence": False}),
)


def _scorer(planner, truth, target, s, si: int, exclude):
    """The true mouth error of a plan against sentence ``s``'s own frames, and random
    selection's mean error over 5 seeds (the ratio's denominator)."""
    ref = np.arange(s.frame0, s.frame0 + s.n_frames)

    def err(p):
        n = min(len(p.source), s.n_frames)
        return truth.mouth_error(p.source[:n], ref[:n])
    base = np.mean([err(planner.plan(target, "random", seed=1000 * j + si,
                                     exclude_frames=exclude, warn=False))
                    for j in range(5)])
    return err, base


def _rest_mask(target, n: int, fps: float) -> np.ndarray:
    """(n,) bool: output frames in the target's rest silences (as evaluate measures)."""
    from vss_core.synthesis.planning import REST_PAUSE_S

    t = np.arange(n) / fps
    j = np.clip(np.searchsorted(np.asarray(target.start), t, side="right") - 1, 0,
                len(target) - 1)
    dur = np.asarray(target.end) - np.asarray(target.start)
    pos = np.arange(len(target))
    rest = np.array([p == "sil" for p in target.phone]) & (
        (pos == 0) | (pos == len(target) - 1) | (dur >= REST_PAUSE_S))
    return rest[j]


def part_variants(corpus: Path, k: int, traj_params: dict | None = None) -> dict:
    """Selection variants on the tuning split's folds, scored on the true mouth state as
    a per-utterance ratio to random (5 seeds); the test part is excluded throughout."""
    from vss_core.corpus.versions import version_attrs
    from vss_core.evaluation.protocol import bootstrap_mean, make_split, tuning_folds
    from vss_core.evaluation.sentences import read_intervals, sentence_target
    from vss_core.evaluation.truth import load_ground_truth
    from vss_core.params import SelectionParams
    from vss_core.synthesis.planning import Planner

    planner = Planner(corpus)
    if traj_params:
        planner.trajectory_params = SelectionParams(**traj_params).trajectory()
    snap = version_attrs(corpus, planner.version)
    ivs = read_intervals(corpus, snap["n_intervals"])
    split = make_split(snap, ivs, test_every=3)
    truth = load_ground_truth(corpus, snap)
    names = [f"{m} {kw}" if kw else m for m, kw in VARIANTS]
    ratios = {name: [] for name in names}
    rest_err = {name: [] for name in names}
    for sentences, exclude in tuning_folds(split, snap, k):
        for si, s in enumerate(sentences):
            target = sentence_target(s, ivs)
            err, base = _scorer(planner, truth, target, s, si, exclude)
            rest = _rest_mask(target, s.n_frames, float(snap["fps"]))
            for (m, kw), name in zip(VARIANTS, names):
                kw = dict(kw)
                planner.rest_silence = kw.pop("rest_silence", True)
                p = planner.plan(target, m, exclude_frames=exclude, warn=False, **kw)
                planner.rest_silence = True
                ratios[name].append(err(p) / base)
                n = min(len(p.source), s.n_frames)
                e = np.sqrt((((truth.mouth[p.source[:n]] - truth.mouth[s.frame0:s.frame0 + n])
                              / truth.scale) ** 2).mean(axis=1))
                rest_err[name].append(float(e[rest[:n]].mean()) if rest[:n].any()
                                      else np.nan)
    out = {"trajectory_params": planner.trajectory_params.to_dict(),
           "sentences": len(next(iter(ratios.values()))),
           "ratio": {name: bootstrap_mean(v) for name, v in ratios.items()}}
    g = np.asarray(ratios["greedy"])
    out["diff_greedy"] = {name: bootstrap_mean(np.asarray(v) - g, seed=1)
                          for name, v in ratios.items()}
    out["rest_silence_mouth"] = {name: float(np.nanmean(v)) for name, v in rest_err.items()}
    for name, v in out["ratio"].items():
        print(f"  {name:48s} {v['mean']:.3f} [{v['lo']:.3f}, {v['hi']:.3f}]  rest silence "
              f"{out['rest_silence_mouth'][name]:.3f}", flush=True)
    return out


def part_bound(corpus: Path) -> dict:
    """The lower bound on the test split: per target phone the same-class tuning-part
    segment closest to the truth (time-scaled as playback scales it; looks at the truth),
    as a per-utterance ratio to random (5 seeds).  ``trajectory-only`` with the true
    mouth state as the features and the test sentence's own truth as the prediction."""
    from vss_core.corpus.versions import version_attrs
    from vss_core.evaluation.protocol import bootstrap_mean, make_split
    from vss_core.evaluation.sentences import read_intervals, sentence_target
    from vss_core.evaluation.truth import load_ground_truth
    from vss_core.graph.trajectory import TrajectoryModel
    from vss_core.synthesis.planning import Planner

    snap = version_attrs(corpus)
    truth = load_ground_truth(corpus, snap)
    planner = Planner(corpus)
    planner.mouth_metric = None
    z = ((truth.mouth - np.nanmean(truth.mouth, axis=0)) / truth.scale).astype(np.float32)
    planner.y = z
    ivs = read_intervals(corpus, snap["n_intervals"])
    split = make_split(snap, ivs, test_every=3)
    exclude = list(split.test_frames)
    cur: dict = {}
    fit, predict = TrajectoryModel.fit, TrajectoryModel.predict

    def oracle_predict(self, phones, start, end, fps):
        n = max(int(round(float(np.asarray(end)[-1]) * fps)), 1)
        m = min(n, cur["n"])
        out = np.repeat(z[cur["f0"] + m - 1][None].astype(np.float64), n, axis=0)
        out[:m] = z[cur["f0"]:cur["f0"] + m]
        return out

    def identity_fit(cls, *a, **kw):
        model = fit.__func__(cls, *a, **kw)
        model.metric = np.eye(z.shape[1])
        return model

    TrajectoryModel.predict, TrajectoryModel.fit = oracle_predict, classmethod(identity_fit)
    try:
        ratios = []
        for si, s in enumerate(split.test):
            target = sentence_target(s, ivs)
            cur.update(f0=s.frame0, n=s.n_frames)
            err, base = _scorer(planner, truth, target, s, si, exclude)
            ratios.append(err(planner.plan(target, "trajectory-only", exclude_frames=exclude,
                                           warn=False)) / base)
    finally:
        TrajectoryModel.predict, TrajectoryModel.fit = predict, fit
    out = {"ratio": bootstrap_mean(ratios), "sentences": len(ratios)}
    print(json.dumps(out), flush=True)
    return out


def _centroids(frames) -> np.ndarray:
    """Face-mask centroid (x, y) px of rendered frames (the background is one exact grey:
    every other pixel, the dark mouth included, is face)."""
    out = []
    for img in frames:
        face = np.any(img != img[0, 0], axis=2)
        ys, xs = np.nonzero(face)
        out.append((xs.mean(), ys.mean()) if len(xs) else (np.nan, np.nan))
    return np.array(out)


def part_preview(corpus: Path, k: int) -> dict:
    """Render LOO syntheses (no synthetic head motion, so only the played frames move the
    face) and measure the face centroid's jump at joins."""
    from vss_core.evaluation.sentences import (
        find_sentences,
        read_intervals,
        sentence_target,
        spread_pick,
    )
    from vss_core.geometry import field_mm
    from vss_core.params import RenderParams
    from vss_core.render.renderer import FaceRenderer
    from vss_core.synthesis.planning import Planner
    from vss_core.synthesis.playback import PlaybackFrames

    planner = Planner(corpus)
    snap = planner.attrs
    ivs = read_intervals(corpus, snap["n_intervals"])
    chosen = spread_pick(find_sentences(snap, ivs), k)
    render = RenderParams(field_mm=field_mm(snap["depth_shape"], snap.get("pixel_mm", (1, 1))))
    stab = PlaybackFrames(corpus, planner.version)
    plays = {"stabilised": stab, "stabilised maps": stab,
             "as captured": PlaybackFrames(corpus, planner.version, stabilise=False)}
    out = {}
    with FaceRenderer(snap["depth_shape"], snap["texture_shape"], render) as r:
        pivot = None
        # the capture's own frame-to-frame motion, rendered as captured
        own = []
        for s in chosen:
            imgs = []
            for f in range(s.frame0, s.frame0 + s.n_frames):
                d, t = plays["as captured"](f)
                pivot = pivot or float(np.nanmedian(d))
                imgs.append(r.render(d, t, (0, 0, 0), pivot_depth_mm=pivot))
            c = _centroids(imgs)
            own.append(np.linalg.norm(np.diff(c, axis=0), axis=1))
        own = np.concatenate(own)
        out["capture_step_px_median"] = round(float(np.nanmedian(own)), 3)
        for method in ("viterbi", "paper", "greedy", "random"):
            for mode, play in plays.items():
                jumps = []
                for si, s in enumerate(chosen):
                    p = planner.plan(sentence_target(s, ivs), method, seed=si,
                                     exclude_frames=[(s.frame0, s.frame0 + s.n_frames)],
                                     warn=False)
                    imgs = [_draw(r, play, int(f), pivot, mode) for f in p.source]
                    c = _centroids(imgs)
                    step = np.linalg.norm(np.diff(c, axis=0), axis=1)
                    at = [j - 1 for j in range(1, len(p.rows)) if p.rows[j]["jump"]]
                    jumps += [float(step[j]) for j in at if math.isfinite(step[j])]
                out[f"{method} ({mode})"] = {
                    "joins": len(jumps), "jump_px_median": round(float(np.median(jumps)), 3),
                    "jump_px_mean": round(float(np.mean(jumps)), 3),
                    "jump_px_max": round(float(np.max(jumps)), 3)}
    print(json.dumps(out, indent=1), flush=True)
    return out


def _draw(r, play, f: int, pivot: float, mode: str):
    """Frame ``f`` drawn as ``vss synthesize`` draws its preview ("stabilised": the
    frame as stored, moved by its stabilising map as a mesh), from the stabilised maps
    the EXR frames hold ("stabilised maps": resampled), or as captured."""
    if mode == "stabilised":
        d, t = play.fetch(f)
        return r.render(d, t, (0, 0, 0), pivot_depth_mm=pivot, surface_map=play.surface_map(f))
    return r.render(*play(f), (0, 0, 0), pivot_depth_mm=pivot)


def main(argv=None):
    bench = Bench(__doc__, RESULTS.name, parts="pose,loo,preview", workdir="/tmp/vss-bench",
                  stamp=False, quick={"frames": 400, "small": True, "k": 2, "parts": "loo"})
    bench.add("--frames", type=int, default=3000)
    bench.add("--seed", type=int, default=7)
    bench.add("--k", type=int, default=40, help="sentences left out (loo)")
    bench.add("--k-preview", type=int, default=6, help="sentences rendered (preview)")
    bench.add("--no-build", action="store_true", help="reuse the corpus's current version")
    bench.add("--generator", choices=("rig", "rig2"), default="rig")
    bench.add("--small", action="store_true", help="60x60 depth, 64x64 texture (rig2 "
              "always is)")
    bench.add("--trajectory", default="", help="variants: trajectory predictor fields "
              "as JSON, e.g. '{\"trajectory_half_window\": 6}'")
    args = bench.parse(argv)
    full_rig = args.generator == "rig" and not args.small
    if not full_rig and args.out == RESULTS:  # held-out corpora have a file of their own
        args.out = HELD_OUT
        bench.results = bench.load()
    corpus = corpus_path(args.workdir, args.frames, args.seed, args.generator, args.small)
    key = f"{args.frames}-s{args.seed}" if full_rig else \
        f"{args.generator}{'-small' if args.small else ''}-{args.frames}-s{args.seed}"
    entry = bench.results.setdefault(key, {"frames": args.frames, "seed": args.seed,
                                           "generator": args.generator})
    entry.update(bench.provenance())
    if not args.no_build:
        entry["build"] = child("bench_quality:child_build", corpus)
        print(json.dumps(entry["build"], indent=1), flush=True)
    if "pose" in bench.parts and not full_rig:
        print("  (pose: full-resolution rig only; skipped)")
        args.parts = ",".join(p for p in bench.parts if p != "pose")

    def variants():
        tp = json.loads(args.trajectory) if args.trajectory else None
        entry.setdefault("variants", {})[args.trajectory or "default"] = \
            part_variants(corpus, args.k, tp)

    bench.run_parts({"pose": lambda: part_pose(corpus, args.seed),
                     "loo": lambda: part_loo(corpus, args.k),
                     "bound": lambda: part_bound(corpus),
                     "variants": variants,
                     "preview": lambda: part_preview(corpus, args.k_preview)}, into=entry)


if __name__ == "__main__":
    main()
