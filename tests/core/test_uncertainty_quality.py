"""uncertainty_quality on synthetic depth / variance / ground truth with known answers."""
import math
import warnings

import numpy as np
import pytest

from probemde_core.errors import ProbeMDEError
from probemde_core.evaluation.uncertainty_quality import (COVERAGE_68_NOMINAL, NOMINAL_LEVELS, UNCERTAINTY_KEYS,
                                               VARIANCE_FLOOR_M2, aggregate_uncertainty, depth_variance_m2,
                                               uncertainty_metrics)


def _calibrated(seed: int, shape=(200, 200)):
    """gt drawn exactly from N(depth, variance), std varying per pixel (1 to 5 mm)."""
    rng = np.random.default_rng(seed)
    depth = rng.uniform(0.02, 0.08, shape)
    std = rng.uniform(1e-3, 5e-3, shape)
    return depth, std ** 2, depth + std * rng.standard_normal(shape)


def test_calibrated_gaussian_gives_nominal_coverage_and_positive_spearman():
    depth, var, gt = _calibrated(0)
    m = uncertainty_metrics(depth, var, gt)
    assert m["pixels"] == depth.size
    assert list(m["coverage"]) == list(NOMINAL_LEVELS)
    for p, observed in m["coverage"].items():       # binomial sd over 40 000 pixels is at most 0.0025
        assert observed == pytest.approx(p, abs=0.01)
    assert m["coverage_68"] == pytest.approx(COVERAGE_68_NOMINAL, abs=0.01)
    assert m["coverage_95"] == pytest.approx(0.95, abs=0.005)
    assert m["coverage_95"] == m["coverage"][0.95]
    assert m["spearman_std_abs_error"] > 0.2          # the error scales with std
    # the expected NLL under the true model: mean of 0.5 ln(2 pi var) + 1/2
    assert m["nll_gaussian"] == pytest.approx(np.mean(0.5 * np.log(2 * np.pi * var)) + 0.5, abs=0.02)


def test_overconfident_std_undercovers_and_costs_nll():
    depth, var, gt = _calibrated(1)
    good = uncertainty_metrics(depth, var, gt)
    tight = uncertainty_metrics(depth, var / 4.0, gt)           # std halved: errors are 2 "stds" on average
    assert tight["coverage_68"] == pytest.approx(math.erf(0.5 / math.sqrt(2)), abs=0.01)
    assert all(tight["coverage"][p] < p for p in NOMINAL_LEVELS)
    assert tight["nll_gaussian"] > good["nll_gaussian"]
    assert tight["spearman_std_abs_error"] == pytest.approx(good["spearman_std_abs_error"])  # ranks unchanged


def test_perfectly_anti_ranked_std_gives_minus_one():
    depth = np.full((4, 5), 0.05)
    err = np.arange(1, 21, dtype=np.float64).reshape(4, 5) * 1e-4
    std = 1.0 / err                                             # the largest std on the smallest error
    m = uncertainty_metrics(depth, std ** 2, depth + err)
    assert m["spearman_std_abs_error"] == pytest.approx(-1.0)
    assert uncertainty_metrics(depth, err ** 2, depth - err)["spearman_std_abs_error"] == pytest.approx(1.0)


