"""The synthetic capture rig's writers: EXR capture sessions, or frames straight into a corpus.

One speaker (a :class:`~vss_core.rig.face.FaceModel` made from ``seed``) says
``sentences_per_session`` sentences of real English words per session.  Frames are
rendered by dask tasks in blocks; frame ``n`` of session ``k`` depends only on
``(seed, k, n)``, so everything is reproducible and any block can be rendered alone.

* :func:`write_capture_set` writes the session format (``session.json``,
  ``depth/<n>.exr``, ``texture/<n>.exr``, ``phones.TextGrid`` or ``phones.lab``,
  ``audio.wav``) plus ``ground_truth.csv``: the mouth parameters and head pose of
  every frame, for evaluation.
* :func:`write_direct_corpus` skips the EXR files and appends the same frames
  directly to a corpus store, to make full-scale (18,000-frame) benchmark corpora.
"""

from __future__ import annotations

import copy
import csv
import json
import shutil
import threading
from collections.abc import Callable
from pathlib import Path

import numpy as np

from ..capture.exr import write_depth, write_texture
from ..capture.labels import PhoneIntervals, write_htk_lab, write_textgrid
from ..compute import run_tasks
from ..corpus.journal import CorpusTransaction
from ..corpus.store import is_corpus, read_corpus_attrs
from ..errors import CorpusError
from ..params import IngestParams
from ..progress import Progress
from .face import FIELD_MM, FaceModel
from .params import RigParams
from .session import make_session
from .speech import MOUTH_PARAMS, POSE_PARAMS

__all__ = ["write_capture_set", "write_direct_corpus", "RigFrameSource", "session_name",
           "rig_pixel_mm"]

_BLOCK = 16  # frames rendered per task in EXR mode


_local = threading.local()


def _thread_model(model: FaceModel) -> FaceModel:
    """This thread's own copy of ``model`` (FaceModel reuses buffers: not thread-safe)."""
    cache = getattr(_local, "models", None)
    if cache is None:
        cache = _local.models = {}
    key = id(model)
    if key not in cache or cache[key][0] is not model:
        cache[key] = (model, copy.deepcopy(model))
    return cache[key][1]


def rig_pixel_mm(params: RigParams) -> tuple[float, float]:
    """The rig's depth pixel pitch (rows, cols) mm: its field of view over the map size."""
    return (FIELD_MM[0] / params.depth_shape[0], FIELD_MM[1] / params.depth_shape[1])


def session_name(k: int) -> str:
    """Folder name of the rig's session ``k``."""
    return f"rig-s{k:03d}"


def _script(params: RigParams, seed: int, k: int, n_sentences: int):
    return make_session(params, int(np.random.SeedSequence([seed, k]).generate_state(1)[0]),
                        n_sentences)


class RigFrameSource:
    """One rig session as a frame source for :func:`vss_core.corpus.ingest.ingest_session`.

    Parameters
    ----------
    script : SessionScript
    model : FaceModel
    name : str
    fps : float
    n_frames : int, optional
        Keep only the first ``n_frames`` frames (labels are cut to match).
    """

    def __init__(self, script, model: FaceModel, name: str, fps: float, n_frames=None):
        self.script, self.model, self.name, self.fps = script, model, name, fps
        self.n_frames = int(script.n_frames if n_frames is None else n_frames)
        self.depth_shape = tuple(model.params.depth_shape)
        self.pixel_mm = rig_pixel_mm(model.params)
        self.texture_shape = tuple(model.params.texture_shape)
        end = self.n_frames / fps
        kept = [(s, min(e, end), p) for s, e, p in script.timings if s < end - 1e-9]
        self.timings = kept
        self.intervals = PhoneIntervals(
            start=np.array([t[0] for t in kept], dtype=np.float64),
            end=np.array([t[1] for t in kept], dtype=np.float64),
            phone=tuple(t[2] for t in kept),
            label=tuple(t[2] for t in kept),
            source=f"rig:{name}",
        )

    def read_frames(self, lo: int, hi: int, texture_dtype="float16"):
        """Render frames ``lo:hi``: ``depth (n, H, W) float32``, ``texture (n, TH, TW, 3)``."""
        n = hi - lo
        depth = np.empty((n, *self.depth_shape), dtype=np.float32)
        texture = np.empty((n, *self.texture_shape, 3), dtype=texture_dtype)
        for i, (d, t) in enumerate(self.script.frames(lo, hi, _thread_model(self.model))):
            depth[i] = d
            texture[i] = t
        return depth, texture

    def record(self) -> dict:
        return {"name": self.name, "source": "synthetic rig (direct mode)", "fps": self.fps,
                "speaker": "rig", "phone_set": "internal", "n_frames": self.n_frames,
                "labels": "", "audio": None, "pixel_mm": list(self.pixel_mm),
                "pixel_mm_default": False, "fingerprint": f"rig:{self.name}"}


