"""From a case to a run's :class:`Setup`: the model (walls, section width, buffers), the
domain, the neighbour builder, the time step and output schedule, the initial particles."""
from __future__ import annotations

import dataclasses
import warnings
from typing import Callable

import jax.numpy as jnp
import numpy as np

from ..io import cases as cases_mod
from ..loop import driver, memory, precision
from ..particles import lattice, neighbors as nb_mod
from ..particles.state import Params, ParticleState, check_params
from ..physics import eos, forces, integrator, kernels, solids as solids_mod, walls as walls_mod, width as width_mod
from ..physics.coefficients import COEFFICIENTS


def params_from_case(case: cases_mod.Case) -> Params:
    """The case's coefficients (its ``[physics]`` values of :data:`jaxsph.coefficients.COEFFICIENTS`)."""
    return Params(**{name: case.physics[name] for name in COEFFICIENTS})


@dataclasses.dataclass
class Setup:
    """Everything static about a run, built from a case (see :func:`setup`)."""

    case: cases_mod.Case
    params: Params
    model: forces.Model
    domain: nb_mod.Domain
    builder: object
    dt: float
    output_every: int
    n_outputs: int
    initial: ParticleState
    profile_x: np.ndarray
    gauge_names: list
    gauge_xy: np.ndarray
    dtype: object
    section_x: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0))
    section_y: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0))
    section_inside: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, 0), bool))

    @property
    def n_steps(self) -> int:
        return self.output_every * self.n_outputs


def _domain_walls(case, dim, chan=None):
    dom = case.domain
    axes = ["x", "y", "z"] if dim == 3 else ["x", "z"]
    planes = []
    for face in dom["walls"]:
        ax, side = face.split("_")
        a = axes.index(ax)
        point = [0.0] * dim
        normal = [0.0] * dim
        point[a] = dom[ax][0] if side == "lower" else dom[ax][1]
        normal[a] = 1.0 if side == "lower" else -1.0
        planes.append(walls_mod.plane_wall(point, normal, True))
    for w in case.walls:
        planes.append(walls_mod.plane_wall(w["point"], w["normal"], w["friction"]))
    chan = chan or case.channel_geometry
    if chan is not None:
        planes += [walls_mod.plane_wall(point, normal, True) for _, point, normal in chan.walls(dim)]
    return planes


DT_TOLERANCE = 1.0001  # a time step this much above the stability bound is accepted as within it


def setup(case: cases_mod.Case, params: Params | None = None, *, h_over_d_max: float | None = None,
          builder_factory: Callable | None = None, dt: float | None = None, channel=None,
          capacity: int | None = None, width_dynamics: bool = True, check_memory: bool = True) -> Setup:
    """Build model, domain, neighbour builder, time step and initial state of ``case``.

    channel: a part of the case's channel (:meth:`jaxsph.channels.Channel.part`) to
    simulate instead of the whole (a coupled model's 2-D or 3-D set). capacity: slots
    of the particle buffer (>= the initial particles; the extra ones start inactive).

    h_over_d_max: build the neighbour cutoff for this h/d (>= params.h_over_d), so
    that h/d can vary (calibration) with static shapes. dt: impose the time step
    (s) instead of the CFL/viscous value for ``params`` (calibration runs all
    parameter values with one dt, that of the most restrictive bound). width_dynamics:
    whether a 2-D model's section width b(x) enters its continuity and momentum (a
    coupled model's 2-D set keeps masses per unit width: False; its side walls still
    follow b(x)). check_memory: refuse a case whose estimated memory exceeds what there is
    (:mod:`jaxsph.memory`) before its lattice is built; False goes on anyway.
    """
    with precision.scope(case.time["precision"]):
        return _setup(case, params, h_over_d_max=h_over_d_max, builder_factory=builder_factory, dt=dt,
                      channel=channel, capacity=capacity, width_dynamics=width_dynamics, check_memory=check_memory)


