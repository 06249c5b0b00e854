"""Similarity-build benchmarks (``vss build``) at full resolution.

Parts (``--parts``, default all):

* ``scale``    the whole build (``--force``) in a fresh process on a 2,000-frame and an
               18,000-frame corpus made by the rig's direct mode: wall time per stage,
               peak RSS, and a wavelets + median pass on its own; with ``--baseline
               CHECKOUT`` the same build with another checkout's code, right after
               ours, and whether the two gave the same projections bit for bit;
* ``pca``      ours (streaming, hierarchical) vs scikit-learn's IncrementalPCA on the
               materialised frames x coefficients matrix, on a corpus small enough
               for the latter: time, peak RSS, explained variance;
* ``transitions`` ours (blockwise, zarr) vs an in-memory numpy/cdist matrix;
* ``peers``    on the built 2,000- and 18,000-frame corpora, the same stabilised and
               weighted feature array (frames x 826,432 coefficients, each span made by
               our feature code on demand) given to dask's out-of-core
               ``da.linalg.svd_compressed`` (k = 10, the same oversampling, no power
               iteration: the same subspace as our one covariance product), and, where
               it fits in memory (2,000 frames: 6.6 GB), to scikit-learn's
               ``PCA(svd_solver="randomized")``; time, peak RSS and explained variance
               beside our PCA stage (the ``scale`` build's similarity stage).

* ``sigma``    the transition sigma's mean distance on a built 18,000-frame corpus's
               projections (reduced resolution: sigma reads only the F x 10
               coordinates): the exact all-pairs mean (blockwise, dask) beside the
               seeded sample the build takes (``TransitionParams.sigma_pairs``), time
               and relative error, in-process;

The median filter's side-by-side (vs scipy) is ``bench/bench_median.py``.
Corpora are generated under ``--workdir`` (default /tmp/vss-bench), never in git.
Figures are printed and written to ``bench/results/build.json``.
"""

from __future__ import annotations

import json
import shutil
import time
from pathlib import Path

import numpy as np
from common import Bench, baseline_info, checkout_commit, child


def direct_corpus(workdir: Path, frames: int) -> Path:
    path = workdir / ("corpus-direct-18k" if frames == 18000 else f"corpus-direct-{frames}")
    if (path / "zarr.json").exists():
        return path
    from vss_core.rig.capture import write_direct_corpus
    shutil.rmtree(path, ignore_errors=True)
    t0 = time.perf_counter()
    write_direct_corpus(path, frames, seed=0)
    print(f"  wrote {frames}-frame direct corpus in {time.perf_counter() - t0:.1f} s", flush=True)
    return path


def child_build(corpus: str) -> dict:
    """A whole ``build(force=True)`` (run in a fresh process by :func:`common.child`),
    with one malloc arena as ``vss build`` runs it (a baseline checkout too)."""
    import hashlib

    try:
        from vss_core.malloc import one_malloc_arena
    except ImportError:  # a baseline checkout from before it: the same setting, here
        def one_malloc_arena():
            import ctypes
            return bool(ctypes.CDLL(None).mallopt(ctypes.c_int(-8), ctypes.c_int(1)))

    arena = one_malloc_arena()  # first, as vss build does
    import vss_core
    from vss_core.build import build
    from vss_core.corpus.versions import open_stage

    t = time.perf_counter()
    rep = build(corpus, force=True)
    dt = time.perf_counter() - t
    y = open_stage(corpus, "similarity", rep.version)["projections"][:]
    return {"stages": rep.seconds, "total_s": dt, "explained": rep.figures["explained"],
            "projections_sha256": hashlib.sha256(np.ascontiguousarray(y).tobytes()).hexdigest(),
            "code": str(Path(vss_core.__file__).parent.parent), "one_malloc_arena": arena,
            "commit": checkout_commit(Path(vss_core.__file__).parent.parent)}


