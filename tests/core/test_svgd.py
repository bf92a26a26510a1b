"""SVGD against known results (Liu & Wang 2016, Fig. 1) and its kernel against autograd."""
import math

import numpy as np
import pytest
import torch

from probemde_core.planning.svgd import median_bandwidth, rbf_kernel, run_svgd, svgd_direction

LOG_W = torch.log(torch.tensor([1.0 / 3.0, 2.0 / 3.0], dtype=torch.float64))
MEANS = torch.tensor([-2.0, 2.0], dtype=torch.float64)


def mixture_log_p(z: torch.Tensor) -> torch.Tensor:
    """log of 1/3 N(-2, 1) + 2/3 N(2, 1) (up to a constant) for z (N, 1)."""
    return torch.logsumexp(LOG_W - 0.5 * (z - MEANS) ** 2, dim=1)


def mixture_grad_log_p(z: torch.Tensor) -> torch.Tensor:
    w = torch.softmax(LOG_W - 0.5 * (z - MEANS) ** 2, dim=1)
    return (w * (MEANS - z)).sum(1, keepdim=True)


def test_mixture_grad_is_exact():
    z = torch.linspace(-6, 6, 25, dtype=torch.float64)[:, None].requires_grad_(True)
    (auto,) = torch.autograd.grad(mixture_log_p(z).sum(), z)
    assert torch.allclose(auto, mixture_grad_log_p(z.detach()), atol=1e-12)


def test_gaussian_mixture_liu_wang():
    """100 particles from N(-10, 1) converge to 1/3 N(-2,1) + 2/3 N(2,1): mean 2/3, 2/3 above 0, std 2.13."""
    x0 = np.random.default_rng(0).normal(-10.0, 1.0, size=(100, 1))
    z = run_svgd(x0, mixture_grad_log_p, iterations=2000, step_size=0.05)
    assert isinstance(z, np.ndarray) and z.shape == (100, 1)
    true_std = math.sqrt(1.0 + 4.0 - (2.0 / 3.0) ** 2)  # 2.134
    assert abs(z.mean() - 2.0 / 3.0) < 0.15
    assert abs((z > 0).mean() - 2.0 / 3.0) < 0.07
    assert abs(z.std() - true_std) < 0.15
    # it really moved: the start is 10 standard deviations away
    assert x0.mean() < -9


def test_2d_gaussian_mean_and_covariance():
    mu = torch.tensor([1.0, -2.0], dtype=torch.float64)
    cov = torch.tensor([[2.0, 0.8], [0.8, 1.0]], dtype=torch.float64)
    prec = torch.linalg.inv(cov)
    x0 = torch.from_numpy(np.random.default_rng(1).normal(0.0, 1.0, size=(100, 2)))
    z = run_svgd(x0, lambda z: -(z - mu) @ prec, iterations=300, step_size=0.3, adagrad=False)
    assert isinstance(z, torch.Tensor) and z.dtype == x0.dtype
    emp_cov = np.cov(z.numpy().T)
    np.testing.assert_allclose(z.numpy().mean(0), mu.numpy(), atol=0.1)
    # 100-particle SVGD under-disperses by ~10-14 %; without repulsion the covariance collapses to ~0
    np.testing.assert_allclose(emp_cov, cov.numpy(), rtol=0.18)


def test_repulsive_term_is_kernel_gradient():
    """sum_j grad_{z_j} k(z_j, z_i) from rbf_kernel equals autograd of the kernel (fixed bandwidth)."""
    z = torch.from_numpy(np.random.default_rng(2).normal(size=(7, 3)))
    k, rep = rbf_kernel(z, bandwidth=1.7)
    zj = z.clone().requires_grad_(True)
    for i in range(len(z)):
        kij = torch.exp(-((zj - z[i]) ** 2).sum(1) / 1.7)
        (g,) = torch.autograd.grad(kij.sum(), zj)
        assert torch.allclose(g.sum(0), rep[i], atol=1e-12)
        assert torch.allclose(kij.detach(), k[i], atol=1e-12)


def test_median_bandwidth_matches_reference_formula():
    z = torch.from_numpy(np.random.default_rng(3).normal(size=(9, 2)))
    sq = ((z[:, None] - z[None]) ** 2).sum(-1)
    assert torch.isclose(median_bandwidth(sq), torch.median(sq.reshape(-1)) / math.log(10))
    assert median_bandwidth(torch.zeros(1, 1)) > 0  # one particle: no division by zero


def test_no_drive_pure_repulsion_spreads_particles():
    z0 = torch.from_numpy(np.random.default_rng(4).normal(0, 0.01, size=(10, 2)))
    z = run_svgd(z0, lambda z: torch.zeros_like(z), iterations=50, step_size=0.01)
    assert torch.cdist(z, z).max() > 5 * torch.cdist(z0, z0).max()


def test_direction_is_zero_mean_drive_for_single_particle():
    z = torch.tensor([[0.3, -0.2]], dtype=torch.float64)
    g = torch.tensor([[1.0, 2.0]], dtype=torch.float64)
    assert torch.allclose(svgd_direction(z, g), g)  # k(z, z) = 1, no self-repulsion


def test_project_and_1d_input():
    z = run_svgd(np.array([0.0, 0.5, 1.0]), lambda z: torch.ones_like(z), iterations=20, step_size=0.5,
                 project=lambda z: torch.clamp(z, max=1.2))
    assert z.shape == (3,) and z.max() <= 1.2 + 1e-12


@pytest.mark.parametrize("kwargs", [dict(iterations=-1, step_size=0.1), dict(iterations=1, step_size=0.0),
                                    dict(iterations=1, step_size=0.1, bandwidth=-1.0)])
def test_bad_arguments(kwargs):
    with pytest.raises(ValueError):
        run_svgd(np.zeros((3, 2)), lambda z: z, **kwargs)