def _setup(case, params, *, h_over_d_max, builder_factory, dt, channel, capacity, width_dynamics, check_memory):
    params = params_from_case(case) if params is None else params
    check_params(params)
    dim, d = case.dimensions, case.d
    ph = case.physics
    dtype = jnp.float64 if case.time["precision"] == "float64" else jnp.float32
    g = ph["gravity"]
    h_max_fluid = case.max_fluid_height
    c_s = ph["sound_speed"] or eos.default_sound_speed(g, h_max_fluid)
    gravity = tuple([0.0] * (dim - 1) + [-g])
    body = tuple(ph["body_force"] or [0.0] * dim)
    hd_max = max(float(params.h_over_d), h_over_d_max or 0.0)
    chan = channel or case.channel_geometry
    if case.side_walls_note and (ph["bvis"] > 0 or ph["nu_laminar"] > 0):
        warnings.warn(case.side_walls_note, UserWarning, stacklevel=3)
    with cases_mod.channel_errors():
        planes = _domain_walls(case, dim, chan)  # refuses what the model cannot do, with the reason
        walls = walls_mod.make_walls(planes, dim, dtype, solids_mod.from_case(case, chan, dim))
    if check_memory and not memory.env_skips_check():  # before the lattice is built
        n0 = memory.particles_of(case, dim, channel=chan)
        memory.check(memory.estimate(case, dim=dim, particles=max(n0, capacity or 0), h_over_d=hd_max))
    axes = ["x", "y", "z"] if dim == 3 else ["x", "z"]
    box = chan.domain(dim) if channel is not None else case.domain
    domain = nb_mod.Domain(lower=tuple(box[a][0] for a in axes),
                           upper=tuple(box[a][1] for a in axes),
                           periodic=tuple([case.domain["periodic_x"]] + [False] * (dim - 1)),
                           dtype=case.time["precision"])
    h = float(params.h_over_d) * d
    v_ref = np.sqrt(2.0 * g * h_max_fluid) + float(np.linalg.norm(body)) * case.time["t_end"]
    nu_max = float(params.nu_laminar) + 4.0 * float(params.avis) * d * v_ref \
        + float(params.bvis) * d * v_ref / walls_mod.EDDY_GAP_FRACTION
    accel_max = g + float(np.linalg.norm(body))
    dt_cfl = float(integrator.time_step(h=h, c_s=c_s, nu_max=nu_max, accel_max=accel_max, cfl=case.time["cfl"]))
    # evenly spaced outputs, the last at t_end (driver.schedule), dt the largest stable step that
    # divides the interval (stable: within the tolerance DT_TOLERANCE an imposed dt is held to)
    auto_dt, output_every, n_outputs = driver.schedule(case.time["t_end"], case.time["output_interval"],
                                                       DT_TOLERANCE * dt_cfl)
    interval = case.time["t_end"] / n_outputs
    if dt is None:
        dt = auto_dt
    elif not 0 < dt <= DT_TOLERANCE * dt_cfl:
        raise ValueError(f"dt = {dt} s: accepted range (0, {dt_cfl:.6g}] s (the stability limit for these parameters)")
    else:
        output_every = max(1, int(round(interval / dt)))
    if chan is not None:
        pos, rho = chan.fill(dim, d, rho0=ph["rho0"], c_s=c_s, gamma=ph["gamma"], g=g)
        share = np.ones(pos.shape[0])
        if dim == 3 and np.any(chan.tapered(pos[:, 0])):
            # a tapered reach's particles stand dy apart across the width (Channel.across)
            share = np.array([chan.across(x, d)[1] / d for x in pos[:, 0]])
        if walls.solids:  # a channel's fill is level: the lattice inside a solid (an obstacle) is solid
            inside = np.zeros(pos.shape[0], bool)
            for solids in walls.solids:
                inside |= solids.inside(pos, xp=np)
            pos, rho, share = pos[~inside], rho[~inside], share[~inside]
        pos = lattice.jittered(pos, d, case.particles["jitter"], case.particles["seed"])
        vel = np.zeros_like(pos)
    else:
        pos, vel, rho = lattice.fluid_particles(case.fluid, dim, d, rho0=ph["rho0"], c_s=c_s,
                                                gamma=ph["gamma"], g=g, jitter=case.particles["jitter"],
                                                seed=case.particles["seed"])
        share = np.ones(pos.shape[0])
    n = pos.shape[0]
    section = section_of(case, chan, dim, hd_max, width_dynamics)
    mass = np.full((n,), ph["rho0"] * d**dim) * share
    if width_mod.is_dynamic(section):
        # each particle stands for its section: its mass per metre of the reference width
        mass = mass * np.interp(pos[:, 0], section.x, section.b) / section.reference
    active = np.ones((n,), bool)
    if capacity is not None:
        if capacity < n:
            raise ValueError(f"capacity = {capacity}: accepted >= {n} (the initial particles)")
        # free slots: inactive, massless, parked on the domain's upper face (no wall there)
        park = np.array([0.5 * (lo + hi) for lo, hi in zip(domain.lower, domain.upper)])
        park[-1] = domain.upper[-1]
        pos = np.concatenate([pos, np.tile(park, (capacity - n, 1))])
        vel = np.concatenate([vel, np.zeros((capacity - n, dim))])
        rho = np.concatenate([rho, np.full(capacity - n, ph["rho0"])])
        mass = np.concatenate([mass, np.zeros(capacity - n)])
        active = np.concatenate([active, np.zeros(capacity - n, bool)])
        n = capacity
    # each set of solids evaluates its terms in a buffer sized for the particles within its reach
    walls = walls._replace(solids=tuple(s.sized(d=d, h_max=hd_max * d, lower=domain.lower, upper=domain.upper,
                                                height=BLOCK_REACH_HEIGHT * case.max_fluid_height)
                                        for s in walls.solids))
    model = forces.Model(dim=dim, d=d, rho0=ph["rho0"], gamma=ph["gamma"], c_s=c_s, gravity=gravity,
                         body_force=body, walls=walls, side_walls=case.side_walls, section=section,
                         h_over_d_max=hd_max, wall_capacity=wall_capacity(pos, walls, hd_max * d),
                         outflow_x=None if chan is None else chan.outflow_x)
    mult = case.neighbors["capacity_multiplier"]
    if case.neighbors["builder"] == "jax-md":
        factory = builder_factory or (lambda dom, cutoff, skin: nb_mod.JaxMDNeighbors(dom, cutoff, skin, mult))
    else:
        layout = case.neighbors.get("layout", "auto")
        if layout == "auto":
            layout = nb_mod.choose_layout(dim, d, model.cutoff, case.neighbors["skin"] * hd_max * d)
        trigger = case.neighbors.get("trigger", "local")
        factory = builder_factory or (lambda dom, cutoff, skin: nb_mod.CellListNeighbors(
            dom, cutoff, skin, mult, layout=layout, trigger=trigger))
    builder = factory(domain, model.cutoff, case.neighbors["skin"] * hd_max * d)
    state = ParticleState(
        position=jnp.asarray(pos, dtype), velocity=jnp.asarray(vel, dtype), density=jnp.asarray(rho, dtype),
        mass=jnp.asarray(mass, dtype), active=jnp.asarray(active),
        acceleration=jnp.zeros((n, dim), dtype), density_rate=jnp.zeros((n,), dtype))
    lo, hi = case.output["profile_x"] or case.domain["x"]
    profile_x = np.linspace(lo, hi, case.output["profile_points"])
    names, gxy = cases_mod.gauge_positions(case)
    sx, sy, inside = section_grid(case)
    return Setup(case=case, params=params, model=model, domain=domain, builder=builder, dt=dt,
                 output_every=output_every, n_outputs=n_outputs, initial=state, profile_x=profile_x,
                 gauge_names=names, gauge_xy=gxy, dtype=dtype, section_x=sx, section_y=sy, section_inside=inside)


