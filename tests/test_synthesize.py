"""`vss synthesize` and `vss evaluate` end to end on a small synthetic rig corpus:
outputs traced back to the capture files, the preview video, text targets, every bad
input the issue names, and the leave-one-sentence-out evaluation."""

from __future__ import annotations

import csv
import json
import shutil
import wave
from pathlib import Path

import numpy as np
import pytest
from conftest import built_rig, tree_digest
from typer.testing import CliRunner

from vss_core.capture.exr import read_depth, read_frame, read_texture
from vss_core.capture.labels import read_labels
from vss_core.cli import app
from vss_core.corpus.ingest import ingest
from vss_core.errors import PronunciationError, SynthesisInputError
from vss_core.evaluation.evaluate import evaluate
from vss_core.evaluation.sentences import find_sentences
from vss_core.params import BuildParams, PCAParams, TransitionParams, WaveletParams
from vss_core.render.video import probe_mp4
from vss_core.rig.params import RigParams
from vss_core.synthesis.planning import plan
from vss_core.synthesis.targets import phone_durations, read_target, text_target

runner = CliRunner()
PARAMS = BuildParams(wavelet=WaveletParams(texture_levels=4), pca=PCAParams(n_components=8),
                     transitions=TransitionParams(block=256))


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    """Three small rig sessions of three sentences, ingested and built."""
    return built_rig(tmp_path_factory.mktemp("rig"), n_sessions=3, sentences=3, seed=3,
                     build_params=PARAMS)


def synth(args):
    return runner.invoke(app, ["synthesize", *map(str, args)])


def read_manifest(out: Path) -> list[dict]:
    with open(out / "manifest.csv", newline="") as fh:
        return list(csv.DictReader(fh))


