"""The viewer's page in a real browser (Debian's headless Chromium, software WebGL):
loads without console errors, shows the face from the front and in profile, draws the
preview renderer's picture, plays in step with the audio clock, jumps to a join clicked
on the timeline, toggles head motion / display mode / side by side / loop, browses a
corpus, and says clearly what is wrong with a broken synthesis folder.

Pictures are judged by pixel statistics (face pixels: those that differ from the
background grey), not golden images."""

from __future__ import annotations

import csv
import io
import json
import shutil

import numpy as np
import pytest
from conftest import viewer_synthesis
from PIL import Image

from vss_core.params import RenderParams
from vss_core.render.renderer import FaceRenderer
from vss_core.viewer import SynthesisSource, ViewerServer, make_app
from vss_core.viewer.headless import chromium, errors, new_page

SIZE = "?size=480x480"


@pytest.fixture(scope="module")
def synth(tmp_path_factory):
    return viewer_synthesis(tmp_path_factory.mktemp("viewer-browser"))


@pytest.fixture(scope="module")
def browser():
    with chromium() as ctx:
        yield ctx


@pytest.fixture(scope="module")
def server(synth):
    with ViewerServer(make_app(synth[2])).start() as srv:
        yield srv


@pytest.fixture
def page(browser):
    page, messages = new_page(browser)
    yield page, messages
    page.close()


def ready(page, url):
    page.goto(url)
    page.wait_for_function("['ready', 'error'].includes(document.body.dataset.state)",
                           timeout=30_000)


def settle(page):
    """Two animation frames: what was asked for is drawn and on screen."""
    page.evaluate("() => new Promise(r => requestAnimationFrame(() => requestAnimationFrame(r)))")


def shot(page, selector="#view") -> np.ndarray:
    settle(page)
    box = page.locator(selector).bounding_box()
    assert all(float(v).is_integer() for v in box.values()), box  # no resampling
    png = page.screenshot(clip=box)
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(np.int16)


def face_mask(img: np.ndarray, background: float = RenderParams().background) -> np.ndarray:
    g = round(background * 255)
    return np.abs(img - g).max(axis=-1) > 10


def state(page) -> dict:
    return page.evaluate("window.vss.state()")


def test_page_loads_clean_and_shows_the_face_from_front_and_profile(page, server, tmp_path):
    page, messages = page
    ready(page, server.url + SIZE)
    assert page.evaluate("document.body.dataset.state") == "ready"
    front = shot(page)
    page.click("[data-preset=profile]")
    profile = shot(page)
    page.click("[data-preset=three-quarter]")
    quarter = shot(page)
    Image.fromarray(front.astype(np.uint8)).save(tmp_path / "front.png")
    Image.fromarray(profile.astype(np.uint8)).save(tmp_path / "profile.png")
    assert errors(messages) == []
    mf, mp, mq = face_mask(front), face_mask(profile), face_mask(quarter)
    assert front.shape == (480, 480, 3)
    # the face fills a good part of the front view, in skin colours (red over blue)
    assert 0.15 < mf.mean() < 0.8
    assert front[mf][:, 0].mean() > front[mf][:, 2].mean() + 10
    # in profile it is a narrow band: a depth surface seen from the side
    assert 0.01 < mp.mean() < 0.6 * mf.mean()

    def width(m):
        cols = np.flatnonzero(m.any(axis=0))
        return cols[-1] - cols[0]

    assert width(mp) < 0.6 * width(mf)
    assert width(mp) < width(mq) < width(mf)
    assert (mf & mp).sum() / (mf | mp).sum() < 0.5
    assert np.abs(front - profile).mean() > 10


def test_the_front_view_is_the_preview_renderers_picture(page, server, synth):
    page, messages = page
    ready(page, server.url + SIZE)
    got = shot(page)
    src = SynthesisSource(synth[2])
    clip = src.clip()
    d, t = src.read(0)
    params = RenderParams.from_dict(src.info["render"] | {"mesh_step": 1})
    with FaceRenderer(d.shape, t.shape, params) as r:
        want = r.render(d, t, clip["head_motion"][0],
                        pivot_depth_mm=clip["pivot_mm"]).astype(np.int16)
    mg, mw = face_mask(got), face_mask(want)
    iou = (mg & mw).sum() / (mg | mw).sum()
    both = mg & mw
    diff = np.abs(got - want)[both].mean()
    assert iou > 0.97, iou
    assert diff < 4.0, diff  # 0..255 levels: 8-bit albedo and normals, another rasteriser
    assert errors(messages) == []


