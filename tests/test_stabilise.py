"""Head stabilisation: pose recovery against the rig's known motion, the warp against the
rig's independent rendering, frames without a pose, and builds with and without motion."""

from __future__ import annotations

import numpy as np
import pytest
import zarr
from scipy import ndimage

from vss_core.build import build
from vss_core.corpus.store import read_corpus_attrs
from vss_core.corpus.versions import open_stage
from vss_core.evaluation.truth import load_ground_truth
from vss_core.geometry import field_mm, pixel_centres, rotation_angles, rotation_matrix
from vss_core.params import BuildParams, PCAParams, PoseParams, TransitionParams
from vss_core.rig.capture import RigFrameSource, _script, write_direct_corpus
from vss_core.rig.face import FaceModel
from vss_core.rig.params import RigParams
from vss_core.similarity.pose import fit_poses, rigid_jump_mm
from vss_core.similarity.store import read_pose
from vss_core.similarity.warp import inverse_matrices, warp_depth, warp_texture
from vss_core.synthesis.planning import Planner

MID = RigParams(depth_shape=(100, 100), texture_shape=(128, 128))
STILL = RigParams(depth_shape=(60, 60), texture_shape=(64, 64), head_drift_mm=0.0,
                  head_drift_deg=0.0, head_jitter_mm=0.0, head_jitter_deg=0.0)
SMALL_BUILD = BuildParams(pca=PCAParams(n_components=6), transitions=TransitionParams(block=64))


@pytest.fixture(scope="module")
def moving(tmp_path_factory):
    """A 100x100 rig corpus of two sessions whose heads drift and jitter."""
    path = tmp_path_factory.mktemp("moving") / "c.zarr"
    write_direct_corpus(path, 360, seed=3, params=MID, sentences_per_session=3, num_workers=2)
    return path


def _relative_errors(track, truth_pose, centre_est, centre_true, point):
    """Per frame, translation (mm, at ``point``) and rotation (deg) error of the estimated
    poses once the reference's own (constant) pose is taken out."""
    r_est = track.matrices()
    r_true = np.stack([rotation_matrix(p[3:]) for p in truth_pose])
    # the reference pose: T_ref = T_est(f)^-1 T_true(f), the same for every frame
    refs_r, refs_t = [], []
    for f in range(len(track)):
        # X_frame = R_t (X0 - c_t) + c_t + t_t = R_e (X_ref - c_e) + c_e + t_e
        r = r_est[f].T @ r_true[f]
        t = r_est[f].T @ (centre_true + truth_pose[f, :3] - centre_est - track.translation[f]
                          - r_true[f] @ centre_true) + centre_est
        refs_r.append(r)
        refs_t.append(t)
    u, _, vt = np.linalg.svd(np.sum(refs_r, axis=0))
    r_ref = u @ vt
    t_ref = np.median(refs_t, axis=0)
    t_err, r_err = [], []
    for f in range(len(track)):
        dr = refs_r[f] @ r_ref.T
        r_err.append(abs(rotation_angles(dr)).max())
        moved_a = refs_r[f] @ point + refs_t[f]
        moved_b = r_ref @ point + t_ref
        t_err.append(np.linalg.norm(moved_a - moved_b))
    return np.array(t_err), np.array(r_err)


def test_pose_recovery_on_the_rig(moving):
    attrs = read_corpus_attrs(moving)
    depth = zarr.open_array(str(moving / "depth"), mode="r")
    ref, track = fit_poses(depth, attrs["sessions"], attrs["pixel_mm"], PoseParams(),
                           num_workers=2)
    assert ref is not None and track.valid.all()
    truth = load_ground_truth(moving, attrs)
    assert truth is not None and truth.pose is not None
    assert np.ptp(truth.pose[:, 0]) > 3.0  # the rig's head really moves (mm)
    model = FaceModel(MID, 3)
    t_err, r_err = _relative_errors(track, truth.pose, ref.centre, model.rotation_centre,
                                    ref.centre)
    # at 2 mm per depth pixel with 0.4 mm sensor noise
    assert np.percentile(t_err, 95) < 0.5 and np.percentile(r_err, 95) < 0.2
    assert np.median(t_err) < 0.2
    # the rigid region is found from the data: no mouth in it, forehead and nose in it
    mx, my = model.landmarks["mouth"]
    r, c = model.depth_pixel(mx, my)
    assert not ref.rigid[r - 6:r + 7, c - 10:c + 11].any()
    nr, nc = model.depth_pixel(0.0, -45.0)
    assert ref.rigid[nr - 3:nr + 4, nc - 3:nc + 4].mean() > 0.5