def test_synthesis_of_a_captured_sentence_traces_back_to_the_capture_files(rig, tmp_path):
    caps, corpus = rig
    sess = caps / "rig-s001"
    out = tmp_path / "out"
    res = synth(["--corpus", corpus, "--phones", sess / "phones.TextGrid", "--audio",
                 sess / "audio.wav", "--out", out])
    assert res.exit_code == 0, res.output
    assert f"outputs in {out}" in res.output
    rows = read_manifest(out)
    assert list(rows[0]) == ["out_frame", "time", "session", "source_frame", "target_phone",
                             "unit", "jump"]
    exrs = sorted((out / "frames").glob("*.exr"))
    assert len(exrs) == len(rows) > 50
    # its own sentence with its own timing plays back the capture frame for frame
    assert {r["session"] for r in rows} == {"rig-s001"}
    assert [int(r["source_frame"]) for r in rows] == list(range(len(rows)))
    assert sum(int(r["jump"]) for r in rows) == 0
    # the frames hold the captured frames with the head motion removed: exactly the
    # capture files stabilised by the version's head poses
    from vss_core.corpus.versions import version_attrs
    from vss_core.synthesis.playback import PlaybackFrames

    meta = json.loads((out / "synthesis.json").read_text())
    assert meta["frames_hold"] == "head-stabilised" and meta["head_motion_kind"] == "noise"
    assert len(meta["head_motion"]) == len(rows)
    play = PlaybackFrames(corpus, meta["version"])
    f0 = {s["name"]: s["frame_start"] for s in version_attrs(corpus, meta["version"])["sessions"]}
    moved = 0
    for k in (0, len(rows) // 2, len(rows) - 1):
        d, t = read_frame(exrs[k])
        r = rows[k]
        cap = caps / r["session"]
        n = int(r["source_frame"])
        src_d = read_depth(cap / "depth" / f"{n:05d}.exr")
        src_t = read_texture(cap / "texture" / f"{n:05d}.exr")
        want_d, want_t = play.stabilise(f0[r["session"]] + n, src_d, src_t)
        np.testing.assert_array_equal(d, want_d)
        np.testing.assert_array_equal(t, np.asarray(want_t, np.float32).astype(np.float16)
                                      .astype(np.float32))
        moved += not np.array_equal(d, src_d, equal_nan=True)
    assert moved  # the rig's head moves: stabilised frames differ from the captured ones
    # played as captured, they are the capture files bit for bit
    raw = tmp_path / "raw"
    res = synth(["--corpus", corpus, "--phones", sess / "phones.TextGrid", "--out", raw,
                 "--no-stabilise", "--no-preview"])
    assert res.exit_code == 0, res.output
    assert json.loads((raw / "synthesis.json").read_text())["frames_hold"] == "as captured"
    raws = sorted((raw / "frames").glob("*.exr"))
    for k in (0, len(rows) // 2, len(rows) - 1):
        d, t = read_frame(raws[k])
        n = int(rows[k]["source_frame"])
        np.testing.assert_array_equal(d, read_depth(sess / "depth" / f"{n:05d}.exr"))
        np.testing.assert_array_equal(t, read_texture(sess / "texture" / f"{n:05d}.exr")
                                      .astype(np.float32))
    info = probe_mp4(out / "preview.mp4")
    assert info["n_frames"] == len(rows)
    assert info["has_audio"]
    assert (out / "contact_sheet.png").stat().st_size > 10_000
    meta = json.loads((out / "synthesis.json").read_text())
    assert meta["method"] == "viterbi" and meta["n_frames"] == len(rows)
    # the written target reads back as the same phones
    again = read_labels(out / "target.TextGrid", "arpabet")
    assert again.phone == read_labels(sess / "phones.TextGrid", "arpabet").phone


def test_leave_one_out_plan_never_uses_the_excluded_frames(rig):
    caps, corpus = rig
    target = read_target(caps / "rig-s000" / "phones.TextGrid")
    ds_frames = (0, 200)
    for method in ("viterbi", "paper", "greedy", "random"):
        p = plan(corpus, target, method, exclude_frames=[ds_frames])
        assert not np.any((p.source >= ds_frames[0]) & (p.source < ds_frames[1]))


def test_text_target_uses_cmudict_and_corpus_durations(rig, tmp_path):
    _, corpus = rig
    durations = phone_durations(corpus, 10**9)
    t = text_target("Hello, world.", durations)
    assert t.phone[0] == t.phone[-1] == "sil"
    speech = [p for p in t.phone if p != "sil"]
    assert len(speech) == 8  # HH AH L OW  W ER L D
    assert "sil" in t.phone[1:-1]  # the comma's pause
    assert np.all(t.end > t.start) and np.all(t.start[1:] == t.end[:-1])
    k = t.phone.index("l")
    assert t.end[k] - t.start[k] == pytest.approx(durations["l"])
    with pytest.raises(PronunciationError, match="'qwzxv' is not in CMUdict"):
        text_target("hello qwzxv", durations)
    with pytest.raises(PronunciationError, match="no words"):
        text_target(" ... ", durations)
    out = tmp_path / "text"
    res = synth(["--corpus", corpus, "--text", "the cat sat on the mat", "--no-tts",
                 "--out", out, "--no-frames"])
    assert res.exit_code == 0, res.output
    rows = read_manifest(out)
    assert len(rows) == probe_mp4(out / "preview.mp4")["n_frames"]
    assert not probe_mp4(out / "preview.mp4")["has_audio"]
    assert not list((out / "frames").glob("*.exr"))


def write_wav(path: Path, seconds: float, rate: int):
    with wave.open(str(path), "wb") as w:
        w.setnchannels(1)
        w.setsampwidth(2)
        w.setframerate(rate)
        w.writeframes(np.zeros(int(seconds * rate), dtype=np.int16).tobytes())


@pytest.mark.parametrize("case", ["empty_lab", "malformed_textgrid", "silence_only",
                                  "beyond_audio", "not_wav", "exists",
                                  "inside_corpus", "contains_corpus", "both_inputs"])
def test_bad_synthesis_input_is_refused_and_writes_nothing(rig, tmp_path, case):
    caps, corpus = rig
    sess = caps / "rig-s000"
    phones, audio, out = sess / "phones.TextGrid", sess / "audio.wav", tmp_path / "out"
    extra = []
    expect = ""
    if case == "empty_lab":
        phones = tmp_path / "empty.lab"
        phones.write_text("")
        expect = "empty.lab"
    elif case == "malformed_textgrid":
        phones = tmp_path / "bad.TextGrid"
        phones.write_text('File type = "ooTextFile"\nObject class = "TextGrid"\nxmin = 0\n')
        expect = "bad.TextGrid"
    elif case == "silence_only":
        phones = tmp_path / "sil.lab"
        phones.write_text("0 10000000 sil\n")
        expect = "no phones to synthesise"
    elif case == "beyond_audio":
        audio = tmp_path / "short.wav"
        write_wav(audio, 1.0, RigParams().audio_rate)
        expect = "after the end of the audio"
    elif case == "not_wav":
        audio = tmp_path / "noise.wav"
        audio.write_bytes(b"RIFF but not really")
        expect = "not a readable PCM WAV"
    elif case == "exists":
        out.mkdir()
        (out / "keep.txt").write_text("mine")
        expect = "pass --overwrite"
    elif case == "inside_corpus":
        out = corpus / "synth"
        expect = "inside the corpus"
    elif case == "contains_corpus":
        out = corpus.parent
        extra = ["--overwrite"]
        expect = "contains the corpus"
    elif case == "both_inputs":
        extra = ["--text", "hello"]
        expect = "exactly one of --phones"
    before = tree_digest(corpus)
    outside = tree_digest(out) if out.exists() else None
    res = synth(["--corpus", corpus, "--phones", phones, "--audio", audio, "--out", out,
                 *extra])
    assert res.exit_code != 0
    assert expect in res.output, res.output
    assert tree_digest(corpus) == before
    if case != "contains_corpus":
        assert (tree_digest(out) if out.exists() else None) == outside
    assert not list(tmp_path.glob(".out.partial-*"))


def test_unbuilt_and_half_built_corpus_are_refused(rig, tmp_path):
    caps, corpus = rig
    raw = tmp_path / "raw.zarr"
    ingest(caps / "rig-s000", raw, num_workers=2)
    phones = caps / "rig-s000" / "phones.TextGrid"
    res = synth(["--corpus", raw, "--phones", phones, "--out", tmp_path / "o1"])
    assert res.exit_code == 1 and "vss build" in res.output, res.output
    assert not (tmp_path / "o1").exists()
    # a version named that does not exist
    res = synth(["--corpus", corpus, "--phones", phones, "--out", tmp_path / "o2",
                 "--version", "v9999"])
    assert res.exit_code == 1 and "v9999" in res.output, res.output


def test_overwrite_replaces_the_previous_output_whole(rig, tmp_path):
    caps, corpus = rig
    out = tmp_path / "out"
    out.mkdir()
    (out / "old.txt").write_text("old")
    res = synth(["--corpus", corpus, "--text", "we sat", "--out", out, "--overwrite",
                 "--no-preview"])
    assert res.exit_code == 0, res.output
    assert not (out / "old.txt").exists()
    assert (out / "manifest.csv").exists() and not (out / "preview.mp4").exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".out.")]


