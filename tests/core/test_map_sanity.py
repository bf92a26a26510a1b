"""The map the arm trusts (issue 37, item 4): a prediction's sanity figure -- how far it disagrees with the touches
it was given, and its U_total against that of the same image without touches -- on the shipped ensemble and a
validation scene, and the limit a map fails."""
import numpy as np
import pytest

from probemde_core.config import split_seed_ranges
from probemde_core.model.ensemble import Ensemble
from probemde_core.errors import ProbeMDEError
from probemde_core.model.map_sanity import MapSanity, MapSanityLimits, map_sanity, touch_residuals, u_ratio
from probemde_core.model.prediction import Prediction
from probemde_core.sim.scene import render_frame
from probemde_core.sim.airway import AirwayScene

VAL_SEEDS = split_seed_ranges()["val"]
RES = 64


@pytest.fixture(scope="module")
def scene():
    """The shipped default, a validation frame (its image at half the ensemble's grid), its zero-touch prediction
    and 25 random touched pixels with their true depths."""
    ensemble = Ensemble.load("standard")
    frame = render_frame(AirwayScene.from_seed(VAL_SEEDS[0]), RES, RES)
    truth = frame.depth.astype(np.float64)
    v, u = np.nonzero(np.isfinite(truth) & (truth > 0))
    pick = np.random.default_rng(0).choice(len(u), 25, replace=False)
    touches = np.stack([u[pick], v[pick], truth[v[pick], u[pick]]], 1).astype(np.float64)
    return ensemble, frame.rgb, ensemble.predict(frame.rgb, (), gradient=False), touches


def test_true_touches_give_a_small_figure_and_far_ones_a_large_residual(scene):
    ensemble, rgb, reference, touches = scene
    consistent = map_sanity(ensemble.predict(rgb, touches, gradient=False), reference.u_total)
    assert consistent.touch_residual_median < 0.1 and consistent.u_ratio < 1.0, consistent
    assert consistent.touch_residual_median <= consistent.touch_residual_max
    assert consistent.problem(MapSanityLimits()) is None

    far = touches.copy()
    far[:, 2] *= 4.0                           # every touch four times deeper than the surface the image shows
    runaway = map_sanity(ensemble.predict(rgb, far, gradient=False), reference.u_total)
    assert runaway.touch_residual_median > 0.25 > 2 * consistent.touch_residual_median, (runaway, consistent)
    assert "touch residual" in runaway.problem(MapSanityLimits()) and "max_touch_residual 0.25" in \
        runaway.problem(MapSanityLimits())


def test_no_touches_give_the_neutral_figure(scene):
    ensemble, rgb, reference, _ = scene
    assert map_sanity(reference, reference.u_total) == MapSanity(0.0, 0.0, 1.0)


def test_touch_residuals_map_touches_as_the_ensemble_does():
    depth = np.full((4, 4), 0.02)
    depth[1, 2] = 0.04
    depth[3, 3] = 0.0
    # on an 8x8 image: (5, 3) maps to pixel (2, 1) of the 4x4 grid, (0, 0) to (0, 0) ((u + 0.5) / 2 - 0.5 rounds)
    pts = np.array([[5.0, 3.0, 0.01], [5.0, 3.0, 0.04], [0.0, 0.0, 0.01], [7.0, 7.0, 0.02]])
    res = touch_residuals(depth, pts, (8, 8))
    assert sorted(res.tolist()) == pytest.approx([0.0, np.log(2.0), np.inf])   # the last touch of a pixel counts
    assert touch_residuals(depth, np.zeros((0, 3)), (8, 8)).size == 0
    pred = Prediction(depth=depth, variance=np.zeros_like(depth), u_total=2e-6, gradient=np.zeros_like(depth),
                      sparse_points=pts, rgb=np.zeros((8, 8, 3), np.uint8))
    s = map_sanity(pred, 1e-6)
    assert s.touch_residual_max == 1e3 and s.touch_residual_median == pytest.approx(np.log(2.0)) and s.u_ratio == 2.0
    assert "U ratio 2 " in s.problem(MapSanityLimits(max_touch_residual=1.0))


def test_u_ratio_and_limits():
    assert u_ratio(3e-6, 1e-6) == pytest.approx(3.0) and u_ratio(0.0, 0.0) == 1.0 and u_ratio(1e-6, 0.0) == 1e12
    assert MapSanity(0.1, 0.9, 1.4).problem(MapSanityLimits()) is None    # one far touch does not refuse a map
    assert "max_u_ratio 1.5" in MapSanity(0.1, 0.1, 1.6).problem(MapSanityLimits())
    for bad in (dict(max_touch_residual=0.0), dict(max_u_ratio=float("inf"))):
        with pytest.raises(ProbeMDEError, match="must be positive and finite"):
            MapSanityLimits(**bad)
