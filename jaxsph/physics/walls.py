"""Non-discrete walls: analytic planes whose effect is the SPH sum over the continuum
behind them (Tis Isat, paper section 1.1 and its ref. [9]).

A plane wall is ``n . r = c`` with the unit normal ``n`` pointing into the fluid;
a particle at distance ``l = n . r_i - c`` (> 0 in the fluid) has the part of its
kernel support with ``zeta < -l`` (zeta along n, measured from the particle) cut
off by the wall. Treating that region as a fluid continuum at the particle's
density turns every particle-particle sum of Eqs. (4)-(5) into an integral over a
half-space, i.e. a function of l/h alone (derivation in docs/physics.md):

    Gamma(l) = int_{zeta<-l} W ds                  (cut-off kernel volume, -)
    Sigma(l) = int_{zeta=-l} W dA  = -dGamma/dl    (kernel on the plane, 1/m)
    beta1(l)  = -int_{zeta<-l} W'(r)/r |zeta| ds             (1/m)
    gamma1(l) = -int_{zeta<-l} W'(r)/r |zeta| zeta^2/r^2 ds  (1/m)

Wall terms, for each wall within 2h of particle i:

    pressure    a_i += 2 p_i/rho_i Sigma n  -  (g.n) (Gamma + l Sigma) n
    continuity  drho_i/dt += -2 rho_i Sigma (v_i . n)
    friction    a_i += -kappa nu_w / l [ beta1 v_i + (gamma1 v_n n + gamma1_t v_t) / 3 ]

with gamma1_t = (beta1 - gamma1)/(D - 1), nu_w = nu_laminar + nu_b and nu_b from
Eq. (9); the eddy part's wall gap l_b (in nu_b and in the operator's 1/l) is at least d/2,
a particle's own half-size (:func:`friction_rate`). For pressure and continuity the
continuum behind the wall is the mirror image of the particle (pressure p_i continued along n with rho g.n, normal
velocity reflected): then the wall does no net work on the fluid (the factor 2
of the continuity term; with a factor 1 the measured closed-box runs gained
energy and blew up). The friction term is Eq. (4)'s viscous pair term integrated
over the wall continuum with the velocity continued linearly through zero at
the wall (v_w = -v_i delta/l at depth delta behind it: no slip), so it is
consistent with the particle-particle terms; a continuum simply at rest was
measured to let the Poiseuille flow slip by 7 %.
Corners are the sum of the planes involved (exact only for planes meeting at a
right angle with both cut-offs not overlapping, i.e. further than 2h from the
corner line along either plane; documented limitation).

The four dimensionless functions of lambda = l/h and the corner volumes are
:mod:`jaxsph.plane_integrals` (shared with the blocks of :mod:`jaxsph.wall_blocks`).
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..models import collective
from . import smallmat, solids as solids_mod
from .plane_integrals import ORTHOGONAL_TOL, WallIntegrals, approach_limit, corner_volume_gradient, wall_integrals

L_MIN_FRACTION = 0.1  # the laminar wall term uses l >= 0.1 d: it is singular at l -> 0
EDDY_GAP_FRACTION = 0.5  # Eq. (9)'s eddy friction uses l_b >= d/2: a particle's own half-size (docs/physics.md)


def friction_rate(l, speed, *, d, bvis, nu_laminar):
    """nu_w / l (m/s) of the wall friction term: the laminar part at the distance l (floored
    at 0.1 d) and Eq. (9)'s eddy part, nu_b / l_b = bvis d^2 |v| / l_b^2, at l_b = max(l, d/2).

    Why d/2 for the eddy part: a particle stands for the water within d/2 of its centre, so the
    shear across its wall gap that Eq. (9) estimates (|v| / l_b, in nu_b and again in the
    viscous operator) is at most |v| / (d/2); the lattice law (jaxsph.friction) puts the
    first layer there. Particles of a film thinner than d settle closer to the bed (to the
    contact distance 0.1 d, jaxsph.walls.contact_velocity): with l_b = l their friction grew
    like 1/l^2, up to 36 times the first layer's, and a coarse lattice's front lagged.
    l: (...) distances (m); speed: broadcastable to l (m/s).
    """
    l_lam = jnp.maximum(l, L_MIN_FRACTION * d)
    l_b = jnp.maximum(l, EDDY_GAP_FRACTION * d)
    return nu_laminar / l_lam + bvis * d**2 * speed / l_b**2


class Walls(NamedTuple):
    """The plane walls (a pytree) and the solids among them.

    normals: (W, D) unit normals pointing into the fluid.
    offsets: (W,) c in ``n . r = c`` (m).
    friction: (W,) 1.0 where the wall has Eq. (9) friction, 0.0 for a frictionless wall.
    solids: static sets of solids, one per type present (:class:`jaxsph.physics.solids.Solids`:
    the blocks of a stepped channel or a profiled bed, obstacles in the flow), in
    :data:`jaxsph.physics.solids.TYPES`' order; their faces follow it.
    """

    normals: jnp.ndarray
    offsets: jnp.ndarray
    friction: jnp.ndarray
    solids: tuple = ()

    @property
    def count(self) -> int:
        return int(self.offsets.shape[0])

    def members(self, kind) -> tuple:
        """The solid set of type ``kind`` (e.g. :class:`jaxsph.physics.wall_blocks.Blocks`),
        empty where the walls have none."""
        return solids_mod.member_of(self.solids, kind)


def plane_wall(point, normal, friction: bool = True):
    """One plane through ``point`` with (not necessarily unit) ``normal`` into the fluid."""
    n = np.asarray(normal, dtype=float)
    norm = np.linalg.norm(n)
    if not np.isfinite(norm) or norm == 0.0:
        raise ValueError(f"wall normal must be a non-zero vector, got {list(normal)}")
    n = n / norm
    return n, float(np.dot(n, np.asarray(point, dtype=float))), 1.0 if friction else 0.0


def make_walls(planes, dim: int, dtype=jnp.float32, solids=()) -> Walls:
    """Stack ``plane_wall`` tuples into a :class:`Walls` pytree, with the ``solids``
    (:class:`jaxsph.physics.solids.Solids` sets; empty ones are left out): they stand among
    the planes (a channel's blocks need their caps among ``planes``, obstacles the domain's
    walls around them)."""
    solids = solids_mod.solid_sets(*solids)
    if solids and not planes:
        raise ValueError("solids (blocks, obstacles) need the domain's plane walls among the walls")
    if any(len(n) != dim for s in solids for n in s.face_normals()):
        raise ValueError(f"solids must have {dim} coordinates")
    if not planes:
        return Walls(jnp.zeros((0, dim), dtype), jnp.zeros((0,), dtype), jnp.zeros((0,), dtype))
    normals = np.stack([p[0] for p in planes])
    if normals.shape[1] != dim:
        raise ValueError(f"wall normals must have {dim} components, got {normals.shape[1]}")
    return Walls(
        jnp.asarray(normals, dtype),
        jnp.asarray([p[1] for p in planes], dtype),
        jnp.asarray([p[2] for p in planes], dtype),
        solids,
    )


def safe_norm(v, eps):
    """|v| along the last axis with a finite derivative at v = 0."""
    return jnp.sqrt(jnp.sum(v * v, -1) + eps * eps)


def wall_distances(position, walls: Walls):
    """(N, W) signed distances l = n . r - c (m); negative behind a wall."""
    return smallmat.matmul(position, walls.normals.T) - walls.offsets


class WallGeometry(NamedTuple):
    """Distances (N, W) of every particle to every wall, the wall integrals there,
    and corner_gradient (N, D): grad_i of the kernel volume behind both walls of
    every right-angle corner, which the sum over planes would count twice, minus
    grad_i of the blocks' and obstacles' volume. faces: the blocks' and obstacles'
    faces, None without either: (normals (F, D) numpy, distance (N, F), weight (N, F),
    integrals (N, F), friction (F,) numpy)."""

    distance: jnp.ndarray
    integrals: WallIntegrals
    corner_gradient: jnp.ndarray
    faces: tuple | None = None


def behind_wall(position, walls: Walls):
    """(N,) bool: behind a plane wall or inside a solid (a fault)."""
    out = jnp.any(wall_distances(position, walls) < 0, -1)
    for solids in walls.solids:
        out = out | solids.inside(position)
    return out


def _near_solids(position, walls: Walls, h):
    """(N,) bool: within 2h of a solid's face."""
    near = jnp.zeros(position.shape[:1], bool)
    for solids in walls.solids:
        near = near | solids.near(position, h)
    return near


