"""The corpus on Icechunk vs today's store, side by side (the design decision of issue 11).

A prototype, not part of vss: :class:`IcechunkCorpus` holds the same arrays, chunks and
codecs as :mod:`vss_core.corpus.store`, in an Icechunk repository on the local file
system (an ingest = one commit on branch ``main``).  Both stores are fed the same
frames through the same chunk-aligned parallel writes (two threads, the ingest's own
block layout), so the figures compare the stores, not the EXR decoder.

Parts (``--parts``, default all):

* ``throughput``  ingest (write + commit) and read (every chunk of depth and texture;
                  and the same through ``xarray.open_zarr``) frames/s, full resolution
                  (200x200 float32 depth + 512x512x3 float16 texture), in-process;
* ``kill``        kill -9 at every marker of a 3-session ingest (after each chunk write,
                  before and after each commit, and -- today's store -- between commit
                  and re-consolidation) plus timed kills inside the commit; after each
                  kill: does a reader open the store, does it show exactly the committed
                  sessions with their exact frames, and does a re-run end equal to a
                  clean ingest;
* ``damage``      one chunk file of ``texture`` deleted: what a read returns;
* ``code``        lines of today's transaction machinery that Icechunk would replace.

    python bench/bench_icechunk.py                       # everything -> bench/results/icechunk.json
    python bench/bench_icechunk.py --parts kill --frames 30

Needs ``pip install -e '.[bench]'`` (icechunk).  Everything is written under
``--workdir`` (default /tmp/vss-bench/icechunk).
"""

from __future__ import annotations

import argparse
import fcntl
import inspect
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import zarr
from common import Bench

from vss_core.corpus import store as vstore
from vss_core.corpus import versions as vversions
from vss_core.corpus.ingest import _aligned_blocks, ingest_session
from vss_core.corpus.journal import CorpusTransaction
from vss_core.corpus.store import open_corpus, read_corpus_attrs
from vss_core.params import IngestParams

CHUNK = 16
_MARK = "@@ "


# -- frames ------------------------------------------------------------------------

class MemorySource:
    """A session of frames held in memory (a frame source for ``ingest_session``)."""

    def __init__(self, name, depth, texture, fps=25.0):
        from vss_core.capture.labels import PhoneIntervals

        self.name, self.fps = name, fps
        self.depth, self.texture = depth, texture
        self.n_frames = len(depth)
        self.depth_shape, self.texture_shape = depth.shape[1:], texture.shape[1:3]
        dur = self.n_frames / fps
        self.intervals = PhoneIntervals(np.array([0.0, dur / 2]), np.array([dur / 2, dur]),
                                        ("sil", "ɑː"), ("sil", "AA"), f"mem:{name}")

    def read_frames(self, lo, hi, texture_dtype="float16"):
        return self.depth[lo:hi], self.texture[lo:hi].astype(texture_dtype)

    def record(self):
        return {"name": self.name, "source": "memory", "fps": self.fps, "speaker": "rig",
                "phone_set": "internal", "n_frames": self.n_frames, "labels": "",
                "audio": None, "fingerprint": f"mem:{self.name}"}


def rig_sources(n_sessions: int, n_frames: int, small: bool, seed: int = 3):
    """``n_sessions`` rig sessions of ``n_frames`` frames each, rendered into memory."""
    from vss_core.rig.capture import RigFrameSource, _script, session_name
    from vss_core.rig.face import FaceModel
    from vss_core.rig.params import RigParams

    params = RigParams(depth_shape=(50, 50), texture_shape=(128, 128)) if small else RigParams()
    model = FaceModel(params, seed)
    out = []
    for k in range(n_sessions):
        script = _script(params, seed, k, 3)
        src = RigFrameSource(script, model, session_name(k), params.fps,
                             min(n_frames, script.n_frames))
        d, t = src.read_frames(0, src.n_frames)
        out.append(MemorySource(src.name, d, t))
    return out


# -- the prototype ------------------------------------------------------------------

