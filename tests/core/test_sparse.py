"""Sparse sampling strategies and the sparse-depth map S."""
import numpy as np
import pytest

from probemde_core.model import sparse
from probemde_core.errors import ProbeMDEError
from probemde_core.training.profile import settings_from_profile


def _depth(h=32, w=40, invalid_frac=0.3, seed=0):
    rng = np.random.default_rng(seed)
    d = rng.uniform(0.01, 0.1, size=(h, w)).astype(np.float32)
    d[rng.random((h, w)) < invalid_frac] = np.nan
    d[0, :5] = 0.0  # non-positive is invalid too
    return d


def _flat_valid(d, flat):
    return np.all(np.isfinite(d.reshape(-1)[flat]) & (d.reshape(-1)[flat] > 0))


def test_random_draws_k_distinct_valid_pixels_deterministically():
    d = _depth()
    a = sparse.sample_points(d, "random", np.random.default_rng(5), k=25)
    b = sparse.sample_points(d, "random", np.random.default_rng(5), k=25)
    c = sparse.sample_points(d, "random", np.random.default_rng(6), k=25)
    assert a.shape == (25, 3)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    uv = a[:, :2].astype(int)
    assert len({tuple(p) for p in uv}) == 25
    np.testing.assert_allclose(a[:, 2], d[uv[:, 1], uv[:, 0]])
    assert np.all(np.isfinite(a[:, 2]) & (a[:, 2] > 0))


def test_random_with_more_points_than_valid_returns_all_valid():
    d = np.full((8, 8), np.nan, np.float32)
    d[2, 3] = d[5, 1] = 0.05
    pts = sparse.sample_points(d, "random", np.random.default_rng(0), k=10)
    assert sorted(map(tuple, pts[:, :2].astype(int))) == [(1, 5), (3, 2)]


def test_cluster_points_are_valid_and_near_few_centres():
    d = _depth(64, 64, invalid_frac=0.1)
    rng = np.random.default_rng(1)
    flat = sparse.cluster_indices(d, n_clusters=2, points_per_cluster=40, sigma_px=2.0, rng=rng)
    assert len(flat) > 10 and _flat_valid(d, flat)
    v, u = np.divmod(flat, 64)
    # two tight clusters: every point lies within 5 sigma of one of two centres -> k-means-free check:
    # sort by u+v and the spread of points is far smaller than uniform sampling would give
    pts = np.stack([u, v], 1).astype(float)
    dists = np.linalg.norm(pts[:, None] - pts[None], axis=2)
    near = (dists < 10 * 2.0).sum(1)
    assert near.min() >= len(pts) // 4  # each point has many neighbours (clustered)
    np.testing.assert_array_equal(flat, sparse.cluster_indices(d, 2, 40, 2.0, np.random.default_rng(1)))


def test_pixel_likelihood_keeps_each_valid_pixel_with_fixed_probability():
    d = _depth(100, 100, invalid_frac=0.5)
    n_valid = len(sparse.valid_pixels(d))
    flat = sparse.pixel_likelihood_indices(d, 0.1, np.random.default_rng(2))
    assert _flat_valid(d, flat)
    assert abs(len(flat) - 0.1 * n_valid) < 4 * np.sqrt(0.1 * 0.9 * n_valid)


def test_unknown_strategy_raises():
    with pytest.raises(ValueError, match="unknown sparse sampling strategy"):
        sparse.sample_points(_depth(), "grid", np.random.default_rng(0))


DENSITY = {"random_points": [1, 50], "cluster_count": [1, 3], "cluster_points": [2, 10],
           "cluster_sigma_frac": [0.02, 0.1], "pixel_probability": [0.005, 0.05]}


def test_training_sets_include_empty_then_strategies_at_varying_density():
    d = _depth(48, 48, invalid_frac=0.2)
    sets = sparse.draw_training_indices(d, 10, np.random.default_rng(3), DENSITY, n_empty=1)
    assert len(sets) == 10 and len(sets[0]) == 0
    assert all(len(s) > 0 for s in sets[1:])
    assert all(_flat_valid(d, s) for s in sets[1:])
    assert len({len(s) for s in sets[1:]}) > 3  # densities vary
    again = sparse.draw_training_indices(d, 10, np.random.default_rng(3), DENSITY, n_empty=1)
    assert all(np.array_equal(a, b) for a, b in zip(sets, again))


def _max_within(d_shape, flat, radius_px=5.0):
    v, u = np.divmod(flat, d_shape[1])
    pair = np.hypot(u[:, None] - u[None, :], v[:, None] - v[None, :])
    return int((pair <= radius_px).sum(axis=1).max())


