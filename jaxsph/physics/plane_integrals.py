"""The kernel's integrals over what lies behind one analytic plane (and two at a right-angle
corner), as functions of the distances alone: the terms every non-discrete wall is built
from (:mod:`jaxsph.walls` for planes, :mod:`jaxsph.wall_blocks` for solid blocks).

For a particle at distance l from a plane, with lambda = l/h (derivations in docs/physics.md):

    Gamma(l) = int_{zeta<-l} W ds                  (cut-off kernel volume, -)
    Sigma(l) = int_{zeta=-l} W dA  = -dGamma/dl    (kernel on the plane, 1/m)
    beta1(l)  = -int_{zeta<-l} W'(r)/r |zeta| ds             (1/m)
    gamma1(l) = -int_{zeta<-l} W'(r)/r |zeta| zeta^2/r^2 ds  (1/m)

and Q(l1, l2), the kernel volume in the quadrant behind two orthogonal planes (counted
once at a corner). The functions are tabulated once in float64 with Gauss-Legendre
quadrature of their integral representation (exact for the 3-D polynomial integrands,
~1e-13 in 2-D) together with their exact lambda derivatives, and evaluated with cubic
Hermite interpolation (C^1, error ~1e-12), so values and autodiff derivatives are smooth
in l and in h. :func:`approach_limit` is the contact condition at one face.
"""
from __future__ import annotations

import functools
import math
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from . import kernels

N_TABLE = 1025  # lambda grid on [0, 2]; lambda = 1 falls on a node (kernel knot)


_GL_NODES = 24


def _w(r, dim):
    return kernels.shape(r, xp=np) / kernels.normalisation(dim, 1.0)


def _dw_over_r(r, dim):
    return kernels.dkernel_over_r(r, 1.0, dim, xp=np)


def _dw(r, dim):
    return kernels.dshape(r, xp=np) / kernels.normalisation(dim, 1.0)


def _segments(a, b, knot):
    """Gauss-Legendre nodes/weights on [a, b] split at ``knot`` where a < knot < b.

    a, b, knot: arrays of one shape S; returns nodes (S, 2n) and weights (S, 2n).
    """
    x, w = np.polynomial.legendre.leggauss(_GL_NODES)
    k = np.clip(knot, a, b)
    out_x, out_w = [], []
    for lo, hi in ((a, k), (k, b)):
        half = 0.5 * (hi - lo)[..., None]
        out_x.append(0.5 * (hi + lo)[..., None] + half * x)
        out_w.append(half * w)
    return np.concatenate(out_x, -1), np.concatenate(out_w, -1)


def _plane_integral(f, lam, dim):
    """P[f](lam) = int over the plane at normal distance lam of f(r, lam) dA (h = 1)."""
    lam = np.asarray(lam, float)
    if dim == 2:
        tmax = np.sqrt(np.clip(4.0 - lam**2, 0.0, None))
        tk = np.sqrt(np.clip(1.0 - lam**2, 0.0, None))
        t, w = _segments(np.zeros_like(lam), tmax, tk)
        r = np.sqrt(lam[..., None] ** 2 + t**2)
        return 2.0 * np.sum(w * f(r, lam[..., None]), -1)
    r, w = _segments(np.minimum(lam, 2.0), np.full_like(lam, 2.0), np.ones_like(lam))
    return 2.0 * math.pi * np.sum(w * f(r, lam[..., None]) * r, -1)


def _half_space_integral(f, lam, dim):
    """H[f](lam) = int_{zeta > lam} P[f](zeta) dzeta (h = 1); f may depend on zeta."""
    lam = np.asarray(lam, float)
    z, w = _segments(np.minimum(lam, 2.0), np.full_like(lam, 2.0), np.ones_like(lam))
    p = _plane_integral(f, z.reshape(-1), dim).reshape(z.shape)
    return np.sum(w * p, -1)


