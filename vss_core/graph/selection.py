"""Unit selection: Viterbi over the unit graph, and two baselines.

A target is a sequence of unit classes (one per target phone).  Each position's
candidates are the corpus units of that class; when the corpus has none, the units
of the nearest viseme class stand in (with a warning listing the substitutions),
and failing that silence, so selection never fails.

* :func:`viterbi` -- the path maximising the product of edge weights
  ``P(q_{t-1} -> q_t)`` (Edge & Hilton, eq. 3), optionally minus a *target cost* per
  candidate (how well the unit's captured context matches the target's,
  :mod:`vss_core.graph.context`), both in one search.  Pruned edges count as
  ``floor`` (1e-12): a last-resort join, so a path always exists and every real edge
  beats it.
* :func:`greedy_tiles` -- longest-match tile selection (Cao et al. 2003): at each
  position take the longest run of consecutive captured units matching the target
  from there; joins carry no cost.
* :func:`random_units` -- a seeded random unit of the right class per position.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from ..capture.phones import SILENCE, inventory
from .units import UnitTable

__all__ = ["Candidates", "SelectionGraph", "candidates", "candidate_index", "viterbi",
           "log_weights", "class_order",
           "path_log_prob",
           "greedy_tiles", "random_units", "FLOOR"]

log = logging.getLogger(__name__)
FLOOR = 1e-12


@dataclass
class Candidates:
    """Candidate units per target position.

    Attributes
    ----------
    units : list of (k_t,) int64 arrays
    substitutions : list of (position, wanted class, used class)
    """

    units: list
    substitutions: list


def candidate_index(units: UnitTable, allowed=None) -> tuple[dict, dict]:
    """The allowed units by class and by viseme (what :func:`candidates` looks up).

    Parameters
    ----------
    units : UnitTable
    allowed : (U,) bool, optional
        Default: all.

    Returns
    -------
    by_class : dict of str to (k,) int64
        Classes with at least one allowed unit.
    by_viseme : dict of str to (k,) int64
    """
    inv = inventory()
    ok = np.ones(len(units), dtype=bool) if allowed is None else np.asarray(allowed, dtype=bool)
    by_class = {c: u[ok[u]] for c, u in units.classes().items()}
    by_class = {c: u for c, u in by_class.items() if len(u)}
    visemes = {p: inv.viseme(str(p)) for p in set(units.phone)}
    by_viseme: dict[str, list[int]] = {}
    for i in np.flatnonzero(ok):
        by_viseme.setdefault(visemes[units.phone[i]], []).append(int(i))
    return by_class, {v: np.asarray(u, dtype=np.int64) for v, u in by_viseme.items()}


def candidates(target_phones, units: UnitTable, allowed=None, *,
               warn: bool = True, index: tuple | None = None) -> Candidates:
    """Candidates for each target phone (internal symbols), with viseme fall-back.

    Parameters
    ----------
    target_phones : sequence of str
    units : UnitTable
    allowed : (U,) bool, optional
        Units that may be used (default: all); a class whose units are all excluded
        falls back like a missing one.
    warn : bool
        Log a warning listing the substitutions (repeated searches pass False).
    index : tuple, optional
        ``candidate_index(units, allowed)``, made once by callers that search often.

    Returns
    -------
    Candidates
    """
    inv = inventory()
    ok = np.ones(len(units), dtype=bool) if allowed is None else np.asarray(allowed, dtype=bool)
    by_class, by_viseme = index if index is not None else candidate_index(units, ok)
    out, subs = [], []
    for t, phone in enumerate(target_phones):
        cls = inv.merge_class(phone)
        if cls in by_class:
            out.append(by_class[cls])
            continue
        vis = inv.viseme(phone)
        if vis in by_viseme:
            pool = by_viseme[vis]
            used = "/".join(sorted({str(units.cls[i]) for i in pool}))
        else:
            pool = by_class.get(inv.merge_class(SILENCE), np.flatnonzero(ok))
            used = "sil" if inv.merge_class(SILENCE) in by_class else "any"
        out.append(pool)
        subs.append((t, cls, used))
    if subs and warn:
        log.warning("corpus lacks %d target class(es); substituted: %s", len(subs),
                    ", ".join(f"#{t} {w} -> {u}" for t, w, u in subs))
    return Candidates(out, subs)


def class_order(units: UnitTable) -> np.ndarray:
    """(U,) int64: the units sorted by class (stable), the order of :class:`SelectionGraph`."""
    return np.argsort(units.cls.astype(str), kind="stable")


def log_weights(prob: np.ndarray, floor: float = FLOOR) -> np.ndarray:
    """Log edge weights ``log(max(prob, floor))`` as (U, U) float32 (compute once per graph)."""
    return np.log(np.maximum(prob, np.float32(floor)), dtype=np.float32)


def _is_run(idx: np.ndarray) -> bool:
    """Whether ``idx`` is ``a, a + 1, ..., b`` (a slice of the matrix)."""
    return bool(idx[-1] - idx[0] == len(idx) - 1 and (np.diff(idx) == 1).all())


def _viterbi_steps(logw, flat, offsets, unary):
    """The dynamic programme over the concatenated candidates ``flat`` (runs
    ``offsets[t]:offsets[t + 1]``): best path (corpus units) and its score.

    One (k_{t-1}, k_t) block of ``logw`` per step, a slice when both candidate runs are
    contiguous (whole classes of a :class:`SelectionGraph`), else a gather.  The first
    best predecessor wins a tie (``argmax``), so the path is the same on every run.
    """
    n = offsets.shape[0] - 1
    score = -unary[offsets[0]:offsets[1]]
    backs = []
    for t in range(1, n):
        prev, cur = flat[offsets[t - 1]:offsets[t]], flat[offsets[t]:offsets[t + 1]]
        if _is_run(prev) and _is_run(cur):
            block = logw[prev[0]:prev[-1] + 1, cur[0]:cur[-1] + 1]
        else:
            block = logw[np.ix_(prev, cur)]
        total = block + score[:, None]  # float64: previous score plus log weight
        total[np.isnan(total)] = -np.inf  # a NaN cost never wins (as `v > best` never is)
        back = total.argmax(axis=0)
        backs.append(back)
        score = total[back, np.arange(len(cur))] - unary[offsets[t]:offsets[t + 1]]
    k = int(np.where(np.isnan(score), -np.inf, score).argmax())
    best = float(score[k])
    path = np.empty(n, dtype=np.int64)
    for t in range(n - 1, -1, -1):
        path[t] = flat[offsets[t] + k]
        if t > 0:
            k = int(backs[t - 1][k])
    return path, best


def viterbi(prob: np.ndarray, cands: list, floor: float = FLOOR, *,
            logw: np.ndarray | None = None, costs: list | None = None
            ) -> tuple[list[int], float]:
    """Best unit path: most probable joins, least target cost.

    Parameters
    ----------
    prob : (U, U) float32
        Edge weights of the unit graph.
    cands : list of (k_t,) int arrays
        Candidate units per position (non-empty).
    floor : float
        Weight of a pruned or impossible edge.
    logw : (U, U) float32, optional
        ``log_weights(prob, floor)``, precomputed once per graph for speed.
    costs : list of (k_t,) float arrays, optional
        Target cost of each candidate (in the units of ``-ln P``); default none.

    Returns
    -------
    path : list of int
        One unit per position.
    score : float
        Sum of log edge weights along the path minus the sum of its target costs.
    """
    if not cands:
        return [], 0.0
    if logw is None:
        logw = log_weights(prob, floor)
    flat = np.concatenate([np.asarray(c, dtype=np.int64) for c in cands])
    offsets = np.cumsum([0] + [len(c) for c in cands]).astype(np.int64)
    unary = (np.zeros(len(flat)) if costs is None else
             np.concatenate([np.asarray(c, dtype=np.float64) for c in costs]))
    if len(unary) != len(flat):
        raise ValueError(f"viterbi: {len(unary)} target costs for {len(flat)} candidates")
    path, best = _viterbi_steps(logw, flat, offsets, unary)
    return [int(u) for u in path], float(best)


def path_log_prob(prob: np.ndarray, path, floor: float = FLOOR) -> float:
    """Sum of log edge weights along a unit path (float32 logs, as Viterbi uses)."""
    return float(sum(float(np.log(np.maximum(prob[a, b], np.float32(floor)), dtype=np.float32))
                     for a, b in zip(path, path[1:])))


def greedy_tiles(prob: np.ndarray, cands: list, units: UnitTable) -> list[int]:
    """Greedy longest-match tiling (Cao et al. 2003).

    From position t, every candidate unit starts a tile that extends while the next
    captured unit (same session) is a candidate of the next position; the longest
    tile wins (ties: the highest join weight from the previous tile, then the lowest
    unit index); selection continues after it.

    Returns
    -------
    list of int
    """
    n = len(cands)
    sets = [set(int(u) for u in c) for c in cands]
    path: list[int] = []
    t = 0
    while t < n:
        best_len, best_u, best_join = -1, None, -1.0
        for u in sorted(sets[t]):
            length = 1
            while t + length < n and u + length < len(units) \
                    and units.session[u + length] == units.session[u] \
                    and (u + length) in sets[t + length]:
                length += 1
            join = float(prob[path[-1], u]) if path else 0.0
            if length > best_len or (length == best_len and join > best_join):
                best_len, best_u, best_join = length, u, join
        path.extend(range(best_u, best_u + best_len))
        t += best_len
    return path


def random_units(cands: list, seed: int = 0) -> list[int]:
    """A uniformly random candidate per position (seeded)."""
    rng = np.random.default_rng(seed)
    return [int(rng.choice(c)) for c in cands]


class SelectionGraph:
    """The unit graph prepared for repeated Viterbi searches.

    Units are renumbered class by class, so that every candidate set (a whole class)
    is a contiguous run of rows and columns of the log-weight matrix; the search then
    reads memory in order.  The build stores this matrix in the version
    (:func:`class_order`, :func:`vss_core.graph.store.write_graph`), so a synthesis only
    reads it (:meth:`from_stored`); made from the edge weights it costs about 1.5 s at
    6,000 units.

    Parameters
    ----------
    prob : (U, U) float32
    units : UnitTable
    floor : float
    """

    def __init__(self, prob: np.ndarray, units: UnitTable, floor: float = FLOOR):
        perm = class_order(units)
        self._set(perm, log_weights(np.ascontiguousarray(prob[np.ix_(perm, perm)]), floor))

    @classmethod
    def from_stored(cls, perm: np.ndarray, logw: np.ndarray) -> SelectionGraph:
        """The graph from its stored class order ``(U,) int64`` and log-weights
        ``(U, U) float32`` (rows and columns in that order)."""
        out = object.__new__(cls)
        out._set(np.asarray(perm, dtype=np.int64), np.ascontiguousarray(logw, np.float32))
        return out

    def _set(self, perm: np.ndarray, logw: np.ndarray) -> None:
        self.perm = perm
        self.inv = np.empty_like(perm)
        self.inv[perm] = np.arange(len(perm))
        self.logw = logw

    def viterbi(self, cands: list, costs: list | None = None) -> tuple[list[int], float]:
        """As :func:`viterbi`, on this graph (unit indices in, unit indices out)."""
        local, local_costs = [], []
        for t, c in enumerate(cands):
            idx = self.inv[np.asarray(c, dtype=np.int64)]
            order = np.argsort(idx, kind="stable")
            local.append(idx[order])
            if costs is not None:
                local_costs.append(np.asarray(costs[t], dtype=np.float64)[order])
        path, score = viterbi(None, local, logw=self.logw,
                              costs=local_costs if costs is not None else None)
        return [int(self.perm[u]) for u in path], score
