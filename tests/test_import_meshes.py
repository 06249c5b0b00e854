"""``vss import-meshes`` (issue 25): the rig's face exported as mesh sequences at 60 fps,
imported at 25 fps, compared with the rig's own frames; every bad mesh refused with its
file and value, nothing left behind."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from scipy import ndimage
from typer.testing import CliRunner

from vss_core.capture.meshimport import MeshImportParams, import_meshes, retime, rigid_fit
from vss_core.capture.session import open_session
from vss_core.errors import CaptureFormatError, MeshFormatError
from vss_core.rig.face import FaceModel
from vss_core.rig.meshes import write_mesh_registered, write_mesh_scans
from vss_core.rig.params import RigParams
from vss_core.rig.session import make_session

RIG = RigParams(depth_shape=(40, 40), texture_shape=(64, 64), fps=60.0, depth_noise_mm=0.0,
                spike_rate=0.0, texture_noise=0.0)
KEEP = MeshImportParams(depth_shape=(40, 40), texture_shape=(64, 64), placement="keep")
N_SOURCE = 60  # 1 s at 60 fps -> 25 frames at 25 fps


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    """The rig's session 0 (seed 2) exported three ways, first second only."""
    root = tmp_path_factory.mktemp("meshes")
    model = FaceModel(RIG, 2)
    script = make_session(RIG, 5, 1)
    write_mesh_scans(root / "scans", script, model, n_frames=N_SOURCE)
    write_mesh_registered(root / "registered", script, model, n_frames=N_SOURCE)
    write_mesh_registered(root / "untextured", script, model, n_frames=N_SOURCE,
                          textures=False, template_format="ply")
    return root, script, model


def _face(rig_depth, depth):
    """Depth pixels inside the face (valid in both, their 3x3 neighbourhood too) and the
    texture pixels over them."""
    inner = ndimage.binary_erosion(np.isfinite(rig_depth) & np.isfinite(depth), np.ones((3, 3)))
    H, TH = rig_depth.shape[0], RIG.texture_shape[0]
    idx = np.floor((np.arange(TH) + 0.5) * H / TH).astype(int)
    return inner, inner[idx][:, idx]


def _compare(out, script, model):
    """Median depth error (mm) and texture PSNR (dB) inside the face at the instants the
    25 fps session shares with the 60 fps meshes (every 0.2 s)."""
    s = open_session(out)
    depth, tex = s.read_frames(0, s.n_frames, "float32")
    errs, psnr = [], []
    for k in range(0, s.n_frames, 5):
        n = k * 12 // 5
        rd, rt = next(script.frames(n, n + 1, model))
        inner, tin = _face(rd, depth[k])
        errs.append(float(np.median(np.abs(rd - depth[k])[inner])))
        psnr.append(float(10 * np.log10(1.0 / np.mean((rt[tin] - tex[k][tin]) ** 2))))
        assert inner.sum() > 0.5 * np.isfinite(rd).sum()
    return max(errs), min(psnr)


def test_per_frame_obj_scans_round_trip(rig, tmp_path):
    root, script, model = rig
    rep = import_meshes(root / "scans", tmp_path / "s", params=KEEP, num_workers=2)
    assert (rep.kind, rep.n_source, rep.n_frames, rep.units, rep.textured) == \
        ("scans", 60, 25, "mm", True)
    err, psnr = _compare(tmp_path / "s", script, model)
    assert err <= 0.5 and psnr >= 30.0, (err, psnr)
    meta = json.loads((tmp_path / "s" / "session.json").read_text())
    assert meta["fps"] == 25.0 and meta["texture"] == "captured"
    assert meta["imported_from"]["fps"] == 60.0
    # labels and audio keep their times: copied as they are
    for name in ("phones.TextGrid", "audio.wav"):
        assert (tmp_path / "s" / name).read_bytes() == (root / "scans" / name).read_bytes()
    assert not list(tmp_path.glob(".*tmp*"))


def test_scans_parsed_in_worker_processes_give_the_same_session(small_scans, tmp_path):
    from conftest import tree_digest

    import_meshes(small_scans, tmp_path / "threads", params=KEEP, num_workers=2,
                  processes=False)
    import_meshes(small_scans, tmp_path / "procs", params=KEEP, num_workers=2, processes=True)
    a, b = tree_digest(tmp_path / "threads"), tree_digest(tmp_path / "procs")
    a.pop("session.json"), b.pop("session.json")
    assert a == b and len(a) == 2 * 5 + 2  # 5 frames of depth and texture, labels, audio


def test_template_and_vertex_array_round_trip(rig, tmp_path):
    root, script, model = rig
    rep = import_meshes(root / "registered", tmp_path / "r", params=KEEP, num_workers=2)
    assert (rep.kind, rep.n_frames, rep.units, rep.textured) == ("registered", 25, "m", True)
    err, psnr = _compare(tmp_path / "r", script, model)
    assert err <= 0.5 and psnr >= 30.0, (err, psnr)