class IcechunkCorpus:
    """The corpus layout of :mod:`vss_core.corpus.store` in an Icechunk repository.

    One ingest of a session is one commit on ``main``.  Local file system storage is
    not safe for concurrent commits (Icechunk warns so), so writers still take an
    ``flock`` on a file beside the repository.
    """

    def __init__(self, path):
        import icechunk

        self.path = Path(path)
        self.storage = icechunk.local_filesystem_storage(str(self.path))
        self.repo = icechunk.Repository.open_or_create(self.storage)

    def _lock(self):
        fh = open(str(self.path) + ".lock", "a+")
        fcntl.flock(fh, fcntl.LOCK_EX)
        return fh

    def reader(self):
        """The committed corpus: a zarr group of the branch tip (None before the first
        commit)."""
        store = self.repo.readonly_session("main").store
        try:
            return zarr.open_group(store, mode="r")
        except zarr.errors.GroupNotFoundError:
            return None

    def add_session(self, src, *, marker=None, workers=2):
        """Append one session and commit (the whole ingest of a session)."""
        lock = self._lock()
        try:
            session = self.repo.writable_session("main")
            g = zarr.open_group(session.store, mode="a", zarr_format=3)
            if "depth" not in g:
                self._create(g, src)
            attrs = dict(g.attrs)
            f0, i0 = attrs["n_frames"], attrs["n_intervals"]
            n, m = src.n_frames, len(src.intervals)
            for _name, arr in g.arrays():
                dim = arr.metadata.dimension_names[0]
                arr.resize(((f0 + n) if dim == "frame" else (i0 + m), *arr.shape[1:]))
            depth, texture = g["depth"], g["texture"]

            def write(block):
                lo, hi = block
                d, t = src.read_frames(lo, hi)
                depth[f0 + lo:f0 + hi] = d
                texture[f0 + lo:f0 + hi] = t
                if marker:
                    marker(f"chunk {src.name}")

            with ThreadPoolExecutor(workers) as pool:
                list(pool.map(write, _aligned_blocks(f0, n, CHUNK)))
            frames = np.arange(n)
            g["session"][f0:f0 + n] = np.full(n, src.name, dtype=object)
            g["time"][f0:f0 + n] = frames / src.fps
            g["source_frame"][f0:f0 + n] = frames.astype(np.int32)
            g["phone"][f0:f0 + n] = src.intervals.frame_phones(n, src.fps)
            g["interval_session"][i0:i0 + m] = np.full(m, src.name, dtype=object)
            g["interval_start"][i0:i0 + m] = src.intervals.start
            g["interval_end"][i0:i0 + m] = src.intervals.end
            g["interval_phone"][i0:i0 + m] = np.asarray(src.intervals.phone, dtype=object)
            g["interval_label"][i0:i0 + m] = np.asarray(src.intervals.label, dtype=object)
            g.attrs.update({"n_frames": f0 + n, "n_intervals": i0 + m,
                            "sessions": [*attrs["sessions"], src.record()]})
            if marker:
                marker(f"commit {src.name}")
            session.commit(f"ingest {src.name}")
            if marker:
                marker(f"committed {src.name}")
        finally:
            lock.close()

    @staticmethod
    def _create(g, src):
        codec = (zarr.codecs.BloscCodec(cname="lz4", clevel=5, shuffle="shuffle"),)
        g.create_array("depth", shape=(0, *src.depth_shape), chunks=(CHUNK, *src.depth_shape),
                       dtype="float32", fill_value=np.nan, compressors=codec,
                       dimension_names=("frame", "y", "x"))
        g.create_array("texture", shape=(0, *src.texture_shape, 3),
                       chunks=(CHUNK, *src.texture_shape, 3), dtype="float16", fill_value=0.0,
                       compressors=codec, dimension_names=("frame", "ty", "tx", "channel"))
        for name, dtype, fill in (("session", str, ""), ("time", "float64", 0.0),
                                  ("source_frame", "int32", 0), ("phone", str, "")):
            g.create_array(name, shape=(0,), chunks=(4096,), dtype=dtype, fill_value=fill,
                           dimension_names=("frame",))
        for name, dtype, fill in (("interval_session", str, ""),
                                  ("interval_start", "float64", 0.0),
                                  ("interval_end", "float64", 0.0), ("interval_phone", str, ""),
                                  ("interval_label", str, "")):
            g.create_array(name, shape=(0,), chunks=(4096,), dtype=dtype, fill_value=fill,
                           dimension_names=("interval",))
        g.attrs.update({"vss_format": 1, "fps": 25.0, "n_frames": 0, "n_intervals": 0,
                        "sessions": [], "depth_shape": list(src.depth_shape),
                        "texture_shape": list(src.texture_shape)})


