"""Transition matrix against a brute-force reference built on scipy's cdist."""

import numpy as np
import pytest
import zarr
from scipy.spatial.distance import cdist

from vss_core.params import TransitionParams
from vss_core.similarity.transitions import (
    mean_distance,
    sampled_mean_distance,
    session_ids,
    transition_block,
    write_transitions,
)

SESSIONS = [{"frame_start": 0, "n_frames": 23}, {"frame_start": 23, "n_frames": 1},
            {"frame_start": 24, "n_frames": 17}]


def reference(y, sessions, sigma_scale=0.5, taps=(0.25, 0.5, 0.25)):
    n = len(y)
    d = cdist(y.astype(np.float64), y.astype(np.float64))
    sigma = sigma_scale * d[~np.eye(n, dtype=bool)].mean()
    sess = np.zeros(n, int)
    for k, s in enumerate(sessions):
        sess[s["frame_start"]:s["frame_start"] + s["n_frames"]] = k
    has_next = np.array([i + 1 < n and sess[i + 1] == sess[i] for i in range(n)])
    p0 = np.zeros((n, n))
    for a in range(n):
        if has_next[a]:
            p0[a] = np.exp(-d[a + 1] / sigma)
    h = len(taps) // 2
    p = np.zeros((n, n))
    for a in range(n):
        if not has_next[a]:
            continue
        for b in range(n):
            num = den = 0.0
            for k, w in zip(range(-h, h + 1), taps):
                i, j = a + k, b + k
                if 0 <= i < n and 0 <= j < n and sess[i] == sess[a] and sess[j] == sess[b] \
                        and has_next[i]:
                    num += w * p0[i, j]
                    den += w
            p[a, b] = num / den
    return p, sigma


@pytest.fixture
def y():
    return np.random.default_rng(3).normal(size=(41, 10)).astype(np.float32)


def test_mean_distance(y):
    d = cdist(y, y)
    assert mean_distance(y, 7, num_workers=2) == pytest.approx(d.sum() / (41 * 40), rel=1e-9)


def test_sampled_mean_distance_is_within_its_standard_error_of_the_exact_mean():
    """A trajectory like frames' (a slow random walk, so most pairs are far apart and
    neighbours are close): the seeded sample's mean lies within 4 standard errors of
    the exact all-pairs mean, the same value every call, and the exact mean is used
    when the sample would not be smaller than the pairs."""
    rng = np.random.default_rng(11)
    walk = np.cumsum(rng.normal(size=(400, 10)), axis=0).astype(np.float32)
    d = cdist(walk.astype(np.float64), walk.astype(np.float64))[~np.eye(400, dtype=bool)]
    pairs = 5_000  # 400 x 399 > 16 x 5,000: sampled
    est = mean_distance(walk, 64, pairs=pairs)
    assert est == sampled_mean_distance(walk, pairs) == mean_distance(walk, 64, pairs=pairs)
    se = d.std() / np.sqrt(pairs)
    assert abs(est - d.mean()) <= 4 * se, (est, d.mean(), se)
    assert est != pytest.approx(d.mean(), rel=1e-9)  # it is a sample, not the sum
    # where the exact sum is the faster (at most 16 x the pairs), it is taken
    assert mean_distance(walk, 64, pairs=400 * 399 // 16) == pytest.approx(d.mean(), rel=1e-9)
    assert sampled_mean_distance(walk, pairs, seed=1) != est
    with pytest.raises(ValueError, match="pairs is 0"):
        sampled_mean_distance(walk, 0)
    with pytest.raises(ValueError, match="1 frame"):
        sampled_mean_distance(walk[:1], 10)


def test_sigma_pairs_is_validated():
    for bad in (-1, 2.5, True):
        with pytest.raises(ValueError, match="sigma_pairs"):
            TransitionParams(sigma_pairs=bad)


@pytest.mark.parametrize("block", [16, 29, 64])
def test_blockwise_matrix_equals_brute_force(tmp_path, y, block):
    ref, sigma = reference(y, SESSIONS)
    g = zarr.open_group(str(tmp_path / "t.zarr"), mode="w")
    info = write_transitions(g, y, SESSIONS, TransitionParams(block=block), num_workers=2,
                             thumb_size=8)
    assert info["sigma"] == pytest.approx(sigma, rel=1e-9)
    np.testing.assert_allclose(g["P"][:], ref, rtol=1e-5, atol=1e-7)
    assert g["P"].chunks == (info["pool"] * (block // info["pool"]),) * 2 or block < info["pool"]


def test_playing_on_is_one_and_session_ends_are_zero(y):
    sess = session_ids(SESSIONS, 41)
    p = transition_block(y, sess, 1.0, (0.25, 0.5, 0.25), 0, 41, 0, 41)
    for a in range(40):
        if sess[a] == sess[a + 1]:
            assert p[a, a + 1] == 1.0  # exactly: a frame's distance to itself is 0
    for last in (22, 23, 40):  # last frames of the three sessions: no successor
        assert not p[last].any()
    assert (p >= 0).all() and (p <= 1 + 1e-6).all()


def test_thumbnail_is_mean_pooled(tmp_path, y):
    g = zarr.open_group(str(tmp_path / "t.zarr"), mode="w")
    info = write_transitions(g, y, SESSIONS, TransitionParams(block=16), num_workers=1,
                             thumb_size=10)
    pool, p = info["pool"], g["P"][:]
    assert pool == 5
    np.testing.assert_allclose(info["thumbnail"][1, 2], p[5:10, 10:15].mean(), rtol=1e-5)
