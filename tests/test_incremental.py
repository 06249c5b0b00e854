"""Corpus versions and incremental builds: new sessions on the kept metric, drift refits,
readers of old versions, and a build killed mid-stage that resumes."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import xarray as xr
from conftest import LowRankSource, tree_digest, write_sources

from vss_core.build import build
from vss_core.capture.labels import PhoneIntervals
from vss_core.corpus.store import open_corpus, read_corpus_attrs, report_dir
from vss_core.corpus.versions import (
    current_version,
    list_versions,
    open_stage,
    version_attrs,
    version_path,
)
from vss_core.errors import CorpusError, CorpusVersionError
from vss_core.params import (
    BuildParams,
    IncrementalParams,
    PCAParams,
    TransitionParams,
    WaveletParams,
)
from vss_core.synthesis.planning import plan

PARAMS = BuildParams(wavelet=WaveletParams(texture_levels=None), pca=PCAParams(n_components=6),
                     transitions=TransitionParams(block=32))
ARRAYS = (("similarity", "projections"), ("transitions", "P"), ("graph", "prob"),
          ("graph", "stitch_from"), ("graph", "stitch_to"))


@pytest.fixture
def corpus(tmp_path, lowrank_corpus):
    """Sessions a (41 frames) and b (30), built once: version v0001."""
    path = tmp_path / "corpus"
    shutil.copytree(lowrank_corpus[0], path)
    build(path, PARAMS, num_workers=2)
    return path


def arrays(corpus, version=None) -> dict:
    return {(s, v): open_stage(corpus, s, version)[v][:] for s, v in ARRAYS}


def target_of(corpus, name) -> PhoneIntervals:
    ds = open_corpus(corpus)
    sel = ds.interval_session.values == name
    return PhoneIntervals(ds.interval_start.values[sel], ds.interval_end.values[sel],
                          tuple(str(p) for p in ds.interval_phone.values[sel]),
                          tuple(str(p) for p in ds.interval_label.values[sel]), name)


def test_incremental_equals_full_rebuild_on_the_same_metric(corpus):
    v1 = arrays(corpus)
    write_sources(corpus, [LowRankSource("c", 25, 7)])
    rep = build(corpus, PARAMS, num_workers=2)
    assert rep.mode == "incremental" and rep.version == "v0002" and rep.frames_added == 25
    assert rep.stages == {"pose": "incremental", "similarity": "incremental", "transitions": "incremental",
                          "graph": "incremental"}
    assert rep.metric_from == "v0001" and 0 < rep.drift < PARAMS.incremental.drift_threshold
    md = (report_dir(corpus) / "build_report.md").read_text()
    assert "mode **incremental**" in md and "25 frames added" in md and "drift" in md
    inc = arrays(corpus)
    # the old frames' rows, the old block of P and the old units' edges are untouched
    np.testing.assert_array_equal(inc["similarity", "projections"][:71],
                                  v1["similarity", "projections"])
    np.testing.assert_array_equal(inc["transitions", "P"][:71, :71], v1["transitions", "P"])
    for key in ARRAYS[2:]:
        np.testing.assert_array_equal(inc[key][:20, :20], v1[key])
    # chunks of P inside the old block and the basis are the old version's files
    old, new = version_path(corpus, "v0001"), version_path(corpus, "v0002")
    for rel in ("transitions/P/c/0/0", "transitions/P/c/1/1",
                "similarity/blocks/depth-L1/components/c/0/0"):
        assert (old / rel).stat().st_ino == (new / rel).stat().st_ino, rel
    assert open_stage(corpus, "transitions").attrs["linked_chunks"] == 4
    a = version_attrs(corpus)
    assert a["mode"] == "incremental" and a["metric"]["version"] == "v0001"
    assert a["drift"] == rep.drift and a["n_frames"] == 96 and a["parent"] == "v0001"

    # a full rebuild that takes the metric from v0001 gives the same result
    sigma = version_attrs(corpus, "v0001")["metric"]["sigma"]
    ref = build(corpus, PARAMS, basis_from="v0001", force=True, num_workers=2)
    assert ref.mode == "full" and ref.version == "v0003"
    assert ref.stages == {"pose": "built", "similarity": "built", "transitions": "built", "graph": "built"}
    full = arrays(corpus, "v0003")
    for key in (("similarity", "projections"), ("transitions", "P"), ("graph", "prob")):
        np.testing.assert_allclose(inc[key], full[key], rtol=1e-6, atol=1e-7, err_msg=str(key))
    for key in ARRAYS[3:]:
        np.testing.assert_array_equal(inc[key], full[key], err_msg=str(key))
    for name in ("phone", "cls", "session", "start", "centre", "end", "interval"):
        np.testing.assert_array_equal(open_stage(corpus, "graph", "v0002")["units"][name][:],
                                      open_stage(corpus, "graph", "v0003")["units"][name][:])
    assert open_stage(corpus, "graph", "v0002").attrs["counts"] == \
        open_stage(corpus, "graph", "v0003").attrs["counts"]
    assert list_versions(corpus) == ["v0002", "v0003"]  # the newest two are kept
    for v in ("v0002", "v0003"):
        assert open_stage(corpus, "transitions", v).attrs["sigma"] == sigma


def test_projection_on_the_kept_basis_reproduces_the_fit(corpus):
    """The projection path (used for new frames) gives the fit frames the fit's own
    coordinates, and their unexplained fraction is the fit's: drift 1."""
    from vss_core.similarity.pca import project_frames
    from vss_core.similarity.store import read_basis

    a = read_corpus_attrs(corpus)
    sim = open_stage(corpus, "similarity")
    basis = read_basis(sim, a["depth_shape"], a["texture_shape"], PARAMS.wavelet)
    y, unexplained = project_frames(corpus, basis, a["sessions"], PARAMS.wavelet, num_workers=2)
    want = sim["projections"][:]
    np.testing.assert_allclose(y, want, rtol=0, atol=1e-5 * np.abs(want).max())
    assert unexplained == pytest.approx(basis.unexplained, rel=1e-4)
    # one session alone: the same rows (the median never crosses sessions)
    y_b, _ = project_frames(corpus, basis, a["sessions"][1:], PARAMS.wavelet, num_workers=2)
    np.testing.assert_array_equal(y_b, y[41:])