def ours_add_session(path, src, *, marker=None, workers=2):
    """Today's store: one CorpusTransaction per session (the real ingest code)."""
    create = {"fps": src.fps, "depth_shape": src.depth_shape,
              "texture_shape": src.texture_shape, "params": IngestParams(frames_per_chunk=CHUNK)}
    with CorpusTransaction(path, create=create, wait=True) as tx:
        progress = None
        if marker:
            def progress(p):
                marker(f"chunk {src.name}")
        ingest_session(tx, src, num_workers=workers, progress=progress)
        if marker:
            marker(f"commit {src.name}")
    if marker:
        marker(f"committed {src.name}")


# -- throughput -----------------------------------------------------------------------

def _read_all(group, workers=2) -> int:
    depth, texture = group["depth"], group["texture"]
    n = depth.shape[0]

    def one(lo):
        depth[lo:lo + CHUNK]
        texture[lo:lo + CHUNK]
        return min(CHUNK, n - lo)

    with ThreadPoolExecutor(workers) as pool:
        return sum(pool.map(one, range(0, n, CHUNK)))


def _read_xarray(ds) -> int:
    n = ds.sizes["frame"]
    for lo in range(0, n, CHUNK):
        _ = ds["depth"][lo:lo + CHUNK].values, ds["texture"][lo:lo + CHUNK].values
    return n


def part_throughput(workdir: Path, res: dict, n_sessions: int, n_frames: int, runs: int = 5):
    import icechunk
    import xarray as xr

    print(f"rendering {n_sessions} x {n_frames} full-resolution rig frames ...", flush=True)
    sources = rig_sources(n_sessions, n_frames, small=False)
    total = sum(s.n_frames for s in sources)
    out = {"frames": total, "sessions": n_sessions, "chunk": CHUNK, "threads": 2, "runs": []}
    for run in range(runs):
        row = {}
        for kind in (("ours", "icechunk") if run % 2 == 0 else ("icechunk", "ours")):
            path = workdir / f"tp-{kind}"
            shutil.rmtree(path, ignore_errors=True)
            t0 = time.perf_counter()
            if kind == "ours":
                for s in sources:
                    ours_add_session(path, s)
            else:
                ic_corpus = IcechunkCorpus(path)
                for s in sources:
                    ic_corpus.add_session(s)
            t_ingest = time.perf_counter() - t0
            size = sum(p.stat().st_size for p in path.rglob("*") if p.is_file())
            files = sum(1 for p in path.rglob("*") if p.is_file())
            os.sync()
            t0 = time.perf_counter()
            group = (zarr.open_group(str(path), mode="r") if kind == "ours"
                     else IcechunkCorpus(path).reader())
            assert _read_all(group) == total
            t_read = time.perf_counter() - t0
            t_verified = None
            if kind == "ours":
                try:  # vss's own reads: every chunk checked against the checksum manifest
                    from vss_core.corpus.store import open_verified
                except ImportError:
                    pass
                else:
                    t0 = time.perf_counter()
                    assert _read_all(open_verified(path)) == total
                    t_verified = time.perf_counter() - t0
            t0 = time.perf_counter()
            if kind == "ours":
                ds = xr.open_zarr(str(path))
            else:
                repo = icechunk.Repository.open(icechunk.local_filesystem_storage(str(path)))
                ds = xr.open_zarr(repo.readonly_session("main").store, consolidated=False)
            _read_xarray(ds)
            t_xr = time.perf_counter() - t0
            row[kind] = {"ingest_fps": total / t_ingest, "read_fps": total / t_read,
                         "xarray_read_fps": total / t_xr, "bytes": size, "files": files}
            if t_verified:
                row[kind]["verified_read_fps"] = total / t_verified
            print(f"  run {run} {kind:9s} ingest {total / t_ingest:7.1f} frames/s  read "
                  f"{total / t_read:7.1f} frames/s  xarray read {total / t_xr:7.1f} frames/s  "
                  f"{size / 1e6:.1f} MB in {files} files", flush=True)
        out["runs"].append(row)
    # equal content
    a = zarr.open_group(str(workdir / "tp-ours"), mode="r")
    b = IcechunkCorpus(workdir / "tp-icechunk").reader()
    out["equal"] = bool(np.array_equal(a["texture"][:], b["texture"][:])
                        and np.array_equal(a["depth"][:], b["depth"][:], equal_nan=True))
    best = {k: {m: float(np.median([r[k][m] for r in out["runs"] if m in r[k]]))
                for m in out["runs"][0][k]} for k in ("ours", "icechunk")}
    out["median"] = best
    out["range"] = {k: {m: [min(r[k][m] for r in out["runs"] if m in r[k]),
                            max(r[k][m] for r in out["runs"] if m in r[k])]
                        for m in out["runs"][0][k]} for k in ("ours", "icechunk")}
    out["ratio_icechunk_over_ours"] = {m: best["icechunk"][m] / best["ours"][m]
                                       for m in ("ingest_fps", "read_fps", "xarray_read_fps")}
    res["throughput"] = out
    print(json.dumps(out["ratio_icechunk_over_ours"], indent=2), flush=True)


