"""The viewer's "Say:" (``POST /api/say``) and the warm synthesizer behind it.

On a small built rig corpus: the server's plan is the one ``Planner.plan`` makes
directly (same units, same frames, same manifest rows; its joins and costs against
the unit graph read whole), the frames it serves are ``PlaybackFrames``' frames in the
viewer's wire format, the speech is served, every bad request gets a clear JSON
error, requests one after another work and one during another is refused, nothing
is written into the corpus and the temporary folder goes at shutdown.  Then the page
in headless Chromium: type, press Say, the utterance plays; a bad word is shown."""

from __future__ import annotations

import io
import json
import urllib.error
import urllib.request
import wave

import numpy as np
import pytest
from conftest import http_get as get
from conftest import tree_digest, viewer_synthesis
from PIL import Image
from typer.testing import CliRunner

from vss_core.capture.labels import PhoneIntervals
from vss_core.cli import app as cli
from vss_core.corpus.frames import FrameFetcher
from vss_core.corpus.versions import current_version, open_stage
from vss_core.errors import SynthesisBusyError, SynthesisInputError
from vss_core.graph.store import read_graph, read_stitch_offsets, read_units
from vss_core.params import RenderParams
from vss_core.synthesis.planning import Planner
from vss_core.synthesis.playback import PlaybackFrames
from vss_core.synthesis.targets import prepare_target
from vss_core.synthesis.warm import MAX_TEXT_CHARS, WarmSynthesizer, check_text
from vss_core.viewer import ViewerServer, make_app
from vss_core.viewer.say import KEEP, MAX_BODY_BYTES, parse_request
from vss_core.viewer.wire import decode_frame, encode_frame

SENTENCE = "The quick brown fox jumps over the lazy dog."
runner = CliRunner()


@pytest.fixture(scope="module")
def synth(tmp_path_factory):
    return viewer_synthesis(tmp_path_factory.mktemp("viewer-say"))


@pytest.fixture(scope="module")
def server(synth):
    _, corpus, _ = synth
    with ViewerServer(make_app(corpus=corpus)).start() as srv:
        yield srv


def post(url, obj=None, raw: bytes | None = None, headers=None):
    """(status, headers, JSON body) of a POST."""
    data = raw if raw is not None else json.dumps(obj).encode()
    req = urllib.request.Request(url, data=data, method="POST",
                                 headers={"Content-Type": "application/json"} | (headers or {}))
    try:
        with urllib.request.urlopen(req, timeout=120) as r:
            return r.status, dict(r.headers), json.loads(r.read())
    except urllib.error.HTTPError as err:
        return err.code, dict(err.headers), json.loads(err.read())


def expected_joins(rows, units, prob):
    """Joins and costs from the whole unit graph: unit switches whose frame jumps and
    that are not the capture's own next unit."""
    joins, costs = [], {}
    for k in range(1, len(rows)):
        a, b = rows[k - 1]["unit"], rows[k]["unit"]
        if a != b and rows[k]["jump"] and not (units.session[a] == units.session[b]
                                               and b == a + 1):
            joins.append(k)
            costs[k] = None if prob[a, b] == 0 else -np.log(float(prob[a, b]))
    return joins, costs


def said_target(clip) -> PhoneIntervals:
    t = clip["say"]["target"]
    return PhoneIntervals(np.array(t["start"]), np.array(t["end"]), tuple(t["phone"]),
                          tuple(t["phone"]), "server")


def check_clip_against_planner(clip, corpus, version, target, method="viterbi"):
    """The clip is what ``Planner.plan`` makes of ``target`` (a fresh planner, which
    reads the stored stitches) and its joins are those of the whole unit graph."""
    got = said_target(clip)
    assert got.phone == tuple(target.phone)
    np.testing.assert_array_equal(got.start, target.start)
    np.testing.assert_array_equal(got.end, target.end)
    direct = Planner(corpus, version).plan(target, method, warn=False)
    say = clip["say"]
    assert say["units"] == direct.path
    assert say["corpus_frames"] == direct.source.tolist()
    assert clip["n_frames"] == len(direct.rows)
    rows = clip["rows"]
    for k, r in enumerate(direct.rows):
        assert (rows["session"][k], rows["source_frame"][k], rows["phone"][k],
                rows["unit"][k], rows["jump"][k]) == (r["session"], r["source_frame"],
                                                      r["target_phone"], r["unit"], r["jump"])
    g = open_stage(corpus, "graph", version)
    joins, costs = expected_joins(direct.rows, read_units(g), read_graph(g).prob)
    assert clip["joins"] == joins
    assert set(clip["costs"]) == {str(k) for k in joins}
    for k, c in costs.items():
        got = clip["costs"][str(k)]
        assert (got is None) == (c is None)
        if c is not None:
            assert abs(got - c) < 2e-4, (k, got, c)  # rounded to 4 digits, float32 P
    return direct


