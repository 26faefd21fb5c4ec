import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxsph import kernels


def _grid_integral(dim, h, n=401):
    # midpoint rule on [-2h, 2h]^dim; the kernel is C^2 so the error is O((4h/n)^2)
    s = (np.arange(n) + 0.5) / n * 4 * h - 2 * h
    grids = np.meshgrid(*([s] * dim), indexing="ij")
    r = np.sqrt(sum(g**2 for g in grids))
    w = np.asarray(kernels.kernel(jnp.asarray(r), h, dim))
    return w.sum() * (4 * h / n) ** dim


@pytest.mark.parametrize("dim", [1, 2, 3])
@pytest.mark.parametrize("h", [0.01, 0.37])
def test_kernel_integrates_to_one(dim, h):
    n = 2001 if dim == 1 else (801 if dim == 2 else 161)
    # midpoint error bound ~ (cell)^2 * max|W''| * volume / 24 ~ 1e-4 for the coarse 3-D grid
    tol = 1e-6 if dim == 1 else (1e-5 if dim == 2 else 5e-4)
    assert abs(_grid_integral(dim, h, n) - 1.0) < tol


def test_normalisation_matches_paper():
    h = 0.3
    assert kernels.normalisation(2, h) == pytest.approx(7 * math.pi * h**2 / 10)
    assert kernels.normalisation(3, h) == pytest.approx(math.pi * h**3)
    with pytest.raises(ValueError, match="dimension"):
        kernels.normalisation(4, h)


def test_kernel_shape_values():
    q = jnp.array([0.0, 1.0, 2.0, 2.5])
    np.testing.assert_allclose(kernels.shape(q), [1.0, 0.25, 0.0, 0.0], atol=1e-15)
    # continuity of W and W' at the knot q = 1
    eps = 1e-7
    assert abs(float(kernels.shape(1 - eps) - kernels.shape(1 + eps))) < 1e-6
    assert abs(float(kernels.dshape(1 - eps) - kernels.dshape(1 + eps))) < 1e-6


@pytest.mark.parametrize("dim", [2, 3])
def test_gradient_antisymmetric_and_matches_autodiff(dim):
    rng = np.random.default_rng(1)
    h = 0.1
    for _ in range(20):
        ri, rj = rng.normal(size=(2, dim)) * 0.08
        grad_i = jax.grad(lambda a: kernels.kernel(jnp.linalg.norm(a - rj), h, dim))(jnp.asarray(ri))
        grad_j = jax.grad(lambda b: kernels.kernel(jnp.linalg.norm(ri - b), h, dim))(jnp.asarray(rj))
        np.testing.assert_allclose(grad_i, -grad_j, atol=1e-12)
        r = np.linalg.norm(ri - rj)
        analytic = kernels.dkernel(r, h, dim) * (ri - rj) / r
        np.testing.assert_allclose(grad_i, analytic, rtol=1e-9, atol=1e-12)


def test_dkernel_over_r_finite_with_derivative_at_zero():
    h = 0.02
    f0 = kernels.dkernel_over_r(jnp.asarray(0.0), h, 2)
    assert np.isfinite(float(f0))
    assert float(f0) == pytest.approx(-3.0 / (kernels.normalisation(2, h) * h**2))
    g = jax.grad(lambda r: kernels.dkernel_over_r(r, h, 3))(0.0)
    assert np.isfinite(float(g))
    assert np.isfinite(float(jax.grad(lambda r2: kernels.safe_distance(r2))(0.0)))
