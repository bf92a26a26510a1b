"""The uncertainty-free coverage baselines: spaced random keeps its distance, farthest point is maximin."""
import numpy as np

from probemde_core.planning import make_planner
from probemde_core.model.prediction import Prediction

SHAPE = (20, 24)


def flat_prediction(shape=SHAPE):
    return Prediction(depth=np.full(shape, 0.05), variance=np.ones(shape), u_total=1.0, gradient=np.zeros(shape))


def min_distance(points, others):
    d = np.hypot(*(points[:, None, :] - others[None, :, :]).transpose(2, 0, 1))
    return d.min()


def test_spaced_random_keeps_the_exclusion_radius_from_touches_and_earlier_picks():
    measured = np.zeros(SHAPE, dtype=bool)
    measured[10, 12] = measured[3, 3] = True
    radius = 0.2
    px = make_planner("spaced_random", exclusion_radius=radius).select(flat_prediction(), measured, 4,
                                                                        np.random.default_rng(3))
    r_px = radius * (max(SHAPE) - 1)
    touched = np.argwhere(measured)[:, ::-1]
    assert min_distance(px, touched) > r_px
    pairwise = np.hypot(*(px[:, None] - px[None]).transpose(2, 0, 1))[~np.eye(4, dtype=bool)]
    assert pairwise.min() > r_px


def test_spaced_random_shrinks_the_radius_when_nothing_is_left_and_is_random():
    measured = np.zeros(SHAPE, dtype=bool)
    planner = make_planner("spaced_random", exclusion_radius=2.0)      # larger than the image
    px = planner.select(flat_prediction(), measured, 6, np.random.default_rng(0))
    assert len({tuple(p) for p in px.tolist()}) == 6                    # still 6 distinct pixels
    other = planner.select(flat_prediction(), measured, 6, np.random.default_rng(1))
    assert not np.array_equal(px, other)                                # different seeds, different draws


def test_spaced_random_ignores_uncertainty():
    rng_a, rng_b = np.random.default_rng(5), np.random.default_rng(5)
    p = flat_prediction()
    q = Prediction(depth=p.depth, variance=np.random.default_rng(0).random(SHAPE), u_total=3.0,
                   gradient=np.random.default_rng(1).normal(size=SHAPE))
    planner = make_planner("spaced_random")
    np.testing.assert_array_equal(planner.select(p, None, 5, rng_a), planner.select(q, None, 5, rng_b))


def test_farthest_point_is_greedy_maximin_and_deterministic():
    measured = np.zeros(SHAPE, dtype=bool)
    measured[0, 0] = True
    planner = make_planner("farthest_point")
    px = planner.select(flat_prediction(), measured, 3, np.random.default_rng(0))
    assert tuple(px[0]) == (SHAPE[1] - 1, SHAPE[0] - 1)                # farthest from the touch at (0, 0)
    v, u = np.mgrid[0:SHAPE[0], 0:SHAPE[1]]
    allpx = np.stack([u.ravel(), v.ravel()], axis=1)
    chosen = [np.array([0, 0])]
    for p in px:                                                        # each pick maximises the min distance
        d = np.min([np.hypot(*(allpx - c).T) for c in chosen], axis=0)
        assert d[p[1] * SHAPE[1] + p[0]] >= d.max() - 0.5              # cv2's L2 mask-5 distance is approximate
        chosen.append(p)
    np.testing.assert_array_equal(px, planner.select(flat_prediction(), measured, 3, np.random.default_rng(9)))


def test_farthest_point_starts_at_the_centre_of_the_allowed_pixels():
    mask = np.zeros(SHAPE, dtype=bool)
    mask[4:9, 10:15] = True
    px = make_planner("farthest_point").select(flat_prediction(), None, 2, np.random.default_rng(0), mask=mask)
    assert tuple(px[0]) == (12, 6) and mask[px[:, 1], px[:, 0]].all()
