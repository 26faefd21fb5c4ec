"""Water depth from kernel sums, paper Eqs. (10)-(11).

    h_dep(x) = sum_j (m_j / rho0) W_(D-1)(|x_h - x_j,h|)

where x_h is the horizontal position (x in 2-D; x, y in 3-D), and W_(D-1) is the
cubic spline normalised in D-1 dimensions (w = 1.5 h in 1-D, 0.7 pi h^2 in 2-D).
With the lattice mass m_j = rho0 d^D this is the paper's h_dep = d^D sum W: the
dimensionally consistent reading of Eqs. (10)-(11) (a depth is a volume per
horizontal area, so the kernel must be the (D-1)-dimensional one). On a resting
layer of N particles per column, sum W ~ 1/d^(D-1) per layer and h_dep = N d.
"""
from __future__ import annotations

import jax.numpy as jnp

from . import kernels


def depth_at(points, position, mass, active, *, rho0, h, dim: int):
    """Depth (m) at horizontal ``points`` (M, D-1) from particles (N, D).

    In 2-D ``points`` may also be given as (M,) x coordinates.
    """
    points = jnp.asarray(points, position.dtype)
    if points.ndim == 1:
        points = points[:, None]
    horizontal = position[:, : dim - 1]
    diff = points[:, None, :] - horizontal[None, :, :]
    dist = kernels.safe_distance(jnp.sum(diff * diff, -1))
    w = kernels.kernel(dist, h, dim - 1)
    vol = jnp.where(active, mass / rho0, 0.0)
    return w @ vol
