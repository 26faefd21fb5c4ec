"""Running a case with the SPH model (2-D width-averaged or 3-D): its observables and the
:class:`jaxsph.driver.Program` that :func:`jaxsph.driver.run` runs.

Per output interval one compiled chunk (:func:`jaxsph.stepping.make_advance`) runs a fixed
number of steps; afterwards the driver checks the neighbour buffer (overflow -> re-allocate
from the chunk's start state and run the chunk again, so an overflow never changes a
result) and the fault record (NaN/Inf, a particle behind a wall -> stop with a
diagnostic, keeping what was computed). A particle that leaves the box through a face that
is not a wall (a splash over an open top) is no fault: it leaves the particle set and is
counted (``escaped_mass``, :mod:`jaxsph.outflow`).

The set-up (:func:`setup`), the step (:func:`make_step`) and the faults are in their own
modules (:mod:`jaxsph.setups`, :mod:`jaxsph.stepping`, :mod:`jaxsph.faults`); their public
names are here too, as the SPH model's interface.
"""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import xarray as xr

from .._version import __version__
from ..io import cases as cases_mod, files as io
from ..loop import compiler, driver, precision
from ..loop.driver import (MAX_REALLOCATIONS, Interrupted, Progress,  # noqa: F401  (the model's interface)
                           SimulationError)
from ..particles import neighbors as nb_mod
from ..particles.state import Params, ParticleState
from ..physics import depth as depth_mod, walls as walls_mod, width as width_mod
from . import observables as observables_mod
from .faults import FAULT_BEHIND_WALL, FAULT_NONFINITE, FAULT_OUTSIDE, fault_check, fault_message  # noqa: F401
from .outflow import escaped, warn_if_escaped
from .setups import (DT_TOLERANCE, Setup, grown_wall_capacity, initial_neighbors, params_from_case,  # noqa: F401
                     section_grid, section_of, setup, wall_capacity)
from .stepping import make_advance, make_step, scan_steps  # noqa: F401

__all__ = ["FAULT_BEHIND_WALL", "FAULT_NONFINITE", "FAULT_OUTSIDE", "DT_TOLERANCE", "MAX_REALLOCATIONS",
           "Interrupted", "Progress", "Setup", "SimulationError", "check_chunk", "fault_check", "fault_message", "make_advance", "make_dataset", "make_observe",
           "make_step", "observe_points", "at_points", "volumes", "depth_of", "params_from_case", "program", "run", "scan_steps", "section_grid", "section_of", "setup",
           "grown_wall_capacity", "wall_capacity"]


def depth_of(model):
    """``depth(points, state, params) -> (P,)``: the water depth (m) at ``points`` (P, dim - 1)
    from the kernel sums of Eqs. 10-11 (:func:`jaxsph.depth.depth_at`, the walls' kernel
    volume included; a width-averaged model's particles at their section's local mass)."""
    def depth(points, state: ParticleState, params: Params):
        h = params.astype(state.position.dtype).h_over_d * model.d
        m_local = width_mod.local_mass(state.mass, state.position, model.section)
        return depth_mod.depth_at(points, state.position, m_local, state.active, rho0=model.rho0, h=h,
                                  dim=model.dim, walls=model.walls, d=model.d)

    return depth


def volumes(model, state: ParticleState):
    """Each particle's (column, width-integrated) volume (N,) (m^3; per metre of width in a
    2-D model without one): the local mass over rho0 that the kernel means of a column weigh
    with (as the depth's), and the volume of the channel it stands for (a 2-D particle: times
    the width b(x) of its section); zero for an inactive slot."""
    m = jnp.where(state.active, state.mass, 0.0)
    column = width_mod.local_mass(m, state.position, model.section) / model.rho0
    if model.dim == 3 or model.section is None:
        return column, column
    return column, column * width_mod.width(model.section, state.position[:, 0])


