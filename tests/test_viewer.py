"""The viewer's server side: the frame encoding against the preview renderer's kernel,
a synthesis folder and a corpus version as the page sees them (checked against the
files, the graph and the corpus read independently), every malformed folder, the HTTP
routes (binary frames, audio ranges, errors, a replaced folder), the running-viewer
registry and ``vss view`` as a process."""

from __future__ import annotations

import csv
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path

import numpy as np
import pytest
from conftest import http_get, viewer_synthesis
from typer.testing import CliRunner

from vss_core.capture.exr import read_frame, write_frame
from vss_core.cli import app as cli
from vss_core.corpus.store import open_corpus
from vss_core.corpus.versions import open_stage, version_attrs
from vss_core.errors import ViewerInputError, ViewerServerError
from vss_core.evaluation.sentences import find_sentences
from vss_core.graph.store import read_graph, read_units
from vss_core.params import RenderParams
from vss_core.render.headmotion import head_motion
from vss_core.render.renderer import surface_arrays, surface_normals
from vss_core.viewer import (
    CorpusSource,
    FrameCache,
    SynthesisSource,
    ViewerServer,
    live_viewers,
    make_app,
    register,
    viewer_url,
)
from vss_core.viewer.wire import decode_frame, encode_frame, srgb8

runner = CliRunner()


@pytest.fixture(scope="module")
def synth(tmp_path_factory):
    return viewer_synthesis(tmp_path_factory.mktemp("viewer"))


def get(url, headers=None):
    """(status, headers, body) of a GET, errors included."""
    return http_get(url, headers, timeout=30)


def manifest(out: Path) -> list[dict]:
    with open(out / "manifest.csv", newline="") as fh:
        return list(csv.DictReader(fh))


# -- the frame on the wire --------------------------------------------------------------

def test_frame_encoding_carries_the_preview_kernel_and_srgb_albedo():
    rng = np.random.default_rng(4)
    y, x = np.mgrid[0:30, 0:40]
    depth = (560 + 0.05 * (x - 20) ** 2 + 0.08 * (y - 15) ** 2
             + rng.normal(0, 0.3, (30, 40))).astype(np.float32)
    depth[:4, :] = np.nan
    depth[rng.random(depth.shape) < 0.05] = np.nan
    tex = rng.random((24, 32, 3)).astype(np.float16)
    tex[0, 0] = [np.nan, -0.5, 2.0]
    spacing = (200 / 30, 200 / 40)
    f = decode_frame(encode_frame(depth, tex, spacing, 1.0))
    surface, vz = surface_arrays(depth, spacing, 1.0, 1)
    # vertex depths as the kernel gives them (0 where none), normals within 8-bit steps
    np.testing.assert_array_equal(f["vertex_depth"], np.where(np.isfinite(vz), vz, 0))
    assert np.abs(f["normal"] - surface[..., :3]).max() <= 0.5 / 127.5 + 1e-6
    # ... and the kernel's normals are those of surface_normals (same smoothing)
    np.testing.assert_allclose(surface[..., :3], surface_normals(depth, spacing, 1.0),
                               atol=1e-6)
    np.testing.assert_array_equal(f["valid"], np.isfinite(depth))
    assert f["median"] == pytest.approx(float(np.nanmedian(depth)), abs=1e-3)
    # albedo: sRGB encoding by the formula (independent of the table), NaN / out of range
    lin = np.clip(np.nan_to_num(tex.astype(np.float64)), 0, 1)
    ref = np.where(lin <= 0.0031308, 12.92 * lin, 1.055 * lin ** (1 / 2.4) - 0.055)
    np.testing.assert_array_equal(f["albedo"], np.round(ref * 255).astype(np.uint8))
    assert tuple(f["albedo"][0, 0]) == (0, 0, 255)
    with pytest.raises(ViewerInputError, match="expected"):
        decode_frame(b"VSF1" + bytes(40))
    with pytest.raises(ViewerInputError, match="texture"):
        srgb8(np.zeros((4, 4), np.float32))