def test_registered_frames_are_interpolated_scans_take_the_nearest():
    lo, hi, w, near = retime(60, 60.0, 25.0, "registered")
    assert len(lo) == 25
    np.testing.assert_allclose(lo + w, np.arange(25) * 2.4, atol=1e-12)
    assert (near == np.floor(np.arange(25) * 2.4 + 0.5)).all()
    lo, hi, w, near = retime(60, 60.0, 25.0, "scans")
    assert (lo == hi).all() and (w == 0).all() and (lo == near).all()
    lo, hi, w, _ = retime(5, 10.0, 25.0, "registered")  # upsampling: 0.4 s -> 11 frames
    assert len(lo) == 11 and w[1] == pytest.approx(0.4) and hi[-1] == 4


def test_interpolated_frame_lies_between_its_neighbours(rig, tmp_path):
    """Output frame 1 (t = 0.04 s) of the registered import is source frame 2.4: the
    vertices 0.6 * frame 2 + 0.4 * frame 3, rendered."""
    root, _, _ = rig
    v = np.load(root / "registered" / "vertices.npy").astype(np.float64)
    mix = tmp_path / "mix"
    shutil.copytree(root / "registered", mix)
    np.save(mix / "vertices.npy", np.repeat((0.6 * v[2] + 0.4 * v[3])[None], len(v), axis=0)
            .astype(np.float32))
    import_meshes(root / "registered", tmp_path / "all", params=KEEP)
    import_meshes(mix, tmp_path / "mix-out", params=KEEP)
    d1 = open_session(tmp_path / "all").read_frames(1, 2, "float32")[0][0]
    d2 = open_session(tmp_path / "mix-out").read_frames(0, 1, "float32")[0][0]
    both = np.isfinite(d1) & np.isfinite(d2)
    assert both.sum() > 500
    assert np.max(np.abs(d1 - d2)[both]) < 1e-3
    d3 = open_session(tmp_path / "all").read_frames(0, 1, "float32")[0][0]
    assert np.max(np.abs(d3 - d2)[both & np.isfinite(d3)]) > 0.01  # frame 0 is another


def test_default_placement_centres_the_first_frame(rig, tmp_path):
    root, _, _ = rig
    params = MeshImportParams(depth_shape=(40, 40), texture_shape=(64, 64), depth_mm=600.0)
    rep = import_meshes(root / "scans", tmp_path / "c", params=params)
    d = open_session(tmp_path / "c").read_frames(0, 1, "float32")[0][0]
    assert np.nanmin(d) == pytest.approx(600.0, abs=1.0)  # the nearest point (nose tip)
    rows, cols = np.nonzero(np.isfinite(d))
    px = 200.0 / 40
    assert abs((rows.min() + rows.max() + 1) / 2 - 20) * px <= px  # centred on the axis
    assert abs((cols.min() + cols.max() + 1) / 2 - 20) * px <= px
    assert rep.transform["rotation"] == np.eye(3).tolist()


def test_first_frame_fitted_to_a_template(rig, tmp_path):
    """The same registered sequence turned by 8 degrees and moved: fitted to the
    template it comes out as the unturned one does."""
    from vss_core.geometry import rotation_matrix

    root, _, _ = rig
    turned = tmp_path / "turned"
    shutil.copytree(root / "registered", turned)
    v = np.load(turned / "vertices.npy").astype(np.float64)
    rot = rotation_matrix(np.array([8.0, -3.0, 2.0]))
    np.save(turned / "vertices.npy", (v @ rot.T + [0.01, -0.02, 0.005]).astype(np.float32))
    tpl = root / "registered" / "template.obj"
    import_meshes(root / "registered", tmp_path / "a", template=tpl, params=KEEP)
    rep = import_meshes(turned, tmp_path / "b", template=tpl, params=KEEP)
    assert rep.transform["fit_rms_mm"] < 1.0
    da = open_session(tmp_path / "a").read_frames(0, 25, "float32")[0]
    db = open_session(tmp_path / "b").read_frames(0, 25, "float32")[0]
    both = np.isfinite(da) & np.isfinite(db)
    assert np.median(np.abs(da - db)[both]) < 0.05


def test_scans_fitted_to_a_template_by_icp(rig, tmp_path):
    """Per-frame scans (their own topology) fitted to the rest-pose template by ICP come
    out where the registered sequence fitted to it (corresponding vertices) does."""
    root, _, _ = rig
    tpl = root / "registered" / "template.obj"  # metres; the scans are mm
    params = MeshImportParams(depth_shape=(40, 40), texture_shape=(64, 64), placement="keep",
                              units="mm")
    import_meshes(root / "registered", tmp_path / "reg", template=tpl, params=KEEP)
    mm = tmp_path / "tpl-mm"  # a template is read in the meshes' units
    mm.mkdir()
    import trimesh
    t = trimesh.load(tpl, force="mesh", process=False)
    trimesh.Trimesh(t.vertices * 1000.0, t.faces, process=False).export(mm / "template.ply")
    rep = import_meshes(root / "scans", tmp_path / "scans", template=mm / "template.ply",
                        params=params)
    assert rep.transform["fit_rms_mm"] < 0.5  # point to plane
    da = open_session(tmp_path / "reg").read_frames(0, 25, "float32")[0]
    db = open_session(tmp_path / "scans").read_frames(0, 25, "float32")[0]
    both = np.isfinite(da) & np.isfinite(db)
    assert np.median(np.abs(da - db)[both]) < 0.3


