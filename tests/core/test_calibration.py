"""The variance scale fitted on validation frames makes the predictive intervals cover what they claim."""
import numpy as np
import pytest

from probemde_core.model.calibration import check_scale, fit_variance_scale, scale_for_touches, standardised_errors
from probemde_core.errors import ProbeMDEError
from probemde_core.evaluation.uncertainty_quality import uncertainty_metrics


def test_recovers_the_scale_of_an_overconfident_gaussian_and_then_covers_nominally():
    rng = np.random.default_rng(0)
    gt = rng.uniform(0.01, 0.05, (8, 32, 32))
    variance = rng.uniform(0.5e-6, 4e-6, gt.shape)                      # what the model claims
    depth = gt + rng.normal(0.0, 1.0, gt.shape) * np.sqrt(9.0 * variance)   # errors 3x its std
    scale = fit_variance_scale([standardised_errors(d, v, g) for d, v, g in zip(depth, variance, gt)])
    assert scale == pytest.approx(9.0, rel=0.05)
    before = uncertainty_metrics(depth[0], variance[0], gt[0])
    after = uncertainty_metrics(depth[0], scale * variance[0], gt[0])
    assert before["coverage_68"] < 0.3
    assert abs(after["coverage_68"] - 0.683) < 0.03 and abs(after["coverage_95"] - 0.95) < 0.02


def test_invalid_pixels_and_zero_variance_are_left_out_and_nothing_left_is_an_error():
    gt = np.array([[0.02, np.nan], [0.03, 0.031]])
    r = standardised_errors(np.full((2, 2), 0.03), np.array([[1e-4, 1e-4], [0.0, 1e-4]]), gt)
    np.testing.assert_allclose(sorted(r), [0.1, 1.0])
    with pytest.raises(ProbeMDEError, match="no valid pixel"):
        fit_variance_scale([np.zeros(0)])


def test_scale_table_interpolates_in_the_touch_count_and_bad_tables_are_named():
    table = {"touches": [0, 10, 20], "scale": [4.0, 2.0, 1.0]}
    np.testing.assert_allclose(scale_for_touches(table, [0, 5, 20, 40]), [4.0, 3.0, 1.0, 1.0])
    np.testing.assert_allclose(scale_for_touches(2.5, [0, 7]), [2.5, 2.5])
    assert check_scale(table, "x") == {"touches": [0.0, 10.0, 20.0], "scale": [4.0, 2.0, 1.0]}
    assert check_scale(3, "x") == 3.0
    for bad in (-1, 0.0, True, {"touches": [0, 0], "scale": [1, 1]}, {"touches": [0], "scale": [-1]},
                {"touches": [0, 5], "scale": [1]}, "2"):
        with pytest.raises(ProbeMDEError, match="idx.json: variance_scale must be"):
            check_scale(bad, "idx.json")
