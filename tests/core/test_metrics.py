"""The paper's depth metrics, checked against values worked out by hand."""
import math

import numpy as np
import pytest

from probemde_core.errors import ProbeMDEError
from probemde_core.metrics import METRIC_KEYS, depth_metrics


def test_hand_computed_values():
    gt = np.array([[1.0, 2.0], [4.0, 5.0]])
    pred = np.array([[2.0, 2.0], [2.0, 5.0]])
    m = depth_metrics(pred, gt)
    # errors d - p: -1, 0, 2, 0 ; |e|/d: 1, 0, 0.5, 0
    assert m["abs_rel"] == pytest.approx(1.5 / 4)
    # e^2/d: 1, 0, 1, 0
    assert m["sq_rel"] == pytest.approx(2.0 / 4)
    assert m["rmse"] == pytest.approx(math.sqrt(5.0 / 4))
    l2 = math.log(2.0)
    # log d - log p: -ln2, 0, ln2, 0
    assert m["log_rmse"] == pytest.approx(math.sqrt(2 * l2 ** 2 / 4))
    assert m["sc_inv"] == pytest.approx(2 * l2 ** 2 / 4 - 0.5 * 0.0 ** 2 / 16)
    # ratios 2, 1, 2, 1: 1.25, 1.5625 and 1.953 all lie between them
    assert (m["delta1"], m["delta2"], m["delta3"]) == (0.5, 0.5, 0.5)
    assert set(m) == set(METRIC_KEYS)


def test_threshold_accuracies_use_the_symmetric_ratio():
    gt = np.ones(4)
    pred = np.array([1.1, 1 / 1.4, 1.8, 1 / 2.5])      # max(p/d, d/p) = 1.1, 1.4, 1.8, 2.5
    m = depth_metrics(pred, gt)
    assert (m["delta1"], m["delta2"], m["delta3"]) == (0.25, 0.5, 0.75)


def test_scale_invariant_term_uses_the_paper_half_lambda():
    gt = np.array([1.0, 1.0, 1.0])
    pred = gt / math.e          # log d - log p = 1 everywhere
    m = depth_metrics(pred, gt)
    assert m["sc_inv"] == pytest.approx(1.0 - 0.5 * 9 / 9)
    assert m["log_rmse"] == pytest.approx(1.0)


def test_perfect_prediction():
    gt = np.linspace(0.01, 0.1, 20)
    m = depth_metrics(gt.copy(), gt)
    assert m["abs_rel"] == 0 and m["rmse"] == 0 and m["sc_inv"] == pytest.approx(0, abs=1e-15)
    assert m["delta1"] == 1.0


def test_invalid_ground_truth_pixels_are_ignored():
    gt = np.array([1.0, np.nan, 0.0, -1.0, np.inf, 2.0])
    pred = np.array([1.0, 5.0, 5.0, 5.0, 5.0, 4.0])
    m = depth_metrics(pred, gt)
    assert m["abs_rel"] == pytest.approx(0.5)        # only (1,1) and (2,4) count
    assert m["rmse"] == pytest.approx(math.sqrt(2.0))


def test_mask_restricts_evaluation():
    gt = np.array([1.0, 2.0])
    pred = np.array([1.0, 3.0])
    assert depth_metrics(pred, gt, mask=np.array([True, False]))["abs_rel"] == 0.0


def test_no_valid_pixel_is_a_clear_error():
    with pytest.raises(ProbeMDEError, match="no valid ground-truth pixel"):
        depth_metrics(np.ones(3), np.array([np.nan, 0.0, -2.0]))


def test_shape_mismatch_and_bad_prediction():
    with pytest.raises(ProbeMDEError, match="shape"):
        depth_metrics(np.ones(3), np.ones(4))
    with pytest.raises(ProbeMDEError, match="non-positive"):
        depth_metrics(np.array([1.0, -1.0]), np.array([1.0, 1.0]))
