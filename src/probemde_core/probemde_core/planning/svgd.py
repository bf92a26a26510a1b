"""Stein Variational Gradient Descent (Liu & Wang, NeurIPS 2016), vectorised over particles.

Each step moves every particle z_i by ``step_size * phi(z_i)`` with the paper's update

    phi(z_i) = 1/N sum_j [ k(z_j, z_i) grad log p(z_j) + grad_{z_j} k(z_j, z_i) ],

an RBF kernel k(x, y) = exp(-||x - y||^2 / h) and, when ``bandwidth`` is None, the median
heuristic h = med^2 / log(N + 1) recomputed every step (med = median pairwise distance,
taken over the full N x N distance matrix as the reference implementation does). The
optional AdaGrad step is the reference implementation's: a running average of squared
updates with ``alpha`` (0.9), ``fudge`` (1e-6) and the first step seeding the history.
The first term drives particles to high density; the second repels them from each other,
which is what keeps probe points from collapsing onto one mode.
"""
from __future__ import annotations

import math
from typing import Callable

import numpy as np
import torch

__all__ = ["rbf_kernel", "svgd_direction", "run_svgd", "median_bandwidth"]


def median_bandwidth(sq_dists: torch.Tensor) -> torch.Tensor:
    """Median-heuristic bandwidth h = med^2 / log(N + 1) from an (N, N) matrix of squared distances."""
    n = sq_dists.shape[0]
    h = torch.median(sq_dists.reshape(-1)) / math.log(n + 1)
    # a single particle (or all coincident) has med = 0; any positive h then gives the same update
    return torch.where(h > 0, h, torch.ones_like(h))


def rbf_kernel(z: torch.Tensor, bandwidth: float | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """RBF kernel matrix K (N, N) and the repulsive term sum_j grad_{z_j} k(z_j, z_i) (N, D)."""
    diff = z[:, None, :] - z[None, :, :]             # diff[i, j] = z_i - z_j
    sq = (diff * diff).sum(-1)
    h = median_bandwidth(sq) if bandwidth is None else torch.as_tensor(float(bandwidth), dtype=z.dtype)
    k = torch.exp(-sq / h)
    # grad_{z_j} exp(-||z_j - z_i||^2 / h) = (2 / h) (z_i - z_j) k_ij
    repulsion = (2.0 / h) * (k[:, :, None] * diff).sum(1)
    return k, repulsion


def svgd_direction(z: torch.Tensor, grad_log_p_z: torch.Tensor, bandwidth: float | None = None) -> torch.Tensor:
    """The SVGD update phi(z_i) for all particles, given grad log p at each particle."""
    k, repulsion = rbf_kernel(z, bandwidth)
    return (k @ grad_log_p_z + repulsion) / z.shape[0]


def run_svgd(
    particles: np.ndarray | torch.Tensor,
    grad_log_p: Callable[[torch.Tensor], torch.Tensor],
    iterations: int,
    step_size: float,
    bandwidth: float | None = None,
    adagrad: bool = True,
    alpha: float = 0.9,
    fudge: float = 1e-6,
    project: Callable[[torch.Tensor], torch.Tensor] | None = None,
) -> np.ndarray | torch.Tensor:
    """Move ``particles`` (N, D) by ``iterations`` SVGD steps towards p; returns the moved particles.

    ``grad_log_p`` maps a float64 torch tensor (N, D) to grad log p at those points (N, D).
    ``bandwidth`` is the RBF h in k = exp(-||x - y||^2 / h), or None for the median heuristic.
    With ``adagrad`` the step is the reference implementation's AdaGrad (``alpha``, ``fudge``);
    without it, plain z += step_size * phi. ``project`` (optional) maps particles back into a
    feasible set after every step (e.g. clamps them inside an image). The result has the type
    (numpy or torch) of the input; torch inputs keep their dtype.
    """
    if iterations < 0:
        raise ValueError(f"iterations must be >= 0, got {iterations}")
    if not step_size > 0:
        raise ValueError(f"step_size must be positive, got {step_size}")
    if bandwidth is not None and not bandwidth > 0:
        raise ValueError(f"bandwidth must be positive or None, got {bandwidth}")
    as_numpy = not isinstance(particles, torch.Tensor)
    out_dtype = None if as_numpy else particles.dtype
    z = torch.as_tensor(np.asarray(particles) if as_numpy else particles).detach().to(torch.float64).clone()
    if z.ndim == 1:
        z = z[:, None]
        squeeze = True
    else:
        squeeze = False
    if z.ndim != 2:
        raise ValueError(f"particles must be (N, D), got shape {tuple(z.shape)}")
    if z.shape[0] == 0:
        return particles
    history = torch.zeros_like(z)
    for it in range(iterations):
        g = torch.as_tensor(grad_log_p(z), dtype=torch.float64)
        phi = svgd_direction(z, g, bandwidth)
        if adagrad:
            history = phi * phi if it == 0 else alpha * history + (1.0 - alpha) * phi * phi
            phi = phi / (fudge + torch.sqrt(history))
        z = z + step_size * phi
        if project is not None:
            z = project(z)
    if squeeze:
        z = z[:, 0]
    if as_numpy:
        return z.numpy()
    return z.to(out_dtype)