def test_drift_above_the_threshold_refits(corpus, tmp_path):
    twin = tmp_path / "twin"
    shutil.copytree(corpus, twin)
    odd = LowRankSource("x", 30, 9, noise=0.3)  # mostly noise the basis never saw
    write_sources(corpus, [odd])
    rep = build(corpus, PARAMS, num_workers=2)
    assert rep.mode == "full" and "drift" in rep.reason
    assert rep.drift > PARAMS.incremental.drift_threshold
    assert rep.stages == {"pose": "built", "similarity": "built", "transitions": "built", "graph": "built"}
    a = version_attrs(corpus)
    assert a["metric"]["version"] == "v0002" and a["metric"]["n_fit_frames"] == 101
    assert a["drift"] == rep.drift
    # with a higher threshold the same session is added incrementally
    write_sources(twin, [odd])
    lax = BuildParams(wavelet=PARAMS.wavelet, pca=PARAMS.pca, transitions=PARAMS.transitions,
                      incremental=IncrementalParams(drift_threshold=1e3))
    rep2 = build(twin, lax, num_workers=2)
    assert rep2.mode == "incremental" and rep2.drift == pytest.approx(rep.drift)
    # a session like the old ones drifts less
    write_sources(twin, [LowRankSource("c", 25, 7)])
    assert build(twin, lax, num_workers=2).drift < rep.drift
    with pytest.raises(ValueError, match="drift_threshold"):
        IncrementalParams(drift_threshold=0)


def test_nothing_new_is_fast_and_unchanged(corpus):
    write_sources(corpus, [LowRankSource("c", 25, 7)])
    build(corpus, PARAMS, num_workers=2)
    before = tree_digest(corpus / "versions")
    t0 = time.perf_counter()
    rep = build(corpus, PARAMS, num_workers=2)
    assert time.perf_counter() - t0 < 5
    assert rep.mode == "unchanged" and rep.version == "v0002" and rep.frames_added == 0
    assert rep.stages == dict.fromkeys(("pose", "similarity", "transitions", "graph"),
                                       "unchanged")
    assert tree_digest(corpus / "versions") == before and list_versions(corpus) == \
        ["v0001", "v0002"]
    assert "mode **unchanged**" in (report_dir(corpus) / "build_report.md").read_text()
    # other graph parameters on the same frames: only the graph is redone
    other = BuildParams(wavelet=PARAMS.wavelet, pca=PARAMS.pca, transitions=PARAMS.transitions,
                        graph=PARAMS.graph.__class__(min_prob=0.2))
    rep = build(corpus, other, num_workers=2)
    assert rep.stages == {"pose": "unchanged", "similarity": "unchanged", "transitions": "unchanged",
                          "graph": "built"}
    assert rep.metric_from == "v0001"


