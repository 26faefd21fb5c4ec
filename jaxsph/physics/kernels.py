"""Monaghan–Lattanzio cubic-spline kernel, paper Eq. (3).

    W(q) = (1/w) * { 1 - 3/2 q^2 + 3/4 q^3      0 <= q < 1
                   { 1/4 (2 - q)^3             1 <= q < 2
                   { 0                         q >= 2

with q = l/h and the normalisation w of the dimension ``dim``:

    dim = 1:  w = 3/2 h          (used by the water-depth estimator in 2-D, Eq. 10)
    dim = 2:  w = 7/10 pi h^2    (paper)
    dim = 3:  w = pi h^3         (paper)

All functions are pure and work on arrays of any shape. ``dkernel`` is dW/dl
(the paper's W'), i.e. the derivative with respect to distance, not to q.
"""
from __future__ import annotations

import math

import jax.numpy as jnp

SUPPORT = 2.0  # kernel support radius in units of h


def normalisation(dim: int, h):
    """The paper's w (units m^dim) for ``dim`` = 1, 2 or 3."""
    if dim == 1:
        return 1.5 * h
    if dim == 2:
        return 0.7 * math.pi * h**2
    if dim == 3:
        return math.pi * h**3
    raise ValueError(f"kernel dimension must be 1, 2 or 3, got {dim}")


def shape(q, xp=jnp):
    """Dimensionless kernel shape f(q) (W = f / w); ``xp`` numpy or jax.numpy."""
    q = xp.abs(q)
    inner = 1.0 - 1.5 * q**2 + 0.75 * q**3
    outer = 0.25 * xp.clip(2.0 - q, 0.0, None) ** 3
    return xp.where(q < 1.0, inner, outer)


def dshape(q, xp=jnp):
    """df/dq for q >= 0 (negative inside the support, zero outside)."""
    q = xp.abs(q)
    inner = -3.0 * q + 2.25 * q**2
    outer = -0.75 * xp.clip(2.0 - q, 0.0, None) ** 2
    return xp.where(q < 1.0, inner, outer)


def kernel(r, h, dim: int):
    """W(r; h) in m^-dim, r the distance (m)."""
    return shape(r / h) / normalisation(dim, h)


def dkernel(r, h, dim: int):
    """W'(r; h) = dW/dr in m^-(dim+1); W'(0) = 0, so pair terms vanish smoothly
    for coincident particles."""
    return dshape(r / h) / (normalisation(dim, h) * h)


def dkernel_over_r(r, h, dim: int, xp=jnp):
    """W'(r)/r, finite at r = 0 (limit -3/(w h^2)); needed by the viscous terms.

    Written through the shape polynomials divided by q analytically, so its
    value and its derivatives are finite for coincident particles.
    """
    q = xp.abs(r / h)
    inner = -3.0 + 2.25 * q
    safe_q = xp.where(q < 1.0, 1.0, q)
    outer = -0.75 * xp.clip(2.0 - q, 0.0, None) ** 2 / safe_q
    return xp.where(q < 1.0, inner, outer) / (normalisation(dim, h) * h**2)


def safe_distance(r2):
    """sqrt(r2) with value 0 and a finite (zero) derivative at r2 = 0."""
    pos = r2 > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, r2, 1.0)), 0.0)


def cumulative(s, h):
    """The 1-D kernel's integral from -inf to ``s`` (m) (dimensionless, 0 ... 1): the smoothed
    step whose derivative in ``s`` is ``kernel(|s|, h, 1)``. A particle at x_j counts as
    ``cumulative(x_s - x_j, h)`` of itself upstream of a section at x_s
    (:mod:`jaxsph.observables`: the volume upstream and the discharge through a section)."""
    q = jnp.minimum(jnp.abs(s / h), SUPPORT)
    inner = q - 0.5 * q**3 + 0.1875 * q**4  # the integral of the shape over [0, q], q < 1
    outer = 0.6875 + (1.0 - (2.0 - q) ** 4) / 16.0  # ... 1 <= q <= 2 (0.75 at q = 2)
    half = jnp.where(q < 1.0, inner, outer) / 1.5
    return 0.5 + jnp.sign(s) * half