def test_playing_advances_the_shown_frame_with_the_audio_clock(page, server):
    page, messages = page
    ready(page, server.url + SIZE)
    st = state(page)
    assert st["shown"] == 0 and not st["playing"]
    page.click("#play")
    page.wait_for_function("window.vss.state().playing && window.vss.state().audioTime > 1.5",
                           timeout=20_000)
    samples = [state(page) for _ in range(3)]
    page.click("#play")  # pause
    page.wait_for_function("!window.vss.state().playing")
    fps = page.evaluate("window.vss.clip.fps")
    # paused, the frame shown is the one of the audio clock's time, exactly
    page.wait_for_function(
        f"(() => {{ const s = window.vss.state(); "
        f"return s.shown === Math.floor(s.audioTime * {fps} + 1e-6); }})()", timeout=10_000)
    end = state(page)
    assert end["audioTime"] > 1.5 and end["shown"] >= int(1.5 * fps)
    shown = [s["shown"] for s in samples] + [end["shown"]]
    assert shown == sorted(shown) and shown[-1] > shown[0]
    for s in samples:  # while playing, never ahead of the clock and not far behind it
        assert s["shown"] <= s["audioTime"] * fps + 1
        assert s["shown"] >= s["audioTime"] * fps - 0.5 * fps
    log = [k for k, _ in end["log"] if k >= 0]
    assert log == sorted(log) and len(set(log)) > 10
    assert errors(messages) == []


def test_clicking_a_join_on_the_timeline_shows_that_frame(page, server, synth):
    page, messages = page
    ready(page, server.url + SIZE)
    joins = page.evaluate("window.vss.timeline.joins")
    assert len(joins) >= 3
    i = len(joins) // 2
    k = joins[i]
    x = page.evaluate(f"window.vss.timeline.joinX({i})")
    box = page.locator("#timeline").bounding_box()
    before = shot(page)
    page.mouse.click(box["x"] + x, box["y"] + box["height"] / 2)
    page.wait_for_function(f"window.vss.state().shown === {k}", timeout=10_000)
    with open(synth[2] / "manifest.csv", newline="") as fh:
        row = list(csv.DictReader(fh))[k]
    assert int(row["jump"]) == 1
    status = page.inner_text("#status")
    assert f"frame {k} of" in status and f"{row['session']}:{row['source_frame']}" in status
    assert page.evaluate("document.body.dataset.frame") == str(k)
    assert np.abs(shot(page) - before).mean() > 0.5  # another frame is drawn
    # hovering the join tells its provenance and cost
    page.mouse.move(box["x"] + x, box["y"] + box["height"] / 2 + 1)
    tip = page.inner_text("#tip")
    assert f"frame {k} " in tip and f"{row['session']}:{row['source_frame']}" in tip
    assert "join, cost -ln P = " in tip and f"/{row['target_phone']}/" in tip
    assert errors(messages) == []


