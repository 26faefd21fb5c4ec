"""The 1-D Saint-Venant model: the paper's comparison model (its ref. [25]) for a channel of
width b(x) and bed z_b(x), run from the same case files as the SPH models.

    dA/dt + dQ/dx = 0
    dQ/dt + d(Q^2/A + g b h^2/2)/dx = g h^2/2 db/dx - g A dz_b/dx - g A S_f

with A = b h the wetted area (m^2), Q the discharge (m^3/s), a rectangular section, and a
friction law (jaxsph.friction): Manning's, S_f = n^2 Q |Q| / (A^2 R^(4/3)), R = A / (b + 2h)
(n = 0, frictionless, by default), or the SPH models' own wall friction, Eq. (9) summed over
the particle lattice (``[oned] friction = "sph-2d"`` or ``"sph-3d"``, with the case's bvis,
h/d and d), which makes the 1-D model a cheap first guess of bvis (calibration.first_guess).

Finite volumes, first order, with the HLL flux (Einfeldt speeds; the dry-front speeds
u - c, u + 2c of the Riemann problem against a dry state) and the hydrostatic
reconstruction of Audusse et al. (2004) extended to the width: at a face between cells L
and R the flux is that of a channel of width b* = min(b_L, b_R) on a bed z* = max(z_L, z_R)
with depths h*_L,R = max(0, h_L,R + z_L,R - z*), and each side adds the pressure of its own
section on the part of the face that is wall or bed step, g/2 (b h^2 - b* h*^2). A lake at
rest is then exact across sudden expansions, contractions and bed steps (tested), mass is
conserved to round-off, and depths stay >= 0 under the Courant limit. The time step is fixed
(static loop under ``lax.scan``, differentiable) from the fastest dam-break wave, 2 sqrt(g H);
each output checks the Courant number actually reached and stops the run beyond 1.

Friction is implicit in Q (unconditionally stable for thin films). Jitted; the whole run is
differentiable in the friction coefficient (n or bvis) and the initial depths.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..io import cases as cases_mod
from ..loop import compiler, driver, precision
from ..physics import friction as friction_mod
from . import observables

DRY_DEPTH_FRACTION = 1e-6  # a cell shallower than this fraction of the largest depth is dry (u = 0)
FRONT_DEPTH_FRACTION = 1e-3  # front_x: the downstream-most face of a cell deeper than this fraction of H
WAVE_SPEED_FACTOR = 2.0  # dt from the dry-front speed 2 sqrt(g H) (Ritter), the fastest dam-break wave
MAX_COURANT = 1.0


class Grid(NamedTuple):
    """Cells of the 1-D model (numpy, static): faces (N+1,), centres, widths b and bed z (N,) (m)."""

    faces: np.ndarray
    x: np.ndarray
    width: np.ndarray
    bed: np.ndarray
    dx: float
    upstream_wall: bool
    downstream_wall: bool


class State(NamedTuple):
    """A 1-D state (a pytree): area A (N,) (m^2), discharge Q (N,) (m^3/s), and the volume
    that left through an open end (m^3)."""

    area: jnp.ndarray
    discharge: jnp.ndarray
    outflow: jnp.ndarray


class Setup(NamedTuple):
    case: object
    grid: Grid
    initial: State
    dt: float
    output_every: int
    n_outputs: int
    friction: object  # a jaxsph.friction law (static), its coefficient the default of the runs
    g: float
    rho0: float
    h_max: float
    profile_x: np.ndarray
    gauge_names: list
    gauge_x: np.ndarray
    section_x: np.ndarray
    section_y: np.ndarray
    section_inside: np.ndarray
    per_width: bool

    @property
    def n_steps(self) -> int:
        return self.output_every * self.n_outputs


# ----------------------------------------------------------------------------
# Geometry and initial state from a case
# ----------------------------------------------------------------------------

def _cell_average(fn, faces, sub=8):
    """Mean of fn over each cell by the midpoint rule on ``sub`` points (a sudden step inside
    a cell gives the cell its area-weighted width)."""
    lo, hi = faces[:-1], faces[1:]
    s = (np.arange(sub) + 0.5) / sub
    pts = lo[:, None] + (hi - lo)[:, None] * s[None, :]
    return np.asarray(fn(pts.reshape(-1)), float).reshape(pts.shape).mean(-1)


def grid_and_depth(case: cases_mod.Case, dx: float):
    """(Grid, initial depth h (N,) (m), per_width) of a case: a channel (width table, slope,
    gate, reservoir and tailwater) or a box case whose [[fluid]] blocks rest on its bed."""
    chan = case.channel_geometry
    if chan is not None:
        x0, x1 = chan.x_start, chan.x_end
        n = max(4, int(round((x1 - x0) / dx)))
        faces = np.linspace(x0, x1, n + 1)
        x = 0.5 * (faces[1:] + faces[:-1])
        width = _cell_average(chan.width_at, faces)
        bed = np.asarray(chan.bed(x), float)
        surface = chan.initial_surface(x)  # the level reservoir and tailwater (NaN: dry)
        h = np.where(np.isfinite(surface), np.maximum(np.nan_to_num(surface) - bed, 0.0), 0.0)
        grid = Grid(faces, x, width, bed, float(faces[1] - faces[0]), True, chan.downstream == "wall")
        return grid, h, chan.per_unit_width
    dom = case.domain
    if dom["periodic_x"]:
        raise cases_mod.CaseError("domain.periodic_x: the 1-D model runs channels and dam breaks, not periodic boxes")
    if any(abs(v) > 0 for v in (case.physics["body_force"] or [])):
        raise cases_mod.CaseError("physics.body_force: not supported by the 1-D model (gravity and the bed drive it)")
    if "z_lower" not in dom["walls"]:
        raise cases_mod.CaseError("domain.walls: the 1-D model needs a bed ('z_lower')")
    if case.walls:
        raise cases_mod.CaseError("walls: extra plane walls are not represented in the 1-D model")
    z_bed = dom["z"][0]
    x0, x1 = dom["x"]
    n = max(4, int(round((x1 - x0) / dx)))
    faces = np.linspace(x0, x1, n + 1)
    x = 0.5 * (faces[1:] + faces[:-1])
    h = np.zeros(n)
    for k, block in enumerate(case.fluid):
        if abs(block["z"][0] - z_bed) > 1e-9:
            raise cases_mod.CaseError(f"fluid[{k}].z = {block['z']}: the 1-D model needs water resting on the bed "
                                      f"(z from {z_bed} m)")
        if block.get("velocity") is not None and any(block["velocity"]):
            raise cases_mod.CaseError(f"fluid[{k}].velocity: the 1-D model starts from rest")
        frac = np.clip((np.minimum(faces[1:], block["x"][1]) - np.maximum(faces[:-1], block["x"][0])) / (faces[1] - faces[0]),
                       0.0, 1.0)
        h = np.maximum(h, frac * (block["z"][1] - z_bed))
    if case.dimensions == 3:
        y = dom["y"]
        width = np.full(n, float(y[1] - y[0]))
    elif dom.get("width") is not None:  # a tank of known width: its friction and masses use it
        width = np.full(n, float(dom["width"]))
    else:
        width = np.ones(n)  # per unit width, as the 2-D SPH model reports
    grid = Grid(faces, x, width, np.full(n, float(z_bed)), float(faces[1] - faces[0]),
                "x_lower" in dom["walls"], "x_upper" in dom["walls"])
    return grid, h, case.dimensions == 2 and dom.get("width") is None


def friction_law(case: cases_mod.Case):
    """The case's ``[oned] friction`` as a :mod:`jaxsph.friction` law."""
    opts, ph = case.oned, case.physics
    if opts["friction"] == "manning":
        return friction_mod.Manning(float(opts["manning"]))
    if opts["manning"]:
        raise cases_mod.CaseError(f"oned.manning = {opts['manning']} with oned.friction = {opts['friction']!r}: "
                                  "the SPH friction law takes physics.bvis; give one of them")
    return friction_mod.eddy_viscosity(ph["bvis"], h_over_d=ph["h_over_d"], d=case.d,
                                       model=opts["friction"][-2:], side_walls=case.side_walls if case.dimensions == 2 else "off")


