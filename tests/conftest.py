"""Shared fixtures: small generated capture sessions written with the real formats."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

from vss_core.capture.exr import write_depth, write_texture
from vss_core.capture.labels import write_htk_lab, write_textgrid

DEPTH = (12, 10)
TEXTURE = (16, 14)


def default_timings(n_frames: int, fps: float):
    """Phone timings covering n_frames: sil, then HH AH L OW repeated, then sil."""
    dur = n_frames / fps
    phones = ["h", "ʌ", "l", "əʊ", "w", "ɜː", "l", "d"]
    edges = np.linspace(0.1 * dur, 0.9 * dur, len(phones) + 1)
    t = [(0.0, float(edges[0]), "sil")]
    t += [(float(a), float(b), p) for a, b, p in zip(edges[:-1], edges[1:], phones)]
    t.append((float(edges[-1]), dur, "sil"))
    return t


def make_session(root: Path, name: str, n_frames: int = 10, fps: float = 25.0, *,
                 seed: int = 0, depth_shape=DEPTH, texture_shape=TEXTURE, label_format="TextGrid",
                 phone_set="arpabet", timings=None, half_depth=False, float_texture=False):
    """Write a capture session of random frames; returns (folder, depth, texture)."""
    rng = np.random.default_rng(seed)
    folder = root / name
    (folder / "depth").mkdir(parents=True)
    (folder / "texture").mkdir()
    (folder / "session.json").write_text(json.dumps({"fps": fps, "speaker": "test",
                                                     "phone_set": phone_set}))
    depth = (500 + 50 * rng.random((n_frames, *depth_shape))).astype(np.float32)
    depth[:, 0, :3] = np.nan
    if half_depth:
        depth = depth.astype(np.float16).astype(np.float32)
    texture = rng.random((n_frames, *texture_shape, 3)).astype(np.float32)
    if not float_texture:
        texture = texture.astype(np.float16)
    for n in range(n_frames):
        write_depth(folder / "depth" / f"{n:04d}.exr", depth[n], half=half_depth)
        write_texture(folder / "texture" / f"{n:04d}.exr", texture[n], half=not float_texture)
    timings = default_timings(n_frames, fps) if timings is None else timings
    if label_format == "TextGrid":
        write_textgrid(folder / "phones.TextGrid", timings, phone_set, duration=n_frames / fps)
    else:
        write_htk_lab(folder / "phones.lab", timings, phone_set)
    return folder, depth, texture


def http_get(url, headers=None, timeout: float = 60):
    """(status, headers, body) of a GET, errors included."""
    import urllib.error
    import urllib.request

    req = urllib.request.Request(url, headers=headers or {})
    try:
        with urllib.request.urlopen(req, timeout=timeout) as r:
            return r.status, dict(r.headers), r.read()
    except urllib.error.HTTPError as err:
        return err.code, dict(err.headers), err.read()


def tree_digest(path: Path) -> dict[str, str]:
    """sha256 of every file under path (relative path -> digest)."""
    return {str(p.relative_to(path)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(path.rglob("*")) if p.is_file()}


@pytest.fixture
def session_factory(tmp_path):
    root = tmp_path / "captures"
    root.mkdir()

    def factory(name, **kw):
        return make_session(root, name, **kw)

    factory.root = root
    return factory


class LowRankSource:
    """A frame source of smooth low-rank motion plus noise, for PCA/metric tests."""

    def __init__(self, name, n_frames, seed, depth_shape=(16, 16), texture_shape=(32, 32),
                 rank=4, noise=0.01, holes=True):
        rng = np.random.default_rng(seed)
        self.name, self.fps, self.n_frames = name, 25.0, n_frames
        self.depth_shape, self.texture_shape = tuple(depth_shape), tuple(texture_shape)
        t = np.arange(n_frames) / 25.0
        coef = np.stack([np.sin(2 * np.pi * (0.7 + 0.9 * k) * t + k) * (3.0 / (k + 1))
                         for k in range(rank)], axis=1)
        base_rng = np.random.default_rng(1234)  # same "speaker" in every session
        dmodes = base_rng.normal(size=(rank, *depth_shape))
        tmodes = base_rng.normal(size=(rank, *texture_shape, 3)) * 0.02
        self.depth = (500 + np.tensordot(coef, dmodes, 1)
                      + noise * 20 * rng.normal(size=(n_frames, *depth_shape))).astype(np.float32)
        if holes:
            self.depth[:, 0, :2] = np.nan
            self.depth[rng.random(self.depth.shape) < 0.002] = np.nan
        self.texture = np.clip(0.5 + np.tensordot(coef, tmodes, 1)
                               + noise * rng.normal(size=(n_frames, *texture_shape, 3)), 0, 1
                               ).astype(np.float16)
        from vss_core.capture.labels import PhoneIntervals
        tim = default_timings(n_frames, 25.0)
        self.intervals = PhoneIntervals(np.array([a for a, _, _ in tim]),
                                        np.array([b for _, b, _ in tim]),
                                        tuple(p for _, _, p in tim), tuple(p for _, _, p in tim),
                                        f"test:{name}")

    def read_frames(self, lo, hi, texture_dtype="float16"):
        return self.depth[lo:hi], self.texture[lo:hi].astype(texture_dtype)

    def record(self):
        return {"name": self.name, "source": "test", "fps": self.fps, "speaker": "t",
                "phone_set": "internal", "n_frames": self.n_frames, "labels": "", "audio": None,
                "fingerprint": f"test:{self.name}"}


def write_sources(corpus: Path, sources, frames_per_chunk=4):
    """Append frame sources to a (new or existing) corpus."""
    from vss_core.corpus.ingest import ingest_session
    from vss_core.corpus.journal import CorpusTransaction
    from vss_core.params import IngestParams

    s0 = sources[0]
    create = {"fps": s0.fps, "depth_shape": s0.depth_shape, "texture_shape": s0.texture_shape,
              "params": IngestParams(frames_per_chunk=frames_per_chunk)}
    for s in sources:
        with CorpusTransaction(corpus, create=create) as tx:
            ingest_session(tx, s, num_workers=2)
    return corpus


@pytest.fixture(scope="session")
def lowrank_corpus(tmp_path_factory):
    """Two sessions (41 + 30 frames) of low-rank motion; returns (path, sources)."""
    path = tmp_path_factory.mktemp("lowrank") / "corpus"
    sources = [LowRankSource("a", 41, 1), LowRankSource("b", 30, 2)]
    write_sources(path, sources)
    return path, sources


def staged_inbox(root: Path, seed: int):
    """Three small rig sessions rendered into ``root/staged``; the first two copied into
    ``root/inbox`` (the third arrives later in the test).  Returns (staged, inbox)."""
    import shutil

    from vss_core.rig.capture import write_capture_set
    from vss_core.rig.params import RigParams

    staged = root / "staged"
    write_capture_set(staged, n_sessions=3, sentences_per_session=2, seed=seed,
                      params=RigParams(depth_shape=(40, 40), texture_shape=(64, 64)),
                      num_workers=2)
    inbox = root / "inbox"
    inbox.mkdir()
    for name in ("rig-s000", "rig-s001"):
        shutil.copytree(staged / name, inbox / name)
    return staged, inbox


def built_rig(root: Path, *, n_sessions: int, sentences: int, seed: int, build_params):
    """Small rig sessions (40x40 depth, 64x64 texture) written, ingested and built;
    returns (captures, corpus)."""
    from vss_core.build import build
    from vss_core.corpus.ingest import ingest
    from vss_core.rig.capture import write_capture_set
    from vss_core.rig.params import RigParams

    caps = root / "captures"
    write_capture_set(caps, n_sessions=n_sessions, sentences_per_session=sentences, seed=seed,
                      params=RigParams(depth_shape=(40, 40), texture_shape=(64, 64)),
                      num_workers=2)
    corpus = root / "corpus.zarr"
    ingest(caps, corpus, num_workers=2)
    build(corpus, build_params, num_workers=2)
    return caps, corpus


def viewer_synthesis(root: Path, seed: int = 11):
    """A small built rig corpus (3 sessions of 2 sentences, 50x50 depth, 128x128 texture)
    and a leave-one-out resynthesis of session ``rig-s001`` (its phones and audio, units
    of the other sessions only), with the ``reference`` to its captured frames in
    ``synthesis.json``.  Returns ``(captures, corpus, out)``."""
    import json

    from vss_core.build import build
    from vss_core.corpus.ingest import ingest
    from vss_core.params import BuildParams, PCAParams, TransitionParams
    from vss_core.rig.capture import write_capture_set
    from vss_core.rig.params import RigParams
    from vss_core.synthesis.output import synthesize
    from vss_core.synthesis.targets import prepare_target

    caps, corpus, out = root / "captures", root / "corpus.zarr", root / "synthesis"
    write_capture_set(caps, n_sessions=3, sentences_per_session=2, seed=seed,
                      params=RigParams(depth_shape=(50, 50), texture_shape=(128, 128)),
                      num_workers=2)
    ingest(caps, corpus, num_workers=2)
    build(corpus, BuildParams(pca=PCAParams(n_components=8),
                              transitions=TransitionParams(block=256)), num_workers=2)
    sess = caps / "rig-s001"
    version, target, _, _ = prepare_target(corpus, phones=sess / "phones.TextGrid",
                                           audio=sess / "audio.wav")
    res = synthesize(corpus, target, out, audio=sess / "audio.wav", version=version,
                     exclude_sessions=("rig-s001",))
    info = json.loads((out / "synthesis.json").read_text())
    n_captured = len(list((sess / "depth").glob("*.exr")))
    info["reference"] = {"session": "rig-s001",
                         "source_frames": [0, min(n_captured, res.n_frames)]}
    (out / "synthesis.json").write_text(json.dumps(info, indent=1))
    return caps, corpus, out


class LoopbackCluster:
    """A real ``dask scheduler`` and ``dask worker`` processes on loopback, the workers
    started in their own working directory (never the test's), as a cluster of other
    machines would be.  Use as a context manager; ``address`` is the scheduler's.

    Parameters
    ----------
    workdir : Path
        Parent of the workers' working directories (created).
    n_workers : int
    wrap : list of str, optional
        A command prefix for the worker processes (e.g. ``unshare -m ...`` to give a
        worker its own view of the file system).
    env : dict, optional
        Extra environment of every process (e.g. ``PYTHONPATH`` for task modules).
    """

    def __init__(self, workdir: Path, n_workers: int = 2, *, wrap=None, env=None):
        import os
        import sys

        self.workdir = Path(workdir)
        self.n_workers = n_workers
        self.wrap = list(wrap or [])
        self.env = os.environ | (env or {})
        self.bin = Path(sys.executable).parent
        self.procs = []
        self.address = None

    def __enter__(self):
        import socket
        import subprocess

        from vss_core.cluster import connect

        with socket.socket() as sock:
            sock.bind(("127.0.0.1", 0))
            port = sock.getsockname()[1]
        self.address = f"tcp://127.0.0.1:{port}"
        self.workdir.mkdir(parents=True, exist_ok=True)
        self.procs.append(subprocess.Popen(
            [str(self.bin / "dask"), "scheduler", "--host", "127.0.0.1", "--port", str(port),
             "--no-dashboard"], env=self.env, cwd=self.workdir,
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        for i in range(self.n_workers):
            cwd = self.workdir / f"worker-{i}"
            cwd.mkdir(parents=True, exist_ok=True)
            self.procs.append(subprocess.Popen(
                [*self.wrap, str(self.bin / "dask"), "worker", self.address, "--nthreads", "1",
                 "--nworkers", "1", "--host", "127.0.0.1", "--no-dashboard",
                 "--local-directory", str(cwd)], env=self.env, cwd=cwd,
                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        try:
            with connect(self.address, timeout=60, min_workers=self.n_workers):
                pass
        except BaseException:
            self.__exit__(None, None, None)
            raise
        return self

    def __exit__(self, *exc):
        import subprocess

        for p in self.procs[::-1]:
            p.terminate()
        for p in self.procs:
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        self.procs = []
        return False


def can_unshare_mounts() -> bool:
    """Whether this machine lets a process take a private mount namespace (root with
    CAP_SYS_ADMIN): the fault tests mount a tiny tmpfs, a read-only bind or an alias."""
    import shutil
    import subprocess

    if shutil.which("unshare") is None:
        return False
    res = subprocess.run(["unshare", "-m", "--propagation", "private", "sh", "-c",
                          "mount -t tmpfs none /mnt"], capture_output=True)
    return res.returncode == 0


def glibc() -> bool:
    """Whether this C library is glibc (it has ``malloc_stats``)."""
    import ctypes
    try:
        return hasattr(ctypes.CDLL(None), "malloc_stats")
    except (OSError, TypeError):  # pragma: no cover - Windows
        return False


def malloc_env() -> dict:
    """This environment without malloc settings (``deploy/env.sh`` sets one)."""
    import os
    return {k: v for k, v in os.environ.items()
            if not k.startswith("MALLOC_") and k != "GLIBC_TUNABLES"}
