"""Wavelet features and hierarchical streaming PCA against independent references
(PyWavelets, scipy's median filter, scikit-learn's exact PCA)."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import pywt
import zarr
from conftest import LowRankSource, write_sources
from scipy.linalg import subspace_angles
from scipy.ndimage import median_filter
from sklearn.decomposition import PCA

from vss_core.errors import CorpusError
from vss_core.params import PCAParams, WaveletParams
from vss_core.similarity.features import block_layout, session_spans, span_features
from vss_core.similarity.pca import fit_hierarchical_pca

WP = WaveletParams(texture_levels=None)


def reference_fill(sources):
    """Per-pixel mean of finite depth; pixels never finite get the overall mean."""
    depth = np.concatenate([s.depth for s in sources]).astype(np.float64)
    with np.errstate(invalid="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        fill = np.nanmean(depth, axis=0)
    fill[np.isnan(fill)] = np.nanmean(depth)
    return fill.astype(np.float32)


def reference_features(sources, wparams=WP):
    """F x D matrices per block, built with pywt + scipy only."""
    fill = reference_fill(sources)
    out = {}
    for s in sources:
        # documented preprocessing: holes filled, depth relative to the fill map's mean
        d = np.where(np.isfinite(s.depth), s.depth, fill) - np.float32(fill.astype(np.float64).mean())
        t = np.moveaxis(s.texture.astype(np.float32), -1, 1)  # (n, 3, h, w)
        for modality, frames in (("depth", d[:, None]), ("texture", t)):
            levels = pywt.dwt_max_level(min(frames.shape[-2:]), 2)
            levels = min(levels, _even_levels(frames.shape[-2:]))
            coeffs = pywt.wavedec2(frames, "haar", level=levels, axes=(-2, -1))
            for m in range(1, levels + 1):
                bands = np.stack(coeffs[levels - m + 1], axis=1)  # (n, 3, C, h, w)
                if m <= wparams.median_levels:
                    for b in range(3):
                        for c in range(bands.shape[2]):
                            bands[:, b, c] = median_filter(bands[:, b, c], size=3, mode="reflect")
                out.setdefault(f"{modality}/L{m}", []).append(bands.reshape(len(bands), -1))
            out.setdefault(f"{modality}/A", []).append(coeffs[0].reshape(len(frames), -1))
    return {k: np.concatenate(v).astype(np.float64) for k, v in out.items()}


def _even_levels(shape):
    h, w, n = *shape, 0
    while h % 2 == 0 and w % 2 == 0:
        h, w, n = h // 2, w // 2, n + 1
    return n


def test_features_equal_pywt_and_scipy(lowrank_corpus):
    path, sources = lowrank_corpus
    ref = reference_features(sources)
    d, t = zarr.open_array(f"{path}/depth"), zarr.open_array(f"{path}/texture")
    fill = reference_fill(sources)
    sessions = [{"frame_start": 0, "n_frames": 41}, {"frame_start": 41, "n_frames": 30}]
    got = {}
    for lo, hi, slo, shi in session_spans(sessions, 16):
        for k, v in span_features(d, t, fill, lo, hi, slo, shi, WP).items():
            g, n, m = v.shape
            got.setdefault(k, []).append(v.transpose(1, 0, 2).reshape(n, g * m))
    names = [b.name for b in block_layout((16, 16), (32, 32), WP)]
    assert sorted(got) == sorted(ref) == sorted(names)
    for k in ref:
        # float32 arithmetic: errors scale with the largest intermediate value, the
        # modality's coarsest approximation
        scale = np.abs(ref[k.split("/")[0] + "/A"]).max()
        np.testing.assert_allclose(np.concatenate(got[k]), ref[k], rtol=1e-5,
                                   atol=8 * np.finfo(np.float32).eps * scale, err_msg=k)


def test_pca_matches_sklearn(lowrank_corpus):
    path, sources = lowrank_corpus
    ref = reference_features(sources)
    res = fit_hierarchical_pca(path, WP, PCAParams(per_level=4, oversample=8,
                                                   power_iterations=2, n_components=6),
                               num_workers=2)
    for bp in res.blocks:
        x = ref[bp.block.name]
        k = min(4, x.shape[1])
        sk = PCA(n_components=k, svd_solver="full").fit(x)
        np.testing.assert_allclose(bp.mean, x.mean(axis=0), rtol=1e-4, atol=1e-4)
        np.testing.assert_allclose(bp.total_variance, x.var(axis=0, ddof=1).sum(), rtol=1e-4)
        # the leading components (clear spectral gap in this data) match closely
        strong = int(np.sum(sk.explained_variance_ > 10 * sk.explained_variance_[-1])) or 1
        np.testing.assert_allclose(bp.variance[:strong], sk.explained_variance_[:strong],
                                   rtol=2e-3)
        ang = subspace_angles(bp.components[:strong].T.astype(np.float64),
                              sk.components_[:strong].T)
        assert ang.max() < 1e-2, (bp.block.name, ang)
        # projections = centred data on the components
        proj = (x - x.mean(axis=0)) @ bp.components[:strong].T.astype(np.float64)
        np.testing.assert_allclose(bp.projections[:, :strong], proj, rtol=1e-2,
                                   atol=1e-3 * np.abs(proj).max())


def test_a_span_with_no_fit_frame_adds_nothing(lowrank_corpus):
    """Frames without a head pose are left out of the fit; a whole span of them (here
    session b, one span) once turned the approximations' sums of squares into NaN
    (0 frames x a 0/0 mean) and the build into "the corpus has no variance"."""
    path, sources = lowrank_corpus
    ref = reference_features(sources)
    mask = np.zeros(71, bool)
    mask[:41] = True
    res = fit_hierarchical_pca(path, WP, PCAParams(per_level=4, oversample=8, n_components=4),
                               fit_mask=mask, num_workers=2)
    assert res.n_used == 41 and res.projections.shape == (71, 4)
    assert np.isfinite(res.projections).all()
    for bp in res.blocks:
        x = ref[bp.block.name][:41]
        np.testing.assert_allclose(bp.mean, x.mean(axis=0), rtol=1e-4, atol=1e-4)
        np.testing.assert_allclose(bp.total_variance, x.var(axis=0, ddof=1).sum(), rtol=1e-4)


def weighted_matrix(ref, depth_weight=1.0, texture_weight=1.0):
    """All blocks side by side, each modality scaled to total variance = its weight."""
    out = []
    for modality, w in (("depth", depth_weight), ("texture", texture_weight)):
        xs = [v for k, v in sorted(ref.items()) if k.startswith(modality)]
        tv = sum(x.var(axis=0, ddof=1).sum() for x in xs)
        out += [x * np.sqrt(w / tv) for x in xs]
    return np.concatenate(out, axis=1)


def test_global_basis_matches_full_pca(lowrank_corpus):
    """The hierarchy (per-level PCA, then PCA of the stacked scores) gives the same
    leading directions as one exact PCA of the whole weighted coefficient matrix."""
    path, sources = lowrank_corpus
    full = weighted_matrix(reference_features(sources))
    sk = PCA(n_components=4, svd_solver="full").fit(full)
    res = fit_hierarchical_pca(path, WP, PCAParams(n_components=4, per_level=6,
                                                   power_iterations=1), num_workers=2)
    assert res.projections.shape == (71, 4)
    np.testing.assert_allclose(res.global_variance[:4], sk.explained_variance_, rtol=2e-2)
    np.testing.assert_allclose(res.explained, sk.explained_variance_ratio_.sum(), rtol=2e-2)
    ours = res.projections.astype(np.float64)
    theirs = sk.transform(full)
    assert np.degrees(subspace_angles(ours, theirs)).max() < 2.0
    # rank-4 motion + little noise: 4 global components explain nearly everything
    assert res.explained > 0.9
    assert np.all(np.diff(res.global_variance) <= 1e-12)


def test_modality_weights(lowrank_corpus):
    path, _ = lowrank_corpus
    dep = fit_hierarchical_pca(path, WP, PCAParams(n_components=3, texture_weight=0.0),
                               num_workers=2)
    tex_rows = [i for i, (name, _) in enumerate(dep.score_index) if name.startswith("texture/")]
    assert not np.abs(dep.global_components[tex_rows]).any()
    assert dep.modality_scale["texture"] == 0.0


def test_deterministic(lowrank_corpus):
    path, _ = lowrank_corpus
    a = fit_hierarchical_pca(path, WP, PCAParams(n_components=4), num_workers=2)
    b = fit_hierarchical_pca(path, WP, PCAParams(n_components=4), num_workers=1)
    np.testing.assert_array_equal(a.projections, b.projections)


def test_too_few_frames(tmp_path):
    path = write_sources(tmp_path / "c", [LowRankSource("a", 6, 1)])
    with pytest.raises(CorpusError, match="6 frames; the PCA needs at least"):
        fit_hierarchical_pca(path, WP, PCAParams(n_components=10))


def test_constant_corpus_is_an_error(tmp_path):
    src = LowRankSource("a", 12, 1, noise=0.0, holes=False)
    src.depth[:] = 500.0
    src.texture[:] = 0.5
    path = write_sources(tmp_path / "c", [src])
    with pytest.raises(CorpusError, match="no variance"):
        fit_hierarchical_pca(path, WP, PCAParams(n_components=3))


def test_nan_holes_never_reach_the_metric(lowrank_corpus):
    path, sources = lowrank_corpus
    assert np.isnan(sources[0].depth).any()
    res = fit_hierarchical_pca(path, WP, PCAParams(n_components=4), num_workers=2)
    assert np.isfinite(res.projections).all()
    assert np.isfinite(res.depth_fill).all()


def test_constant_modality_is_weighed_out(tmp_path):
    """A modality without variance (here: texture) gets scale 0; depth alone makes the
    metric, with no NaN."""
    src = LowRankSource("a", 20, 3)
    src.texture[:] = 0.25
    path = write_sources(tmp_path / "c", [src])
    res = fit_hierarchical_pca(path, WP, PCAParams(n_components=3))
    assert res.modality_scale["texture"] == 0.0
    assert all(b.total_variance == 0.0 for b in res.blocks if b.block.modality == "texture")
    assert np.isfinite(res.projections).all()
    assert 0.5 < res.explained <= 1.0