def setup(case: cases_mod.Case | str, *, dx: float | None = None, friction=None) -> Setup:
    """The 1-D model of a case. dx (m): cell size; default the case's ``[oned] dx``, else d / 2.
    friction: a :mod:`jaxsph.friction` law; default the case's ``[oned] friction``."""
    from . import simulate

    if isinstance(case, str):
        case = cases_mod.load_case(case)
    if case.obstacles:
        raise cases_mod.CaseError("obstacles: the 1-D model has no obstacles; run the 2-D or 3-D SPH model")
    opts = case.oned
    dx = dx or opts["dx"] or 0.5 * case.d
    if not dx > 0:
        raise cases_mod.CaseError(f"oned.dx = {dx}: accepted > 0 m")
    grid, h, per_width = grid_and_depth(case, dx)
    if grid.x.size > 2_000_000:
        raise cases_mod.CaseError(f"oned.dx = {dx} m gives {grid.x.size} cells: accepted at most 2,000,000")
    g = case.physics["gravity"]
    h_max = float(max(h.max(), 1e-12))
    if not h.max() > 0:
        raise cases_mod.CaseError("the case has no water for the 1-D model (reservoir, tailwater or fluid blocks)")
    drop = float(np.max(grid.bed) - np.min(grid.bed))
    speed = WAVE_SPEED_FACTOR * math.sqrt(g * (h_max + drop))
    # the SPH models' outputs (driver.schedule): at the same times, the last at t_end
    dt, output_every, n_outputs = driver.schedule(case.time["t_end"], case.time["output_interval"],
                                                  opts["cfl"] * grid.dx / speed)
    dtype = jnp.float64 if case.time["precision"] == "float64" else jnp.float32
    with precision.scope(dtype):
        init = State(jnp.asarray(grid.width * h, dtype), jnp.zeros(grid.x.size, dtype), jnp.zeros((), dtype))
    lo, hi = case.output["profile_x"] or (case.domain["x"] if case.channel_geometry is None
                                           else (grid.faces[0], grid.faces[-1]))
    names, gxy = cases_mod.gauge_positions(case)
    sx, sy, inside = simulate.section_grid(case)
    return Setup(case, grid, init, float(dt), output_every, n_outputs, friction or friction_law(case), float(g),
                 float(case.physics["rho0"]), h_max, np.linspace(lo, hi, case.output["profile_points"]),
                 names, np.asarray(gxy)[:, 0] if len(names) else np.zeros(0), sx, sy, inside, per_width)


