"""``vss evaluate``: leave-one-sentence-out resynthesis, Viterbi against the baselines.

For K captured sentences (runs of speech between pauses of at least
``min_pause_s``, with the pauses around them), each is synthesised from the rest of
the corpus -- every unit that overlaps the sentence's frames is excluded -- with its
own phone timings, by each method (Viterbi, greedy tile matching, random units), and
compared frame by frame with what was captured:

* ``pca_error``: mean distance between the synthesised and the captured frame in the
  similarity space (the build's weighted PCA coordinates), also relative to the
  corpus's mean pairwise distance (``pca_error_rel``);
* ``mouth_rmse``: texture RMSE (linear RGB, 0..1) in the mouth region -- the box
  around the texture pixels whose mean differs most between open vowels and lip
  closures (:func:`mouth_box`: found from the data, so it works on any speaker; the
  box is reported);
* ``depth_rmse``: depth RMSE in mm over the pixels with a surface in both frames;
* ``joins_per_s``: unit joins (consecutive units that are not the capture's own
  continuation) per second of output;
* ``join_cost``: mean ``-ln P`` of those joins (the best-stitch probability the graph
  holds; the quantity Viterbi minimises the sum of).

Results go to ``evaluation.md`` (a Markdown table), ``evaluation.json`` and
``evaluation.png`` (the mouth box, and the per-frame error of one sentence over time).
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..capture.labels import PhoneIntervals
from ..capture.phones import SILENCE
from ..corpus.frames import FrameFetcher
from ..corpus.store import report_dir
from ..corpus.versions import open_stage
from ..errors import CorpusError
from ..progress import Progress
from ..synthesis.planning import METHODS, Planner

__all__ = ["Sentence", "find_sentences", "mouth_box", "evaluate", "METRICS"]

METRICS = ("pca_error", "pca_error_rel", "mouth_rmse", "depth_rmse", "joins_per_s",
           "join_cost")


@dataclass(frozen=True)
class Sentence:
    """A captured sentence: interval rows ``i0 .. i1`` (inclusive, with the pauses
    around it) of session ``session`` (index), frames ``frame0 ..`` (corpus)."""

    session: int
    name: str
    i0: int
    i1: int
    start: float
    end: float
    frame0: int
    n_frames: int


def _intervals(corpus, n: int):
    import zarr

    from ..corpus.store import no_consolidated_warning

    with no_consolidated_warning():
        root = zarr.open_group(str(corpus), mode="r", use_consolidated=False)
        return (np.asarray(root["interval_session"][:n], dtype=object),
                root["interval_start"][:n], root["interval_end"][:n],
                np.asarray(root["interval_phone"][:n], dtype=object))


def find_sentences(snapshot: dict, intervals, min_pause_s: float = 0.25) -> list[Sentence]:
    """Split every session at its pauses (silences of at least ``min_pause_s``).

    Parameters
    ----------
    snapshot : dict
        Version attributes (``sessions``, ``fps``).
    intervals : tuple
        ``(session, start, end, phone)`` arrays of the interval table.
    min_pause_s : float

    Returns
    -------
    list of Sentence
        Each with its bounding pauses (or the session's ends).
    """
    sess, start, end, phone = intervals
    fps = float(snapshot["fps"])
    out = []
    for k, s in enumerate(snapshot["sessions"]):
        rows = np.flatnonzero(sess == s["name"])
        if not len(rows):
            continue
        pause = [(phone[r] == SILENCE and end[r] - start[r] >= min_pause_s) for r in rows]
        cuts = [j for j, p in enumerate(pause) if p]
        bounds = ([0] if not cuts or cuts[0] != 0 else []) + cuts + \
                 ([len(rows) - 1] if not cuts or cuts[-1] != len(rows) - 1 else [])
        for a, b in zip(bounds, bounds[1:]):
            if b - a < 2:
                continue
            i0, i1 = int(rows[a]), int(rows[b])
            t0, t1 = float(start[i0]), float(end[i1])
            f0 = int(round(t0 * fps))
            nf = min(int(round((t1 - t0) * fps)), int(s["n_frames"]) - f0)
            if nf > 2:
                out.append(Sentence(k, s["name"], i0, i1, t0, t1,
                                    int(s["frame_start"]) + f0, nf))
    return out


def mouth_box(fetch, units, max_frames: int = 150, level: float = 0.3) -> tuple:
    """The mouth in texture pixels, found from the data: the box around the pixels
    whose mean luminance differs most between open vowels and lip closures.

    Frames at the centres of units of viseme ``open`` and of viseme ``bilabial`` are
    averaged (up to ``max_frames`` each, evenly spread); head motion averages out,
    the jaw and lips do not.

    Parameters
    ----------
    fetch : FrameFetcher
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
    from ..capture.phones import inventory

    inv = inventory()
    vis = np.array([inv.viseme(p) for p in units.phone], dtype=object)
    means = []
    for v in ("open", "bilabial"):
        centres = units.centre[vis == v]
        if not len(centres):
            raise CorpusError(f"no {v!r} units in the corpus: cannot locate the mouth")
        pick = np.unique(centres[np.linspace(0, len(centres) - 1, min(max_frames, len(centres)))
                                 .round().astype(int)])
        acc = None
        for f in np.sort(pick):
            lum = fetch(int(f))[1].astype(np.float32).mean(axis=-1)
            acc = lum if acc is None else acc + lum
        means.append(acc / len(pick))
    from scipy.ndimage import uniform_filter

    diff = uniform_filter(np.abs(means[0] - means[1]), size=5)
    rows, cols = np.nonzero(diff >= level * diff.max())
    return int(rows.min()), int(rows.max()) + 1, int(cols.min()), int(cols.max()) + 1


def _joins(path, units, prob) -> list[float]:
    """``P`` of every unit join (consecutive units that do not play on)."""
    out = []
    for a, b in zip(path, path[1:]):
        if units.session[a] == units.session[b] and units.interval[b] == units.interval[a] + 1:
            continue
        out.append(float(prob[a, b]))
    return out


def evaluate(corpus, *, k: int = 12, methods=METHODS, version: str | None = None,
             min_pause_s: float = 0.25, seed: int = 0, out=None,
             progress: Callable[[Progress], None] | None = None) -> dict:
    """Leave-one-sentence-out evaluation of the unit-selection methods.

    Parameters
    ----------
    corpus : path-like
        A built corpus.
    k : int
        Sentences evaluated (evenly spread over the corpus's sentences).
    methods : sequence of str
    version : str, optional
    min_pause_s : float
        Shortest silence that separates sentences.
    seed : int
        Of the random baseline (each sentence uses ``seed + its index``).
    out : path-like, optional
        Folder for ``evaluation.md/.json/.png`` (default: ``<corpus>.report``).
    progress : callable, optional

    Returns
    -------
    dict
        ``{"summary": {method: {metric: mean}}, "sentences": [...], "mouth_box": ...,
        "files": {...}}``.

    Raises
    ------
    CorpusError
        Unbuilt corpus, or fewer than two sentences.
    """
    if isinstance(k, bool) or not isinstance(k, int) or k < 1:
        raise ValueError(f"k is {k!r}; expected the number of sentences to evaluate, >= 1")
    corpus = Path(corpus)
    planner = Planner(corpus, version)  # one version, its graph loaded once
    version, snap, units, prob = planner.version, planner.attrs, planner.units, planner.prob
    fps = float(snap["fps"])
    ivs = _intervals(corpus, snap["n_intervals"])
    sentences = find_sentences(snap, ivs, min_pause_s)
    if len(sentences) < 2:
        raise CorpusError(f"{corpus}: found {len(sentences)} sentence(s) (speech between "
                          f"pauses of >= {min_pause_s} s); need at least 2 to leave one out")
    pick = np.unique(np.linspace(0, len(sentences) - 1, min(k, len(sentences)))
                     .round().astype(int))
    chosen = [sentences[i] for i in pick]
    sim = open_stage(corpus, "similarity", version)
    y = sim["projections"][:]
    mean_d = float(open_stage(corpus, "transitions", version).attrs["mean_distance"])
    fetch = FrameFetcher(corpus, cache=4)
    truth_fetch = FrameFetcher(corpus, cache=1)
    box = mouth_box(fetch, units)
    r0, r1, c0, c1 = box
    results, curves = [], {}
    t0 = time.perf_counter()
    total = len(chosen) * len(methods)
    for si, s in enumerate(chosen):
        _, st, en, ph = ivs
        target = PhoneIntervals(start=st[s.i0:s.i1 + 1] - s.start, end=en[s.i0:s.i1 + 1] - s.start,
                                phone=tuple(ph[s.i0:s.i1 + 1]), label=tuple(ph[s.i0:s.i1 + 1]),
                                source=f"{s.name} {s.start:.2f}-{s.end:.2f} s")
        lo, hi = s.frame0, s.frame0 + s.n_frames
        # the captured frames, read once per sentence: depth and the mouth crop
        cap = [truth_fetch(f) for f in range(lo, hi)]
        cap_d = [d for d, _ in cap]
        cap_t = [t[r0:r1, c0:c1].astype(np.float32) for _, t in cap]
        del cap
        for mi, m in enumerate(methods):
            p = planner.plan(target, m, seed=seed + si, exclude_frames=[(lo, hi)])
            n = min(len(p.source), s.n_frames)
            src = p.source[:n]
            truth = np.arange(lo, lo + n)
            pca = np.linalg.norm(y[src] - y[truth], axis=1)
            mse_t, mse_d = [], []
            for j, a in enumerate(src):
                da, ta = fetch(int(a))
                dt = ta[r0:r1, c0:c1].astype(np.float32) - cap_t[j]
                mse_t.append(float(np.mean(dt * dt)))
                dd = da - cap_d[j]
                ok = np.isfinite(dd)
                mse_d.append(float(np.mean(dd[ok] ** 2)) if ok.any() else math.nan)
            joins = _joins(p.path, units, prob)
            results.append({
                "sentence": si, "session": s.name, "start_s": s.start, "frames": n,
                "method": m, "pca_error": float(pca.mean()),
                "pca_error_rel": float(pca.mean() / mean_d),
                "mouth_rmse": math.sqrt(np.mean(mse_t)),
                "depth_rmse": math.sqrt(np.nanmean(mse_d)),
                "joins_per_s": len(joins) / (n / fps),
                "join_cost": float(np.mean([-math.log(max(q, 1e-12)) for q in joins]))
                if joins else 0.0,
                "substitutions": len(p.substitutions)})
            if si == 0:
                curves[m] = pca
            if progress is not None:
                progress(Progress("evaluate", si * len(methods) + mi + 1, total,
                                  time.perf_counter() - t0))
    summary = {m: {key: float(np.mean([r[key] for r in results if r["method"] == m]))
                   for key in METRICS} for m in methods}
    out = Path(out) if out is not None else report_dir(corpus)
    out.mkdir(parents=True, exist_ok=True)
    res = {"corpus": str(corpus), "version": version, "k": len(chosen),
           "sentences_available": len(sentences), "min_pause_s": min_pause_s,
           "mouth_box": {"rows": [r0, r1], "cols": [c0, c1]}, "fps": fps,
           "mean_distance": mean_d, "summary": summary, "sentences": results,
           "seconds": time.perf_counter() - t0}
    files = {"json": out / "evaluation.json", "markdown": out / "evaluation.md",
             "picture": out / "evaluation.png"}
    files["json"].write_text(json.dumps(res, indent=1))
    files["markdown"].write_text(markdown(res))
    _picture(curves, fps, chosen[0], files["picture"], fetch(chosen[0].frame0)[1], box)
    res["files"] = {k2: str(v) for k2, v in files.items()}
    return res


def markdown(res: dict) -> str:
    """The evaluation as a Markdown table (means over the sentences)."""
    head = ("| method | PCA error | PCA error / mean distance | mouth texture RMSE | "
            "depth RMSE (mm) | joins / s | mean join cost (-ln P) |")
    lines = [f"# Leave-one-sentence-out evaluation: {res['corpus']}", "",
             f"{res['k']} of {res['sentences_available']} sentences, each synthesised from "
             "the rest of the corpus with its own phone timings and compared frame by frame "
             f"with the capture. Mouth box: rows {res['mouth_box']['rows']}, columns "
             f"{res['mouth_box']['cols']} of the texture. Lower is better in every column.",
             "", head, "|---|---|---|---|---|---|---|"]
    for m, v in res["summary"].items():
        lines.append(f"| {m} | {v['pca_error']:.4f} | {v['pca_error_rel']:.3f} | "
                     f"{v['mouth_rmse']:.4f} | {v['depth_rmse']:.3f} | {v['joins_per_s']:.2f} | "
                     f"{v['join_cost']:.3f} |")
    return "\n".join(lines) + "\n"


def _picture(curves: dict, fps: float, s: Sentence, path: Path, texture=None,
             box=None) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    from ..render.preview import to_display

    fig, (tx, ax) = plt.subplots(1, 2, figsize=(11, 3.4), width_ratios=[1, 3.2])
    tx.imshow(to_display(texture))
    r0, r1, c0, c1 = box
    tx.add_patch(Rectangle((c0 - 0.5, r0 - 0.5), c1 - c0, r1 - r0, fill=False, ec="yellow",
                           lw=1.5))
    tx.set_title("mouth box (texture RMSE)", fontsize=9)
    tx.set_xticks([])
    tx.set_yticks([])
    styles = {"viterbi": dict(color="tab:blue", lw=2),
              "greedy": dict(color="tab:orange"), "random": dict(color="tab:gray", ls="--")}
    for name, c in curves.items():
        ax.plot(np.arange(len(c)) / fps, c, label=name, **styles.get(name, {}))
    ax.set_xlabel("time in the sentence (s)")
    ax.set_ylabel("distance to the captured frame\n(similarity space)")
    ax.set_title(f"{s.name} at {s.start:.2f} s, resynthesised without its own units",
                 fontsize=10)
    ax.legend(fontsize=8, ncol=4)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
