"""The probe planners: shared rules (free, distinct, deterministic), greedy correctness, SVGD behaviour.
The look-ahead planner predicts with an ensemble: the shared-rule tests bind a tiny one (tests/core/test_lookahead.py
tests its scoring)."""
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from probemde_core.model.ensemble import Ensemble
from probemde_core.errors import ProbeMDEError
from probemde_core.planning import (arm_touch_options, free_pixels, make_planner, planner_names, planner_options,
                                    with_arm_touch_options)
from probemde_core.model.prediction import Prediction

from helpers import tiny_ensemble


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    return Ensemble.load(tiny_ensemble(tmp_path_factory.mktemp("ens") / "tiny", rgb_only=False))


def bound_planner(name, ensemble, **kw):
    """make_planner(name, **kw), bound to ``ensemble`` when it predicts itself (lookahead)."""
    p = make_planner(name, **kw)
    return p.bind(ensemble) if p.predicts_itself else p


def prediction(variance, gradient):
    """A hand-made prediction; the image and (no) touches are what a planner that predicts itself is given."""
    variance = np.asarray(variance, dtype=np.float64)
    rgb = np.random.default_rng(variance.size).integers(0, 256, size=variance.shape + (3,), dtype=np.uint8)
    return Prediction(depth=np.full(variance.shape, 0.05), variance=variance,
                      u_total=float(variance.mean()), gradient=np.asarray(gradient, dtype=np.float64),
                      rgb=rgb, sparse_points=np.zeros((0, 3)))


def blob(shape, u, v, sigma, amp=1.0):
    vv, uu = np.mgrid[0:shape[0], 0:shape[1]]
    return amp * np.exp(-((uu - u) ** 2 + (vv - v) ** 2) / (2.0 * sigma ** 2))


@st.composite
def planning_problem(draw):
    h = draw(st.integers(2, 14))
    w = draw(st.integers(2, 14))
    seed = draw(st.integers(0, 2 ** 31))
    rng = np.random.default_rng(seed)
    variance = rng.gamma(1.0, 1e-6, size=(h, w))
    gradient = rng.normal(0.0, 1e-4, size=(h, w))
    if draw(st.booleans()):  # ties and flat maps are where greedy and SVGD tie-breaking matter
        variance = np.round(variance, 6)
        gradient = np.zeros((h, w)) if draw(st.booleans()) else gradient
    measured = rng.random((h, w)) < draw(st.floats(0.0, 0.6))
    mask = rng.random((h, w)) < draw(st.floats(0.3, 1.0)) if draw(st.booleans()) else None
    free = free_pixels((h, w), measured, mask)
    n = draw(st.integers(0, int(min(free.sum(), 12))))
    return prediction(variance, gradient), measured, mask, n, seed, free


@pytest.mark.parametrize("name", planner_names())
@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(problem=planning_problem(), mask_in_constructor=st.booleans())
def test_rules_hold_for_every_planner(name, problem, mask_in_constructor, tiny):
    pred, measured, mask, n, seed, free = problem
    kw = dict(iterations=20) if name in ("stein_variance", "probemde") else {}
    if mask_in_constructor:
        p = bound_planner(name, tiny, mask=mask, **kw)
        pick = lambda g: p.select(pred, measured, n, g)  # noqa: E731
    else:
        p = bound_planner(name, tiny, **kw)
        pick = lambda g: p.select(pred, measured, n, g, mask=mask)  # noqa: E731
    px = pick(np.random.default_rng(seed))
    assert px.shape == (n, 2) and px.dtype == np.int64
    h, w = free.shape
    assert np.all((px[:, 0] >= 0) & (px[:, 0] < w) & (px[:, 1] >= 0) & (px[:, 1] < h))
    assert free[px[:, 1], px[:, 0]].all(), "returned a measured or masked pixel"
    assert len({tuple(p) for p in px.tolist()}) == n, "returned duplicates"
    np.testing.assert_array_equal(px, pick(np.random.default_rng(seed)))


