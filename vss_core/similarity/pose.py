"""Rigid head pose per frame, from the parts of the face that speech does not move.

**The reference.**  A sample of frames spread over the corpus is aligned, in rounds, to
a reference surface: first the per-pixel median of the sample as captured, then the
median of the sample stabilised by the poses of the previous round.  The *rigid region*
is found from the data: after alignment, a pixel whose depth varies across the sample
no more than ``rigid_spread`` times as much as the quietest face pixels do (the sensor
noise) is rigid; the mouth, jaw and cheeks that speech moves vary more and drop out,
together with a margin of 4 mm around them, and so do steep surfaces (where a small
misalignment is a large depth change) and the face's ragged outline.  The rotation centre is the centroid of the rigid region.

**A frame's pose** ``(R, t)`` (reference -> frame, :mod:`vss_core.geometry`) is found
by Gauss--Newton on the rigid region's points of the frame: the stabilising map
``Q = A (X - c) + c + b`` (``A = R^T``) should put every point on the reference surface,
``z_ref(Q.xy) = Q.z``; residuals are weighted for point-to-plane distance and by
Huber's function (scale from their median), so holes, spikes and whatever speech still
moves carry little weight.  Each frame starts from the previous frame's pose; the first
of a run starts from the outline's centroid and a smoothed reference (coarse to fine).

A frame has no pose (``valid`` false) when fewer than ``min_coverage`` of the rigid
points are seen or the fit's robust residual exceeds ``max_residual_mm``: it is counted,
reported by session and frame, stabilised with the nearest valid pose of its session
and left out of the units that selection may use.
"""

from __future__ import annotations

import logging
import math
import warnings
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ..geometry import (
    field_mm,
    pixel_centres,
    rotation_angles,
    rotation_matrices,
)
from ..jit import njit
from ..params import PoseParams
from ..progress import Progress
from .features import session_spans
from .warp import Stabiliser, warp_depth

__all__ = ["PoseReference", "PoseTrack", "fit_reference", "estimate_poses", "fit_poses",
           "track_stabiliser", "identity_track", "rigid_displacement", "pose_summary",
           "concat_tracks", "rigid_jump_mm", "motion_ratio"]

_SPAN = 64  # frames per task
_COARSE_SIGMA_PX = 2.5  # smoothing of the reference for the coarse fit
_MAX_SLOPE = 1.5  # steeper reference pixels are not rigid points
_MARGIN_MM = 4.0  # rigid pixels keep this far from the pixels speech moves
STILL_RATIO = 3.0
"""A corpus whose :func:`motion_ratio` is below this has a still head: its frames are
used as captured (resampling them by poses that are only the fit's noise would blur
them and change nothing a viewer could see)."""
MIN_RIGID_POINTS = 50
"""Fewer rigid pixels than this: the frames show no face to register (stabilisation is
skipped and the frames are used as captured, which the pose stage says)."""

log = logging.getLogger(__name__)


@dataclass
class PoseReference:
    """The reference head pose: a surface, its rigid region and the rotation centre.

    Attributes
    ----------
    depth : (H, W) float32
        Reference surface, mm (NaN where the face is not seen).
    rigid : (H, W) bool
        Pixels that speech does not move.
    centre : (3,) float64
        Rotation centre (the rigid region's centroid), mm.
    pixel_mm : (float, float)
    spread : (H, W) float32
        Per pixel, the robust spread (mm) of the aligned sample's depth (NaN off the face).
    noise_mm : float
        The spread of the quietest face pixels (about the sensor noise).
    sample : (S,) int64
        Corpus frames the reference was made from.
    motion_ratio : float
        :func:`motion_ratio` of the poses found on this reference (NaN until known);
        below :data:`STILL_RATIO` the head is still and the frames are used as captured.
    """

    depth: np.ndarray
    rigid: np.ndarray
    centre: np.ndarray
    pixel_mm: tuple
    spread: np.ndarray
    noise_mm: float
    sample: np.ndarray
    motion_ratio: float = float("nan")

    def fallback(self) -> np.ndarray:
        """The reference surface with its holes filled by the nearest surface depth."""
        from scipy import ndimage

        d = self.depth
        ok = np.isfinite(d)
        if not ok.any():
            return np.zeros_like(d)
        idx = ndimage.distance_transform_edt(~ok, return_distances=False, return_indices=True)
        return d[tuple(idx)].astype(np.float32)

    def box(self) -> np.ndarray:
        """(8, 3) corners of the reference face's bounding box, mm."""
        x, y = pixel_centres(self.depth.shape, field_mm(self.depth.shape, self.pixel_mm))
        ok = np.isfinite(self.depth)
        ys, xs = y[ok.any(axis=1)], x[ok.any(axis=0)]
        z = self.depth[ok]
        return np.array([[a, b, c] for a in (xs.min(), xs.max()) for b in (ys.min(), ys.max())
                         for c in (z.min(), z.max())], dtype=np.float64)


