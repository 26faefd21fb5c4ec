"""Right-hand side of the SPH equations: momentum Eq. (4) and continuity Eq. (5).

Vector form of Eq. (4) used here (r_ij = r_i - r_j, e_ij = r_ij/|r_ij|,
v_ij = v_i - v_j, W'_ij = dW/dl at |r_ij|, grad_i W_ij = W'_ij e_ij):

    dv_i/dt = sum_j m_j [ -(p_i/rho_i^2 + p_j/rho_j^2) W'_ij e_ij
                          + kappa nu_ij / rho_ij  W'_ij/|r_ij| ( v_ij + (v_ij.e_ij) e_ij / 3 ) ]
              + walls + g

    drho_i/dt = sum_j m_j v_ij . e_ij W'_ij  + walls
                + delta h c_s sum_j 2 (rho_j - rho_i - rho^H_ji) (-|r_ij| W'_ij)/(r^2 + eta^2) m_j/rho_j

the last line the optional delta-SPH density diffusion (Molteni & Colagrossi
2009) with the hydrostatic correction rho^H_ji = rho0 g.(r_j - r_i)/c_s^2 of
Fourtakas et al. (2019).

with nu_ij = nu_laminar + nu_a (Eq. 8, nu_a = avis d^2 |v_ij| / l_a) and rho_ij the
mean density. The paper's "v'" is nu/rho_ij; the constant kappa makes the pair
operator converge to nu * laplacian(v) for divergence-free flow (a Taylor
expansion of the sum gives (1/2 + 1/(6(D+2))) laplacian(v), so kappa = 24/13 in
2-D and 15/8 in 3-D), i.e. nu is a true kinematic viscosity and the Poiseuille
test can check it. In Eq. (8) l_a = sqrt(|r_ij|^2 + (0.1 h)^2) keeps nu_a finite
for coincident particles; |v_ij| is a smooth norm so derivatives stay finite at
zero velocity.

Pairs come from an ordered sparse neighbour list (each pair once); the pair force
is added to i and subtracted from j, so linear momentum is conserved to round-off.
"""
from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..particles.state import Params, ParticleState
from . import eos, kernels, walls as walls_mod, width as width_mod


class PairRows(NamedTuple):
    """Pairs in rows: ``j[i, k]`` is the k-th partner listed for particle i (N, K), N for an
    empty slot; each pair once, in the row of one of its two particles
    (:class:`jaxsph.neighbors.CellListNeighbors` lists them so); ``spill`` (2, S): the
    pairs of rows longer than K, as a packed (i, j) list (N for an empty slot).

    Why rows: the i side of every pair quantity is then the particle's own value broadcast
    along the row and its sum a reduction along it, instead of a gather and a scatter-add
    per pair; half of the pair loop's memory traffic (benchmarks/RESULTS.md).
    Why a spill: a flowing set's longest row is 1.5-2x its mean, and a row width sized for
    it was mostly padding, computed like pairs.
    """

    j: jnp.ndarray
    spill: jnp.ndarray | None = None


def _pair_sets(pairs):
    """The layouts ``rates`` sums over: rows alone, rows and their spill list, or (2, M) pairs."""
    if isinstance(pairs, PairRows):
        if pairs.spill is not None and pairs.spill.shape[-1]:
            return [PairRows(pairs.j), pairs.spill]
        return [PairRows(pairs.j)]
    return [pairs]


class _PairAccess:
    """The i and j sides of the pair loop for either layout: (2, M) pairs or :class:`PairRows`."""

    def __init__(self, pairs, n: int, active):
        self.n = n
        if isinstance(pairs, PairRows):
            j = pairs.j
            ok = j < n
            self.j = jnp.where(ok, j, 0)
            self.valid = ok & active[:, None] & active[self.j]
            self.rows = True
        else:
            i, j = pairs[0], pairs[1]
            ok = (i < n) & (j < n)
            self.i, self.j = jnp.where(ok, i, 0), jnp.where(ok, j, 0)
            self.valid = ok & active[self.i] & active[self.j]
            self.rows = False

    def gi(self, a):
        return a[:, None] if self.rows else a[self.i]

    def gj(self, a):
        return a[self.j]

    def sums(self, to_i, to_j):
        """(N, C): per particle the sum of the columns ``to_i`` (C per-pair arrays) over
        the pairs where it is i, plus ``to_j`` over those where it is j.

        In rows the i side is one reduction along the row per column; the columns are
        stacked only for the j side's scatter-add. (A stack fused with the arithmetic
        that makes its columns evaluates that arithmetic once per column on XLA:CPU, the
        shared distance, kernel and viscosity six times: with the i side as a stack too,
        the momentum pass took twice as long, benchmarks/RESULTS.md.)
        """
        if self.rows:
            own = jnp.stack([jnp.sum(c, 1) for c in to_i], -1)
            other = jnp.stack([jnp.broadcast_to(c, self.j.shape) for c in to_j], -1).reshape(-1, len(to_j))
            return own + jax.ops.segment_sum(other, self.j.reshape(-1), self.n)
        # per column here too (no stack for the same reason): 12-20 % faster than two stacked scatters
        return jnp.stack([jax.ops.segment_sum(a, self.i, self.n) + jax.ops.segment_sum(b, self.j, self.n)
                          for a, b in zip(to_i, to_j)], -1)


