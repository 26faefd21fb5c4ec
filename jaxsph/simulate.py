"""Running a case: chunks of jitted steps under ``lax.scan``, neighbour-overflow
re-allocation, blow-up detection and the observables of the result Dataset.

The loop is: for each output interval, one compiled ``advance`` runs a fixed
number of steps; afterwards the host checks the neighbour buffer (overflow ->
re-allocate from the chunk's start state and run the chunk again, so an overflow
never changes a result) and the fault record (NaN/Inf, a particle behind a wall,
a particle outside the domain -> stop with a diagnostic, keeping what was computed).
A particle that leaves the box through a face that is not a wall (a splash over an
open top) is no fault: it leaves the particle set and is counted (``escaped_mass``).
"""
from __future__ import annotations

import dataclasses
import os
import sys
import time as _time
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from . import cases as cases_mod, compiler, kernels
from . import depth as depth_mod
from . import eos, forces, integrator, lattice, neighbors as nb_mod, walls as walls_mod, width as width_mod
from .state import ParticleState, Params, check_params

FAULT_NONFINITE = 1
FAULT_BEHIND_WALL = 2
FAULT_OUTSIDE = 4
_FAULT_NAMES = {FAULT_NONFINITE: "non-finite position/velocity/density",
                FAULT_BEHIND_WALL: "particle behind a wall",
                FAULT_OUTSIDE: "particle outside the domain"}
MAX_REALLOCATIONS = 8


class SimulationError(RuntimeError):
    """A run that blew up. ``partial`` holds the Dataset of the outputs before it."""

    def __init__(self, message, partial=None, step=None, time=None, particles=None):
        super().__init__(message)
        self.partial = partial
        self.step = step
        self.time = time
        self.particles = particles