def child_features(corpus: str) -> dict:
    """One wavelets + median pass over every frame, nothing else."""
    import zarr

    from vss_core.compute import run_tasks
    from vss_core.corpus.store import read_corpus_attrs
    from vss_core.params import WaveletParams
    from vss_core.similarity.features import session_spans, span_features

    a = read_corpus_attrs(corpus)
    d = zarr.open_array(f"{corpus}/depth", mode="r")
    t = zarr.open_array(f"{corpus}/texture", mode="r")
    fill = np.full(d.shape[1:], 500.0, np.float32)
    spans = session_spans(a["sessions"], 64)

    def one(sp):
        f = span_features(d, t, fill, *sp, WaveletParams())
        return sum(v.size for v in f.values())

    t0 = time.perf_counter()
    run_tasks(one, [(sp,) for sp in spans], [sp[1] - sp[0] for sp in spans], stage="features")
    dt = time.perf_counter() - t0
    return {"seconds": dt, "frames_per_s": a["n_frames"] / dt}


def part_scale(workdir: Path, res: dict, sizes=(2000, 18000), baseline: Path | None = None):
    """With ``baseline`` (another checkout), each size's build is run with that code
    too, right after ours (fresh processes both), and the two projections compared;
    both codes first build a 200-frame corpus, so that neither build times numba
    compiling its kernels."""
    out = res.setdefault("scale", {})  # a size measured again replaces only its own row
    info = None if baseline is None else baseline_info(baseline)
    if info is not None:  # numba caches each checkout's kernels: compile both first
        warm = direct_corpus(workdir, 200)
        for env in (None, {"PYTHONPATH": info["checkout"]}):
            child("bench_build:child_build", warm, env=env)
    for n in sizes:
        corpus = direct_corpus(workdir, n)
        feats = child("bench_build:child_features", corpus)
        b = child("bench_build:child_build", corpus)
        out[str(n)] = {"build": b, "wavelets_median_pass": feats}
        if info is not None:
            base = child("bench_build:child_build", corpus, env={"PYTHONPATH": info["checkout"]})
            if Path(base["code"]).resolve() != Path(info["checkout"]):
                raise RuntimeError(f"the baseline build ran {base['code']}")
            out[str(n)]["baseline"] = info | {"build": base}
            out[str(n)]["speedup_vs_baseline"] = base["total_s"] / b["total_s"]
            out[str(n)]["same_projections_as_baseline"] = (base["projections_sha256"]
                                                           == b["projections_sha256"])
        print(n, json.dumps(out[str(n)], indent=1), flush=True)
    if "2000" in out and "18000" in out:
        a, b = (out[s]["build"]["peak_rss_mib"] for s in ("2000", "18000"))
        out["rss_ratio_18k_vs_2k"] = round(b / a, 3)


def child_ipca(npy: str, batch: str) -> dict:
    """scikit-learn's IncrementalPCA(10) on a memory-mapped frames x coefficients matrix."""
    from sklearn.decomposition import IncrementalPCA

    x = np.load(npy, mmap_mode="r")
    t = time.perf_counter()
    ipca = IncrementalPCA(n_components=10, batch_size=int(batch))
    for i in range(0, len(x), ipca.batch_size):
        ipca.partial_fit(np.asarray(x[i:i + ipca.batch_size]))
    dt = time.perf_counter() - t
    tv = float(np.var(x, axis=0, ddof=1).sum())
    return {"seconds": dt, "explained": float(ipca.explained_variance_.sum() / tv)}


def child_pca(corpus: str) -> dict:
    """Our streaming hierarchical PCA on a corpus."""
    from vss_core.similarity.pca import fit_hierarchical_pca

    t = time.perf_counter()
    r = fit_hierarchical_pca(corpus)
    return {"seconds": time.perf_counter() - t, "explained": r.explained}


