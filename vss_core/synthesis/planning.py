"""Synthesis planning: target phones -> units -> one captured frame per output frame.

:func:`plan` loads one version of a built corpus (its unit graph, unit table, session
table, frame coordinates and head poses, all from that version even while a rebuild
runs), selects units for the target, scales them onto the target timing
(:mod:`vss_core.synthesis.timing`) and returns the provenance of every output frame:
the rows of ``manifest.csv`` (``out_frame, time, session, source_frame, target_phone,
unit, jump``).  Writing the frames and the preview is the synthesis command's job.

Methods (:data:`METHODS`): ``viterbi`` -- the default: joins and the target cost the
build chose on its tuning split (``selection.target_cost`` of the version: context or
trajectory) in one search; ``context`` -- joins and the context target cost
(:mod:`vss_core.graph.context`); ``trajectory`` -- joins and the trajectory target cost
(:mod:`vss_core.graph.trajectory`); ``trajectory-only`` -- per phone the unit nearest to
the predicted trajectory, joins ignored; ``paper`` -- the paper's transition-only
Viterbi; ``greedy`` -- longest-match tiling (Cao et al. 2003); ``random`` -- a random
unit of the right class.  Units that contain a frame without a head pose are never
used.  Every model a target cost uses (class statistics, the trajectory predictor) is
fitted on the frames the plan may use: excluded sessions and frames (a left-out
sentence, a test part) never reach their own selection.

Silence that looks like rest: a target silence at either end of the target, or one of
at least ``REST_PAUSE_S``, takes only *rest* units -- silences of at least that length
or at a session's ends, where the captured mouth has come to rest -- when any is
allowed.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..capture.labels import PhoneIntervals
from ..capture.phones import SILENCE, inventory
from ..corpus.versions import current_version, open_stage, version_attrs
from ..errors import CorpusError, SynthesisInputError
from ..graph.context import ContextModel
from ..graph.selection import (
    FLOOR,
    SelectionGraph,
    candidate_index,
    candidates,
    greedy_tiles,
    random_units,
)
from ..graph.store import read_selection, read_stitch_offsets, read_units
from ..graph.trajectory import TrajectoryModel
from ..params import SelectionParams
from .timing import frame_plan, unit_spans

__all__ = ["Plan", "Planner", "plan", "write_manifest", "METHODS"]

METHODS = ("viterbi", "paper", "greedy", "random", "context", "trajectory",
           "trajectory-only")
DEFAULT_CONTEXT_WEIGHT = 1.0  # for versions built before the build chose one
DEFAULT_TRAJECTORY_WEIGHT = 1.0
REST_PAUSE_S = 0.25  # a target silence this long (or at an end) takes rest units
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


def _graph(corpus: Path, version: str | None):
    """Resolve the version once; its attributes (the snapshot) and its graph group."""
    if version is None:
        version = current_version(corpus)
        if version is None:
            raise CorpusError(f"{corpus}: corpus has no unit graph (unbuilt, or its first "
                              "build did not finish); run 'vss build' on it first")
    return version, version_attrs(corpus, version), open_stage(corpus, "graph", version)


class Planner:
    """Plans syntheses from one corpus version, loading its graph once.

    Parameters
    ----------
    corpus : path-like
        A built corpus.
    version : str, optional
        Corpus version to plan from (default: the current one, resolved once).  Frame
        numbers and sessions are those of that version's snapshot.
    hold : bool
        Load everything a plan reads now and keep it (a long-lived planner): the
        selection graph, the context model and the stitch frames of every unit pair
        (:class:`~vss_core.graph.edges.Stitches`, ``2 U^2`` bytes) -- a plan then
        reads nothing from disk.  Default: load on first use, and read only the stitch
        entries a plan needs (one plan per process).

    Attributes
    ----------
    version : str
    attrs : dict
        The version's snapshot (``sessions``, ``n_frames``, ``fps`` ...).
    prob : (U, U) float32
        Edge weights of the unit graph.
    units : UnitTable

    Raises
    ------
    CorpusError
        Unbuilt corpus.
    CorpusVersionError
        ``version`` does not exist (the message lists the available ones).
    """

    def __init__(self, corpus, version: str | None = None, *, hold: bool = False):
        version, attrs, g = _graph(Path(corpus), version)
        pose = open_stage(corpus, "pose", version) if "pose" in attrs.get("fingerprints", {}) \
            else None
        self._setup(corpus, version, attrs, g, open_stage(corpus, "similarity", version), pose)
        if hold:
            self.hold()

    @classmethod
    def from_groups(cls, corpus, attrs: dict, graph, similarity, pose=None,
                    version: str | None = None) -> Planner:
        """A planner on stage groups not (yet) published -- a build's staging folder.

        Parameters
        ----------
        corpus : path-like
        attrs : dict
            The snapshot the groups were made from (``sessions``, ``n_frames``, ``fps``).
        graph, similarity, pose : zarr.Group
            The ``graph``, ``similarity`` and (optional) ``pose`` stage groups.
        """
        out = object.__new__(cls)
        out._setup(corpus, version, attrs, graph, similarity, pose)
        return out

    def _setup(self, corpus, version, attrs, g, similarity, pose):
        self.corpus = Path(corpus)
        self.version, self.attrs, self._g = version, attrs, g
        self._prob = None
        self.units = read_units(self._g)
        self.names = [s["name"] for s in self.attrs["sessions"]]
        n = int(self.attrs["n_frames"])
        self._sess_of = np.empty(n, dtype=np.int64)
        for k, s in enumerate(self.attrs["sessions"]):
            self._sess_of[s["frame_start"]:s["frame_start"] + s["n_frames"]] = k
        self.y = similarity["projections"][:]
        self.posed = np.ones(n, bool)  # frames with a head pose of their own
        if pose is not None:
            self.posed = np.asarray(pose["valid"][:], dtype=bool)
        # a unit is usable when every frame of it has a pose
        bad = np.concatenate([[0], np.cumsum(~self.posed)])
        self.usable = (bad[self.units.end + 1] - bad[self.units.start]) == 0
        sel = self.attrs.get("selection", {})
        self.context_weight = float(sel.get("context_weight", DEFAULT_CONTEXT_WEIGHT))
        self.trajectory_weight = float(sel.get("trajectory_weight", DEFAULT_TRAJECTORY_WEIGHT))
        self.target_cost = str(sel.get("target_cost", "context"))
        sp = self.attrs.get("params", {}).get("selection", {})
        known = {k: v for k, v in sp.items() if k.startswith("trajectory_")
                 and k not in ("trajectory_weight", "trajectory_weights")}
        self.trajectory_params = SelectionParams.from_dict(
            {k: tuple(v) if isinstance(v, list) else v for k, v in known.items()}).trajectory()
        mm = sel.get("mouth_metric")
        self.mouth_metric = None if mm is None else np.asarray(mm, dtype=np.float64)
        self.rest_silence = True
        self._models: dict = {}  # allowed-mask bytes -> (ContextModel, TrajectoryModel)
        self._selection = None
        self._context = None
        self._stitches = None
        self._index: dict = {}  # allowed-mask bytes -> candidate_index

    def hold(self) -> None:
        """Load what plans read and keep it: the selection graph, the context model and
        the stitch frames of every pair (see the ``hold`` parameter)."""
        self._selection_graph()
        self._context_model()
        self.models(self.usable, self.posed)
        if self._stitches is None:
            self._stitches = read_stitch_offsets(self._g, self.units)

    def _selection_graph(self) -> SelectionGraph:
        if self._selection is None:
            self._selection = read_selection(self._g) or SelectionGraph(self.prob, self.units)
        return self._selection

    def _context_model(self) -> ContextModel:
        if self._context is None:
            self._context = ContextModel.fit(self.units, self.y, self.usable)
        return self._context

    def models(self, allowed: np.ndarray, frames: np.ndarray) -> tuple:
        """The context model and the trajectory predictor fitted on what a plan may use.

        Parameters
        ----------
        allowed : (U,) bool
            Units the plan may use (their centres give the class statistics).
        frames : (F,) bool
            Frames the plan may use (the trajectory predictor learns from them).

        Returns
        -------
        (ContextModel, TrajectoryModel)
        """
        key = allowed.tobytes() + frames.tobytes()
        if key not in self._models:
            if len(self._models) >= 4:
                self._models.clear()
            if (allowed == self.usable).all() and frames.all():
                ctx = self._context_model()
            else:
                ctx = ContextModel.fit(self.units, self.y, allowed, frames)
            stored = self.attrs.get("selection", {}).get("trajectory_model")
            full = (allowed == self.usable).all() and (frames == self.posed).all()
            if full and stored is not None and self._stored_ok(stored):
                traj = TrajectoryModel.from_dict(stored)  # the build's fit of these frames
            else:
                traj = TrajectoryModel.fit(self.units, self.y, frames, self.attrs["sessions"],
                                           self.trajectory_params, metric=self.mouth_metric)
            self._models[key] = (ctx, traj)
        return self._models[key]

    def _stored_ok(self, stored: dict) -> bool:
        """Whether a recorded trajectory model is the one :meth:`models` would fit."""
        return (stored.get("params") == self.trajectory_params.to_dict()
                and tuple(stored.get("classes", ())) ==
                tuple(sorted({str(c) for c in self.units.cls}))
                and int(stored.get("n_fit", -1)) == int(self.posed.sum()))

    def _rest_pools(self, target, pools: list, allowed: np.ndarray) -> list:
        """Pools with the target's rest silences restricted to rest units."""
        inv = inventory()
        sil = inv.merge_class(SILENCE)
        units = self.units
        is_sil = units.cls.astype(str) == sil
        first = np.r_[True, units.session[1:] != units.session[:-1]]
        last = np.r_[units.session[1:] != units.session[:-1], True]
        rest = allowed & is_sil & ((units.duration >= REST_PAUSE_S) | first | last)
        if not rest.any():
            return pools
        rest_idx = np.flatnonzero(rest)
        out = list(pools)
        n = len(target)
        for t in range(n):
            if inv.merge_class(str(target.phone[t])) != sil:
                continue
            d = float(target.end[t] - target.start[t])
            if t == 0 or t == n - 1 or d >= REST_PAUSE_S:
                out[t] = rest_idx
        return out

    def _stitch(self, path) -> dict:
        """``stitch_from`` / ``stitch_to`` of the consecutive units of a path:
        {name: {(a, b): frame}} (only those entries are read)."""
        pairs = (np.asarray(path[:-1], dtype=np.int64), np.asarray(path[1:], dtype=np.int64))
        if len(path) < 2:
            return {}
        if self._stitches is not None:
            vals = dict(zip(("stitch_from", "stitch_to"), self._stitches.lookup(*pairs)))
        else:
            vals = {name: self._g[name].get_coordinate_selection(pairs)
                    for name in ("stitch_from", "stitch_to")}
        return {name: {(int(a), int(b)): int(v) for a, b, v in zip(*pairs, v_)}
                for name, v_ in vals.items()}

    @property
    def prob(self) -> np.ndarray:
        """(U, U) float32 edge weights of the unit graph (read on first use)."""
        if self._prob is None:
            self._prob = self._g["prob"][:]
        return self._prob

    def prob_at(self, a, b) -> np.ndarray:
        """Edge weights ``P[a[i], b[i]]`` of the unit graph, read at those pairs only.

        Parameters
        ----------
        a, b : (J,) int
            Unit indices.

        Returns
        -------
        (J,) float64
        """
        a, b = np.asarray(a, dtype=np.int64), np.asarray(b, dtype=np.int64)
        if self._prob is not None:
            return self._prob[a, b].astype(np.float64)
        if self._stitches is not None:  # held: from the selection's log-weights (P to
            sel = self._selection       # float32 rounding; 0 where it holds the floor)
            lw = sel.logw[sel.inv[a], sel.inv[b]].astype(np.float64)
            return np.where(lw > np.log(np.float32(FLOOR)) + 1e-3, np.exp(lw), 0.0)
        if not len(a):
            return np.zeros(0)
        return np.asarray(self._g["prob"].get_coordinate_selection((a, b)), dtype=np.float64)

    def plan(self, target: PhoneIntervals, method: str = "viterbi", *, seed: int = 0,
             exclude_sessions=(), exclude_frames=(), context_weight: float | None = None,
             trajectory_weight: float | None = None, warn: bool = True) -> Plan:
        """Plan the synthesis of a target.

        Parameters
        ----------
        target : PhoneIntervals
            Target phones (internal symbols) and their timing in seconds.
        method : str
            One of :data:`METHODS`.
        seed : int
            For ``"random"``.
        context_weight : float, optional
            Weight of the context target cost (default: the version's).
        trajectory_weight : float, optional
            Weight of the trajectory target cost (default: the version's).
        warn : bool
            Log the class substitutions (repeated plans of one target pass False).
        exclude_sessions : iterable of str
            Sessions whose units may not be used.
        exclude_frames : iterable of (lo, hi)
            Corpus frame ranges (half-open): units overlapping one may not be used
            (leave-one-sentence-out evaluation).

        Returns
        -------
        Plan

        Raises
        ------
        SynthesisInputError
            Unknown method or empty target.
        CorpusError
            No units left after exclusions.
        """
        if method not in METHODS:
            raise SynthesisInputError(f"method is {method!r}; expected one of {METHODS}")
        if not len(target):
            raise SynthesisInputError("empty target: no phones to synthesise")
        units, names, sess_of = self.units, self.names, self._sess_of
        excluded = [names.index(s) for s in exclude_sessions if s in names]
        allowed = self.usable & ~np.isin(units.session, excluded)
        for lo, hi in exclude_frames:
            allowed &= (units.end < lo) | (units.start >= hi)
        if not allowed.any():
            raise CorpusError(f"{self.corpus}: no units left after excluding "
                              f"{sorted(exclude_sessions)} and frames {list(exclude_frames)}")
        key = allowed.tobytes()
        if key not in self._index:
            if len(self._index) >= 8:
                self._index.clear()
            self._index[key] = candidate_index(units, allowed)
        cands = candidates(list(target.phone), units, allowed, warn=warn,
                           index=self._index[key])
        pools = cands.units
        if self.rest_silence and method != "random":
            pools = self._rest_pools(target, pools, allowed)
        cost_kind = {"viterbi": self.target_cost, "context": "context",
                     "trajectory": "trajectory", "trajectory-only": "trajectory"}.get(method)
        costs = None
        if cost_kind is not None:
            frames = self.posed & ~np.isin(sess_of, excluded)
            for lo, hi in exclude_frames:
                frames[max(int(lo), 0):max(int(hi), 0)] = False
            ctx, traj = self.models(allowed, frames)
            durations = np.asarray(target.end) - np.asarray(target.start)
            if cost_kind == "context":
                w = self.context_weight if context_weight is None else float(context_weight)
                if w > 0:
                    costs = ctx.costs(ctx.target_rows(target.phone), pools, w, durations)
            else:
                w = self.trajectory_weight if trajectory_weight is None \
                    else float(trajectory_weight)
                fps = float(self.attrs["fps"])
                yhat = traj.predict(target.phone, target.start, target.end, fps)
                costs = traj.costs(yhat, self.y, units, pools, target.start, target.end, fps,
                                   max(w, 1e-9) if method == "trajectory-only" else w)
        if method == "trajectory-only":
            path = [int(np.asarray(c)[int(np.argmin(k))]) for c, k in zip(pools, costs)]
        elif method in ("viterbi", "paper", "context", "trajectory"):
            path, _ = self._selection_graph().viterbi(pools,
                                                      None if method == "paper" else costs)
        elif method == "greedy":
            path = greedy_tiles(self.prob, pools, units)
        else:
            path = random_units(pools, seed)
        # only the stitches of consecutive units are needed: read those entries, not the
        # (U, U) arrays (or take them from the held offsets)
        stitch = self._stitch(path)
        spans = unit_spans(path, units, stitch.get("stitch_from", {}),
                           stitch.get("stitch_to", {}))
        fps = float(self.attrs["fps"])
        source, pos = frame_plan(spans, target.start, target.end, fps,
                                 centres=units.centre_pos[path])
        rows = []
        for n, (f, t) in enumerate(zip(source, pos)):
            k = int(sess_of[f])
            prev = source[n - 1] if n else None
            jump = int(n > 0 and not (f == prev + 1 and sess_of[prev] == k))
            rows.append({"out_frame": n, "time": round(n / fps, 6), "session": names[k],
                         "source_frame": int(f - self.attrs["sessions"][k]["frame_start"]),
                         "target_phone": target.phone[t], "unit": int(path[t]), "jump": jump})
        return Plan(path=path, source=source, rows=rows, substitutions=cands.substitutions,
                    fps=fps)


def plan(corpus, target: PhoneIntervals, method: str = "viterbi", *, seed: int = 0,
         exclude_sessions=(), exclude_frames=(), version: str | None = None) -> Plan:
    """Plan one synthesis: ``Planner(corpus, version).plan(target, ...)`` (see
    :class:`Planner` for the parameters and errors)."""
    return Planner(corpus, version).plan(target, method, seed=seed,
                                         exclude_sessions=exclude_sessions,
                                         exclude_frames=exclude_frames)


def write_manifest(rows, path) -> Path:
    """Write ``manifest.csv`` (one row per output frame)."""
    path = Path(path)
    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.DictWriter(fh, fieldnames=MANIFEST_COLUMNS)
        w.writeheader()
        w.writerows(rows)
    return path