def section_of(case: cases_mod.Case, chan, dim: int, h_over_d_max: float, dynamic: bool = True):
    """The 2-D model's :class:`jaxsph.width.Section` (None in 3-D or where the width is
    unknown): a channel's b(x), its steps ramped over 2 kernel supports, masses per metre
    of the width at the gate; a box case's ``domain.width``."""
    if dim != 2:
        return None
    if chan is not None:
        ramp = 2.0 * kernels.SUPPORT * h_over_d_max * case.d
        return width_mod.from_table(chan.width, ramp=ramp, reference=float(chan.width_at(chan.gate, "upstream")),
                                    dynamic=dynamic)
    if case.domain.get("width") is not None:
        return width_mod.constant(case.domain["width"], dynamic)
    return None


def section_grid(case: cases_mod.Case):
    """Cross-sections: their x (S,), the points across y (Y,) over the widest section
    (the channel's, else the 3-D domain's), and which points lie inside the local width (S, Y)."""
    sx = np.asarray(case.output["sections"], float)
    chan = case.channel_geometry
    if chan is not None:
        half = 0.5 * chan.max_width
    elif case.dimensions == 3:
        half = 0.5 * (case.domain["y"][1] - case.domain["y"][0])
    else:
        half = 0.5 * case.d
    y0 = 0.0 if case.dimensions == 2 or chan is not None else 0.5 * sum(case.domain["y"])
    sy = y0 + np.linspace(-half, half, case.output["section_points"])
    if chan is not None:
        local = 0.5 * np.atleast_1d(chan.width_at(sx)) if sx.size else np.zeros(0)
        inside = np.abs(sy[None, :]) <= local[:, None] + 1e-12
    else:
        inside = np.ones((sx.size, sy.size), bool)
    return sx, sy, inside