def test_toggles_head_motion_display_modes_side_by_side_and_loop(page, server):
    page, messages = page
    ready(page, server.url + SIZE)
    moving = shot(page)
    assert state(page)["angles"] != [0, 0, 0]
    page.uncheck("#head-motion")
    still = shot(page)
    assert state(page)["angles"] == [0, 0, 0]
    assert np.abs(moving - still).mean() > 0.3
    page.select_option("#mode", "shaded")
    shaded = shot(page)
    m = face_mask(shaded)
    assert np.abs(shaded[m][:, 0] - shaded[m][:, 2]).mean() < 2  # grey: no albedo
    page.select_option("#mode", "wireframe")
    wire = shot(page)
    mw = face_mask(wire)
    assert mw.mean() > 0.3 * m.mean() and (mw & m).sum() > 0.9 * mw.sum()  # the face's lines
    assert np.abs(wire - shaded).mean() > 1
    page.select_option("#mode", "texture")
    # side by side with the captured sentence: a face in each half
    assert page.is_visible("#side-label")
    page.check("#side")
    page.wait_for_function("window.vss.state().shownRef === 0", timeout=10_000)
    side = shot(page)
    left, right = face_mask(side[:, :240]), face_mask(side[:, 240:])
    assert left.mean() > 0.1 and right.mean() > 0.1
    assert "captured rig-s001:0" in page.inner_text("#label-ref")
    page.uncheck("#side")
    # loop a range shift-dragged on the timeline
    box = page.locator("#timeline").bounding_box()
    n = state(page)["n"]
    x0 = box["x"] + box["width"] * 20.5 / n
    x1 = box["x"] + box["width"] * 34.5 / n
    y = box["y"] + 10
    page.keyboard.down("Shift")
    page.mouse.move(x0, y)
    page.mouse.down()
    page.mouse.move(x1, y, steps=5)
    page.mouse.up()
    page.keyboard.up("Shift")
    assert page.evaluate("window.vss.loopRange") == [20, 35]
    page.check("#loop")
    page.click("#play")
    page.wait_for_function("window.vss.state().log.some(([k]) => k === -1)", timeout=20_000)
    page.wait_for_timeout(700)
    page.click("#play")
    log = [k for k, _ in state(page)["log"] if k >= 0]
    assert log and all(20 <= k < 35 for k in log)
    assert errors(messages) == []


def test_a_missing_or_malformed_folder_gives_a_clear_page(page, synth, tmp_path):
    page, _ = page
    copy = tmp_path / "s"
    shutil.copytree(synth[2], copy)
    with ViewerServer(make_app(copy)).start() as srv:
        (copy / "manifest.csv").rename(copy / "manifest.bak")
        ready(page, srv.url)
        assert page.evaluate("document.body.dataset.state") == "error"
        text = page.inner_text("#error")
        assert f"{copy}/manifest.csv: missing" in text
        assert "expected a synthesis folder written by 'vss synthesize'" in text
        (copy / "manifest.bak").rename(copy / "manifest.csv")
        ready(page, srv.url)
        assert page.evaluate("document.body.dataset.state") == "ready"
        # a frame that went bad while shown (one not fetched yet): the status line names it
        n = state(page)["n"]
        bad = sorted((copy / "frames").iterdir())[n - 2]
        bad.write_bytes(b"garbage")
        box = page.locator("#timeline").bounding_box()
        page.mouse.click(box["x"] + box["width"] * (n - 1.5) / n, box["y"] + 5)
        page.wait_for_function("document.querySelector('#status').textContent"
                               ".includes('not a readable OpenEXR')", timeout=10_000)
        assert str(bad) in page.inner_text("#status")
        shutil.rmtree(copy)
        ready(page, srv.url)
        assert "does not exist" in page.inner_text("#error")


def test_the_corpus_page_browses_sentences_and_units_with_their_audio(page, synth):
    page, messages = page
    _, corpus, _ = synth
    with ViewerServer(make_app(corpus=corpus)).start() as srv:
        ready(page, srv.url + SIZE)
        info = json.loads(page.evaluate("JSON.stringify(window.vss.info)"))
        assert page.is_visible("#browse")
        page.click("[data-tab=sentences]")
        items = page.locator("#list li")
        assert items.count() == len(info["sentences"])
        s = info["sentences"][2]
        items.nth(2).click()
        page.wait_for_function(f"window.vss.state().n === {s['n_frames']} && "
                               "window.vss.state().shown === 0", timeout=10_000)
        assert s["name"] in page.inner_text("#status")
        img = shot(page)
        assert face_mask(img).mean() > 0.1
        assert state(page)["audioTime"] is not None
        page.click("#play")
        page.wait_for_function("window.vss.state().shown > 10", timeout=20_000)
        page.click("#play")
        page.click("[data-tab=units]")
        page.fill("#filter", "/m/")
        texts = page.locator("#list li").all_inner_texts()
        assert texts and all("/m/" in t for t in texts)
        assert len(texts) == sum(p == "m" for p in info["units"]["phone"])
        page.locator("#list li").first.click()
        u = info["units"]["phone"].index("m")
        n = info["units"]["end"][u] - info["units"]["start"][u] + 1
        page.wait_for_function(f"window.vss.state().n === {n}", timeout=10_000)
    assert errors(messages) == []