class _PairGeometry:
    """What continuity and momentum share per pair of one pair set (r_ij, kernel, v_ij)."""

    def __init__(self, pa: _PairAccess, xc, vc, m, h, dim: int, periodic_box):
        self.pa = pa
        gi, gj = pa.gi, pa.gj
        self.dr = [_min_image(gi(xc[a]) - gj(xc[a]), a, periodic_box) for a in range(dim)]
        self.r2 = sum(c * c for c in self.dr)
        r = kernels.safe_distance(self.r2)
        inv_r = 1.0 / jnp.where(r > 0, r, 1.0)
        self.e = [c * inv_r for c in self.dr]
        dw = kernels.dkernel(r, h, dim)
        self.f = kernels.dkernel_over_r(r, h, dim)  # W'/r, finite at r = 0
        self.grad_w = [dw * c for c in self.e]
        self.vij = [gi(vc[a]) - gj(vc[a]) for a in range(dim)]
        self.m_i, self.m_j = gi(m), gj(m)


def viscous_kappa(dim: int) -> float:
    """kappa of the vector form of Eq. (4) for D = dim (see module docstring)."""
    return 1.0 / (0.5 + 1.0 / (6.0 * (dim + 2)))


@dataclasses.dataclass(frozen=True)
class Model:
    """Static description of one SPH model (hashable; closed over by jitted code).

    dim: 2 (x-z width-averaged plane) or 3.
    d: particle size (m).  rho0: reference density (kg/m^3).  gamma: Tait exponent.
    c_s: speed of sound (m/s).  gravity: (D,) m/s^2, balanced hydrostatically.
    body_force: (D,) m/s^2, an extra driving acceleration (e.g. Poiseuille).
    walls: the plane walls.  side_walls: 2-D only, Eq. (9) friction of the side
    walls on every particle: "width" (the width average over the section's width,
    :func:`jaxsph.width.side_wall_friction`), "slab" (walls at +-d/2, the paper's) or
    "off".  section: 2-D only, the section width b(x) (:class:`jaxsph.width.Section`);
    where ``section.dynamic``, masses are per metre of its reference width and b(x)
    enters continuity and momentum.  h_over_d_max: the largest h/d the neighbour
    list supports (calibration of h/d builds lists for its upper bound).
    wall_capacity: how many particles near walls the wall tables are evaluated
    for (see :func:`jaxsph.walls.wall_geometry`; None: all particles); each set of solids
    among the walls has its own (:class:`jaxsph.physics.solids.Solids`).
    outflow_x: an open downstream end (m): particles beyond it leave the run
    (become inactive; the driver counts their mass as outflow, never as a fault).
    batch_axis: the member axis's name where the model runs in a batch of members
    (:mod:`jaxsph.batch`): its per-step branches are then taken by the whole batch
    (:func:`jaxsph.collective.any_member`); None for a single run.
    """

    dim: int
    d: float
    rho0: float
    gamma: float
    c_s: float
    gravity: tuple
    body_force: tuple
    walls: walls_mod.Walls
    side_walls: width_mod.SideWalls | str = "off"  # a SideWalls after __post_init__
    section: width_mod.Section | None = None
    h_over_d_max: float = 1.0
    wall_capacity: int | None = None
    outflow_x: float | None = None
    velocity_eps: float = 1e-6  # m/s, regularises |v| in Eqs. (8)-(9)
    batch_axis: str | None = None

    def __post_init__(self):
        mode = width_mod.side_walls_mode(self.side_walls)
        if mode is width_mod.SideWalls.WIDTH and self.section is None:
            raise ValueError("side_walls = 'width' needs the section width (section)")
        object.__setattr__(self, "side_walls", mode)

    def _value(self) -> tuple:
        """What the model is, by value: its settings and its walls' arrays (as bytes), so that
        equal models -- two set-ups of one case -- hash and compare equal and share what is
        compiled and cached for them (the arrays are small and read once per model)."""
        key = self.__dict__.get("_value_key")
        if key is None:
            w = self.walls
            arrays = tuple((a.dtype.str, a.shape, a.tobytes()) for a in map(np.asarray, (w.normals, w.offsets,
                                                                                          w.friction)))
            key = (tuple(getattr(self, f.name) for f in dataclasses.fields(self) if f.name != "walls"),
                   arrays, w.solids)
            object.__setattr__(self, "_value_key", key)
        return key

    def __hash__(self):
        return hash(self._value())

    def __eq__(self, other):
        return self is other or (isinstance(other, Model) and self._value() == other._value())

    @property
    def cutoff(self) -> float:
        """Kernel support radius for the largest h/d (m)."""
        return kernels.SUPPORT * self.h_over_d_max * self.d


