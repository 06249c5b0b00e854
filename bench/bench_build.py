"""Similarity-build benchmarks (``vss build``) at full resolution.

Parts (``--parts``, default all):

* ``scale``    the whole build (``--force``) in a fresh process on a 2,000-frame and an
               18,000-frame corpus made by the rig's direct mode: wall time per stage,
               peak RSS, and a wavelets + median pass on its own;
* ``pca``      ours (streaming, hierarchical) vs scikit-learn's IncrementalPCA on the
               materialised frames x coefficients matrix, on a corpus small enough
               for the latter: time, peak RSS, explained variance;
* ``transitions`` ours (blockwise, zarr) vs an in-memory numpy/cdist matrix.

The median filter's side-by-side (vs scipy) is ``bench/bench_median.py``.
Corpora are generated under ``--workdir`` (default /tmp/vss-bench), never in git.
Figures are printed and written to ``bench/results/build.json``.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

RESULTS = Path(__file__).parent / "results" / "build.json"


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


_CHILD = r"""
import json, sys, time
from vss_core.compute import peak_rss_mib as vss_peak_rss_mib
from vss_core.build import build
t = time.perf_counter()
rep = build(sys.argv[1], force=True)
out = {"stages": rep.seconds, "total_s": time.perf_counter() - t,
       "explained": rep.figures["explained"],
       "peak_rss_mib": vss_peak_rss_mib()}
print("RESULT" + json.dumps(out))
"""

_FEATURES = r"""
import json, sys, time
from vss_core.compute import peak_rss_mib as vss_peak_rss_mib
import numpy as np, zarr
from vss_core.compute import run_tasks
from vss_core.corpus.store import read_corpus_attrs
from vss_core.similarity.features import session_spans, span_features
from vss_core.params import WaveletParams
c = sys.argv[1]
a = read_corpus_attrs(c)
d, t = zarr.open_array(f"{c}/depth", mode="r"), zarr.open_array(f"{c}/texture", mode="r")
fill = np.full(d.shape[1:], 500.0, np.float32)
spans = session_spans(a["sessions"], 64)
def one(sp):
    f = span_features(d, t, fill, *sp, WaveletParams())
    return sum(v.size for v in f.values())
t0 = time.perf_counter()
run_tasks(one, [(sp,) for sp in spans], [sp[1] - sp[0] for sp in spans], stage="features")
dt = time.perf_counter() - t0
print("RESULT" + json.dumps({"seconds": dt, "frames_per_s": a["n_frames"] / dt,
      "peak_rss_mib": vss_peak_rss_mib()}))
"""


def _child(code: str, *args) -> dict:
    res = subprocess.run([sys.executable, "-c", code, *map(str, args)], capture_output=True,
                         text=True)
    if res.returncode:
        raise RuntimeError(res.stderr[-3000:])
    line = [ln for ln in res.stdout.splitlines() if ln.startswith("RESULT")][-1]
    return json.loads(line[len("RESULT"):])


def part_scale(workdir: Path, res: dict, sizes=(2000, 18000)):
    out = {}
    for n in sizes:
        corpus = direct_corpus(workdir, n)
        feats = _child(_FEATURES, corpus)
        b = _child(_CHILD, corpus)
        out[str(n)] = {"build": b, "wavelets_median_pass": feats}
        print(n, json.dumps(out[str(n)], indent=1), flush=True)
    if len(sizes) == 2:
        a, b = (out[str(s)]["build"]["peak_rss_mib"] for s in sizes)
        out["rss_ratio_18k_vs_2k"] = round(b / a, 3)
    res["scale"] = out


_IPCA = r"""
import json, sys, time
from vss_core.compute import peak_rss_mib as vss_peak_rss_mib
import numpy as np
from sklearn.decomposition import IncrementalPCA
x = np.load(sys.argv[1], mmap_mode="r")
t = time.perf_counter()
ipca = IncrementalPCA(n_components=10, batch_size=int(sys.argv[2]))
for i in range(0, len(x), ipca.batch_size):
    ipca.partial_fit(np.asarray(x[i:i + ipca.batch_size]))
dt = time.perf_counter() - t
tv = float(np.var(x, axis=0, ddof=1).sum())
print("RESULT" + json.dumps({"seconds": dt, "explained": float(ipca.explained_variance_.sum() / tv),
      "peak_rss_mib": vss_peak_rss_mib()}))
"""

_OURS = r"""
import json, sys, time
from vss_core.compute import peak_rss_mib as vss_peak_rss_mib
from vss_core.similarity.pca import fit_hierarchical_pca
t = time.perf_counter()
r = fit_hierarchical_pca(sys.argv[1])
print("RESULT" + json.dumps({"seconds": time.perf_counter() - t, "explained": r.explained,
      "peak_rss_mib": vss_peak_rss_mib()}))
