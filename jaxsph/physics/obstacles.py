"""Solid obstacles in the flow: axis-aligned boxes (3-D) and rectangles in the x-z plane
(2-D), with non-discrete walls (the continuum behind their faces, as for a plane wall in
:mod:`jaxsph.walls`).

The kernel volume an obstacle [lo, hi] cuts off a particle at x is an inclusion-exclusion
over the box's corners,

    V(x) = sum_{e in {lo, hi}^D} (-1)^(number of hi's) F_s(e - x)

with F_s(a) = int_{s_k > a_k for every k} W(|s|) ds, the kernel volume of the orthant
beyond the *signed* offsets a. Per axis, 1[s > a] = [a < 0] + sign(a) 1[s > |a|]
(the kernel is symmetric under reflection), so F_s expands into unsigned orthants of
one, two and three axes:

    F_s(a) = sum_{S subset of axes} prod_{k not in S} [a_k < 0] prod_{k in S} sign(a_k) F_|S|(|a_S|)

F_1 = Gamma (a half-space), F_2 = Q (a right-angle corner), from the exact tables of
:mod:`jaxsph.plane_integrals`; F_3 = O, the kernel volume of an octant, is tabulated here
(3-D only). O is zero unless the particle is within 2h of a corner (vertex) of the box,
so along a face and an edge the volume and its gradient are as exact as a plane's and a
corner's; within 2h of a vertex they carry the octant table's trilinear interpolation
error (at most ~3e-4 / h in grad V, against a largest |grad V| of ~0.7 / h:
tests/test_obstacles.py).

What the walls need from V: its gradient -grad V (pressure-normal and continuity terms,
exact through the chain rule, as for the blocks of :mod:`jaxsph.wall_blocks`), and per
face the weight omega = V / (the sum of Gamma over the faces whose plane the particle is
in front of), which shares the box's volume among the faces a particle sees near an
edge, so that friction, the tangential pressure support and the hydrostatic
continuation (for a horizontal face) count it once. An obstacle is solid: a particle
inside one is a fault (:func:`inside_any`), and the contact condition of a plane wall
holds at every face within the face's extent (:func:`contact_velocity`).
"""
from __future__ import annotations

import dataclasses
import functools
import itertools
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from . import kernels, smallmat
from .plane_integrals import approach_limit, corner_volume_and_gradient, wall_integrals
from .wall_blocks import signed_quadrant

N_OCTANT = 65  # (A, B, C) grid on [0, 2]^3, h = 1 (step h/32)


@dataclasses.dataclass(frozen=True)
class Obstacle:
    """One solid box (static): ``lower``, ``upper`` (D,) corners (m), ``friction`` 1.0 for
    Eq. (9) friction on its faces, 0.0 for frictionless; ``name`` for messages."""

    lower: tuple
    upper: tuple
    friction: float = 1.0
    name: str = ""

    @property
    def dim(self) -> int:
        return len(self.lower)

    def faces(self):
        """The 2D faces as (axis, side, unit normal into the fluid (D,), offset c of n.r = c):
        the lower face of axis k looks down that axis (-e_k), the upper face up it."""
        out = []
        for k in range(self.dim):
            for side, sgn, val in (("lower", -1.0, self.lower[k]), ("upper", 1.0, self.upper[k])):
                n = np.zeros(self.dim)
                n[k] = sgn
                out.append((k, side, n, sgn * float(val)))
        return out