def part_pca(workdir: Path, res: dict, frames: int = 600):
    """IncrementalPCA needs the weighted frames x coefficients matrix materialised (here
    as a memory-mapped .npy, written once by our feature code, not timed)."""
    import zarr

    from vss_core.corpus.store import read_corpus_attrs
    from vss_core.params import WaveletParams
    from vss_core.similarity.features import (
        depth_fill_partial,
        finish_depth_fill,
        session_spans,
        span_features,
    )

    corpus = direct_corpus(workdir, frames)
    a = read_corpus_attrs(corpus)
    d = zarr.open_array(f"{corpus}/depth", mode="r")
    t = zarr.open_array(f"{corpus}/texture", mode="r")
    fill = finish_depth_fill(*depth_fill_partial(d, 0, a["n_frames"], 16))
    mats = {}
    for sp in session_spans(a["sessions"], 64):
        for k, v in span_features(d, t, fill, *sp, WaveletParams()).items():
            g, n, m = v.shape
            mats.setdefault(k, []).append(v.transpose(1, 0, 2).reshape(n, g * m))
    cols = []
    for modality in ("depth", "texture"):
        xs = [np.concatenate(v) for k, v in mats.items() if k.startswith(modality)]
        tv = sum(float(x.var(axis=0, ddof=1).sum()) for x in xs)
        cols += [x / np.sqrt(tv) for x in xs]
    x = np.concatenate(cols, axis=1).astype(np.float32)
    npy = workdir / "ipca-input.npy"
    np.save(npy, x)
    shape = x.shape
    del x, cols, mats
    ours = child("bench_build:child_pca", corpus)
    theirs = child("bench_build:child_ipca", npy, 100)
    npy.unlink()
    res["pca"] = {"frames": frames, "coefficients": shape[1], "ours": ours,
                  "sklearn_incremental_pca": theirs,
                  "speedup": round(theirs["seconds"] / ours["seconds"], 2),
                  "rss_ratio_theirs_vs_ours": round(theirs["peak_rss_mib"]
                                                    / ours["peak_rss_mib"], 2),
                  "note": "ours: global basis over per-level PCAs; sklearn: 10 components of "
                          "the flat weighted matrix (the non-hierarchical alternative)"}
    print(json.dumps(res["pca"], indent=1), flush=True)


def child_transitions_ours(n: str, store: str) -> dict:
    """Our blockwise transition matrix of ``n`` random frames, written to zarr."""
    import zarr

    from vss_core.similarity.transitions import write_transitions

    n = int(n)
    y = np.random.default_rng(0).normal(size=(n, 10)).astype(np.float32)
    sessions = [{"frame_start": s, "n_frames": min(500, n - s)} for s in range(0, n, 500)]
    g = zarr.open_group(store, mode="w")
    t = time.perf_counter()
    write_transitions(g, y, sessions)
    return {"seconds": time.perf_counter() - t}