def test_warp_undoes_the_rig_pose():
    """Stabilising a posed rig frame with its true pose gives the rest-pose frame (the rig
    renders poses with scipy, the warp is the compiled kernel)."""
    p = RigParams(depth_noise_mm=0.0, spike_rate=0.0, texture_noise=0.0)
    m = FaceModel(p, 0)
    mouth = (5.0, 50.0, 2.0, 0.0)
    pose = np.array([4.0, -3.0, 2.0, 2.0, -1.5, 1.0])
    rest, t_rest = m.render(mouth, np.zeros(6), np.random.default_rng(0))
    moved, t_moved = m.render(mouth, pose, np.random.default_rng(0))
    a, b = inverse_matrices(rotation_matrix(pose[3:]), pose[:3])
    fallback = np.where(np.isfinite(rest), rest, np.nanmedian(rest)).astype(np.float32)
    d, disp = warp_depth(moved, a, b, m.rotation_centre, (1.0, 1.0), fallback)
    t = warp_texture(t_moved, disp)
    inner = ndimage.binary_erosion(np.isfinite(d) & np.isfinite(rest), iterations=3)
    err = np.abs(d - rest)[inner]
    assert inner.sum() > 15000
    assert np.median(err) < 0.03 and np.percentile(err, 95) < 0.1
    assert np.nanmedian(np.abs(moved - rest)) > 1.0  # the pose moved it a lot
    tin = ndimage.zoom(inner, 512 / 200, order=0)
    assert np.median(np.abs(t - t_rest)[tin]) < 0.005
    assert np.median(np.abs(t_moved - t_rest)[tin]) > 0.01


def test_jump_between_frames_measures_rigid_motion():
    p = RigParams(depth_shape=(100, 100), texture_shape=(64, 64), depth_noise_mm=0.0,
                  spike_rate=0.0)
    m = FaceModel(p, 1)
    mouth = (5.0, 50.0, 2.0, 0.0)
    a, _ = m.render(mouth, np.zeros(6), np.random.default_rng(0))
    b, _ = m.render((12.0, 50.0, 2.0, 0.0), (1.0, 0.0, 0.0, 0, 0, 0), np.random.default_rng(0))
    x, y = pixel_centres(a.shape, field_mm(a.shape, (2.0, 2.0)))
    from vss_core.similarity.pose import PoseReference

    rigid = np.zeros(a.shape, bool)
    rigid[10:45, 25:75] = np.isfinite(a[10:45, 25:75])  # forehead and eyes
    ref = PoseReference(depth=a, rigid=rigid, centre=np.array([0.0, 0.0, 600.0]),
                        pixel_mm=(2.0, 2.0), spread=np.zeros_like(a), noise_mm=0.0,
                        sample=np.zeros(1, np.int64))
    assert abs(rigid_jump_mm(a, b, ref) - 1.0) < 0.1  # 1 mm sideways, whatever the mouth
    assert rigid_jump_mm(a, a, ref) < 0.01


def test_still_head_builds_the_same_metric_as_without_stabilisation(tmp_path):
    path = tmp_path / "still.zarr"
    write_direct_corpus(path, 160, seed=1, params=STILL, sentences_per_session=3,
                        num_workers=2)
    on = build(path, SMALL_BUILD, num_workers=2)
    ref, track = read_pose(open_stage(path, "pose", on.version))
    y_on = open_stage(path, "similarity", on.version)["projections"][:]
    off = build(path, BuildParams(pose=PoseParams(enabled=False), pca=SMALL_BUILD.pca,
                                  transitions=SMALL_BUILD.transitions), num_workers=2)
    assert off.version != on.version
    y_off = open_stage(path, "similarity", off.version)["projections"][:]
    # the poses found are only the fit's noise: the head is found still, no frame is
    # resampled, and the metric is the one made from the frames as captured
    assert ref is not None and ref.motion_ratio < 3.0 and on.figures["pose"]["still"]
    assert not track.translation.any() and not track.rotation.any()
    np.testing.assert_array_equal(y_on, y_off)