def at_points(model, name: str, dry=jnp.nan):
    """``fn(points, state, params) -> (P,)``: the located record ``name`` ("depth",
    "discharge" through sections at the points' x, "gauge_velocity", ``dry`` where no water
    is) at horizontal ``points`` (P, dim - 1) (:mod:`jaxsph.observables`)."""
    if name == "depth":
        return depth_of(model)
    if name not in ("discharge", "gauge_velocity"):
        raise ValueError(f"observable {name!r} at points: accepted 'depth', 'discharge', 'gauge_velocity'")

    def fn(points, state: ParticleState, params: Params):
        h = params.astype(state.position.dtype).h_over_d * model.d
        column, volume = volumes(model, state)
        if name == "discharge":
            return observables_mod.section_flux(points[:, 0], state.position[:, 0], state.velocity[:, 0], volume, h)[0]
        return observables_mod.depth_averaged_velocity(points, state.position[:, : model.dim - 1],
                                                       state.velocity[:, 0], column, h, dry)

    return fn


def observe_points(setup_: Setup, points, observable: str = "depth"):
    """Pure ``observe(state, params) -> {observable: (P,), "front_x": ()}``: the located record
    ``observable`` ("depth", "discharge", "gauge_velocity") at ``points`` (P, >= dim - 1;
    their first dim - 1 coordinates, m) and the wave front (m): what a calibration compares,
    so a dry point's velocity is 0 (still water), not the records' NaN."""
    model = setup_.model
    pts = jnp.asarray(np.asarray(points)[:, : model.dim - 1], setup_.dtype)
    value = at_points(model, observable, dry=0.0)
    return lambda state, params: {observable: value(pts, state, params),
                                  "front_x": depth_mod.wave_front(state.position[:, 0], state.active, model.d)}