def test_recorded_head_translation_moves_the_face_as_the_preview_does(page, synth, tmp_path):
    page, messages = page
    copy = tmp_path / "s"
    shutil.copytree(synth[2], copy)
    info = json.loads((copy / "synthesis.json").read_text())
    n = info["n_frames"]
    info["head_motion"] = [[0.0, 0.0, 0.0]] * n
    info["head_translation_mm"] = [[30.0, -20.0, 0.0]] * n  # right and up in the image
    (copy / "synthesis.json").write_text(json.dumps(info))
    with ViewerServer(make_app(copy)).start() as srv:
        ready(page, srv.url + SIZE)
        moved = face_mask(shot(page))
        page.uncheck("#head-motion")
        still = face_mask(shot(page))
    (ry, rx), (sy, sx) = (np.argwhere(m).mean(axis=0) for m in (moved, still))
    # 30 mm at ~580 mm with a 24 degree field of view over 480 px: about 58 px
    px_per_mm = 240 / np.tan(np.radians(12)) / float(SynthesisSource(copy).pivot_mm())
    assert rx - sx == pytest.approx(30 * px_per_mm, rel=0.15)
    assert sy - ry == pytest.approx(20 * px_per_mm, rel=0.15)
    assert errors(messages) == []


def _buffer_width(page) -> int:
    return page.evaluate("document.getElementById('view').width")


def test_auto_resolution_lowers_the_drawing_buffer_only_while_playing(page, server):
    """Playback resolution "auto": the first play starts at the largest scale whose timed
    full-resolution draw fits 0.6 of a frame's time (its frames all loaded; half of it
    when they stream as it plays, below); a scale learned (here: set, as a slow
    machine would have learned it) applies while playing only, and "full" never scales."""
    page, messages = page
    ready(page, server.url + SIZE)
    dpr = page.evaluate("window.devicePixelRatio || 1")
    full = round(480 * dpr)
    assert _buffer_width(page) == full
    fps = page.evaluate("window.vss.clip.fps")
    # 1. calibration at the first play
    page.click("#play")
    page.wait_for_function("window.vss.state().playing && window.vss.state().drawMs !== null",
                           timeout=20_000)
    st = state(page)
    # the test clip fits the page's buffer: it played loaded, the draw given 0.6 of a frame
    assert st["playWhole"] and st["playBudget"] == 0.6
    scales, budget = [1, 0.75, 0.5], st["playBudget"] * 1000 / fps
    fits = [s for s in scales if st["drawMs"] * s * s <= budget]
    start = fits[0] if fits else scales[-1]
    assert st["drawMs"] > 0 and st["playScale"] <= start
    assert st["scale"] == st["playScale"]
    assert _buffer_width(page) == round(480 * dpr * st["scale"])
    page.click("#play")
    page.wait_for_function("!window.vss.state().playing")
    settle(page)
    assert _buffer_width(page) == full and state(page)["scale"] == 1
    # 2. a learned half scale: half the pixels' width while playing, full when paused
    page.evaluate("window.vss.scaleStep = 2")
    page.click("#play")
    page.wait_for_function("window.vss.state().playing")
    settle(page)
    assert _buffer_width(page) == round(480 * dpr * 0.5)
    assert face_mask(shot(page)).mean() > 0.05  # the face, upscaled, fills the canvas
    page.click("#play")
    page.wait_for_function("!window.vss.state().playing")
    settle(page)
    assert _buffer_width(page) == full
    # 3. "full": never scaled
    page.select_option("#quality", "full")
    page.click("#play")
    page.wait_for_function("window.vss.state().playing")
    settle(page)
    assert _buffer_width(page) == full and state(page)["scale"] == 1
    page.click("#play")
    page.wait_for_function("!window.vss.state().playing")
    assert errors(messages) == []


def hold_fetching(page, keep: int) -> tuple[int, int]:
    """Stop the page fetching frames (what is in flight lands first) and forget every
    loaded frame but ``keep``; returns (frames fetched so far, frames forgotten)."""
    return page.evaluate("""async (keep) => { const s = window.vss.store; s.maxInflight = 0;
        await Promise.allSettled([...s.pending.values()]);
        const gone = [...s.done.keys()].filter((k) => k !== keep);
        for (const k of gone) s.done.delete(k);
        return [s.fetched, gone.length]; }""", keep)