@functools.lru_cache(maxsize=None)
def wall_table(dim: int):
    """(values, derivatives), each (4, N_TABLE) float64: Gamma, Sigma, beta1, gamma1
    at lambda = linspace(0, 2, N_TABLE), h = 1."""
    lam = np.linspace(0.0, 2.0, N_TABLE)
    W = lambda r, z: _w(r, dim)
    dW_r = lambda r, z: _dw_over_r(r, dim)
    values = np.stack([
        _half_space_integral(W, lam, dim),
        _plane_integral(W, lam, dim),
        -_half_space_integral(lambda r, z: dW_r(r, z) * z, lam, dim),
        -_half_space_integral(lambda r, z: dW_r(r, z) * z * (z / r) ** 2, lam, dim),
    ])
    derivs = np.stack([
        -values[1],
        _plane_integral(lambda r, z: _dw(r, dim) * z / r, lam, dim),
        _plane_integral(lambda r, z: dW_r(r, z) * z, lam, dim),
        _plane_integral(lambda r, z: dW_r(r, z) * z * (z / r) ** 2, lam, dim),
    ])
    values[:, -1] = 0.0
    derivs[:, -1] = 0.0
    return values, derivs


class WallIntegrals(NamedTuple):
    """The four wall functions at distances l (already scaled by h)."""

    volume: jnp.ndarray  # Gamma, -
    plane: jnp.ndarray  # Sigma, 1/m
    beta1: jnp.ndarray  # 1/m
    gamma1: jnp.ndarray  # 1/m


def wall_integrals(l, h, dim: int) -> WallIntegrals:
    """Gamma, Sigma, beta, gamma for distances ``l`` (m, any shape) from a plane.

    Zero for l >= 2h; l <= 0 (on or behind the wall) is clamped to 0, and is
    reported as a fault by the driver, never used silently.
    """
    values, derivs = wall_table(dim)
    dtype = jnp.result_type(l)
    vals = jnp.asarray(values, dtype)
    ders = jnp.asarray(derivs, dtype)
    step = 2.0 / (N_TABLE - 1)
    lam = jnp.clip(l / h, 0.0, 2.0)
    i = jnp.clip(jnp.floor(lam / step).astype(jnp.int32), 0, N_TABLE - 2)
    t = lam / step - i
    t2, t3 = t * t, t * t * t
    h00 = 2 * t3 - 3 * t2 + 1
    h10 = t3 - 2 * t2 + t
    h01 = -2 * t3 + 3 * t2
    h11 = t3 - t2
    # one 1-D gather per table row: on XLA:CPU scalar gathers fuse into the
    # arithmetic, gathers of (4, 1) column slices do not (~10x slower)
    f = [h00 * vals[k][i] + h01 * vals[k][i + 1] + step * (h10 * ders[k][i] + h11 * ders[k][i + 1])
         for k in range(4)]
    return WallIntegrals(f[0], f[1] / h, f[2] / h, f[3] / h)


N_CORNER = 129  # (lambda1, lambda2) grid on [0, 2]^2


def _edge_line(rho, dim):
    """L(rho) = int over the D-2 directions along the corner edge of W (h = 1).

    In 3-D this is the 2-D plane integral Sigma_2 with the 3-D normalisation:
    L = (0.7 pi / pi) Sigma_2(rho), evaluated from the 2-D wall table."""
    if dim == 2:
        return _w(rho, 2)
    values, derivs = wall_table(2)
    step = 2.0 / (N_TABLE - 1)
    lam = np.clip(rho, 0.0, 2.0)
    i = np.clip(np.floor(lam / step).astype(int), 0, N_TABLE - 2)
    t = lam / step - i
    b = _hermite_basis(t)
    sig = (b[0] * values[1, i] + b[2] * values[1, i + 1]
           + step * (b[1] * derivs[1, i] + b[3] * derivs[1, i + 1]))
    return 0.7 * sig