def test_ply_scans_with_vertex_colours(small_scans, tmp_path):
    """PLY scans coloured per vertex: at a vertex the texture is its colour (linear)."""
    import trimesh
    from PIL import Image

    from vss_core.render.meshcam import srgb_to_linear

    src = tmp_path / "ply"
    shutil.copytree(small_scans, src)
    colours = {}
    for p in sorted(src.glob("frame_*.obj")):
        m = trimesh.load(p, force="mesh", process=False)
        img = np.asarray(Image.open(p.with_suffix(".png")).convert("RGB"))
        h, w = img.shape[:2]
        uv = np.asarray(m.visual.uv)
        rc = (np.clip(((1 - uv[:, 1]) * h).astype(int), 0, h - 1),
              np.clip((uv[:, 0] * w).astype(int), 0, w - 1))
        c = img[rc]
        colours[p.stem] = (np.asarray(m.vertices), srgb_to_linear(c[None])[0])
        trimesh.Trimesh(m.vertices, m.faces, vertex_colors=np.c_[c, np.full(len(c), 255)],
                        process=False).export(p.with_suffix(".ply"))
        for ext in (".obj", ".mtl", ".png"):
            p.with_suffix(ext).unlink()
    params = MeshImportParams(depth_shape=(40, 40), texture_shape=(40, 40), placement="keep")
    rep = import_meshes(src, tmp_path / "out", params=params)
    assert rep.textured
    t = open_session(tmp_path / "out").read_frames(0, 1, "float32")[1][0]
    v, c = colours["frame_00000"]
    col = ((v[:, 0] + 100) / 5).astype(int)  # vertices sit on the pixel centres
    row = ((100 - v[:, 1]) / 5).astype(int)  # mesh y is up
    np.testing.assert_allclose(t[row, col], c, atol=2e-3)


def test_rigid_fit_recovers_a_motion():
    from vss_core.geometry import rotation_matrix
    rng = np.random.default_rng(0)
    p = rng.normal(size=(300, 3)) * 50
    rot = rotation_matrix(np.array([5.0, 2.0, -7.0]))
    q = p @ rot.T + [3.0, -1.0, 20.0]
    q[:40] += rng.normal(size=(40, 3)) * 15  # a moving jaw: trimmed away
    r, t, rms = rigid_fit(p, q)
    np.testing.assert_allclose(r, rot, atol=1e-6)
    np.testing.assert_allclose(t, [3.0, -1.0, 20.0], atol=1e-4)


def test_untextured_meshes_get_shaded_texture_and_the_flag(rig, tmp_path):
    root, _, _ = rig
    rep = import_meshes(root / "untextured", tmp_path / "u", params=KEEP)
    assert not rep.textured
    s = open_session(tmp_path / "u")
    assert s.texture_shaded and s.record()["texture"] == "shaded"
    d, t = s.read_frames(0, 1, "float32")
    _, tin = _face(d[0], d[0])
    grey = t[0][tin]
    assert np.allclose(grey[:, 0], grey[:, 1]) and np.allclose(grey[:, 1], grey[:, 2])
    assert 0.15 < grey.min() and grey.max() <= 0.75 + 1e-6 and grey.std() > 0.01  # shading


def test_build_weighs_shaded_texture_zero():
    from vss_core.build import BuildReport, _texture_weight
    from vss_core.params import BuildParams

    attrs = {"sessions": [{"name": "a"}, {"name": "b", "texture": "shaded"}]}
    rep = BuildReport(corpus="c")
    p = _texture_weight(BuildParams(), attrs, rep)
    assert p.pca.texture_weight == 0.0 and p.pca.depth_weight == 1.0
    assert "texture weighed 0" in rep.figures["texture"]["note"]
    assert _texture_weight(BuildParams(), {"sessions": [{"name": "a"}]}, rep) == BuildParams()


def test_imported_session_ingests_builds_and_synthesises(tmp_path):
    from vss_core.build import build
    from vss_core.capture.labels import read_labels
    from vss_core.corpus.ingest import ingest
    from vss_core.params import BuildParams, PCAParams, TransitionParams, WaveletParams
    from vss_core.synthesis.output import synthesize

    model = FaceModel(RIG, 7)
    caps = tmp_path / "captures"
    for k in range(2):
        script = make_session(RIG, 20 + k, 2)
        write_mesh_scans(tmp_path / f"m{k}", script, model)
        import_meshes(tmp_path / f"m{k}", caps / f"mesh-{k}", params=KEEP, num_workers=2)
    corpus = tmp_path / "corpus.zarr"
    rep = ingest(caps, corpus, num_workers=2)
    assert rep.added == ["mesh-0", "mesh-1"]
    build(corpus, BuildParams(wavelet=WaveletParams(texture_levels=4),
                              pca=PCAParams(n_components=6),
                              transitions=TransitionParams(block=256)), num_workers=2)
    target = read_labels(caps / "mesh-1" / "phones.TextGrid", "arpabet")
    res = synthesize(corpus, target, tmp_path / "out", preview=False,
                     exclude_sessions=("mesh-1",))
    rows = (tmp_path / "out" / "manifest.csv").read_text().splitlines()[1:]
    assert len(rows) > 20 and {r.split(",")[2] for r in rows} == {"mesh-0"}
    assert len(list((tmp_path / "out" / "frames").glob("*.exr"))) == len(rows)
    assert res is not None


