"""The touch correction: each member's log depth moved toward the touched depths it was given, around each touch.

A network given true depths still misses them, and by more the denser they lie (docs/RESULTS.md, "Do touches
help?"). The correction adds, per member, the touches' log residuals (ln touched - ln predicted) spread by a
normalised convolution: each touch weighs exp(-r^2 / 2 sigma_px^2) at r pixels from it (at the ensemble's
resolution), times exp(-dz^2 / 2 sigma_log_depth^2) where the member's own log depth differs by dz from its value at
the touch (an edge-aware spread that does not carry a residual across a depth edge; 0: off), against a prior of
``prior_touches`` touches of zero residual everywhere (a lone touch moves its own pixel part way). With
``clusters_count_once`` each touch's weight is divided by the weight its neighbours have at it, so a dense cluster
moves the map around it as one touch with their mean residual would, not as many: a wide spread then serves
spread touches without carrying a cluster's residual far. It runs inside the differentiable path, so the
variance, U_total and dU_total/dS are those of the corrected members.
"""
from __future__ import annotations

import math

import torch

from ..errors import ProbeMDEError

#: the record's numeric fields and their ranges (sigma_px and prior_touches required)
FIELDS = {"sigma_px": (0.25, 64.0), "prior_touches": (1e-3, 100.0), "sigma_log_depth": (0.0, 10.0)}
#: the record's flag (optional)
FLAG = "clusters_count_once"


def check_touch_correction(record: dict | None, where: str) -> dict | None:
    """A validated copy of an ensemble index's ``touch_correction`` record (FIELDS and FLAG; sigma_log_depth 0 and
    the flag false where absent), or None where it is absent; ProbeMDEError naming ``where`` for a bad one."""
    if record is None:
        return None
    if not isinstance(record, dict) or not {"sigma_px", "prior_touches"} <= set(record) <= {*FIELDS, FLAG}:
        raise ProbeMDEError(f"{where}: touch_correction must have sigma_px and prior_touches (and optionally "
                            f"sigma_log_depth and {FLAG}), got {record!r}")
    flag = record.get(FLAG, False)
    if not isinstance(flag, bool):
        raise ProbeMDEError(f"{where}: touch_correction.{FLAG} must be true or false, got {flag!r}")
    out = {"sigma_log_depth": 0.0, FLAG: flag}
    for key in (k for k in FIELDS if k in record):
        lo, hi = FIELDS[key]
        value = record[key]
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
                or not lo <= value <= hi:
            raise ProbeMDEError(f"{where}: touch_correction.{key} must be a number in [{lo:g}, {hi:g}], got {value!r}")
        out[key] = float(value)
    return out


def corrected_log_depth(log_depth: torch.Tensor, touched_log_depth: torch.Tensor, touched: torch.Tensor,
                        sigma_px: float, prior_touches: float, sigma_log_depth: float = 0.0,
                        clusters_count_once: bool = False) -> torch.Tensor:
    """Members' log depth (K, B, H, W) corrected toward ``touched_log_depth`` (B, H, W; ln metres) where
    ``touched`` (B, H, W, bool) is set; unchanged for an image without touches."""
    k, b, h, w = log_depth.shape
    v, u = torch.meshgrid(torch.arange(h, device=log_depth.device, dtype=log_depth.dtype),
                          torch.arange(w, device=log_depth.device, dtype=log_depth.dtype), indexing="ij")
    out = []
    for i in range(b):
        flat = torch.nonzero(touched[i].reshape(-1)).reshape(-1)
        members = log_depth[:, i].reshape(k, -1)                                    # (K, HW)
        if len(flat) == 0:
            out.append(log_depth[:, i])
            continue
        at_touch = members[:, flat]                                                 # (K, n)
        residual = touched_log_depth[i].reshape(-1)[flat][None] - at_touch          # (K, n)
        du = u.reshape(-1)[None, :] - u.reshape(-1)[flat][:, None]                  # (n, HW)
        dv = v.reshape(-1)[None, :] - v.reshape(-1)[flat][:, None]
        weight = torch.exp(-(du * du + dv * dv) / (2.0 * sigma_px ** 2))[None]      # (1, n, HW)
        if clusters_count_once:
            weight = weight / weight[:, :, flat].sum(2, keepdim=True)              # each touch's neighbourhood
        if sigma_log_depth > 0:
            dz = members[:, None, :] - at_touch[:, :, None]                          # (K, n, HW)
            weight = weight * torch.exp(-(dz * dz) / (2.0 * sigma_log_depth ** 2))
        spread = (weight * residual[:, :, None]).sum(1) / (weight.sum(1) + prior_touches)
        out.append((members + spread).reshape(k, h, w))
    return torch.stack(out, dim=1)