def _min_image(dr_a, axis: int, periodic_box):
    """One component of r_i - r_j with the minimum image along a periodic axis."""
    if periodic_box is None or periodic_box[axis] is None:
        return dr_a
    size = periodic_box[axis]
    return dr_a - size * jnp.round(dr_a / size)


def rates(state: ParticleState, pairs, params: Params, model: Model, density_step=0.0, *,
          periodic_box: tuple | None = None):
    """Density rate, updated density and acceleration, sharing one pass of pair geometry.

    Continuity is evaluated first with ``state.density``; the density used by the
    momentum equation is ``state.density + density_step * drho`` (``density_step`` =
    dt inside the step, so pressure and position are at the same time level, which
    keeps the kick-drift-kick scheme stable; 0 for a plain evaluation).

    pairs: (2, M) int array of (i, j) pairs, each once; entries equal to N are empty
    slots (jax-md's convention); or :class:`PairRows` (the cell builder's rows and their spill).
    periodic_box: per axis the period (m) or None, e.g.
    :func:`jaxsph.neighbors.periodic_box` (default: no periodic axis).
    Returns (accel (N, D), drho (N,), rho_new (N,)).

    Layout: every per-pair quantity is a 1-D array of length M, one per vector
    component. On XLA:CPU a gather of scalars fuses into the arithmetic, while a
    gather of (M, D) rows runs ~10x slower per pair (benchmarks/RESULTS.md), and the
    pair loop is all gathers.
    """
    dim, n = model.dim, state.capacity
    dtype = state.position.dtype
    h = params.h_over_d * model.d
    kappa = viscous_kappa(dim)
    x, v, m, act = state.position, state.velocity, state.mass, state.active
    dynamic = dim == 2 and width_mod.is_dynamic(model.section)
    beta = None
    if dynamic:
        # width-averaged model: the fluid sums take each particle's mass per metre of its
        # local width, m / beta(x) (docs/physics.md, "Width in the dynamics")
        beta = width_mod.ratio(model.section, x[:, 0])
        m = m / beta  # width.local_mass
    rho0_state = state.density
    xc = [x[:, a] for a in range(dim)]
    vc = [v[:, a] for a in range(dim)]
    sets = [_PairGeometry(_PairAccess(p, n, act), xc, vc, m, h, dim, periodic_box) for p in _pair_sets(pairs)]

    drho = _continuity(sets, rho0_state, v, x, params, model, h, beta)
    g = jnp.asarray(model.gravity, dtype)
    wgeom = walls_mod.wall_geometry(x, model.walls, h, dim, model.wall_capacity, batch_axis=model.batch_axis)
    drho = jnp.where(act, drho + walls_mod.wall_density_rate(wgeom, v, rho0_state, model.walls), 0.0)
    rho = _momentum_density(rho0_state, drho, density_step, wgeom, act, model)
    p = eos.pressure(rho, model.rho0, model.c_s, model.gamma)
    accel = _pair_momentum(sets, rho, p, m, wgeom, params, model, h, kappa)
    accel = _boundary_accelerations(accel, wgeom, x, v, rho, p, g, params, model, h, kappa)
    accel = accel + g + jnp.asarray(model.body_force, dtype)
    accel = jnp.where(act[:, None], accel, 0.0)
    return accel, drho, rho


def _continuity(sets, rho, v, x, params: Params, model: Model, h, beta):
    """The fluid's density rate (N,): Eq. (5) over the pairs, the delta-SPH diffusion
    (Molteni & Colagrossi 2009) and, where the section width enters the dynamics (``beta``
    not None), its stretching. The walls' part is added by the caller."""
    dim = model.dim
    eta2 = (0.1 * h) ** 2
    drho = 0.0
    for g_ in sets:
        gi, gj = g_.pa.gi, g_.pa.gj
        rho_i, rho_j = gi(rho), gj(rho)
        div = sum(g_.vij[a] * g_.grad_w[a] for a in range(dim))
        # Hydrostatic part of rho_j - rho_i removed (Fourtakas et al. 2019), else the
        # diffusion drains the hydrostatic density gradient of a resting column.
        rho_h = -model.rho0 * sum(g_.dr[a] * model.gravity[a] for a in range(dim)) / model.c_s**2
        diff = params.delta * h * model.c_s * 2.0 * (rho_j - rho_i - rho_h) * (-g_.f * g_.r2) / (g_.r2 + eta2)
        to_i = jnp.where(g_.pa.valid, g_.m_j * div + diff * g_.m_j / rho_j, 0.0)
        to_j = jnp.where(g_.pa.valid, g_.m_i * div - diff * g_.m_i / rho_i, 0.0)
        drho = drho + g_.pa.sums([to_i], [to_j])[:, 0]
    if beta is not None:  # the section's stretching: d(rho b)/dt = -rho b div v
        drho = drho - rho * v[:, 0] * width_mod.ratio_slope(model.section, x[:, 0]) / beta
    return drho