def params_from_case(case: cases_mod.Case) -> Params:
    ph = case.physics
    return Params(avis=ph["avis"], bvis=ph["bvis"], h_over_d=ph["h_over_d"],
                  nu_laminar=ph["nu_laminar"], delta=ph["delta"])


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
          capacity: int | None = None, width_dynamics: bool = True) -> Setup:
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
    follow b(x)).
    """
    params = params_from_case(case) if params is None else params
    check_params(params)
    dim, d = case.dimensions, case.d
    ph = case.physics
    dtype = jnp.float64 if case.time["precision"] == "float64" else jnp.float32
    if dtype == jnp.float64 and not jax.config.jax_enable_x64:
        jax.config.update("jax_enable_x64", True)
    g = ph["gravity"]
    h_max_fluid = case.max_fluid_height
    c_s = ph["sound_speed"] or eos.default_sound_speed(g, h_max_fluid)
    gravity = tuple([0.0] * (dim - 1) + [-g])
    body = tuple(ph["body_force"] or [0.0] * dim)
    hd_max = max(float(params.h_over_d), h_over_d_max or 0.0)
    chan = channel or case.channel_geometry
    with cases_mod._channel_errors():
        blocks = chan.blocks() if chan is not None and dim == 3 else ()
        walls = walls_mod.make_walls(_domain_walls(case, dim, chan), dim, dtype, blocks)
    axes = ["x", "y", "z"] if dim == 3 else ["x", "z"]
    box = chan.domain(dim) if channel is not None else case.domain
    domain = nb_mod.Domain(lower=tuple(box[a][0] for a in axes),
                           upper=tuple(box[a][1] for a in axes),
                           periodic=tuple([case.domain["periodic_x"]] + [False] * (dim - 1)),
                           dtype=case.time["precision"])
    h = float(params.h_over_d) * d
    v_ref = np.sqrt(2.0 * g * h_max_fluid) + float(np.linalg.norm(body)) * case.time["t_end"]
    nu_max = float(params.nu_laminar) + 4.0 * float(params.avis) * d * v_ref \
        + float(params.bvis) * d * v_ref / walls_mod.L_MIN_FRACTION
    accel_max = g + float(np.linalg.norm(body))
    dt_cfl = float(integrator.time_step(h=h, c_s=c_s, nu_max=nu_max, accel_max=accel_max, cfl=case.time["cfl"]))
    # evenly spaced outputs, the last at t_end: the interval is t_end / ceil(t_end / output_interval)
    # (never longer than asked) and dt the largest stable step that divides it (stable: within
    # the tolerance DT_TOLERANCE an imposed dt is held to)
    n_outputs = max(1, int(np.ceil(case.time["t_end"] / case.time["output_interval"] - 1e-9)))
    interval = case.time["t_end"] / n_outputs
    if dt is None:
        output_every = max(1, int(np.ceil(interval / (DT_TOLERANCE * dt_cfl))))
        dt = interval / output_every
    elif not 0 < dt <= DT_TOLERANCE * dt_cfl:
        raise ValueError(f"dt = {dt} s: accepted range (0, {dt_cfl:.6g}] s (the stability limit for these parameters)")
    else:
        output_every = max(1, int(round(interval / dt)))
    if chan is not None:
        pos, rho = chan.fill(dim, d, rho0=ph["rho0"], c_s=c_s, gamma=ph["gamma"], g=g)
        pos = lattice.jittered(pos, d, case.particles["jitter"], case.particles["seed"])
        vel = np.zeros_like(pos)
    else:
        pos, vel, rho = lattice.fluid_particles(case.fluid, dim, d, rho0=ph["rho0"], c_s=c_s,
                                                gamma=ph["gamma"], g=g, jitter=case.particles["jitter"],
                                                seed=case.particles["seed"])
    n = pos.shape[0]
    section = section_of(case, chan, dim, hd_max, width_dynamics)
    mass = np.full((n,), ph["rho0"] * d**dim)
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
        factory = builder_factory or (lambda dom, cutoff, skin: nb_mod.CellListNeighbors(
            dom, cutoff, skin, mult, layout=layout))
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


def wall_capacity(position, walls, h_max: float) -> int | None:
    """Size of the near-wall buffer of :func:`jaxsph.walls.wall_geometry` for a run
    starting at ``position``: a performance hint only (more particles near walls
    fall back to the full evaluation, exactly). None where it would save nothing."""
    n = int(np.shape(position)[0])
    if walls.count == 0 or n == 0:
        return None
    near = int(walls_mod.near_wall_count(jnp.asarray(position, walls.normals.dtype), walls, h_max))
    cap = int(np.ceil(WALL_CAPACITY_GROWTH * near + WALL_CAPACITY_FLOOR * n))
    return cap if cap < 0.75 * n else None


def make_step(model: forces.Model, domain: nb_mod.Domain, builder, dt: float, escape: bool = True):
    """Pure ``init_fn(state, nbrs, params)`` and ``step_fn(state, nbrs, params)``.

    escape: particles leaving the box through a face that is not a wall leave the
    particle set (:func:`escape_open_faces`); False keeps them, so that :func:`fault_check`
    reports them (the coupled model's sets, whose box faces upstream are interfaces).
    """
    box = nb_mod.periodic_box(domain)

    def fns(params):
        rates_fn = lambda s, nbrs, ds: forces.rates(s, nb_mod.pairs(nbrs, builder), params, model, ds, periodic_box=box)
        contact = None
        if model.walls.count:
            l_c = walls_mod.CONTACT_FRACTION * model.d
            contact = lambda x, v: walls_mod.contact_velocity(x, v, model.walls, l_contact=l_c, dt=dt)
        return integrator.kick_drift_kick(rates_fn, builder.update, lambda x: nb_mod.wrap(x, domain), dt,
                                          contact)

    def init_fn(state, nbrs, params):
        return fns(params)[0](state, nbrs)

    def step_fn(state, nbrs, params, moving=True):
        state, nbrs = fns(params)[1](state, nbrs, moving)
        if model.outflow_x is not None:
            state = outflow(state, model.outflow_x)
        if escape:
            state = escape_open_faces(state, model, domain)
        return state, nbrs

    return init_fn, step_fn


def outflow(state: ParticleState, x_out: float) -> ParticleState:
    """Particles beyond the open downstream end ``x_out`` (m) leave: their slots become
    inactive (at rest, so they stay where they left)."""
    gone = state.active & (state.position[:, 0] > x_out)
    return state.replace(active=state.active & ~gone,
                         velocity=jnp.where(gone[:, None], 0.0, state.velocity),
                         acceleration=jnp.where(gone[:, None], 0.0, state.acceleration))


def outside_box(position, domain: nb_mod.Domain):
    """(N,) bool: beyond one of the box's bounded (not periodic) faces."""
    lo = jnp.asarray(domain.lower, position.dtype)
    hi = jnp.asarray(domain.upper, position.dtype)
    bounded = ~jnp.asarray(domain.periodic)
    return jnp.any(bounded & ((position < lo) | (position > hi)), -1)


def escape_open_faces(state: ParticleState, model: forces.Model, domain: nb_mod.Domain) -> ParticleState:
    """Particles beyond a box face that is not a wall (a splash over an open top) leave
    the particle set: inactive, at rest where they left, their mass kept so that
    :func:`escaped` counts it. A particle beyond a wall's face is behind that wall: a
    fault (:func:`fault_check`), never an escape."""
    gone = state.active & outside_box(state.position, domain)
    if model.walls.count:  # the wall distances only in a step where some particle is outside
        gone = jax.lax.cond(jnp.any(gone), lambda g: g & ~walls_mod.behind_wall(state.position, model.walls),
                            lambda g: g, gone)
    return state.replace(active=state.active & ~gone,
                         velocity=jnp.where(gone[:, None], 0.0, state.velocity),
                         acceleration=jnp.where(gone[:, None], 0.0, state.acceleration))


def escaped(state: ParticleState, model: forces.Model, domain: nb_mod.Domain):
    """(N,) bool: the slots whose particle escaped through an open face
    (:func:`escape_open_faces`): inactive, with mass, outside the box and not beyond
    the open downstream end (those left as outflow)."""
    gone = ~state.active & (state.mass > 0) & outside_box(state.position, domain)
    if model.outflow_x is not None:
        gone &= ~(state.position[:, 0] > model.outflow_x)
    return gone


def fault_check(state: ParticleState, model: forces.Model, domain: nb_mod.Domain):
    """(code, bad) for one state: bitmask of FAULT_* and the (N,) offending particles."""
    act = state.active
    finite = (jnp.all(jnp.isfinite(state.position), -1) & jnp.all(jnp.isfinite(state.velocity), -1)
              & jnp.isfinite(state.density))
    nonfinite = act & ~finite
    if model.walls.count:
        behind = act & walls_mod.behind_wall(state.position, model.walls)
    else:
        behind = jnp.zeros_like(act)
    outside = act & outside_box(state.position, domain)
    code = (FAULT_NONFINITE * jnp.any(nonfinite) + FAULT_BEHIND_WALL * jnp.any(behind)
            + FAULT_OUTSIDE * jnp.any(outside)).astype(jnp.int32)
    return code, nonfinite | behind | outside


def fault_message(step: int, dt: float, code: int, bad, state: ParticleState, t_kept: float) -> str:
    """The diagnostic of a fault found by :func:`fault_check` at ``step``."""
    what = ", ".join(name for bit, name in _FAULT_NAMES.items() if code & bit)
    pos = np.asarray(state.position)[bad[:5]]
    return (f"simulation stopped at step {step} (t = {step * dt:.6g} s): {what}; "
            f"{bad.size} particle(s), first indices {bad[:10].tolist()}, "
            f"their positions at the end of that output interval {np.array2string(pos, precision=4)}; "
            f"results up to t = {t_kept:.6g} s are kept")


def scan_steps(step_fn, carry, n_steps: int, start):
    """``lax.scan`` of ``n_steps`` steps of ``step_fn(carry, k, moving) -> carry`` (k: the
    step's index in the chunk, from 1), led by the zero-length step of
    :func:`jaxsph.integrator.kick_drift_kick` where ``start`` (traced bool) is set: a run's
    first chunk computes its initial rates there, so one compiled program holds the only
    force evaluation (a separate initial one was a second compilation of it). Elsewhere
    that leading pass is skipped (``lax.cond``), so a chunk costs n_steps steps."""
    def body(c, k):
        lead = k == 0
        return jax.lax.cond(lead & ~start, lambda c: c, lambda c: step_fn(c, k, ~lead), c), None

    out, _ = jax.lax.scan(body, carry, jnp.arange(n_steps + 1, dtype=jnp.int32))
    return out


def make_advance(model, domain, builder, dt, n_steps: int):
    """Jitted ``advance(state, nbrs, params, step0, start=False)`` running ``n_steps``
    steps; ``start`` first sets the state's rates (the initial state of a run).

    Returns (state, nbrs, fault_step, fault_code, fault_mask); fault_step is -1 when
    every step was sound, else the global index of the first faulty step (step0 for a
    fault in the initial state).
    """
    _, step_fn = make_step(model, domain, builder, dt)

    def advance(state, nbrs, params, step0, start=False):
        def step(carry, k, moving):
            s, nb, f_step, f_code, f_mask = carry
            s, nb = step_fn(s, nb, params, moving)
            code, bad = fault_check(s, model, domain)
            first = (f_step < 0) & (code > 0)
            f_step = jnp.where(first, step0 + k, f_step)
            f_code = jnp.where(first, code, f_code)
            f_mask = jnp.where(first, bad, f_mask)
            return s, nb, f_step, f_code, f_mask

        init = (state, nbrs, jnp.asarray(-1, jnp.int32), jnp.asarray(0, jnp.int32),
                jnp.zeros(state.active.shape, bool))
        return scan_steps(step, init, n_steps, jnp.asarray(start, bool))

    return compiler.jit(advance)


def make_observe(setup_: Setup):
    """Jitted observables of one state (dict of arrays)."""
    model, dim = setup_.model, setup_.model.dim
    profile = np.zeros((len(setup_.profile_x), dim - 1))
    profile[:, 0] = setup_.profile_x
    profile = jnp.asarray(profile, setup_.dtype)
    gauges = jnp.asarray(setup_.gauge_xy, setup_.dtype)
    g = jnp.asarray(model.gravity, setup_.dtype)
    d = model.d
    n_sec, n_y = setup_.section_inside.shape
    if dim == 3:  # depth at (x_s, y_j)
        sec = np.stack(np.meshgrid(setup_.section_x, setup_.section_y, indexing="ij"), -1).reshape(-1, 2)
    else:  # the width-averaged model's section is level across: its axis depth
        sec = setup_.section_x[:, None]
    sec = jnp.asarray(sec, setup_.dtype)
    inside = jnp.asarray(setup_.section_inside)

    def observe(state: ParticleState, params: Params):
        h = params.h_over_d * d
        m_local = width_mod.local_mass(state.mass, state.position, model.section)
        dep = lambda pts: depth_mod.depth_at(pts, state.position, m_local, state.active,
                                             rho0=model.rho0, h=h, dim=dim, walls=model.walls, d=d)
        act = state.active
        m = jnp.where(act, state.mass, 0.0)
        x = state.position[:, 0]
        front = jnp.max(jnp.where(act, x, -jnp.inf)) + 0.5 * d
        gone = escaped(state, model, setup_.domain)
        return {
            "depth": dep(profile),
            "gauge_depth": dep(gauges) if gauges.shape[0] else jnp.zeros((0,), setup_.dtype),
            "front_x": front,
            "depth_section": jnp.where(inside, jnp.broadcast_to(dep(sec).reshape(n_sec, -1), (n_sec, n_y)), jnp.nan)
            if n_sec else jnp.zeros((0, n_y), setup_.dtype),
            "total_mass": jnp.sum(m),
            "outflow_mass": jnp.sum(jnp.where(act | gone, 0.0, state.mass)),
            "escaped_mass": jnp.sum(jnp.where(gone, state.mass, 0.0)),
            "escaped_particles": jnp.sum(gone.astype(jnp.int32)),
            "kinetic_energy": 0.5 * jnp.sum(m * jnp.sum(state.velocity**2, -1)),
            "potential_energy": -jnp.sum(m * (state.position @ g)),
            "active_particles": jnp.sum(act.astype(jnp.int32)),
            "max_speed": jnp.max(jnp.where(act, jnp.sqrt(jnp.sum(state.velocity**2, -1)), 0.0)),
        }

    return compiler.jit(observe)


class Progress:
    """One-line progress display on stderr: steps, simulated time, particle-steps/s, ETA."""

    def __init__(self, total_steps, dt, n_particles, enabled=True, stream=None, unit="particle"):
        self.total, self.dt, self.n, self.unit = total_steps, dt, n_particles, unit
        self.enabled = enabled
        self.stream = stream or sys.stderr
        self.tty = getattr(self.stream, "isatty", lambda: False)()
        self.t0 = _time.perf_counter()
        self.last = -1e9

    def update(self, steps, final=False):
        if not self.enabled:
            return
        now = _time.perf_counter()
        if not final and now - self.last < (0.5 if self.tty else 10.0):
            return
        self.last = now
        el = max(now - self.t0, 1e-9)
        rate = steps * self.n / el
        eta = (self.total - steps) * el / max(steps, 1)
        line = (f"step {steps}/{self.total}  t = {steps * self.dt:.4f} s  "
                f"{rate:.3g} {self.unit}-steps/s  ETA {eta:.0f} s")
        end = "\n" if (final or not self.tty) else ""
        self.stream.write(("\r" if self.tty else "") + line + end)
        self.stream.flush()


def run(case: cases_mod.Case | str, params: Params | None = None, *, progress: bool = False,
        setup_: Setup | None = None, snapshots: bool | None = None, return_state: bool = False,
        checkpoint=None, resume: bool = False):
    """Run a case to its end time; returns the result ``xarray.Dataset``
    (and the final :class:`ParticleState` with ``return_state=True``).

    checkpoint: a :class:`jaxsph.restart.Checkpoint` (restart file every N outputs and on
    interruption); with ``resume=True`` the run continues from that file when it exists,
    and gives the uninterrupted run's result bit for bit.

    Raises :class:`SimulationError` on a blow-up or an interruption (KeyboardInterrupt), with
    the outputs so far in ``.partial``.
    """
    from . import io, restart

    if isinstance(case, str):
        case = cases_mod.load_case(case)
    s = setup_ or setup(case, params)
    params = s.params
    snaps = case.output["snapshots"] if snapshots is None else snapshots
    advance = make_advance(s.model, s.domain, s.builder, s.dt, s.output_every)
    observe = make_observe(s)

    nbrs = s.builder.allocate(s.initial.position)
    if nb_mod.overflowed(nbrs):  # only a builder that sizes below the initial pairs: the accelerations need them all
        nbrs = s.builder.reallocate(nbrs, extra_capacity=1)
    state = s.initial
    records, times, snap_list = [], [], []

    def record(st, step):
        records.append(jax.device_get(observe(st, params)))
        times.append(step * s.dt)
        if snaps:
            snap_list.append(jax.device_get({"position": st.position, "velocity": st.velocity,
                                             "density": st.density, "active": st.active}))

    step = 0
    wall = 0.0
    reallocations = 0
    if resume and checkpoint is None:
        raise ValueError("resume=True needs checkpoint= (the restart file to continue from)")
    if resume and os.path.exists(checkpoint.path):
        if not hasattr(s.builder, "_list"):
            raise ValueError("resume: only the 'cells' neighbour builder can be restored from a restart file")
        state, nbrs, step, times, records, snap_list, wall, reallocations = restart.load(
            checkpoint.path, state_template=state, builder=s.builder, case_toml=case.to_toml(),
            params=params.as_dict())
    else:
        record(state, 0)  # its rates are set by the first chunk (a resumed state has them)

    def save_checkpoint():
        if checkpoint is not None:
            restart.save(checkpoint.path, state=state, nbrs=nbrs, step=step, times=times, records=records,
                         snapshots=snap_list, wall=wall, reallocations=reallocations,
                         case_toml=case.to_toml(), params=params.as_dict())
    # Compile outside the timed loop: wall_time_s measures stepping only.
    t_compile = _time.perf_counter()
    compiled = advance.lower(state, nbrs, params, jnp.asarray(0, jnp.int32), jnp.asarray(True)).compile()
    compile_s = _time.perf_counter() - t_compile
    n_active = int(np.sum(np.asarray(s.initial.active)))
    prog = Progress(s.n_steps, s.dt, n_active, enabled=progress)
    meta = lambda: {"wall_time_s": wall, "compile_time_s": compile_s, "n_steps": step,
                    "reallocations": reallocations}
    try:
        for chunk in range(step // s.output_every, s.n_outputs):
            new = _chunk(s, compiled, advance, state, nbrs, params, step, wall, reallocations, times, records,
                         snap_list, meta)  # an interrupt in here leaves the run as it was
            with restart.deferred_interrupts():  # state, outputs and restart file advance together
                state, nbrs, compiled, wall, reallocations = new
                step += s.output_every
                record(state, step)
                if checkpoint is not None and (chunk + 1) % checkpoint.every == 0:
                    save_checkpoint()
            prog.update(step)
    except KeyboardInterrupt:
        save_checkpoint()
        msg = restart.interrupted_message(times[-1], step, checkpoint)
        raise SimulationError(msg, partial=io.make_dataset(s, times, records, snap_list,
                                                           {**meta(), "status": "interrupted: " + msg}),
                              step=step, time=step * s.dt) from None
    prog.update(step, final=True)
    ds = io.make_dataset(s, times, records, snap_list, meta())
    warn_if_escaped(ds)
    return (ds, state) if return_state else ds


def warn_if_escaped(ds) -> None:
    """A warning naming how many particles, and how much mass, left through open faces."""
    if "escaped_particles" not in ds or int(ds.escaped_particles[-1]) == 0:
        return
    import warnings
    mass = ds.escaped_mass
    first = float(ds.time[np.argmax(ds.escaped_particles.values > 0)])
    warnings.warn(f"{int(ds.escaped_particles[-1])} particle(s) left the domain through a face that is not a wall "
                  f"(first by t = {first:.4g} s), {float(mass[-1]):.4g} {mass.units}, "
                  f"{100 * float(mass[-1]) / float(ds.total_mass[0]):.3g} % of the initial mass: "
                  "they left the simulation (escaped_mass); raise the domain's open faces to keep them",
                  RuntimeWarning, stacklevel=3)


def _chunk(s, compiled, advance, state, nbrs, params, step, wall, reallocations, times, records, snap_list, meta):
    """One output interval: the compiled chunk, re-run with a larger neighbour buffer on
    overflow, its fault record turned into a :class:`SimulationError`."""
    from . import io

    start_state, start_nbrs = state, nbrs
    for attempt in range(MAX_REALLOCATIONS + 1):
        t0 = _time.perf_counter()
        out = compiled(start_state, start_nbrs, params, jnp.asarray(step, jnp.int32), jnp.asarray(step == 0))
        jax.block_until_ready(out)
        wall += _time.perf_counter() - t0
        new_state, new_nbrs, f_step, f_code, f_mask = out
        if not nb_mod.overflowed(new_nbrs):
            break
        if attempt >= 1 and int(f_step) >= 0:
            # A fault that survives a re-allocation is real (NaN positions also
            # overflow the cell list); report it instead of growing the buffer.
            break
        # Overflow: the chunk's pairs were incomplete. Re-size from the chunk start and redo it.
        reallocations += 1
        start_nbrs = s.builder.reallocate(start_nbrs, extra_capacity=int(2 ** attempt))
        compiled = advance.lower(start_state, start_nbrs, params, jnp.asarray(step, jnp.int32),
                                 jnp.asarray(step == 0)).compile()
    else:
        raise SimulationError(f"neighbour buffer still overflowing after {MAX_REALLOCATIONS} re-allocations")
    f_step = int(f_step)
    if f_step >= 0:
        bad = np.flatnonzero(np.asarray(f_mask))
        msg = fault_message(f_step, s.dt, int(f_code), bad, new_state, times[-1])
        partial = io.make_dataset(s, times, records, snap_list, {**meta(), "status": "stopped: " + msg})
        raise SimulationError(msg, partial=partial, step=f_step, time=f_step * s.dt, particles=bad)
    return new_state, new_nbrs, compiled, wall, reallocations