# -- the library ------------------------------------------------------------------------

def test_check_text_refuses_what_cannot_be_said():
    assert check_text("  hello \n  there ") == "hello there"
    for bad, says in (("", "empty"), ("   \t", "empty"), (None, "expected a string"),
                      (42, "expected a string"),
                      ("a" * (MAX_TEXT_CHARS + 1), f"at most {MAX_TEXT_CHARS}")):
        with pytest.raises(SynthesisInputError, match=says):
            check_text(bad)
    assert check_text("a" * MAX_TEXT_CHARS) == "a" * MAX_TEXT_CHARS


def test_parse_request_names_what_is_wrong():
    assert parse_request(b'{"text": "hi"}') == {"text": "hi", "tts": True, "method": "viterbi"}
    assert parse_request(b'{"text": "hi", "tts": false, "method": "paper"}') == \
        {"text": "hi", "tts": False, "method": "paper"}
    for body, says in ((b"{oops", "not JSON"), (b'["hi"]', "JSON list"),
                       (b'{"txt": "hi"}', "unknown keys ['txt']"), (b"{}", 'no "text"'),
                       (b'{"text": "hi", "tts": "yes"}', '"tts" is "yes"; expected a JSON '
                                                         'boolean'),
                       (b'{"text": 3}', '"text" is 3'), (b"\xff", "not JSON")):
        with pytest.raises(ValueError, match=says.replace("[", r"\[").replace("]", r"\]")):
            parse_request(body)


def test_held_stitch_offsets_are_the_stored_stitches(synth):
    _, corpus, _ = synth
    g = open_stage(corpus, "graph", current_version(corpus))
    units, graph = read_units(g), read_graph(g)
    held = read_stitch_offsets(g, units, rows=7)  # several blocks, one partial
    n = len(units)
    a, b = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    sf, st = held.lookup(a.ravel(), b.ravel())
    np.testing.assert_array_equal(sf.reshape(n, n), graph.stitch_from)
    np.testing.assert_array_equal(st.reshape(n, n), graph.stitch_to)
    assert held.nbytes == 2 * n * n  # a byte per pair and table


def test_a_held_planner_plans_what_a_fresh_one_plans(synth):
    _, corpus, _ = synth
    version = current_version(corpus)
    fresh, held = Planner(corpus, version), Planner(corpus, version, hold=True)
    for text in (SENTENCE, "Hello there, 42 people.", "oh"):
        _, target, _, _ = prepare_target(corpus, version=version, text=text, tts=False)
        for method in ("viterbi", "paper", "greedy", "random"):
            a = fresh.plan(target, method, warn=False)
            b = held.plan(target, method, warn=False)
            assert a.path == b.path and a.rows == b.rows, (text, method)
            np.testing.assert_array_equal(a.source, b.source)
        for kw in ({"exclude_sessions": ["rig-s001"]}, {"exclude_frames": [(0, 40)]}):
            assert fresh.plan(target, **kw, warn=False).rows == \
                held.plan(target, **kw, warn=False).rows
    prob = read_graph(open_stage(corpus, "graph", version)).prob
    a, b = np.nonzero(np.ones_like(prob, dtype=bool))
    np.testing.assert_allclose(held.prob_at(a, b), prob[a, b], rtol=1e-5, atol=0)
    np.testing.assert_array_equal(fresh.prob_at(a[:50], b[:50]), prob[a[:50], b[:50]])


