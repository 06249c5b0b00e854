"""Ground truth of synthetic captures: the true mouth state and head pose of every frame.

The synthetic rig (:mod:`vss_core.rig`) knows what it rendered: each session's
``ground_truth.csv`` (in the capture folder, or ``<corpus>.ground_truth/<session>.csv``
for direct-mode corpora) gives per frame the four mouth parameters (opening, width,
protrusion, closure) and the head pose.  Evaluation scores syntheses on that truth --
what a viewer of the rig would see -- rather than in the similarity metric's own space.
Real captures have no such file; :func:`load_ground_truth` then returns None.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = ["GroundTruth", "load_ground_truth", "MOUTH_COLUMNS", "POSE_COLUMNS"]

MOUTH_COLUMNS = ("open", "width", "protrusion", "closure")
POSE_COLUMNS = ("tx_mm", "ty_mm", "tz_mm", "yaw_deg", "pitch_deg", "roll_deg")


@dataclass
class GroundTruth:
    """Per corpus frame, the rig's truth.

    Attributes
    ----------
    mouth : (F, 4) float64
        :data:`MOUTH_COLUMNS` (mm, mm, mm, 0..1).
    pose : (F, 6) float64 or None
        :data:`POSE_COLUMNS` (mm, degrees), when the files have them.
    scale : (4,) float64
        Standard deviation of each mouth parameter over the corpus (errors are
        measured in these units, so the four parameters count alike).
    """

    mouth: np.ndarray
    pose: np.ndarray | None
    scale: np.ndarray

    def mouth_error(self, played, truth) -> float:
        """Mean over frames of the RMS (over the four parameters, each in units of its
        corpus spread) difference between the mouths of two frame sequences."""
        a = self.mouth[np.asarray(played, np.int64)]
        b = self.mouth[np.asarray(truth, np.int64)]
        d = (a - b) / self.scale
        return float(np.sqrt((d * d).mean(axis=1)).mean())


def _csv_for(corpus: Path, record: dict) -> Path | None:
    direct = corpus.parent / (corpus.name + ".ground_truth") / f"{record['name']}.csv"
    if direct.is_file():
        return direct
    src = record.get("source")
    if src:
        p = Path(src) / "ground_truth.csv"
        if p.is_file():
            return p
    return None


def load_ground_truth(corpus, snapshot: dict) -> GroundTruth | None:
    """The rig truth of every frame of a corpus version, or None when any session lacks it.

    Parameters
    ----------
    corpus : path-like
    snapshot : dict
        Version (or corpus) attributes: ``sessions``, ``n_frames``.
    """
    corpus = Path(corpus)
    n = int(snapshot["n_frames"])
    mouth = np.full((n, 4), np.nan)
    pose = np.full((n, 6), np.nan)
    has_pose = True
    for s in snapshot["sessions"]:
        path = _csv_for(corpus, s)
        if path is None:
            return None
        with open(path, newline="", encoding="utf-8") as fh:
            rows = list(csv.DictReader(fh))
        f0, m = int(s["frame_start"]), int(s["n_frames"])
        if len(rows) < m:
            return None
        mouth[f0:f0 + m] = [[float(r[c]) for c in MOUTH_COLUMNS] for r in rows[:m]]
        if all(c in rows[0] for c in POSE_COLUMNS):
            pose[f0:f0 + m] = [[float(r[c]) for c in POSE_COLUMNS] for r in rows[:m]]
        else:
            has_pose = False
    scale = np.nanstd(mouth, axis=0)
    scale[~(scale > 0)] = 1.0
    return GroundTruth(mouth=mouth, pose=pose if has_pose else None, scale=scale)