def test_readers_keep_their_version(corpus):
    target = target_of(corpus, "b")
    before = plan(corpus, target, "greedy")
    write_sources(corpus, [LowRankSource("c", 25, 7)])
    # ingested but not built: readers still see v0001 whole (no stale-graph error)
    p = plan(corpus, target, "greedy")
    assert p.rows == before.rows and max(p.source) < 71
    assert version_attrs(corpus)["n_frames"] == 71 and read_corpus_attrs(corpus)["n_frames"] == 96
    build(corpus, PARAMS, num_workers=2)
    assert current_version(corpus) == "v0002"
    # the old version still reads, through every reader
    assert plan(corpus, target, "greedy", version="v0001").rows == before.rows
    assert xr.open_zarr(corpus, group="versions/v0001/similarity").projections.shape == (71, 6)
    assert xr.open_zarr(corpus, group="versions/v0002/similarity").projections.shape == (96, 6)
    new = plan(corpus, target_of(corpus, "c"), "greedy", exclude_sessions=["a", "b"])
    assert {r["session"] for r in new.rows} == {"c"}
    assert [r["source_frame"] for r in new.rows] == list(range(len(new.rows)))


def test_version_api_and_errors(corpus, lowrank_corpus):
    attrs = read_corpus_attrs(corpus)
    snap = version_attrs(corpus, "v0001")
    for k in ("n_frames", "n_intervals", "sessions", "fps", "depth_shape", "texture_shape"):
        assert snap[k] == attrs[k], k
    assert set(snap["fingerprints"]) == {"pose", "similarity", "transitions", "graph",
                                         "selection"}
    assert snap["params"] == PARAMS.to_dict() and snap["build_seconds"]["similarity"] > 0
    assert version_path(corpus) == corpus / "versions" / "v0001"
    assert (corpus / "versions" / "CURRENT").read_text().strip() == "v0001"
    with pytest.raises(CorpusVersionError, match=r"'v0009' does not exist; available: v0001"):
        open_stage(corpus, "graph", "v0009")
    with pytest.raises(CorpusVersionError, match="v0001"):
        plan(corpus, target_of(corpus, "a"), version="latest")
    with pytest.raises(CorpusVersionError, match="v0003"):
        build(corpus, PARAMS, basis_from="v0003")
    with pytest.raises(ValueError, match="stage"):
        open_stage(corpus, "pictures")
    unbuilt = lowrank_corpus[0]
    assert current_version(unbuilt) is None and list_versions(unbuilt) == []
    with pytest.raises(CorpusError, match="vss build"):
        version_attrs(unbuilt)
    with pytest.raises(CorpusError, match="vss build"):
        plan(unbuilt, target_of(corpus, "a"))


_CHILD = r"""
import sys, time
from pathlib import Path
from vss_core.build import build
from vss_core.params import BuildParams
from vss_core.params import PCAParams, TransitionParams, WaveletParams
params = BuildParams(wavelet=WaveletParams(texture_levels=None), pca=PCAParams(n_components=6),
                     transitions=TransitionParams(block=32))
marker = Path(sys.argv[2])
def progress(p):
    if p.stage == "transitions" and p.done > 0:  # some chunks of P written: get killed here
        marker.touch()
        time.sleep(600)
build(sys.argv[1], params, progress=progress, num_workers=2)
"""


def test_killed_build_keeps_the_old_version_and_resumes(corpus, tmp_path):
    """SIGKILL a build while it writes P: v0001 keeps serving, byte for byte; the next
    build keeps the finished similarity stage and equals an uninterrupted build."""
    write_sources(corpus, [LowRankSource("c", 25, 7)])
    twin = tmp_path / "twin"
    shutil.copytree(corpus, twin)
    served = tree_digest(corpus / "versions")
    marker, log = tmp_path / "in-transitions", tmp_path / "child.log"
    with open(log, "w") as fh:
        proc = subprocess.Popen([sys.executable, "-c", _CHILD, str(corpus), str(marker)],
                                stdout=fh, stderr=subprocess.STDOUT,
                                cwd=Path(__file__).parent.parent)
    try:
        t0 = time.monotonic()
        while not marker.exists():
            assert proc.poll() is None, f"build ended before the kill: {log.read_text()}"
            assert time.monotonic() - t0 < 120, "the build never reached the transitions"
            time.sleep(0.01)
        staged = corpus / ".vss-build" / "next"
        assert list((staged / "transitions" / "P" / "c").rglob("*")), "no chunk of P written"
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait()
    assert proc.returncode == -signal.SIGKILL
    # the previous version serves, exactly as it was; a reader sees nothing of the build
    assert tree_digest(corpus / "versions") == served
    assert current_version(corpus) == "v0001" and list_versions(corpus) == ["v0001"]
    assert plan(corpus, target_of(corpus, "a"), "greedy").rows
    # the next build resumes: similarity is not recomputed
    rep = build(corpus, PARAMS, num_workers=2)
    assert rep.stages == {"pose": "resumed", "similarity": "resumed", "transitions": "incremental",
                          "graph": "incremental"}, rep.stages
    assert rep.mode == "incremental" and rep.version == "v0002" and rep.drift is not None
    assert "| similarity | resumed |" in rep.report
    assert not (corpus / ".vss-build").exists()
    ref = build(twin, PARAMS, num_workers=2)
    assert ref.mode == "incremental" and ref.drift == pytest.approx(rep.drift, rel=1e-12)
    got, want = arrays(corpus), arrays(twin)
    for key in ARRAYS:
        np.testing.assert_array_equal(got[key], want[key], err_msg=str(key))
    a, b = version_attrs(corpus), version_attrs(twin)
    assert a["fingerprints"] == b["fingerprints"] and a["metric"] == b["metric"]
    assert json.dumps(a["sessions"]) == json.dumps(b["sessions"])