@functools.lru_cache(maxsize=None)
def octant_table():
    """(O, G), each (N_OCTANT,)*3 float64: O(A, B, C) = int_{x > A, y > B, z > C} W_3 and
    G(A, B, C) = dO/dA = -int_{y > B, z > C} W_3(|(A, y, z)|), h = 1, on linspace(0, 2).

    Reverse cumulative trapezoid sums on grids of step h/64 and h/32, combined by
    Richardson extrapolation (the integrand is C^2; error ~1e-8)."""
    def build(m):
        x = np.linspace(0.0, 2.0, m)
        s = x[1] - x[0]
        r = np.sqrt(x[:, None, None] ** 2 + x[None, :, None] ** 2 + x[None, None, :] ** 2)
        w = kernels.shape(r, xp=np) / kernels.normalisation(3, 1.0)

        def tail(f, axis):  # int_{x_i}^{2} f dx along axis, trapezoid
            f = np.moveaxis(f, axis, 0)
            seg = 0.5 * (f[1:] + f[:-1]) * s
            out = np.concatenate([np.cumsum(seg[::-1], 0)[::-1], np.zeros_like(f[:1])], 0)
            return np.moveaxis(out, 0, axis)

        g = tail(tail(w, 1), 2)
        return tail(g, 0), -g

    fine_o, fine_g = build(2 * N_OCTANT - 1)
    coarse_o, coarse_g = build(N_OCTANT)
    o = (4.0 * fine_o[::2, ::2, ::2] - coarse_o) / 3.0
    g = (4.0 * fine_g[::2, ::2, ::2] - coarse_g) / 3.0
    return o, g


def _trilinear(flat, idx, t):
    """Trilinear interpolation of a flattened (N_OCTANT^3,) table at cells ``idx`` with
    fractions ``t`` (three arrays each)."""
    (i, j, k), (u, v, w) = idx, t
    n = N_OCTANT
    out = 0.0
    for di, wi in ((0, 1.0 - u), (1, u)):
        for dj, wj in ((0, 1.0 - v), (1, v)):
            for dk, wk in ((0, 1.0 - w), (1, w)):
                out = out + wi * wj * wk * flat[((i + di) * n + (j + dj)) * n + (k + dk)]
    return out


def octant_volume(a, b, c, h):
    """(O, dO/da, dO/db, dO/dc) for distances a, b, c >= 0 (m, one shape): the kernel volume
    of the octant beyond them (-) and its derivatives (1/m); zero beyond 2h."""
    o_tab, g_tab = octant_table()
    dtype = jnp.result_type(a)
    o_flat, g_flat = jnp.asarray(o_tab, dtype).reshape(-1), jnp.asarray(g_tab, dtype).reshape(-1)
    step = 2.0 / (N_OCTANT - 1)
    lam = [jnp.clip(x / h, 0.0, 2.0) for x in (a, b, c)]
    idx = [jnp.clip(jnp.floor(x / step).astype(jnp.int32), 0, N_OCTANT - 2) for x in lam]
    t = [x / step - i for x, i in zip(lam, idx)]
    value = _trilinear(o_flat, idx, t)
    # dO/da = G(a, b, c); by the symmetry of O, dO/db = G(b, a, c) and dO/dc = G(c, a, b)
    ga = _trilinear(g_flat, idx, t)
    gb = _trilinear(g_flat, [idx[1], idx[0], idx[2]], [t[1], t[0], t[2]])
    gc = _trilinear(g_flat, [idx[2], idx[0], idx[1]], [t[2], t[0], t[1]])
    return value, ga / h, gb / h, gc / h


def _offsets(position, obstacles):
    """(N, K, D, 2) signed offsets of the obstacles' lower and upper planes from each
    particle, lo - x and hi - x, per axis."""
    dtype = position.dtype
    lo = jnp.asarray(np.array([ob.lower for ob in obstacles], float), dtype)  # (K, D)
    hi = jnp.asarray(np.array([ob.upper for ob in obstacles], float), dtype)
    x = position[:, None, :]
    return jnp.stack([lo[None] - x, hi[None] - x], -1)


_CORNER_SIGN = {dim: np.array([(-1.0) ** sum(c) for c in itertools.product((0, 1), repeat=dim)]).reshape((2,) * dim)
                for dim in (2, 3)}


