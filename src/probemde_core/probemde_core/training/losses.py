"""The paper's scale-invariant training loss on log-depth (Eigen et al. form with lambda = 1/2)."""
from __future__ import annotations

import torch


def scale_invariant_loss_per_image(pred_log_depth: torch.Tensor, gt_depth_m: torch.Tensor,
                                   valid: torch.Tensor | None = None) -> torch.Tensor:
    """Per-image loss (B,): 1/N sum e^2 - 1/(2 N^2) (sum e)^2, e = log d - log d_hat over valid pixels.

    ``pred_log_depth`` is the network output (log metres), ``gt_depth_m`` the ground truth in
    metres; pixels with non-finite or non-positive ground truth (or ``valid`` False) are ignored.
    An image without any valid pixel contributes 0.
    """
    pred = pred_log_depth.float().reshape(pred_log_depth.shape[0], -1)
    gt = gt_depth_m.float().reshape(gt_depth_m.shape[0], -1)
    mask = torch.isfinite(gt) & (gt > 0)
    if valid is not None:
        mask = mask & valid.reshape(mask.shape).bool()
    safe_gt = torch.where(mask, gt, torch.ones_like(gt))
    e = torch.where(mask, torch.log(safe_gt) - pred, torch.zeros_like(pred))
    n = mask.sum(dim=1).clamp(min=1).to(e.dtype)
    return (e * e).sum(dim=1) / n - 0.5 * e.sum(dim=1) ** 2 / (n * n)


def scale_invariant_loss(pred_log_depth: torch.Tensor, gt_depth_m: torch.Tensor,
                         valid: torch.Tensor | None = None) -> torch.Tensor:
    """The paper's scale-invariant loss, computed per image and averaged over the batch (scalar)."""
    return scale_invariant_loss_per_image(pred_log_depth, gt_depth_m, valid).mean()


def gaussian_nll_per_image(pred_log_depth: torch.Tensor, log_variance: torch.Tensor, gt_depth_m: torch.Tensor,
                           valid: torch.Tensor | None = None) -> torch.Tensor:
    """Per-image Gaussian NLL (B,) of ln gt under N(pred, exp(log_variance)), mean over valid pixels, constant dropped.

    Heteroscedastic members (beyond the paper) learn their variance head with it; the caller detaches
    ``pred_log_depth`` so that the mean is still trained by the paper's loss alone.
    """
    pred = pred_log_depth.float().reshape(pred_log_depth.shape[0], -1)
    log_var = log_variance.float().reshape(pred.shape)
    gt = gt_depth_m.float().reshape(pred.shape)
    mask = torch.isfinite(gt) & (gt > 0)
    if valid is not None:
        mask = mask & valid.reshape(mask.shape).bool()
    safe_gt = torch.where(mask, gt, torch.ones_like(gt))
    e = torch.log(safe_gt) - pred
    nll = torch.where(mask, 0.5 * (log_var + e * e * torch.exp(-log_var)), torch.zeros_like(pred))
    return nll.sum(dim=1) / mask.sum(dim=1).clamp(min=1).to(nll.dtype)
