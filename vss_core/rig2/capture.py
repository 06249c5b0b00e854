"""The second generator's sessions and writers (a test instrument, never tuned on).

A session (:func:`make_session`) is drawn from ``(seed, k)``: sentences from the
second vocabulary, gamma durations at a varying speaking rate, the task-dynamic mouth
trajectory (:mod:`vss_core.rig2.speech`), head drift (an Ornstein--Uhlenbeck walk of
translation and rotation) and nuisances the metric must ignore -- blinks, brow
raises and a slow smile.  Frame ``n``'s sensor noise comes from
``default_rng([seed, k, n])``.

* :func:`write_capture_set` writes the session format: ``session.json``,
  ``depth/<n>.exr``, ``texture/<n>.exr``, an MFA-style ``phones.TextGrid`` (ARPAbet
  with stress digits, ``""`` silences, ``sp`` short pauses) and ``ground_truth.csv``
  (the rig's columns: mouth state, head pose, plus the nuisances);
* :func:`write_direct_corpus` puts the same frames straight into a corpus (ground
  truth in ``<corpus>.ground_truth/<session>.csv``), for measurements.
"""

from __future__ import annotations

import csv
import json
import math
import shutil
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..capture.exr import write_depth, write_texture
from ..capture.labels import PhoneIntervals
from ..corpus.journal import CorpusTransaction
from ..corpus.store import read_corpus_attrs
from ..errors import CorpusError
from ..params import IngestParams
from .face import AnalyticFace
from .speech import MOUTH_PARAMS, articulate, make_sentences, timed_phones

__all__ = ["Session2", "make_session", "Rig2FrameSource", "write_capture_set",
           "write_direct_corpus", "session_name", "POSE_PARAMS"]

POSE_PARAMS = ("tx_mm", "ty_mm", "tz_mm", "yaw_deg", "pitch_deg", "roll_deg")
FPS = 25.0


def session_name(k: int) -> str:
    """Folder name of the second generator's session ``k``."""
    return f"gen2-{k:02d}"


@dataclass(frozen=True, eq=False)
class Session2:
    """A session of the second generator, everything but its pixels.

    Attributes
    ----------
    seed, index : int
    sentences : list of list of str
    timings : list of (float, float, str, str)
        ``(start, end, internal symbol, ARPAbet label)`` from 0.
    n_frames : int
    mouth : (n_frames, 4) float32
    pose : (n_frames, 6) float32
    nuisance : (n_frames, 3) float32
        ``smile``, ``brow``, ``blink`` (0..1).
    """

    seed: int
    index: int
    sentences: list
    timings: list
    n_frames: int
    mouth: np.ndarray = field(repr=False)
    pose: np.ndarray = field(repr=False)
    nuisance: np.ndarray = field(repr=False)


def _ou(n: int, rng, tau_frames: float, sd: float) -> np.ndarray:
    a = math.exp(-1.0 / tau_frames)
    x = np.empty(n)
    x[0] = rng.normal(0, sd)
    e = rng.normal(0, sd * math.sqrt(1 - a * a), n)
    for i in range(1, n):
        x[i] = a * x[i - 1] + e[i]
    return x


def _events(n: int, rng, rate_per_frame: float, lo: int, hi: int) -> np.ndarray:
    """0..1 raised-cosine bumps at Poisson times (lengths lo..hi frames)."""
    out = np.zeros(n)
    t = 0
    while True:
        t += int(rng.exponential(1.0 / rate_per_frame)) + 1
        if t >= n:
            return out
        m = int(rng.integers(lo, hi + 1))
        bump = 0.5 - 0.5 * np.cos(2 * np.pi * np.arange(m) / max(m - 1, 1))
        s = slice(t, min(t + m, n))
        out[s] = np.maximum(out[s], bump[:s.stop - s.start])
        t += m