@dataclass
class PoseTrack:
    """Head pose of every corpus frame relative to a :class:`PoseReference`.

    Attributes
    ----------
    rotation : (F, 3) float64
        Yaw, pitch, roll in degrees (:func:`vss_core.geometry.rotation_matrix`).
    translation : (F, 3) float64
        mm, camera axes.
    residual : (F,) float32
        Robust RMS distance (mm) of the rigid points to the reference after the fit.
    coverage : (F,) float32
        Fraction of the rigid points the frame had.
    valid : (F,) bool
        Whether the frame has a pose of its own (see the module notes).
    """

    rotation: np.ndarray
    translation: np.ndarray
    residual: np.ndarray
    coverage: np.ndarray
    valid: np.ndarray

    def __len__(self) -> int:
        return len(self.valid)

    def matrices(self) -> np.ndarray:
        """(F, 3, 3) float64 rotation matrices."""
        return rotation_matrices(self.rotation)


# -- kernels -------------------------------------------------------------------------

@njit(cache=True, nogil=True)
def _rodrigues(w):  # pragma: no cover - compiled
    th = math.sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2])
    out = np.eye(3)
    if th < 1e-15:
        return out
    kx, ky, kz = w[0] / th, w[1] / th, w[2] / th
    c, s = math.cos(th), math.sin(th)
    v = 1.0 - c
    out[0, 0] = c + kx * kx * v
    out[0, 1] = kx * ky * v - kz * s
    out[0, 2] = kx * kz * v + ky * s
    out[1, 0] = ky * kx * v + kz * s
    out[1, 1] = c + ky * ky * v
    out[1, 2] = ky * kz * v - kx * s
    out[2, 0] = kz * kx * v - ky * s
    out[2, 1] = kz * ky * v + kx * s
    out[2, 2] = c + kz * kz * v
    return out


@njit(cache=True, nogil=True)
def _bilinear3(ref, gx, gy, r, c):  # pragma: no cover - compiled
    """(z, dz/dx, dz/dy) of the reference at pixel coords; NaN if any corner is missing."""
    h, w = ref.shape
    if r < 0.0 or c < 0.0 or r > h - 1.0 or c > w - 1.0:
        return np.nan, 0.0, 0.0
    r0 = min(int(r), h - 2)
    c0 = min(int(c), w - 2)
    fr = r - r0
    fc = c - c0
    w00 = (1 - fr) * (1 - fc)
    w01 = (1 - fr) * fc
    w10 = fr * (1 - fc)
    w11 = fr * fc
    z = (w00 * ref[r0, c0] + w01 * ref[r0, c0 + 1] + w10 * ref[r0 + 1, c0]
         + w11 * ref[r0 + 1, c0 + 1])
    x = (w00 * gx[r0, c0] + w01 * gx[r0, c0 + 1] + w10 * gx[r0 + 1, c0]
         + w11 * gx[r0 + 1, c0 + 1])
    y = (w00 * gy[r0, c0] + w01 * gy[r0, c0 + 1] + w10 * gy[r0 + 1, c0]
         + w11 * gy[r0 + 1, c0 + 1])
    return z, x, y