def test_cli_import_meshes(rig, tmp_path):
    from vss_core.cli import app

    root, _, _ = rig
    res = CliRunner().invoke(app, ["import-meshes", str(root / "untextured"),
                                   str(tmp_path / "u"), "--depth-size", "40",
                                   "--texture-size", "64", "--workers", "2"])
    assert res.exit_code == 0, res.output
    assert "imported 60 registered mesh frames at 60 fps (m) as 25 frames at 25 fps" in \
        res.output
    assert "'vss build' weighs texture at 0" in res.output
    res = CliRunner().invoke(app, ["import-meshes", str(root / "untextured"),
                                   str(tmp_path / "u")])
    assert res.exit_code == 1 and "exists already" in res.output


# -- bad meshes ------------------------------------------------------------------------

def _bad_missing_mesh(src):
    return {"template": src / "nowhere.obj"}, "nowhere.obj: mesh file not found"


def _bad_unreadable(src):
    (src / "frame_00005.obj").write_bytes(b"\x00\x01garbage\xff" * 10)  # read for t = 0.08 s
    return {}, "frame_00005.obj: "


def _bad_missing_texture(src):
    (src / "frame_00002.png").unlink()  # the nearest frame to t = 0.04 s
    return {}, ("frame_00002.obj: the texture image "
                f"{src / 'frame_00002.png'} named by frame_00002.mtl (map_Kd "
                "frame_00002.png) is not there")


def _bad_nan_vertex_obj(src):
    p = src / "frame_00010.obj"
    lines = p.read_text().splitlines()
    i = next(k for k, line in enumerate(lines) if line.startswith("v "))
    lines[i + 7] = "v nan 1.0 2.0"
    p.write_text("\n".join(lines) + "\n")
    return {}, "frame_00010.obj: 1 vertex(s) not finite, the first is vertex 7 = [nan, 1.0, 2.0]"


def _bad_no_fps(src):
    meta = json.loads((src / "session.json").read_text())
    meta.pop("fps")
    (src / "session.json").write_text(json.dumps(meta))
    return {}, "no frame rate: neither --fps nor"


def _bad_no_faces(src):
    import trimesh
    v = trimesh.load(src / "frame_00000.obj", force="mesh", process=False).vertices
    for p in src.glob("frame_*"):
        p.unlink()
    trimesh.PointCloud(v).export(src / "frame_00000.ply")
    trimesh.PointCloud(v).export(src / "frame_00001.ply")
    return {}, "frame_00000.ply: mesh has no faces"


def _bad_vertex_count_changes(src):
    # per-frame PLY files declared registered (one topology), but every scan has its own
    import trimesh
    for p in sorted(src.glob("frame_*.obj")):
        m = trimesh.load(p, force="mesh", process=False)
        trimesh.Trimesh(m.vertices, m.faces, process=False).export(p.with_suffix(".ply"))
    for p in list(src.glob("frame_*.obj")) + list(src.glob("frame_*.mtl")) + \
            list(src.glob("frame_*.png")):
        p.unlink()
    return {"registered": True}, ("vertices, but the registered sequence's first frame "
                                  "frame_00000.ply has")


def _bad_gap(src):
    (src / "frame_00005.obj").unlink()
    return {}, "gap in the mesh numbering: frame_00004.obj is followed by frame_00006.obj"


def _bad_off_field(src):
    # a scan in a world frame 0.5 m to the side, imported with --keep-position
    for p in src.glob("frame_*.obj"):
        lines = [f"v {float(x) + 500.0:.5f} {y} {z}" if line.startswith("v ") else line
                 for line in p.read_text().splitlines()
                 for x, y, z in [line.split()[1:4] if line.startswith("v ") else (0, 0, 0)]]
        p.write_text("\n".join(lines) + "\n")
    return {}, "output frame 0 shows no surface: the mesh lies outside the 200 x 200 mm field"


def _bad_no_labels(src):
    (src / "phones.TextGrid").unlink()
    return {}, "no phone labels; expected phones.TextGrid or phones.lab"


SCAN_CASES = {f.__name__.removeprefix("_bad_"): f for f in [
    _bad_missing_mesh, _bad_unreadable, _bad_missing_texture, _bad_nan_vertex_obj, _bad_no_fps,
    _bad_no_faces, _bad_vertex_count_changes, _bad_gap, _bad_off_field, _bad_no_labels]}


@pytest.fixture(scope="module")
def small_scans(tmp_path_factory):
    """12 frames (0.2 s) of per-frame scans."""
    root = tmp_path_factory.mktemp("bad")
    write_mesh_scans(root / "scans", make_session(RIG, 9, 1), FaceModel(RIG, 3), n_frames=12)
    return root / "scans"


@pytest.mark.parametrize("case", sorted(SCAN_CASES))
def test_bad_scans_are_refused_naming_file_and_value(small_scans, tmp_path, case):
    src = tmp_path / "src"
    shutil.copytree(small_scans, src)
    kw, expected = SCAN_CASES[case](src)
    kw = {"params": KEEP} | kw
    out = tmp_path / "out"
    with pytest.raises(CaptureFormatError) as info:
        import_meshes(src, out, **kw)
    assert expected in str(info.value), str(info.value)
    assert not out.exists() and [p.name for p in tmp_path.iterdir()] == ["src"]


