"""Capture geometry: where a depth pixel lies in space, and rigid head poses.

Camera coordinates, in mm: ``x`` to the right, ``y`` down, ``z`` away from the camera
along the optical axis.  A depth map of ``(H, W)`` pixels with pitch ``pixel_mm =
(py, px)`` is a height field seen along the optical axis: pixel ``(r, c)`` is the point
``x = (c + 0.5 - W / 2) px``, ``y = (r + 0.5 - H / 2) py`` at depth ``z``; the texture
covers the same field at its own resolution.

A head *pose* ``(R, t)`` about a centre ``c`` moves a point ``X`` of the head at its
reference pose to ``R (X - c) + c + t``.  Rotations are given as yaw, pitch and roll
in degrees (:func:`rotation_matrix`); :func:`rotation_angles` is its inverse.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["pixel_centres", "rotation_matrix", "rotation_matrices", "rotation_angles",
           "apply_pose", "field_mm"]


def field_mm(shape, pixel_mm) -> tuple[float, float]:
    """Extent (rows, cols) in mm that a map of ``shape`` pixels of pitch ``pixel_mm`` covers."""
    return (float(shape[0]) * float(pixel_mm[0]), float(shape[1]) * float(pixel_mm[1]))


def pixel_centres(shape, field) -> tuple[np.ndarray, np.ndarray]:
    """Pixel-centre coordinates of a map covering ``field`` mm, centred on the axis.

    Parameters
    ----------
    shape : (int, int)
        Rows and columns.
    field : (float, float)
        Extent in mm (rows, cols).

    Returns
    -------
    x : (W,) float64
    y : (H,) float64
    """
    h, w = int(shape[0]), int(shape[1])
    y = (np.arange(h) + 0.5) * (field[0] / h) - field[0] / 2
    x = (np.arange(w) + 0.5) * (field[1] / w) - field[1] / 2
    return x, y


def rotation_matrix(angles) -> np.ndarray:
    """Head rotation for ``(yaw, pitch, roll)`` degrees, in camera coordinates.

    Positive yaw turns the face towards +x (the nose moves right in the image, the right
    cheek recedes), positive pitch tilts it down (the nose moves down), positive roll
    turns it clockwise in the image.  Applied in that order: ``R = R_roll @ R_pitch @
    R_yaw``.

    Parameters
    ----------
    angles : (3,) float
        Yaw, pitch, roll in degrees.

    Returns
    -------
    (3, 3) float64
        Acts on column vectors: ``p' = R @ p``.
    """
    yaw, pitch, roll = np.radians(np.asarray(angles, dtype=np.float64).reshape(3))
    cy, sy = math.cos(yaw), math.sin(yaw)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cr, sr = math.cos(roll), math.sin(roll)
    r_yaw = np.array([[cy, 0.0, -sy], [0.0, 1.0, 0.0], [sy, 0.0, cy]])
    r_pitch = np.array([[1.0, 0.0, 0.0], [0.0, cp, -sp], [0.0, sp, cp]])
    r_roll = np.array([[cr, -sr, 0.0], [sr, cr, 0.0], [0.0, 0.0, 1.0]])
    return r_roll @ r_pitch @ r_yaw


def rotation_matrices(angles) -> np.ndarray:
    """:func:`rotation_matrix` of many poses at once.

    Parameters
    ----------
    angles : (F, 3) float
        Yaw, pitch, roll in degrees, one row per pose.

    Returns
    -------
    (F, 3, 3) float64
    """
    a = np.radians(np.asarray(angles, dtype=np.float64).reshape(-1, 3))
    cy, sy = np.cos(a[:, 0]), np.sin(a[:, 0])
    cp, sp = np.cos(a[:, 1]), np.sin(a[:, 1])
    cr, sr = np.cos(a[:, 2]), np.sin(a[:, 2])
    zero, one = np.zeros(len(a)), np.ones(len(a))
    r_yaw = np.stack([cy, zero, -sy, zero, one, zero, sy, zero, cy], -1).reshape(-1, 3, 3)
    r_pitch = np.stack([one, zero, zero, zero, cp, -sp, zero, sp, cp], -1).reshape(-1, 3, 3)
    r_roll = np.stack([cr, -sr, zero, sr, cr, zero, zero, zero, one], -1).reshape(-1, 3, 3)
    return r_roll @ r_pitch @ r_yaw


def rotation_angles(rot: np.ndarray) -> np.ndarray:
    """Inverse of :func:`rotation_matrix`: ``(yaw, pitch, roll)`` degrees of a rotation.

    Parameters
    ----------
    rot : (3, 3) float
        A rotation matrix (pitch within +-90 degrees).

    Returns
    -------
    (3,) float64
    """
    r = np.asarray(rot, dtype=np.float64)
    pitch = math.asin(max(-1.0, min(1.0, r[2, 1])))
    yaw = math.atan2(r[2, 0], r[2, 2])
    roll = math.atan2(-r[0, 1], r[1, 1])
    return np.degrees([yaw, pitch, roll])


def apply_pose(points: np.ndarray, rot: np.ndarray, t, centre) -> np.ndarray:
    """``R (X - c) + c + t`` for points ``(..., 3)`` (float64)."""
    p = np.asarray(points, dtype=np.float64)
    c = np.asarray(centre, dtype=np.float64)
    return (p - c) @ np.asarray(rot, dtype=np.float64).T + c + np.asarray(t, dtype=np.float64)
