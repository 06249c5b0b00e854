"""The frozen parameter object of the synthetic capture rig."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..params import Params, check_bounded

__all__ = ["RigParams"]


def _shape2(name, value):
    try:
        shape = tuple(int(v) for v in value)
    except (TypeError, ValueError):
        raise ValueError(f"RigParams.{name} must be a pair of ints, got {value!r}") from None
    if len(shape) != 2 or min(shape) < 8 or any(float(v) != int(v) for v in value):
        raise ValueError(f"RigParams.{name} must be (rows, cols), whole numbers >= 8, "
                         f"got {value!r}")
    return shape


@dataclass(frozen=True)
class RigParams(Params):
    """Parameters of the synthetic capture rig (frozen, validated at construction).

    Parameters
    ----------
    depth_shape : (int, int)
        Rows and columns of a depth map.
    texture_shape : (int, int)
        Rows and columns of a texture (same field of view as the depth map).
    fps : float
        Frame rate.
    depth_noise_mm : float
        Standard deviation of the Gaussian depth-sensor noise, mm.
    spike_rate : float
        Fraction of depth pixels per frame that get a spike (0..1).
    spike_mm : float
        Typical spike magnitude, mm (signed at random).
    texture_noise : float
        Standard deviation of the Gaussian texture noise (texture values are 0..1).
    head_drift_mm : float
        Standard deviation of the slow head drift in x and y, mm (z drifts 0.6 times
        as much): a mean-reverting random walk (Ornstein--Uhlenbeck) with time
        constant ``head_drift_s``, so an unconstrained speaker wanders several mm in
        a minute.  0 with ``head_drift_deg = 0`` and no jitter: a head that never moves.
    head_drift_deg : float
        Standard deviation of the slow drift of yaw and pitch, degrees (roll 0.6 times
        as much).
    head_drift_s : float
        Time constant of the drift, seconds.
    head_jitter_mm, head_jitter_deg : float
        Standard deviation of the small fast jitter added on top (per frame,
        smoothed over about two frames), mm and degrees.
    audio_rate : int
        Audio sample rate, Hz.

    Raises
    ------
    ValueError
        For a value of the wrong type or out of range, naming the field.
    """

    depth_shape: tuple[int, int] = (200, 200)
    texture_shape: tuple[int, int] = (512, 512)
    fps: float = 25.0
    depth_noise_mm: float = 0.4
    spike_rate: float = 2e-4
    spike_mm: float = 15.0
    texture_noise: float = 0.01
    head_drift_mm: float = 3.0
    head_drift_deg: float = 1.2
    head_drift_s: float = 15.0
    head_jitter_mm: float = 0.08
    head_jitter_deg: float = 0.04
    audio_rate: int = 16000

    def __post_init__(self):
        set_ = object.__setattr__
        set_(self, "depth_shape", _shape2("depth_shape", self.depth_shape))
        set_(self, "texture_shape", _shape2("texture_shape", self.texture_shape))
        limits = {  # name: (low, high, low inclusive)
            "fps": (0.0, 1000.0, False),
            "depth_noise_mm": (0.0, 100.0, True),
            "spike_rate": (0.0, 1.0, True),
            "spike_mm": (0.0, 1000.0, True),
            "texture_noise": (0.0, 1.0, True),
            "head_drift_mm": (0.0, 20.0, True),
            "head_drift_deg": (0.0, 10.0, True),
            "head_drift_s": (0.1, 3600.0, True),
            "head_jitter_mm": (0.0, 5.0, True),
            "head_jitter_deg": (0.0, 2.0, True),
        }
        for name, val in check_bounded("RigParams", limits, self).items():
            set_(self, name, val)
        rate = self.audio_rate
        if isinstance(rate, bool) or not isinstance(rate, int | np.integer) or rate < 1000:
            raise ValueError(f"RigParams.audio_rate must be an int >= 1000 Hz, got {rate!r}")
        set_(self, "audio_rate", int(rate))