@njit(cache=True, nogil=True)
def _fit(pts, ref, gx, gy, py, px, cen, a, b, iterations, tol):  # pragma: no cover
    """Gauss--Newton for the stabilising map of one frame; updates ``a``, ``b`` in place.

    Returns (robust RMS residual mm, points used, converged).
    """
    n = pts.shape[0]
    h, w = ref.shape
    res = np.empty(n)
    scale = -1.0
    used = 0
    rms = np.nan
    converged = False
    for it in range(iterations + 1):
        hmat = np.zeros((6, 6))
        g = np.zeros(6)
        used = 0
        jac = np.empty(6)
        ss = 0.0
        wsum = 0.0
        for i in range(n):
            ux0 = pts[i, 0] - cen[0]
            uy0 = pts[i, 1] - cen[1]
            uz0 = pts[i, 2] - cen[2]
            qx = a[0, 0] * ux0 + a[0, 1] * uy0 + a[0, 2] * uz0 + b[0]
            qy = a[1, 0] * ux0 + a[1, 1] * uy0 + a[1, 2] * uz0 + b[1]
            qz = a[2, 0] * ux0 + a[2, 1] * uy0 + a[2, 2] * uz0 + b[2]
            # qx.. are Q - c; reference pixel coordinates of Q
            rr = (qy + cen[1]) / py + 0.5 * h - 0.5
            cc = (qx + cen[0]) / px + 0.5 * w - 0.5
            z, sx, sy = _bilinear3(ref, gx, gy, rr, cc)
            if z != z or sx != sx or sy != sy:
                res[i] = np.nan
                continue
            r = z - (qz + cen[2])
            res[i] = r
            used += 1
            if scale < 0.0:
                continue
            pw = 1.0 / (1.0 + sx * sx + sy * sy)  # vertical -> point-to-plane distance
            ar = abs(r) * math.sqrt(pw)
            hw = 1.0 if ar <= 1.5 * scale else 1.5 * scale / ar  # Huber
            wt = pw * hw
            jac[0] = sy * (-qz) - qy
            jac[1] = sx * qz + qx
            jac[2] = -sx * qy + sy * qx
            jac[3] = sx
            jac[4] = sy
            jac[5] = -1.0
            for p in range(6):
                g[p] += wt * jac[p] * r
                for q in range(p, 6):
                    hmat[p, q] += wt * jac[p] * jac[q]
            ss += wt * r * r
            wsum += wt
        if used < 12:
            return np.nan, used, False
        finite = res[~np.isnan(res)]
        med = np.median(np.abs(finite))
        scale = max(1.4826 * med, 1e-3)
        if it == 0:
            continue
        rms = math.sqrt(ss / wsum) if wsum > 0 else np.nan
        if it == iterations:
            break
        for p in range(6):
            for q in range(p):
                hmat[p, q] = hmat[q, p]
            hmat[p, p] += 1e-9
        delta = -np.linalg.solve(hmat, g)
        rot = _rodrigues(delta[:3])
        a2 = rot @ a
        b2 = rot @ b
        for p in range(3):
            b2[p] += delta[3 + p]
        a[:, :] = a2
        b[:] = b2
        step = 100.0 * math.sqrt(delta[0] ** 2 + delta[1] ** 2 + delta[2] ** 2) + math.sqrt(
            delta[3] ** 2 + delta[4] ** 2 + delta[5] ** 2)
        if step < tol:
            converged = True
            break
    return rms, used, converged


# -- frames ------------------------------------------------------------------------

def _gradients(ref: np.ndarray, pixel_mm) -> tuple[np.ndarray, np.ndarray]:
    gy, gx = np.gradient(ref.astype(np.float64), pixel_mm[0], pixel_mm[1])
    return gx.astype(np.float32), gy.astype(np.float32)


def _smoothed(ref: np.ndarray, sigma: float) -> np.ndarray:
    from scipy import ndimage

    ok = np.isfinite(ref)
    num = ndimage.gaussian_filter(np.where(ok, ref, 0.0), sigma)
    den = ndimage.gaussian_filter(ok.astype(np.float64), sigma)
    out = np.where(den > 0.5, num / np.maximum(den, 1e-12), np.nan)
    return np.where(ok, out, np.nan).astype(np.float32)