def _write_ground_truth(path: Path, script, timings_fps: float, n_frames: int):
    t = np.arange(n_frames) / timings_fps
    iv_start = np.array([s for s, _, _ in script.timings])
    phones = [p for _, _, p in script.timings]
    idx = np.clip(np.searchsorted(iv_start, t + 1e-9, side="right") - 1, 0, None)
    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(["frame", "time", "phone", *MOUTH_PARAMS, *POSE_PARAMS])
        for n in range(n_frames):
            w.writerow([n, f"{t[n]:.6f}", phones[idx[n]],
                        *(f"{v:.4f}" for v in script.mouth[n]),
                        *(f"{v:.4f}" for v in script.pose[n])])


def _render_exr_block(script, model, folder: Path, lo: int, hi: int, half_depth: bool) -> int:
    for n, (d, t) in zip(range(lo, hi), script.frames(lo, hi, _thread_model(model))):
        write_depth(folder / "depth" / f"{n:05d}.exr", d, half=half_depth)
        write_texture(folder / "texture" / f"{n:05d}.exr", t, half=True)
    return hi - lo


def write_capture_set(out, *, n_sessions: int = 4, sentences_per_session: int = 5,
                      seed: int = 0, params: RigParams | None = None,
                      phone_set: str = "arpabet", label_format: str = "TextGrid",
                      audio: bool = True, half_depth: bool = False,
                      progress: Callable[[Progress], None] | None = None,
                      num_workers: int | None = None) -> list[Path]:
    """Write ``n_sessions`` synthetic capture sessions in the session format.

    Each session is written to a hidden temporary folder and renamed into place
    when complete, so a half-written session is never visible to ingest.

    Parameters
    ----------
    out : path-like
        Captures folder; sessions become ``out/rig-s000`` ...
    n_sessions, sentences_per_session : int
    seed : int
        Speaker identity and everything said.
    params : RigParams, optional
    phone_set : {"arpabet", "ipa"}
        Spelling of the written labels.
    label_format : {"TextGrid", "lab"}
    audio : bool
        Write ``audio.wav``.
    half_depth : bool
        Store depth as HALF instead of FLOAT.
    progress : callable, optional
    num_workers : int, optional

    Returns
    -------
    list of Path
        The session folders.

    Raises
    ------
    FileExistsError
        If a session folder already exists (nothing is overwritten).
    """
    params = params or RigParams()
    if label_format not in ("TextGrid", "lab"):
        raise ValueError(f"label_format is {label_format!r}; expected 'TextGrid' or 'lab'")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    names = [session_name(k) for k in range(n_sessions)]
    clash = [n for n in names if (out / n).exists()]
    if clash:
        raise FileExistsError(f"{out}: session folder(s) {clash} exist already; remove them or "
                              "write to another folder")
    model = FaceModel(params, seed)
    folders = []
    for k, name in enumerate(names):
        script = _script(params, seed, k, sentences_per_session)
        tmp = out / f".tmp-{name}"
        if tmp.exists():
            shutil.rmtree(tmp)
        (tmp / "depth").mkdir(parents=True)
        (tmp / "texture").mkdir()
        blocks = [(lo, min(lo + _BLOCK, script.n_frames))
                  for lo in range(0, script.n_frames, _BLOCK)]
        run_tasks(_render_exr_block, [(script, model, tmp, lo, hi, half_depth)
                                      for lo, hi in blocks],
                  [hi - lo for lo, hi in blocks], stage=f"render {name}", progress=progress,
                  num_workers=num_workers)
        duration = script.n_frames / params.fps
        timings = list(script.timings)
        if timings and timings[-1][2] == "sil":  # final silence runs to the end of the frames
            timings[-1] = (timings[-1][0], max(timings[-1][1], duration), "sil")
        if label_format == "TextGrid":
            write_textgrid(tmp / "phones.TextGrid", timings, phone_set, duration=duration)
        else:
            write_htk_lab(tmp / "phones.lab", timings, phone_set)
        if audio:
            from scipy.io import wavfile
            wavfile.write(tmp / "audio.wav", params.audio_rate, script.audio())
        _write_ground_truth(tmp / "ground_truth.csv", script, params.fps, script.n_frames)
        meta = {"fps": params.fps, "speaker": f"rig-speaker-{seed}", "phone_set": phone_set,
                "generator": "vss synthetic rig", "seed": seed, "session_index": k,
                "sentences": [" ".join(s) for s in script.sentences], "rig": params.to_dict(),
                "pixel_mm": list(rig_pixel_mm(params)),
                "rotation_centre_mm": [float(v) for v in model.rotation_centre]}
        (tmp / "session.json").write_text(json.dumps(meta, indent=2, ensure_ascii=False))
        tmp.rename(out / name)
        folders.append(out / name)
    return folders


