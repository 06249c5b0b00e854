"""The Prefect flows under ``prefect_test_harness``: build-corpus (first build, nothing
new, incremental rebuild, artifacts, bad inbox) and synthesize (outputs, versions)."""

from __future__ import annotations

import json
import logging
import os
import shutil

import pytest
from conftest import staged_inbox

os.environ.setdefault("PREFECT_SERVER_ANALYTICS_ENABLED", "false")

from prefect.testing.utilities import prefect_test_harness  # noqa: E402

from vss_core.corpus.store import corpus_lock  # noqa: E402
from vss_core.corpus.versions import current_version, list_versions  # noqa: E402
from vss_core.errors import CaptureFormatError, CorpusLockedError, CorpusVersionError  # noqa: E402
from vss_core.render.video import probe_mp4  # noqa: E402
from vss_core.rig.capture import write_capture_set  # noqa: E402
from vss_core.rig.params import RigParams  # noqa: E402

SMALL = RigParams(depth_shape=(40, 40), texture_shape=(64, 64))


@pytest.fixture(scope="module")
def harness():
    with prefect_test_harness(server_startup_timeout=180):
        yield


@pytest.fixture(scope="module")
def inbox(tmp_path_factory):
    """Three small sessions; the third is held back to arrive later."""
    root = tmp_path_factory.mktemp("flows")
    staged, inbox = staged_inbox(root, seed=5)
    return root, staged, inbox


def _artifacts(key: str):
    from prefect.client.orchestration import get_client
    from prefect.client.schemas.filters import ArtifactFilter, ArtifactFilterKey

    with get_client(sync_client=True) as client:
        return client.read_artifacts(
            artifact_filter=ArtifactFilter(key=ArtifactFilterKey(any_=[key])))


class _Records(logging.Handler):
    def __init__(self):
        super().__init__(logging.INFO)
        self.messages = []

    def emit(self, record):
        self.messages.append(record.getMessage())


def test_build_corpus_flow_first_build_nothing_new_then_incremental(harness, inbox):
    from flows.build_corpus import build_corpus

    root, staged, box = inbox
    corpus = root / "corpus.zarr"
    res = build_corpus(str(box), str(corpus), n_components=8)
    assert res["version"] == "v0001" and res["mode"] == "full"
    assert sorted(res["added"]) == ["rig-s000", "rig-s001"]
    assert current_version(corpus) == "v0001"
    arts = _artifacts("build-corpus-zarr")
    assert arts and "v0001" in arts[0].data and "Unit graph" in arts[0].data
    # a scheduled run with nothing new: no new version, says so
    records = _Records()
    logger = logging.getLogger("prefect.flow_runs")
    logger.addHandler(records)
    try:
        res = build_corpus(str(box), str(corpus), n_components=8)
    finally:
        logger.removeHandler(records)
    assert res["mode"] == "unchanged" and res["version"] == "v0001"
    assert list_versions(corpus) == ["v0001"]
    assert any(m.startswith("nothing new") for m in records.messages), records.messages
    # a new session arrives: ingested alone, incremental version (a tiny corpus: the
    # new session's drift is above the default threshold, so the test raises it)
    shutil.copytree(staged / "rig-s002", box / "rig-s002")
    res = build_corpus(str(box), str(corpus), n_components=8, drift_threshold=50.0)
    assert res["added"] == ["rig-s002"]
    assert res["version"] == "v0002" and res["mode"] == "incremental"
    assert current_version(corpus) == "v0002"


def test_build_corpus_flow_refuses_a_missing_inbox(harness, tmp_path, monkeypatch):
    import vss_core.capture.session as session_mod
    from flows.build_corpus import build_corpus

    calls = []
    real = session_mod.discover_sessions
    monkeypatch.setattr(session_mod, "discover_sessions",
                        lambda p: calls.append(p) or real(p))
    with pytest.raises(CaptureFormatError, match="nowhere: captures folder does not exist"):
        build_corpus(str(tmp_path / "nowhere"), str(tmp_path / "c.zarr"))
    assert len(calls) == 1  # a missing inbox is not retried: it will still be missing
    assert not (tmp_path / "c.zarr").exists()
    # an empty inbox and no corpus yet: nothing to do, said so, no failure
    (tmp_path / "empty").mkdir()
    res = build_corpus(str(tmp_path / "empty"), str(tmp_path / "c.zarr"))
    assert res["mode"] == "unchanged" and res["version"] is None


