"""Water depth from kernel sums, paper Eqs. (10)-(11), corrected next to walls.

    h_dep(x) = sum_j (m_j / rho0) W_(D-1)(|x_h - x_j,h|) / omega(x_h)

where x_h is the horizontal position (x in 2-D; x, y in 3-D), and W_(D-1) is the
cubic spline normalised in D-1 dimensions (w = 1.5 h in 1-D, 0.7 pi h^2 in 2-D).
With the lattice mass m_j = rho0 d^D this is the paper's h_dep = d^D sum W: the
dimensionally consistent reading of Eqs. (10)-(11) (a depth is a volume per
horizontal area, so the kernel must be the (D-1)-dimensional one). On a resting
layer of N particles per column, sum W ~ 1/d^(D-1) per layer and h_dep = N d.

omega(x_h) is the part of a resting lattice's kernel sum that lies in the water's plan,
in front of the walls that stand vertically (:func:`wall_fraction`): within 2h of such
a wall the sum misses the particles that would stand behind it (at the wall itself half
of the sum, a quarter in a corner). The missing part is counted as the non-discrete
walls count the kernel volume behind a wall, but on the lattice continued through the
wall (points at (i + 1/2) d behind it) rather than as the continuum integral: a resting
lattice's sum of a cut kernel is not the cut kernel's integral (at h = d the first
column reads 4 % of a layer high with the integral, exactly with the lattice). Dividing
by omega reads the depth that continues up to the wall. A wall that is not vertical
(the bed, a sloping bed) does not cut the horizontal kernel: the column above a point
reaches down to the bed, so it needs nothing.
"""
from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from . import kernels
from .plane_integrals import ORTHOGONAL_TOL, wall_integrals

VERTICAL_TOL = 1e-9  # |n_z| below this: the wall stands vertically and cuts the horizontal plan
OMEGA_MIN = 0.1  # below this (a point behind a wall), no correction: the sum there is ~0 anyway
H_OVER_D_MAX = 2.0  # the largest h/d a case accepts (physics.h_over_d)


def wave_front(x, active, d: float):
    """Wave-front position (m): the downstream-most particle's x plus half a particle size
    (the edge of the volume it stands for); ``x`` (N,), ``active`` (N,) bool. -inf where
    no particle is active."""
    return jnp.max(jnp.where(active, x, -jnp.inf)) + 0.5 * d


def depth_at(points, position, mass, active, *, rho0, h, dim: int, walls=None, d=None):
    """Depth (m) at horizontal ``points`` (M, D-1) from particles (N, D).

    In 2-D ``points`` may also be given as (M,) x coordinates. ``walls`` (the run's
    :class:`jaxsph.walls.Walls`) with ``d`` (the lattice spacing, m): the sum is divided
    by :func:`wall_fraction`; None: the plain Eq. 10-11 sum.
    """
    points = jnp.asarray(points, position.dtype)
    if points.ndim == 1:
        points = points[:, None]
    horizontal = position[:, : dim - 1]
    diff = points[:, None, :] - horizontal[None, :, :]
    dist = kernels.safe_distance(jnp.sum(diff * diff, -1))
    w = kernels.kernel(dist, h, dim - 1)
    vol = jnp.where(active, mass / rho0, 0.0)
    raw = w @ vol
    if walls is None or walls.count == 0:  # solids stand among plane walls (make_walls)
        return raw
    if d is None:
        raise ValueError("depth_at: walls= needs d= (the lattice spacing)")
    omega = wall_fraction(points, walls, h, d, dim)
    return jnp.where(omega > OMEGA_MIN, raw / jnp.maximum(omega, OMEGA_MIN), raw)


def _layers(d):
    """Offsets (K,) (m) of the lattice rows behind a wall, (i + 1/2) d, enough for any
    h/d <= H_OVER_D_MAX (rows beyond 2h add zero)."""
    return (np.arange(int(np.ceil(2.0 * H_OVER_D_MAX)) + 1) + 0.5) * d


def line_volume(l, h, d):
    """Gamma_1(l) (-): the 1-D kernel sum of the lattice rows behind a point at distance
    ``l`` >= 0 (m) from a wall, sum_i d W_1(l + (i + 1/2) d)."""
    l = jnp.asarray(l)
    off = jnp.asarray(_layers(d), l.dtype)
    return jnp.sum(d * kernels.kernel(l[..., None] + off, h, 1), -1)


