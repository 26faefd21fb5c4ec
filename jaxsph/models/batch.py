"""Several members of one case run as one compiled program: an ensemble in one batch.

Members differ in their initial particles (lattice realisations: the seed of the lattice
jitter) and in their parameters (avis, bvis, h/d); everything else -- model, domain, time
step, outputs -- is the case's and shared. The step is the SPH model's
(:func:`jaxsph.stepping.make_advance`), ``jax.vmap``-ped over a leading member axis, so one
program advances every member: the per-operation cost of a small run is paid once for the
batch, and its arrays are long enough to fill a CPU's vector units (or a GPU).

What the members share, and what that changes:

- the per-step branches -- rebuild the neighbour lists, evaluate the wall tables for every
  particle -- are taken by the batch as a whole (:mod:`jaxsph.collective`). A member then
  rebuilds its list at steps where it alone would not have; the pairs are the same, their
  order and so the round-off of its sums is not: a member agrees with its own single run to
  round-off (which the flow's particle-scale chaos amplifies over a long run, as any
  change of summation order does), not bit for bit;
- the buffers are one size for all: a member whose neighbour list overflows re-allocates
  the batch (every list in the largest buffers, re-built where it was built,
  :meth:`jaxsph.neighbors.CellListNeighbors.stackable`) and the chunk is redone;
- a member that blows up (NaN, a particle behind a wall) is reported and the others go
  on: its outputs are NaN from its fault on, its ``member_status`` says why, and its slot
  continues as a copy of a sound member (unrecorded) so that it costs no re-allocations.

Only the SPH model (2-D and 3-D) runs in batches, with the default ("cells") neighbour builder.
"""
from __future__ import annotations

import dataclasses
import functools
from typing import Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np
import xarray as xr

from ..io import cases as cases_mod
from ..loop import compiler, driver, precision
from ..particles.state import Params
from ..physics import walls as walls_mod
from . import observables, stepping
from .collective import AXIS
from .faults import fault_message
from .setups import Setup, grown_wall_capacity, initial_neighbors, params_from_case, setup


def stack(trees):
    """Pytrees of one structure (the members') as one with a leading member axis."""
    return jax.tree.map(lambda *xs: jnp.stack(xs), *trees)


def member(tree, k: int):
    """Member ``k`` of a pytree with a leading member axis."""
    return jax.tree.map(lambda x: x[k], tree)


@functools.lru_cache(maxsize=64)
def batched(model, builder):
    """The model and neighbour builder with their branches taken batch-wide (as they are where
    they already are). The batch's lists must be allocated by the returned builder: a list
    carries its builder's update function, and a batch's steps update it with this one. The
    same model and builder give the same pair (cached), so that programs of one case share
    their compilations."""
    if "batch_axis" not in {f.name for f in dataclasses.fields(builder)}:
        raise ValueError(f"a batch of members needs the 'cells' neighbour builder; this case's is "
                         f"{type(builder).__name__}")
    if model.batch_axis != AXIS:
        model = dataclasses.replace(model, batch_axis=AXIS)
    if builder.batch_axis != AXIS:
        builder = dataclasses.replace(builder, batch_axis=AXIS)
    return model, builder


@functools.lru_cache(maxsize=64)
def make_advance(model, domain, builder, dt: float, n_steps: int):
    """Jitted ``advance(states, lists, params, step0, start=False)`` of a batch: ``states``,
    ``lists`` (neighbour lists) and ``params`` with a leading member axis (B, ...), ``step0``
    and ``start`` shared (see :func:`jaxsph.stepping.make_advance`). Returns (states, lists,
    fault_step (B,), fault_code (B,), fault_mask (B, N)). The lists must come from
    :func:`batched`'s builder. Cached: the batches of one case (a calibration's iterations)
    compile their chunk once."""
    model_b, builder_b = batched(model, builder)
    one = stepping.make_advance(model_b, domain, builder_b, dt, n_steps)
    return compiler.jit(jax.vmap(one, in_axes=(0, 0, 0, None, None), axis_name=AXIS))