# ----------------------------------------------------------------------------
# The scheme
# ----------------------------------------------------------------------------

def hll_flux(h_l, u_l, h_r, u_r, g, dry):
    """HLL flux per unit width (mass m^2/s, momentum m^3/s^2) between two states.

    Wave speeds: Einfeldt's min/max of u -+ c where both sides are wet; against a dry side
    the exact dry-front speeds u_l + 2 c_l (or u_r - 2 c_r) of the Riemann problem."""
    c_l, c_r = jnp.sqrt(g * h_l), jnp.sqrt(g * h_r)
    wet_l, wet_r = h_l > dry, h_r > dry
    s_l = jnp.where(wet_l & wet_r, jnp.minimum(u_l - c_l, u_r - c_r), jnp.where(wet_r, u_r - 2.0 * c_r, u_l - c_l))
    s_r = jnp.where(wet_l & wet_r, jnp.maximum(u_l + c_l, u_r + c_r), jnp.where(wet_l, u_l + 2.0 * c_l, u_r + c_r))
    q_l, q_r = h_l * u_l, h_r * u_r
    f_l = (q_l, q_l * u_l + 0.5 * g * h_l * h_l)
    f_r = (q_r, q_r * u_r + 0.5 * g * h_r * h_r)
    u_ = (h_l, q_l), (h_r, q_r)
    span = jnp.where(s_r - s_l > 0, s_r - s_l, 1.0)

    def mid(k):
        return (s_r * f_l[k] - s_l * f_r[k] + s_l * s_r * (u_[1][k] - u_[0][k])) / span

    out = []
    for k in range(2):
        both_dry = ~(wet_l | wet_r)
        val = jnp.where(s_l >= 0, f_l[k], jnp.where(s_r <= 0, f_r[k], mid(k)))
        out.append(jnp.where(both_dry, 0.0, val))
    return out[0], out[1]