def _near_only(terms, arrays, near, capacity: int, batch_axis, h):
    """``terms(*arrays)`` -> (extra gradient (N, D), (face distance, weight, integrals)),
    evaluated only for the ``near`` (N,) particles, compacted into ``capacity`` (static)
    slots and scattered back (far: zero, distance 4h); the full evaluation where more are
    near (``lax.cond``; in a batch, where a member's are)."""
    n = arrays[0].shape[0]

    def compact(_):
        (sel,) = jnp.nonzero(near, size=capacity, fill_value=n)
        idx = jnp.minimum(sel, n - 1)
        put = lambda a, fill=0.0: jnp.full((n,) + a.shape[1:], fill, a.dtype).at[sel].set(a, mode="drop")
        grad, (fl, fw, fi) = terms(*(a[idx] for a in arrays))
        return put(grad), (put(fl, 4.0 * h), put(fw), WallIntegrals(*(put(a) for a in fi)))

    over = collective.any_member(jnp.sum(near.astype(jnp.int32)) > capacity, batch_axis)
    return jax.lax.cond(over, lambda _: terms(*arrays), compact, None)


def _solid_terms(position, l, walls: Walls, h, dim: int, batch_axis=None):
    """The extra gradient (N, D) of the solids and their faces' (distance, weight, integrals),
    the sets' faces in the walls' order. Each set's terms are evaluated only for the particles
    within its reach when its ``capacity`` (static) holds them (:func:`_near_only`; beyond
    reach every term is zero or weighted by omega = 0): in a shallow channel every particle
    is near the bed and so in the near-wall buffer, while only those beside a step or an
    obstacle need its tables."""
    parts, grad = [], jnp.zeros_like(position)
    for solids in walls.solids:
        terms = lambda x, l_, s=solids: s.terms(x, l_, walls.normals, h, dim)
        if solids.capacity is None or solids.capacity >= position.shape[0]:
            g, faces = terms(position, l)
        else:
            g, faces = _near_only(terms, (position, l), solids.reach(position, h), solids.capacity, batch_axis, h)
        grad, parts = grad + g, parts + [faces]
    if len(parts) == 1:
        return grad, parts[0]
    join = lambda *a: jnp.concatenate(a, -1)
    return grad, (join(*(p[0] for p in parts)), join(*(p[1] for p in parts)),
                  WallIntegrals(*(join(*f) for f in zip(*(p[2] for p in parts)))))


