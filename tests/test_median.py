"""vss_core.similarity.median against scipy.ndimage.median_filter (the oracle)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import scipy.ndimage as ndi
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from vss_core.errors import VSSError
from vss_core.similarity.median import MedianInputError, median3, median3_halo


def oracle(x):
    return ndi.median_filter(x, size=3, mode="reflect")


def same_bits(a, b):
    """Bit-identical, reading -0.0 as +0.0 (either zero may win a tie of zeros)."""
    return np.array_equal((a + np.float32(0)).view(np.int32),
                          (b + np.float32(0)).view(np.int32))


dims = st.integers(1, 7)  # 1, 2, 3, odd and even sizes
shapes = st.tuples(dims, dims, dims)
finite32 = st.floats(width=32, allow_nan=False, allow_infinity=False)
few_values = st.sampled_from([-3.0e38, -7.5, -1.0, -0.0, 0.0, 1.0, 2.0, 1.0e-40, 3.0e38])


@settings(max_examples=150, deadline=None)
@given(arrays(np.float32, shapes, elements=finite32))
def test_equals_scipy_any_finite_values(x):
    got = median3(x)
    ref = oracle(x)
    assert got.dtype == np.float32 and got.shape == x.shape
    assert np.array_equal(got, ref)
    assert same_bits(got, ref)


@settings(max_examples=150, deadline=None)
@given(arrays(np.float32, shapes, elements=few_values))
def test_equals_scipy_many_ties(x):
    got = median3(x)
    assert np.array_equal(got, oracle(x))
    assert same_bits(got, oracle(x))


@settings(max_examples=60, deadline=None)
@given(st.tuples(st.integers(1, 5), st.integers(1, 40), st.integers(1, 70)),
       st.integers(0, 2**32 - 1), st.sampled_from([2, 5, 1000]))
def test_equals_scipy_wider_rows(shape, seed, levels):
    """Rows longer than a SIMD vector, with a vector remainder; few or many levels."""
    rng = np.random.default_rng(seed)
    x = (rng.integers(-levels, levels, shape) * 0.37).astype(np.float32)
    assert np.array_equal(median3(x), oracle(x))


@pytest.mark.parametrize("shape", [(9, 33, 40), (4, 64, 17), (3, 1, 130), (2, 130, 1)])
def test_equals_scipy_gaussian(shape):
    x = np.random.default_rng(7).standard_normal(shape).astype(np.float32) * 1e4
    assert same_bits(median3(x), oracle(x))


def test_zero_one_principle_exhaustive():
    """Every 0/1 window (after the per-pixel time sort) gives the 14th smallest of 27.

    A network of min/max selects a rank correctly for all inputs iff it does for all
    0/1 inputs.  The kernel first sorts each pixel's 3 frames, which maps any 0/1 input
    onto one of 4 sorted triples per pixel, so the 4**9 windows below cover every case.
    Case i sits in columns 3i..3i+2 of a (3, 3, 3N) volume; the output at frame 1, row 1,
    column 3i+1 sees exactly its 27 values.  Frame order is shuffled per case so the
    time sort itself is exercised too.
    """
    codes = np.array(list(itertools.product(range(4), repeat=9)), dtype=np.int8)  # (N, 9)
    n = len(codes)
    k = np.arange(3)
    triples = (k[None, None, :] >= 3 - codes[:, :, None]).astype(np.float32)  # (N, 9, 3)
    rng = np.random.default_rng(0)
    perm = np.argsort(rng.random((n, 9, 3)), axis=2)
    triples = np.take_along_axis(triples, perm, axis=2)
    # (N, h, w, t) -> (t, h, N, w) -> (3, 3, 3N)
    x = triples.reshape(n, 3, 3, 3).transpose(3, 1, 0, 2).reshape(3, 3, 3 * n)
    x = np.ascontiguousarray(x)
    got = median3(x)[1, 1, 1::3]
    expected = (codes.sum(axis=1) >= 14).astype(np.float32)  # ones in the window >= 14
    assert np.array_equal(got, expected)


def _chunked(seg, cuts):
    """median3_halo over seg split at cuts, reassembled."""
    bounds = [0, *cuts, len(seg)]
    parts = []
    for a, b in itertools.pairwise(bounds):
        first, last = a == 0, b == len(seg)
        block = seg[max(a - 1, 0):min(b + 1, len(seg))]
        parts.append(median3_halo(block, first, last))
    return np.concatenate(parts)


@settings(max_examples=80, deadline=None)
@given(st.integers(1, 12), st.integers(1, 6), st.integers(1, 9), st.data())
def test_halo_chunks_equal_whole(t, h, w, data):
    seed = data.draw(st.integers(0, 2**32 - 1))
    seg = np.random.default_rng(seed).integers(-4, 4, (t, h, w)).astype(np.float32)
    cuts = sorted(data.draw(st.sets(st.integers(1, t - 1), max_size=t - 1))) if t > 1 else []
    assert np.array_equal(_chunked(seg, cuts), median3(seg))


def test_halo_keeps_sessions_apart():
    """Two sessions stored back to back: chunking by session = filtering each alone."""
    rng = np.random.default_rng(3)
    s1 = rng.standard_normal((5, 8, 9)).astype(np.float32)
    s2 = rng.standard_normal((4, 8, 9)).astype(np.float32)
    store = np.concatenate([s1, s2])
    got = np.concatenate([median3_halo(store[0:6], True, False)[:4],  # chunk 0..3 (+halo 4)
                          median3_halo(store[3:5], False, True),      # frame 4, last of s1
                          median3_halo(store[5:9], True, True)])      # s2 whole
    assert np.array_equal(got, np.concatenate([oracle(s1), oracle(s2)]))
    assert not np.array_equal(got, oracle(store))  # mixing the sessions would differ


def test_halo_shapes_and_empty_interior():
    x = np.ones((2, 3, 4), np.float32)
    assert median3_halo(x, False, False).shape == (0, 3, 4)
    assert median3_halo(x, True, False).shape == (1, 3, 4)
    assert median3_halo(x, True, True).shape == (2, 3, 4)
    with pytest.raises(MedianInputError, match="fewer than its halo"):
        median3_halo(x[:1], False, False)


def test_out_argument_and_layout():
    x = np.random.default_rng(1).standard_normal((4, 6, 10)).astype(np.float32)
    out = np.empty_like(x)
    assert median3(x, out=out) is out
    assert np.array_equal(out, oracle(x))
    xt = np.asfortranarray(x)  # non-contiguous input is copied, same result
    assert np.array_equal(median3(xt), oracle(x))
    strided = x[:, ::2, 1::3]
    assert np.array_equal(median3(strided), oracle(strided))
    halo_out = np.empty((2, 6, 10), np.float32)
    assert median3_halo(x, False, False, out=halo_out) is halo_out
    assert np.array_equal(halo_out, oracle(x)[1:3])


def test_empty_axes():
    for shape in [(0, 3, 3), (3, 0, 3), (3, 3, 0)]:
        assert median3(np.zeros(shape, np.float32)).shape == shape


@pytest.mark.parametrize("bad, match", [
    (np.zeros((3, 3), np.float32), "3-D"),
    (np.zeros((2, 3, 3, 3), np.float32), "3-D"),
    (np.zeros((3, 3, 3), np.float64), "float32"),
    (np.zeros((3, 3, 3), np.int32), "float32"),
    ([[[1.0]]], "numpy.ndarray"),
])
def test_rejects_bad_arrays(bad, match):
    with pytest.raises(MedianInputError, match=match):
        median3(bad)
    with pytest.raises(ValueError, match=match):
        median3_halo(bad, True, True)


@pytest.mark.parametrize("value", [np.nan, np.inf, -np.inf])
def test_rejects_non_finite(value):
    x = np.zeros((4, 5, 6), np.float32)
    x[2, 3, 4] = value
    with pytest.raises(MedianInputError, match="frame 2 .* NaN or inf"):
        median3(x)
    with pytest.raises(MedianInputError, match="finite"):
        median3_halo(x[1:], False, True)  # a non-finite halo frame is rejected too


def test_rejects_bad_out():
    x = np.zeros((3, 4, 5), np.float32)
    with pytest.raises(MedianInputError, match="shape"):
        median3(x, out=np.empty((3, 4, 4), np.float32))
    with pytest.raises(MedianInputError, match="float32"):
        median3(x, out=np.empty((3, 4, 5), np.float64))
    with pytest.raises(MedianInputError, match="C-contiguous"):
        median3(x, out=np.empty((5, 4, 3), np.float32).T)
    with pytest.raises(MedianInputError, match="overlap"):
        median3(x, out=x)
    assert issubclass(MedianInputError, VSSError)