def make_session(seed: int, k: int, n_sentences: int) -> Session2:
    """Draw session ``k`` of speaker ``seed`` with ``n_sentences`` sentences."""
    rng = np.random.default_rng([int(seed), int(k), 0x2E2])
    speech_rng, pose_rng, nuis_rng = rng.spawn(3)
    sentences = make_sentences(speech_rng, int(n_sentences))
    timings = timed_phones(sentences, speech_rng, fps=FPS)
    n = math.ceil(timings[-1][1] * FPS)
    mouth = articulate(timings, n, FPS)
    tau = 12.0 * FPS
    pose = np.stack([_ou(n, pose_rng, tau, 4.0), _ou(n, pose_rng, tau, 4.0),
                     _ou(n, pose_rng, tau, 2.0), _ou(n, pose_rng, tau, 1.5),
                     _ou(n, pose_rng, tau, 1.5), _ou(n, pose_rng, tau, 0.8)], axis=1)
    smile = np.clip(np.abs(_ou(n, nuis_rng, 8.0 * FPS, 0.45)), 0, 1)
    brow = _events(n, nuis_rng, 0.08 / FPS, int(0.6 * FPS), int(1.5 * FPS))
    blink = _events(n, nuis_rng, 0.3 / FPS, 4, 8)
    return Session2(int(seed), int(k), sentences, timings, n, mouth,
                    pose.astype(np.float32), np.stack([smile, brow, blink], 1).astype(np.float32))


def _render(face: AnalyticFace, s: Session2, n: int):
    rng = np.random.default_rng([s.seed, s.index, n])
    sm, br, bl = (float(v) for v in s.nuisance[n])
    return face.render(s.mouth[n], s.pose[n], sm, br, bl, rng)


class Rig2FrameSource:
    """A session of the second generator as a frame source for ingest."""

    def __init__(self, session: Session2, face: AnalyticFace, name: str):
        self.session, self.face, self.name, self.fps = session, face, name, FPS
        self.n_frames = session.n_frames
        self.depth_shape, self.texture_shape = face.depth_shape, face.texture_shape
        self.pixel_mm = face.pixel_mm
        t = session.timings
        self.intervals = PhoneIntervals(
            start=np.array([a for a, _, _, _ in t]), end=np.array([b for _, b, _, _ in t]),
            phone=tuple(p for _, _, p, _ in t), label=tuple(lab for *_, lab in t),
            source=f"gen2:{name}")

    def read_frames(self, lo: int, hi: int, texture_dtype="float16"):
        """``depth (n, H, W) float32``, ``texture (n, TH, TW, 3)`` of frames lo:hi."""
        depth = np.empty((hi - lo, *self.depth_shape), np.float32)
        tex = np.empty((hi - lo, *self.texture_shape, 3), texture_dtype)
        for i, n in enumerate(range(lo, hi)):
            depth[i], tex[i] = _render(self.face, self.session, n)
        return depth, tex

    def record(self) -> dict:
        return {"name": self.name, "source": "second generator (direct mode)", "fps": FPS,
                "speaker": f"gen2-{self.session.seed}", "phone_set": "arpabet",
                "n_frames": self.n_frames, "labels": "", "audio": None,
                "pixel_mm": list(self.pixel_mm), "pixel_mm_default": False,
                "fingerprint": f"gen2:{self.session.seed}:{self.name}"}


def _write_truth(path: Path, s: Session2) -> None:
    starts = np.array([a for a, _, _, _ in s.timings])
    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(["frame", "time", "phone", *MOUTH_PARAMS, *POSE_PARAMS, "smile", "brow",
                    "blink"])
        for n in range(s.n_frames):
            i = max(int(np.searchsorted(starts, n / FPS + 1e-9, side="right")) - 1, 0)
            w.writerow([n, f"{n / FPS:.6f}", s.timings[i][2],
                        *(f"{v:.4f}" for v in s.mouth[n]), *(f"{v:.4f}" for v in s.pose[n]),
                        *(f"{v:.4f}" for v in s.nuisance[n])])