def _skipped_frame(n_source: int, kind: str) -> int:
    """A source frame that 25 fps retiming of a 60 fps sequence does not read, worked out
    from the retiming rule itself: scans read the nearest frame; registered meshes the
    frame before each instant and, when the instant falls between two, the one after."""
    lo, hi, w, near = retime(n_source, 60.0, 25.0, kind)
    read = set(near.tolist()) if kind == "scans" else \
        set(lo.tolist()) | set(hi[w > 0].tolist())
    unread = sorted(set(range(n_source)) - read)
    assert unread
    return unread[len(unread) // 2]


def _skip_unreadable(src, n):
    (src / f"frame_{n:05d}.obj").write_bytes(b"\x00\x01garbage\xff" * 10)
    return f"frame_{n:05d}.obj: "


def _skip_nan(src, n):
    p = src / f"frame_{n:05d}.obj"
    lines = p.read_text().splitlines()
    i = next(k for k, line in enumerate(lines) if line.startswith("v "))
    lines[i + 3] = "v 1.0 inf 2.0"
    p.write_text("\n".join(lines) + "\n")
    return f"frame_{n:05d}.obj: 1 vertex(s) not finite, the first is vertex 3 = [1.0, inf, 2.0]"


def _skip_texture(src, n):
    (src / f"frame_{n:05d}.png").unlink()
    return f"frame_{n:05d}.obj: the texture image"


@pytest.mark.parametrize("damage", [_skip_unreadable, _skip_nan, _skip_texture],
                         ids=["unreadable", "nan", "texture-missing"])
def test_damage_in_a_frame_that_retiming_skips_is_refused(small_scans, tmp_path, damage):
    """Scans at 60 fps imported at 25 fps use 5 of 12 files; a damaged unused one is
    refused by name as a used one is (and nothing is written), unless the import is
    told to read only what it uses."""
    n = _skipped_frame(12, "scans")
    src = tmp_path / "src"
    shutil.copytree(small_scans, src)
    expected = damage(src, n)
    with pytest.raises(CaptureFormatError) as info:
        import_meshes(src, tmp_path / "out", params=KEEP)
    assert expected in str(info.value), str(info.value)
    assert [p.name for p in tmp_path.iterdir()] == ["src"]
    rep = import_meshes(src, tmp_path / "out", params=KEEP, check_unused=False)
    assert rep.n_frames == 5 and rep.n_unused == 7 and not rep.unused_checked


def test_clean_scans_report_their_unused_frames_checked(small_scans, tmp_path):
    rep = import_meshes(small_scans, tmp_path / "out", params=KEEP)
    assert rep.n_unused == 7 and rep.unused_checked


def test_a_registered_array_counts_its_unread_rows_and_images(rig, tmp_path):
    """Template + array with per-frame images at 60 -> 25 fps: rows no instant reads and
    images no output frame shows (only the nearest frame's image is read) are counted
    and checked; a missing unread image is refused by name."""
    root, _, _ = rig
    lo, hi, w, near = retime(N_SOURCE, 60.0, 25.0, "registered")
    rows = set(range(N_SOURCE)) - set(lo.tolist()) - set(hi[w > 0].tolist())
    images = set(range(N_SOURCE)) - set(near.tolist())
    rep = import_meshes(root / "registered", tmp_path / "out", params=KEEP)
    assert rep.n_unused == len(rows | images) and rep.unused_checked
    src = tmp_path / "src"
    shutil.copytree(root / "registered", src)
    k = sorted(images - rows)[0]  # an image whose row is read but which is never shown
    bad = src / "texture" / f"{k:05d}.png"
    bad.write_bytes(b"not a png")
    with pytest.raises(MeshFormatError) as info:
        import_meshes(src, tmp_path / "out2", params=KEEP)
    assert f"{k:05d}.png" in str(info.value), str(info.value)
    assert not (tmp_path / "out2").exists()


def test_cli_used_only_says_what_it_did_not_read(small_scans, tmp_path):
    from vss_core.cli import app

    src = tmp_path / "src"
    shutil.copytree(small_scans, src)
    n = _skipped_frame(12, "scans")
    (src / f"frame_{n:05d}.obj").write_bytes(b"\x00garbage")
    out = tmp_path / "out"
    args = ["import-meshes", str(src), str(out), "--keep-position", "--depth-size", "40",
            "--texture-size", "64"]
    res = CliRunner().invoke(app, args)
    assert res.exit_code != 0 and f"frame_{n:05d}.obj" in res.output and not out.exists()
    res = CliRunner().invoke(app, [*args, "--used-only"])
    assert res.exit_code == 0, res.output
    assert "7 source frame(s) no output frame uses: not read (--used-only)" in res.output


@pytest.mark.parametrize("which", ["between", "at-an-instant"])
def test_an_infinite_vertex_in_an_array_row_no_instant_reads_is_refused(rig, tmp_path, which):
    """Rows between the instants, and row 1: the instant t = 0 falls on row 0 exactly,
    so its neighbour row 1 is never interpolated with (weight 0) and never read."""
    root, _, _ = rig
    n = _skipped_frame(N_SOURCE, "registered") if which == "between" else 1
    lo, hi, w, _ = retime(N_SOURCE, 60.0, 25.0, "registered")
    assert n not in set(lo.tolist()) | set(hi[w > 0].tolist())
    src = tmp_path / "src"
    shutil.copytree(root / "registered", src)
    v = np.load(src / "vertices.npy")
    v[n, 4, 0] = np.inf
    np.save(src / "vertices.npy", v)
    with pytest.raises(MeshFormatError) as info:
        import_meshes(src, tmp_path / "out", params=KEEP)
    assert f"vertices.npy frame {n}: 1 vertex(s) not finite, the first is vertex 4" in \
        str(info.value), str(info.value)
    assert [p.name for p in tmp_path.iterdir()] == ["src"]


def _reg_nan(src):
    v = np.load(src / "vertices.npy")
    v[7, 12, 1] = np.inf
    np.save(src / "vertices.npy", v)
    return "vertices.npy frame 7: 1 vertex(s) not finite, the first is vertex 12 = ["


def _reg_count(src):
    v = np.load(src / "vertices.npy")
    np.save(src / "vertices.npy", v[:, :-5])
    return f"vertices.npy: {v.shape[1] - 5} vertices per frame, but the template"


def _reg_shape(src):
    np.save(src / "vertices.npy", np.zeros((4, 10), np.float32))
    return "vertices.npy: vertex array is (4, 10) float32; expected (T, V, 3)"


def _reg_texture_missing(src):
    (src / "texture" / "00004.png").unlink()
    return "gap in the texture image numbering: 00003.png is followed by 00005.png"


def _reg_bad_npy(src):
    (src / "vertices.npy").write_bytes(b"not numpy")
    return "vertices.npy: not a readable .npy vertex array"


REG_CASES = {f.__name__.removeprefix("_reg_"): f for f in [
    _reg_nan, _reg_count, _reg_shape, _reg_texture_missing, _reg_bad_npy]}


@pytest.mark.parametrize("case", sorted(REG_CASES))
def test_bad_registered_sequences_are_refused(rig, tmp_path, case):
    root, _, _ = rig
    src = tmp_path / "src"
    shutil.copytree(root / "registered", src)
    expected = REG_CASES[case](src)
    with pytest.raises(MeshFormatError) as info:
        import_meshes(src, tmp_path / "out", params=KEEP)
    assert expected in str(info.value), str(info.value)
    assert [p.name for p in tmp_path.iterdir()] == ["src"]


def _write_textured_ply(path, vertices, faces, uv, image_name):
    """A binary little-endian PLY with per-vertex texture coordinates (``s``, ``t``) and
    ``comment TextureFile``, written by hand (not by trimesh: an independent writer)."""
    head = ("ply\nformat binary_little_endian 1.0\n"
            f"comment TextureFile {image_name}\n"
            f"element vertex {len(vertices)}\n"
            "property float x\nproperty float y\nproperty float z\n"
            "property float s\nproperty float t\n"
            f"element face {len(faces)}\n"
            "property list uchar int vertex_indices\nend_header\n").encode()
    vert = np.zeros(len(vertices), dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"),
                                          ("s", "<f4"), ("t", "<f4")])
    vert["x"], vert["y"], vert["z"] = np.asarray(vertices, dtype=np.float32).T
    vert["s"], vert["t"] = np.asarray(uv, dtype=np.float32).T
    face = np.zeros(len(faces), dtype=[("n", "u1"), ("i", "<i4", (3,))])
    face["n"], face["i"] = 3, faces
    path.write_bytes(head + vert.tobytes() + face.tobytes())


