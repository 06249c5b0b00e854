"""Tests of head motion, the OpenGL face renderer and MP4 encoding."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vss_core.errors import VSSError
from vss_core.geometry import rotation_matrix
from vss_core.params import RenderParams
from vss_core.render.headmotion import head_motion
from vss_core.render.renderer import (
    FaceRenderer,
    RenderError,
    RenderInputError,
    surface_normals,
)
from vss_core.render.video import VideoError, VideoInputError, encode_mp4, probe_mp4
from vss_core.rig.face import FaceModel
from vss_core.rig.params import RigParams

DEPTH = (200, 200)
TEX = (128, 128)
SIZE = 160  # frame width and height of the shared renderer
BG = round(RenderParams().background * 255)


# -- head motion ------------------------------------------------------------------
def test_head_motion_bounded_and_uses_the_range():
    for seed in range(20):
        for max_deg in (3.0, 0.5):
            a = head_motion(25 * 120, 25.0, seed, max_deg)
            assert a.shape == (3000, 3) and a.dtype == np.float64
            assert np.abs(a).max() <= max_deg
            # not degenerate: over two minutes every axis swings a good part of the range
            assert (np.abs(a).max(axis=0) > 0.4 * max_deg).all()


def test_head_motion_smooth():
    for seed in range(20):
        a = head_motion(25 * 60, 25.0, seed, 3.0)
        step = np.abs(np.diff(a, axis=0))
        assert step.max() < 0.2
        accel = np.abs(np.diff(a, 2, axis=0))
        assert accel.max() < 0.01  # no corners


def test_head_motion_seeded_and_prefix_stable():
    a = head_motion(300, 25.0, 7)
    np.testing.assert_array_equal(a, head_motion(300, 25.0, 7))
    np.testing.assert_array_equal(head_motion(40, 25.0, 7), a[:40])
    assert head_motion(0, 25.0, 7).shape == (0, 3)
    b = head_motion(300, 25.0, 8)
    assert np.abs(a - b).max() > 0.5
    # the same times at another frame rate give the same angles
    np.testing.assert_allclose(head_motion(150, 12.5, 7), a[::2], atol=1e-12)
    np.testing.assert_array_equal(head_motion(50, 25.0, 7, 0.0), 0.0)


@pytest.mark.parametrize("args, exc", [
    ((-1, 25.0, 0), ValueError), ((10, 0.0, 0), ValueError),
    ((10, float("nan"), 0), ValueError), ((10, 25.0, -3), ValueError),
    ((10, 25.0, 0, -1.0), ValueError), ((10, 25.0, 0, float("inf")), ValueError),
    ((2.5, 25.0, 0), TypeError), ((10, 25.0, True), TypeError), ((10, "25", 0), TypeError),
])
def test_head_motion_rejects_bad_arguments(args, exc):
    with pytest.raises(exc):
        head_motion(*args)


# -- parameters -------------------------------------------------------------------
def test_render_params_roundtrip_and_normalised_light():
    p = RenderParams(light_dir=(0, 0, 2))
    assert p.light_dir == (0.0, 0.0, 1.0)
    d = p.to_dict()
    assert d["field_mm"] == [200.0, 200.0]
    assert RenderParams.from_dict(d) == p


@pytest.mark.parametrize("kw", [
    {"width": 481}, {"height": 8}, {"width": True}, {"field_mm": (200.0,)},
    {"field_mm": (0.0, 200.0)}, {"light_dir": (0, 0, 0)}, {"background": 1.5},
    {"fov_deg": 0.0}, {"msaa": 3}, {"mesh_step": 0}, {"head_radius_mm": float("nan")},
    {"normal_smooth_px": -1.0},
])
def test_render_params_reject_bad_values(kw):
    with pytest.raises(ValueError):
        RenderParams(**kw)


# -- helpers ----------------------------------------------------------------------
def _grid(shape=DEPTH, field=(200.0, 200.0)):
    H, W = shape
    y = (np.arange(H) + 0.5) * field[0] / H - field[0] / 2
    x = (np.arange(W) + 0.5) * field[1] / W - field[1] / 2
    return np.meshgrid(x, y)


def _sphere(radius=70.0, near=550.0):
    """Depth (mm) of a sphere facing the camera, NaN outside its disc."""
    x, y = _grid()
    r2 = x**2 + y**2
    d = near + radius - np.sqrt(np.maximum(radius**2 - r2, 0.0))
    return np.where(r2 < radius**2, d, np.nan).astype(np.float32)


def _flat(rgb, shape=TEX):
    return np.broadcast_to(np.asarray(rgb, np.float32), shape + (3,)).copy()


def _face(img):
    """Pixels that are not background."""
    return np.abs(img.astype(int) - BG).max(axis=-1) > 2


def _centroid(mask):
    rows, cols = np.nonzero(mask)
    return rows.mean(), cols.mean()


@pytest.fixture(scope="module")
def renderer():
    with FaceRenderer(DEPTH, TEX, RenderParams(width=SIZE, height=SIZE)) as r:
        yield r


# -- geometry helpers --------------------------------------------------------------
def test_surface_normals_of_a_plane_use_mm_spacing():
    x, y = _grid()
    d = (500.0 + 0.5 * x - 0.25 * y).astype(np.float32)
    d[50:60, 50:60] = np.nan
    n = surface_normals(d, (1.0, 1.0))
    want = np.array([0.5, -0.25, -1.0]) / math.sqrt(0.25 + 0.0625 + 1.0)
    ok = np.isfinite(d)
    np.testing.assert_allclose(n[ok], np.broadcast_to(want, n[ok].shape), atol=1e-5)
    assert np.isfinite(n).all()
    # 2 mm between pixels: the same depth values are half as steep
    n2 = surface_normals(d, (2.0, 2.0))
    want2 = np.array([0.25, -0.125, -1.0]) / math.sqrt(0.0625 + 0.015625 + 1.0)
    np.testing.assert_allclose(n2[ok], np.broadcast_to(want2, n2[ok].shape), atol=1e-5)


def test_rotation_matrix_conventions():
    nose = np.array([0.0, 0.0, -90.0])  # in front of the pivot
    assert (rotation_matrix((10, 0, 0)) @ nose)[0] > 0  # yaw: nose to the right
    assert (rotation_matrix((0, 10, 0)) @ nose)[1] > 0  # pitch: nose down
    right = rotation_matrix((0, 0, 10)) @ np.array([1.0, 0.0, 0.0])
    assert right[1] > 0  # roll: clockwise in a y-down image
    R = rotation_matrix((3, -2, 1))
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)


# -- rendering --------------------------------------------------------------------
def test_sphere_face_centre_lit_and_corners_background(renderer):
    img = renderer.render(_sphere(), _flat(0.5), (0, 0, 0))
    assert img.shape == (SIZE, SIZE, 3) and img.dtype == np.uint8
    c = SIZE // 2
    assert (img[c - 5:c + 5, c - 5:c + 5].astype(int) > BG + 60).all()
    for corner in (img[:10, :10], img[:10, -10:], img[-10:, :10], img[-10:, -10:]):
        assert (corner == BG).all()
    # grey albedo stays grey
    face = img[_face(img)].astype(int)
    assert np.abs(face[:, 0] - face[:, 2]).max() <= 1


def test_light_from_the_upper_left(renderer):
    img = renderer.render(_sphere(), _flat(0.5), (0, 0, 0)).astype(float)
    c, k = SIZE // 2, SIZE // 6

    def at(dr, dc):
        return img[c + dr - 4:c + dr + 4, c + dc - 4:c + dc + 4].mean()

    assert at(-k, -k) > at(k, k) + 10
    assert at(-k, 0) > at(k, 0) + 5  # from above
    assert at(0, -k) > at(0, k) + 5  # from the left


def test_nan_half_is_background(renderer):
    d = _sphere()
    left = d.copy()
    left[:, :100] = np.nan
    img = renderer.render(left, _flat(0.5), (0, 0, 0))
    margin = 4
    assert (img[:, :SIZE // 2 - margin] == BG).all()
    assert _face(img[:, SIZE // 2 + margin:]).sum() > 1000
    top = d.copy()
    top[:100] = np.nan
    img = renderer.render(top, _flat(0.5), (0, 0, 0))
    assert (img[:SIZE // 2 - margin] == BG).all()
    assert _face(img[SIZE // 2 + margin:]).sum() > 1000
    assert (renderer.render(np.full(DEPTH, np.nan, np.float32), _flat(0.5)) == BG).all()


def test_texture_orientation_and_colour(renderer):
    tex = np.zeros(TEX + (3,), np.float32)
    tex[:64, :, 0] = 0.8  # top half red
    tex[64:, :64, 1] = 0.8  # bottom left green
    tex[64:, 64:, 2] = 0.8  # bottom right blue
    img = renderer.render(_sphere(), tex, (0, 0, 0)).astype(int)
    c, k = SIZE // 2, SIZE // 6
    for (r, col), ch in [((c - k, c), 0), ((c + k, c - k), 1), ((c + k, c + k), 2)]:
        px = img[r - 3:r + 3, col - 3:col + 3].reshape(-1, 3)
        others = [i for i in range(3) if i != ch]
        assert (px[:, ch] > 100).all() and (px[:, others] < 10).all(), (r, col, ch)


def test_red_texture_gives_red_face(renderer):
    from scipy import ndimage

    img = renderer.render(_sphere(), _flat((0.9, 0.0, 0.0)), (0, 0, 0)).astype(int)
    face = img[ndimage.binary_erosion(_face(img), iterations=2)]  # not the blended rim
    assert face.shape[0] > 2000
    assert (face[:, 0] > face[:, 1] + 50).mean() > 0.99
    assert (face[:, 1:] == 0).all()


def test_rotation_moves_the_face(renderer):
    d = _sphere()
    tex = _flat(0.5)
    r0, c0 = _centroid(_face(renderer.render(d, tex, (0, 0, 0))))
    r1, c1 = _centroid(_face(renderer.render(d, tex, (3, 0, 0))))
    r2, c2 = _centroid(_face(renderer.render(d, tex, (0, 3, 0))))
    # the pivot is 90 mm behind the median depth (570 mm), 40 mm behind the sphere's
    # centre: its outline moves 40 mm x sin(3 deg) = 2.1 mm at 620 mm, 1.3 px of 160
    assert 0.9 < c1 - c0 < 1.8 and abs(r1 - r0) < 0.3
    assert 0.9 < r2 - r0 < 1.8 and abs(c2 - c0) < 0.3
    # the rotation centre: further behind, the same angle moves the face more
    r_far, c_far = _centroid(_face(renderer.render(d, tex, (3, 0, 0),
                                                    pivot_depth_mm=float(np.nanmedian(d)) + 90)))
    assert c_far - c0 > 1.5 * (c1 - c0)


def test_rig_frame_is_a_face_and_deterministic(renderer):
    prm = RigParams(texture_shape=TEX)
    depth, tex = FaceModel(prm, 3).render([12, 50, 2, 0], [0] * 6,
                                          np.random.default_rng(0))
    img = renderer.render(depth, tex.astype(np.float16), (1.0, -0.5, 0.5))
    face = _face(img)
    assert 0.25 < face.mean() < 0.75
    assert face[SIZE // 2 - 10:SIZE // 2 + 10, SIZE // 2 - 10:SIZE // 2 + 10].all()
    assert (img[:5, :5] == BG).all()
    skin = img[face].astype(int)
    assert np.median(skin[:, 0]) > np.median(skin[:, 2])  # skin is reddish
    np.testing.assert_array_equal(img, renderer.render(depth, tex.astype(np.float16),
                                                       (1.0, -0.5, 0.5)))
    img32 = renderer.render(depth, tex, (1.0, -0.5, 0.5))
    assert np.abs(img32.astype(int) - img).max() <= 2


def test_default_size_and_mesh_steps_agree():
    d, tex = _sphere(), _flat(0.5)
    imgs = []
    for step in (1, 2):
        with FaceRenderer(DEPTH, TEX, RenderParams(mesh_step=step)) as r:
            imgs.append(r.render(d, tex, (2, 1, 0)).astype(int))
    assert imgs[0].shape == (480, 480, 3)
    diff = np.abs(imgs[0] - imgs[1])
    assert diff.mean() < 0.2 and np.percentile(diff, 99.5) <= 3


def test_two_renderers_and_another_thread(renderer):
    import threading

    d, tex = _sphere(), _flat(0.5)
    ref = renderer.render(d, tex, (1, 0, 0))
    with FaceRenderer(DEPTH, TEX, RenderParams(width=64, height=64)) as other:
        small = other.render(d, tex, (1, 0, 0))  # the newer context is current now
        np.testing.assert_array_equal(renderer.render(d, tex, (1, 0, 0)), ref)
        np.testing.assert_array_equal(other.render(d, tex, (1, 0, 0)), small)
    got = {}
    th = threading.Thread(target=lambda: got.setdefault("img", renderer.render(d, tex, (1, 0, 0))))
    th.start()
    th.join()
    np.testing.assert_array_equal(got["img"], ref)


def test_render_rejects_bad_input(renderer):
    d, tex = _sphere(), _flat(0.5)
    with pytest.raises(RenderInputError):
        renderer.render(d[:100], tex)
    with pytest.raises(RenderInputError):
        renderer.render(np.full(DEPTH, 500, np.int32), tex)
    with pytest.raises(RenderInputError):
        renderer.render(d, tex[:, :, :2])
    with pytest.raises(RenderInputError):
        renderer.render(d, tex, (1.0, 2.0))
    with pytest.raises(RenderInputError):
        renderer.render(d, tex, (np.nan, 0, 0))
    with pytest.raises(RenderInputError):
        renderer.render(d, tex, pivot_depth_mm=float("inf"))
    with pytest.raises(ValueError):  # RenderInputError is a ValueError too
        FaceRenderer((1, 200), TEX)


def test_closed_renderer_and_missing_egl(monkeypatch):
    r = FaceRenderer((20, 20), (16, 16), RenderParams(width=32, height=32))
    with r:
        assert not r.closed
    assert r.closed
    with pytest.raises(RenderError):
        r.render(np.full((20, 20), 500, np.float32), _flat(0.5, (16, 16)))
    r.close()  # idempotent
    import moderngl

    def no_egl(*args, **kwargs):
        raise Exception("eglGetDisplay failed")

    monkeypatch.setattr(moderngl, "create_standalone_context", no_egl)
    with pytest.raises(RenderError, match="libegl-mesa0") as info:
        FaceRenderer((20, 20), (16, 16))
    assert isinstance(info.value, VSSError) and isinstance(info.value, RuntimeError)


# -- video ------------------------------------------------------------------------
def _frames(n, w=96, h=64):
    out = []
    for k in range(n):
        f = np.zeros((h, w, 3), np.uint8)
        f[..., 0] = 200
        f[10:30, 5 + 2 * k:25 + 2 * k] = (0, 0, 255)  # a moving blue square
        out.append(f)
    return out


@pytest.fixture(scope="module")
def wav(tmp_path_factory):
    from scipy.io import wavfile

    path = tmp_path_factory.mktemp("audio") / "tone.wav"
    sr = 16000
    t = np.arange(sr) / sr
    wavfile.write(path, sr, (0.3 * np.sin(2 * np.pi * 440 * t) * 32767).astype(np.int16))
    return path


def test_encode_mp4_with_and_without_audio(tmp_path, wav):
    out = encode_mp4(iter(_frames(20)), tmp_path / "a.mp4", 25.0, audio=wav)
    assert out == tmp_path / "a.mp4"
    info = probe_mp4(out)
    assert info["n_frames"] == 20 and info["has_audio"] and info["audio_codec"] == "aac"
    assert info["fps"] == 25.0 and (info["width"], info["height"]) == (96, 64)
    assert info["video_codec"] == "h264"
    assert info["duration"] == pytest.approx(1.0, abs=0.1)  # the 1 s of audio
    info = probe_mp4(encode_mp4(_frames(20), tmp_path / "b.mp4", 25.0))
    assert info["n_frames"] == 20 and not info["has_audio"] and info["audio_codec"] is None
    assert info["duration"] == pytest.approx(0.8, abs=0.05)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.mp4", "b.mp4"]  # no temp files


def test_encode_mp4_keeps_rgb_order(tmp_path):
    import imageio_ffmpeg

    path = encode_mp4(_frames(3), tmp_path / "c.mp4", 10.0)
    gen = imageio_ffmpeg.read_frames(str(path))
    meta = next(gen)
    w, h = meta["size"]
    first = np.frombuffer(next(gen), np.uint8).reshape(h, w, 3).astype(int)
    gen.close()
    red = first[40:60, 40:90].reshape(-1, 3).mean(axis=0)
    assert red[0] > 180 and red[1] < 20 and red[2] < 20
    blue = first[14:26, 9:21].reshape(-1, 3).mean(axis=0)
    assert blue[2] > 200 and blue[0] < 40


def test_encode_mp4_errors_leave_the_target_alone(tmp_path, wav):
    target = tmp_path / "d.mp4"
    target.write_bytes(b"old")
    bad = _frames(5)
    bad[3] = bad[3][:, :-2]
    with pytest.raises(VideoInputError, match="frame 3"):
        encode_mp4(bad, target, 25.0)
    with pytest.raises(VideoError, match="d.mp4"):
        encode_mp4(_frames(5), target, 25.0, preset="no-such-preset")
    with pytest.raises(VideoInputError):
        encode_mp4([], target, 25.0)
    with pytest.raises(VideoInputError):
        encode_mp4([np.zeros((63, 96, 3), np.uint8)], target, 25.0)  # odd height
    with pytest.raises(VideoInputError):
        encode_mp4(_frames(2), target, 25.0, audio=tmp_path / "missing.wav")
    with pytest.raises(VideoInputError):
        encode_mp4(_frames(2), target, 0.0)
    assert target.read_bytes() == b"old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d.mp4"]
    with pytest.raises(VideoInputError):
        probe_mp4(tmp_path / "nothing.mp4")
    with pytest.raises(VideoError):
        probe_mp4(target)  # not a video


def test_a_stabilising_surface_map_draws_the_rest_pose(renderer):
    """A posed rig frame drawn with its stabilising map (the mesh moved, nothing
    resampled) looks like the rest-pose frame, under a head motion too; unmapped, it
    does not.  Composition is checked against moving the rest frame by both motions."""
    from vss_core.similarity.warp import inverse_matrices

    prm = RigParams(texture_shape=TEX, depth_noise_mm=0.0, spike_rate=0.0, texture_noise=0.0)
    m = FaceModel(prm, 0)
    mouth = (5.0, 50.0, 2.0, 0.0)
    pose = np.array([4.0, -3.0, 2.0, 2.0, -1.5, 1.0])  # mm, then degrees
    rest, t_rest = m.render(mouth, np.zeros(6), np.random.default_rng(0))
    moved, t_moved = m.render(mouth, pose, np.random.default_rng(0))
    a, b = inverse_matrices(rotation_matrix(pose[3:]), pose[:3])
    smap = (a, b, m.rotation_centre)
    pivot = float(np.nanmedian(rest))
    for angles, shift in (((0.0, 0.0, 0.0), (0.0, 0.0, 0.0)), ((2.0, -1.0, 1.5), (1.0, 2.0, 0.0))):
        want = renderer.render(rest, t_rest, angles, pivot_depth_mm=pivot,
                               translation_mm=shift).astype(int)
        got = renderer.render(moved, t_moved, angles, pivot_depth_mm=pivot,
                              translation_mm=shift, surface_map=smap).astype(int)
        raw = renderer.render(moved, t_moved, angles, pivot_depth_mm=pivot,
                              translation_mm=shift).astype(int)
        both = _face(want) & _face(got)
        assert both.mean() > 0.25
        assert (_face(want) ^ _face(got)).mean() < 0.01  # the same silhouette
        assert np.median(np.abs(got - want)[both]) <= 2
        assert np.mean(np.abs(got - want)) < 0.2 * np.mean(np.abs(raw - want))
    # identity map: the same picture as no map
    ident = (np.eye(3), np.zeros(3), m.rotation_centre)
    np.testing.assert_array_equal(renderer.render(moved, t_moved, (1, 0, 0), surface_map=ident),
                                  renderer.render(moved, t_moved, (1, 0, 0)))
    for bad in ((np.eye(2), np.zeros(3), np.zeros(3)), (np.eye(3), [np.nan, 0, 0], np.zeros(3)),
                "map"):
        with pytest.raises(RenderInputError, match="surface_map"):
            renderer.render(moved, t_moved, surface_map=bad)


def test_a_surface_prepared_in_another_thread_draws_the_same(renderer):
    from concurrent.futures import ThreadPoolExecutor

    prm = RigParams(texture_shape=TEX)
    depth, tex = FaceModel(prm, 2).render([8, 40, 2, 0], [0.5, 0, 0, 1, 0, 0],
                                          np.random.default_rng(1))
    with ThreadPoolExecutor(1) as pool:
        ready = pool.submit(renderer.prepare, depth).result()
    np.testing.assert_array_equal(renderer.render(depth, tex, (1, 2, 0), prepared=ready),
                                  renderer.render(depth, tex, (1, 2, 0)))
    assert ready.quads.size > 0 and ready.surface.shape == DEPTH + (4,)
    with pytest.raises(RenderInputError, match="FaceRenderer.prepare: depth is"):
        renderer.prepare(depth[:10])
    with pytest.raises(RenderInputError, match="prepared is str"):
        renderer.render(depth, tex, prepared="surface")


def test_the_renderer_filters_equal_scipy_ndimage():
    """The renderer's own separable filters (it imports no scipy) against scipy.ndimage's
    gaussian_filter and uniform_filter ("reflect" edges), on maps large and tiny."""
    from scipy import ndimage

    from vss_core.render.renderer import _box_weights, _correlate, _gaussian_weights

    rng = np.random.default_rng(0)
    for shape in ((200, 200), (7, 5), (3, 3), (1, 4)):
        x = (rng.random(shape) * 600).astype(np.float32)
        for sigma in (0.5, 1.0, 2.0):
            got = _correlate(x, _gaussian_weights(sigma, 2.0))
            np.testing.assert_array_equal(got, ndimage.gaussian_filter(x, sigma, truncate=2.0))
        for size in (3, 7):
            want = ndimage.uniform_filter(x, size)
            assert got.dtype == want.dtype == np.float32
            np.testing.assert_allclose(_correlate(x, _box_weights(size)), want, rtol=2e-7,
                                       atol=0)

