"""Dynamic-phoneme units: one per phone occurrence, from the previous phone's centre
to the next phone's centre.

A unit has an *onset* (from its start to its own centre) and an *offset* (from its
centre to its end); the offset of unit k and the onset of unit k + 1 are the same
frames.  The class of a unit is its phone's merge class (voiced/voiceless pairs share
one, nasals do not, silence is a class too).  No unit spans two sessions: the first
phone of a session starts at the session's first frame, the last ends at its last.

Frames are corpus frame indices; a phone's centre frame is the frame nearest to the
middle of its interval (clipped into its session).  Gaps in the labels (before the
first interval, between two, after the last) are silence and get silence units of
their own (``interval`` -1), as the session format says.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..capture.labels import fill_gaps
from ..capture.phones import inventory
from ..corpus import versions as vs
from ..corpus.store import no_consolidated_warning

__all__ = ["UnitTable", "make_units", "load_units"]


@dataclass(frozen=True)
class UnitTable:
    """The units of a corpus (U rows).

    Attributes
    ----------
    phone : (U,) object array of str
        Internal phone symbol.
    cls : (U,) object array of str
        Unit class (merge class).
    session : (U,) int32
        Index of the session in the corpus's session list.
    start, centre, end : (U,) int64
        Corpus frames: the unit is ``start .. end`` inclusive, its onset
        ``start .. centre - 1`` (empty if ``start == centre``) and its offset
        ``centre .. end``.
    interval : (U,) int64
        Row of the corpus's interval table (-1: a silence filling a gap in the labels).
    centre_pos : (U,) float64
        The phone's exact middle as a corpus frame position (``centre`` is it rounded),
        the anchor of linear timing.
    duration : (U,) float64
        The phone's duration in seconds (its interval's, or its gap's).
    """

    phone: np.ndarray
    cls: np.ndarray
    session: np.ndarray
    start: np.ndarray
    centre: np.ndarray
    end: np.ndarray
    interval: np.ndarray
    centre_pos: np.ndarray
    duration: np.ndarray

    def __len__(self) -> int:
        return len(self.phone)

    def classes(self) -> dict[str, np.ndarray]:
        """Unit indices of every class present."""
        out: dict[str, list[int]] = {}
        for i, c in enumerate(self.cls):
            out.setdefault(str(c), []).append(i)
        return {c: np.asarray(v, dtype=np.int64) for c, v in out.items()}

    def to_dict(self) -> dict:
        return {k: getattr(self, k) for k in ("phone", "cls", "session", "start", "centre",
                                              "end", "interval", "centre_pos", "duration")}


def make_units(sessions, interval_session, interval_start, interval_end, interval_phone,
               fps: float) -> UnitTable:
    """Build the unit table from a corpus's interval table.

    Parameters
    ----------
    sessions : list of dict
        Corpus session records (``name``, ``frame_start``, ``n_frames``).
    interval_session : (N,) str
    interval_start, interval_end : (N,) float64
        Seconds within the session.
    interval_phone : (N,) str
    fps : float

    Returns
    -------
    UnitTable
        Units in corpus order (session by session, interval by interval).
    """
    inv = inventory()
    by_name = {s["name"]: k for k, s in enumerate(sessions)}
    rows = {k: [] for k in range(len(sessions))}
    for i, name in enumerate(interval_session):
        rows[by_name[str(name)]].append(i)
    cols = {k: [] for k in ("phone", "cls", "session", "start", "centre", "end", "interval",
                            "centre_pos", "duration")}
    for k, s in enumerate(sessions):
        idx = rows[k]
        if not idx:
            continue
        f0, n = int(s["frame_start"]), int(s["n_frames"])
        i_arr = np.asarray(idx)
        st, en, ph, row = fill_gaps(np.asarray(interval_start)[i_arr],
                                    np.asarray(interval_end)[i_arr],
                                    np.asarray(interval_phone, dtype=object)[i_arr], 0.0,
                                    n / fps, 0.5 / fps)
        mids = 0.5 * (st + en) * fps
        centres = [f0 + min(max(int(round(m)), 0), n - 1) for m in mids]
        for j in range(len(st)):
            start = centres[j - 1] if j > 0 else f0
            end = centres[j + 1] if j + 1 < len(st) else f0 + n - 1
            phone = str(ph[j])
            cols["phone"].append(phone)
            cols["cls"].append(inv.merge_class(phone))
            cols["session"].append(k)
            cols["start"].append(start)
            cols["centre"].append(centres[j])
            cols["end"].append(max(end, centres[j]))
            cols["interval"].append(int(i_arr[row[j]]) if row[j] >= 0 else -1)
            cols["centre_pos"].append(f0 + min(max(float(mids[j]), 0.0), n - 1.0))
            cols["duration"].append(float(en[j] - st[j]))
    return UnitTable(
        phone=np.asarray(cols["phone"], dtype=object),
        cls=np.asarray(cols["cls"], dtype=object),
        session=np.asarray(cols["session"], dtype=np.int32),
        start=np.asarray(cols["start"], dtype=np.int64),
        centre=np.asarray(cols["centre"], dtype=np.int64),
        end=np.asarray(cols["end"], dtype=np.int64),
        interval=np.asarray(cols["interval"], dtype=np.int64),
        centre_pos=np.asarray(cols["centre_pos"], dtype=np.float64),
        duration=np.asarray(cols["duration"], dtype=np.float64),
    )


def load_units(corpus, attrs: dict | None = None, *, version: str | None = None) -> UnitTable:
    """The unit table of a corpus (or of a version), from its interval table.

    Parameters
    ----------
    corpus : path-like
    attrs : dict, optional
        Corpus or version attributes (``sessions``, ``n_intervals``, ``fps``) the
        table is for; default: those of ``version``.
    version : str, optional
        Used when ``attrs`` is not given (default: the current version).

    Returns
    -------
    UnitTable
    """
    import zarr

    if attrs is None:
        attrs = vs.version_attrs(corpus, version)
    with no_consolidated_warning():
        root = zarr.open_group(str(corpus), mode="r", use_consolidated=False)
        m = attrs["n_intervals"]
        cols = [root[k][:m] for k in ("interval_session", "interval_start", "interval_end",
                                      "interval_phone")]
    return make_units(attrs["sessions"], *cols, attrs["fps"])