@functools.lru_cache(maxsize=64)
def _over_members(observe):
    """``observe(state, params)`` of one member, jitted over a batch's member axis (cached per function)."""
    return compiler.jit(jax.vmap(observe))


@functools.lru_cache(maxsize=64)
def _near_wall_counts(model):
    """(B,) particles within 2 h_max of a wall, per member (cached per model)."""
    return compiler.jit(jax.vmap(lambda x: walls_mod.near_wall_count(x, model.walls, model.h_over_d_max * model.d)))


@functools.lru_cache(maxsize=64)
def _with_wall_capacity(model, capacity: int):
    """``model`` with a near-wall buffer of ``capacity`` slots (0: as it is); one object per
    pair, so that the cached chunks are found again."""
    return model if not capacity else dataclasses.replace(model, wall_capacity=capacity)


def _check_members(setups: Sequence[Setup]):
    """Members must share everything but their initial particles; a clear error otherwise."""
    s0 = setups[0]
    for k, s in enumerate(setups[1:], 1):
        for what, a, b in (("dt", s.dt, s0.dt), ("output_every", s.output_every, s0.output_every),
                           ("n_outputs", s.n_outputs, s0.n_outputs), ("dtype", s.dtype, s0.dtype),
                           ("particle slots", s.initial.position.shape, s0.initial.position.shape)):
            if a != b:
                raise ValueError(f"batch member {k}: its {what} differs from member 0's ({a} vs {b}); "
                                 "the members of a batch differ only in their lattice and parameters")
        if _without_lattice(s.case) != _without_lattice(s0.case):
            raise ValueError(f"batch member {k}: its case ({s.case.name!r}) differs from member 0's "
                             f"({s0.case.name!r}) in more than the lattice's jitter and seed and the parameters; "
                             "the members of a batch differ only in their lattice and parameters")


def _without_lattice(case) -> str:
    """The case apart from what members may differ in: the lattice's jitter and seed and the
    parameters (:class:`jaxsph.Params`, physics table)."""
    raw = case.raw
    for key in ("jitter", "seed"):
        raw.get("particles", {}).pop(key, None)
    for key in Params.__dataclass_fields__:
        raw.get("physics", {}).pop(key, None)
    return cases_mod.dump_toml({k: v for k, v in raw.items() if v != {}})


@dataclasses.dataclass
class MemberFault:
    """Where member ``member`` of a batch blew up: the output it was recorded at and why."""

    member: int
    output: int
    message: str


def program(setups: Sequence[Setup], params: Sequence[Params] | None = None, *,
            observe: Callable | None = None, result: Callable | None = None, output_every: int | None = None,
            n_outputs: int | None = None) -> driver.Program:
    """The members ``setups`` (with ``params``, one per member; None: each set-up's) as one
    program for :func:`jaxsph.driver.run`; the carry is (states, neighbour lists), each with a
    leading member axis.

    observe(state, params) -> dict of arrays: one member's records at an output (pure, it is
    ``vmap``-ped; default: the SPH run's own, :func:`jaxsph.simulate.make_observe`).
    result(times, records, faults, meta) -> the program's result: ``records`` per member
    (a list of B lists of dicts), ``faults`` the :class:`MemberFault` list (default: one
    Dataset with a ``member`` dimension, :func:`member_dataset`). output_every, n_outputs:
    steps per output and outputs, where they differ from the set-ups' (a calibration's
    prediction grid). The compiled pieces are cached: programs of the same set-up's model and
    builder and the same ``observe`` function compile once.
    """
    setups = list(setups)
    if not setups:
        raise ValueError("a batch needs at least one member")
    _check_members(setups)
    with precision.scope(setups[0].dtype):
        return _program(setups, params, observe, result, output_every or setups[0].output_every,
                        n_outputs or setups[0].n_outputs)