# -- kill -9 ------------------------------------------------------------------------

def _child(kind: str, path: str, n_frames: int, pause: float):
    """Ingest the three kill-test sessions into ``path``, printing a line at each marker."""
    sources = rig_sources(3, n_frames, small=True)

    def marker(text):
        print(_MARK + text, flush=True)
        if pause:
            time.sleep(pause)

    if kind == "ours":
        real_consolidate = vstore.consolidate

        def consolidate(path):  # today's store: the commit is attributes + consolidation
            marker("consolidate")
            real_consolidate(path)
            marker("consolidated")

        vstore.consolidate = consolidate
    known = set()
    if kind == "ours" and Path(path).exists() and vstore.is_corpus(path):
        known = {s["name"] for s in read_corpus_attrs(path)["sessions"]}
    elif kind == "icechunk" and Path(path).exists():
        g = IcechunkCorpus(path).reader()
        known = {s["name"] for s in g.attrs["sessions"]} if g is not None else set()
    ic_corpus = IcechunkCorpus(path) if kind == "icechunk" else None
    for s in sources:
        if s.name in known:
            continue
        if kind == "ours":
            ours_add_session(path, s, marker=marker)
        else:
            ic_corpus.add_session(s, marker=marker)
    print(_MARK + "done", flush=True)


def _committed_view(kind: str, path: Path, sources) -> tuple[str, int]:
    """What a reader sees after a kill: ("ok", sessions) or ("error: ...", -1)."""
    try:
        if kind == "ours":
            if not path.exists() or not vstore.is_corpus(path):
                return "ok", 0
            ds = open_corpus(path)  # the documented reader
            names = [s["name"] for s in read_corpus_attrs(path)["sessions"]]
            depth, texture = ds["depth"].values, ds["texture"].values
        else:
            if not path.exists():
                return "ok", 0
            g = IcechunkCorpus(path).reader()
            if g is None:
                return "ok", 0
            names = [s["name"] for s in g.attrs["sessions"]]
            n = g.attrs["n_frames"]
            depth, texture = g["depth"][:n], g["texture"][:n]
    except Exception as err:  # what a reader would hit
        return f"error: {type(err).__name__}: {str(err)[:160]}", -1
    want = [s.name for s in sources[:len(names)]]
    if names != want:
        return f"wrong sessions {names}", -1
    if len(names):
        d = np.concatenate([s.depth for s in sources[:len(names)]])
        t = np.concatenate([s.texture for s in sources[:len(names)]])
        if not (np.array_equal(depth, d, equal_nan=True) and np.array_equal(texture, t)):
            return "frames differ from the committed sessions", -1
    return "ok", len(names)


