"""vss build: stages, fingerprints/skipping, atomic publication, pictures, bad input."""

from __future__ import annotations

import shutil

import numpy as np
import pytest
import xarray as xr
from conftest import LowRankSource, tree_digest, write_sources

import vss_core.build as build_mod
from vss_core.build import BuildParams, build, report_dir
from vss_core.corpus import corpus_lock
from vss_core.errors import CorpusError, CorpusLockedError
from vss_core.params import PCAParams, TransitionParams, WaveletParams
from vss_core.pca import fit_hierarchical_pca

PARAMS = BuildParams(wavelet=WaveletParams(texture_levels=None),
                     pca=PCAParams(n_components=6), transitions=TransitionParams(block=32))


@pytest.fixture
def corpus(tmp_path, lowrank_corpus):
    path = tmp_path / "corpus"
    shutil.copytree(lowrank_corpus[0], path)
    return path


def test_build_stages_and_outputs(corpus):
    rep = build(corpus, PARAMS, num_workers=2)
    assert rep.stages == {"similarity": "built", "transitions": "built", "graph": "built"}
    sim = xr.open_zarr(corpus, group="similarity")
    assert sim.projections.shape == (71, 6)
    direct = fit_hierarchical_pca(corpus, PARAMS.wavelet, PARAMS.pca, num_workers=2)
    np.testing.assert_array_equal(sim.projections.values, direct.projections)
    assert sim.attrs["params"]["pca"]["n_components"] == 6
    assert len(sim.attrs["fingerprint"]) == 32
    # every derived array says how it was made
    assert sim.projections.attrs["fingerprint"] == sim.attrs["fingerprint"]
    assert sim.projections.attrs["params"]["pca"]["n_components"] == 6
    tr = xr.open_zarr(corpus, group="transitions")
    p = tr.P.values
    assert p.shape == (71, 71) and np.isfinite(p).all()
    assert p[5, 6] == pytest.approx(1.0)  # playing on
    assert not p[40].any()  # last frame of session a
    for pic in rep.pictures:
        assert pic.read_bytes()[:4] == b"\x89PNG" and pic.parent == report_dir(corpus)
    assert "Similarity basis: 6 components" in (report_dir(corpus) / "build_report.md").read_text()
    g = xr.open_zarr(corpus, group="graph")
    n_units = 20  # 10 intervals in each of the two sessions
    assert g.prob.shape == (n_units, n_units)
    assert g.prob.values[0, 1] == 1.0  # playing on
    assert g.attrs["counts"]["units"] == n_units
    assert "Unit graph: 20 units" in (report_dir(corpus) / "build_report.md").read_text()
    # the frames view is unchanged by the build
    assert xr.open_zarr(corpus).sizes["frame"] == 71


def test_unchanged_stages_are_skipped(corpus):
    build(corpus, PARAMS, num_workers=2)
    before = {s: tree_digest(corpus / s) for s in ("similarity", "transitions")}
    rep = build(corpus, PARAMS, num_workers=2)
    assert rep.stages == {"similarity": "unchanged", "transitions": "unchanged",
                          "graph": "unchanged"}
    assert {s: tree_digest(corpus / s) for s in before} == before
    # other transition parameters: only that stage is redone
    other = BuildParams(wavelet=PARAMS.wavelet, pca=PARAMS.pca,
                        transitions=TransitionParams(block=32, sigma_scale=0.25))
    rep = build(corpus, other, num_workers=2)
    assert rep.stages == {"similarity": "unchanged", "transitions": "built", "graph": "built"}


def test_new_session_triggers_rebuild(corpus):
    build(corpus, PARAMS, num_workers=2)
    write_sources(corpus, [LowRankSource("c", 20, 7)])
    rep = build(corpus, PARAMS, num_workers=2)
    assert rep.stages == {"similarity": "built", "transitions": "built", "graph": "built"}
    assert xr.open_zarr(corpus, group="transitions").P.shape == (91, 91)


def test_interrupted_build_keeps_last_result_and_resumes(corpus, monkeypatch):
    build(corpus, PARAMS, num_workers=2)
    before = tree_digest(corpus / "transitions")
    other = BuildParams(wavelet=PARAMS.wavelet, pca=PARAMS.pca,
                        transitions=TransitionParams(block=32, sigma_scale=0.3))

    def boom(group, *a, **k):
        group.create_array("P", shape=(3, 3), dtype="float32")  # half-written output
        raise KeyboardInterrupt("killed")

    monkeypatch.setattr(build_mod, "write_transitions", boom)
    with pytest.raises(KeyboardInterrupt):
        build(corpus, other, num_workers=2)
    assert tree_digest(corpus / "transitions") == before  # last complete result serves
    monkeypatch.undo()
    rep = build(corpus, other, num_workers=2)
    assert rep.stages == {"similarity": "unchanged", "transitions": "built", "graph": "built"}
    assert not (corpus / ".vss-build").exists()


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
