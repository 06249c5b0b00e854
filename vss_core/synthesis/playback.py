"""The frames synthesis plays: corpus frames with the captured head motion removed.

A corpus version's ``pose`` stage holds every frame's head pose against a reference
pose (:mod:`vss_core.similarity.pose`).  :class:`PlaybackFrames` reads frames in playback
order (one zarr chunk at a time, :class:`~vss_core.corpus.frames.FrameFetcher`) and
stabilises each to the reference pose, so consecutive output frames taken from different
places of the capture show the head in one place: a join never shows the capture's
head jumping.  The synthesis then applies a head motion of its own (the renderer's).
``stabilise=False`` (or a version built without stabilisation) plays frames as captured.
"""

from __future__ import annotations

import threading
from collections import deque
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from ..corpus.frames import FrameFetcher
from ..corpus.versions import open_stage, version_attrs
from ..params import PoseParams
from ..similarity.pose import PoseReference, PoseTrack, track_stabiliser
from ..similarity.store import read_pose

__all__ = ["PlaybackFrames", "load_pose", "captured_motion", "HEAD_POSES"]


def load_pose(corpus, version: str) -> tuple[PoseReference | None, PoseTrack | None, dict]:
    """A version's head poses: (reference or None, track or None, pose group attributes).

    Versions built before head stabilisation existed have no ``pose`` stage: (None, None,
    {}).
    """
    if "pose" not in version_attrs(corpus, version).get("fingerprints", {}):
        return None, None, {}
    g = open_stage(corpus, "pose", version)
    ref, track = read_pose(g)
    return ref, track, dict(g.attrs)