def write_direct_corpus(corpus, n_frames: int, *, seed: int = 0,
                        params: RigParams | None = None, sentences_per_session: int = 10,
                        ingest_params: IngestParams | None = None,
                        progress: Callable[[Progress], None] | None = None,
                        num_workers: int | None = None, append: bool = False) -> dict:
    """Render ``n_frames`` rig frames straight into a new corpus store (no EXR files).

    Sessions of ``sentences_per_session`` sentences are appended until ``n_frames``
    frames are written (the last session is cut, labels with it).  The ground truth of
    every session goes to ``<corpus>.ground_truth/<session>.csv``.

    Parameters
    ----------
    append : bool
        Add ``n_frames`` more frames, as new sessions numbered after the corpus's
        (``rig-s<k>`` with ``k`` = its session count), to an existing corpus made
        by this function with the same ``seed`` and ``params``.

    Returns
    -------
    dict
        ``{"n_frames", "sessions", "bytes"}``: the corpus's frames, the sessions
        written and the store's size.

    Raises
    ------
    CorpusError
        If ``corpus`` exists already (or, with ``append``, is not a corpus).
    """
    from ..corpus.ingest import ingest_session

    params = params or RigParams()
    corpus = Path(corpus)
    k = 0
    if append:
        if not is_corpus(corpus):
            raise CorpusError(f"{corpus}: not a corpus; append=True adds sessions to one")
        k = len(read_corpus_attrs(corpus)["sessions"])
    elif corpus.exists() and (is_corpus(corpus) or any(corpus.iterdir())):
        raise CorpusError(f"{corpus}: exists already; direct mode writes a new corpus only")
    truth = corpus.parent / (corpus.name + ".ground_truth")
    truth.mkdir(parents=True, exist_ok=True)
    model = FaceModel(params, seed)
    create = {"fps": params.fps, "depth_shape": params.depth_shape,
              "texture_shape": params.texture_shape, "pixel_mm": rig_pixel_mm(params),
              "params": ingest_params or IngestParams()}
    done, names = 0, []
    while done < n_frames:
        script = _script(params, seed, k, sentences_per_session)
        take = min(script.n_frames, n_frames - done)
        source = RigFrameSource(script, model, session_name(k), params.fps, take)
        with CorpusTransaction(corpus, create=create) as tx:
            ingest_session(tx, source, progress=progress, num_workers=num_workers)
        _write_ground_truth(truth / f"{source.name}.csv", script, params.fps, take)
        names.append(source.name)
        done += take
        k += 1
    size = sum(p.stat().st_size for p in corpus.rglob("*") if p.is_file())
    attrs = read_corpus_attrs(corpus)
    return {"n_frames": attrs["n_frames"], "sessions": names, "bytes": size}