def make_observe(setup_: Setup, user_observables=()):
    """Jitted records of one state (dict of arrays; :data:`jaxsph.observables.RECORDS`, and
    the user's :class:`jaxsph.observables.Observable` s, ``fn(state, params)``)."""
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
    sections = jnp.asarray(setup_.section_x, setup_.dtype)
    user = observables_mod.check_user(user_observables)

    depth = depth_of(model)

    def observe(state: ParticleState, params: Params):
        dep = lambda pts: depth(pts, state, params)
        act = state.active
        m = jnp.where(act, state.mass, 0.0)
        front = depth_mod.wave_front(state.position[:, 0], act, d)
        gone = escaped(state, model, setup_.domain)
        h = params.astype(state.position.dtype).h_over_d * d
        column, volume = volumes(model, state)
        discharge, upstream = observables_mod.section_flux(sections, state.position[:, 0], state.velocity[:, 0], volume, h)
        gauge_u = observables_mod.depth_averaged_velocity(gauges, state.position[:, : dim - 1], state.velocity[:, 0],
                                                          column, h)
        return {
            "discharge": discharge,
            "upstream_volume": upstream,
            "gauge_velocity": gauge_u,
            **observables_mod.user_records(user, state, params),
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


def check_chunk(builder, dt: float):
    """The driver's ``check`` of a chunk of :func:`make_advance` whose carry starts with
    (state, neighbour list) (further items pass through): an overflowed list is re-allocated
    where it was built and the chunk redone; a fault stops the run with its diagnostic."""
    def check(start, end, report, step, attempt, counters):
        f_step = int(report[0])
        if builder.overflowed(end[1]) and not (attempt >= 1 and f_step >= 0):
            # the chunk's pairs were incomplete: re-size where the list was built and redo it (a fault
            # that survives a re-allocation is real: NaN positions also overflow the cell list); a
            # refitted list that overflowed is counted and refits pause (neighbors.refit_overflowed)
            nb_mod.refit_overflowed(counters, step)
            nbrs = builder.reallocate(start[1], extra_capacity=int(2 ** attempt))
            return driver.Redo((start[0], nbrs, *start[2:]))
        if f_step >= 0:
            bad = np.flatnonzero(np.asarray(report[2]))
            return driver.Fault(fault_message(f_step, dt, int(report[1]), bad, end[0], step * dt), f_step, bad)
        return None

    return check


def program(s: Setup, *, snapshots: bool = False, observables=()) -> driver.Program:
    """The run of ``s`` as the driver takes it: the carry is (state, neighbour list).
    observables: the user's :class:`jaxsph.observables.Observable` s, recorded beside the
    built-in ones."""
    with precision.scope(s.dtype):
        return _program(s, snapshots, observables_mod.check_user(observables))


def _program(s, snapshots, user):
    params = s.params
    observe = make_observe(s, user)
    builder = s.builder
    n = s.initial.position.shape[0]
    advances = {}
    # the wall tables' near-wall buffer follows its content (setups.grown_wall_capacity): 0 = as set up
    slots = {"near_wall_slots": 0}
    near_count = compiler.jit(lambda x: walls_mod.near_wall_count(x, s.model.walls, s.model.h_over_d_max * s.model.d))

    def advance_for(capacity):
        if capacity not in advances:
            model = s.model if not capacity else dataclasses.replace(s.model, wall_capacity=capacity)
            advances[capacity] = make_advance(model, s.domain, s.builder, s.dt, s.output_every)
        return advances[capacity]

    def init():
        return s.initial, initial_neighbors(builder, s.initial.position, s.model.d, s.initial.active)

    def compile_(carry, step):
        state, nbrs = carry
        advance = advance_for(slots["near_wall_slots"])
        exe = compiler.compiled(advance, state, nbrs, params, jnp.asarray(step, jnp.int32), jnp.asarray(step == 0))

        def chunk(carry, step):
            state, nbrs, *report = exe(*carry, params, jnp.asarray(step, jnp.int32), jnp.asarray(step == 0))
            return (state, nbrs), report

        return chunk

    def after_output(carry, chunk, counters):
        """A near-wall buffer about to be outgrown grows (compiled again): past it the wall
        tables fall back to every particle, exact but slower (walls.wall_geometry). The list,
        sized for the initial water, is sized anew for the water as it is where that pays
        (neighbors.refit_at_output): a column that collapses into a thin layer lists fewer
        pairs per particle."""
        state, nbrs = carry
        now = (chunk + 1) * s.output_every
        fitted = nb_mod.refit_at_output(builder, nbrs, state.position, state.active, counters, step=now,
                                        remaining_steps=s.output_every * s.n_outputs - now,
                                        output_every=s.output_every)
        cap = slots["near_wall_slots"] or s.model.wall_capacity
        # n: every particle (no buffer)
        grown = cap if cap is None else (grown_wall_capacity(int(near_count(state.position)), cap, n) or n)
        if grown == cap and fitted is None:
            return None
        if grown != cap:
            slots["near_wall_slots"] = counters["near_wall_slots"] = grown
        return state, nbrs if fitted is None else fitted

    def join(state, lists, counters):
        slots["near_wall_slots"] = counters.get("near_wall_slots", 0)
        return state, lists["nb"]

    def snapshot(carry):
        st = carry[0]
        return jax.device_get({"position": st.position, "velocity": st.velocity, "density": st.density,
                               "active": st.active})

    def dataset(times, records, snaps, meta):
        return make_dataset(s, times, records, snaps, meta, user)

    def finish(ds, carry):
        warn_if_escaped(ds)
        return ds

    restartable = driver.Restartable(
        builders={"nb": builder}, split=lambda c: (c[0], {"nb": c[1]}), join=join,
        template=s.initial, case_toml=s.case.to_toml(), params=params.as_dict())
    return driver.Program(dt=s.dt, output_every=s.output_every, n_outputs=s.n_outputs, dtype=s.dtype,
                          particles=int(np.sum(np.asarray(s.initial.active))), init=init, compile=compile_,
                          check=check_chunk(builder, s.dt), observe=lambda c: observe(c[0], params), dataset=dataset,
                          snapshot=snapshot if snapshots else None, after_output=after_output, finish=finish,
                          restart=restartable, counters=("near_wall_slots", *nb_mod.refit_counters()))


def run(case: cases_mod.Case | str, params: Params | None = None, *, progress: bool = False,
        setup_: Setup | None = None, snapshots: bool | None = None, return_state: bool = False,
        checkpoint=None, resume: bool = False, on_output=None, observables=()):
    """Run a case to its end time; returns the result ``xarray.Dataset``
    (and the final :class:`ParticleState` with ``return_state=True``).

    checkpoint: a :class:`jaxsph.restart.Checkpoint` (restart file every N outputs and on
    interruption); with ``resume=True`` the run continues from that file when it exists,
    and gives the uninterrupted run's result bit for bit. on_output: ``on_output(index,
    time, record)`` after each output (:func:`jaxsph.driver.run`). observables: records of
    the user's own (:class:`jaxsph.observables.Observable`, ``fn(state, params)`` of a
    :class:`ParticleState` and :class:`Params`), written beside the built-in ones.

    Raises :class:`SimulationError` on a blow-up or an interruption (KeyboardInterrupt), with
    the outputs so far in ``.partial``.
    """
    if isinstance(case, str):
        case = cases_mod.load_case(case)
    s = setup_ or setup(case, params)
    snaps = case.output["snapshots"] if snapshots is None else snapshots
    ds, (state, _) = driver.run(program(s, snapshots=bool(snaps), observables=observables), progress=progress, checkpoint=checkpoint,
                                resume=resume, on_output=on_output)
    return (ds, state) if return_state else ds


def _datum_coords(setup_: Setup) -> dict:
    """Coordinates saying what the depth profile (on the axis) and the gauges measure from:
    the bed, or the top of a solid under the point (an obstacle's: :meth:`jaxsph.physics.solids.Solids.datum`)."""
    case, dim = setup_.case, setup_.model.dim
    chan = case.channel_geometry
    bed = (lambda x: np.asarray(chan.bed(x), float)) if chan is not None else \
        (lambda x: np.full(np.shape(x), case.domain["z"][0], float))
    profile = setup_.profile_x[:, None] if dim == 2 else np.stack([setup_.profile_x, 0 * setup_.profile_x], -1)
    zp, zg = bed(setup_.profile_x), bed(setup_.gauge_xy[:, 0])
    lp, lg = ["bed"] * len(zp), ["bed"] * len(zg)
    for solids in setup_.model.walls.solids:
        zp, lp = solids.datum(profile, zp, lp)
        zg, lg = solids.datum(setup_.gauge_xy, zg, lg)
    what = "elevation the depth is measured from: the top of an obstacle under the point, else the bed"
    return {"datum_z": ("x", zp, io.cf_attrs("m", what)),
            "datum": ("x", np.asarray(lp, dtype=object), {"long_name": "what the depth on the axis is measured from"}),
            "gauge_datum_z": ("gauge", zg, io.cf_attrs("m", what)),
            "gauge_datum": ("gauge", np.asarray(lg, dtype=object),
                            {"long_name": "what the gauge's depth is measured from"})}


def make_dataset(setup_: Setup, times, records, snapshots, meta, user=()) -> xr.Dataset:
    """The result Dataset of an SPH run from its per-output records (``observe``), particle
    snapshots and the driver's ``meta``: CF attributes, the case, parameters and version."""
    case, model, params = setup_.case, setup_.model, setup_.params
    dim = model.dim
    per_width = dim == 2
    # a width-averaged model whose b(x) enters the dynamics: masses per metre of its reference width
    per = "per metre of the reference width" if width_mod.is_dynamic(model.section) else "per unit width"
    stack = lambda key: np.stack([np.asarray(r[key]) for r in records])
    t = np.asarray(times, float)
    coords = {
        "time": ("time", t, io.cf_attrs("s", "time after the gate is removed", standard_name="time", axis="T")),
        "x": ("x", setup_.profile_x, io.cf_attrs("m", "distance along the channel axis", axis="X")),
        "gauge": ("gauge", np.asarray(setup_.gauge_names, dtype=object), {"long_name": "gauge name"}),
        "gauge_x": ("gauge", setup_.gauge_xy[:, 0] if len(setup_.gauge_names) else np.zeros(0),
                    io.cf_attrs("m", "gauge position along the channel")),
    }
    coords["section_x"] = ("section", np.asarray(setup_.section_x, float),
                           io.cf_attrs("m", "cross-section position along the channel"))
    coords["y"] = ("y", np.asarray(setup_.section_y, float), io.cf_attrs("m", "distance across the channel from its axis",
                                                                  axis="Y"))
    chan = setup_.case.channel_geometry
    if any(s.RAISES_DATUM for s in model.walls.solids) or (chan is not None and not chan.planar):
        coords.update(_datum_coords(setup_))  # over an obstacle from its top, over a profiled bed from the local bed
    if dim == 3:
        coords["gauge_y"] = ("gauge", setup_.gauge_xy[:, 1] if len(setup_.gauge_names) else np.zeros(0),
                             io.cf_attrs("m", "gauge position across the channel"))
    names = [n for n in observables_mod.RECORDS if n in records[0]]
    masses = ("total_mass", "outflow_mass", "escaped_mass", "kinetic_energy", "potential_energy")
    widthless = ("discharge", "upstream_volume") if model.section is None else ()
    notes = {"front_x": "foremost particle edge"}
    if per_width:
        notes.update({k: per for k in ("total_mass", "outflow_mass", "escaped_mass")})
        notes["depth_section"] = "2-D: the width-averaged axis depth"
    if widthless:
        notes.update({k: "per unit width: the case gives no width" for k in widthless})
    data = observables_mod.variables(
        records, names, per_width=(masses if per_width else ()) + widthless, notes=notes, extra=user,
        shapes={"gauge_depth": (-1,), "depth_section": (len(setup_.section_x), len(setup_.section_y))})
    if snapshots:
        axes = ["x", "y", "z"][:3] if dim == 3 else ["x", "z"]
        coords["component"] = ("component", np.asarray(axes, dtype=object))
        data["particle_position"] = (("time", "particle", "component"),
                                     np.stack([s["position"] for s in snapshots]), io.cf_attrs("m", "particle position"))
        data["particle_velocity"] = (("time", "particle", "component"),
                                     np.stack([s["velocity"] for s in snapshots]),
                                     io.cf_attrs("m s-1", "particle velocity"))
        data["particle_density"] = (("time", "particle"), np.stack([s["density"] for s in snapshots]),
                                    io.cf_attrs("kg m-3", "particle density"))
        data["particle_active"] = (("time", "particle"),
                                   np.stack([s["active"] for s in snapshots]).astype(np.int8),
                                   {"long_name": "slot in use", "flag_values": np.array([0, 1], np.int8),
                                    "flag_meanings": "inactive active"})
    wall = float(meta.get("wall_time_s", 0.0))
    n_particles = int(records[0]["active_particles"])
    n_steps = int(meta.get("n_steps", 0))
    # the particles stepped between outputs (mean of the counts at its ends): a run whose water
    # leaves, or a coupled run whose 3-D set fills, is not rated by its initial count
    active = stack("active_particles").astype(float)
    particle_steps = (float(np.sum(active[1:] + active[:-1])) * 0.5 * n_steps / (active.size - 1)
                      if active.size > 1 else 0.0)
    attrs = {
        "Conventions": io.CONVENTIONS,
        "title": f"jaxsph result: {case.name}",
        "institution": "jaxsph",
        "source": f"jaxsph {__version__} (Tis Isat WCSPH, Dzebo et al. 2013)",
        **io.provenance(),
        "case": case.name,
        "case_description": case.description,
        "case_source": case.source,
        "case_toml": case.to_toml(),
        "dimensions": dim,
        "particle_size_m": model.d,
        "smoothing_length_m": float(params.h_over_d) * model.d,
        "sound_speed_m_s": model.c_s,
        "rho0_kg_m3": model.rho0,
        "dt_s": setup_.dt,
        "n_steps": n_steps,
        "n_particles": n_particles,
        "wall_time_s": wall,
        "compile_time_s": float(meta.get("compile_time_s", 0.0)),
        "particle_steps_per_s": particle_steps / wall if wall > 0 else 0.0,
        "neighbor_reallocations": int(meta.get("reallocations", 0)),
        # the list sized anew for the water as it is (docs/physics.md, "Neighbours"), and how often
        # a list so sized overflowed (re-allocated like any)
        "list_refits": int(meta.get("list_refits", 0)),
        "refit_overflows": int(meta.get("refit_overflows", 0)),
        # the wall tables' near-wall buffer at the end (slots; the particle count: no buffer)
        "near_wall_slots": int(meta.get("near_wall_slots", 0) or model.wall_capacity or setup_.initial.position.shape[0]),
        "precision": case.time["precision"],
        "side_walls": str(model.side_walls),
        **({"side_walls_note": case.side_walls_note} if case.side_walls_note else {}),
        "section_reference_width_m": float(model.section.reference) if model.section is not None else float("nan"),
        "section_width_dynamics": int(width_mod.is_dynamic(model.section)),
        "status": str(meta.get("status", "complete")),
    }
    for k, v in params.as_dict().items():
        attrs[f"param_{k}"] = v
    return observables_mod.selected(observables_mod.derived(xr.Dataset(data, coords=coords, attrs=attrs), case), case)