@functools.lru_cache(maxsize=None)
def corner_table(dim: int):
    """Q(l1, l2) = int over {zeta1 < -l1, zeta2 < -l2} of W, with dQ/dl1, dQ/dl2 and
    d2Q/dl1dl2 = L(sqrt(l1^2 + l2^2)); each (N_CORNER, N_CORNER), h = 1, float64."""
    lam = np.linspace(0.0, 2.0, N_CORNER)
    x, w = np.polynomial.legendre.leggauss(32)
    # nodes on [lam, 2] for every lam, split at 1 where lam < 1
    z, wz = _segments(lam, np.full_like(lam, 2.0), np.ones_like(lam))  # (N, K)
    rho = np.sqrt(lam[:, None, None] ** 2 + z[None, :, :] ** 2)  # (N1, N2, K): l1 fixed, z2 nodes
    line = _edge_line(rho.reshape(-1), dim).reshape(rho.shape)
    d1 = -np.sum(wz[None] * line, -1)  # dQ/dl1 at (l1, l2) = -int_{l2}^2 L(sqrt(l1^2+z2^2)) dz2
    # Q(l1, l2) = -int_{l1}^{2} dQ/dl1(z1, l2) dz1, for l2 >= l1: Q is symmetric (the same
    # rule in both directions), so the other half is its transpose
    q = np.zeros((N_CORNER, N_CORNER))
    for k in range(N_CORNER):
        zz = z[k]  # nodes in l1 direction starting at lam[k]
        r = np.sqrt(zz[:, None, None] ** 2 + z[None, k:, :] ** 2)  # (K, N2 - k, K)
        d1_at = -np.sum(wz[None, k:] * _edge_line(r.reshape(-1), dim).reshape(r.shape), -1)
        q[k, k:] = -wz[k] @ d1_at
    q = q + np.triu(q, 1).T
    d2 = d1.T.copy()
    cross = _edge_line(np.sqrt(lam[:, None] ** 2 + lam[None, :] ** 2), dim)
    return q, d1, d2, cross


def _hermite_basis(t):
    t2, t3 = t * t, t * t * t
    return (2 * t3 - 3 * t2 + 1, t3 - 2 * t2 + t, -2 * t3 + 3 * t2, t3 - t2)


def _hermite_basis_dt(t):
    t2 = t * t
    return (6 * t2 - 6 * t, 3 * t2 - 4 * t + 1, -6 * t2 + 6 * t, 3 * t2 - 2 * t)


@functools.lru_cache(maxsize=None)
def wedge_table(cos_phi: float, dim: int):
    """The corner table of two planes whose normals n1, n2 meet at n1 . n2 = cos_phi (not a
    right angle): Q_c(l1, l2) = int over {n1.s < -l1, n2.s < -l2} of W, in 3-D for two
    vertical planes (the kernel integrated along their common vertical, the edge line L, as
    :func:`corner_table`), with dQ/dl1, dQ/dl2 and d2Q/dl1dl2; (N_CORNER, N_CORNER), h = 1,
    float64. cos_phi = 0 is :func:`corner_table`.

    In the skew coordinates u = n1.s, v = n2.s (area element du dv / sin phi, |s|^2 =
    (u^2 + v^2 - 2 u v cos phi) / sin^2 phi, and |s| >= |u|, |v|, so 0 <= u, v <= 2h)
    Q_c = (1 / sin phi) int_{u > l1} int_{v > l2} L(|s|) du dv by the point symmetry of W:
    reverse cumulative trapezoid sums on grids of step h/256 and h/128, combined by
    Richardson extrapolation."""
    if cos_phi == 0.0:
        return corner_table(dim)
    if not -1.0 < cos_phi < 1.0:
        raise ValueError(f"wedge_table: cos_phi = {cos_phi}: accepted in (-1, 1) (planes that meet)")
    c, sn = float(cos_phi), math.sqrt(1.0 - float(cos_phi) ** 2)

    def build(m):
        u = np.linspace(0.0, 2.0, m)
        step = u[1] - u[0]
        rho = np.sqrt(np.clip(u[:, None] ** 2 + u[None, :] ** 2 - 2.0 * c * u[:, None] * u[None, :], 0.0, None)) / sn
        line = _edge_line(rho.reshape(-1), dim).reshape(rho.shape) / sn

        def tail(f, axis):  # int_{x_i}^{2} f dx along axis, trapezoid
            f = np.moveaxis(f, axis, 0)
            seg = 0.5 * (f[1:] + f[:-1]) * step
            return np.moveaxis(np.concatenate([np.cumsum(seg[::-1], 0)[::-1], np.zeros_like(f[:1])], 0), 0, axis)

        return np.stack([tail(tail(line, 0), 1), -tail(line, 1), -tail(line, 0), line])

    k = 2 * (N_CORNER - 1)
    fine, coarse = build(2 * k + 1), build(k + 1)
    out = (4.0 * fine[:, ::2, ::2] - coarse) / 3.0
    return tuple(a[::2, ::2].copy() for a in out)