def _velocity(h, q_per_width, dry):
    """u = q / h, zero in dry cells, desingularised (Kurganov & Petrova 2007) near dryness."""
    h4 = h**4
    return jnp.sqrt(2.0) * h * q_per_width / jnp.sqrt(h4 + jnp.maximum(h4, dry**4))


def _make_update(s: Setup):
    """``update(state, coefficient) -> (state, Courant number of the input state)``."""
    gr = s.grid
    dt, dx, g = s.dt, gr.dx, s.g
    dtype = s.initial.area.dtype
    b = jnp.asarray(gr.width, dtype)
    # the width the friction sees: per unit width there are no side walls (a wide channel, R = h)
    b_walls = jnp.full_like(b, jnp.inf) if s.per_width else b
    z = jnp.asarray(gr.bed, dtype)
    dry = DRY_DEPTH_FRACTION * s.h_max

    def ghosts(h, u):
        """Boundary cells: a wall reflects (u -> -u), an open end passes the state on."""
        hl = jnp.concatenate([h[:1], h, h[-1:]])
        ul = jnp.concatenate([-u[:1] if gr.upstream_wall else u[:1], u, -u[-1:] if gr.downstream_wall else u[-1:]])
        bl = jnp.concatenate([b[:1], b, b[-1:]])
        zl = jnp.concatenate([z[:1], z, z[-1:]])
        return hl, ul, bl, zl

    def fluxes(st: State):
        """The faces' fluxes of a state: (h, u, the Courant number, the volume flux (N+1,)
        m^3/s, the momentum flux, and the faces' left/right depths and widths)."""
        h = st.area / b
        u = _velocity(h, st.discharge / b, dry)
        courant = jnp.max(jnp.abs(u) + 2.0 * jnp.sqrt(g * h)) * dt / dx
        hg, ug, bg, zg = ghosts(h, u)
        hL, hR, uL, uR = hg[:-1], hg[1:], ug[:-1], ug[1:]
        bL, bR, zL, zR = bg[:-1], bg[1:], zg[:-1], zg[1:]
        zs, bs = jnp.maximum(zL, zR), jnp.minimum(bL, bR)
        hsL = jnp.maximum(hL + zL - zs, 0.0)
        hsR = jnp.maximum(hR + zR - zs, 0.0)
        fm, fq = hll_flux(hsL, uL, hsR, uR, g, dry)
        return h, u, courant, bs * fm, bs * fq, (hL, hR, hsL, hsR, bL, bR, bs)

    def update(st: State, coefficient):
        """(the next state, the Courant number max(|u| + 2c) dt/dx of this one)."""
        h, u, courant, mass, mom, (hL, hR, hsL, hsR, bL, bR, bs) = fluxes(st)  # mass: (N+1,) m^3/s
        # each side's section pushes on the part of the face that is wall or bed step
        mom_left_cell = mom + 0.5 * g * (bL * hL * hL - bs * hsL * hsL)  # the face as the right face of L
        mom_right_cell = mom + 0.5 * g * (bR * hR * hR - bs * hsR * hsR)  # ... as the left face of R
        area = st.area - dt / dx * (mass[1:] - mass[:-1])
        q = st.discharge - dt / dx * (mom_left_cell[1:] - mom_right_cell[:-1])
        area = jnp.maximum(area, 0.0)  # round-off below zero in a drying cell
        # friction, implicit in Q: dQ/dt = -k Q with k from the law at the new depth and speed
        hn = area / b
        un = jnp.abs(_velocity(hn, q / b, dry))
        k = s.friction.rate(coefficient, hn, un, b_walls, g, dry)
        q = q / (1.0 + dt * k)
        q = jnp.where(area / b > dry, q, 0.0)
        out = st.outflow + dt * (jnp.where(gr.downstream_wall, 0.0, mass[-1])
                                 - jnp.where(gr.upstream_wall, 0.0, mass[0]))
        return State(area, q, out), courant

    update.fluxes = fluxes
    return update