def test_frame_cache_is_bounded_and_decodes_a_frame_once():
    import threading

    cache = FrameCache(3)
    calls = []
    gate = threading.Event()

    def slow():
        calls.append(1)
        gate.wait(5)
        return b"x"

    threads = [threading.Thread(target=cache.get, args=("k", slow)) for _ in range(4)]
    for t in threads:
        t.start()
    time.sleep(0.2)
    gate.set()
    for t in threads:
        t.join()
    assert len(calls) == 1
    for k in range(10):
        assert cache.get(k, lambda k=k: bytes([k])) == bytes([k])
    assert len(cache) == 3
    with pytest.raises(ZeroDivisionError):
        cache.get("bad", lambda: 1 / 0)
    assert cache.get("bad", lambda: b"ok") == b"ok"  # an error is not cached


# -- a synthesis folder ------------------------------------------------------------------

def test_synthesis_source_matches_the_files_the_graph_and_the_corpus(synth):
    caps, corpus, out = synth
    src = SynthesisSource(out)
    info = json.loads((out / "synthesis.json").read_text())
    rows = manifest(out)
    clip = src.clip()
    n = info["n_frames"]
    assert clip["n_frames"] == n == len(rows) and clip["fps"] == info["fps"]
    assert clip["rows"]["session"] == [r["session"] for r in rows]
    assert clip["rows"]["source_frame"] == [int(r["source_frame"]) for r in rows]
    assert clip["rows"]["phone"] == [r["target_phone"] for r in rows]
    units = [int(r["unit"]) for r in rows]
    starts = [0] + [k for k in range(1, n) if units[k] != units[k - 1]]
    assert clip["unit_starts"] == starts and len(starts) > 3
    assert sum(int(r["jump"]) for r in rows) > 0  # a leave-one-out resynthesis has joins
    # head motion: none recorded, so the preview's own (seed, head_motion_deg)
    want = head_motion(n, info["fps"], info["seed"], info["render"]["head_motion_deg"])
    np.testing.assert_allclose(clip["head_motion"], want, atol=1e-6)
    # joins: unit switches where the frame jumps, other than the capture's own
    # continuation (the evaluation's rule); their cost -ln P of the graph's edge, the
    # graph read whole here
    g = open_stage(corpus, "graph", info["version"])
    gr, ut = read_graph(g), read_units(g)
    own = [k for k in starts[1:] if ut.session[units[k]] == ut.session[units[k - 1]]
           and units[k] == units[k - 1] + 1]
    assert clip["joins"] == [k for k in starts[1:] if k not in own and int(rows[k]["jump"])]
    assert len(clip["joins"]) >= 3
    assert set(clip["costs"]) == {str(k) for k in clip["joins"]}
    for k in clip["joins"]:
        p = float(gr.prob[units[k - 1], units[k]])
        got = clip["costs"][str(k)]
        assert (got is None) if p == 0 else got == pytest.approx(-np.log(p), abs=1e-4)
    # frames: what the EXR holds
    d, t = src.read(n // 2)
    d2, t2 = read_frame(sorted((out / "frames").iterdir())[n // 2])
    np.testing.assert_array_equal(d, d2)
    np.testing.assert_array_equal(t.astype(np.float32), t2)
    # the reference: the captured frames of rig-s001, from the corpus
    ref = clip["reference"]
    assert ref["session"] == "rig-s001" and ref["n_frames"] == info["reference"]["source_frames"][1]
    ds = open_corpus(corpus)
    rec = next(s for s in version_attrs(corpus, info["version"])["sessions"]
               if s["name"] == "rig-s001")
    for k in (0, ref["n_frames"] - 1):
        rd, rt = src.read_reference(k)
        np.testing.assert_array_equal(rd, ds["depth"][rec["frame_start"] + k].values)
        np.testing.assert_array_equal(rt, ds["texture"][rec["frame_start"] + k].values)
    assert clip["audio"] == {"url": "audio/synthesis", "offset": 0.0}
    assert src.audio_path() == out / "audio.wav"  # the synthesis's own copy
    assert (out / "audio.wav").read_bytes() == Path(info["audio"]).read_bytes()
    assert clip["pivot_mm"] == pytest.approx(float(np.nanmedian(src.read(0)[0])))


def test_recorded_head_motion_is_used_as_it_is(synth, tmp_path):
    _, _, out = synth
    copy = tmp_path / "s"
    shutil.copytree(out, copy)
    (copy / "audio.wav").unlink()  # an older synthesis: the audio synthesis.json names
    assert SynthesisSource(copy).audio_path() == Path(
        json.loads((copy / "synthesis.json").read_text())["audio"])
    info = json.loads((copy / "synthesis.json").read_text())
    n = info["n_frames"]
    motion = [[0.5 * k, -0.25, 1.0] for k in range(n)]
    shift = [[0.1 * k, 2.0, -1.5] for k in range(n)]
    info["head_motion"], info["head_translation_mm"] = motion, shift
    (copy / "synthesis.json").write_text(json.dumps(info))
    clip = SynthesisSource(copy).clip()
    assert clip["head_motion"] == motion and clip["head_translation"] == shift
    # a synthesis with the paper's noise rotations records no head translation
    assert SynthesisSource(out).clip()["head_translation"] == [[0.0, 0.0, 0.0]] * n
    info["head_translation_mm"] = shift[:-1]
    (copy / "synthesis.json").write_text(json.dumps(info))
    with pytest.raises(ViewerInputError, match=f"head_translation_mm has shape \\({n - 1}, 3\\)"):
        SynthesisSource(copy)


def _break(folder: Path, how: str) -> str:
    """Damage a synthesis folder copy; returns a fragment the error must contain."""
    j = folder / "synthesis.json"
    info = json.loads(j.read_text())
    if how == "no-json":
        j.unlink()
        return "synthesis.json: missing"
    if how == "bad-json":
        j.write_text("{not json")
        return "synthesis.json: not readable JSON"
    if how == "n-frames":
        info["n_frames"] = "many"
        j.write_text(json.dumps(info))
        return "n_frames is 'many'"
    if how == "render":
        info["render"]["fov_deg"] = 500
        j.write_text(json.dumps(info))
        return "render parameters unusable"
    if how == "head-motion":
        info["head_motion"] = [[1, 2]]
        j.write_text(json.dumps(info))
        return "head_motion has shape (1, 2)"
    if how == "reference":
        info["reference"] = {"session": "rig-s001"}
        j.write_text(json.dumps(info))
        return "reference is"
    if how == "no-manifest":
        (folder / "manifest.csv").unlink()
        return "manifest.csv: missing"
    if how == "columns":
        (folder / "manifest.csv").write_text("a,b\n1,2\n")
        return "columns ['a', 'b']"
    if how == "rows":
        lines = (folder / "manifest.csv").read_text().splitlines()
        (folder / "manifest.csv").write_text("\n".join(lines[:-3]) + "\n")
        return f"rows, but synthesis.json says n_frames = {info['n_frames']}"
    if how == "no-frame":
        sorted((folder / "frames").iterdir())[5].unlink()
        return "frames missing (the first: frame 5)"
    if how == "no-frames":
        shutil.rmtree(folder / "frames")
        return "frames: missing"
    if how == "first-frame":
        sorted((folder / "frames").iterdir())[0].write_bytes(b"garbage")
        return "not a readable OpenEXR file"
    raise AssertionError(how)


@pytest.mark.parametrize("how", ["no-json", "bad-json", "n-frames", "render", "head-motion",
                                 "reference", "no-manifest", "columns", "rows", "no-frame",
                                 "no-frames", "first-frame"])
def test_a_malformed_synthesis_folder_is_a_clear_error(synth, tmp_path, how):
    _, _, out = synth
    copy = tmp_path / "s"
    shutil.copytree(out, copy)
    fragment = _break(copy, how)
    with pytest.raises(ViewerInputError) as err:
        SynthesisSource(copy)
    assert fragment in str(err.value) and str(copy) in str(err.value)
    assert "expected" in str(err.value)
    res = runner.invoke(cli, ["view", str(copy), "--no-open"])
    assert res.exit_code == 1 and fragment in res.output


def test_cli_view_refuses_what_it_cannot_show(synth, tmp_path):
    _, corpus, out = synth
    res = runner.invoke(cli, ["view", str(tmp_path / "nothing")])
    assert res.exit_code == 1 and "nothing: does not exist" in res.output
    res = runner.invoke(cli, ["view", str(corpus)])
    assert res.exit_code == 1 and "is a corpus" in res.output and "--corpus" in res.output
    res = runner.invoke(cli, ["view", str(out), "--corpus", str(corpus)])
    assert res.exit_code == 2
    res = runner.invoke(cli, ["view", "--corpus", str(corpus), "--version", "v0099"])
    assert res.exit_code == 1 and "v0099" in res.output and "available: v0001" in res.output


def test_a_three_js_missing_is_named(synth, tmp_path):
    with pytest.raises(ViewerServerError, match="npm ci"):
        make_app(synth[2], three_dir=tmp_path)


# -- the HTTP routes ---------------------------------------------------------------------

def test_server_routes_frames_audio_and_errors(synth, tmp_path):
    _, _, out = synth
    copy = tmp_path / "s"
    shutil.copytree(out, copy)
    with ViewerServer(make_app(copy)).start() as srv:
        u = srv.url
        st, h, body = get(u)
        assert st == 200 and "text/html" in h["Content-Type"] and b'"synthesis"' in body
        st, h, body = get(u + "vendor/three/build/three.module.js")
        assert st == 200 and "javascript" in h["Content-Type"] and len(body) > 100_000
        for bad in ("vendor/three/package.json", "vendor/three/../../pyproject.toml",
                    "vendor/three/src/Three.js", "static/../server.py", "api/nothing"):
            assert get(u + bad)[0] == 404, bad
        health = json.loads(get(u + "api/health")[2])
        assert health["ok"] and health["pid"] == os.getpid()
        assert health["target"] == str(copy.resolve())
        info = json.loads(get(u + "api/info")[2])
        assert info["kind"] == "synthesis" and info["geometry"]["depth_shape"] == [50, 50]
        clip = json.loads(get(u + "api/clip")[2])
        n = clip["n_frames"]
        # a frame: the encoding of what the EXR holds
        st, h, body = get(u + "api/frame/main/7")
        assert st == 200 and h["Content-Type"] == "application/octet-stream"
        d, t = read_frame(sorted((copy / "frames").iterdir())[7])
        fy, fx = RenderParams().field_mm
        assert body == encode_frame(d, t, (fy / 50, fx / 50), RenderParams().normal_smooth_px)
        st, _, body = get(u + f"api/frame/main/{n}")
        assert st == 404 and f"frame {n} out of range; expected 0..{n - 1}" in \
            json.loads(body)["error"]
        assert get(u + "api/frame/corpus/0")[0] == 404
        assert get(u + "api/frame/reference/0")[0] == 200
        # audio: whole, and the ranges a media element asks for
        wav = Path(json.loads((copy / "synthesis.json").read_text())["audio"]).read_bytes()
        st, h, body = get(u + "api/audio/synthesis")
        assert st == 200 and body == wav and h["Accept-Ranges"] == "bytes"
        st, h, body = get(u + "api/audio/synthesis", {"Range": "bytes=100-199"})
        assert st == 206 and body == wav[100:200]
        assert h["Content-Range"] == f"bytes 100-199/{len(wav)}"
        st, h, body = get(u + "api/audio/synthesis", {"Range": "bytes=-50"})
        assert st == 206 and body == wav[-50:]
        assert get(u + "api/audio/synthesis", {"Range": f"bytes={len(wav)}-"})[0] == 416
        # the folder goes bad while served: a clear error, then good again
        (copy / "manifest.csv").rename(copy / "manifest.bak")
        st, _, body = get(u + "api/info")
        assert st == 404 and "manifest.csv: missing" in json.loads(body)["error"]
        assert get(u + "api/frame/main/3")[0] == 404
        (copy / "manifest.bak").rename(copy / "manifest.csv")
        assert get(u + "api/info")[0] == 200
        # a re-synthesis replaces the folder: the new one is served
        rows = manifest(copy)
        rows[0]["target_phone"] = "zz"
        with open(copy / "manifest.csv.new", "w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=list(rows[0]))
            w.writeheader()
            w.writerows(rows)
        os.replace(copy / "manifest.csv.new", copy / "manifest.csv")
        assert json.loads(get(u + "api/clip")[2])["rows"]["phone"][0] == "zz"


def test_a_frame_that_went_bad_is_named(synth, tmp_path):
    _, _, out = synth
    copy = tmp_path / "s"
    shutil.copytree(out, copy)
    bad = sorted((copy / "frames").iterdir())[4]
    with ViewerServer(make_app(copy)).start() as srv:
        bad.write_bytes(b"not an exr")
        st, _, body = get(srv.url + "api/frame/main/4")
        assert st == 404 and f"{bad}: not a readable OpenEXR file" in json.loads(body)["error"]
        d, t = read_frame(sorted((out / "frames").iterdir())[4])
        write_frame(bad, d, t)
        assert get(srv.url + "api/frame/main/4")[0] == 200


# -- a corpus version ----------------------------------------------------------------------

def test_corpus_source_lists_and_clips_match_the_corpus(synth):
    caps, corpus, _ = synth
    src = CorpusSource(corpus)
    info = src.describe()
    attrs = version_attrs(corpus)
    assert info["version"] == "v0001" and info["n_frames"] == attrs["n_frames"]
    assert [s["name"] for s in info["sessions"]] == [s["name"] for s in attrs["sessions"]]
    assert all(s["audio"] for s in info["sessions"])
    ds = open_corpus(corpus)
    ivs = (ds["interval_session"].values.astype(object), ds["interval_start"].values,
           ds["interval_end"].values, ds["interval_phone"].values.astype(object))
    sents = find_sentences(attrs, ivs)
    assert [(s["first"], s["n_frames"]) for s in info["sentences"]] == \
        [(s.frame0, s.n_frames) for s in sents]
    units = read_units(open_stage(corpus, "graph"))
    assert info["units"]["start"] == units.start.tolist()
    assert info["units"]["phone"] == [str(p) for p in units.phone]
    s1 = attrs["sessions"][1]
    first, stop = s1["frame_start"] + 10, s1["frame_start"] + 60
    clip = src.clip(first, stop)
    assert clip["rows"]["phone"] == [str(p) for p in ds["phone"].values[first:stop]]
    assert clip["rows"]["source_frame"] == list(range(10, 60))
    assert clip["audio"] == {"url": "audio/session/1", "offset": 10 / attrs["fps"]}
    inside = [int(u) - first for u, k in zip(units.start, units.session)
              if k == 1 and first <= u < stop]
    assert clip["unit_starts"] == sorted(set(inside)) and inside
    d, t = src.read(first)
    np.testing.assert_array_equal(d, ds["depth"][first].values)
    np.testing.assert_array_equal(t, ds["texture"][first].values)
    assert src.audio_path(1) == caps / "rig-s001" / "audio.wav"
    for bad in ((first, first), (s1["frame_start"] - 5, s1["frame_start"] + 5),
                (attrs["n_frames"], attrs["n_frames"] + 1)):
        with pytest.raises(ViewerInputError):
            src.clip(*bad)


def test_corpus_server_streams_frames_with_bounded_memory(synth):
    _, corpus, _ = synth
    app = make_app(corpus=corpus, cache_frames=8)
    n = CorpusSource(corpus).n_frames
    with ViewerServer(app).start() as srv:
        for f in np.random.default_rng(0).integers(0, n, 60):
            assert get(srv.url + f"api/frame/corpus/{f}")[0] == 200
        assert len(app.cache) == 8
        assert get(srv.url + "api/frame/main/0")[0] == 404
        st, _, body = get(srv.url + "api/clip")
        assert st == 400 and "first=F&stop=S" in json.loads(body)["error"]
        assert get(srv.url + "api/audio/session/1")[0] == 200
        assert get(srv.url + "api/audio/session/99")[0] == 404


def test_a_clip_that_fits_the_frame_budget_replays_from_memory(synth):
    from vss_core.viewer.server import CACHE_MB
    from vss_core.viewer.wire import frame_bytes

    _, _, out = synth
    app = make_app(out)
    src, _ = app.source()
    per = frame_bytes(src.depth_shape, src.texture_shape)
    assert app.cache.size == CACHE_MB * 2**20 // per  # the budget, in this rig's frames
    assert make_app(out, cache_mb=per * 10 / 2**20).cache.size == 10
    assert make_app(out, cache_mb=0.001).cache.size == 8  # never below 8 frames
    for bad in (0, -1, float("nan"), float("inf")):
        with pytest.raises(ViewerInputError, match="expected a finite size > 0"):
            make_app(out, cache_mb=bad)
    with ViewerServer(app).start() as srv:
        for _ in range(2):  # played, then played again (a loop)
            for k in range(src.n_frames):
                assert get(srv.url + f"api/frame/main/{k}")[0] == 200
        assert app.cache.misses == src.n_frames  # each frame decoded and encoded once
    for bad in ("0", "inf"):
        res = runner.invoke(cli, ["view", str(out), "--cache-mb", bad])
        assert res.exit_code == 2 and "expected a finite size in MiB > 0" in res.output


def test_the_page_frame_buffer_is_told_to_the_page_and_checked(synth):
    from vss_core.viewer.server import BUFFER_MB

    _, _, out = synth
    with ViewerServer(make_app(out)).start() as srv:
        assert json.loads(get(srv.url + "api/info")[2])["buffer_mb"] == BUFFER_MB
    with ViewerServer(make_app(out, buffer_mb=3.5)).start() as srv:
        assert json.loads(get(srv.url + "api/info")[2])["buffer_mb"] == 3.5
    for bad in (0, -1, float("nan"), float("inf")):
        with pytest.raises(ViewerInputError, match="page frame buffer of .* expected a finite"):
            make_app(out, buffer_mb=bad)
    for bad in ("0", "-2", "nan"):
        res = runner.invoke(cli, ["view", str(out), "--buffer-mb", bad])
        assert res.exit_code == 2 and f"--buffer-mb is {float(bad)}" in res.output


# -- which viewers run -----------------------------------------------------------------------

def test_registry_lists_live_viewers_and_drops_stale_records(synth, tmp_path):
    _, _, out = synth
    reg = tmp_path / "reg"
    app = make_app(out)
    with ViewerServer(app).start() as srv:
        rec = register(reg, url=srv.url, kind=app.kind, target=out, token=app.token)
        assert [v["url"] for v in live_viewers(reg)] == [srv.url]
        assert viewer_url(reg, out) == srv.url
        assert viewer_url(reg, tmp_path) is None
        # a record with another token (a recycled port) is not this viewer
        fake = reg / "other.json"
        fake.write_text(json.dumps({"url": srv.url, "pid": os.getpid(), "kind": "synthesis",
                                    "target": str(out), "token": "not-it"}))
        assert len(live_viewers(reg)) == 1
        fake.unlink()
    assert live_viewers(reg) == [] and rec.exists()  # port closed: not live, pid alive
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True).stdout.strip()
    stale = reg / f"{dead}-1.json"
    stale.write_text(json.dumps({"url": "http://127.0.0.1:1/", "pid": int(dead),
                                 "kind": "synthesis", "target": str(out), "token": "x"}))
    assert live_viewers(reg) == [] and not stale.exists()


def test_vss_view_process_serves_registers_and_stops(synth, tmp_path):
    _, _, out = synth
    env = dict(os.environ, HOME=str(tmp_path))
    vss = Path(sys.executable).parent / "vss"
    proc = subprocess.Popen([str(vss), "view", str(out), "--no-open"], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline()
        url = re.search(r"at (http://127\.0\.0\.1:\d+/)", line).group(1)
        assert str(out) in line
        health = json.loads(get(url + "api/health")[2])
        assert health["pid"] == proc.pid
        reg = tmp_path / ".cache" / "vss" / "viewers"
        assert viewer_url(reg, out) == url
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.wait(20)
    assert proc.returncode == 0, proc.stderr.read()
    assert list(reg.glob("*.json")) == []
    with pytest.raises(urllib.error.URLError):
        urllib.request.urlopen(url + "api/health", timeout=2)
    port = int(url.rstrip("/").rsplit(":", 1)[1])
    busy = ViewerServer(make_app(out), port=0)
    try:
        res = runner.invoke(cli, ["view", str(out), "--port", str(busy.port), "--no-open"],
                            env=env)
        assert res.exit_code == 1 and f"cannot serve on 127.0.0.1:{busy.port}" in res.output
    finally:
        busy.shutdown()
    assert port > 0