class _Blanked(RigFrameSource):
    """A rig session whose frames ``lo:hi`` lost almost all depth (the face out of view)."""

    def __init__(self, *a, blank=(0, 0), **kw):
        super().__init__(*a, **kw)
        self.blank = blank

    def read_frames(self, lo, hi, texture_dtype="float16"):
        d, t = super().read_frames(lo, hi, texture_dtype)
        for f in range(max(lo, self.blank[0]), min(hi, self.blank[1])):
            d[f - lo, 8:] = np.nan
        return d, t


def test_frames_without_a_pose_are_reported_and_never_played(tmp_path):
    from vss_core.corpus.ingest import ingest_session
    from vss_core.corpus.journal import CorpusTransaction
    from vss_core.params import IngestParams

    p = RigParams(depth_shape=(60, 60), texture_shape=(64, 64))
    model = FaceModel(p, 0)
    path = tmp_path / "c.zarr"
    create = {"fps": p.fps, "depth_shape": p.depth_shape, "texture_shape": p.texture_shape,
              "pixel_mm": (200 / 60, 200 / 60), "params": IngestParams()}
    for k in range(2):
        src = _Blanked(_script(p, 0, k, 3), model, f"s{k}", p.fps,
                       blank=(40, 43) if k == 1 else (0, 0))
        with CorpusTransaction(path, create=create) as tx:
            ingest_session(tx, src, num_workers=2)
    rep = build(path, SMALL_BUILD, num_workers=2)
    summary = rep.figures["pose"]
    assert summary["n_invalid"] == 3
    assert summary["invalid"] == [["s1", 40], ["s1", 41], ["s1", 42]]
    report = (path.parent / "c.zarr.report" / "build_report.md").read_text()
    assert "s1:40, s1:41, s1:42" in report
    planner = Planner(path)
    f0 = read_corpus_attrs(path)["sessions"][1]["frame_start"]
    u = planner.units
    touching = (u.start <= f0 + 42) & (u.end >= f0 + 40)
    assert touching.any() and not planner.usable[touching].any()
    assert planner.usable[~touching].all()


def test_rotation_matrices_of_many_poses_equal_one_at_a_time():
    from vss_core.geometry import rotation_matrices, rotation_matrix

    angles = np.random.default_rng(4).uniform(-30, 30, size=(50, 3))
    want = np.stack([rotation_matrix(a) for a in angles])
    np.testing.assert_allclose(rotation_matrices(angles), want, rtol=0, atol=1e-15)
    assert rotation_matrices(np.zeros((0, 3))).shape == (0, 3, 3)


def test_stabiliser_maps_of_many_frames_equal_one_at_a_time():
    """The Stabiliser builds every frame's map at once; each must equal the one-frame
    functions (inverse_matrices, max_shift_mm), and ``moves`` the threshold on them."""
    from vss_core.similarity.warp import Stabiliser, max_shift_mm

    rng = np.random.default_rng(7)
    n = 40
    rot = np.stack([rotation_matrix(a) for a in rng.uniform(-3, 3, size=(n, 3))])
    rot[:5] = np.eye(3)  # still frames
    t = rng.normal(0, 0.5, size=(n, 3))
    t[:5] = 0.0
    centre = np.array([1.0, -2.0, 600.0])
    box = np.array([[x, y, z] for x in (-60, 60) for y in (-80, 80) for z in (560, 640)],
                   dtype=np.float64)
    stab = Stabiliser(rot, t, centre, (1.0, 1.0), np.full((4, 4), 600, np.float32), box, 0.25)
    assert len(stab) == n
    for k in range(n):
        a, b = inverse_matrices(rot[k], t[k])
        np.testing.assert_allclose(stab._map(k)[0], a, rtol=0, atol=1e-15)
        np.testing.assert_allclose(stab._map(k)[1], b, rtol=0, atol=1e-12)
        assert stab.moves[k] == (max_shift_mm(a, b, centre, box) >= 0.25)
    assert not stab.moves[:5].any() and stab.moves[5:].any()
    sub = stab.subset(10, 20)
    assert len(sub) == 10 and (sub.moves == stab.moves[10:20]).all()
    np.testing.assert_array_equal(sub._map(3)[0], stab._map(13)[0])