def test_ply_scans_with_a_texture_file_import_as_the_same_obj_scans_do(small_scans, tmp_path):
    """PLY scans naming their texture image (``comment TextureFile``, per-vertex ``s t``)
    give the session their OBJ originals give, texture included; a PLY naming an image
    that is not there is refused, naming both."""
    import trimesh

    src = tmp_path / "ply"
    src.mkdir()
    for p in sorted(small_scans.glob("frame_*.obj")):
        m = trimesh.load(p, force="mesh", process=False)
        shutil.copy(p.with_suffix(".png"), src / p.with_suffix(".png").name)
        _write_textured_ply(src / p.with_suffix(".ply").name, m.vertices, m.faces,
                            m.visual.uv, p.with_suffix(".png").name)
    for extra in small_scans.iterdir():  # audio and labels as they are
        if extra.suffix not in (".obj", ".mtl", ".png"):
            shutil.copy(extra, src / extra.name)
    rep_obj = import_meshes(small_scans, tmp_path / "obj", params=KEEP)
    rep_ply = import_meshes(src, tmp_path / "out", params=KEEP)
    assert rep_ply.textured and rep_ply.n_frames == rep_obj.n_frames
    d_obj, t_obj = open_session(tmp_path / "obj").read_frames(0, rep_obj.n_frames, "float32")
    d_ply, t_ply = open_session(tmp_path / "out").read_frames(0, rep_ply.n_frames, "float32")
    np.testing.assert_allclose(d_ply, d_obj, atol=1e-3, equal_nan=True)
    assert np.isfinite(t_ply).all() and t_ply.std() > 0.01  # a texture, not a shade
    np.testing.assert_allclose(t_ply, t_obj, atol=1e-3)

    (src / "frame_00000.png").unlink()  # a frame the retiming uses (the first)
    with pytest.raises(MeshFormatError, match=r"frame_00000\.ply.*frame_00000\.png.*not there"):
        import_meshes(src, tmp_path / "missing", params=KEEP)
    assert not (tmp_path / "missing").exists()