def make_step(s: Setup):
    """Pure ``step(state, coefficient) -> state`` of one time step (forward Euler with the
    first-order fluxes); ``coefficient``, the friction law's (Manning n in s m^-1/3, or bvis),
    may be traced (differentiable)."""
    update = _make_update(s)
    return lambda st, coefficient: update(st, coefficient)[0]


def make_advance(s: Setup, n_steps: int):
    """Jitted ``advance(state, coefficient) -> (state, max Courant number over the steps)``
    (each step's, from the velocities it computes anyway)."""
    update = _make_update(s)

    def advance(st, coefficient):
        def body(carry, _):
            c, cmax = carry
            c, courant = update(c, coefficient)
            return (c, jnp.maximum(cmax, courant)), None

        (st, cmax), _ = jax.lax.scan(body, (st, jnp.zeros((), st.area.dtype)), None, length=n_steps)
        return st, cmax

    return compiler.jit(advance)


def nearest_faces(s: Setup, x) -> np.ndarray:
    """(P,) index of the cell face nearest each x (m): where a section's discharge is read."""
    x = np.asarray(x, float)
    return np.abs(s.grid.faces[None, :] - x[:, None]).argmin(-1) if x.size else np.zeros(0, int)


def at_points(s: Setup, name: str, x, dry=np.nan):
    """``fn(state) -> (P,)``: the located record ``name`` at axis positions ``x`` (P,) (m):
    "depth" and "gauge_velocity" (the section-mean velocity, ``dry`` in a dry cell)
    interpolated between cell centres, "discharge" the scheme's own volume flux through the
    face nearest x."""
    dtype = s.initial.area.dtype
    xc = jnp.asarray(s.grid.x, dtype)
    b = jnp.asarray(s.grid.width, dtype)
    px = jnp.asarray(np.asarray(x, float), dtype)
    dry_depth = DRY_DEPTH_FRACTION * s.h_max
    if name == "depth":
        return lambda st: jnp.interp(px, xc, st.area / b)
    if name == "gauge_velocity":
        def velocity(st):
            h = st.area / b
            return jnp.interp(px, xc, jnp.where(h > dry_depth, _velocity(h, st.discharge / b, dry_depth), dry))

        return velocity
    if name == "discharge":
        fluxes, face = _make_update(s).fluxes, nearest_faces(s, x)
        return lambda st: fluxes(st)[3][face]
    raise ValueError(f"observable {name!r} at points: accepted 'depth', 'discharge', 'gauge_velocity'")


def make_observe(s: Setup, user_observables=()):
    """Jitted records of a state (:data:`jaxsph.observables.RECORDS`: axis depth on the
    profile, gauges, front, discharge through sections, masses, energy; the user's
    observables, ``fn(state, friction coefficient)``). A section's discharge is the scheme's
    own volume flux through the cell face nearest its x, its upstream volume the cells'
    before that face: the update changes the one by dt times the other."""
    dtype = s.initial.area.dtype
    xc = jnp.asarray(s.grid.x, dtype)
    b = jnp.asarray(s.grid.width, dtype)
    z = jnp.asarray(s.grid.bed, dtype)
    px = jnp.asarray(s.profile_x, dtype)
    gx = jnp.asarray(s.gauge_x, dtype)
    sx = jnp.asarray(s.section_x, dtype)
    right = jnp.asarray(s.grid.faces[1:], dtype)
    dry = DRY_DEPTH_FRACTION * s.h_max
    rho0, g, dx = s.rho0, s.g, s.grid.dx
    discharge = at_points(s, "discharge", s.section_x)
    gauge_velocity = at_points(s, "gauge_velocity", s.gauge_x)
    face = nearest_faces(s, s.section_x)
    before = jnp.asarray(np.arange(s.grid.x.size)[None, :] < face[:, None], dtype)  # (S, N) cells upstream
    user = observables.check_user(user_observables)
    coefficient = jnp.asarray(s.friction.coefficient, dtype)

    def observe(st: State):
        h = st.area / b
        u = _velocity(h, st.discharge / b, dry)
        wet = h > FRONT_DEPTH_FRACTION * s.h_max
        front = jnp.max(jnp.where(wet, right, s.grid.faces[0]))
        vol = st.area * dx
        return {
            "discharge": discharge(st),
            "upstream_volume": before @ vol,
            "gauge_velocity": gauge_velocity(st),
            **observables.user_records(user, st, coefficient),
            "depth": jnp.interp(px, xc, h),
            "gauge_depth": jnp.interp(gx, xc, h),
            "depth_section": jnp.interp(sx, xc, h),  # (sections,): one value across a 1-D section
            "front_x": front,
            "total_mass": rho0 * jnp.sum(vol),
            "outflow_mass": rho0 * st.outflow,
            "kinetic_energy": 0.5 * rho0 * jnp.sum(vol * u * u),
            "potential_energy": rho0 * g * jnp.sum(vol * (z + 0.5 * h)),
            "max_speed": jnp.max(jnp.abs(u)),
        }

    return compiler.jit(observe)