def _tabulated(l, walls: Walls, h, dim: int):
    """Wall integrals and corner gradient of particles at distances ``l`` (K, W)."""
    grad = jnp.zeros(l.shape[:1] + (dim,), l.dtype)
    pairs = corner_pairs(walls)
    if pairs:
        # all corners in one evaluation (N, P): one set of table gathers in the traced graph,
        # not one per corner (8 in a 3-D box), which was most of the step's trace and compile time
        ia, ib = (np.array(v) for v in zip(*pairs))
        dq_a, dq_b = corner_volume_gradient(l[:, ia], l[:, ib], h, dim)
        grad = grad + smallmat.matmul(dq_a, walls.normals[ia]) + smallmat.matmul(dq_b, walls.normals[ib])
    return wall_integrals(l, h, dim), grad


def near_wall_count(position, walls: Walls, h) -> jnp.ndarray:
    """Number of particles closer than the kernel support 2h to some wall."""
    if walls.count == 0:
        return jnp.zeros((), jnp.int32)
    near = jnp.any(wall_distances(position, walls) < 2.0 * h, -1)
    if walls.solids:
        near = near | _near_solids(position, walls, h)
    return jnp.sum(near.astype(jnp.int32))


def wall_geometry(position, walls: Walls, h, dim: int, capacity: int | None = None,
                  batch_axis: str | None = None) -> WallGeometry:
    """Distances, wall integrals and corner gradients of every particle (N, ...).

    The table lookups (all gathers; ~300 per particle with four walls and their
    corners) are the costly part, and they are zero beyond 2h of every wall, where
    most particles are. With ``capacity`` (static) they are evaluated only for the
    particles within 2h of some wall, compacted into a buffer of that size and
    scattered back; the result is the full evaluation's to round-off (the same
    arithmetic, fused differently), and exactly zero beyond 2h as there. When more
    particles than ``capacity`` are near walls, the step falls back to the full
    evaluation (``lax.cond``): slower, never wrong. In a batch of members (``batch_axis``,
    :mod:`jaxsph.batch`) the whole batch falls back when one member's buffer is too small,
    so that the branch stays a branch under ``vmap``. Each set of solids evaluates its
    terms for the particles within its reach in the same way, in a buffer of its own
    ``capacity`` (:class:`jaxsph.physics.solids.Solids`).
    """
    l = wall_distances(position, walls)
    n = position.shape[0]

    def full(_):
        if not walls.solids:
            return _tabulated(l, walls, h, dim)
        wi, grad = _tabulated(l, walls, h, dim)  # blocks and obstacles: their faces too
        extra, (fl, fw, fi) = _solid_terms(position, l, walls, h, dim, batch_axis)
        return wi, grad + extra, (fl, fw, fi)
    if capacity is None or capacity >= n or walls.count == 0:
        out = full(None)
        return WallGeometry(l, out[0], out[1], _faces(walls, *out[2:]))

    near = jnp.any(l < 2.0 * h, -1)
    if walls.solids:
        near = near | _near_solids(position, walls, h)

    def compact(_):
        (sel,) = jnp.nonzero(near, size=capacity, fill_value=n)
        idx = jnp.minimum(sel, n - 1)
        put = lambda a: jnp.zeros((n,) + a.shape[1:], a.dtype).at[sel].set(a, mode="drop")
        wi_c, grad_c = _tabulated(l[idx], walls, h, dim)
        if not walls.solids:
            return WallIntegrals(*(put(a) for a in wi_c)), put(grad_c)
        extra, (fl, fw, fi) = _solid_terms(position[idx], l[idx], walls, h, dim, batch_axis)
        # a far particle's face distances are set large (no face within 2h), weights 0
        fl = jnp.full((n,) + fl.shape[1:], 4.0 * h, fl.dtype).at[sel].set(fl, mode="drop")
        return (WallIntegrals(*(put(a) for a in wi_c)), put(grad_c + extra),
                (fl, put(fw), WallIntegrals(*(put(a) for a in fi))))

    over = collective.any_member(jnp.sum(near.astype(jnp.int32)) > capacity, batch_axis)
    out = jax.lax.cond(over, full, compact, None)
    return WallGeometry(l, out[0], out[1], _faces(walls, *out[2:]))