def _png_variants(tmp_path):
    """PNG files of every colour type and bit depth PIL writes, one interlaced."""
    from PIL import Image

    rng = np.random.default_rng(3)
    rgb = rng.integers(0, 256, (23, 31, 3), dtype=np.uint8)
    grey16 = rng.integers(0, 65536, (17, 9), dtype=np.uint16)
    images = {"rgb": Image.fromarray(rgb), "rgba": Image.fromarray(rgb).convert("RGBA"),
              "grey": Image.fromarray(rgb[..., 0]), "palette": Image.fromarray(rgb).quantize(7),
              "grey16": Image.fromarray(grey16), "bilevel": Image.fromarray(rgb[..., 0] > 99),
              "grey_alpha": Image.fromarray(rgb[..., 0]).convert("LA")}
    paths = {}
    for name, im in images.items():
        paths[name] = tmp_path / f"{name}.png"
        im.save(paths[name])
    paths["interlaced"] = tmp_path / "interlaced.png"  # PIL writes none: Adam7 by hand
    paths["interlaced"].write_bytes(_adam7_png(rgb))
    return paths


def _adam7_png(rgb: np.ndarray) -> bytes:
    """An interlaced (Adam7) 8-bit RGB PNG of ``rgb``, every row unfiltered."""
    import struct
    import zlib

    def chunk(kind: bytes, body: bytes) -> bytes:
        return struct.pack(">I4s", len(body), kind) + body + struct.pack(
            ">I", zlib.crc32(kind + body))

    h, w = rgb.shape[:2]
    raw = b""
    for r0, c0, dr, dc in ((0, 0, 8, 8), (0, 4, 8, 8), (4, 0, 8, 4), (0, 2, 4, 4),
                           (2, 0, 4, 2), (0, 1, 2, 2), (1, 0, 2, 1)):
        sub = rgb[r0::dr, c0::dc]
        if sub.size:
            raw += b"".join(b"\x00" + row.tobytes() for row in sub)
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 1))
            + chunk(b"IDAT", zlib.compress(raw)) + chunk(b"IEND", b""))


def _reads(read, path) -> bool:
    try:
        read(path)
    except MeshFormatError:
        return False
    return True


def _with_idat(data: bytes, change) -> bytes:
    """A PNG file with its image data replaced by ``change(data)``, every CRC
    recomputed (so only the zlib stream or the sizes can tell)."""
    import struct
    import zlib

    chunks, pos = [], 8
    while pos < len(data):
        n, kind = struct.unpack(">I4s", data[pos:pos + 8])
        chunks.append((kind, data[pos + 8:pos + 8 + n]))
        pos += 12 + n
    idat = change(b"".join(b for k, b in chunks if k == b"IDAT"))
    out, done = [data[:8]], False
    for kind, body in chunks:
        if kind == b"IDAT":
            if done:
                continue
            body, done = idat, True
        out.append(struct.pack(">I4s", len(body), kind) + body
                   + struct.pack(">I", zlib.crc32(kind + body)))
    return b"".join(out)