class OneDError(driver.SimulationError):
    """A 1-D run that cannot go on (Courant limit exceeded, non-finite state, interrupted);
    ``partial`` holds the outputs computed before."""


def program(s: Setup, observables_=()) -> driver.Program:
    """The 1-D run of ``s`` as the driver takes it: the carry is the 1-D state; a chunk that
    ends non-finite or above MAX_COURANT is a fault. observables_: the user's
    :class:`jaxsph.observables.Observable` s (``fn(state, friction coefficient)``)."""
    with precision.scope(s.initial.area.dtype):
        return _program(s, observables.check_user(observables_))


def _program(s, user):
    advance = make_advance(s, s.output_every)
    observe = make_observe(s, user)
    coefficient = jnp.asarray(s.friction.coefficient, s.initial.area.dtype)
    worst = [0.0]  # the largest Courant number so far

    def compile_(state, step):
        exe = compiler.compiled(advance, state, coefficient)
        return lambda state, step: exe(state, coefficient)

    def check(start, end, cmax, step, attempt, counters):
        cmax = float(cmax)
        bad = not (np.isfinite(cmax) and bool(np.all(np.isfinite(np.asarray(end.area)))))
        if bad or cmax > MAX_COURANT:
            what = "a non-finite state" if bad else f"Courant number {cmax:.3g} > {MAX_COURANT}"
            return driver.Fault(f"1-D run stopped in the output interval ending at t = "
                                f"{(step + s.output_every) * s.dt:.6g} s: {what} (dt = {s.dt:.3g} s from 2 sqrt(g H); "
                                f"lower oned.cfl); results up to t = {step * s.dt:.6g} s are kept")
        worst[0] = max(worst[0], cmax)
        return None

    def dataset(times, records, snaps, meta):
        return make_dataset(s, times, records, meta["wall_time_s"], meta["compile_time_s"], meta["n_steps"],
                            worst[0], meta["status"], user)

    return driver.Program(dt=s.dt, output_every=s.output_every, n_outputs=s.n_outputs, particles=s.grid.x.size,
                          dtype=s.initial.area.dtype,
                          init=lambda: s.initial, compile=compile_, check=check, observe=observe,
                          dataset=dataset, unit="cell")


def run(case: cases_mod.Case | str, *, dx: float | None = None, progress: bool = False,
        setup_: Setup | None = None, return_state: bool = False, on_output=None, observables=()):
    """Run the 1-D model of a case to its end time; the result Dataset has the SPH runs'
    layout (``depth(time, x)``, ``gauge_depth``, ``front_x``, ``depth_section``, masses,
    energies) with ``model = "1-D Saint-Venant"``; on_output and observables as in
    :func:`jaxsph.simulate.run` (a 1-D observable's ``fn(state, friction coefficient)``). Raises :class:`OneDError` (a
    :class:`jaxsph.driver.SimulationError`) on a fault, with the outputs so far in ``.partial``."""
    s = setup_ or setup(case, dx=dx)
    try:
        ds, state = driver.run(program(s, observables), progress=progress, on_output=on_output)
    except driver.Interrupted:  # a stop, not a fault of the model
        raise
    except driver.SimulationError as err:
        raise OneDError(str(err), partial=err.partial, step=err.step, time=err.time) from None
    return (ds, state) if return_state else ds