def _faces(walls: Walls, faces=None):
    """The WallGeometry.faces tuple: the static face normals with the computed arrays
    and the static friction factors (the sets' faces in order, as :func:`_solid_terms`)."""
    if faces is None:
        return None
    normals = np.concatenate([s.face_normals() for s in walls.solids])
    friction = np.concatenate([s.face_friction() for s in walls.solids])
    return (normals,) + tuple(faces) + (friction,)


def wall_density_rate(geom: WallGeometry, velocity, rho, walls: Walls):
    """Wall term of Eq. (5): drho_i/dt = rho_i v_i . grad Gamma_walls  (N,),
    with Gamma_walls = sum of planes minus the right-angle corner overlaps."""
    if walls.count == 0:
        return jnp.zeros_like(rho)
    planes = -jnp.sum(geom.integrals.plane * smallmat.matmul(velocity, walls.normals.T), -1)
    return 2.0 * rho * (planes - jnp.sum(velocity * geom.corner_gradient, -1))


def tangential_factor(beta, gamma, dim: int):
    """beta + gamma_t / 3 with gamma_t = (beta - gamma) / (D - 1): what multiplies a velocity
    parallel to a wall in the friction term (module docstring); also the 1-D friction law's
    F(l) (jaxsph.friction)."""
    return beta + (beta - gamma) / (3.0 * (dim - 1))