class _Fitter:
    """Everything one frame's fit needs, prepared once per reference."""

    def __init__(self, ref: PoseReference, params: PoseParams):
        self.ref, self.params = ref, params
        d = ref.depth
        self.shape = d.shape
        self.px = ref.pixel_mm
        self.grad = _gradients(d, self.px)
        smooth = _smoothed(d, _COARSE_SIGMA_PX)
        self.coarse = (smooth, *_gradients(smooth, self.px))
        rr, cc = np.nonzero(ref.rigid)
        keep = np.linspace(0, len(rr) - 1, min(params.points, len(rr))).round().astype(int) \
            if len(rr) else np.zeros(0, int)
        self.rows, self.cols = rr[keep], cc[keep]
        x, y = pixel_centres(self.shape, field_mm(self.shape, self.px))
        self.xs, self.ys = x[self.cols], y[self.rows]
        ok = np.isfinite(d)
        self.ref_centroid = (float(x[np.nonzero(ok)[1]].mean()) if ok.any() else 0.0,
                             float(y[np.nonzero(ok)[0]].mean()) if ok.any() else 0.0,
                             float(np.nanmedian(d)) if ok.any() else 0.0)
        self.grid = (x, y)

    def points(self, depth: np.ndarray) -> np.ndarray:
        z = depth[self.rows, self.cols]
        ok = np.isfinite(z)
        return np.ascontiguousarray(np.stack([self.xs[ok], self.ys[ok], z[ok]], axis=1),
                                    dtype=np.float64)

    def initial(self, depth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """A translation-only start from the face outline's centroid and median depth."""
        ok = np.isfinite(depth)
        a = np.eye(3)
        if not ok.any():
            return a, np.zeros(3)
        x, y = self.grid
        rows, cols = np.nonzero(ok)
        cx, cy, cz = self.ref_centroid
        return a, np.array([cx - x[cols].mean(), cy - y[rows].mean(),
                            cz - float(np.median(depth[ok]))])

    def fit(self, depth: np.ndarray, start=None):
        """(A, b, rms, coverage, converged) of one frame."""
        p = self.params
        pts = self.points(depth)
        coverage = len(pts) / max(len(self.rows), 1)
        cen = self.ref.centre
        if start is None or not np.isfinite(start[1]).all():
            a, b = self.initial(depth)
            ref, gx, gy = self.coarse
            _fit(pts, ref, gx, gy, self.px[0], self.px[1], cen, a, b, p.iterations, 1e-3)
        else:
            a, b = start[0].copy(), start[1].copy()
        gx, gy = self.grad
        rms, used, conv = _fit(pts, self.ref.depth, gx, gy, self.px[0], self.px[1], cen, a, b,
                               p.iterations, 1e-4)
        return a, b, float(rms), coverage * (used / max(len(pts), 1)), bool(conv)


def _pose_of(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(angles deg, t mm) of the pose whose stabilising map is (A, b)."""
    rot = a.T
    return rotation_angles(rot), -rot @ b


def _track_span(depth_arr, fitter: _Fitter, lo: int, hi: int):
    """Poses of frames lo:hi (one session's run), each starting from the previous."""
    d = np.asarray(depth_arr[lo:hi])
    p = fitter.params
    out = np.zeros((hi - lo, 9))  # t (3), angles (3), rms, coverage, valid
    prev = None
    for i in range(hi - lo):
        a, b, rms, cov, _ = fitter.fit(d[i], prev)
        good = bool(np.isfinite(rms) and rms <= p.max_residual_mm and cov >= p.min_coverage)
        if not good and prev is not None:  # a poor start? once more from scratch
            a, b, rms, cov, _ = fitter.fit(d[i], None)
            good = bool(np.isfinite(rms) and rms <= p.max_residual_mm and cov >= p.min_coverage)
        ang, t = _pose_of(a, b)
        out[i] = (*t, *ang, rms, cov, float(good))
        prev = (a, b) if good else None
    return lo, out


def estimate_poses(depth_arr, reference: PoseReference, sessions, params: PoseParams, *,
                   progress: Callable[[Progress], None] | None = None,
                   num_workers: int | None = None) -> PoseTrack:
    """Pose of every frame of ``sessions`` (contiguous corpus records) against a reference.

    Parameters
    ----------
    depth_arr : zarr array (F, H, W) float32
    reference : PoseReference
    sessions : list of dict
        Corpus session records (``frame_start``, ``n_frames``), contiguous in frame order.
    params : PoseParams

    Returns
    -------
    PoseTrack
        Frames ``sessions[0]["frame_start"]`` onwards, in order.
    """
    fitter = _Fitter(reference, params)
    f0 = int(sessions[0]["frame_start"]) if sessions else 0
    n = sum(int(s["n_frames"]) for s in sessions)
    rows = np.zeros((n, 9))
    spans = session_spans(sessions, _SPAN)

    def put(_, r):
        lo, out = r
        rows[lo - f0:lo - f0 + len(out)] = out

    from ..compute import run_tasks  # dask: imported when a stage runs
    run_tasks(_track_span, [(depth_arr, fitter, lo, hi) for lo, hi, _, _ in spans],
              [hi - lo for lo, hi, _, _ in spans], stage="head pose", progress=progress,
              num_workers=num_workers, combine=put)
    track = PoseTrack(rotation=rows[:, 3:6].copy(), translation=rows[:, :3].copy(),
                      residual=rows[:, 6].astype(np.float32),
                      coverage=rows[:, 7].astype(np.float32), valid=rows[:, 8] > 0.5)
    _fill_invalid(track, sessions, f0)
    return track


def _fill_invalid(track: PoseTrack, sessions, f0: int) -> None:
    """Give frames without a pose the nearest valid pose of their session (in place)."""
    for s in sessions:
        lo, hi = int(s["frame_start"]) - f0, int(s["frame_start"]) - f0 + int(s["n_frames"])
        ok = np.flatnonzero(track.valid[lo:hi])
        bad = np.flatnonzero(~track.valid[lo:hi])
        if not len(bad):
            continue
        if not len(ok):
            track.rotation[lo:hi] = 0.0
            track.translation[lo:hi] = 0.0
            continue
        near = ok[np.abs(bad[:, None] - ok[None, :]).argmin(axis=1)]
        track.rotation[lo + bad] = track.rotation[lo + near]
        track.translation[lo + bad] = track.translation[lo + near]


# -- the reference ---------------------------------------------------------------

def _sample_frames(sessions, k: int) -> np.ndarray:
    n = sum(int(s["n_frames"]) for s in sessions)
    f0 = int(sessions[0]["frame_start"])
    return np.unique(np.linspace(f0, f0 + n - 1, min(k, n)).round().astype(np.int64))


def _initial_rigid(depth: np.ndarray, finite_share: np.ndarray, pixel_mm) -> np.ndarray:
    from scipy import ndimage

    ok = np.isfinite(depth) & (finite_share >= 0.8)
    gx, gy = _gradients(depth, pixel_mm)
    flat = np.nan_to_num(np.hypot(gx, gy), nan=np.inf) < _MAX_SLOPE
    return ndimage.binary_erosion(ok, iterations=3) & flat


def fit_reference(depth_arr, sessions, pixel_mm, params: PoseParams, *,
                  rounds: int = 3) -> PoseReference:
    """Make the reference surface, its rigid region and centre from a sample of frames.

    Parameters
    ----------
    depth_arr : zarr array (F, H, W) float32
    sessions : list of dict
        Corpus session records to sample from.
    pixel_mm : (float, float)
    params : PoseParams
    rounds : int
        Align-and-remake rounds.

    Returns
    -------
    PoseReference
    """
    from scipy import ndimage

    sample = _sample_frames(sessions, params.reference_frames)
    stack = np.stack([np.asarray(depth_arr[int(f)]) for f in sample]).astype(np.float32)
    share = np.isfinite(stack).mean(axis=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # pixels never seen: NaN, as meant
        ref = np.nanmedian(np.where(share[None] >= 0.5, stack, np.nan), axis=0)
    ref = np.where(share >= 0.5, ref, np.nan).astype(np.float32)
    rigid = _initial_rigid(ref, share, pixel_mm)
    spread = np.full(ref.shape, np.nan, np.float32)
    noise = float("nan")
    for _ in range(rounds):
        reference = _reference(ref, rigid, pixel_mm, spread, noise, sample)
        fitter = _Fitter(reference, params)
        fb = reference.fallback()
        aligned = np.empty_like(stack)
        for i, d in enumerate(stack):
            a, b, *_ = fitter.fit(d, None)
            aligned[i] = warp_depth(d, a, b, reference.centre, pixel_mm, fb)[0]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            new = np.nanmedian(aligned, axis=0)
            spread = 1.4826 * np.nanmedian(np.abs(aligned - new[None]), axis=0)
        seen = np.isfinite(aligned).mean(axis=0)
        new = np.where(seen >= 0.5, new, np.nan).astype(np.float32)
        spread = np.where(np.isfinite(new), spread, np.nan).astype(np.float32)
        face = np.isfinite(spread) & _initial_rigid(new, seen, pixel_mm)
        noise = float(np.percentile(spread[face], 20)) if face.any() else float("nan")
        moving = np.isfinite(spread) & (spread > params.rigid_spread * noise)
        # speech moves the skin around what moves most, too: a margin of ~4 mm
        margin = max(1, int(round(_MARGIN_MM / min(pixel_mm))))
        rigid = face & ~ndimage.binary_dilation(moving, iterations=margin)
        ref = new
    return _reference(ref, rigid, pixel_mm, spread, noise, sample)


def _reference(depth, rigid, pixel_mm, spread, noise, sample) -> PoseReference:
    x, y = pixel_centres(depth.shape, field_mm(depth.shape, pixel_mm))
    rr, cc = np.nonzero(rigid)
    if len(rr):
        centre = np.array([x[cc].mean(), y[rr].mean(), float(np.mean(depth[rr, cc]))])
    else:
        centre = np.array([0.0, 0.0, float(np.nanmedian(depth)) if np.isfinite(depth).any()
                           else 0.0])
    return PoseReference(depth=depth, rigid=rigid, centre=centre,
                         pixel_mm=(float(pixel_mm[0]), float(pixel_mm[1])), spread=spread,
                         noise_mm=noise, sample=np.asarray(sample))


def fit_poses(depth_arr, sessions, pixel_mm, params: PoseParams, *,
              progress: Callable[[Progress], None] | None = None,
              num_workers: int | None = None) -> tuple[PoseReference | None, PoseTrack]:
    """The reference (:func:`fit_reference`) and every frame's pose on it.

    Returns ``(None, identity track)`` -- frames used as captured, with a warning --
    when the frames show no rigid region to register (fewer than
    :data:`MIN_RIGID_POINTS` rigid pixels: not a face, or a face that moves all over).
    """
    ref = fit_reference(depth_arr, sessions, pixel_mm, params)
    n = sum(int(s["n_frames"]) for s in sessions)
    if int(ref.rigid.sum()) < MIN_RIGID_POINTS:
        log.warning("head stabilisation skipped: only %d rigid pixels found (at least %d "
                    "needed); the frames are used as captured", int(ref.rigid.sum()),
                    MIN_RIGID_POINTS)
        return None, identity_track(n)
    track = estimate_poses(depth_arr, ref, sessions, params, progress=progress,
                           num_workers=num_workers)
    ratio = motion_ratio(track, sessions)
    if ratio < STILL_RATIO:
        log.info("no head motion found (pose spread %.2f times the fit's frame-to-frame "
                 "noise): the frames are used as captured", ratio)
        ref.motion_ratio = ratio
        return ref, PoseTrack(rotation=np.zeros((n, 3)), translation=np.zeros((n, 3)),
                              residual=track.residual, coverage=track.coverage,
                              valid=track.valid)
    ref.motion_ratio = ratio
    return ref, track


def motion_ratio(track: PoseTrack, sessions) -> float:
    """How much the head really moves: for each pose parameter, its spread over all
    frames over the spread of its frame-to-frame changes within sessions (divided by
    sqrt 2, the estimate's own noise if the head were still); the largest of the six.

    About 1 for a still head (the poses are the fit's noise, white from frame to frame);
    large for a head that drifts, sways or sits elsewhere in another session.
    """
    pose = np.concatenate([track.translation, track.rotation], axis=1)[track.valid]
    if len(pose) < 3:
        return 0.0
    f0 = int(sessions[0]["frame_start"]) if sessions else 0
    ok = track.valid
    diffs = []
    for s in sessions:
        a, b = int(s["frame_start"]) - f0, int(s["frame_start"]) - f0 + int(s["n_frames"])
        seg = np.concatenate([track.translation[a:b], track.rotation[a:b]], axis=1)
        keep = ok[a:b][1:] & ok[a:b][:-1]
        diffs.append(np.diff(seg, axis=0)[keep])
    d = np.concatenate(diffs) if diffs else np.zeros((0, 6))
    if len(d) < 2:
        return float("inf")
    noise = d.std(axis=0) / math.sqrt(2.0)
    spread = pose.std(axis=0)
    return float(np.max(spread / np.maximum(noise, 1e-9)))


def track_stabiliser(reference: PoseReference, track: PoseTrack,
                     params: PoseParams) -> Stabiliser:
    """A :class:`~vss_core.similarity.warp.Stabiliser` for the frames of ``track``."""
    return Stabiliser(track.matrices(), track.translation, reference.centre,
                      reference.pixel_mm, reference.fallback, reference.box(),
                      params.min_shift_px * min(reference.pixel_mm))



def identity_track(n: int) -> PoseTrack:
    """The poses of ``n`` frames that are used as captured (stabilisation off)."""
    return PoseTrack(rotation=np.zeros((n, 3)), translation=np.zeros((n, 3)),
                     residual=np.zeros(n, np.float32), coverage=np.ones(n, np.float32),
                     valid=np.ones(n, bool))


def rigid_displacement(reference: PoseReference, track: PoseTrack,
                       n_points: int = 400) -> np.ndarray:
    """Per frame, the positions of (a sample of) the rigid points under its pose.

    Returns
    -------
    (F, P, 3) float32
        mm, camera coordinates.
    """
    x, y = pixel_centres(reference.depth.shape, field_mm(reference.depth.shape,
                                                          reference.pixel_mm))
    rr, cc = np.nonzero(reference.rigid)
    keep = np.linspace(0, len(rr) - 1, min(n_points, len(rr))).round().astype(int)
    pts = np.stack([x[cc[keep]], y[rr[keep]], reference.depth[rr[keep], cc[keep]]], axis=1)
    c = reference.centre
    rots = track.matrices()
    return (np.einsum("fij,pj->fpi", rots, pts - c) + c + track.translation[:, None, :]
            ).astype(np.float32)


def pose_summary(reference: PoseReference | None, track: PoseTrack, sessions,
                 max_listed: int = 20) -> dict:
    """How much head motion stabilisation removes, overall and per session.

    Returns
    -------
    dict
        ``motion_mm`` (median / p95 / max over frames of the rigid points' mean
        distance from the reference pose), ``step_mm`` (median / p95 of that distance
        between consecutive frames of a session), ``translation_mm`` and
        ``rotation_deg`` (median / max of ``|t|`` and of the rotation angle),
        ``residual_mm`` (median fit residual), ``n_invalid``, ``invalid`` (up to
        ``max_listed`` ``[session, frame]``) and ``sessions`` (per session the same
        motion figures).
    """
    n = len(track)
    out = {"frames": n, "n_invalid": int((~track.valid).sum()), "invalid": []}
    names = {}
    for s in sessions:
        for f in range(int(s["frame_start"]), int(s["frame_start"]) + int(s["n_frames"])):
            names[f] = (s["name"], f - int(s["frame_start"]))
    out["invalid"] = [list(names[int(f)]) for f in np.flatnonzero(~track.valid)[:max_listed]
                      if int(f) in names]
    if reference is None or n == 0:
        return out | {"enabled": False}
    pos = rigid_displacement(reference, track)
    rest = rigid_displacement(reference, identity_track(1))[0]
    motion = np.linalg.norm(pos - rest[None], axis=2).mean(axis=1)
    steps = []
    per = {}
    for s in sessions:
        lo, hi = int(s["frame_start"]), int(s["frame_start"]) + int(s["n_frames"])
        if hi > n:
            continue
        st = np.linalg.norm(np.diff(pos[lo:hi], axis=0), axis=2).mean(axis=1)
        steps.append(st)
        m = motion[lo:hi]
        per[s["name"]] = {"motion_mm_median": float(np.median(m)), "motion_mm_max": float(m.max()),
                          "step_mm_median": float(np.median(st)) if len(st) else 0.0}
    step = np.concatenate(steps) if steps else np.zeros(0)
    angle = np.degrees([math.acos(max(-1.0, min(1.0, (np.trace(r) - 1) / 2)))
                        for r in track.matrices()])
    tnorm = np.linalg.norm(track.translation, axis=1)

    def stats(v):
        return {"median": float(np.median(v)) if len(v) else 0.0,
                "p95": float(np.percentile(v, 95)) if len(v) else 0.0,
                "max": float(np.max(v)) if len(v) else 0.0}

    still = bool(reference.motion_ratio < STILL_RATIO)
    return out | {"enabled": True, "still": still,
                  "motion_ratio": float(reference.motion_ratio),
                  "motion_mm": stats(motion), "step_mm": stats(step),
                  "translation_mm": stats(tnorm), "rotation_deg": stats(angle),
                  "residual_mm": float(np.median(track.residual[track.valid]))
                  if track.valid.any() else float("nan"),
                  "noise_mm": float(reference.noise_mm), "sessions": per}


def concat_tracks(*tracks: PoseTrack) -> PoseTrack:
    """Tracks of consecutive frame ranges, joined in order."""
    return PoseTrack(**{k: np.concatenate([getattr(t, k) for t in tracks])
                        for k in ("rotation", "translation", "residual", "coverage", "valid")})


def rigid_jump_mm(depth_a: np.ndarray, depth_b: np.ndarray, reference: PoseReference,
                  params: PoseParams | None = None) -> float:
    """How far the head moves between two frames: the rigid region's mean displacement.

    Frame ``b`` is registered onto frame ``a`` the way frames are registered onto the
    reference (the rigid region's points, Gauss--Newton, robust weights); the result is
    the mean distance (mm) the rigid points move under that rigid map.  For two
    stabilised frames this is the head jump a viewer sees when ``b`` follows ``a``.

    Parameters
    ----------
    depth_a, depth_b : (H, W) float32
    reference : PoseReference
        Gives the rigid region, the centre and the pitch.
    params : PoseParams, optional

    Returns
    -------
    float
        mm; NaN when the frames cannot be registered.
    """
    params = params or PoseParams()
    surf = PoseReference(depth=np.asarray(depth_a, np.float32), rigid=reference.rigid,
                         centre=reference.centre, pixel_mm=reference.pixel_mm,
                         spread=reference.spread, noise_mm=reference.noise_mm,
                         sample=reference.sample)
    fitter = _Fitter(surf, params)
    a, b, rms, cov, _ = fitter.fit(np.asarray(depth_b, np.float32), (np.eye(3), np.zeros(3)))
    if not (np.isfinite(rms) and cov >= params.min_coverage):
        return float("nan")
    pts = fitter.points(np.asarray(depth_a, np.float32))
    if not len(pts):
        return float("nan")
    c = reference.centre
    moved = (pts - c) @ a.T + c + b
    return float(np.linalg.norm(moved - pts, axis=1).mean())