def test_locked_corpus_is_waited_for_not_corrupted(harness, tmp_path, monkeypatch):
    """A build run that finds the corpus locked by another writer retries (here after
    1 s) and succeeds once the lock is released; `vss build` itself refuses."""
    import threading

    import vss_core.flows.build_corpus as fb
    from flows.build_corpus import build_corpus
    from vss_core.build import build
    from vss_core.flows.retry import retry_transient as _retry_io

    caps = tmp_path / "inbox"
    write_capture_set(caps, n_sessions=2, sentences_per_session=1, seed=9, params=SMALL,
                      num_workers=2)
    corpus = tmp_path / "corpus.zarr"
    for name in ("ingest_new", "build_version"):
        monkeypatch.setattr(fb, name, getattr(fb, name).with_options(retry_delay_seconds=1))
    held, release = threading.Event(), threading.Event()

    def hold():
        with corpus_lock(corpus):
            held.set()
            release.wait(10)

    t = threading.Thread(target=hold)
    t.start()
    held.wait(10)
    threading.Timer(1.5, release.set).start()
    res = build_corpus(str(caps), str(corpus), n_components=5)
    t.join()
    assert res["version"] == "v0001" and current_version(corpus) == "v0001"
    assert sorted(res["added"]) == ["rig-s000", "rig-s001"]
    with corpus_lock(corpus):
        with pytest.raises(CorpusLockedError, match="locked by another running write"):
            build(corpus, full=True)
    assert list_versions(corpus) == ["v0001"]

    class State:
        def __init__(self, exc):
            self.exc = exc

        def result(self):
            raise self.exc

    assert _retry_io(None, None, State(CorpusLockedError("locked")))
    assert not _retry_io(None, None, State(CaptureFormatError("bad")))


def test_synthesize_flow_writes_outputs_and_names_missing_versions(harness, inbox, tmp_path):
    from flows.synthesize import synthesize

    root, staged, _ = inbox
    corpus = root / "corpus.zarr"
    if current_version(corpus) is None:  # run alone: build it first
        from flows.build_corpus import build_corpus

        build_corpus(str(inbox[2]), str(corpus), n_components=8)
    sess = staged / "rig-s001"
    res = synthesize(str(corpus), str(tmp_path / "out"), phones=str(sess / "phones.TextGrid"),
                     audio=str(sess / "audio.wav"))
    assert res["n_frames"] > 0
    for key in ("manifest", "preview", "contact_sheet", "frames"):
        assert os.path.exists(res["files"][key]), key
    arts = _artifacts("synthesis-out")
    assert arts and "manifest" in arts[0].data
    with pytest.raises(CorpusVersionError, match="v0042"):
        synthesize(str(corpus), str(tmp_path / "o2"), text="hello", version="v0042")
    assert not (tmp_path / "o2").exists()
    # text is spoken (eSpeak NG), aligned, and heard in the preview
    res = synthesize(str(corpus), str(tmp_path / "o3"), text="Hello there, my friend.")
    info = json.loads(open(os.path.join(res["out"], "synthesis.json")).read())["target_info"]
    assert info["labels"] == "tts"
    assert probe_mp4(res["files"]["preview"])["has_audio"]


def test_synthesize_flow_links_the_running_viewer_of_its_output(harness, inbox, tmp_path):
    import json
    import urllib.request

    from flows.synthesize import synthesize
    from vss_core.viewer import ViewerServer, make_app, register

    root, staged, _ = inbox
    corpus = root / "corpus.zarr"
    if not corpus.exists() or current_version(corpus) is None:  # run alone: build it
        from flows.build_corpus import build_corpus

        build_corpus(str(inbox[2]), str(corpus), n_components=8)
    sess = staged / "rig-s000"
    out, reg = tmp_path / "shown", tmp_path / "viewers"
    args = dict(phones=str(sess / "phones.TextGrid"), viewer_registry=str(reg))
    synthesize(str(corpus), str(out), **args)  # no viewer yet: no link
    assert _artifacts("synthesis-shown-viewer") == []
    assert "vss view" in _artifacts("synthesis-shown")[0].data
    app = make_app(out)
    with ViewerServer(app).start() as srv:
        register(reg, url=srv.url, kind=app.kind, target=out, token=app.token)
        before = json.loads(urllib.request.urlopen(srv.url + "api/clip").read())
        res = synthesize(str(corpus), str(out), **args, overwrite=True, seed=7)
        link = _artifacts("synthesis-shown-viewer")
        assert [a.data for a in link] == [f"[viewer]({srv.url})"]  # how Prefect keeps a link
        md = max(_artifacts("synthesis-shown"), key=lambda a: a.created).data  # this run's
        assert f"Viewer: [{srv.url}]({srv.url})" in md
        # the viewer shows the new synthesis (another head motion seed)
        after = json.loads(urllib.request.urlopen(srv.url + "api/clip").read())
        assert after["n_frames"] == res["n_frames"]
        assert after["head_motion"] != before["head_motion"]
