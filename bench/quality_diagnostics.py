"""Where selection quality is lost (issue 26): diagnostics of the held-out corpora.

Parts (``--parts``, default both), each on every corpus given (default: the four
corpora ``bench_quality.py`` builds, rig and rig2 at seeds 7 and 11):

* ``space``     how much of the *true* mouth state (opening, width, protrusion,
                closure; the generator's truth) a linear map of the version's
                similarity coordinates explains (R², every posed frame) -- a
                diagnostic on the truth, never used to choose anything;
* ``predictor`` the trajectory predictor's truth-free cross-validated error: leave
                one tuning session out, fit the ridge predictor on the other tuning
                sessions' posed frames, and score the left-out session's frames as
                ``r^T M r`` under the version's mouth metric (the build could choose
                by it: it needs no truth), for the kept predictor and other windows,
                ridges and inputs.

    python bench/quality_diagnostics.py          # figures, bench/results/quality_diagnostics.json
    python bench/quality_diagnostics.py --corpora /tmp/vss-bench/corpus-quality-rig2-5400-s7
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

BENCH = Path(__file__).resolve().parent
sys.path.insert(0, str(BENCH))
sys.path.insert(0, str(BENCH.parent))

from common import Bench  # noqa: E402

CORPORA = ("rig-small-5400-s7", "rig2-5400-s7", "rig-small-5400-s11", "rig2-5400-s11")
PREDICTORS = {"kept (window -4..4, ridge 1, phone-time inputs)": {},
              "window -2..2": {"half_window": 2}, "window -6..6": {"half_window": 6},
              "window -8..8": {"half_window": 8}, "ridge 10": {"ridge": 10.0},
              "no phone-time inputs": {"phone_terms": False}}


def _open(corpus: Path):
    from vss_core.corpus.versions import version_attrs
    from vss_core.synthesis.planning import Planner

    planner = Planner(corpus)
    return planner, version_attrs(corpus, planner.version)


def part_space(corpus: Path) -> dict:
    """R² of the true mouth state from the similarity coordinates (linear, and with
    their products)."""
    from vss_core.evaluation.truth import load_ground_truth

    planner, snap = _open(corpus)
    truth = load_ground_truth(corpus, snap)
    ok = np.asarray(planner.posed, bool)
    y = np.asarray(planner.y, np.float64)[ok]
    t = np.asarray(truth.mouth, np.float64)[ok]
    out = {"components": int(y.shape[1]), "frames": int(ok.sum())}
    lin = np.c_[y, np.ones(len(y))]
    for name, x in (("linear", lin),
                    ("quadratic", np.c_[lin, (y[:, :, None] * y[:, None, :]).reshape(len(y), -1)])):
        coef, *_ = np.linalg.lstsq(x, t, rcond=None)
        r = t - x @ coef
        out[name] = dict(zip(("opening", "width", "protrusion", "closure"),
                             (1.0 - r.var(axis=0) / t.var(axis=0)).round(4).tolist()))
    print(f"  {corpus.name}: linear R² {out['linear']}", flush=True)
    return out


def part_predictor(corpus: Path) -> dict:
    """Leave-one-tuning-session-out error of each predictor setting (no truth)."""
    from vss_core.evaluation.protocol import make_split
    from vss_core.evaluation.sentences import read_intervals
    from vss_core.graph.trajectory import design
    from vss_core.params import TrajectoryParams

    planner, snap = _open(corpus)
    split = make_split(snap, read_intervals(corpus, snap["n_intervals"]), test_every=3)
    span = {s["name"]: (int(s["frame_start"]), int(s["frame_start"]) + int(s["n_frames"]))
            for s in snap["sessions"]}
    y = np.asarray(planner.y, np.float64)
    metric = np.asarray(planner.mouth_metric, np.float64)
    posed = np.asarray(planner.posed, bool)
    classes = tuple(sorted({str(c) for c in planner.units.cls}))
    tuning = posed.copy()
    for name in split.test_sessions:
        tuning[slice(*span[name])] = False
    out = {}
    for label, kw in PREDICTORS.items():
        p = TrajectoryParams(**kw)
        x = design(planner.units, len(y), classes, p).astype(np.float64)
        errs = []
        for held in split.tuning_sessions:
            fit = tuning.copy()
            fit[slice(*span[held])] = False
            ev = np.zeros(len(y), bool)
            ev[slice(*span[held])] = True
            ev &= posed
            g = x[fit].T @ x[fit]
            g[np.diag_indices_from(g)] += p.ridge
            g[-1, -1] -= p.ridge  # the bias is not shrunk (as TrajectoryModel.fit)
            coef = np.linalg.solve(g, x[fit].T @ y[fit])
            r = y[ev] - x[ev] @ coef
            errs.append(float(np.mean(np.einsum("ik,kl,il->i", r, metric, r))))
        out[label] = {"params": p.to_dict(), "cv_error": float(np.mean(errs)),
                      "per_session": errs}
        print(f"  {corpus.name}: {label:48s} {np.mean(errs):.4f}", flush=True)
    return out


def main(argv=None) -> dict:
    bench = Bench(__doc__, "quality_diagnostics.json", parts="space,predictor")
    bench.add("--corpora", default=",".join(f"/tmp/vss-bench/corpus-quality-{c}"
                                            for c in CORPORA),
              help="Built corpora with ground truth, comma-separated.")
    a = bench.parse(argv)
    corpora = [Path(c) for c in a.corpora.split(",") if c]
    missing = [str(c) for c in corpora if not c.is_dir()]
    if missing:
        raise SystemExit(f"{missing}: no such corpus; build them with bench/bench_quality.py")
    return bench.run_parts({
        "space": lambda: {c.name: part_space(c) for c in corpora},
        "predictor": lambda: {c.name: part_predictor(c) for c in corpora}})


if __name__ == "__main__":
    main()