def resume_fetching(page):
    page.evaluate("() => { const s = window.vss.store; s.maxInflight = 4; s.pump(); }")


def _frame_bytes(page) -> int:
    return page.evaluate("window.vss.frameBytes()")


def test_a_play_starts_once_its_frames_are_loaded_and_then_fetches_none(page, server):
    """The page loads the frames ahead of the playhead while paused; a play whose range
    fits its buffer waits for all of them ("buffering", cancelled by pause) and fetches
    nothing while it plays."""
    page, messages = page
    ready(page, server.url + SIZE)
    n = page.evaluate("window.vss.clip.n_frames")
    # a play that finds its frames missing waits, and pause cancels it: fetching held
    f0, gone = hold_fetching(page, 0)
    page.evaluate("() => { window.vss.play(); }")
    settle(page)
    st = state(page)
    assert st["buffering"] and not st["playing"] and st["loaded"] == 1
    assert page.evaluate("document.body.dataset.state") == "buffering"
    assert page.inner_text("#status").startswith(f"buffering: 1 of {n} frames loaded")
    page.click("#play")  # pause while buffering
    settle(page)
    st = state(page)
    assert not st["buffering"] and not st["playing"]
    assert page.evaluate("document.body.dataset.state") == "ready"
    assert page.inner_text("#status").startswith("frame 0 of")  # no stale "buffering"
    # fetching again: the play starts when every frame is in, and fetches none as it plays
    resume_fetching(page)
    page.click("#play")
    page.wait_for_function("window.vss.state().playing", timeout=30_000)
    start = state(page)
    assert start["loaded"] == n and start["playWhole"] and start["bufferedAtPlay"] < n
    assert gone > 0 and start["fetched"] == f0 + n - 1  # each missing frame once
    page.wait_for_function("!window.vss.state().playing", timeout=60_000)
    end = state(page)
    assert end["fetched"] == start["fetched"]
    drawn = [k for k, _ in end["log"] if k >= 0]
    assert drawn == sorted(drawn) and drawn[-1] == n - 1
    assert errors(messages) == []