def _program(setups, params, observe, result, output_every, n_outputs):
    s0 = setups[0]
    b_n = len(setups)
    params = [s.params for s in setups] if params is None else list(params)
    if len(params) != b_n:
        raise ValueError(f"params: {len(params)} parameter sets for {b_n} members; accepted: one per member")
    params_b = stack(params)
    model, builder = batched(s0.model, s0.builder)
    n = s0.initial.position.shape[0]
    if observe is None:
        from .simulate import make_observe

        observe = make_observe(s0)
    observe_b = _over_members(observe)
    slots = {"near_wall_slots": 0}
    near_count = _near_wall_counts(model)
    faults: list[MemberFault] = []
    copied: set = set()  # failed members whose slots already hold a sound member's copy
    recorded = [0]  # outputs recorded so far (the initial one included): the index of the next

    def advance_for(capacity):
        return make_advance(_with_wall_capacity(model, capacity), s0.domain, builder, s0.dt, output_every)

    def init():
        lists = [initial_neighbors(builder, s.initial.position, s.model.d, s.initial.active) for s in setups]
        return stack([s.initial for s in setups]), stack(builder.stackable(lists))

    def compile_(carry, step):
        exe = compiler.compiled(advance_for(slots["near_wall_slots"]),
                                *carry, params_b, jnp.asarray(step, jnp.int32), jnp.asarray(step == 0))

        def chunk(carry, step):
            states, lists, *report = exe(*carry, params_b, jnp.asarray(step, jnp.int32), jnp.asarray(step == 0))
            return (states, lists), report

        return chunk

    failed = lambda: {f.member for f in faults}

    def check(start, end, report, step, attempt, counters):
        f_step = np.asarray(report[0])
        over = np.atleast_1d(np.asarray(end[1].did_buffer_overflow))
        sound = np.array([k not in failed() for k in range(b_n)])
        # a fault that survives a re-allocation is real (NaN positions also overflow a cell list)
        redo = over & sound & ~((attempt >= 1) & (f_step >= 0))
        if redo.any():
            lists = [member(start[1], k) for k in range(b_n)]
            lists = [builder.reallocate(nb, extra_capacity=int(2 ** attempt)) if redo[k] else nb
                     for k, nb in enumerate(lists)]
            active = np.asarray(start[0].active)
            return driver.Redo((start[0], stack(builder.stackable(lists, active=active))))
        for k in np.flatnonzero(sound & (f_step >= 0)):
            bad = np.flatnonzero(np.asarray(report[2][k]))
            msg = fault_message(int(f_step[k]), s0.dt, int(report[1][k]), bad, member(end[0], k), step * s0.dt)
            faults.append(MemberFault(int(k), recorded[0], msg))
        if len(failed()) == b_n:
            return driver.Fault(f"every member of the batch blew up; member 0: {faults[0].message}")
        return None

    def observe_carry(carry):
        recorded[0] += 1
        return observe_b(carry[0], params_b)

    def after_output(carry, chunk, counters):
        states, lists = carry
        changed = False
        gone = failed()
        if gone - copied:  # a failed member's slot goes on as a copy of a sound one (its outputs are NaN from its fault)
            src = next(k for k in range(b_n) if k not in gone)
            take = np.array([src if k in gone - copied else k for k in range(b_n)])
            states = jax.tree.map(lambda x: x[take], states)
            lists = jax.tree.map(lambda x: x[take], lists)
            copied.update(gone)
            changed = True
        cap = slots["near_wall_slots"] or model.wall_capacity
        if cap is not None:
            grown = grown_wall_capacity(int(np.max(np.asarray(near_count(states.position)))), cap, n) or n
            if grown != cap:
                slots["near_wall_slots"] = counters["near_wall_slots"] = grown
                changed = True
        return (states, lists) if changed else None

    def dataset(times, records, snaps, meta):
        per_member = [[member(r, k) for r in records] for k in range(b_n)]
        if result is not None:
            return result(times, per_member, list(faults), meta)
        return member_dataset(setups, params, times, per_member, list(faults), meta)

    return driver.Program(dt=s0.dt, output_every=output_every, n_outputs=n_outputs, dtype=s0.dtype,
                          particles=b_n * int(np.sum(np.asarray(s0.initial.active))), init=init, compile=compile_,
                          check=check, observe=observe_carry, dataset=dataset, after_output=after_output,
                          counters=("near_wall_slots",), unit="particle")