def wall_acceleration(geom: WallGeometry, velocity, rho, p, walls: Walls, *, d, dim, gravity,
                      bvis, nu_laminar, kappa, velocity_eps):
    """Wall terms of Eq. (4) (N, D): pressure with hydrostatic continuation, and friction.

    gravity: (D,) the hydrostatic gravity g (m/s^2) used for the pressure continuation.
    kappa: the viscous operator constant of Eq. (4) (see :mod:`jaxsph.forces`).
    """
    if walls.count == 0:
        return jnp.zeros_like(velocity)
    l, wi = geom.distance, geom.integrals
    n = walls.normals  # (W, D)
    g_n = smallmat.matmul(n, gravity)  # (W,)
    # p_w(s) = p_i + rho_i (g.n)(n.s): only the normal part of g continues the pressure.
    # A wall pushes, never pulls: under tension (p < 0, a particle receding from a wall
    # or past a convex step edge) water separates from a wall rather than being held;
    # with p itself, front particles passing the edge of a 3-D expansion were measured to
    # be sucked through the bed (data/cases/expansion-coupled.toml, bvis = 0).
    p_w = jnp.maximum(p, 0.0)
    coef_n = (2.0 * p_w / rho)[:, None] * wi.plane - (wi.volume + l * wi.plane) * g_n  # (N, W)
    accel = smallmat.matmul(coef_n, n) + (2.0 * p_w / rho)[:, None] * geom.corner_gradient
    # Friction: Eq. (4)'s viscous term over the wall continuum, nu_b from Eq. (9).
    v_n = smallmat.matmul(velocity, n.T)  # (N, W)
    speed = safe_norm(velocity, velocity_eps)[:, None]
    rate = friction_rate(l, speed, d=d, bvis=bvis, nu_laminar=nu_laminar) * walls.friction  # nu_w / l_b
    beta, gamma = wi.beta1, wi.gamma1
    gamma_t = (beta - gamma) / (dim - 1)
    c_v = jnp.sum(rate * tangential_factor(beta, gamma, dim), -1)  # multiplies v
    c_n = rate * (gamma - gamma_t) / 3.0 * v_n  # extra along n
    accel = accel - kappa * (c_v[:, None] * velocity + smallmat.matmul(c_n, n))
    if geom.faces is not None:  # the blocks' and obstacles' faces: as a plane's terms, weighted by omega
        fn, fl, fw, fi, ff = geom.faces
        # the hydrostatic continuation behind the faces that are not vertical (an obstacle's
        # top and bottom; static selection: a vertical face's g . n is 0)
        flat = np.nonzero(np.abs(np.asarray(fn)[:, -1]) > 0.0)[0]
        fn = jnp.asarray(fn, velocity.dtype)
        if flat.size:
            g_fn = smallmat.matmul(fn[flat], gravity)  # (F',)
            cont = fw[:, flat] * (fi.volume[:, flat] + jnp.maximum(fl[:, flat], 0.0) * fi.plane[:, flat]) * g_fn
            accel = accel - smallmat.matmul(cont, fn[flat])
        rate = friction_rate(fl, speed, d=d, bvis=bvis, nu_laminar=nu_laminar) * fw * jnp.asarray(ff, velocity.dtype)
        beta, gamma = fi.beta1, fi.gamma1
        gamma_t = (beta - gamma) / (dim - 1)
        c_v = jnp.sum(rate * tangential_factor(beta, gamma, dim), -1)
        c_n = rate * (gamma - gamma_t) / 3.0 * smallmat.matmul(velocity, fn.T)
        accel = accel - kappa * (c_v[:, None] * velocity + smallmat.matmul(c_n, fn))
    return accel


CONTACT_FRACTION = 0.1  # particles stop approaching a plane wall at l = 0.1 d (the friction floor)