def _momentum_density(rho0_state, drho, density_step, wgeom, act, model: Model):
    """The density the momentum equation uses (N,): advanced by ``density_step`` (the
    step's dt, so that pressure and position are at the same time level), and at least
    rho0 for a particle held at a wall's contact (a film thinner than d: no tension there,
    its spreading would otherwise drive its density far below rho0)."""
    rho = rho0_state + density_step * drho
    if model.walls.count:
        contact = jnp.min(wgeom.distance, -1) < 1.5 * walls_mod.CONTACT_FRACTION * model.d
        rho = jnp.where(contact & act, jnp.maximum(rho, model.rho0), rho)
    return rho


def _pair_momentum(sets, rho, p, m, wgeom, params: Params, model: Model, h, kappa):
    """The pairs' acceleration (N, D), Eq. (4): pressure and eddy viscosity (Eq. 8) of one
    antisymmetric pair vector; along walls only the pressure-difference part is restored
    (the truncation part is what the walls' normal terms balance)."""
    dim = model.dim
    eta2 = (0.1 * h) ** 2
    p_over = p / rho**2
    force = 0.0
    for g_ in sets:
        gi, gj = g_.pa.gi, g_.pa.gj
        rho_i, rho_j = gi(rho), gj(rho)
        press = -(gi(p_over) + gj(p_over))
        speed = jnp.sqrt(sum(c * c for c in g_.vij) + model.velocity_eps**2)  # walls.safe_norm, per component
        l_a = jnp.sqrt(g_.r2 + eta2)
        nu = params.nu_laminar + params.avis * model.d**2 * speed / l_a  # Eq. (8)
        rho_bar = 0.5 * (rho_i + rho_j)
        ve3 = sum(g_.vij[a] * g_.e[a] for a in range(dim)) / 3.0
        vis_scale = kappa * nu / rho_bar * g_.f
        mm = jnp.where(g_.pa.valid, g_.m_i * g_.m_j, 0.0)
        cols = [mm * press * g_.grad_w[a] for a in range(dim)]
        cols += [mm * vis_scale * (g_.vij[a] + ve3 * g_.e[a]) for a in range(dim)]
        if model.walls.count:
            cols += [mm * g_.grad_w[a] for a in range(dim)]  # sum_j m_j grad W: the kernel truncation at walls
        force = force + g_.pa.sums(cols, [-c for c in cols])
    # a massless slot (a coupling node above the water) feels nothing, rather than 0/0
    force = force / jnp.where(m > 0, m, 1.0)[:, None]
    accel_p = force[:, :dim]
    if model.walls.count:
        # Only the pressure-difference part is restored along walls; the truncation
        # part -2 p_i/rho_i^2 sum_j m_j grad W is what the walls' normal terms balance.
        trunc = -2.0 * p_over[:, None] * force[:, 2 * dim:]
        accel_p = trunc + walls_mod.tangential_wall_support(accel_p - trunc, wgeom, model.walls)
    return accel_p + force[:, dim:2 * dim]


def _boundary_accelerations(accel, wgeom, x, v, rho, p, g, params: Params, model: Model, h, kappa):
    """``accel`` plus the non-discrete walls' terms (pressure and Eq. 9 friction) and, in
    the 2-D model, the side walls' friction (:func:`jaxsph.width.side_wall_friction`)."""
    dim = model.dim
    wa = walls_mod.wall_acceleration(
        wgeom, v, rho, p, model.walls, d=model.d, dim=dim, gravity=g,
        bvis=params.bvis, nu_laminar=params.nu_laminar, kappa=kappa,
        velocity_eps=model.velocity_eps)
    accel = accel + wa
    if model.side_walls is not width_mod.SideWalls.OFF and dim == 2:
        b = width_mod.width(model.section, x[:, 0]) if model.side_walls is width_mod.SideWalls.WIDTH else None
        accel = accel + width_mod.side_wall_friction(
            v, b, mode=model.side_walls, h=h, d=model.d, h_over_d_max=model.h_over_d_max, bvis=params.bvis,
            nu_laminar=params.nu_laminar, kappa3=viscous_kappa(3), velocity_eps=model.velocity_eps)
    return accel