def corner_volume_and_gradient(l1, l2, h, dim: int, cos_phi: float = 0.0):
    """(Q, dQ/dl1, dQ/dl2) of a corner (see :func:`corner_volume`; the derivatives in 1/m),
    the bicubic interpolant and its exact derivatives from one set of table lookups (what
    the walls need; two jvps of Q cost 4x). The derivatives are zero where a distance is
    outside (0, 2h), as the clamped Q is flat there.
    cos_phi: the planes' normals' n1 . n2 (static; 0: a right angle, :func:`wedge_table`)."""
    # flat tables and 1-D gathers (see wall_integrals)
    q, d1, d2, c = (jnp.asarray(a, jnp.result_type(l1)).reshape(-1) for a in wedge_table(cos_phi, dim))
    step = 2.0 / (N_CORNER - 1)
    raw = [l / h for l in (l1, l2)]
    lam = [jnp.clip(x, 0.0, 2.0) for x in raw]
    idx = [jnp.clip(jnp.floor(x / step).astype(jnp.int32), 0, N_CORNER - 2) for x in lam]
    t = [x / step - i for x, i in zip(lam, idx)]
    b1, b2 = _hermite_basis(t[0]), _hermite_basis(t[1])
    e1, e2 = _hermite_basis_dt(t[0]), _hermite_basis_dt(t[1])
    i, j = idx
    total = g1 = g2 = 0.0
    # Hermite weights: basis 0, 2 multiply node values, 1, 3 node derivatives (times step).
    for oi, (v1, s1, dv1, ds1) in ((0, (b1[0], b1[1], e1[0], e1[1])), (1, (b1[2], b1[3], e1[2], e1[3]))):
        for oj, (v2, s2, dv2, ds2) in ((0, (b2[0], b2[1], e2[0], e2[1])), (1, (b2[2], b2[3], e2[2], e2[3]))):
            k = (i + oi) * N_CORNER + (j + oj)
            qk, ak, bk, ck = q[k], d1[k], d2[k], c[k]
            total = total + (v1 * v2 * qk + step * s1 * v2 * ak + step * v1 * s2 * bk + step * step * s1 * s2 * ck)
            g1 = g1 + (dv1 * v2 * qk + step * ds1 * v2 * ak + step * dv1 * s2 * bk + step * step * ds1 * s2 * ck)
            g2 = g2 + (v1 * dv2 * qk + step * s1 * dv2 * ak + step * v1 * ds2 * bk + step * step * s1 * ds2 * ck)
    # d/dl = (1 / (h step)) d/dt inside the table range
    in1 = ((raw[0] > 0.0) & (raw[0] < 2.0)).astype(g1.dtype)
    in2 = ((raw[1] > 0.0) & (raw[1] < 2.0)).astype(g2.dtype)
    return total, g1 * in1 / (h * step), g2 * in2 / (h * step)


def corner_volume_gradient(l1, l2, h, dim: int, cos_phi: float = 0.0):
    """(dQ/dl1, dQ/dl2) of :func:`corner_volume` (1/m): :func:`corner_volume_and_gradient`'s."""
    return corner_volume_and_gradient(l1, l2, h, dim, cos_phi)[1:]


def corner_volume(l1, l2, h, dim: int, cos_phi: float = 0.0):
    """Q(l1, l2): kernel volume behind both walls of a right-angle corner (-),
    bicubic Hermite interpolation of :func:`corner_table`; zero beyond 2h. cos_phi: the
    planes' normals' n1 . n2 (static) for a corner at another angle (:func:`wedge_table`;
    in 3-D two vertical planes)."""
    return corner_volume_and_gradient(l1, l2, h, dim, cos_phi)[0]


ORTHOGONAL_TOL = 0.02  # |n1 . n2| below this: two planes meet at a right angle (a corner table)


def approach_limit(v_n, l, l_contact, dt):
    """The normal velocity change (>= 0, zero unless in contact) that keeps a particle at
    distance ``l`` from a face, approaching it at ``v_n`` (< 0), from coming closer than
    ``l_contact`` within a drift of ``dt``; one already closer stops approaching."""
    floor = jnp.minimum(0.0, (l_contact - l) / dt)  # slowest allowed approach
    return jnp.maximum(v_n, floor) - v_n