def test_check_image_accepts_exactly_what_read_image_reads(tmp_path):
    """The check of unread texture images (chunks, CRCs, zlib stream, sizes, filter
    bytes; no unfiltering) against the decoder as oracle: on valid files of every colour
    type and on damaged copies -- a flipped byte, cuts, damage inside the image data
    with every CRC recomputed -- it refuses exactly what ``read_image`` (PIL) refuses,
    with its message; and it vouches by itself for the valid non-interlaced files."""
    import zlib

    from vss_core.capture import meshes
    from vss_core.capture.meshes import check_image, read_image

    paths = _png_variants(tmp_path)
    for name, p in paths.items():
        assert _reads(read_image, p) and _reads(check_image, p), name
        assert meshes._png_intact(p.read_bytes()) == (name != "interlaced"), name
    assert np.array_equal(read_image(paths["interlaced"]), read_image(paths["rgb"]))
    good = paths["rgb"].read_bytes()
    cases = {
        "flipped byte": good[:60] + bytes([good[60] ^ 0x40]) + good[61:],
        "cut in half": good[:len(good) // 2],
        "no IEND": good[:-12],
        "zlib damage": _with_idat(good, lambda b: b[:20] + bytes([b[20] ^ 0xFF]) + b[21:]),
        "short image data": _with_idat(good, lambda b: zlib.compress(zlib.decompress(b)[:-40])),
        "unfinished zlib stream": _with_idat(good, lambda b: b[:-9]),
        "bad filter type": _with_idat(good, lambda b: zlib.compress(
            b"\x07" + zlib.decompress(b)[1:])),
        "not a png": b"GIF89a" + good[6:],
        "empty": b"",
    }
    # valid CRCs, damage only the decoder's own chunk checks see (the dangerous
    # direction: a check that vouched for these would let a broken file through)
    import struct as _st

    def chunk(kind: bytes, body: bytes) -> bytes:
        return _st.pack(">I4s", len(body), kind) + body + _st.pack(">I", zlib.crc32(kind + body))

    head, idat_at = good[:33], good.index(b"IDAT") - 4
    body = good[idat_at:-12]
    n_idat = _st.unpack(">I", body[:4])[0]
    idat = body[8:8 + n_idat]
    split = head + chunk(b"IDAT", idat[:50]) + chunk(b"tEXt", b"a\x00b") \
        + chunk(b"IDAT", idat[50:]) + good[-12:]
    cases |= {
        "short pHYs": head + chunk(b"pHYs", b"\x00" * 5) + body + good[-12:],
        "empty sRGB": head + chunk(b"sRGB", b"") + body + good[-12:],
        "short gAMA": head + chunk(b"gAMA", b"\x00\x01") + body + good[-12:],
        "IDAT split by another chunk": split,
        "chunk type not a name": head + chunk(b"a b!", b"xyz") + body + good[-12:],
    }
    bomb = _with_idat(good, lambda b: zlib.compress(zlib.decompress(b) + bytes(50_000_000)))
    assert not meshes._png_intact(bomb)  # inflation stops at the image's size
    refused = 0
    for name, data in cases.items():
        p = tmp_path / f"bad-{name.replace(' ', '_')}.png"
        p.write_bytes(data)
        assert not meshes._png_intact(data), name  # never vouched for
        if _reads(read_image, p):
            check_image(p)
            continue
        refused += 1
        with pytest.raises(MeshFormatError) as info:
            check_image(p)
        with pytest.raises(MeshFormatError) as oracle:
            read_image(p)
        assert str(info.value) == str(oracle.value) and p.name in str(info.value), name
    assert refused >= 10, refused  # most of the damage is what PIL refuses too
    with pytest.raises(MeshFormatError, match="not found"):
        check_image(tmp_path / "missing.png")


def test_an_encoded_texture_image_renders_as_its_linear_decoding():
    """The camera samples a uint8 sRGB image (as ``read_image(encoded=True)`` gives it),
    decoding each texel as it reads it: bit for bit the texture of the float image
    ``srgb_to_linear`` makes, on a mesh whose UVs reach the image's clamped edges."""
    from vss_core.render.meshcam import MeshCamera, srgb_to_linear

    rng = np.random.default_rng(5)
    img = rng.integers(0, 256, (37, 53, 3), dtype=np.uint8)
    n = 12
    yy, xx = np.mgrid[0:n, 0:n] / (n - 1.0)
    verts = np.c_[(xx.ravel() - 0.5) * 180, (yy.ravel() - 0.5) * 180,
                  600 + 20 * np.sin(6 * xx.ravel())]
    uv = np.c_[xx.ravel() * 1.2 - 0.1, 1.1 - yy.ravel() * 1.2]  # past both edges
    q = (np.arange(n - 1)[:, None] * n + np.arange(n - 1)[None, :]).ravel()
    faces = np.r_[np.c_[q, q + 1, q + n], np.c_[q + 1, q + n + 1, q + n]]
    cam = MeshCamera((40, 40), (96, 96), (200.0, 200.0))
    cam.set_mesh(faces, len(verts), uv=uv, image=srgb_to_linear(img))
    d_float, t_float = cam.render(verts)
    cam.set_image(img)
    d_enc, t_enc = cam.render(verts)
    assert (t_float > 0).mean() > 0.5
    np.testing.assert_array_equal(t_enc, t_float)
    np.testing.assert_array_equal(d_enc, d_float)


@pytest.mark.parametrize("layout", ["C", "fortran", "big-endian float64"])
def test_a_vertex_array_row_reads_as_the_array_holds_it(rig, tmp_path, layout):
    """Rows of the (T, V, 3) array are read from the file one at a time (a C-ordered
    array: no pages of the map kept; others through the map), equal to numpy's rows."""
    from vss_core.capture.meshes import open_mesh_sequence

    root, _, _ = rig
    src = tmp_path / "src"
    shutil.copytree(root / "registered", src)
    arr = np.load(src / "vertices.npy")
    if layout == "fortran":
        arr = np.asfortranarray(arr)
    elif layout == "big-endian float64":
        arr = arr.astype(">f8")
    np.save(src / "vertices.npy", arr)
    seq = open_mesh_sequence(src, registered=True)

    class Unindexed(np.memmap):
        def __getitem__(self, key):
            raise AssertionError("a C-ordered array's row read through the map")

    if layout == "C":  # read from the file, not paged in through the map
        seq._array = seq._array.view(Unindexed)
    for n in (0, 1, len(arr) // 2, len(arr) - 1):
        got = seq.vertices(n)
        assert got.dtype == np.float64
        np.testing.assert_array_equal(got, arr[n].astype(np.float64))
    for n in (-1, len(arr)):
        with pytest.raises(MeshFormatError, match=f"frame {n} asked of its {len(arr)}"):
            seq.vertices(n)