def test_warm_synthesizer_keeps_the_last_utterances_and_cleans_up(synth, tmp_path):
    _, corpus, _ = synth
    work = tmp_path / "work"
    with WarmSynthesizer(corpus, workdir=work, keep=2) as w:
        assert w.seconds["load"] > 0 and w.seconds["warm"] > 0
        assert w.tts_error is None
        assert not (work / "warm").exists()
        made = [w.say(SENTENCE, tts=tts) for tts in (True, False, True)]
        assert [u.id for u in made] == [1, 2, 3]
        assert made[1].audio is None and made[0].audio is not None
        assert made[2].audio.is_file() and made[2].audio.parent == work / "u3"
        assert not (work / "u1").exists()  # dropped with its utterance
        with pytest.raises(SynthesisInputError, match=r"utterance 1 is not kept; .*\[2, 3\]"):
            w.utterance(1)
        assert w.utterance(3) is made[2]
        assert made[2].provenance["labels"] == "tts"
        assert made[1].provenance["labels"] == "dictionary"
        for u in made:
            assert u.seconds["plan"] > 0 and u.seconds["target"] > 0
        with pytest.raises(SynthesisInputError, match="method is 'viterb'"):
            w.say(SENTENCE, method="viterb")
        with pytest.raises(SynthesisInputError, match="out of range"):
            w.frame(10**6)
        # one at a time: a request while another runs is refused, not queued
        assert w._busy.acquire(blocking=False)
        try:
            with pytest.raises(SynthesisBusyError, match="one request at a time"):
                w.say(SENTENCE, tts=False)
        finally:
            w._busy.release()
        assert w.say(SENTENCE, tts=False).id == 4  # a refused request used no id
    assert not work.exists()
    with pytest.raises(SynthesisInputError, match="closed"):
        w.say(SENTENCE, tts=False)
    w.close()  # idempotent


def test_a_user_dictionary_lets_a_new_word_be_said(synth, tmp_path):
    _, corpus, _ = synth
    words = tmp_path / "words.dict"
    words.write_text("florbnitz F L AO1 R B N IH0 T S\n")
    with WarmSynthesizer(corpus, workdir=tmp_path / "w", warm=False) as plain:
        with pytest.raises(ValueError, match="'florbnitz'"):
            plain.say("a florbnitz", tts=False)
    with WarmSynthesizer(corpus, workdir=tmp_path / "w", dictionary=words, warm=False) as w:
        u = w.say("a florbnitz", tts=False)
        assert "f" in u.target.phone and "b" in u.target.phone


# -- the server -------------------------------------------------------------------------