def contact_velocity(position, velocity, walls: Walls, *, l_contact, dt):
    """The drift velocity (N, D) with the no-penetration condition v . n = 0 enforced
    at contact: a particle may approach a plane wall only as far as ``l_contact`` (m)
    within the next drift of ``dt`` (s); one already closer stops approaching, it is
    not pushed out.

    Why: the continuum's push is proportional to max(p, 0) and a film thinner than d
    (water spreading below an expansion) has p ~ 0; its particles settle onto the
    bed at cm/s, their wall continuity term cancelled by the film's own spreading,
    and would cross it (docs/physics.md, walls, "Contact"). Resolved flow keeps its
    particles about d/2 from a wall, far outside l_contact = 0.1 d, where this is
    the identity. Only the normal component is limited; the tangential velocity and
    friction are untouched, and the removed normal momentum is the wall's impulse.
    """
    if walls.count == 0:
        return velocity
    l = wall_distances(position, walls)  # (N, W)
    dv = approach_limit(smallmat.matmul(velocity, walls.normals.T), l, l_contact, dt)
    velocity = velocity + smallmat.matmul(dv, walls.normals)
    for solids in walls.solids:  # their faces, within each face's extent
        velocity = solids.contact_velocity(position, velocity, l_contact=l_contact, dt=dt)
    return velocity


MAX_TANGENTIAL_FRACTION = 0.45


def tangential_wall_support(accel_pressure, geom: WallGeometry, walls: Walls):
    """Pressure acceleration from the fluid sum with its wall-tangential part restored.

    Along a wall the pressure varies (hydrostatically along a vertical wall), and
    the continuum behind the wall carries that variation: for a linear pressure
    field its share of the tangential pressure force is Gamma(l) (the cut-off
    kernel volume), the fluid sum carries 1 - Gamma(l). Dividing the tangential
    part by 1 - Gamma(l) is the wall integral of a pressure continued with the
    fluid's own tangential gradient; unlike a hydrostatic continuation it vanishes
    at a free surface, where there is no fluid to continue. Applied wall by wall
    (exact for orthogonal corners); Gamma is capped at 0.45 for l -> 0.
    """
    if walls.count == 0:
        return accel_pressure
    frac = jnp.minimum(geom.integrals.volume, MAX_TANGENTIAL_FRACTION)
    normals = [walls.normals[k] for k in range(walls.count)]
    if geom.faces is not None:
        fn, _, fw, fi, _ = geom.faces
        frac = jnp.concatenate([frac, jnp.minimum(fw * fi.volume, MAX_TANGENTIAL_FRACTION)], -1)
        normals += [jnp.asarray(v, accel_pressure.dtype) for v in fn]
    scale = frac / (1.0 - frac)  # (N, W [+ F])
    a = accel_pressure
    for k, n in enumerate(normals):
        a_n = smallmat.matmul(a, n)[:, None] * n
        a = a + scale[:, k:k + 1] * (a - a_n)
    return a


def side_wall_friction(velocity, *, h, d, bvis, nu_laminar, kappa3, velocity_eps):
    """Friction of the two side walls at +-d/2 on every particle of the 2-D
    width-averaged model (N, 2).

    The 2-D particle is a slab of width d between two walls at l_b = d/2: the
    same wall friction as in 3-D, with the 3-D kernel, for a velocity parallel to
    both walls. This is why bvis is smaller in the paper's 2-D runs.
    """
    l_b = 0.5 * d
    wi = wall_integrals(jnp.asarray(l_b, velocity.dtype), h, 3)
    speed = safe_norm(velocity, velocity_eps)
    rate = friction_rate(jnp.asarray(l_b, velocity.dtype), speed, d=d, bvis=bvis, nu_laminar=nu_laminar)
    return -2.0 * kappa3 * (rate * tangential_factor(wi.beta1, wi.gamma1, 3))[:, None] * velocity


# Corners of two orthogonal walls (|n1 . n2| < ORTHOGONAL_TOL): the quadrant behind both is
# counted once (plane_integrals.corner_volume).


def corner_pairs(walls: Walls) -> tuple:
    """Static tuple of (a, b) indices of wall pairs meeting at a right angle."""
    n = np.asarray(walls.normals)
    return tuple((a, b) for a in range(len(n)) for b in range(a + 1, len(n))
                 if abs(float(n[a] @ n[b])) < ORTHOGONAL_TOL)