def make_dataset(s: Setup, times, records, wall, compile_s, n_steps, courant, status, user=()):
    """The result Dataset (CF-style attributes), the SPH runs' variable names and units."""
    import xarray as xr

    from .._version import __version__
    from ..io import files as io

    case = s.case
    a = io.cf_attrs
    t = np.asarray(times, float)
    def across(sec):  # one value across a 1-D section, NaN outside its width
        sec = np.asarray(sec).reshape(len(s.section_x))
        return np.where(s.section_inside, sec[:, None], np.nan) if len(s.section_x) else np.zeros((0, len(s.section_y)))

    records = [dict(r, depth_section=across(r["depth_section"])) for r in records]
    coords = {
        "time": ("time", t, a("s", "time after the gate is removed", standard_name="time", axis="T")),
        "x": ("x", s.profile_x, a("m", "distance along the channel axis", axis="X")),
        "gauge": ("gauge", np.asarray(s.gauge_names, dtype=object), {"long_name": "gauge name"}),
        "gauge_x": ("gauge", s.gauge_x, a("m", "gauge position along the channel")),
        "section_x": ("section", np.asarray(s.section_x, float), a("m", "cross-section position along the channel")),
        "y": ("y", np.asarray(s.section_y, float), a("m", "distance across the channel from its axis", axis="Y")),
    }
    per = ("total_mass", "outflow_mass", "kinetic_energy", "potential_energy", "discharge", "upstream_volume") \
        if s.per_width else ()
    notes = {"depth": "1-D: the section's depth", "gauge_depth": "1-D: the section's depth",
             "front_x": f"downstream-most cell deeper than {FRONT_DEPTH_FRACTION:g} H",
             "depth_section": "1-D: the section's depth", "max_speed": "1-D: the largest section-mean speed",
             "discharge": "1-D: the scheme's flux through the cell face nearest the section",
             "upstream_volume": "1-D: the cells upstream of that face",
             "gauge_velocity": "1-D: the section-mean velocity"}
    if s.per_width:
        notes.update({k: "per unit width" for k in ("total_mass", "discharge", "upstream_volume")})
    names = [n for n in observables.RECORDS if n in records[0]]
    data = observables.variables(records, names, per_width=per, notes=notes, extra=user,
                                 shapes={"gauge_depth": (-1,), "depth_section": (len(s.section_x), len(s.section_y))})
    attrs = {
        "Conventions": io.CONVENTIONS,
        "title": f"jaxsph result: {case.name}",
        "institution": "jaxsph",
        "source": f"jaxsph {__version__} (1-D Saint-Venant, HLL with hydrostatic reconstruction)",
        **io.provenance(),
        "references": "Audusse et al. (2004), SIAM J. Sci. Comput. 25(6); " + io.provenance()["references"],
        "model": "1-D Saint-Venant",
        "case": case.name,
        "case_description": case.description,
        "case_source": case.source,
        "case_toml": case.to_toml(),
        "dimensions": 1,
        "cell_size_m": s.grid.dx,
        "cells": int(s.grid.x.size),
        "friction_law": s.friction.kind,
        "friction_coefficient": float(s.friction.coefficient),
        "friction_coefficient_units": s.friction.units,
        **({"manning_n": float(s.friction.coefficient)} if s.friction.kind == "manning" else
           {"friction_model": s.friction.model, "bvis": float(s.friction.coefficient),
            "h_over_d": s.friction.h_over_d}),
        "rho0_kg_m3": s.rho0,
        "dt_s": s.dt,
        "max_courant_number": float(courant),
        "n_steps": int(n_steps),
        "wall_time_s": float(wall),
        "compile_time_s": float(compile_s),
        "cell_steps_per_s": s.grid.x.size * n_steps / wall if wall > 0 else 0.0,
        "precision": case.time["precision"],
        "status": status,
    }
    return observables.selected(observables.derived(xr.Dataset(data, coords=coords, attrs=attrs), case), case)