def test_say_plans_what_the_planner_plans_and_serves_its_frames(server, synth):
    _, corpus, _ = synth
    version = current_version(corpus)
    info = json.loads(get(server.url + "api/info")[2])
    assert info["say"]["available"] and info["say"]["max_chars"] == MAX_TEXT_CHARS
    st, _, clip = post(server.url + "api/say", {"text": SENTENCE, "tts": False,
                                                "method": "viterbi"})
    assert st == 200, clip
    _, target, _, _ = prepare_target(corpus, version=version, text=SENTENCE, tts=False)
    direct = check_clip_against_planner(clip, corpus, version, target)
    assert clip["audio"] is None and clip["say"]["labels"] == "dictionary"
    sec = clip["say"]["seconds"]
    assert 0 < sec["plan"] and 0 < sec["target"] and sec["plan"] + sec["target"] <= \
        sec["request"]
    assert clip["fps"] == direct.fps and len(clip["head_motion"]) == clip["n_frames"]
    # frames: the stabilised corpus frames of the plan, in the viewer's wire format
    play, raw = PlaybackFrames(corpus, version), FrameFetcher(corpus)
    assert play.stabilised
    render = RenderParams()
    uid, n = clip["say"]["id"], clip["n_frames"]
    moved = 0
    for k in sorted({0, 1, n // 3, n // 2, n - 1}):
        f = direct.source[k]
        st, hdr, body = get(server.url + f"api/{clip['frame_url']}{k}")
        assert st == 200 and hdr["Content-Type"] == "application/octet-stream"
        d, t = play(f)
        (fy, fx), (H, W) = render.field_mm, d.shape
        assert body == encode_frame(d, t, (fy / H, fx / W), render.normal_smooth_px)
        moved += not np.array_equal(decode_frame(body)["valid"], np.isfinite(raw(f)[0]))
    assert moved  # stabilised: not the captured frame as stored
    first = next(k for k in range(n) if np.isfinite(play(direct.source[k])[0]).any())
    assert clip["pivot_mm"] == pytest.approx(float(np.nanmedian(play(direct.source[first])[0])))
    for bad in (f"api/frame/say/{uid}/{n}", "api/frame/say/999/0", f"api/audio/say/{uid}"):
        st, _, body = get(server.url + bad)
        assert st == 404, bad
        assert json.loads(body)["error"]
    assert "no audio" in json.loads(get(server.url + f"api/audio/say/{uid}")[2])["error"]


def test_say_with_speech_serves_the_speech_and_plans_its_alignment(server, synth, tmp_path):
    _, corpus, _ = synth
    version = current_version(corpus)
    st, _, clip = post(server.url + "api/say", {"text": SENTENCE})
    assert st == 200, clip
    assert clip["say"]["labels"] == "tts"
    _, mine, _, _ = prepare_target(corpus, version=version, text=SENTENCE, tts=True,
                                   tts_dir=tmp_path)
    # eSpeak NG carries state from one utterance to the next in a process, so the same
    # text comes out a few samples different each time and its alignment moves by a
    # frame or two (a short pause between words may come or go): the plan is checked
    # exactly on the target the server planned, and that target against an alignment
    # made here, phone for phone where speech is
    target = said_target(clip)
    speech = [k for k, p in enumerate(target.phone) if p != "sil"]
    mine_speech = [k for k, p in enumerate(mine.phone) if p != "sil"]
    assert [target.phone[k] for k in speech] == [mine.phone[k] for k in mine_speech]
    assert np.abs(target.end[speech] - mine.end[mine_speech]).max() <= 0.1
    check_clip_against_planner(clip, corpus, version, target)
    st, hdr, wav = get(server.url + f"api/{clip['audio']['url']}")
    assert st == 200 and hdr["Content-Type"] == "audio/wav"
    held = server.app.speaker._tmp / f"u{clip['say']['id']}" / "tts.wav"
    assert wav == held.read_bytes()  # the speech the target was aligned to
    # eSpeak NG's output can differ by a few samples from one call to the next
    assert abs(len(wav) - len((tmp_path / "tts.wav").read_bytes())) < 0.01 * len(wav)
    with wave.open(io.BytesIO(wav)) as w:
        seconds = w.getnframes() / w.getframerate()
    assert seconds >= target.last_end - 1 / clip["fps"]
    st, hdr, part = get(server.url + f"api/{clip['audio']['url']}",
                        {"Range": "bytes=100-199"})
    assert st == 206 and part == wav[100:200]


def test_bad_requests_get_clear_json_errors(server):
    url = server.url + "api/say"
    cases = [
        ({"text": ""}, 400, "text is empty"),
        ({"text": "   "}, 400, "text is empty"),
        ({"text": "a" * (MAX_TEXT_CHARS + 1)}, 400, f"expected at most {MAX_TEXT_CHARS}"),
        ({"text": "hello", "method": "best"}, 400, "method is 'best'; expected one of"),
        ({"text": "the florbnitz zorbled", "tts": False}, 400,
         "words 'florbnitz', 'zorbled' are not in CMUdict"),
        ({"text": "the florbnitz", "tts": True}, 400, "word 'florbnitz' is not in CMUdict"),
        ({"words": "hello"}, 400, "unknown keys ['words']"),
        ({"text": "hello", "tts": 1}, 400, '"tts" is 1; expected a JSON boolean'),
        (["hello"], 400, "the body is a JSON list"),
    ]
    for body, status, says in cases:
        st, _, ans = post(url, body)
        assert st == status and says in ans["error"], (body, st, ans)
    st, _, ans = post(url, raw=b"text=hello")
    assert st == 400 and "not JSON" in ans["error"]
    st, _, ans = post(url, raw=b"x" * (MAX_BODY_BYTES + 1))
    assert st == 413 and str(MAX_BODY_BYTES) in ans["error"]
    st, _, ans = post(server.url + "api/clip", {"text": "hello"})
    assert st == 404 and "POST goes to /api/say" in ans["error"]


def test_requests_one_after_another_and_one_during_another(server):
    url = server.url + "api/say"
    ids = []
    for text in ("Hello there.", "How are you?", "Fine, thanks.", "Good to hear.",
                 "See you soon."):
        st, _, clip = post(url, {"text": text, "tts": False})
        assert st == 200, clip
        ids.append(clip["say"]["id"])
        assert get(server.url + f"api/{clip['frame_url']}0")[0] == 200
    assert ids == sorted(ids) and len(set(ids)) == len(ids)
    kept, dropped = ids[-KEEP:], ids[:-KEEP]
    for uid in kept:
        assert get(server.url + f"api/frame/say/{uid}/0")[0] == 200
    st, _, body = get(server.url + f"api/frame/say/{dropped[-1]}/0")
    assert st == 404 and "is not kept" in json.loads(body)["error"]
    # a request while another is being made: refused at once, clearly
    busy = server.app.speaker.synthesizer()._busy
    assert busy.acquire(blocking=False)
    try:
        st, hdr, ans = post(url, {"text": "Hello.", "tts": False})
    finally:
        busy.release()
    assert st == 503 and ans["busy"] is True and hdr["Retry-After"] == "1"
    assert "another utterance is being synthesised" in ans["error"]
    assert post(url, {"text": "Hello.", "tts": False})[0] == 200


def test_nothing_is_written_into_the_corpus_and_the_temp_folder_goes(synth):
    _, corpus, _ = synth
    before = tree_digest(corpus)
    app = make_app(corpus=corpus)
    with ViewerServer(app).start() as srv:
        st, _, clip = post(srv.url + "api/say", {"text": SENTENCE})
        assert st == 200, clip
        tmp = app.speaker._tmp
        assert (tmp / f"u{clip['say']['id']}" / "tts.wav").is_file()
    assert not tmp.exists()
    assert tree_digest(corpus) == before


def test_a_synthesis_view_has_no_say(synth):
    _, _, out = synth
    with ViewerServer(make_app(out)).start() as srv:
        info = json.loads(get(srv.url + "api/info")[2])
        assert info["say"] == {"available": False, "why": info["say"]["why"]}
        st, _, ans = post(srv.url + "api/say", {"text": "hello"})
        assert st == 404 and "vss view --corpus" in ans["error"]
        assert get(srv.url + "api/frame/say/1/0")[0] == 404


def test_view_dictionary_needs_a_corpus(synth, tmp_path):
    _, _, out = synth
    words = tmp_path / "w.dict"
    words.write_text("zorble Z AO1 R B AH0 L\n")
    res = runner.invoke(cli, ["view", str(out), "--dictionary", str(words), "--no-open"])
    assert res.exit_code == 2 and "--dictionary needs --corpus" in res.output
    bad = tmp_path / "bad.dict"
    bad.write_text("zorble\n")
    _, corpus, _ = synth
    res = runner.invoke(cli, ["view", "--corpus", str(corpus), "--dictionary", str(bad),
                              "--no-open"])
    assert res.exit_code == 1 and "has no phones" in res.output


# -- the page ---------------------------------------------------------------------------

def test_the_page_says_typed_text_and_plays_it(server, tmp_path):
    from vss_core.viewer.headless import chromium, errors, new_page

    with chromium() as ctx:
        page, messages = new_page(ctx)
        page.goto(server.url + "?size=480x480")
        page.wait_for_function("['ready', 'error'].includes(document.body.dataset.state)",
                               timeout=60_000)
        assert page.is_visible("#say")
        before = page.evaluate("window.vss.clip.n_frames")
        page.fill("#say-text", SENTENCE)
        page.click("#say-go")
        page.wait_for_function("document.body.dataset.said !== undefined", timeout=120_000)
        clip = json.loads(page.evaluate("JSON.stringify(window.vss.clip)"))
        uid = clip["say"]["id"]
        assert page.evaluate("document.body.dataset.said") == str(uid)
        assert clip["n_frames"] != before and clip["audio"] is not None
        log = page.evaluate("window.vss.sayLog")[-1]
        assert log["pressed"] < log["answered"] < log["firstFrame"]
        page.wait_for_function("window.vss.state().playing", timeout=20_000)

        def shot():
            page.evaluate("() => new Promise(r => requestAnimationFrame(() => "
                          "requestAnimationFrame(r)))")
            box = page.locator("#view").bounding_box()
            return np.asarray(Image.open(io.BytesIO(page.screenshot(clip=box)))
                              .convert("RGB")).astype(np.int16), page.evaluate(
                                  "window.vss.state().shown")

        a, ka = shot()
        page.wait_for_function(f"window.vss.state().shown > {ka + 8}", timeout=20_000)
        b, kb = shot()
        Image.fromarray(b.astype(np.uint8)).save(tmp_path / "say.png")
        page.screenshot(path=str(tmp_path / "say-page.png"))
        assert kb > ka
        g = round(RenderParams().background * 255)
        face = np.abs(b - g).max(axis=-1) > 10
        assert 0.1 < face.mean() < 0.9  # the face, not an empty canvas
        assert np.abs(a - b).max(axis=-1).mean() > 0.5  # the mouth moved: pixels changed
        status = page.inner_text("#say-status")
        assert f"#{uid}" in status and "plan" in status and "first frame" in status
        assert page.evaluate("window.vss.timeline.joins") == clip["joins"]
        assert errors(messages) == [], errors(messages)
        # a word no dictionary knows: the page says which (and the browser logs the 400)
        page.fill("#say-text", "the florbnitz")
        page.click("#say-go")
        page.wait_for_function("document.body.dataset.say === 'error'", timeout=60_000)
        assert "'florbnitz' is not in CMUdict" in page.inner_text("#say-status")
        assert page.evaluate("document.querySelector('#say-status').classList"
                             ".contains('error')")
        assert page.evaluate("window.vss.clip.say.id") == uid  # still the last utterance
        assert [m[1] for m in errors(messages)] == [
            "Failed to load resource: the server responded with a status of 400 (Bad Request)"]