def box_volumes(position, obstacles, h):
    """(V (N, K), grad V (N, D)): the kernel volume inside each of the ``obstacles`` seen by
    particles at ``position`` (N, D), and the gradient of their sum with respect to the
    particles' positions (1/m). Every table is evaluated once on the stacked arguments of
    all corners and obstacles (module docstring for the expansion)."""
    dim = position.shape[1]
    u = _offsets(position, obstacles)
    sign = jnp.asarray(_CORNER_SIGN[dim], position.dtype)
    if dim == 2:  # the rectangle's four corners: signed quadrants (exact tables)
        a, c = jnp.broadcast_arrays(u[:, :, 0, :, None], u[:, :, 1, None, :])  # (N, K, 2, 2)
        f, da, dc = signed_quadrant(a, c, h, 2)
        volume = jnp.sum(sign * f, (-2, -1))
        grad = -jnp.stack([jnp.sum(sign * da, (1, 2, 3)), jnp.sum(sign * dc, (1, 2, 3))], -1)
        return jnp.maximum(volume, 0.0), grad
    A = jnp.abs(u)  # (N, K, 3, 2)
    neg = (u < 0).astype(u.dtype)
    sg = 1.0 - 2.0 * neg
    wi = wall_integrals(A, h, 3)
    # per axis k the (N, K, 2, 2, 2) corner array of its side's value: axis k varies along dim 2 + k
    at = lambda arr, k: jnp.expand_dims(arr[:, :, k, :], [q for q in (2, 3, 4) if q != 2 + k])
    n, s, g, p = ([at(arr, k) for k in range(3)] for arr in (neg, sg, wi.volume, wi.plane))
    quad = {}
    for j, k in itertools.combinations(range(3), 2):  # the three edges' corner tables on (N, K, 2, 2)
        aj, ak = jnp.broadcast_arrays(A[:, :, j, :, None], A[:, :, k, None, :])
        q, qj, qk = corner_volume_and_gradient(aj, ak, h, 3)
        (m,) = [q_ for q_ in range(3) if q_ not in (j, k)]
        lift = lambda x: jnp.expand_dims(x, 2 + m)  # to the (N, K, 2, 2, 2) corners
        quad[j, k] = (lift(q), lift(qj), lift(qk))
    a0, a1, a2 = jnp.broadcast_arrays(*(at(A, k) for k in range(3)))
    o, o0, o1, o2 = octant_volume(a0, a1, a2, h)
    (q01, q01_0, q01_1), (q02, q02_0, q02_2), (q12, q12_1, q12_2) = quad[0, 1], quad[0, 2], quad[1, 2]
    f = (n[0] * n[1] * n[2] + s[0] * g[0] * n[1] * n[2] + s[1] * g[1] * n[0] * n[2] + s[2] * g[2] * n[0] * n[1]
         + s[0] * s[1] * q01 * n[2] + s[0] * s[2] * q02 * n[1] + s[1] * s[2] * q12 * n[0] + s[0] * s[1] * s[2] * o)
    df = [-p[0] * n[1] * n[2] + s[1] * q01_0 * n[2] + s[2] * q02_0 * n[1] + s[1] * s[2] * o0,
          -p[1] * n[0] * n[2] + s[0] * q01_1 * n[2] + s[2] * q12_1 * n[0] + s[0] * s[2] * o1,
          -p[2] * n[0] * n[1] + s[0] * q02_2 * n[1] + s[1] * q12_2 * n[0] + s[0] * s[1] * o2]
    volume = jnp.sum(sign * f, (-3, -2, -1))
    grad = -jnp.stack([jnp.sum(sign * d_, (1, 2, 3, 4)) for d_ in df], -1)  # da_k/dx_k = -1
    return jnp.maximum(volume, 0.0), grad


def box_volume(position, obstacle: Obstacle, h):
    """(V (N,), grad V (N, D)) of one obstacle (:func:`box_volumes`)."""
    v, g = box_volumes(position, (obstacle,), h)
    return v[:, 0], g


class ObstacleGeometry(NamedTuple):
    """Per particle, as :class:`jaxsph.wall_blocks.BlockGeometry`: volume (N,) the obstacles
    cut off; extra_gradient (N, D) = -grad of it; face_normals (F, D) numpy (into the fluid);
    face_friction (F,) numpy; face_distance (N, F) m; face_weight (N, F) omega;
    face_integrals at max(face distance, 0)."""

    volume: jnp.ndarray
    extra_gradient: jnp.ndarray
    face_normals: np.ndarray
    face_friction: np.ndarray
    face_distance: jnp.ndarray
    face_weight: jnp.ndarray
    face_integrals: tuple