def test_constructor_and_select_masks_combine(tiny):
    pred = prediction(np.ones((6, 6)), -np.ones((6, 6)))
    left = np.zeros((6, 6), bool)
    left[:, :3] = True
    top = np.zeros((6, 6), bool)
    top[:3] = True
    for name in planner_names():
        px = bound_planner(name, tiny, mask=left).select(pred, None, 9, np.random.default_rng(0), mask=top)
        assert {tuple(p) for p in px.tolist()} == {(u, v) for u in range(3) for v in range(3)}, name


def test_greedy_variance_picks_highest_variance():
    rng = np.random.default_rng(5)
    var = rng.random((10, 12))
    measured = np.zeros_like(var, bool)
    measured[np.unravel_index(np.argmax(var), var.shape)] = True  # the best one is already measured
    px = make_planner("greedy_variance").select(prediction(var, np.zeros_like(var)), measured, 4,
                                                np.random.default_rng(0))
    order = np.argsort(-var, axis=None)
    expected = [(int(i % 12), int(i // 12)) for i in order[1:5]]
    assert [tuple(p) for p in px.tolist()] == expected


def test_greedy_gradient_uses_magnitude():
    grad = np.zeros((5, 5))
    grad[1, 2] = -3.0   # large negative: most reduction
    grad[4, 0] = 2.0    # large positive: counts by magnitude (paper: largest-magnitude gradient)
    grad[0, 0] = 1.0
    grad[3, 3] = -0.5
    var = np.ones((5, 5))
    px = make_planner("greedy_gradient").select(prediction(var, grad), None, 3, np.random.default_rng(0))
    assert [tuple(p) for p in px.tolist()] == [(2, 1), (0, 4), (0, 0)]


def test_greedy_skips_masked_and_nonfinite_last():
    var = np.arange(16, dtype=float).reshape(4, 4)
    var[3, 3] = np.nan
    mask = np.ones((4, 4), bool)
    mask[3, 2] = False  # the highest finite value is not allowed
    px = make_planner("greedy_variance", mask=mask).select(prediction(var, var), None, 2, np.random.default_rng(0))
    assert [tuple(p) for p in px.tolist()] == [(1, 3), (0, 3)]


def test_random_is_uniform_over_free_pixels():
    mask = np.zeros((8, 8), bool)
    mask[2:6, 2:6] = True
    pred = prediction(np.ones((8, 8)), np.zeros((8, 8)))
    counts = np.zeros((8, 8))
    planner = make_planner("random", mask=mask)
    rng = np.random.default_rng(0)
    for _ in range(400):
        px = planner.select(pred, None, 4, rng)
        counts[px[:, 1], px[:, 0]] += 1
    assert counts[~mask].sum() == 0
    inside = counts[mask]  # expected 100 each; a 4-sigma band
    assert inside.min() > 100 - 4 * 9 and inside.max() < 100 + 4 * 9


def test_planners_differ_with_generator_seed():
    pred = prediction(np.random.default_rng(0).random((16, 16)), -np.random.default_rng(1).random((16, 16)))
    for name in ("random", "stein_variance", "probemde"):
        p = make_planner(name)
        picks = {tuple(map(tuple, p.select(pred, None, 5, np.random.default_rng(s)).tolist())) for s in range(5)}
        assert len(picks) > 1, name


def _min_pairwise_distance(px):
    d = np.linalg.norm(px[:, None, :] - px[None, :, :], axis=-1).astype(float)
    d[np.eye(len(px), dtype=bool)] = np.inf
    return d.min()


#: a density that follows the score closely (the shipped defaults mix in more uniform mass, tuned on validation
#: scenes); these tests check the mechanism: SVGD follows the density and its repulsion spreads the points
SHARP = {"floor": 0.01, "power": 1.0, "smoothing_sigma": 0.02}


def test_probemde_spreads_points_where_greedy_clusters():
    shape = (64, 64)
    neg_grad = blob(shape, 20, 20, 3.0) + 0.6 * blob(shape, 45, 44, 6.0)
    pred = prediction(np.ones(shape), -neg_grad)
    greedy = make_planner("greedy_gradient").select(pred, None, 5, np.random.default_rng(0))
    assert _min_pairwise_distance(greedy) <= 1.5  # neighbours on the sharp peak
    spreads = []
    for s in range(6):
        px = make_planner("probemde", **SHARP).select(pred, None, 5, np.random.default_rng(s))
        spreads.append(_min_pairwise_distance(px))
        # and yet they stay on the informative blobs, not in the empty image
        assert np.all(neg_grad[px[:, 1], px[:, 0]] > 0.05)
    assert np.median(spreads) >= 3.0


def test_probemde_follows_negated_gradient():
    """More particles where -dU/dS is large; none are drawn to where the gradient is positive."""
    shape = (48, 48)
    grad = -(blob(shape, 12, 24, 4.0, amp=1.0) + blob(shape, 36, 24, 4.0, amp=0.25))
    grad += blob(shape, 24, 6, 4.0, amp=3.0)  # positive: touching there would raise uncertainty
    pred = prediction(np.ones(shape), grad)
    planner = make_planner("probemde", **SHARP)
    left = right = top = 0
    for s in range(20):
        px = planner.select(pred, None, 5, np.random.default_rng(s))
        left += int(np.sum(np.hypot(px[:, 0] - 12, px[:, 1] - 24) < 10))
        right += int(np.sum(np.hypot(px[:, 0] - 36, px[:, 1] - 24) < 10))
        top += int(np.sum(np.hypot(px[:, 0] - 24, px[:, 1] - 6) < 6))
    assert left > 2 * right > 0
    assert top <= 2


def test_stein_variance_follows_variance_and_avoids_measured():
    shape = (40, 40)
    var = blob(shape, 10, 10, 4.0) + 1e-3
    measured = blob(shape, 10, 10, 4.0) > 0.9  # the core of the blob is already measured
    pred = prediction(var, np.zeros(shape))
    px = make_planner("stein_variance", **SHARP).select(pred, measured, 5, np.random.default_rng(0))
    assert not measured[px[:, 1], px[:, 0]].any()
    assert np.all(np.hypot(px[:, 0] - 10, px[:, 1] - 10) < 12)


def test_flat_map_falls_back_to_uniform_density():
    pred = prediction(np.zeros((20, 20)), np.zeros((20, 20)))
    px = make_planner("probemde").select(pred, None, 6, np.random.default_rng(0))
    assert len({tuple(p) for p in px.tolist()}) == 6


def _probe_sessions(planner, shape, iterations=5, per_iteration=5, seeds=range(4)):
    """Pixels a planner picks over a flat map in a few 5 x 5 sessions (measured pixels accumulate)."""
    pred = prediction(np.zeros(shape), np.zeros(shape))
    sessions = []
    for s in seeds:
        rng, measured, picked = np.random.default_rng(s), np.zeros(shape, bool), []
        for _ in range(iterations):
            px = planner.select(pred, measured, per_iteration, rng)
            measured[px[:, 1], px[:, 0]] = True
            picked.append(px)
        sessions.append(np.concatenate(picked))
    return sessions


def test_flat_density_does_not_pile_particles_on_the_border():
    """Clamped SVGD pushes repelling particles into the image corners; the logit boundary keeps them inside."""
    shape = (32, 32)

    def border_share(boundary):
        px = np.concatenate(_probe_sessions(make_planner("probemde", boundary=boundary, floor=1.0), shape))
        return np.mean((px.min(axis=1) <= 1) | (px.max(axis=1) >= shape[0] - 2))

    # the outer two pixel rings are 23 % of a 32 x 32 image
    assert border_share("clamp") > 0.6
    assert border_share("logit") < 0.35


def test_exclusion_radius_keeps_the_density_off_touched_neighbourhoods():
    shape = (40, 40)
    grad = -blob(shape, 20, 20, 5.0)
    measured = np.zeros(shape, bool)
    measured[20, 20] = True
    pred = prediction(np.ones(shape), grad)

    def distances(**kw):
        planner = make_planner("probemde", **SHARP, **kw)
        px = np.concatenate([planner.select(pred, measured, 5, np.random.default_rng(s)) for s in range(8)])
        return np.hypot(px[:, 0] - 20, px[:, 1] - 20)

    radius_px = 0.15 * 39
    assert np.median(distances(exclusion_radius=0.0)) < 5.0           # drawn to the touched peak
    far = distances(exclusion_radius=0.15)
    assert np.mean(far > radius_px - 1) > 0.9 and np.median(far) < radius_px + 6   # just outside the disc


# --- user-facing errors ---------------------------------------------------------------------------

def test_unknown_planner_and_option():
    with pytest.raises(ProbeMDEError, match="unknown planner 'best'.*probemde"):
        make_planner("best")
    with pytest.raises(ProbeMDEError, match="no option step.*step_size"):
        make_planner("probemde", step=0.1)
    with pytest.raises(ProbeMDEError, match="no option iterations"):
        make_planner("random", iterations=3)
    assert "step_size" in planner_options("stein_variance") and "mask" in planner_options("random")


@pytest.mark.parametrize("kw", [dict(step_size=0), dict(iterations=-1), dict(floor=0), dict(floor=1.5),
                                dict(bandwidth=-1.0), dict(init="grid"), dict(smoothing_sigma=-1), dict(power=0),
                                dict(boundary="reflect"), dict(exclusion_radius=-0.1)])
def test_bad_svgd_options(kw):
    with pytest.raises(ProbeMDEError):
        make_planner("probemde", **kw)


def test_too_many_points_and_shape_mismatch(tiny):
    pred = prediction(np.ones((4, 4)), np.zeros((4, 4)))
    measured = np.zeros((4, 4), bool)
    measured[:2] = True
    for name in planner_names():
        with pytest.raises(ProbeMDEError, match="only 8 pixels are free"):
            bound_planner(name, tiny).select(pred, measured, 9, np.random.default_rng(0))
        with pytest.raises(ProbeMDEError, match="measured_mask has shape"):
            bound_planner(name, tiny).select(pred, np.zeros((3, 4), bool), 1, np.random.default_rng(0))
        with pytest.raises(ProbeMDEError, match="mask has shape"):
            make_planner(name, mask=np.ones((4, 5), bool)).select(pred, None, 1, np.random.default_rng(0))
        with pytest.raises(ProbeMDEError, match=">= 0"):
            make_planner(name).select(pred, None, -1, np.random.default_rng(0))


def test_arm_touch_options_go_under_the_users_own():
    assert arm_touch_options("lookahead") == {"relative": True} and arm_touch_options("probemde") == {}
    for name in planner_names():                             # every option is one its planner takes
        assert set(arm_touch_options(name)) <= set(planner_options(name))
    given = {"lookahead": {"candidates": 8}, "probemde": {"step_size": 0.02}}
    merged = with_arm_touch_options(given, ["random", "lookahead", "probemde", "no_sparse"])
    assert merged == {"lookahead": {"relative": True, "candidates": 8}, "probemde": {"step_size": 0.02}}
    assert given == {"lookahead": {"candidates": 8}, "probemde": {"step_size": 0.02}}, "the input is not changed"
    assert with_arm_touch_options({"lookahead": {"relative": False}}, ["lookahead"])["lookahead"] == {"relative": False}
    with pytest.raises(ProbeMDEError, match="unknown planner"):
        arm_touch_options("best")
