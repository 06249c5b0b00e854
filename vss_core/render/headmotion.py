"""Seeded, smooth, bounded head motion: yaw, pitch and roll over time.

Each axis is a sum of :data:`N_SINES` sinusoids, one per frequency band of
:data:`BANDS_HZ`, with amplitudes proportional to ``weight / frequency`` (slow sway
dominates, faster wobble is small) and scaled so that the amplitudes of an axis add up
to ``max_deg``: ``|angle| <= max_deg`` holds for every frame exactly, whatever the
phases, without looking at the sequence.  Frame ``k`` is evaluated at ``t = k / fps``,
so its angles depend only on ``seed``, ``fps``, ``k`` and ``max_deg``: a longer
sequence starts with the shorter one.

With the default bands the largest possible angular speed is
``2 pi max_deg H`` degrees per second, where ``H`` is a weighted harmonic mean of the
three frequencies (at most 0.2 Hz for weights within a factor of two): 3.8 deg/s, or
0.15 deg per frame at 25 fps, for ``max_deg = 3``.
"""

from __future__ import annotations

import math
from numbers import Integral, Real

import numpy as np

__all__ = ["head_motion", "BANDS_HZ", "N_SINES"]

BANDS_HZ = ((0.05, 0.1), (0.1, 0.2), (0.2, 0.4))
"""Frequency band (Hz) of each sinusoid; frequencies are drawn log-uniformly in each."""
N_SINES = len(BANDS_HZ)
"""Sinusoids per axis."""

_AXES = 3  # yaw, pitch, roll


def _coefficients(seed: int):
    """Frequencies (Hz), phases (rad) and unit-sum weights, each ``(3, N_SINES)``."""
    rng = np.random.default_rng(seed)
    lo = np.log([b[0] for b in BANDS_HZ])
    hi = np.log([b[1] for b in BANDS_HZ])
    freq = np.exp(rng.uniform(lo, hi, size=(_AXES, N_SINES)))
    phase = rng.uniform(0.0, 2.0 * np.pi, size=(_AXES, N_SINES))
    weight = rng.uniform(0.5, 1.0, size=(_AXES, N_SINES)) / freq
    weight /= weight.sum(axis=1, keepdims=True)
    return freq, phase, weight


def head_motion(n_frames: int, fps: float, seed: int, max_deg: float = 3.0) -> np.ndarray:
    """Smooth random head rotation angles for ``n_frames`` frames.

    Parameters
    ----------
    n_frames : int
        Number of frames (``>= 0``).
    fps : float
        Frame rate (``> 0``).
    seed : int
        Seed of :func:`numpy.random.default_rng` (``>= 0``); the same seed gives the
        same motion.
    max_deg : float
        Bound on ``|angle|`` of every axis, degrees (``>= 0``; 0 gives no motion).

    Returns
    -------
    (n_frames, 3) float64
        Yaw, pitch and roll in degrees (the convention of
        :meth:`vss_core.render.renderer.FaceRenderer.render`); ``|value| <= max_deg``.

    Raises
    ------
    TypeError
        For a non-integer ``n_frames`` or ``seed``, or a non-number ``fps``/``max_deg``.
    ValueError
        For a negative ``n_frames``, ``seed`` or ``max_deg``, or ``fps <= 0``, or a
        non-finite ``fps``/``max_deg``.
    """
    for name, v in (("n_frames", n_frames), ("seed", seed)):
        if isinstance(v, bool) or not isinstance(v, Integral):
            raise TypeError(f"head_motion: {name} must be an integer, got {v!r}")
        if v < 0:
            raise ValueError(f"head_motion: {name} is {v!r}; expected an integer >= 0")
    for name, v in (("fps", fps), ("max_deg", max_deg)):
        if isinstance(v, bool) or not isinstance(v, Real):
            raise TypeError(f"head_motion: {name} must be a number, got {v!r}")
    if not (math.isfinite(fps) and fps > 0):
        raise ValueError(f"head_motion: fps is {fps!r}; expected a finite number > 0")
    if not (math.isfinite(max_deg) and max_deg >= 0):
        raise ValueError(f"head_motion: max_deg is {max_deg!r}; expected a finite number >= 0")
    freq, phase, weight = _coefficients(int(seed))
    t = np.arange(int(n_frames), dtype=np.float64) / float(fps)
    # (n, 1, 1) * (3, S) -> (n, 3, S), summed over the sinusoids
    arg = 2.0 * np.pi * t[:, None, None] * freq[None] + phase[None]
    angles = np.einsum("nas,as->na", np.sin(arg), weight) * float(max_deg)
    # rounding can push a perfectly aligned sum a hair over the bound
    return np.clip(angles, -float(max_deg), float(max_deg))