class PlaybackFrames:
    """Frames of one corpus version as synthesis plays them.

    Parameters
    ----------
    corpus : path-like
    version : str or None
        None only with ``pose_group``.
    stabilise : bool
        Remove the captured head motion (when the version has poses).
    cache : int
        Zarr chunks kept (see :class:`~vss_core.corpus.frames.FrameFetcher`).
    pose_group : zarr.Group, optional
        Head poses from this ``pose`` stage group instead of the version's.

    Attributes
    ----------
    stabilised : bool
        Whether frames come out stabilised.
    reference : PoseReference or None
    track : PoseTrack or None
    """

    def __init__(self, corpus, version: str | None, *, stabilise: bool = True, cache: int = 3,
                 pose_group=None):
        self.fetch = FrameFetcher(corpus, cache=cache)
        if pose_group is not None:  # a build's staged pose stage (no version yet)
            self.reference, self.track = read_pose(pose_group)
            attrs = dict(pose_group.attrs)
        else:
            self.reference, self.track, attrs = load_pose(Path(corpus), version)
        self._stab = None
        if stabilise and self.reference is not None:
            params = PoseParams.from_dict(attrs["params"]["pose"]) if "params" in attrs \
                else PoseParams()
            self._stab = track_stabiliser(self.reference, self.track, params)
        self.stabilised = self._stab is not None
        self.depth, self.texture = self.fetch.depth, self.fetch.texture

    def __call__(self, f: int) -> tuple[np.ndarray, np.ndarray]:
        """Depth ``(H, W) float32`` and texture ``(TH, TW, 3)`` of corpus frame ``f`` as
        played (float32 texture when stabilised, the stored dtype otherwise)."""
        d, t = self.fetch(int(f))
        return self.stabilise(int(f), d, t)

    def stream(self, sources, *, workers: int = 2, ahead: int = 8, horizon: int = 24,
               stabilise: bool = True, prepare: Callable | None = None) -> Iterator[tuple]:
        """The frames ``sources`` as played, in order, read and stabilised ahead by
        ``workers`` threads (``stabilise=False``: as stored, for a consumer that
        applies :meth:`surface_map` itself, such as the preview renderer).

        Each zarr chunk is read once while frames within ``horizon`` output frames need
        it (and again only if it is needed after a longer gap), and of each only the
        frames ``sources`` plays are decoded
        (:meth:`~vss_core.corpus.frames.FrameFetcher.read_frames`), so memory is bounded
        by the frames of ``horizon + ahead`` output frames, whatever the corpus size.

        Parameters
        ----------
        sources : sequence of int
            Corpus frame per output frame.
        workers : int
            Threads reading and stabilising (the kernels release the GIL).
        ahead : int
            Output frames being prepared beyond the one consumed.
        horizon : int
            Output frames a read chunk is kept for when nothing sooner needs it.
        stabilise : bool
            Yield the frames stabilised (False: as stored).
        prepare : callable, optional
            Also applied to each depth map by the threads (such as
            :meth:`vss_core.render.renderer.FaceRenderer.prepare`); its result is
            yielded third.

        Yields
        ------
        depth : (H, W) float32
        texture : (TH, TW, 3) float32 when stabilised, else the stored dtype
        prepared : object
            ``prepare(depth)``, only when ``prepare`` is given.
        """
        warp = self.stabilise if stabilise else (lambda f, d, t: (d, t))
        src = [int(f) for f in sources]
        n, size = len(src), self.fetch.chunk
        nxt, seen = [n] * n, {}
        for k in range(n - 1, -1, -1):  # the next output frame from the same chunk
            c = src[k] // size
            nxt[k] = seen.get(c, n)
            seen[c] = k
        wanted: dict = {}  # chunk -> {offset in the chunk: row of what read_frames returns}
        for f in src:
            rows = wanted.setdefault(f // size, {})
            rows.setdefault(f % size, len(rows))
        guard = threading.Lock()
        held: dict = {}  # chunk -> [lock, arrays or None]

        def chunk(c: int):
            with guard:
                entry = held.setdefault(c, [threading.Lock(), None])
            with entry[0]:
                if entry[1] is None:
                    entry[1] = self.fetch.read_frames(c, list(wanted[c]))
                return entry[1]

        def one(k: int):
            c = src[k] // size
            d, t = chunk(c)
            i = wanted[c][src[k] % size]
            frame = warp(src[k], d[i], t[i])
            return frame if prepare is None else (*frame, prepare(frame[0]))

        pool = ThreadPoolExecutor(max(1, int(workers)), thread_name_prefix="vss-frames")
        queue: deque = deque()
        try:
            for k in range(min(ahead, n)):
                queue.append(pool.submit(one, k))
            for k in range(n):
                frame = queue.popleft().result()
                if k + ahead < n:
                    queue.append(pool.submit(one, k + ahead))
                if nxt[k] - k > horizon:  # nothing soon needs this chunk: let it go
                    with guard:
                        held.pop(src[k] // size, None)
                yield frame
        finally:
            for fut in queue:
                fut.cancel()
            pool.shutdown(wait=True)

    def surface_map(self, f: int) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """The rigid map ``(A, b, c)`` that stabilises corpus frame ``f``'s surface points
        (:meth:`vss_core.similarity.warp.Stabiliser.surface_map`), or None when frames
        play as captured or this one does not move."""
        return None if self._stab is None else self._stab.surface_map(int(f))

    def stabilise(self, f: int, depth: np.ndarray, texture: np.ndarray):
        """Corpus frame ``f``'s ``depth`` and ``texture`` (read elsewhere) as played."""
        if self._stab is None:
            return depth, texture
        return self._stab.frame(int(f), depth, texture)


HEAD_POSES = ("noise", "captured", "none")
"""Head motion a synthesis applies: the paper's low-magnitude noise rotations, a smooth
captured pose track, or none."""


def captured_motion(track: PoseTrack, sessions, n: int, fps: float, seed: int,
                    smooth_s: float = 0.3) -> np.ndarray:
    """A smooth captured head-pose track for ``n`` output frames.

    A run of ``n`` consecutive frames of the longest session (starting at a seeded
    place; reflected at the session's end when it is shorter), low-pass filtered
    (Gaussian, ``smooth_s`` seconds) and centred on its own mean pose: the captured
    speaker's real drift and sway, without the jitter.

    Returns
    -------
    (n, 6) float64
        Yaw, pitch, roll (degrees) and translation x, y, z (mm) per output frame.
    """
    from scipy.ndimage import gaussian_filter1d

    s = max(sessions, key=lambda r: int(r["n_frames"]))
    f0, m = int(s["frame_start"]), int(s["n_frames"])
    pose = np.concatenate([track.rotation[f0:f0 + m], track.translation[f0:f0 + m]], axis=1)
    start = int(np.random.default_rng(seed).integers(0, max(m - n, 0) + 1))
    idx = np.arange(start, start + n)
    period = 2 * max(m - 1, 1)
    idx = idx % period
    idx = np.where(idx >= m, period - idx, idx)
    out = gaussian_filter1d(pose[idx], max(smooth_s * fps, 0.5), axis=0, mode="nearest")
    return out - out.mean(axis=0)
