"""Haar decomposition: perfect reconstruction, Parseval, agreement with PyWavelets."""

import numpy as np
import pytest
import pywt
from hypothesis import given, settings
from hypothesis import strategies as st

from vss_core.similarity.wavelets import haar2d, ihaar2d, level_shapes, max_levels


@st.composite
def images(draw):
    h = draw(st.integers(1, 6)) * 2 ** draw(st.integers(0, 4))
    w = draw(st.integers(1, 6)) * 2 ** draw(st.integers(0, 4))
    lead = draw(st.sampled_from([(), (2,), (3, 2)]))
    seed = draw(st.integers(0, 2**31))
    return np.random.default_rng(seed).normal(0, 10, size=lead + (h, w)).astype(np.float32)


@settings(max_examples=60, deadline=None)
@given(images())
def test_perfect_reconstruction(x):
    approx, details = haar2d(x)
    np.testing.assert_allclose(ihaar2d(approx, details), x, rtol=1e-5, atol=1e-4)


@settings(max_examples=30, deadline=None)
@given(images())
def test_parseval(x):
    approx, details = haar2d(x)
    energy = float((approx.astype(np.float64) ** 2).sum())
    energy += sum(float((d.astype(np.float64) ** 2).sum()) for d in details)
    np.testing.assert_allclose(energy, float((x.astype(np.float64) ** 2).sum()), rtol=1e-5)


@pytest.mark.parametrize("shape", [(200, 200), (512, 512), (48, 80), (6, 10)])
def test_equals_pywavelets(shape):
    x = np.random.default_rng(0).normal(size=shape).astype(np.float32)
    levels = max_levels(shape)
    approx, details = haar2d(x)
    ref = pywt.wavedec2(x.astype(np.float64), "haar", level=levels)
    np.testing.assert_allclose(approx, ref[0], rtol=1e-5, atol=1e-5)
    for m in range(1, levels + 1):
        # pywt lists the coarsest level first; its (cH, cV, cD) is our (H, V, D)
        for band, ours in zip(ref[levels - m + 1], details[m - 1]):
            np.testing.assert_allclose(ours, band, rtol=1e-5, atol=1e-5)


def test_levels_of_non_powers_of_two():
    assert max_levels((200, 200)) == 3  # 200 = 8 * 25
    assert max_levels((512, 512)) == 9
    assert max_levels((25, 25)) == 0
    assert level_shapes((200, 200), 3) == [(100, 100), (50, 50), (25, 25), (25, 25)]
    with pytest.raises(ValueError, match="at most 3 fit"):
        haar2d(np.zeros((200, 200), np.float32), levels=4)


def test_leading_axes_are_independent():
    x = np.random.default_rng(1).normal(size=(4, 3, 16, 8)).astype(np.float32)
    a, d = haar2d(x)
    a1, d1 = haar2d(x[2, 1])
    np.testing.assert_array_equal(a[2, 1], a1)
    for dm, dm1 in zip(d, d1):
        np.testing.assert_array_equal(dm[2, 1], dm1)