def test_evaluation_compares_methods_and_paper_viterbi_has_the_cheapest_path(rig, tmp_path):
    _, corpus = rig
    res = evaluate(corpus, k=3, out=tmp_path, random_seeds=2)
    assert set(res["summary"]) == {"viterbi", "paper", "greedy", "random", "context",
                                   "trajectory", "trajectory-only"}
    # test-only: the sentences evaluated are the test part's, synthesised from the rest
    assert res["split"]["rule"] == "session" and res["split"]["test_sessions"]
    assert {r["session"] for r in res["sentences"]} <= set(res["split"]["test_sessions"])
    assert "test-only" in (tmp_path / "evaluation.md").read_text()
    for m, v in res["summary"].items():
        assert all(np.isfinite(x) and x >= 0 for x in v.values()), (m, v)
        # what a viewer sees: the rig's true mouth state, the mouth region, head jumps
        assert {"true_mouth", "true_mouth_ratio", "mouth_texture", "mouth_depth",
                "head_jump_mm", "head_jump_px", "head_jump_captured_mm"} <= set(v), m
    assert res["ground_truth"] and res["stabilised"]
    assert res["summary"]["random"]["true_mouth_ratio"] == pytest.approx(1.0)
    # played stabilised, joins show (much) less head jump than the captured poses would
    for m in ("viterbi", "paper", "greedy", "random"):
        v = res["summary"][m]
        assert v["head_jump_mm"] < v["head_jump_captured_mm"], (m, v)
    # the paper's Viterbi minimises the summed -ln P over the path: per sentence it
    # never loses on that to greedy or random
    by = {}
    for r in res["sentences"]:
        total = r["join_cost"] * r["joins_per_s"] * r["frames"] / res["fps"]
        by.setdefault(r["sentence"], {})[r["method"]] = total
    for s, costs in by.items():
        assert costs["paper"] <= costs["greedy"] + 1e-6, (s, costs)
        assert costs["paper"] <= costs["random"] + 1e-6, (s, costs)
    md = (tmp_path / "evaluation.md").read_text()
    assert "| viterbi |" in md and "| paper |" in md and "| random |" in md
    assert json.loads((tmp_path / "evaluation.json").read_text())["k"] == 3
    assert (tmp_path / "evaluation.png").stat().st_size > 10_000