def member_dataset(setups, params, times, records, faults, meta) -> xr.Dataset:
    """The members' result Datasets (:func:`jaxsph.simulate.make_dataset`) along a ``member``
    dimension, with each member's parameters (``param_avis(member)``, ...), lattice seed and
    ``member_status``; a failed member's variables are NaN from the output of its fault on."""
    from .simulate import make_dataset

    failed = {f.member: f for f in faults}
    out = []
    for k, (s, p) in enumerate(zip(setups, params)):
        ds = make_dataset(dataclasses.replace(s, params=p), times, records[k], [], meta)
        if k in failed:
            later = np.arange(ds.sizes["time"]) >= failed[k].output
            ds = ds.map(lambda v: v.where(~xr.DataArray(later, dims="time")) if "time" in v.dims
                        and np.issubdtype(v.dtype, np.floating) else v, keep_attrs=True)
            # the envelope and the arrivals from the outputs before the fault only
            ds = observables.selected(observables.derived(ds, s.case), s.case)
        ds = ds.assign(member_status=((), "complete" if k not in failed else "failed: " + failed[k].message),
                       **{f"param_{name}": ((), value) for name, value in p.as_dict().items()},
                       lattice_seed=((), int(s.case.particles.get("seed", 0))))
        out.append(ds)
    ds = xr.concat(out, dim="member", data_vars="all", coords="minimal", compat="override",
                   combine_attrs="drop_conflicts")
    ds = ds.assign_coords(member=("member", np.arange(len(setups)), {"long_name": "batch member"}))
    ds["member_status"].attrs["long_name"] = "member outcome: complete, or failed and why"
    ds["lattice_seed"].attrs["long_name"] = "seed of the member's lattice jitter"
    for name in p.as_dict():
        ds[f"param_{name}"].attrs["long_name"] = f"the member's {name}"
    ds.attrs["members"] = len(setups)
    return ds


def run(case: cases_mod.Case | str, params: Params | Sequence[Params] | None = None, *,
        seeds: Sequence[int] | None = None, jitter: float = 0.05, progress: bool = False) -> xr.Dataset:
    """Run an ensemble of ``case`` as one batch; returns the members' Dataset (``member`` dimension).

    seeds: the members' lattice seeds (the lattice jittered by ``jitter``, a fraction of d,
    :meth:`jaxsph.Case.with_lattice`); None: one member per parameter set, each with the
    case's own lattice. params: one :class:`Params` for every member, or one per member
    (None: the case's). Members that blow up are reported in ``member_status`` (the run
    goes on); :class:`jaxsph.SimulationError` only when all do.
    """
    if isinstance(case, str):
        case = cases_mod.load_case(case)
    many = isinstance(params, (list, tuple))
    n = len(seeds) if seeds is not None else (len(params) if many else 1)
    if many and len(params) != n:
        raise ValueError(f"params: {len(params)} parameter sets for {n} seeds; accepted: one per seed, or one")
    plist = list(params) if many else [params or params_from_case(case)] * n
    cases = [case] * n if seeds is None else [case.with_lattice(jitter=jitter, seed=int(k)) for k in seeds]
    # one time step and neighbour cutoff for all: the most restrictive member's
    h_max = max(float(p.h_over_d) for p in plist)
    dt = min(setup(case, p, h_over_d_max=h_max).dt for p in plist)
    setups = [setup(c, p, h_over_d_max=h_max, dt=dt) for c, p in zip(cases, plist)]
    ds, _ = driver.run(program(setups, plist), progress=progress)
    return ds