def _run_child(kind, path, n_frames, kill_after=None, delay=None, pause=0.0):
    cmd = [sys.executable, __file__, "--child", kind, str(path), "--frames", str(n_frames),
           "--pause", str(pause)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=os.environ | {"ICECHUNK_LOG": "error"})
    lines = []
    killed = False
    for line in proc.stdout:
        if not line.startswith(_MARK):
            continue
        line = line[len(_MARK):]
        lines.append(line.strip())
        if kill_after is not None and line.strip() == kill_after[0] and \
                lines.count(kill_after[0]) == kill_after[1]:
            if delay:
                time.sleep(delay)
            os.kill(proc.pid, signal.SIGKILL)
            killed = True
            break
    proc.wait()
    err = proc.stderr.read()
    return lines, killed, proc.returncode, err


def part_kill(workdir: Path, res: dict, n_frames: int):
    sources = rig_sources(3, n_frames, small=True)
    out = {}
    for kind in ("ours", "icechunk"):
        clean = workdir / f"kill-{kind}-clean"
        shutil.rmtree(clean, ignore_errors=True)
        lines, _, rc, err = _run_child(kind, clean, n_frames)
        assert rc == 0, err[-2000:]
        markers = [ln for ln in lines if ln != "done"]
        points = []
        seen: dict = {}
        for m in markers:
            seen[m] = seen.get(m, 0) + 1
            points.append(((m, seen[m]), None))
        # timed kills inside the commit (Icechunk's commit is one call we cannot hook)
        commits = [m for m in markers if m.startswith("commit ")]
        for m in commits:
            for d in (0.0005, 0.002, 0.005):
                points.append(((m, 1), d))
        rows = []
        for (mk, delay) in points:
            path = workdir / f"kill-{kind}"
            shutil.rmtree(path, ignore_errors=True)
            Path(str(path) + ".lock").unlink(missing_ok=True)
            _, killed, _, _ = _run_child(kind, path, n_frames, kill_after=mk, delay=delay,
                                         pause=0.0)
            seen_state, k = _committed_view(kind, path, sources)
            _, _, rc, err = _run_child(kind, path, n_frames)  # the re-run
            final, k_final = _committed_view(kind, path, sources)
            rows.append({"point": f"{mk[0]} #{mk[1]}" + (f" +{delay * 1e3:g} ms" if delay else ""),
                         "killed": killed, "reader_after_kill": seen_state,
                         "sessions_visible": k, "rerun_rc": rc,
                         "rerun_error": err.strip().splitlines()[-1] if rc else "",
                         "after_rerun": final, "sessions_after_rerun": k_final})
        bad_read = [r["point"] for r in rows if r["reader_after_kill"] != "ok"]
        bad_rerun = [r["point"] for r in rows if r["rerun_rc"] or r["after_rerun"] != "ok"
                     or r["sessions_after_rerun"] != 3]
        out[kind] = {"points": len(rows), "reader_failures": bad_read,
                     "rerun_failures": bad_rerun, "rows": rows}
        print(f"  {kind:9s} {len(rows)} kill points: reader failed at {len(bad_read)} "
              f"{bad_read[:6]}; re-run failed at {len(bad_rerun)} {bad_rerun[:6]}", flush=True)
    res["kill"] = out


# -- damage -------------------------------------------------------------------------