WALL_CAPACITY_GROWTH = 3.0  # near-wall particles may triple (a dam break spreading over its bed: ~2x measured)
WALL_CAPACITY_FLOOR = 0.05  # ... plus 5 % of all particles
WALL_CAPACITY_FULL = 0.8  # a buffer this full at an output grows before the next
WALL_CAPACITY_MAX = 0.75  # a buffer for more than this share of the particles saves nothing


def initial_neighbors(builder, position, spacing: float | None = None, active=None):
    """The neighbour list a run starts from: allocated at ``position`` and, for a builder
    that sizes below the initial pairs, re-allocated once (the initial rates need them all).
    ``spacing`` (m): the initial lattice's, where the set starts on one; the cell builder's
    buffers are then sized for the fluid it becomes (:func:`jaxsph.neighbors.disordered` of
    the ``active`` slots), not for the lattice's fewer pairs."""
    if spacing is not None and isinstance(builder, nb_mod.CellListNeighbors):
        hint = nb_mod.disordered(position, spacing, builder.domain, active)
        nbrs = builder.allocate(position, sized_for=jnp.asarray(hint, position.dtype)) if len(hint) else \
            builder.allocate(position)
    else:
        nbrs = builder.allocate(position)
    if builder.overflowed(nbrs):
        nbrs = builder.reallocate(nbrs, extra_capacity=1)
    return nbrs


BLOCK_REACH_HEIGHT = 1.0  # the blocks' buffer holds water up to this times the highest initial water
# above the box's floor (water piling up against a step's face goes higher only briefly:
# those steps evaluate the blocks for every particle near a wall, exact and slower)


def wall_capacity(position, walls, h_max: float) -> int | None:
    """Size of the near-wall buffer of :func:`jaxsph.walls.wall_geometry` for a run
    starting at ``position``: a performance hint only (more particles near walls
    fall back to the full evaluation, exactly). None where it would save nothing."""
    n = int(np.shape(position)[0])
    if walls.count == 0 or n == 0:
        return None
    near = int(walls_mod.near_wall_count(jnp.asarray(position, walls.normals.dtype), walls, h_max))
    cap = int(np.ceil(WALL_CAPACITY_GROWTH * near + WALL_CAPACITY_FLOOR * n))
    return cap if cap < WALL_CAPACITY_MAX * n else None


def grown_wall_capacity(near: int, capacity: int, n: int) -> int | None:
    """The near-wall buffer after an output with ``near`` particles near walls: ``capacity``
    while they fill at most WALL_CAPACITY_FULL of it, else room for 1.5 times as many (None:
    every particle, where the buffer would save nothing)."""
    if near <= WALL_CAPACITY_FULL * capacity:
        return capacity
    cap = int(np.ceil(1.5 * near + WALL_CAPACITY_FLOOR * n))
    return cap if cap < WALL_CAPACITY_MAX * n else None