"""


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
    ours = _child(_OURS, corpus)
    theirs = _child(_IPCA, npy, 100)
    npy.unlink()
    res["pca"] = {"frames": frames, "coefficients": shape[1], "ours": ours,
                  "sklearn_incremental_pca": theirs,
                  "speedup": round(theirs["seconds"] / ours["seconds"], 2),
                  "rss_ratio_theirs_vs_ours": round(theirs["peak_rss_mib"]
                                                    / ours["peak_rss_mib"], 2),
                  "note": "ours: global basis over per-level PCAs; sklearn: 10 components of "
                          "the flat weighted matrix (the non-hierarchical alternative)"}
    print(json.dumps(res["pca"], indent=1), flush=True)


_TR_OURS = r"""
import json, sys, time
from vss_core.compute import peak_rss_mib as vss_peak_rss_mib
import numpy as np, zarr
from vss_core.similarity.transitions import write_transitions
n = int(sys.argv[1]); y = np.random.default_rng(0).normal(size=(n, 10)).astype(np.float32)
sessions = [{"frame_start": s, "n_frames": min(500, n - s)} for s in range(0, n, 500)]
g = zarr.open_group(sys.argv[2], mode="w")
t = time.perf_counter(); write_transitions(g, y, sessions)
print("RESULT" + json.dumps({"seconds": time.perf_counter() - t,
      "peak_rss_mib": vss_peak_rss_mib()}))
"""

_TR_NUMPY = r"""
import json, sys, time
from vss_core.compute import peak_rss_mib as vss_peak_rss_mib
import numpy as np
from scipy.spatial.distance import cdist
n = int(sys.argv[1]); y = np.random.default_rng(0).normal(size=(n, 10)).astype(np.float32)
sess = np.repeat(np.arange(-(-n // 500)), 500)[:n]
t = time.perf_counter()
d = cdist(y, y)
sigma = 0.5 * d.sum() / (n * (n - 1))
has = np.zeros(n, bool); has[:-1] = sess[:-1] == sess[1:]
p0 = np.zeros((n, n)); p0[:-1] = np.exp(-d[1:] / sigma); p0[~has] = 0
num = 0.5 * p0; den = np.full((n, n), 0.5)
for k, w in ((-1, 0.25), (1, 0.25)):
    sh = np.zeros((n, n)); ok = np.zeros((n, n), bool)
    a = slice(max(k, 0), n + min(k, 0)); b = slice(max(-k, 0), n + min(-k, 0))
    sh[b, b] = p0[a, a]
    ok[b, b] = ((sess[a] == sess[b]) & has[a])[:, None] & (sess[a] == sess[b])[None, :]
    num += w * np.where(ok, sh, 0); den += w * ok
p = (num / den).astype(np.float32); p[~has] = 0
print("RESULT" + json.dumps({"seconds": time.perf_counter() - t,
      "peak_rss_mib": vss_peak_rss_mib()}))
"""


def part_transitions(workdir: Path, res: dict, n: int = 6000):
    store = workdir / "tr-bench.zarr"
    shutil.rmtree(store, ignore_errors=True)
    ours = _child(_TR_OURS, n, store)
    theirs = _child(_TR_NUMPY, n)
    shutil.rmtree(store, ignore_errors=True)
    res["transitions"] = {"frames": n, "ours": ours, "numpy_in_memory": theirs,
                          "speedup": round(theirs["seconds"] / ours["seconds"], 2),
                          "rss_ratio_theirs_vs_ours": round(theirs["peak_rss_mib"]
                                                            / ours["peak_rss_mib"], 2)}
    print(json.dumps(res["transitions"], indent=1), flush=True)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--parts", default="scale,pca,transitions")
    ap.add_argument("--workdir", type=Path, default=Path("/tmp/vss-bench"))
    ap.add_argument("--sizes", default="2000,18000")
    args = ap.parse_args()
    args.workdir.mkdir(parents=True, exist_ok=True)
    res = json.loads(RESULTS.read_text()) if RESULTS.exists() else {}
    for part in args.parts.split(","):
        print(f"== {part}", flush=True)
        if part == "scale":
            part_scale(args.workdir, res, tuple(int(s) for s in args.sizes.split(",")))
        elif part == "pca":
            part_pca(args.workdir, res)
        else:
            part_transitions(args.workdir, res)
        RESULTS.parent.mkdir(parents=True, exist_ok=True)
        RESULTS.write_text(json.dumps(res, indent=2) + "\n")
    print(f"results: {RESULTS}")


if __name__ == "__main__":
    main()