def _damage(kind: str, victim: Path, how: str) -> None:
    if how == "deleted":
        victim.unlink()
    elif how == "truncated":
        victim.write_bytes(victim.read_bytes()[:-50])
    else:  # one byte flipped, same size
        data = bytearray(victim.read_bytes())
        data[len(data) // 2] ^= 0xFF
        victim.write_bytes(bytes(data))


def part_damage(workdir: Path, res: dict):
    """One texture chunk file deleted, truncated or with one byte flipped: what a read of
    the whole texture array returns, with each store's own reader."""
    sources = rig_sources(1, 40, small=True)
    out = {}
    for how in ("deleted", "truncated", "flipped"):
        for kind in ("ours", "icechunk"):
            path = workdir / f"damage-{kind}"
            shutil.rmtree(path, ignore_errors=True)
            if kind == "ours":
                ours_add_session(path, sources[0])
                victim = sorted((path / "texture" / "c").iterdir())[1]
                victim = next(p for p in victim.rglob("*") if p.is_file())
            else:
                IcechunkCorpus(path).add_session(sources[0])
                chunks = sorted((path / "chunks").iterdir(), key=lambda p: p.stat().st_size)
                victim = chunks[-1]  # the largest chunk objects are texture chunks
            _damage(kind, victim, how)
            try:
                if kind == "ours":
                    try:  # vss's own reader, where this vss has one
                        from vss_core.corpus.store import open_verified
                        g = open_verified(path)
                    except ImportError:
                        g = zarr.open_group(str(path), mode="r")
                else:
                    g = IcechunkCorpus(path).reader()
                tex = g["texture"][:]
                wrong = int((tex != sources[0].texture).reshape(len(tex), -1).any(axis=1).sum())
                got = f"read succeeded; {wrong} frame(s) differ from what was written"
            except Exception as err:
                got = f"read failed: {type(err).__name__}: {' '.join(str(err).split())[:200]}"
            out[f"{how}/{kind}"] = got
            print(f"  {kind:9s} one texture chunk {how} -> {got}", flush=True)
    res["damage"] = out


# -- code ---------------------------------------------------------------------------

def _lines(obj) -> int:
    return len(inspect.getsourcelines(obj)[0])


def part_code(res: dict):
    """Lines of today's machinery that an Icechunk store would make unnecessary."""
    replaced = {
        "journal.CorpusTransaction (journal, rollback, commit)": _lines(CorpusTransaction),
        "store.consolidate": _lines(vstore.consolidate),
        "versions.link_tree (hard links)": _lines(vversions.link_tree),
        "versions.publish / write_pointer / recover": _lines(vversions.publish)
        + _lines(vversions.write_pointer) + _lines(vversions.recover),
        "versions.collect_garbage / _trash": _lines(vversions.collect_garbage)
        + _lines(vversions._trash),
    }
    try:
        from vss_core.corpus import integrity
        replaced["integrity (checksum manifest, verify)"] = len(
            inspect.getsource(integrity).splitlines())
    except ImportError:
        pass
    kept = {"store.corpus_lock (local FS commits are not safe for concurrency)":
            _lines(vstore.corpus_lock)}
    res["code"] = {"replaced_lines": replaced, "total_replaced": sum(replaced.values()),
                   "still_needed": kept,
                   "prototype_adapter_lines": _lines(IcechunkCorpus)}
    print(json.dumps(res["code"], indent=2), flush=True)


def main(argv=None):
    bench = Bench(__doc__, "icechunk.json", parts="throughput,kill,damage,code",
                  workdir="/tmp/vss-bench/icechunk", stamp=False, quick={"parts": "code"})
    bench.add("--sessions", type=int, default=2)
    bench.add("--frames", type=int, default=160, help="frames per session")
    bench.add("--runs", type=int, default=5, help="throughput runs (median reported)")
    bench.add("--label", default="current", help="key of this run in the results "
              "(e.g. 'before' for a run with PYTHONPATH pointing at an older vss)")
    bench.add("--child", nargs=2, metavar=("KIND", "PATH"), help=argparse.SUPPRESS)
    bench.add("--pause", type=float, default=0.0, help=argparse.SUPPRESS)
    args = bench.parse(argv)
    if args.child:
        _child(args.child[0], args.child[1], args.frames, args.pause)
        return
    import icechunk

    import vss_core

    res = bench.results.setdefault(args.label, {})
    res["vss_core"] = str(Path(vss_core.__file__).parent)
    res["versions"] = {"icechunk": icechunk.__version__, "zarr": zarr.__version__}
    res.update(bench.provenance())
    bench.run_parts({
        "throughput": lambda: part_throughput(args.workdir, res, args.sessions, args.frames,
                                              args.runs),
        "kill": lambda: part_kill(args.workdir, res, min(args.frames, 40)),
        "damage": lambda: part_damage(args.workdir, res),
        "code": lambda: part_code(res)}, into=res)


if __name__ == "__main__":
    main()
