"""vss build: stages, fingerprints/skipping, atomic versions, pictures, bad input."""

from __future__ import annotations

import shutil

import numpy as np
import pytest
import xarray as xr
from conftest import LowRankSource, tree_digest, write_sources

import vss_core.build as build_mod
import vss_core.build.transitions as transitions_stage
from vss_core.build import build
from vss_core.corpus.store import corpus_lock, report_dir
from vss_core.corpus.versions import current_version, list_versions, version_path
from vss_core.errors import CorpusError, CorpusLockedError
from vss_core.params import BuildParams, PCAParams, TransitionParams, WaveletParams
from vss_core.similarity.pca import fit_hierarchical_pca

PARAMS = BuildParams(wavelet=WaveletParams(texture_levels=None),
                     pca=PCAParams(n_components=6), transitions=TransitionParams(block=32))


@pytest.fixture
def corpus(tmp_path, lowrank_corpus):
    path = tmp_path / "corpus"
    shutil.copytree(lowrank_corpus[0], path)
    return path


def test_build_stages_and_outputs(corpus):
    rep = build(corpus, PARAMS, num_workers=2)
    assert rep.stages == {"pose": "built", "similarity": "built", "transitions": "built", "graph": "built"}
    assert rep.mode == "full" and rep.version == current_version(corpus) == "v0001"
    sim = xr.open_zarr(corpus, group="versions/v0001/similarity")
    assert sim.projections.shape == (71, 6)
    direct = fit_hierarchical_pca(corpus, PARAMS.wavelet, PARAMS.pca, num_workers=2)
    np.testing.assert_array_equal(sim.projections.values, direct.projections)
    assert sim.attrs["params"]["pca"]["n_components"] == 6
    assert len(sim.attrs["fingerprint"]) == 32
    # every derived array says how it was made
    assert sim.projections.attrs["fingerprint"] == sim.attrs["fingerprint"]
    assert sim.projections.attrs["params"]["pca"]["n_components"] == 6
    tr = xr.open_zarr(corpus, group="versions/v0001/transitions")
    p = tr.P.values
    assert p.shape == (71, 71) and np.isfinite(p).all()
    assert p[5, 6] == pytest.approx(1.0)  # playing on
    assert not p[40].any()  # last frame of session a
    for pic in rep.pictures:
        assert pic.read_bytes()[:4] == b"\x89PNG" and pic.parent == report_dir(corpus)
    assert "Similarity basis: 6 components" in (report_dir(corpus) / "build_report.md").read_text()
    g = xr.open_zarr(corpus, group="versions/v0001/graph")
    n_units = 20  # 10 intervals in each of the two sessions
    assert g.prob.shape == (n_units, n_units)
    assert g.prob.values[0, 1] == 1.0  # playing on
    assert g.attrs["counts"]["units"] == n_units
    assert "Unit graph: 20 units" in (report_dir(corpus) / "build_report.md").read_text()
    # the frames view is unchanged by the build
    assert xr.open_zarr(corpus).sizes["frame"] == 71


def test_unchanged_stages_are_skipped(corpus):
    build(corpus, PARAMS, num_workers=2)
    v1 = version_path(corpus)
    before = tree_digest(v1)
    rep = build(corpus, PARAMS, num_workers=2)
    assert rep.stages == {"pose": "unchanged", "similarity": "unchanged", "transitions": "unchanged",
                          "graph": "unchanged"}
    assert rep.mode == "unchanged" and rep.version == "v0001"
    assert list_versions(corpus) == ["v0001"] and tree_digest(v1) == before  # nothing published
    assert "mode **unchanged**" in (report_dir(corpus) / "build_report.md").read_text()
    # other transition parameters: only that stage (and the graph) is redone; the
    # similarity stage of the new version is the old one's files, hard-linked
    other = BuildParams(wavelet=PARAMS.wavelet, pca=PARAMS.pca,
                        transitions=TransitionParams(block=32, sigma_scale=0.25))
    rep = build(corpus, other, num_workers=2)
    assert rep.stages == {"pose": "unchanged", "similarity": "unchanged", "transitions": "built", "graph": "built"}
    assert rep.version == "v0002" and list_versions(corpus) == ["v0001", "v0002"]
    a = v1 / "similarity" / "projections" / "c" / "0" / "0"
    b = version_path(corpus, "v0002") / "similarity" / "projections" / "c" / "0" / "0"
    assert a.stat().st_ino == b.stat().st_ino
    assert tree_digest(v1) == before  # the previous version still serves unchanged
    # a third version: only the newest two are kept
    third = BuildParams(wavelet=PARAMS.wavelet, pca=PARAMS.pca,
                        transitions=TransitionParams(block=32, sigma_scale=0.3))
    assert build(corpus, third, num_workers=2).version == "v0003"
    assert list_versions(corpus) == ["v0002", "v0003"] and not v1.exists()


def test_new_session_triggers_rebuild(corpus):
    build(corpus, PARAMS, num_workers=2)
    write_sources(corpus, [LowRankSource("c", 20, 7)])
    rep = build(corpus, PARAMS, num_workers=2)
    assert rep.stages == {"pose": "incremental", "similarity": "incremental", "transitions": "incremental",
                          "graph": "incremental"}
    assert rep.frames_added == 20
    assert xr.open_zarr(corpus, group=f"versions/{rep.version}/transitions").P.shape == (91, 91)
    rep = build(corpus, PARAMS, full=True, num_workers=2)
    assert rep.mode == "full" and rep.stages["similarity"] == "built"


def test_interrupted_build_keeps_last_result_and_resumes(corpus, monkeypatch):
    build(corpus, PARAMS, num_workers=2)
    before = tree_digest(corpus / "versions")
    other = BuildParams(wavelet=PARAMS.wavelet, pca=PARAMS.pca,
                        transitions=TransitionParams(block=32, sigma_scale=0.3))

    def boom(group, *a, **k):
        group.create_array("P", shape=(3, 3), dtype="float32")  # half-written output
        raise KeyboardInterrupt("killed")

    monkeypatch.setattr(transitions_stage, "write_transitions", boom)
    with pytest.raises(KeyboardInterrupt):
        build(corpus, other, num_workers=2)
    assert tree_digest(corpus / "versions") == before  # last complete version serves
    assert current_version(corpus) == "v0001"
    monkeypatch.undo()
    rep = build(corpus, other, num_workers=2)
    assert rep.stages == {"pose": "unchanged", "similarity": "unchanged", "transitions": "built", "graph": "built"}
    assert not (corpus / ".vss-build").exists()
    assert current_version(corpus) == "v0002"


def test_the_stage_list_is_the_stored_stages():
    from vss_core.corpus.versions import STAGES

    assert tuple(name for name, _ in build_mod.STAGES) == STAGES


def test_build_refuses_locked_corpus(corpus):
    with corpus_lock(corpus):
        with pytest.raises(CorpusLockedError, match="locked"):
            build(corpus, PARAMS)


def test_not_a_corpus(tmp_path):
    with pytest.raises(CorpusError, match="does not exist"):
        build(tmp_path / "missing", PARAMS)
    (tmp_path / "plain").mkdir()
    with pytest.raises(CorpusError, match="not a vss corpus"):
        build(tmp_path / "plain", PARAMS)