def _write_textgrid(path: Path, s: Session2) -> None:
    """An MFA-style long TextGrid (tier ``phones``), written by hand (no praatio)."""
    xmax = s.n_frames / FPS
    rows = [(a, b if i < len(s.timings) - 1 else max(b, xmax), lab)
            for i, (a, b, _, lab) in enumerate(s.timings)]
    lines = ['File type = "ooTextFile"', 'Object class = "TextGrid"', "",
             "xmin = 0", f"xmax = {xmax}", "tiers? <exists>", "size = 1", "item []:",
             "    item [1]:", '        class = "IntervalTier"', '        name = "phones"',
             "        xmin = 0", f"        xmax = {xmax}",
             f"        intervals: size = {len(rows)}"]
    for i, (a, b, lab) in enumerate(rows, 1):
        lines += [f"        intervals [{i}]:", f"            xmin = {a}",
                  f"            xmax = {b}", f'            text = "{lab}"']
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")


def write_capture_set(out, *, n_sessions: int = 3, sentences_per_session: int = 4,
                      seed: int = 0, depth_shape=(60, 60), texture_shape=(64, 64)) -> list:
    """Write ``n_sessions`` sessions in the session format under ``out``.

    Returns
    -------
    list of Path
        The session folders (``out/gen2-00`` ...).
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    face = AnalyticFace(depth_shape, texture_shape, seed)
    folders = []
    for k in range(n_sessions):
        name = session_name(k)
        if (out / name).exists():
            raise FileExistsError(f"{out / name}: exists already")
        s = make_session(seed, k, sentences_per_session)
        tmp = out / f".tmp-{name}"
        if tmp.exists():
            shutil.rmtree(tmp)
        (tmp / "depth").mkdir(parents=True)
        (tmp / "texture").mkdir()
        for n in range(s.n_frames):
            d, t = _render(face, s, n)
            write_depth(tmp / "depth" / f"{n:05d}.exr", d)
            write_texture(tmp / "texture" / f"{n:05d}.exr", t)
        _write_textgrid(tmp / "phones.TextGrid", s)
        _write_truth(tmp / "ground_truth.csv", s)
        meta = {"fps": FPS, "speaker": f"gen2-speaker-{seed}", "phone_set": "arpabet",
                "generator": "vss second generator (task dynamics)", "seed": seed,
                "session_index": k, "sentences": [" ".join(x) for x in s.sentences],
                "pixel_mm": list(face.pixel_mm)}
        (tmp / "session.json").write_text(json.dumps(meta, indent=2))
        tmp.rename(out / name)
        folders.append(out / name)
    return folders


def write_direct_corpus(corpus, n_frames: int, *, seed: int = 0,
                        sentences_per_session: int = 10, depth_shape=(60, 60),
                        texture_shape=(64, 64), num_workers: int | None = None) -> dict:
    """Render ``n_frames`` frames of the second generator straight into a new corpus.

    Raises
    ------
    CorpusError
        ``corpus`` exists already.
    """
    from ..corpus.ingest import ingest_session

    corpus = Path(corpus)
    if corpus.exists() and any(corpus.iterdir()):
        raise CorpusError(f"{corpus}: exists already; direct mode writes a new corpus only")
    truth = corpus.parent / (corpus.name + ".ground_truth")
    truth.mkdir(parents=True, exist_ok=True)
    face = AnalyticFace(depth_shape, texture_shape, seed)
    create = {"fps": FPS, "depth_shape": tuple(depth_shape),
              "texture_shape": tuple(texture_shape), "pixel_mm": face.pixel_mm,
              "params": IngestParams()}
    done, k, names = 0, 0, []
    while done < n_frames:
        s = make_session(seed, k, sentences_per_session)
        source = Rig2FrameSource(s, face, session_name(k))
        with CorpusTransaction(corpus, create=create) as tx:
            ingest_session(tx, source, num_workers=num_workers)
        _write_truth(truth / f"{source.name}.csv", s)
        names.append(source.name)
        done += s.n_frames
        k += 1
    return {"n_frames": read_corpus_attrs(corpus)["n_frames"], "sessions": names}
