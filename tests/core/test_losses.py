"""The paper's scale-invariant loss, and the Gaussian NLL of heteroscedastic members."""
import math

import numpy as np
import pytest
import torch

from probemde_core.training.losses import gaussian_nll_per_image, scale_invariant_loss, scale_invariant_loss_per_image


def _reference(pred_log, gt):
    out = []
    for p, g in zip(pred_log, gt):
        m = np.isfinite(g) & (g > 0)
        e = np.log(g[m]) - p[m]
        n = e.size
        out.append((e ** 2).sum() / n - 0.5 * e.sum() ** 2 / n ** 2)
    return np.array(out)


def test_matches_the_written_formula_over_valid_pixels_per_image():
    rng = np.random.default_rng(0)
    gt = rng.uniform(0.005, 0.12, size=(3, 1, 8, 9))
    gt[0, 0, :2] = np.nan
    gt[1, 0, 3, 3] = 0.0
    gt[2, 0, 5:] = -1.0
    pred = np.log(gt.clip(1e-3)) + rng.normal(0, 0.3, size=gt.shape)
    pred[np.isnan(pred)] = 0.0
    per = scale_invariant_loss_per_image(torch.tensor(pred), torch.tensor(gt))
    np.testing.assert_allclose(per.numpy(), _reference(pred, gt), rtol=1e-5)
    assert float(scale_invariant_loss(torch.tensor(pred), torch.tensor(gt))) == np.float32(per.mean())


def test_zero_for_exact_prediction_and_half_penalty_for_global_scale():
    gt = torch.rand(2, 1, 6, 6) * 0.1 + 0.01
    assert float(scale_invariant_loss(torch.log(gt), gt)) < 1e-10
    # a global log-offset c costs c^2 - c^2/2 = c^2/2 (lambda = 1/2 keeps half the scale penalty)
    c = 0.4
    assert abs(float(scale_invariant_loss(torch.log(gt) + c, gt)) - c * c / 2) < 1e-6


def test_invalid_pixels_give_finite_loss_and_gradient():
    gt = torch.full((1, 1, 4, 4), float("nan"))
    gt[0, 0, 1, 1] = 0.05
    pred = torch.zeros(1, 1, 4, 4, requires_grad=True)
    loss = scale_invariant_loss(pred, gt)
    loss.backward()
    assert torch.isfinite(loss) and torch.isfinite(pred.grad).all()
    assert pred.grad[0, 0, 0, 0] == 0 and pred.grad[0, 0, 1, 1] != 0
    # an image with no valid pixel contributes 0
    assert float(scale_invariant_loss_per_image(pred.detach(), torch.full_like(gt, float("nan")))[0]) == 0.0


def test_gaussian_nll_is_smallest_at_the_squared_error_and_ignores_invalid_pixels():
    pred = torch.zeros(1, 1, 2, 2)
    gt = torch.full((1, 1, 2, 2), math.exp(0.3))          # ln-depth error 0.3 everywhere
    gt[0, 0, 0, 0] = float("nan")
    log_vars = torch.linspace(-6, 2, 801)
    nll = torch.stack([gaussian_nll_per_image(pred, torch.full_like(pred, float(lv)), gt)[0] for lv in log_vars])
    best = float(log_vars[int(torch.argmin(nll))])
    assert best == pytest.approx(math.log(0.09), abs=0.01)
    assert torch.isfinite(nll).all()
    # the written formula, over the three valid pixels
    lv = torch.full_like(pred, -1.0)
    assert float(gaussian_nll_per_image(pred, lv, gt)[0]) == pytest.approx(0.5 * (-1.0 + 0.09 * math.e), rel=1e-5)