def test_the_page_loads_no_more_frames_than_its_buffer_holds(page, server):
    """A buffer smaller than the clip (?buffer_mb=; halved while the reference is shown
    side by side): paused, the page holds at most that many frames, those ahead of the
    playhead; a play starts after two seconds of them
    (or the buffer, if less) and streams the rest."""
    page, messages = page
    ready(page, server.url + SIZE)
    per, n, fps = _frame_bytes(page), *page.evaluate("[window.vss.clip.n_frames, window.vss.clip.fps]")
    size = 12
    assert n > size + 8
    ready(page, server.url + SIZE + f"&buffer_mb={(size + 0.5) * per / 2**20}")
    page.wait_for_function(f"window.vss.state().loaded === {size}", timeout=30_000)
    page.wait_for_timeout(500)  # nothing more arrives
    st = state(page)
    assert st["bufferSize"] == size and st["loaded"] == size and st["fetched"] == size - 1
    if page.evaluate("!!window.vss.clip.reference"):  # side by side: half each (>= 8)
        page.check("#side")
        settle(page)
        st = state(page)
        assert st["bufferSize"] == max(8, size // 2) and st["loaded"] == st["bufferSize"]
        assert page.evaluate("window.vss.refStore.size") == st["bufferSize"]
        page.uncheck("#side")
        settle(page)
        assert state(page)["bufferSize"] == size
        page.wait_for_function(f"window.vss.state().loaded === {size}", timeout=30_000)
        page.wait_for_timeout(500)
        st = state(page)
        assert st["loaded"] == size
    f0 = st["fetched"]
    page.evaluate("window.vss.seek(5)")
    page.wait_for_function(f"window.vss.state().fetched === {f0 + 5}", timeout=30_000)
    page.wait_for_timeout(500)
    held = page.evaluate("[...window.vss.store.done.keys()].sort((a, b) => a - b)")
    assert held == list(range(5, 5 + size))  # the frames behind the playhead went first
    # a streamed play waits for two seconds of frames, or the buffer when that is less
    hold_fetching(page, 5)
    page.click("#play")
    settle(page)
    assert state(page)["buffering"]
    resume_fetching(page)
    page.wait_for_function("window.vss.state().playing", timeout=30_000)
    st = state(page)
    assert not st["playWhole"] and st["loaded"] == min(size, round(2 * fps))
    page.wait_for_function("!window.vss.state().playing", timeout=60_000)
    end = state(page)
    assert end["fetched"] > f0 + 5 and end["loaded"] <= size  # streamed, bounded
    assert [k for k, _ in end["log"] if k >= 0][-1] == n - 1
    # paused at the end, the page loads what the next play starts with: the first frames
    page.wait_for_function("window.vss.store.has(0)", timeout=30_000)
    page.wait_for_timeout(500)
    held = page.evaluate("[...window.vss.store.done.keys()].sort((a, b) => a - b)")
    assert held == list(range(size - 1)) + [n - 1]
    assert errors(messages) == []


def test_frames_ahead_of_the_playhead_are_kept_over_those_behind_it(page, server):
    """Eviction: the frames a play will show next are kept even when frames behind the
    playhead were used more recently; while playing, the window ahead stays kept when
    its nearest frames are too late to fetch."""
    page, messages = page
    ready(page, server.url + SIZE)
    evicted = page.evaluate("""async () => {
        const { FrameStore } = await import("/static/frames.js");
        const s = new FrameStore((k) => `/api/frame/main/${k}`, 100, { size: 4 });
        s.maxInflight = 0;
        for (const k of [10, 11, 12, 13]) s.put(k, { k });
        s.get(10);                        // 10, behind the playhead, used last
        s.want([14], [11, 12, 13, 14]);   // playhead at 11: 11..14 kept
        s.put(14, { k: 14 });
        const a = [...s.done.keys()].sort((x, y) => x - y);
        s.want([], [15, 11, 12, 13, 14]); // all kept (15 next): the farthest ahead goes
        s.put(15, { k: 15 });
        return [a, [...s.done.keys()].sort((x, y) => x - y)]; }""")
    assert evicted == [[11, 12, 13, 14], [11, 12, 13, 15]]
    # the viewer's wish while playing: the window kept whole, its near end not fetched
    keep, fetch, size = page.evaluate("""() => { const v = window.vss;
        v.store.latency = 0.2;  // 5 frames at 25 fps
        const w = v.window(10);
        return [[10, ...w], v.fetchable(w, true), v.store.size]; }""")
    fps, n = page.evaluate("[window.vss.clip.fps, window.vss.clip.n_frames]")
    late = int(0.2 * fps + 1e-9)
    assert keep == list(range(10, min(10 + size, n))) and fetch == keep[1 + late:]
    assert errors(messages) == []


def test_buffering_follows_a_seek_and_does_not_wait_for_a_frame_that_failed(page, server):
    """A seek while a play buffers moves where it starts (and what it waits for); a frame
    that cannot be fetched does not hold the play back."""
    page, messages = page
    bad = 30
    page.route(f"**/api/frame/main/{bad}", lambda route: route.fulfill(
        status=500, content_type="application/json", body=json.dumps({"error": "broken"})))
    ready(page, server.url + SIZE)
    n = page.evaluate("window.vss.clip.n_frames")
    hold_fetching(page, 0)
    page.click("#play")
    settle(page)
    assert state(page)["buffering"]
    page.evaluate("window.vss.seek(20)")
    settle(page)
    status = page.inner_text("#status")  # (the seek fetches frame 20 itself)
    assert status.startswith("buffering: ") and f" of {n - 20} frames loaded" in status
    resume_fetching(page)
    page.wait_for_function("window.vss.state().playing", timeout=30_000)
    st = state(page)
    held = page.evaluate("[...window.vss.store.done.keys()].sort((a, b) => a - b)")
    assert held == [0] + [k for k in range(20, n) if k != bad]  # 0: still there
    assert st["playing"] and page.evaluate(f"window.vss.store.errors.has({bad})")
    page.wait_for_function("!window.vss.state().playing", timeout=60_000)
    drawn = [k for k, _ in state(page)["log"] if k >= 0]
    assert drawn[0] > 20 and drawn[-1] == n - 1 and bad not in drawn
    assert [m for m in errors(messages) if "status of 500" not in str(m)] == []