def test_sentences_split_at_pauses(rig):
    from vss_core.corpus.versions import version_attrs
    from vss_core.evaluation.sentences import read_intervals as _intervals

    caps, corpus = rig
    snap = version_attrs(corpus)
    sents = find_sentences(snap, _intervals(corpus, snap["n_intervals"]))
    assert len(sents) == 9  # 3 sessions x 3 sentences
    for s in sents:
        assert s.n_frames > 10


def test_out_checks_are_library_errors(rig, tmp_path):
    from vss_core.synthesis.output import check_out_dir

    _, corpus = rig
    with pytest.raises(SynthesisInputError, match="inside the corpus"):
        check_out_dir(corpus / "x", corpus, overwrite=True)
    f = tmp_path / "file"
    f.write_text("x")
    with pytest.raises(SynthesisInputError, match="existing file"):
        check_out_dir(f, corpus, overwrite=True)
    shutil.rmtree(tmp_path / "nothing", ignore_errors=True)
    assert check_out_dir(tmp_path / "nothing", corpus, overwrite=False) == \
        (tmp_path / "nothing").resolve()


def test_a_failed_overwrite_keeps_the_previous_output(rig, tmp_path, monkeypatch):
    import vss_core.synthesis.output as output
    from vss_core.errors import VideoError

    caps, corpus = rig
    out = tmp_path / "out"
    out.mkdir()
    (out / "old.txt").write_text("old")

    def broken(*a, **k):
        raise VideoError("ffmpeg failed (test)")

    monkeypatch.setattr(output, "encode_mp4", broken)
    target = read_target(caps / "rig-s000" / "phones.TextGrid")
    with pytest.raises(VideoError):
        output.synthesize(corpus, target, out, overwrite=True)
    assert (out / "old.txt").read_text() == "old" and sorted(p.name for p in out.iterdir()) == \
        ["old.txt"]
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".out.")]


def test_leave_out_resynthesis_records_its_reference(rig, tmp_path):
    caps, corpus = rig
    sess = caps / "rig-s001"
    out = tmp_path / "loo"
    res = synth(["--corpus", corpus, "--phones", sess / "phones.TextGrid", "--out", out,
                 "--leave-out", "rig-s001", "--no-preview", "--no-frames"])
    assert res.exit_code == 0, res.output
    rows = read_manifest(out)
    assert "rig-s001" not in {r["session"] for r in rows}
    meta = json.loads((out / "synthesis.json").read_text())
    n_cap = len(list((sess / "depth").glob("*.exr")))
    assert meta["reference"] == {"session": "rig-s001",
                                 "source_frames": [0, min(n_cap, len(rows))]}
    res = synth(["--corpus", corpus, "--phones", sess / "phones.TextGrid", "--out",
                 tmp_path / "bad", "--leave-out", "rig-s999", "--no-preview"])
    assert res.exit_code == 1 and "no such session" in res.output
    assert not (tmp_path / "bad").exists()