def test_direct_corpus_appends_new_sessions(tmp_path):
    from vss_core.rig.capture import write_direct_corpus
    from vss_core.rig.params import RigParams

    small = RigParams(depth_shape=(40, 40), texture_shape=(64, 64))
    path = tmp_path / "direct"
    first = write_direct_corpus(path, 40, params=small, sentences_per_session=1, num_workers=2)
    more = write_direct_corpus(path, 30, params=small, sentences_per_session=1, num_workers=2,
                               append=True)
    attrs = read_corpus_attrs(path)
    assert attrs["n_frames"] == more["n_frames"] == 70
    names = [s["name"] for s in attrs["sessions"]]
    assert names == first["sessions"] + more["sessions"] and len(set(names)) == len(names)
    assert (tmp_path / "direct.ground_truth" / f"{more['sessions'][-1]}.csv").exists()
    with pytest.raises(CorpusError, match="not a corpus"):
        write_direct_corpus(tmp_path / "none", 10, params=small, append=True)


def test_cli_build_and_info_show_versions(tmp_path):
    from typer.testing import CliRunner

    from vss_core.cli import app

    runner = CliRunner()
    corpus = tmp_path / "cli"
    shape = {"texture_shape": (64, 64)}  # the CLI's default 6 texture levels need 64 x 64
    write_sources(corpus, [LowRankSource("a", 41, 1, **shape), LowRankSource("b", 30, 2, **shape)])
    args = ["build", "--corpus", str(corpus), "--components", "6", "--workers", "2"]
    res = runner.invoke(app, args)
    assert res.exit_code == 0 and "version v0001: full (first build)" in res.output, res.output
    write_sources(corpus, [LowRankSource("c", 25, 7, **shape)])
    res = runner.invoke(app, args)
    assert res.exit_code == 0 and "version v0002: incremental" in res.output, res.output
    assert "drift" in res.output and "similarity   incremental" in res.output
    res = runner.invoke(app, args + ["--full"])
    assert res.exit_code == 0 and "version v0003: full (full rebuild requested)" in res.output
    res = runner.invoke(app, ["info", "--corpus", str(corpus)])
    assert res.exit_code == 0, res.output
    assert "version    v0003 (current): full build of 96 frames in 3 sessions" in res.output
    assert "v0002   incremental" in res.output and "v0003 * full" in res.output
    res = runner.invoke(app, args + ["--drift-threshold", "0"])
    assert res.exit_code == 1 and "drift_threshold" in res.output


def test_a_version_built_before_a_parameter_existed_is_still_extended(corpus):
    """A version whose recorded transition parameters lack a field added since (here
    ``sigma_pairs``, as every version built before it) is extended by an incremental
    build, not recomputed: the field takes its default."""
    import json

    from vss_core.corpus.versions import version_path

    vpath = version_path(corpus, "v0001")
    doc = vpath / "zarr.json"
    meta = json.loads(doc.read_text())
    rec = meta["attributes"]
    assert "sigma_pairs" in rec["params"]["transitions"]
    old = {k: v for k, v in rec["params"]["transitions"].items() if k != "sigma_pairs"}
    from vss_core.build.plan import BuildPlan
    plan = object.__new__(BuildPlan)  # frozen: its fields set as its constructor would

    def put(**kw):
        for k, v in kw.items():
            object.__setattr__(plan, k, v)

    put(mode="incremental", params=PARAMS,
        current_attrs={"params": {**rec["params"], "transitions": old}})
    assert plan.extends("transitions") and plan.extends("graph")
    put(current_attrs={"params": {**rec["params"], "transitions": {**old, "block": 64}}})
    assert not plan.extends("transitions") and not plan.extends("graph")
    put(mode="full")
    assert not plan.extends("transitions")