def face_planes(obstacles):
    """numpy (normals (F, D), offsets (F,), friction (F,), obstacle index (F,)) of every face."""
    rows = [(n, c, ob.friction, k) for k, ob in enumerate(obstacles) for _, _, n, c in ob.faces()]
    return (np.stack([r[0] for r in rows]), np.array([r[1] for r in rows]), np.array([r[2] for r in rows]),
            np.array([r[3] for r in rows]))


def geometry(position, obstacles, h, dim: int) -> ObstacleGeometry:
    """The obstacles' volumes, gradients and face weights for particles at ``position``."""
    dtype = position.dtype
    vol, grad = box_volumes(position, obstacles, h)  # (N, K), (N, D)
    normals, offsets, friction, of = face_planes(obstacles)
    lf = smallmat.matmul(position, jnp.asarray(normals.T, dtype)) - jnp.asarray(offsets, dtype)  # (N, F)
    fi = wall_integrals(jnp.maximum(lf, 0.0), h, dim)
    gam = jnp.where(lf > 0, fi.volume, 0.0)
    member = np.zeros((len(of), len(obstacles)))
    member[np.arange(len(of)), of] = 1.0
    total = smallmat.matmul(gam, jnp.asarray(member, dtype))  # (N, K)
    w = jnp.where(total > 1e-12, jnp.clip(vol / jnp.maximum(total, 1e-12), 0.0, 1.0), 0.0)
    weight = jnp.where(gam > 0, w[:, of], 0.0)
    return ObstacleGeometry(jnp.sum(vol, -1), -grad, normals, friction, lf, weight, fi)


CAPACITY_MARGIN = 1.5  # particles a shell can hold beyond its volume / d^D (compression, a loose lattice)


def capacity(obstacles, d: float, h_max: float, dim: int) -> int:
    """Slots for the particles within 2h of the obstacles (static): their 2h shells' volume
    in particles of d^D, times CAPACITY_MARGIN. Water a few per cent compressed cannot
    pack much closer than d; more particles than this fall back to evaluating every
    particle near a wall (exact, slower)."""
    shell = 0.0
    for ob in obstacles:
        size = np.asarray(ob.upper, float) - np.asarray(ob.lower, float)
        shell += float(np.prod(size + 4.0 * h_max) - np.prod(size))
    return int(np.ceil(CAPACITY_MARGIN * shell / d**dim)) + 1


def inside_any(position, obstacles, xp=jnp):
    """(N,) bool: inside some obstacle (a fault). ``xp=np``: on numpy arrays (the set-up's fill)."""
    out = xp.zeros(position.shape[:1], bool)
    for ob in obstacles:
        lo, hi = (xp.asarray(v, position.dtype) for v in (ob.lower, ob.upper))
        out = out | xp.all((position > lo) & (position < hi), -1)
    return out


def near_any(position, obstacles, h):
    """(N,) bool: within 2h of some obstacle along every axis (or inside it)."""
    out = jnp.zeros(position.shape[:1], bool)
    for ob in obstacles:
        lo, hi = (jnp.asarray(v, position.dtype) for v in (ob.lower, ob.upper))
        out = out | jnp.all((position > lo - 2.0 * h) & (position < hi + 2.0 * h), -1)
    return out


def contact_velocity(position, velocity, obstacles, *, l_contact, dt):
    """The drift velocity (N, D) with no penetration of the obstacles' faces: in front of a
    face and within its extent (widened by ``l_contact``, so that the faces of a convex
    edge guard it together, as for :func:`jaxsph.wall_blocks.contact_velocity`), a
    particle may approach the face only as far as ``l_contact`` (m) within the next drift
    of ``dt`` (s). Only the normal component is limited."""
    for ob in obstacles:
        lo, hi = (np.asarray(v, float) for v in (ob.lower, ob.upper))
        for k, _, normal, offset in ob.faces():
            n = jnp.asarray(normal, position.dtype)
            l = smallmat.matmul(position, n) - offset
            extent = jnp.ones(position.shape[:1], bool)
            for j in range(ob.dim):
                if j != k:
                    extent = extent & (position[:, j] > lo[j] - l_contact) & (position[:, j] < hi[j] + l_contact)
            dv = jnp.where(extent & (l >= 0), approach_limit(smallmat.matmul(velocity, n), l, l_contact, dt), 0.0)
            velocity = velocity + dv[:, None] * n[None, :]
    return velocity