def test_no_frames_and_no_preview_reads_no_frame_and_writes_no_frame_folder(rig, tmp_path,
                                                                            monkeypatch):
    from vss_core.synthesis import playback

    caps, corpus = rig
    sess = caps / "rig-s001"

    def refuse(self, frame):
        raise AssertionError(f"frame {frame} was read although nothing shows it")

    monkeypatch.setattr(playback.PlaybackFrames, "__call__", refuse)
    out = tmp_path / "plan-only"
    res = synth(["--corpus", corpus, "--phones", sess / "phones.TextGrid", "--out", out,
                 "--no-preview", "--no-frames"])
    assert res.exit_code == 0, res.output
    assert not (out / "frames").exists() and read_manifest(out)
    listed = [line.split()[0] for line in res.output.split("outputs in", 1)[1].splitlines()[1:]
              if line.strip()]
    assert "manifest" in listed and "frames" not in listed, res.output
    monkeypatch.undo()
    res = synth(["--corpus", corpus, "--phones", sess / "phones.TextGrid", "--out",
                 tmp_path / "frames", "--no-preview"])
    assert res.exit_code == 0, res.output
    assert len(list((tmp_path / "frames" / "frames").glob("*.exr"))) == len(
        read_manifest(tmp_path / "frames"))


def test_a_held_frame_is_written_once_and_copied_exactly(rig, tmp_path, monkeypatch):
    """A target slower than the capture holds frames (one corpus frame at several
    output frames): its later files are copies of the first, and every file is the
    captured frame stabilised, as a frame played once is."""
    from vss_core.capture.labels import write_textgrid
    from vss_core.corpus.versions import version_attrs
    from vss_core.synthesis.playback import PlaybackFrames

    caps, corpus = rig
    sess = caps / "rig-s001"
    lab = read_labels(sess / "phones.TextGrid", "arpabet")
    slow = tmp_path / "slow.TextGrid"
    write_textgrid(slow, [(1.6 * a, 1.6 * b, p) for a, b, p in
                          zip(lab.start, lab.end, lab.phone)])
    out = tmp_path / "out"
    from vss_core.synthesis import output

    encoded = []
    real = output.write_frame
    monkeypatch.setattr(output, "write_frame", lambda path, *a, **k: (encoded.append(path),
                                                                      real(path, *a, **k)))
    res = synth(["--corpus", corpus, "--phones", slow, "--out", out, "--no-preview"])
    assert res.exit_code == 0, res.output
    rows = read_manifest(out)
    exrs = sorted((out / "frames").glob("*.exr"))
    assert len(exrs) == len(rows)
    src = [(r["session"], int(r["source_frame"])) for r in rows]
    assert len(encoded) == len(set(src))  # each corpus frame encoded once
    first = {}
    held = 0
    for k, key in enumerate(src):
        if key in first:
            held += 1
            assert exrs[k].read_bytes() == exrs[first[key]].read_bytes()
        else:
            first[key] = k
    assert held >= 5, held
    meta = json.loads((out / "synthesis.json").read_text())
    play = PlaybackFrames(corpus, meta["version"])
    f0 = {s["name"]: s["frame_start"] for s in version_attrs(corpus, meta["version"])["sessions"]}
    k = next(k for k, key in enumerate(src) if first[key] != k)  # a copied one
    name, n = src[k]
    d, t = read_frame(exrs[k])
    want_d, want_t = play.stabilise(f0[name] + n, read_depth(caps / name / "depth" / f"{n:05d}.exr"),
                                    read_texture(caps / name / "texture" / f"{n:05d}.exr"))
    np.testing.assert_array_equal(d, want_d)
    np.testing.assert_array_equal(t, np.asarray(want_t, np.float32).astype(np.float16)
                                  .astype(np.float32))
