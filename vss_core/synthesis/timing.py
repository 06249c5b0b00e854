"""Timing: selected units scaled linearly onto the target's phone timing.

Unit t of a path plays captured frames from its entry ``e_t`` (the stitch frame
``b`` from unit t - 1; its first frame for the first unit) through its centre
``c_t`` to its exit ``x_t`` (the stitch frame ``a`` to unit t + 1; its last frame for
the last unit).  Its centre is pinned to the target phone's centre ``C_t``; the
switch to unit t + 1 happens at ``S_t``, between ``C_t`` and ``C_{t+1}``, at the same
relative position as in the captured frames:

    S_t = C_t + (C_{t+1} - C_t) * d_exit / (d_exit + d_entry),
    d_exit = x_t + 1/2 - c_t,   d_entry = c_{t+1} - (e_{t+1} - 1/2)   (frames),

with ``c_t`` the phone's exact centre as a frame position (the first unit starts at
its first frame, the last ends one frame after its last, so a captured sentence given
its own timing maps onto itself frame for frame).

Each side of a centre is mapped linearly, and every output frame (at ``n / fps``)
shows the nearest captured frame: no interpolation, as the paper does.
"""

from __future__ import annotations

import numpy as np

from ..graph.units import UnitTable

__all__ = ["unit_spans", "frame_plan"]


def unit_spans(path, units: UnitTable, stitch_from: np.ndarray, stitch_to: np.ndarray):
    """Entry, centre and exit frame of every unit of a path.

    Returns
    -------
    (n, 3) int64
        Rows ``(entry, centre, exit)`` in corpus frames, ``entry <= centre <= exit``
        clipped into the unit.
    """
    n = len(path)
    out = np.zeros((n, 3), dtype=np.int64)
    for t, u in enumerate(path):
        entry = int(units.start[u]) if t == 0 else int(stitch_to[path[t - 1], u])
        exit_ = int(units.end[u]) if t == n - 1 else int(stitch_from[u, path[t + 1]])
        c = int(units.centre[u])
        out[t] = (min(entry, c), c, max(exit_, c))
    return out


def frame_plan(spans: np.ndarray, target_start, target_end, fps: float,
               duration: float | None = None, centres=None):
    """Which captured frame each output frame shows.

    Parameters
    ----------
    spans : (n, 3) int64
        From :func:`unit_spans`.
    target_start, target_end : (n,) float
        The target phones' intervals in seconds.
    fps : float
        Output frame rate (the corpus's).
    duration : float, optional
        Output length in seconds (default: the last target end).
    centres : (n,) float, optional
        Exact phone centres of the units as frame positions (``UnitTable.centre_pos``);
        default: the centre frames.  With them a captured sentence given its own
        timing plays back frame for frame.

    Returns
    -------
    source : (N,) int64
        Captured corpus frame of each output frame.
    position : (N,) int64
        Index into the path (the unit shown) of each output frame.
    """
    ts = np.asarray(target_start, dtype=np.float64)
    te = np.asarray(target_end, dtype=np.float64)
    n = len(spans)
    centre_t = 0.5 * (ts + te)
    entry, exit_ = spans[:, 0].astype(float), spans[:, 2].astype(float)
    centre = spans[:, 1].astype(float) if centres is None else \
        np.clip(np.asarray(centres, dtype=float), entry, exit_)
    # source positions of the switches: half-frame boundaries between units; the
    # first unit starts at its first frame, the last ends one frame after its last
    lo_edge = entry - 0.5
    lo_edge[0] = entry[0]
    hi_edge = exit_ + 0.5
    hi_edge[-1] = exit_[-1] + 1.0
    end_time = float(te[-1] if duration is None else duration)
    switch = np.empty(n + 1)
    switch[0], switch[-1] = float(ts[0]), end_time
    for t in range(n - 1):
        d_exit = hi_edge[t] - centre[t]
        d_entry = centre[t + 1] - lo_edge[t + 1]
        switch[t + 1] = centre_t[t] + (centre_t[t + 1] - centre_t[t]) * d_exit / (d_exit + d_entry)
    times = np.arange(int(round(end_time * fps))) / fps
    pos = np.clip(np.searchsorted(switch, times, side="right") - 1, 0, n - 1)
    source = np.empty(len(times), dtype=np.int64)
    for k, (tau, t) in enumerate(zip(times, pos)):
        if tau < centre_t[t]:  # before the centre: entry .. centre onto switch_t .. C_t
            lo_t, hi_t, lo_f, hi_f = switch[t], centre_t[t], lo_edge[t], centre[t]
        else:  # after: centre .. exit onto C_t .. switch_{t+1}
            lo_t, hi_t, lo_f, hi_f = centre_t[t], switch[t + 1], centre[t], hi_edge[t]
        frac = 0.0 if hi_t <= lo_t else (tau - lo_t) / (hi_t - lo_t)
        f = lo_f + np.clip(frac, 0.0, 1.0) * (hi_f - lo_f)
        source[k] = int(np.clip(np.floor(f + 0.5), entry[t], exit_[t]))
    return source, pos