def _sample_nan_reference(img, r, c):
    """The NaN-aware bilinear sample, written plainly (the kernel's documented rule)."""
    h, w = img.shape
    inside = -0.5 <= r <= h - 0.5 and -0.5 <= c <= w - 0.5
    r, c = min(max(r, 0.0), h - 1.0), min(max(c, 0.0), w - 1.0)
    r0, c0 = min(int(r), max(h - 2, 0)), min(int(c), max(w - 2, 0))
    r1, c1 = min(r0 + 1, h - 1), min(c0 + 1, w - 1)
    fr, fc = r - r0, c - c0
    taps = [(img[r0, c0], (1 - fr) * (1 - fc)), (img[r0, c1], (1 - fr) * fc),
            (img[r1, c0], fr * (1 - fc)), (img[r1, c1], fr * fc)]
    good = [(float(v), wt) for v, wt in taps if np.isfinite(v)]
    wsum = sum(wt for _, wt in good)
    if wsum < 0.5 or not inside:
        return np.nan
    return sum(wt * v for v, wt in good) / wsum


def test_nan_aware_sample_follows_its_rule():
    from vss_core.similarity import warp

    rng = np.random.default_rng(12)
    img = rng.uniform(500, 700, (9, 11)).astype(np.float32)
    img[rng.random(img.shape) < 0.3] = np.nan
    warp.warp_depth(np.zeros((2, 2), np.float32), np.eye(3), np.zeros(3), np.zeros(3),
                    (1.0, 1.0), np.zeros((2, 2), np.float32))  # compiles the module
    for r, c in rng.uniform(-1.5, 11.5, (4000, 2)):
        got, want = warp._sample_nan(img, r, c), _sample_nan_reference(img, r, c)
        assert (np.isnan(got) and np.isnan(want)) or got == want  # same float64 steps


def _posed_textures(n=3, seed=5):
    """Half-float rig textures with their depth maps and stabilising maps."""
    p = RigParams(depth_shape=(60, 60), texture_shape=(96, 80), depth_noise_mm=0.0,
                  spike_rate=0.0)
    m = FaceModel(p, 0)
    rng = np.random.default_rng(seed)
    depth, tex, maps = [], [], []
    for k in range(n):
        pose = rng.uniform(-3, 3, 6)
        d, t = m.render((5.0 + k, 50.0, 2.0, 0.0), pose, np.random.default_rng(k))
        depth.append(d)
        tex.append(t.astype(np.float16))
        maps.append((rotation_matrix(pose[3:]), pose[:3]))
    return m, np.stack(depth).astype(np.float32), np.stack(tex), maps


def test_half_float_textures_warp_as_their_float32_values():
    """float16 textures are read through a table of every bit pattern's value: the
    result equals warping their float32 conversion, bit for bit, in both layouts."""
    from vss_core.similarity.warp import Stabiliser, texture_planes

    m, depth, tex, maps = _posed_textures()
    fallback = np.where(np.isfinite(depth[0]), depth[0], np.nanmedian(depth[0]))
    a, b = inverse_matrices(*maps[1])
    _, disp = warp_depth(depth[1], a, b, m.rotation_centre, (2.0, 2.0), fallback)
    half = warp_texture(tex[1], disp)
    single = warp_texture(tex[1].astype(np.float32), disp)
    assert half.dtype == np.float32 and half.shape == tex[1].shape
    np.testing.assert_array_equal(half.view(np.uint32), single.view(np.uint32))
    planes = np.empty((3, *tex.shape[1:3]), np.float32)
    warp_texture(tex[1], disp, out=planes)
    np.testing.assert_array_equal(planes, np.moveaxis(single, -1, 0))
    np.testing.assert_array_equal(texture_planes(tex),
                                  np.moveaxis(tex, -1, 0).astype(np.float32))
    # a span (frame 0 still, 1 and 2 moved) equals its frames one at a time
    rot = np.stack([np.eye(3)] + [r for r, _ in maps[1:]])
    t = np.stack([np.zeros(3)] + [t for _, t in maps[1:]])
    box = np.array([[x, y, z] for x in (-60, 60) for y in (-80, 80) for z in (560, 640)],
                   dtype=np.float64)
    stab = Stabiliser(rot, t, m.rotation_centre, (2.0, 2.0), fallback, box, 0.25)
    assert stab.moves.tolist() == [False, True, True]
    for texture in (tex, tex.astype(np.float32)):
        d_span, p_span = stab.span(0, depth, texture)
        for k in range(3):
            d_k, t_k = stab.frame(k, depth[k], texture[k])
            np.testing.assert_array_equal(d_span[k], d_k)
            np.testing.assert_array_equal(p_span[:, k], np.moveaxis(t_k, -1, 0))