def test_dense_cluster_sets_pack_many_touches_within_a_few_pixels_and_q0_keeps_the_old_draws():
    d = _depth(128, 128, invalid_frac=0.05)
    plain = sparse.draw_training_indices(d, 10, np.random.default_rng(3), DENSITY)
    off = sparse.draw_training_indices(d, 10, np.random.default_rng(3), {**DENSITY, "dense_cluster_probability": 0.0})
    assert all(np.array_equal(a, b) for a, b in zip(plain, off))          # q = 0: the draws of old profiles
    rng = np.random.default_rng(0)
    dense = [sparse.draw_training_indices(d, 10, rng, {**DENSITY, "dense_cluster_probability": 1.0})
             for _ in range(20)]
    sets = [s for image in dense for s in image[1:]]
    assert all(_flat_valid(d, s) and len(np.unique(s)) == len(s) for s in sets)
    packed = [_max_within(d.shape, s) for s in sets]
    assert np.median(packed) >= 8 and max(packed) >= 25                     # greedy planners: 25 within 5 px
    assert max(_max_within(d.shape, s) for s in plain[1:]) < max(packed)
    with pytest.raises(ProbeMDEError, match="dense clusters must be in"):
        settings_from_profile("cpu", dense_cluster_probability=1.5)


def test_disc_indices_draws_distinct_valid_pixels_inside_the_disc():
    d = _depth(40, 40, invalid_frac=0.2)
    flat = sparse.disc_indices(d, (20, 15), 25, 5.0, np.random.default_rng(1))
    v, u = np.divmod(flat, 40)
    assert len(flat) == 25 and len(np.unique(flat)) == 25 and _flat_valid(d, flat)
    assert np.all(np.hypot(u - 20, v - 15) <= 5.0)
    everything = sparse.disc_indices(d, (20, 15), 10_000, 2.0, np.random.default_rng(1))
    assert 0 < len(everything) <= 13                                         # no more than the disc holds


def test_sparse_map_encodes_depth_scaled_with_minus_one_elsewhere():
    pts = np.array([[1.2, 2.4, 0.05], [3.0, 0.0, 0.02]])
    s = sparse.sparse_map(pts, 5, 4, sparse.depth_encoding("linear"))
    assert s.shape == (4, 5) and s.dtype == np.float32
    assert s[2, 1] == pytest.approx(0.05 / sparse.SPARSE_DEPTH_SCALE_M)
    assert s[0, 3] == pytest.approx(0.02 / sparse.SPARSE_DEPTH_SCALE_M)
    mask = np.ones_like(s, bool)
    mask[2, 1] = mask[0, 3] = False
    assert np.all(s[mask] == -1.0)
    assert np.all(s[~mask] > 0)  # encoded depths never collide with the sentinel


def test_sparse_map_later_points_overwrite_earlier_and_empty_is_all_unobserved():
    s = sparse.sparse_map(np.array([[1, 1, 0.05], [1.4, 0.6, 0.08], [0, 0, 0.01]]), 3, 3)
    assert s[1, 1] == pytest.approx(np.log(0.08 / sparse.LOG_DEPTH_REFERENCE_M))  # default: log code
    assert np.all(sparse.sparse_map(np.zeros((0, 3)), 4, 2) == -1.0)
    assert np.all(sparse.sparse_map([], 4, 2) == -1.0)


@pytest.mark.parametrize("pts, msg", [([[4.6, 0, 0.05]], "outside"), ([[-0.6, 0, 0.05]], "outside"),
                                      ([[1, 1, 0.0]], "positive"), ([[1, np.nan, 0.05]], "finite")])
def test_sparse_map_rejects_bad_points(pts, msg):
    with pytest.raises(ValueError, match=msg):
        sparse.sparse_map(np.array(pts), 5, 4)


def test_log_encoding_is_positive_monotone_and_never_meets_the_sentinel():
    enc = sparse.depth_encoding("log")
    d = np.array([1e-5, 1e-4, 0.003, 0.05, 0.12])
    e = sparse.encode_depth(d, enc)
    assert np.all(e >= 0) and np.all(np.diff(e[1:]) > 0)
    np.testing.assert_allclose(e[2:], np.log(d[2:] / sparse.LOG_DEPTH_REFERENCE_M))
    s = sparse.sparse_map([[1, 1, 0.05]], 3, 3, enc)
    assert s[1, 1] == pytest.approx(np.log(0.05 / 1e-4)) and (s == -1).sum() == 8
    import torch
    np.testing.assert_allclose(sparse.encode_depth(torch.tensor(d), enc).numpy(), e)
    with pytest.raises(ValueError, match="unknown sparse depth encoding"):
        sparse.depth_encoding("sqrt")
