"""Whole sessions of the synthetic capture rig: script, timings, motion, frames.

:func:`make_session` draws a :class:`SessionScript` from a seed: sentences, phone
timings, the per-frame mouth trajectory and head pose.  Frames are rendered on
demand by :meth:`SessionScript.frames` with the noise of frame ``n`` drawn from
``np.random.default_rng([seed, n])``, so any frame range can be regenerated on its
own (and in parallel) with identical results.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np

from .face import FaceModel
from .params import RigParams
from .speech import (
    head_pose,
    make_script,
    mouth_trajectory,
    phone_timings,
    synth_audio,
)

__all__ = ["SessionScript", "make_session"]

_TAG = 0x5C217  # seed-sequence word separating a session's script from its frame noise


@dataclass(frozen=True, eq=False)
class SessionScript:
    """Everything about a rig session except its pixels.

    Attributes
    ----------
    params : RigParams
    seed : int
        Session seed; frame ``n``'s noise comes from ``default_rng([seed, n])``.
    sentences : list of list of str
    timings : list of (float, float, str)
        Contiguous phone intervals (seconds, internal symbols) from 0; every interval
        lies inside ``[0, n_frames / fps]``.
    n_frames : int
        ``ceil(last end * fps)``.
    mouth : (n_frames, 4) float32
        Mouth parameters per frame (:data:`vss_core.rig.speech.MOUTH_PARAMS`).
    pose : (n_frames, 6) float32
        Head pose per frame (:data:`vss_core.rig.speech.POSE_PARAMS`: translation mm,
        yaw / pitch / roll degrees) from the speaker's rest pose.
    """

    params: RigParams
    seed: int
    sentences: list
    timings: list
    n_frames: int
    mouth: np.ndarray = field(repr=False)
    pose: np.ndarray = field(repr=False)

    @property
    def duration_s(self) -> float:
        """Length of the session, ``n_frames / fps`` seconds."""
        return self.n_frames / self.params.fps

    def frame_phones(self) -> list[str]:
        """The phone under each frame's time ``n / fps`` (list of n_frames str)."""
        ends = np.array([e for _, e, _ in self.timings])
        t = np.arange(self.n_frames) / self.params.fps
        k = np.minimum(np.searchsorted(ends, t, side="right"), len(self.timings) - 1)
        return [self.timings[i][2] for i in k]

    def audio(self) -> np.ndarray:
        """The session's sound track.

        Returns
        -------
        (round(duration_s * audio_rate),) int16
        """
        rng = np.random.default_rng([self.seed, _TAG, 3])
        return synth_audio(self.timings, self.duration_s, self.params.audio_rate, rng)

    def frames(self, start: int, stop: int, model: FaceModel) -> Iterator[tuple]:
        """Render frames ``start`` .. ``stop - 1``.

        Parameters
        ----------
        start, stop : int
            ``0 <= start <= stop <= n_frames``.
        model : FaceModel
            The speaker; its params must equal this session's.

        Yields
        ------
        depth : (H, W) float32
        texture : (TH, TW, 3) float32
        """
        start, stop = int(start), int(stop)
        if not 0 <= start <= stop <= self.n_frames:
            raise ValueError(
                f"frames: need 0 <= start <= stop <= {self.n_frames}, got {start}, {stop}"
            )
        if model.params != self.params:
            raise ValueError("frames: the FaceModel was built with different RigParams")
        return self._frames(start, stop, model)

    def _frames(self, start, stop, model):
        for n in range(start, stop):
            rng = np.random.default_rng([self.seed, n])
            yield model.render(self.mouth[n], self.pose[n], rng)


def make_session(params: RigParams, seed: int, n_sentences: int) -> SessionScript:
    """Draw a session: sentences, phone timings, mouth trajectory and head pose.

    Parameters
    ----------
    params : RigParams
    seed : int
        Session seed (non-negative).
    n_sentences : int
        Number of sentences (>= 1).

    Returns
    -------
    SessionScript
    """
    if not isinstance(params, RigParams):
        raise TypeError(f"make_session: params must be RigParams, got {type(params).__name__}")
    seed, n_sentences = int(seed), int(n_sentences)
    if seed < 0 or n_sentences < 1:
        raise ValueError(
            f"make_session: need seed >= 0 and n_sentences >= 1, got {seed}, {n_sentences}"
        )
    rng = np.random.default_rng([seed, _TAG, 2])
    script_rng, pose_rng = rng.spawn(2)
    sentences = make_script(script_rng, n_sentences)
    timings = phone_timings(sentences, script_rng, fps=params.fps)
    last = timings[-1][1]
    n_frames = math.ceil(last * params.fps)
    while n_frames / params.fps < last:  # guard against rounding of last * fps
        n_frames += 1
    mouth = mouth_trajectory(timings, n_frames, params.fps)
    pose = head_pose(n_frames, pose_rng, params)
    return SessionScript(params, seed, sentences, timings, n_frames, mouth, pose)
