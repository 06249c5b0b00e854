"""Synthesis planning: target phones -> units -> one captured frame per output frame.

:func:`plan` loads a built corpus's unit graph, selects units for the target (Viterbi
or a baseline), scales them onto the target timing (:mod:`vss_core.timing`) and
returns the provenance of every output frame: the rows of ``manifest.csv``
(``out_frame, time, session, source_frame, target_phone, unit, jump``).  Writing the
frames and the preview is the synthesis command's job.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import zarr

from .build import load_units
from .corpus import _no_consolidated_warning, read_corpus_attrs
from .errors import CorpusError
from .labels import PhoneIntervals
from .selection import SelectionGraph, candidates, greedy_tiles, random_units
from .timing import frame_plan, unit_spans

__all__ = ["Plan", "plan", "write_manifest", "METHODS"]

METHODS = ("viterbi", "greedy", "random")
MANIFEST_COLUMNS = ("out_frame", "time", "session", "source_frame", "target_phone", "unit",
                    "jump")


@dataclass
class Plan:
    """A synthesis plan.

    Attributes
    ----------
    path : list of int
        Selected unit per target phone.
    source : (N,) int64
        Corpus frame shown at each output frame.
    rows : list of dict
        ``manifest.csv`` rows.
    substitutions : list of (position, wanted class, used class)
    fps : float
    """

    path: list
    source: np.ndarray
    rows: list
    substitutions: list
    fps: float


def _graph(corpus: Path, attrs: dict):
    meta = corpus / "graph" / "zarr.json"
    if not meta.is_file():
        raise CorpusError(f"{corpus}: corpus has no unit graph (unbuilt or half-built); run "
                          "'vss build' on it first")
    with _no_consolidated_warning():
        g = zarr.open_group(str(corpus / "graph"), mode="r")
    if g.attrs.get("n_frames") != attrs["n_frames"]:
        raise CorpusError(f"{corpus}: the unit graph was built for {g.attrs.get('n_frames')} "
                          f"frames but the corpus holds {attrs['n_frames']}; run 'vss build'")
    return g


def plan(corpus, target: PhoneIntervals, method: str = "viterbi", *, seed: int = 0,
         exclude_sessions=()) -> Plan:
    """Plan the synthesis of a target.

    Parameters
    ----------
    corpus : path-like
        A built corpus.
    target : PhoneIntervals
        Target phones (internal symbols) and their timing in seconds.
    method : {"viterbi", "greedy", "random"}
    seed : int
        For ``"random"``.
    exclude_sessions : iterable of str
        Sessions whose units may not be used (leave-one-out evaluation).

    Returns
    -------
    Plan

    Raises
    ------
    CorpusError
        Unbuilt or stale corpus, or no units left after exclusions.
    ValueError
        Unknown method or empty target.
    """
    if method not in METHODS:
        raise ValueError(f"method is {method!r}; expected one of {METHODS}")
    if not len(target):
        raise ValueError("empty target: no phones to synthesise")
    corpus = Path(corpus)
    attrs = read_corpus_attrs(corpus)
    g = _graph(corpus, attrs)
    prob = g["prob"][:]
    units = load_units(corpus, attrs)
    names = [s["name"] for s in attrs["sessions"]]
    excluded = {names.index(s) for s in exclude_sessions if s in names}
    allowed = np.array([int(s) not in excluded for s in units.session])
    if not allowed.any():
        raise CorpusError(f"{corpus}: no units left after excluding {sorted(exclude_sessions)}")
    cands = candidates(list(target.phone), units)
    pools = [c[allowed[c]] for c in cands.units]
    everything = np.flatnonzero(allowed)
    pools = [p if len(p) else everything for p in pools]
    if method == "viterbi":
        path, _ = SelectionGraph(prob, units).viterbi(pools)
    elif method == "greedy":
        path = greedy_tiles(prob, pools, units)
    else:
        path = random_units(pools, seed)
    spans = unit_spans(path, units, g["stitch_from"][:], g["stitch_to"][:])
    fps = float(attrs["fps"])
    source, pos = frame_plan(spans, target.start, target.end, fps,
                             centres=units.centre_pos[path])
    sess_of = np.empty(attrs["n_frames"], dtype=np.int64)
    for k, s in enumerate(attrs["sessions"]):
        sess_of[s["frame_start"]:s["frame_start"] + s["n_frames"]] = k
    rows = []
    for n, (f, t) in enumerate(zip(source, pos)):
        k = int(sess_of[f])
        prev = source[n - 1] if n else None
        jump = int(n > 0 and not (f == prev + 1 and sess_of[prev] == k))
        rows.append({"out_frame": n, "time": round(n / fps, 6), "session": names[k],
                     "source_frame": int(f - attrs["sessions"][k]["frame_start"]),
                     "target_phone": target.phone[t], "unit": int(path[t]), "jump": jump})
    return Plan(path=path, source=source, rows=rows, substitutions=cands.substitutions, fps=fps)


def write_manifest(rows, path) -> Path:
    """Write ``manifest.csv`` (one row per output frame)."""
    path = Path(path)
    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.DictWriter(fh, fieldnames=MANIFEST_COLUMNS)
        w.writeheader()
        w.writerows(rows)
    return path