def half_plane_volume(l, h, d):
    """Gamma_2(l) (-): the 2-D kernel sum of the lattice behind a straight wall at
    distance ``l`` >= 0 (m): rows at (i + 1/2) d behind it, each a line integral along the
    wall (the 2-D wall table's Sigma), so that it does not depend on the lattice's phase
    along the wall (that ripple is the interior's, under 0.4 % of a layer at h = d)."""
    l = jnp.asarray(l)
    off = jnp.asarray(_layers(d), l.dtype)
    return jnp.sum(d * wall_integrals(l[..., None] + off, h, 2).plane, -1)


def quadrant_volume(a, c, h, d):
    """Q_2(a, c) (-): the 2-D kernel sum of the lattice behind two walls at right angles,
    at distances ``a``, ``c`` >= 0 (m): sum_ij d^2 W_2(|(a + (i + 1/2) d, c + (j + 1/2) d)|)."""
    a, c = jnp.asarray(a), jnp.asarray(c)
    off = jnp.asarray(_layers(d), a.dtype)
    ra = (a[..., None] + off)[..., :, None]
    rc = (c[..., None] + off)[..., None, :]
    r = kernels.safe_distance(ra * ra + rc * rc)
    return jnp.sum(d * d * kernels.kernel(r, h, 2), (-2, -1))


def lattice_signed_half(l, h, d):
    """The lattice sum behind a wall at signed distance l (behind it: 1 - the sum in front)."""
    g = half_plane_volume(jnp.abs(l), h, d)
    return jnp.where(l >= 0, g, 1.0 - g)


def lattice_signed_quadrant(a, c, h, d):
    """The lattice sum behind both of two walls at right angles, signed distances a, c
    (as :func:`jaxsph.wall_blocks.signed_quadrant`, on the lattice)."""
    A, C = jnp.abs(a), jnp.abs(c)
    q = quadrant_volume(A, C, h, d)
    ga, gc = half_plane_volume(A, h, d), half_plane_volume(C, h, d)
    pa, pc = a >= 0, c >= 0
    return jnp.where(pa & pc, q, jnp.where(pc, gc - q, jnp.where(pa, ga - q, 1.0 - ga - gc + q)))


def vertical_walls(walls, dim: int):
    """numpy (normals (K, D-1), offsets (K,)) of the plane walls that stand vertically,
    in the horizontal plane (static: from the run's walls)."""
    n = np.asarray(walls.normals, float).reshape(-1, dim)
    c = np.asarray(walls.offsets, float).reshape(-1)
    keep = np.abs(n[:, -1]) < VERTICAL_TOL
    return n[keep, : dim - 1], c[keep]


def wall_fraction(points, walls, h, d, dim: int):
    """omega (M,): the part of a resting lattice's (D-1)-dimensional kernel sum around
    each horizontal point (M, D-1) that lies in front of every vertical wall.

    2-D (the x line): 1 - sum over the end walls of :func:`line_volume`.
    3-D (the x-y plane): 1 - the half-planes' :func:`half_plane_volume` + the
    :func:`quadrant_volume` of each right-angle pair (counted twice otherwise) - the
    solids' parts in plan (:meth:`jaxsph.physics.solids.Solids.plan_fraction`: the width
    steps' blocks, each a rectangle of signed quadrants, a block that runs to the box's end
    cut at the end wall there, so that no region is removed twice). Exact for walls at right angles, with other walls
    further than 2h away.
    """
    normals, offsets = vertical_walls(walls, dim)
    dtype = points.dtype
    omega = jnp.ones(points.shape[:1], dtype)
    l = points @ jnp.asarray(normals.T, dtype) - jnp.asarray(offsets, dtype)  # (M, K), > 0 in front
    l = jnp.maximum(l, 0.0)
    if dim == 2:
        return omega - jnp.sum(line_volume(l, h, d), -1)
    omega = omega - jnp.sum(half_plane_volume(l, h, d), -1)
    for a in range(normals.shape[0]):
        for b in range(a + 1, normals.shape[0]):
            if abs(float(normals[a] @ normals[b])) < ORTHOGONAL_TOL:
                omega = omega + quadrant_volume(l[:, a], l[:, b], h, d)
    for solids in walls.solids:  # the width steps' blocks (jaxsph.physics.solids.Solids.plan_fraction)
        omega = solids.plan_fraction(omega, points, normals, offsets, h, d)
    return omega