def child_transitions_numpy(n: str) -> dict:
    """The same matrix in memory with scipy's cdist and numpy (the obvious alternative)."""
    from scipy.spatial.distance import cdist

    n = int(n)
    y = np.random.default_rng(0).normal(size=(n, 10)).astype(np.float32)
    sess = np.repeat(np.arange(-(-n // 500)), 500)[:n]
    t = time.perf_counter()
    d = cdist(y, y)
    sigma = 0.5 * d.sum() / (n * (n - 1))
    has = np.zeros(n, bool)
    has[:-1] = sess[:-1] == sess[1:]
    p0 = np.zeros((n, n))
    p0[:-1] = np.exp(-d[1:] / sigma)
    p0[~has] = 0
    num = 0.5 * p0
    den = np.full((n, n), 0.5)
    for k, w in ((-1, 0.25), (1, 0.25)):
        sh = np.zeros((n, n))
        ok = np.zeros((n, n), bool)
        a = slice(max(k, 0), n + min(k, 0))
        b = slice(max(-k, 0), n + min(-k, 0))
        sh[b, b] = p0[a, a]
        ok[b, b] = ((sess[a] == sess[b]) & has[a])[:, None] & (sess[a] == sess[b])[None, :]
        num += w * np.where(ok, sh, 0)
        den += w * ok
    p = (num / den).astype(np.float32)
    p[~has] = 0
    return {"seconds": time.perf_counter() - t}


def part_transitions(workdir: Path, res: dict, n: int = 6000):
    store = workdir / "tr-bench.zarr"
    shutil.rmtree(store, ignore_errors=True)
    ours = child("bench_build:child_transitions_ours", n, store)
    theirs = child("bench_build:child_transitions_numpy", n)
    shutil.rmtree(store, ignore_errors=True)
    res["transitions"] = {"frames": n, "ours": ours, "numpy_in_memory": theirs,
                          "speedup": round(theirs["seconds"] / ours["seconds"], 2),
                          "rss_ratio_theirs_vs_ours": round(theirs["peak_rss_mib"]
                                                            / ours["peak_rss_mib"], 2)}
    print(json.dumps(res["transitions"], indent=1), flush=True)


def _feature_source(corpus: str):
    """``(spans, n_coefficients, flat(span) -> (n, D) float32, total weighted variance)``:
    the features of the current version exactly as its PCA saw them (stabilised, holes
    filled, each modality scaled by its factor), one session span at a time."""
    import zarr

    from vss_core.corpus.store import read_corpus_attrs
    from vss_core.corpus.versions import open_stage, version_attrs
    from vss_core.params import BuildParams
    from vss_core.similarity.features import session_spans, span_features
    from vss_core.similarity.pose import track_stabiliser
    from vss_core.similarity.store import read_pose

    a = read_corpus_attrs(corpus)
    snap = version_attrs(corpus)
    params = BuildParams.from_dict(snap["params"])
    sim = open_stage(corpus, "similarity")
    fill = np.asarray(sim["depth_fill"][:], dtype=np.float32)
    scale = dict(sim.attrs["modality_scale"])
    ref, track = read_pose(open_stage(corpus, "pose"))
    stab = track_stabiliser(ref, track, params.pose) if ref is not None else None
    d = zarr.open_array(f"{corpus}/depth", mode="r")
    t = zarr.open_array(f"{corpus}/texture", mode="r")
    spans = session_spans(a["sessions"], 64)

    def flat(sp):
        f = span_features(d, t, fill, *sp, params.wavelet,
                          None if stab is None else stab.subset(sp[0] - 1, sp[1] + 1))
        cols = []
        for name, v in f.items():
            g, n, m = v.shape
            w = np.float32(np.sqrt(scale["depth" if name.startswith("depth") else "texture"]))
            cols.append(v.transpose(1, 0, 2).reshape(n, g * m) * w)
        return np.concatenate(cols, axis=1)

    n_coef = flat(spans[0]).shape[1]
    total = float(params.pca.depth_weight + params.pca.texture_weight)
    return spans, n_coef, flat, total


def child_dask_svd(corpus: str) -> dict:
    """dask's out-of-core randomized SVD of the centred feature array (2 threads): three
    passes over the features (mean, sketch, projection)."""
    import dask
    import dask.array as da

    spans, n_coef, flat, total = _feature_source(corpus)
    t = time.perf_counter()
    def features():
        return da.concatenate([da.from_delayed(dask.delayed(flat)(sp),
                                               shape=(sp[1] - sp[0], n_coef), dtype=np.float32)
                               for sp in spans])

    with dask.config.set(scheduler="threads", num_workers=2):
        # out of core as dask documents it: the mean in a pass of its own, then the
        # randomized SVD recomputing the input at each use (compute=True) instead of
        # holding the whole feature array between its two passes
        mean = features().mean(axis=0).compute()
        _, s, _ = da.linalg.svd_compressed(features() - mean, k=10, n_oversamples=10,
                                           n_power_iter=0, seed=0, compute=True)
        s = s.compute()
    n = sum(sp[1] - sp[0] for sp in spans)
    return {"seconds": time.perf_counter() - t,
            "explained": float((s.astype(np.float64) ** 2).sum() / (n - 1) / total)}


def child_sklearn_randomized(corpus: str) -> dict:
    """scikit-learn's randomized PCA(10) on the feature array materialised in memory."""
    from sklearn.decomposition import PCA

    spans, n_coef, flat, total = _feature_source(corpus)
    t = time.perf_counter()
    n = sum(sp[1] - sp[0] for sp in spans)
    x = np.empty((n, n_coef), dtype=np.float32)
    lo = 0
    for sp in spans:
        x[lo:lo + sp[1] - sp[0]] = flat(sp)
        lo += sp[1] - sp[0]
    made = time.perf_counter() - t
    pca = PCA(n_components=10, svd_solver="randomized", random_state=0).fit(x)
    return {"seconds": time.perf_counter() - t, "features_s": made,
            "explained": float(pca.explained_variance_.sum() / total)}


def part_peers(workdir: Path, res: dict, sizes=(2000, 18000), save=None):
    """``save``: called after each size (its figures written as soon as they are done)."""
    out = res.setdefault("peers", {})
    for n in sizes:
        corpus = direct_corpus(workdir, n)
        row = {"dask_svd_compressed": child("bench_build:child_dask_svd", corpus)}
        need_gb = n * 826432 * 4 / 1e9
        if need_gb < 12:  # the machine's 24 GiB, with room for scikit-learn's copies
            row["sklearn_randomized_pca"] = child("bench_build:child_sklearn_randomized",
                                                  corpus)
        else:
            row["sklearn_randomized_pca"] = {"skipped": f"needs the {need_gb:.0f} GB array "
                                             "in memory"}
        ours = res.get("scale", {}).get(str(n), {}).get("build", {})
        if ours:
            row["ours"] = {"seconds": ours["stages"].get("similarity"),
                           "explained": ours["explained"],
                           "peak_rss_mib": ours["peak_rss_mib"],
                           "note": "the build's similarity stage (fill + 2 passes + global "
                                   "PCA), whole build's peak RSS"}
        out[str(n)] = row
        print(n, json.dumps(row, indent=1), flush=True)
        if save is not None:
            save()


def part_sigma(workdir: Path, res: dict, frames: int = 18000):
    from bench_plan import corpus_path

    from vss_core.corpus.versions import open_stage
    from vss_core.params import TransitionParams
    from vss_core.similarity.transitions import mean_distance, sampled_mean_distance

    corpus = corpus_path(workdir, frames, 7)
    y = np.asarray(open_stage(corpus, "similarity")["projections"][:])
    tp = TransitionParams()
    t = time.perf_counter()
    exact = mean_distance(y, tp.block)
    t_exact = time.perf_counter() - t
    rows = {}
    for pairs in (tp.sigma_pairs // 4, tp.sigma_pairs, tp.sigma_pairs * 4):
        t = time.perf_counter()
        est = sampled_mean_distance(y, pairs)
        dt = time.perf_counter() - t
        rows[str(pairs)] = {"mean": est, "seconds": dt,
                            "relative_error": abs(est - exact) / exact,
                            "speedup": t_exact / dt}
    res["sigma"] = {"frames": len(y), "corpus": str(corpus), "exact_mean": exact,
                    "exact_seconds": t_exact, "default_pairs": tp.sigma_pairs,
                    "sampled": rows, "note": "in-process; the exact mean is a dask pass "
                    "over all F (F - 1) pairs, the sample's cost does not grow with F"}
    print(json.dumps(res["sigma"], indent=1), flush=True)


def main(argv=None):
    bench = Bench(__doc__, "build.json", parts="scale,peers,pca,transitions,sigma",
                  workdir="/tmp/vss-bench",
                  baseline="another checkout: its build runs beside ours (scale part)",
                  quick={"parts": "scale", "sizes": "200"})
    bench.add("--sizes", default="2000,18000")
    args = bench.parse(argv)
    res, sizes = bench.results, tuple(int(s) for s in args.sizes.split(","))
    bench.run_parts({
        "scale": lambda: part_scale(args.workdir, res, sizes, args.baseline),
        "pca": lambda: part_pca(args.workdir, res),
        "peers": lambda: part_peers(args.workdir, res, sizes, bench.save),
        "transitions": lambda: part_transitions(args.workdir, res),
        "sigma": lambda: part_sigma(args.workdir, res)})


if __name__ == "__main__":
    main()