def datum(points, obstacles, bed_z):
    """What depth at horizontal ``points`` (M, D-1) is measured from: (the elevation (M,) m,
    a label per point). Over an obstacle's plan the kernel sum counts the water above its
    top, so the depth there is measured from the top (the highest obstacle's, where
    several stand under a point); elsewhere from the bed at ``bed_z`` (M,)."""
    z = np.asarray(bed_z, float).reshape(-1)
    return Obstacles(tuple(obstacles)).datum(points, z, ["bed"] * len(z))


@dataclasses.dataclass(frozen=True)
class Obstacles:
    """The case's obstacles (:class:`Obstacle`'s, ``[[obstacles]]``) as a set of solids
    (:class:`jaxsph.physics.solids.Solids`). capacity: the particles within 2h of them their
    terms are evaluated for (:func:`capacity`; None: every particle)."""

    obstacles: tuple
    capacity: int | None = None

    RAISES_DATUM = True  # over an obstacle the depth is its water's, above its top (:func:`datum`)

    @classmethod
    def from_case(cls, case, channel, dim: int) -> "Obstacles":
        """The case's [[obstacles]] (validated by the case: :mod:`jaxsph.io.cases`)."""
        axes = ["x", "y", "z"] if dim == 3 else ["x", "z"]
        return cls(tuple(Obstacle(lower=tuple(float(ob[a][0]) for a in axes),
                                  upper=tuple(float(ob[a][1]) for a in axes),
                                  friction=1.0 if ob["friction"] else 0.0, name=ob["name"])
                         for ob in case.obstacles))

    def __bool__(self) -> bool:
        return bool(self.obstacles)

    def sized(self, *, d, h_max, lower, upper, height) -> "Obstacles":
        return dataclasses.replace(self, capacity=capacity(self.obstacles, d, h_max, len(lower)))

    def inside(self, position, xp=jnp):
        return inside_any(position, self.obstacles, xp)

    def near(self, position, h):
        return near_any(position, self.obstacles, h)

    def reach(self, position, h):
        return near_any(position, self.obstacles, h)

    def terms(self, position, l, normals, h, dim: int):
        """The obstacles' gradient and faces; an obstacle lies inside the domain, apart from the
        plane walls' half-spaces and the blocks, so its volume adds to theirs with no corner term."""
        og = geometry(position, self.obstacles, h, dim)
        return og.extra_gradient, (og.face_distance, og.face_weight, og.face_integrals)

    def face_normals(self) -> np.ndarray:
        return face_planes(self.obstacles)[0]

    def face_friction(self) -> np.ndarray:
        return face_planes(self.obstacles)[2]

    def contact_velocity(self, position, velocity, *, l_contact, dt):
        return contact_velocity(position, velocity, self.obstacles, l_contact=l_contact, dt=dt)

    def plan_fraction(self, omega, points, normals, offsets, h, d):
        return omega  # the depth over an obstacle is measured from its top (:meth:`datum`)

    def datum(self, points, z, labels):
        z = np.asarray(z, float).reshape(-1).copy()
        labels = list(labels)
        pts = np.asarray(points, float)
        obstacles = self.obstacles
        dims = len(obstacles[0].lower) - 1 if obstacles else (pts.shape[-1] if pts.ndim == 2 else 1)
        pts = pts.reshape(len(z), dims)  # (0, D-1) where there are no gauges
        for k, ob in enumerate(obstacles):
            over = np.all((pts > np.asarray(ob.lower[:-1])) & (pts < np.asarray(ob.upper[:-1])), -1)
            for m in np.nonzero(over & (ob.upper[-1] > z))[0]:
                z[m] = ob.upper[-1]
                labels[m] = f"top of obstacle {ob.name or k}"
        return z, labels


__all__ = ["Obstacle", "ObstacleGeometry", "Obstacles", "box_volume", "box_volumes", "capacity", "contact_velocity", "datum",
           "face_planes", "geometry", "inside_any", "near_any", "octant_table", "octant_volume"]