def test_nll_closed_form_floor_and_mask():
    depth = np.array([[0.05, 0.05], [0.05, 0.05]])
    gt = np.array([[0.0505, 0.047], [np.nan, 0.05]])           # errors 0.5 mm, 3 mm, (NaN gt: ignored), 0
    var = np.array([[1e-6, 4e-6], [1.0, 0.0]])                 # std 1 mm, 2 mm, -, 0 (floored in the NLL)
    m = uncertainty_metrics(depth, var, gt)
    err = np.array([0.5e-3, 3e-3])
    terms = [0.5 * math.log(2 * math.pi * 1e-6) + 0.5 * err[0] ** 2 / 1e-6,
             0.5 * math.log(2 * math.pi * 4e-6) + 0.5 * err[1] ** 2 / 4e-6,
             0.5 * math.log(2 * math.pi * VARIANCE_FLOOR_M2)]  # zero error, floored variance
    assert m["pixels"] == 3
    assert m["nll_gaussian"] == pytest.approx(np.mean(terms), rel=1e-9)
    # |err| = 0.5 std, 1.5 std, 0 (std 0, error 0): two of three within 1 std, all within 1.96 std
    assert m["coverage_68"] == pytest.approx(2 / 3) and m["coverage_95"] == 1.0
    assert m["coverage"][0.1] == pytest.approx(1 / 3) and m["coverage"][0.9] == 1.0   # z 0.13 and 1.64
    mask = np.array([[True, False], [True, True]])
    masked = uncertainty_metrics(depth, var, gt, mask=mask)
    assert masked["pixels"] == 2
    assert masked["nll_gaussian"] == pytest.approx(np.mean([terms[0], terms[2]]), rel=1e-9)


def test_constant_input_gives_nan_spearman_without_warning():
    depth, var, gt = _calibrated(2, (10, 10))
    with warnings.catch_warnings():
        warnings.simplefilter("error")                          # spearmanr's ConstantInputWarning would raise
        assert math.isnan(uncertainty_metrics(depth, np.full_like(var, 1e-6), gt)["spearman_std_abs_error"])
        assert math.isnan(uncertainty_metrics(depth, var, depth)["spearman_std_abs_error"])   # zero error


def test_errors():
    z = np.zeros((2, 2))
    with pytest.raises(ProbeMDEError, match="shape"):
        uncertainty_metrics(z, np.zeros((2, 3)), z)
    with pytest.raises(ProbeMDEError, match="no valid"):
        uncertainty_metrics(z, z, z)
    with pytest.raises(ProbeMDEError, match="negative"):
        uncertainty_metrics(np.ones((2, 2)), -np.ones((2, 2)), np.ones((2, 2)))


def test_log_depth_variance_by_the_delta_method():
    depth = np.array([0.02, 0.05])
    var_log = np.array([0.01, 0.04])                           # std of ln depth 10 %, 20 %
    np.testing.assert_allclose(np.sqrt(depth_variance_m2(depth, var_log, "log_depth")), [0.002, 0.01])
    np.testing.assert_array_equal(depth_variance_m2(depth, var_log, "depth"), var_log)
    with pytest.raises(ProbeMDEError):
        depth_variance_m2(depth, var_log, "inverse")


def test_aggregate_across_scenes():
    scenes = [uncertainty_metrics(*_calibrated(s, (50, 50))) for s in range(3)]
    agg = aggregate_uncertainty(scenes)
    assert agg["scenes"] == 3 and set(agg["mean"]) == set(UNCERTAINTY_KEYS) == set(agg["ci95"])
    assert agg["mean"]["nll_gaussian"] == pytest.approx(np.mean([m["nll_gaussian"] for m in scenes]))
    assert agg["ci95"]["coverage_95"] == pytest.approx(
        4.302652730 * np.std([m["coverage_95"] for m in scenes], ddof=1) / math.sqrt(3))   # t(0.975, 2 dof)
    cal = agg["calibration"]
    assert cal["nominal"] == list(NOMINAL_LEVELS) and len(cal["observed_mean"]) == len(NOMINAL_LEVELS)
    assert cal["observed_mean"][4] == pytest.approx(np.mean([m["coverage"][0.5] for m in scenes]))
    # a NaN Spearman (constant std) is left out of its mean, as mean_ci95 does
    scenes.append({**scenes[0], "spearman_std_abs_error": float("nan")})
    assert aggregate_uncertainty(scenes)["mean"]["spearman_std_abs_error"] == pytest.approx(
        np.mean([m["spearman_std_abs_error"] for m in scenes[:3]]))
