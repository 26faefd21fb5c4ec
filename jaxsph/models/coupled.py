"""Running the coupled 2-D/3-D model of a channel case (``jaxsph run CASE --model coupled``).

The 2-D set simulates the channel upstream of ``coupling.x_interface`` (the width-
averaged model, its side walls at +-d/2), the 3-D set downstream (side walls at +-b/2);
:mod:`jaxsph.coupling` hands particles over. Both sets take the same time step (same d,
h and sound speed), each has its own neighbour list, and one jitted ``advance`` runs a
chunk of coupled steps under ``lax.scan``; overflow, faults and progress are handled as
in :func:`jaxsph.simulate.run`.

The 3-D buffer follows its content, because the step costs by slots, used or not (an
empty 3-D buffer sized for the whole reach made the coupled Rajar step cost three 2-D
steps): it starts with what the first output interval needs, and between chunks it is
resized (:func:`jaxsph.coupling.resize_three`: particles first, outflowed slots taken
back) to 1.25-2 times the next interval's estimated need (:func:`slots_wanted`: the
particles there plus n images for every 2-D particle that can reach the image window by
then; the factor from :func:`growth_factor`, compilations against empty slots) when that
exceeds it, and down to 1.25 times the need once the reach drains, where the saving
outweighs the recompilation (:func:`shrink_pays`, a count of slot-steps: the same run
resizes at the same steps every time). Sizes come from a ladder of steps of at
most 1.5 (:func:`bucket`), so few programs are compiled. A chunk that still runs out of
free slots is re-run from its start with a larger buffer (as for a neighbour overflow).
Its neighbour list is sized on a dense lattice of as many particles as slots.
"""
from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

from ..io import cases as cases_mod, files as io
from ..loop import compiler, driver, memory, precision
from ..particles import neighbors as nb_mod
from ..particles.state import Params
from ..physics import depth as depth_mod, kernels
from . import collapse, coupling, faults, observables, outflow, simulate, stepping


@dataclasses.dataclass
class CoupledSetup:
    case: cases_mod.Case  # the 3-D form of the case (its outputs are the coupled run's)
    params: Params
    two: simulate.Setup
    three: simulate.Setup
    iface: coupling.Interface
    dt: float
    output_every: int
    n_outputs: int
    max_capacity3: int = 0  # the 3-D buffer never needs more (n slots per 2-D particle)
    ret: collapse.Return | None = None  # the 3-D -> 2-D return of a chain (coupling.x_return)
    back: collapse.Return | None = None  # a two-way interface's 3-D -> 2-D half at x_c

    @property
    def n_steps(self) -> int:
        return self.output_every * self.n_outputs


def bucket(n: int) -> int:
    """The 3-D buffer size for ``n`` slots: the next of 64, 96, 128, 192, 256, 384, ...
    (steps of at most 1.5x), so that a buffer that follows its content compiles few
    distinct programs."""
    size = 64
    while size < n:
        size = size * 3 // 2 if size & (size - 1) == 0 else size * 4 // 3
    return size


def celerity(case: cases_mod.Case) -> float:
    """sqrt(g H) (m/s) of the case's highest water."""
    return math.sqrt(case.physics["gravity"] * case.max_fluid_height)


def slot_margin(iface: coupling.Interface) -> int:
    """Spare 3-D slots on top of the estimated need (images of an eighth of a band, at least 4 columns)."""
    return iface.rows * max(4, iface.buffer // 8)


def slots_wanted(two, phase, live3: int, iface: coupling.Interface, horizon_s: float, celerity: float) -> int:
    """3-D slots the next ``horizon_s`` seconds need (host side): the ``live3`` particles and
    images there now, plus n images for every 2-D particle that can enter the image window
    by then, plus :func:`slot_margin`. A particle can reach it at 1.5x (its velocity towards
    it + ``celerity``, the long-wave speed sqrt(g H) (m/s)): water at rest is set moving by
    a wave (a dam break's front accelerates to 2 sqrt(g H))."""
    reach = 1.5 * (np.maximum(np.asarray(two.velocity)[:, 0], 0.0) + celerity) * horizon_s
    return int(live3) + _images_within(two, phase, iface, reach) + slot_margin(iface)


def slots_arriving(two, phase, iface: coupling.Interface, horizon_s: float) -> int:
    """The images the next ``horizon_s`` seconds make at the flow's present velocity (host
    side): n for every 2-D particle that reaches the image window by then at its own velocity
    towards it -- the need's growth, where :func:`slots_wanted` bounds the need from above."""
    return _images_within(two, phase, iface, np.maximum(np.asarray(two.velocity)[:, 0], 0.0) * horizon_s)


def _images_within(two, phase, iface, reach) -> int:
    """n images for every plain 2-D particle within ``reach`` (N,) (m) upstream of the image window or in it."""
    x = np.asarray(two.position)[:, 0]
    lo, hi = iface.x - iface.window, iface.x + iface.window
    coming = np.asarray(two.active) & (np.asarray(phase) == coupling.PLAIN) & (x < hi) & (x + reach >= lo)
    return iface.rows * int(np.sum(coming))


SHRINK_SLOT_STEPS = 2e7  # about two compilations of a Rajar coupled step (~20 s) at ~2 us per slot-step


def shrink_pays(cap: int, new_cap: int, remaining_steps: int) -> bool:
    """Whether a smaller 3-D buffer saves more than its compilation costs: at least
    SHRINK_SLOT_STEPS slot-steps (a step costs about in proportion to its slots; measured on
    Rajar case 1 at d = 0.078 m, 2 us per slot-step and 19 s per compilation). A count, not
    a measured time, so that the same run resizes at the same steps every time."""
    return (cap - new_cap) * remaining_steps > SHRINK_SLOT_STEPS


def ceiling_pays(cap: int, ceiling: int, remaining_steps: int) -> bool:
    """Whether a 3-D buffer that has to grow to ``cap`` had better grow straight to its
    ceiling (the most slots the run can use): the extra slots cost fewer slot-steps over the
    rest of the run than one compilation (a quarter of SHRINK_SLOT_STEPS; measured on the
    suite's 0.1 m channels, ~2.5 us per 3-D slot-step and 10-13 s per compilation). A flow
    that has grown its 3-D set once in a short run then compiles its step once more, not at
    every growth. A count, like :func:`shrink_pays`."""
    return (ceiling - cap) * remaining_steps <= SHRINK_SLOT_STEPS // 4


def growth_factor(want: int, arriving: int, interval_steps: int) -> float:
    """The factor a 3-D buffer that needs ``want`` slots grows by, ``arriving`` slots (the
    next output interval's images, :func:`slots_arriving`) being new within ``interval_steps``:
    for a need growing steadily at r = arriving / interval_steps slots per step, a buffer of
    g want slots lasts (g - 1) want / r steps and holds (g - 1) want / 2 empty slots on
    average, so compilations and empty slot-steps cost per step (g - 1) want / 2 +
    C r / ((g - 1) want), C one compilation in slot-steps (SHRINK_SLOT_STEPS / 2: an empty
    slot costs ~3/4 of a particle's, benchmarks/RESULTS.md). Least at g - 1 = sqrt(2 C r) /
    want; kept within [1.25, 2]. A slowly filling large reach grows by a quarter, a small or
    fast-filling one doubles."""
    r = max(int(arriving), 0) / max(int(interval_steps), 1)
    x = math.sqrt(2.0 * (SHRINK_SLOT_STEPS / 2) * r) / max(int(want), 1)
    return min(2.0, max(1.25, 1.0 + x))


def grown(cap: int, ceiling: int, remaining_steps: int) -> int:
    """The size a 3-D buffer that needs ``cap`` slots grows to: ``cap``, or its ceiling where
    that pays (:func:`ceiling_pays`); never past the ceiling."""
    return ceiling if ceiling_pays(cap, ceiling, remaining_steps) else min(cap, ceiling)


def setup_coupled(case: cases_mod.Case, params: Params | None = None, *,
                  initial_capacity3: int | None = None, check_memory: bool = True) -> CoupledSetup:
    """The two sets, the interface and the time step of a coupled run of ``case``.

    initial_capacity3: slots of the 3-D buffer at the start (default: what the first
    output interval needs, :func:`slots_wanted`, or the most the run can use where its
    empty slots cost less than a compilation, :func:`grown`); the run resizes it to its content.
    check_memory: each set's estimated memory is checked (:func:`jaxsph.setup`), and both together with
    the 3-D buffer at the most it may grow to (:func:`jaxsph.memory.combined`), before the 3-D set is
    allocated.
    """
    with precision.scope(case.time["precision"]):
        return _setup_coupled(case, params, initial_capacity3, check_memory)


def _setup_coupled(case, params, initial_capacity3, check_memory=True):
    xi = case.coupling["x_interface"]
    if case.obstacles:
        raise cases_mod.CaseError("obstacles: the coupled model does not take obstacles yet; run the 2-D or 3-D "
                                  "model (--model sph with the case's dimensions)")
    if xi is None:
        raise cases_mod.CaseError("--model coupled needs coupling.x_interface (m) in the case: where the 2-D model "
                                  "hands over to the 3-D one, upstream of the first width change")
    two_way = case.coupling["direction"] == "two-way"
    chan = case.channel_geometry
    if two_way:  # between two lattice columns: the 2-D set's last column and the ghost nodes d apart
        xi = chan.gate + round((xi - chan.gate) / case.d) * case.d
    case2 = case.with_overrides(dimensions=2)
    case3 = case.with_overrides(dimensions=3)
    params = params or simulate.params_from_case(case)
    d = case.d
    hd = float(params.h_over_d)
    margin2 = coupling.box_margin(d, hd, case2.neighbors["skin"])
    margin3 = coupling.box_margin(d, hd, case3.neighbors["skin"])
    b = float(chan.width_at(xi))
    if float(chan.width_at(xi, "upstream")) != b or any(
            xs < xi and (bs != b) for xs, bs in chan.width[1:] if xs > xi - margin2):
        raise cases_mod.CaseError(f"coupling.x_interface = {xi} m: the width must be constant over the 2-D "
                                  f"model's band upstream of it ({margin2:.3g} m); move the interface")
    xr = case.coupling["x_return"]
    if xr is not None:
        b_r = float(chan.width_at(xr))
        if any(x > xr - margin3 and bs != b_r for x, bs in chan.width):
            raise cases_mod.CaseError(f"coupling.x_return = {xr} m: the width must be constant from "
                                      f"{margin3:.3g} m upstream of it to the channel's end (the 2-D model "
                                      "downstream is width-averaged); move it")
    cutoff = kernels.SUPPORT * hd * d  # the models' (setup builds them for this h/d)
    iface = coupling.make_interface(xi, b, d, cutoff, case3.neighbors["skin"] * hd * d,
                                    case.max_fluid_height, two_way=two_way)
    # A wet bed's water in the ghost band [x_c, x_c + W) starts in the 2-D set and is handed
    # over before the first step (run_coupled: coupling.exchange on the initial state): its
    # 2-D slots become the ghosts of their copies, so the 2-D model's open end sees the
    # tailwater below x_c from t = 0 (without them the 2-D tailwater drains into x_c and
    # piles up on the 3-D water at rest, which then goes back upstream under the images).
    seeded = xi + iface.window
    with cases_mod.channel_errors():
        # a chain's 2-D set simulates both straight reaches: the whole channel, no water between
        part2 = chan if xr is not None else chan.part(None, seeded, margin2 - iface.window)  # box: x_c + margin2
        part3 = chan.part(xi, xr, margin3)
    fill = lambda c, dim: c.fill(dim, d, rho0=1.0, c_s=1.0, gamma=7.0, g=9.81)[0]
    n3_init = int(fill(part3, 3).shape[0]) if chan.tailwater_depth > 0 else 0
    ret, back, cap2 = None, None, None
    rho0 = case.physics["rho0"]
    if xr is not None:
        ret = collapse.make_return(xr, b_r, d, rho0, iface.window, cutoff, case.max_fluid_height, chan.slope,
                                   chan.gate, xi + iface.window, b, chan.x_end, two_way=two_way,
                                   bed_points=chan.bed_points)
        n_up = fill(chan.part(None, xi, margin2), 2).shape[0]
        # nodes, nurseries, the initial water and the 2-D particles the return can make
        cap2 = fill(chan, 2).shape[0] + (ret.columns + 2) * ret.layers + int(math.ceil(n_up * b / b_r))
    if two_way:
        back = collapse.make_return(xi, b, d, rho0, iface.window, cutoff, case.max_fluid_height, chan.slope,
                                    chan.gate, xi, b, chan.x_end, side=-1, bed_points=chan.bed_points)
        # its nodes and nurseries, and the 2-D particles the initial 3-D water can make going
        # back upstream (a handed-over particle's slot is freed: its water comes back into it)
        cap2 = (cap2 or fill(part2, 2).shape[0]) + (back.columns + 2) * back.layers + int(
            math.ceil(n3_init / iface.rows))
    s2 = simulate.setup(case2, params, channel=part2, capacity=cap2, width_dynamics=False, check_memory=check_memory)
    if ret is not None:  # the 3-D reach's water is the 3-D set's
        x0 = s2.initial.position[:, 0]
        mid = (x0 >= seeded) & (x0 < xr) & s2.initial.active
        s2.initial = s2.initial.replace(active=s2.initial.active & ~mid,
                                        mass=jnp.where(mid, 0.0, s2.initial.mass))
    n2 = s2.initial.capacity
    nodes3 = (0 if ret is None else ret.columns * ret.layers * ret.rows) + (0 if back is None else back.layers * back.rows)
    most = n3_init + nodes3 + iface.rows * n2  # every 2-D particle handed over
    if ret is not None:  # or the 3-D reach full to the highest water on its lattice, + 20 %
        b_max = max(max(b0, b1) for _, _, b0, b1 in part3.reaches())
        lattice = (xr - xi + 2 * iface.window) / d * math.ceil(case.max_fluid_height / d) * math.ceil(b_max / d)
        most = min(most, n3_init + nodes3 + int(1.2 * lattice))
    if initial_capacity3 is None:
        phase = np.full(s2.initial.capacity, coupling.PLAIN)
        start = bucket(slots_wanted(s2.initial, phase, n3_init + nodes3, iface, s2.output_every * s2.dt,
                                    celerity(case)))
        # a short run starts at its ceiling where the empty slots cost less than the growth's
        # compilation (the rule a growing buffer follows, :func:`grown`)
        start = grown(start, most, s2.output_every * s2.n_outputs)
    else:
        x0, a0 = np.asarray(s2.initial.position[:, 0]), np.asarray(s2.initial.active)
        n_seed = int(np.sum(a0 & (x0 >= xi) & (x0 < seeded)))  # their copies, made before the first step
        start = max(n3_init + nodes3 + iface.rows * n_seed, int(initial_capacity3))
    if check_memory and not memory.env_skips_check():  # both sets in one process, the 3-D one as it may grow
        memory.check(memory.combined(memory.estimate(case2, dim=2, particles=n2, h_over_d=hd),
                                     memory.estimate(case3, dim=3, particles=most, h_over_d=hd)))
    s3 = simulate.setup(case3, params, channel=part3, dt=s2.dt, capacity=min(most, start), check_memory=check_memory)
    seed = np.asarray(s3.initial.position[:, 0]) < seeded  # the seeded band's water is the 2-D set's copies
    s3.initial = s3.initial.replace(active=s3.initial.active & ~seed, mass=jnp.where(seed, 0.0, s3.initial.mass))
    s3.model = _with_wall_capacity(s3.model, s3.initial.capacity)
    return CoupledSetup(case=case3, params=params, two=s2, three=s3, iface=iface, dt=s2.dt,
                        output_every=s2.output_every, n_outputs=s2.n_outputs, max_capacity3=most, ret=ret, back=back)


def _with_wall_capacity(model, slots: int):
    """The 3-D model with its wall tables evaluated for at most half its slots (the rest
    are free or far from walls; more near walls falls back to all, exactly)."""
    return dataclasses.replace(model, wall_capacity=max(1, slots // 2))


def dense_block(n: int, iface: coupling.Interface, domain: nb_mod.Domain, d: float, depth: float) -> np.ndarray:
    """Up to n positions where the 3-D set's water can be, on its lattice (spacing d, s,
    d from the interface downstream, as deep as ``depth``): sizes the 3-D neighbour
    buffers (cells and pairs) for a full channel. Never more than that lattice holds:
    a buffer's slack slots are never all in use, and stacking them (or parking them
    at the box's edge) would size every strip of cells for water that cannot be."""
    top = domain.upper[-1] - domain.lower[-1]
    layers = max(1, min(int(math.ceil(depth / d)), int(top / d)))
    per_column = layers * iface.rows
    columns = max(1, int((domain.upper[0] - iface.x) / d))
    k = np.arange(min(n, columns * per_column))
    col, rest = k // per_column, k % per_column
    lay, row = rest // iface.rows, rest % iface.rows
    z0 = domain.lower[-1] + 0.5 * d
    return np.stack([iface.x + (col + 0.5) * d, iface.y_rows[row], z0 + (lay + 0.5) * d], -1)


def _hint2(s2, ret: collapse.Return, domain: nb_mod.Domain) -> np.ndarray:
    """Positions to size the 2-D neighbour list of a run with a 3-D -> 2-D interface on:
    the initial water, and its free slots on the lattice where that interface makes 2-D
    particles (downstream of x_r, upstream of x_c), column by column (not all parked in
    one point, which would size the list for every slot in one cell)."""
    state = s2.initial if isinstance(s2, simulate.Setup) else s2
    pos = np.asarray(state.position)
    act = np.asarray(state.active)
    n = int((~act).sum())
    layers = ret.layers - 2
    k = np.arange(n)
    x = ret.line + ret.side * (k // layers + 0.5) * ret.d
    x = np.clip(x, domain.lower[0] + 0.5 * ret.d, min(ret.x_end, domain.upper[0]) - 0.5 * ret.d)
    z = ret.bed(x) + (k % layers + 0.5) * ret.d
    out = pos.copy()
    out[~act] = np.stack([x, z], -1)
    return out


def make_coupled_step(cs_: CoupledSetup):
    s2, s3, iface, ret, back = cs_.two, cs_.three, cs_.iface, cs_.ret, cs_.back
    init2, step2 = stepping.make_step(s2.model, s2.domain, s2.builder, cs_.dt, escape_faces=outflow.TOP)
    init3, step3 = stepping.make_step(s3.model, s3.domain, s3.builder, cs_.dt, escape_faces=outflow.TOP)
    reach = s3.builder.cutoff + s3.builder.skin

    def init_fn(cs, nb2, nb3, params):
        return cs.replace(two=init2(cs.two, nb2, params), three=init3(cs.three, nb3, params))

    def step_fn(cs, nb2, nb3, params, moving=True):
        """One coupled step; ``moving`` False: the zero-length step (the rates at the state,
        nothing moves, no exchange; :func:`jaxsph.stepping.scan_steps`)."""
        two, nb2 = step2(cs.two, nb2, params, moving)
        three, nb3 = step3(cs.three, nb3, params, moving)
        cs = cs.replace(two=two, three=three)
        if moving is True:
            return interfaces(cs, nb2, nb3, params)
        return jax.lax.cond(moving, interfaces, lambda c, b2, b3, p: (c, b2, b3), cs, nb2, nb3, params)

    def interfaces(cs, nb2, nb3, params):
        h = params.astype(cs.three.position.dtype).h_over_d * s3.model.d
        rebuild2 = rebuild3 = False
        if back is not None:  # 3-D water gone back upstream of x_c into 2-D particles, first: a
            # particle made there is imaged below in the same step
            cs, ch = collapse.exchange(cs, back, h, cs_.dt)
            rebuild2, rebuild3 = ch.started | ch.arrived, ch.started  # a new nursery's images moved too
            nb2 = nb2.set(reference_position=jnp.where(ch.jumped[:, None], cs.two.position, nb2.reference_position))
        cs, new = coupling.exchange(cs, iface)
        x3 = cs.three.position
        nb3 = nb3.set(reference_position=jnp.where(new[:, None], x3, nb3.reference_position))
        # a new image closer than cutoff + skin to a 3-D particle needs its pairs now
        x_new = jnp.max(jnp.where(new, x3[:, 0], -jnp.inf))
        unsafe = (x_new > coupling.min_real_x(cs) - reach) | rebuild3
        nb3 = jax.lax.cond(unsafe, lambda: s3.builder.rebuild(x3, nb3, cs.three.active), lambda: nb3)
        if ret is not None:
            cs, ch = collapse.exchange(cs, ret, h, cs_.dt)
            rebuild2 = rebuild2 | ch.started
            if ret.two_way:  # new 3-D particles: their slots were free (not in the 3-D list)
                nb3 = jax.lax.cond(ch.entered, lambda: s3.builder.rebuild(cs.three.position, nb3, cs.three.active),
                                   lambda: nb3)
        if back is not None or ret is not None:
            # a new nursery's slot was free (not in the 2-D list)
            nb2 = jax.lax.cond(rebuild2, lambda: s2.builder.rebuild(cs.two.position, nb2, cs.two.active),
                               lambda: nb2)
        return cs, nb2, nb3

    return init_fn, step_fn


def make_advance(cs_: CoupledSetup, n_steps: int):
    _, step_fn = make_coupled_step(cs_)
    m2, d2, m3, d3 = cs_.two.model, cs_.two.domain, cs_.three.model, cs_.three.domain

    def advance(cs, nb2, nb3, params, step0, start=False):
        def step(carry, k, moving):
            c, b2, b3, f_step, f_code, f_set, f2, f3 = carry
            c, b2, b3 = step_fn(c, b2, b3, params, moving)
            code2, bad2 = faults.fault_check(c.two, m2, d2)
            code3, bad3 = faults.fault_check(c.three, m3, d3)
            code = code2 | code3
            first = (f_step < 0) & (code > 0)
            f_step = jnp.where(first, step0 + k, f_step)
            f_code = jnp.where(first, code, f_code)
            f_set = jnp.where(first, jnp.where(code2 > 0, 2, 3), f_set)
            f2 = jnp.where(first, bad2, f2)
            f3 = jnp.where(first, bad3, f3)
            return c, b2, b3, f_step, f_code, f_set, f2, f3

        z = lambda n: jnp.zeros((n,), bool)
        init = (cs, nb2, nb3, jnp.asarray(-1, jnp.int32), jnp.asarray(0, jnp.int32), jnp.asarray(0, jnp.int32),
                z(cs.two.capacity), z(cs.three.capacity))
        return stepping.scan_steps(step, init, n_steps, jnp.asarray(start, bool))

    return compiler.jit(advance)


def make_observe(cs_: CoupledSetup, user_observables=()):
    """Jitted records of a coupled state (and the user's observables, ``fn(state, params)``
    of a :class:`jaxsph.coupling.CoupledState`): each point is read from the set that
    simulates its x (the 2-D set upstream of x_c, the 3-D set downstream, both with
    their images/ghosts, so the depth is continuous across x_c)."""
    s2, s3, iface, ret = cs_.two, cs_.three, cs_.iface, cs_.ret
    d, dtype = s3.model.d, s3.dtype
    xr = np.inf if ret is None else ret.x
    xc, b = iface.x, iface.width
    g = abs(s3.model.gravity[-1])
    n_band = 2 * iface.buffer * iface.rows
    px = jnp.asarray(s3.profile_x, dtype)
    gxy = jnp.asarray(s3.gauge_xy.reshape(-1, 2), dtype)
    n_sec, n_y = s3.section_inside.shape
    sec3 = np.stack(np.meshgrid(s3.section_x, s3.section_y, indexing="ij"), -1).reshape(-1, 2)
    sec3 = jnp.asarray(sec3, dtype)
    inside = jnp.asarray(s3.section_inside)
    g2 = jnp.asarray(s2.model.gravity, dtype)
    g3 = jnp.asarray(s3.model.gravity, dtype)
    sections = jnp.asarray(s3.section_x, dtype)
    user = observables.check_user(user_observables)

    def observe(cs: coupling.CoupledState, params: Params):
        params = params.astype(dtype)
        h = params.h_over_d * d
        two, three = cs.two, cs.three
        dep2 = lambda x: depth_mod.depth_at(x[:, None], two.position, two.mass, two.active, rho0=s2.model.rho0, h=h, dim=2,
                                               walls=s2.model.walls, d=d)
        dep3 = lambda xy: depth_mod.depth_at(xy, three.position, three.mass, three.active, rho0=s3.model.rho0, h=h, dim=3,
                                               walls=s3.model.walls, d=d)
        pick = lambda x, xy: jnp.where((x < xc) | (x >= xr), dep2(x), dep3(xy))
        profile_xy = jnp.stack([px, jnp.zeros_like(px)], -1)
        real2 = two.active & (cs.phase != coupling.GHOST) & (cs.phase != collapse.NODE)
        width2 = b
        out2 = 0.0
        # splashes over a set's open top left it (outflow.escape_open_faces): counted apart
        esc2 = outflow.escaped(two, s2.model, s2.domain, outflow.TOP)
        esc3 = outflow.escaped(three, s3.model, s3.domain, outflow.TOP)
        if ret is not None:
            width2 = collapse.width_of(ret, two.position[:, 0])
            out2 = jnp.sum(jnp.where(two.active | esc2, 0.0, two.mass)) * ret.width
        real3 = three.active & ~cs.image
        m2 = jnp.where(real2, two.mass, 0.0) * width2
        m3 = jnp.where(real3, three.mass, 0.0)
        ke = 0.5 * (jnp.sum(m2 * jnp.sum(two.velocity**2, -1)) + jnp.sum(m3 * jnp.sum(three.velocity**2, -1)))
        pe = -(jnp.sum(m2 * (two.position @ g2)) + jnp.sum(m3 * (three.position @ g3)))
        whole2 = real2 & (cs.phase != collapse.NURSERY)
        front = jnp.maximum(depth_mod.wave_front(two.position[:, 0], whole2, d),
                            depth_mod.wave_front(three.position[:, 0], real3, d))
        speed2 = jnp.sqrt(jnp.sum(two.velocity**2, -1))
        speed3 = jnp.sqrt(jnp.sum(three.velocity**2, -1))
        # the flow arriving at the interface: 2-D particles in the last 2 d before x_c
        near = whole2 & (two.position[:, 0] >= xc - 2 * d) & (two.position[:, 0] < xc)
        cnt = jnp.sum(near.astype(dtype))
        u_c = jnp.sum(jnp.where(near, two.velocity[:, 0], 0.0)) / jnp.maximum(cnt, 1.0)
        h_c = dep2(jnp.asarray([xc], dtype))[0]
        # closest image (a particle to be made) to a 3-D particle within W of x_c: one
        # placed onto another would show here (images among themselves are as close as
        # their 2-D particles, whatever the interface does)
        band = three.active & (jnp.abs(three.position[:, 0] - xc) < iface.window)
        if ret is not None:
            band &= three.position[:, 0] < ret.x  # not the return's nodes
        bidx = jnp.nonzero(band, size=n_band, fill_value=three.capacity)[0]
        bsrc = jnp.minimum(bidx, three.capacity - 1)
        bok = bidx < three.capacity
        bimg = cs.image[bsrc]
        bp = three.position[bsrc]
        r2 = jnp.sum((bp[:, None, :] - bp[None, :, :]) ** 2, -1)
        r2 = jnp.where(bok[:, None] & bok[None, :] & bimg[:, None] & ~bimg[None, :], r2, jnp.inf)
        min_spacing = jnp.sqrt(jnp.min(r2))
        # the hydraulic records, each section and gauge from the set that simulates its x
        rho0 = s3.model.rho0
        vol2, vol3 = m2 / rho0, m3 / rho0
        q2, up2 = observables.section_flux(sections, two.position[:, 0], two.velocity[:, 0], vol2, h)
        q3, up3 = observables.section_flux(sections, three.position[:, 0], three.velocity[:, 0], vol3, h)
        on2 = (sections < xc) | (sections >= xr)
        gu2 = observables.depth_averaged_velocity(gxy[:, :1], two.position[:, :1], two.velocity[:, 0], vol2, h)
        gu3 = observables.depth_averaged_velocity(gxy, three.position[:, :2], three.velocity[:, 0], vol3, h)
        gon2 = (gxy[:, 0] < xc) | (gxy[:, 0] >= xr)
        sec_x = sec3[:, 0]
        sec = jnp.where((sec_x < xc) | (sec_x >= xr), dep2(sec_x), dep3(sec3)).reshape(n_sec, n_y) if n_sec else jnp.zeros((0, n_y), dtype)
        out = {
            "depth": pick(px, profile_xy),
            "gauge_depth": pick(gxy[:, 0], gxy) if gxy.shape[0] else jnp.zeros((0,), dtype),
            "front_x": front,
            "depth_section": jnp.where(inside, sec, jnp.nan) if n_sec else sec,
            "discharge": jnp.where(on2, q2, q3),
            "upstream_volume": jnp.where(on2, up2, up3),
            "gauge_velocity": jnp.where(gon2, gu2, gu3),
            **observables.user_records(user, cs, params),
            "total_mass": jnp.sum(m2) + jnp.sum(m3),
            "outflow_mass": jnp.sum(jnp.where(three.active | esc3, 0.0, three.mass)) + out2 + cs.outflow3,
            "escaped_mass": jnp.sum(jnp.where(esc2, two.mass, 0.0) * width2) + jnp.sum(jnp.where(esc3, three.mass, 0.0)),
            "escaped_particles": jnp.sum(esc2.astype(jnp.int32)) + jnp.sum(esc3.astype(jnp.int32)),
            "kinetic_energy": ke,
            "potential_energy": pe,
            "active_particles": jnp.sum(whole2.astype(jnp.int32)) + jnp.sum(real3.astype(jnp.int32)),
            "max_speed": jnp.maximum(jnp.max(jnp.where(real2, speed2, 0.0)), jnp.max(jnp.where(real3, speed3, 0.0))),
            "particles_2d": jnp.sum(whole2.astype(jnp.int32)),
            "particles_3d": jnp.sum(real3.astype(jnp.int32)),
            "mass_2d": jnp.sum(m2),
            "mass_3d": jnp.sum(m3),
            "interface_mass": cs.handed.astype(dtype) * b,
            "interface_mass_upstream": jnp.zeros((), dtype) if cs.back is None else cs.back.returned.astype(dtype),
            "interface_depth": h_c,
            "interface_velocity": u_c,
            "interface_froude": jnp.where(h_c > 0, u_c / jnp.sqrt(g * jnp.maximum(h_c, 1e-12)), 0.0),
            "backflow_particles": cs.backflow,
            "interface_min_spacing": min_spacing,
        }
        if ret is not None:
            out.update(return_observables(cs, ret, params.h_over_d * d, real2, g))
        return out

    return compiler.jit(observe)


def return_observables(cs: coupling.CoupledState, ret: collapse.Return, h, real2, g: float):
    """The return interface's records: mass through it, depth and Froude number of the
    2-D flow just downstream, backflow, and the closest pair of whole 2-D particles
    within W downstream of x_r (a 2-D particle made onto another would show there)."""
    two, rs = cs.two, cs.ret
    d, xr = ret.d, ret.x
    x2 = two.position[:, 0]
    dep = depth_mod.depth_at(jnp.asarray([xr + 1.5 * d], x2.dtype)[:, None], two.position, two.mass, two.active,
                             rho0=ret.rho0, h=h, dim=2)[0]
    near = real2 & (x2 >= xr) & (x2 < xr + 3 * d) & (cs.phase == coupling.PLAIN)
    cnt = jnp.sum(near.astype(x2.dtype))
    u = jnp.sum(jnp.where(near, two.velocity[:, 0], 0.0)) / jnp.maximum(cnt, 1.0)
    # whole: a full particle's mass (a nursery closed early makes a lighter one; jaxsph.collapse)
    whole = real2 & (cs.phase == coupling.PLAIN) & (x2 >= xr) & (x2 < xr + ret.columns * d) & (
        two.mass >= (1.0 - 1e-4) * ret.rho0 * d * d)
    k = ret.band2
    idx = jnp.nonzero(whole, size=k, fill_value=two.capacity)[0]
    ok = idx < two.capacity
    p = two.position[jnp.minimum(idx, two.capacity - 1)]
    r2 = jnp.sum((p[:, None, :] - p[None, :, :]) ** 2, -1)
    r2 = jnp.where(ok[:, None] & ok[None, :] & ~jnp.eye(k, dtype=bool), r2, jnp.inf)
    return {"return_mass": rs.returned, "return_mass_upstream": rs.entered, "return_transit_mass": jnp.sum(rs.transit),
            "return_depth": dep, "return_velocity": u,
            "return_froude": jnp.where(dep > 0, u / jnp.sqrt(g * jnp.maximum(dep, 1e-12)), 0.0),
            "return_backflow_particles": rs.backflow, "return_min_spacing": jnp.sqrt(jnp.min(r2))}


_RETURN = {
    "return_mass": ("kg", "mass handed from the 3-D to the downstream 2-D set so far (width-integrated)"),
    "return_mass_upstream": ("kg", "mass handed back from the downstream 2-D to the 3-D set so far (two-way)"),
    "return_transit_mass": ("kg", "of it, mass still in transit (nurseries: 2-D particles being filled)"),
    "return_depth": ("m", "water depth 1.5 d downstream of the return interface (2-D set)"),
    "return_velocity": ("m s-1", "mean velocity along x of the 2-D particles within 3 d downstream of x_r"),
    "return_froude": ("1", "Froude number u / sqrt(g h) downstream of the return interface"),
    "return_backflow_particles": ("1", "most 2-D particles seen upstream of the return interface so far"),
    "return_min_spacing": ("m", "closest distance of two whole 2-D particles within the node band downstream "
                                "of x_r (inf: none there)"),
}

_EXTRA = {
    "particles_2d": ("1", "particles of the 2-D set (not counting its ghosts, nodes and nurseries)"),
    "particles_3d": ("1", "particles of the 3-D set (not counting its images)"),
    "mass_2d": ("kg", "width-integrated mass of the 2-D set (2-D mass x b)"),
    "mass_3d": ("kg", "mass of the 3-D set"),
    "interface_mass": ("kg", "mass handed from the 2-D to the 3-D set so far (width-integrated)"),
    "interface_mass_upstream": ("kg", "mass handed back from the 3-D to the 2-D set at x_c so far (two-way)"),
    "interface_depth": ("m", "water depth at the interface (2-D set)"),
    "interface_velocity": ("m s-1", "mean velocity along x arriving at the interface (2-D particles within 2 d)"),
    "interface_froude": ("1", "Froude number u / sqrt(g h) at the interface"),
    "backflow_particles": ("1", "most 3-D particles seen upstream of the interface so far"),
    "interface_min_spacing": ("m", "closest distance of an image (a 3-D particle to be made) to a 3-D particle, "
                                   "within the band W of the interface (inf: none there)"),
}


def program(cs_: CoupledSetup, observables_=()) -> driver.Program:
    """The coupled run of ``cs_`` as the driver takes it: the carry is (coupled state, 2-D
    neighbour list, 3-D neighbour list). The 3-D buffer follows its content: it grows when
    it runs out of free slots within a chunk (the chunk is redone) and before the next
    interval's water arrives, and shrinks once the reach drains, where that saves more than
    a compilation (``buffer_resizes_3d``). observables_: the user's
    :class:`jaxsph.observables.Observable` s (``fn(coupled state, params)``)."""
    with precision.scope(cs_.three.dtype):
        return _program(cs_, observables.check_user(observables_))


def _program(cs_, user):
    case, params = cs_.case, cs_.params
    s2, s3, iface, ret, back = cs_.two, cs_.three, cs_.iface, cs_.ret, cs_.back
    observe = make_observe(cs_, user)
    hint_of = ret or back  # the interface where 2-D particles are made, if any
    advances = {}

    def advance_for(capacity):
        """The compiled chunk for a 3-D buffer of ``capacity`` slots (its wall tables sized for it)."""
        if capacity not in advances:
            three = dataclasses.replace(s3, model=_with_wall_capacity(s3.model, capacity))
            advances[capacity] = make_advance(dataclasses.replace(cs_, three=three), cs_.output_every)
        return advances[capacity]

    park = np.array([0.5 * (lo + hi) for lo, hi in zip(s3.domain.lower, s3.domain.upper)])
    park[-1] = s3.domain.upper[-1]

    def list3(c, extra=0, replacing=None):
        hint = nb_mod.disordered(dense_block(c.three.capacity, iface, s3.domain, s3.model.d, case.max_fluid_height),
                                 s3.model.d, s3.domain)  # sized for moving water, not a lattice
        return s3.builder.allocate(c.three.position, extra_capacity=extra, active=c.three.active,
                                   sized_for=jnp.asarray(hint, s3.dtype), at_least=replacing)

    horizon = cs_.output_every * cs_.dt
    c_wave = celerity(case)

    def wanted(c):
        return slots_wanted(c.two, c.phase, int(np.sum(np.asarray(c.three.active))), iface, horizon, c_wave)

    def resize(c, capacity):
        """The 3-D buffer at ``capacity`` slots (coupling.resize_three) and its list."""
        c = coupling.resize_three(c, min(cs_.max_capacity3, capacity), park, s3.model.rho0,
                                  escaped=outflow.escaped(c.three, s3.model, s3.domain, outflow.TOP))
        return c, list3(c)

    @jax.jit  # one program, not an eager dispatch (and compilation) per operation
    def seeded(cs, h_over_d):
        cs, _ = coupling.exchange(cs, iface)  # the initial window's images, the seeded band's ghosts
        if back is not None:  # ... or the ghost nodes that show the 2-D set the seeded band's copies
            cs, _ = collapse.exchange(cs, back, h_over_d * s3.model.d, 0.0)
        return cs.replace(handed=jnp.zeros_like(cs.handed))  # the seeded water was not handed over: no flux

    def initial():
        at = s2.initial.position if hint_of is None else jnp.asarray(_hint2(s2, hint_of, s2.domain), s2.dtype)
        nb2 = s2.builder.allocate(at, sized_for=jnp.asarray(nb_mod.disordered(at, s2.model.d, s2.domain), s2.dtype))
        cs = coupling.init_state(s2.initial, s3.initial, iface)
        for r in (ret, back):
            if r is not None:  # host side: the interface's slots
                cs = collapse.attach(cs, r)
        cs = seeded(cs, params.astype(s3.dtype).h_over_d)
        return cs, nb2, list3(cs)  # the first chunk sets the initial rates (stepping.scan_steps)

    start_carry = initial()

    def compile_(carry, step):
        args = lambda c, st: (*c, params, jnp.asarray(st, jnp.int32), jnp.asarray(st == 0))
        exe = compiler.compiled(advance_for(carry[0].three.capacity), *args(carry, step))

        def chunk(carry, step):
            c, b2, b3, *report = exe(*args(carry, step))
            return (c, b2, b3), report

        return chunk

    def check(start, end, report, step, attempt, counters):
        new, nb2n, nb3n = end
        c0, b20, b30 = start
        f_step, f_code, f_set, f2, f3 = report
        f_step = int(f_step)
        counters["slot_steps_3d"] += c0.three.capacity * cs_.output_every  # the chunk's work, redone or not
        o2, o3 = s2.builder.overflowed(nb2n), s3.builder.overflowed(nb3n)
        short = bool(new.short) and c0.three.capacity < cs_.max_capacity3
        if (o2 or o3 or short) and not (attempt >= 1 and f_step >= 0):
            if short:  # the 3-D buffer ran out of free slots: a larger one, the chunk again
                need = bucket(max(3 * c0.three.capacity // 2, 5 * wanted(c0) // 4))
                c0, b30 = resize(c0, grown(need, cs_.max_capacity3, cs_.n_steps - step))
                counters["buffer_resizes_3d"] += 1
            if o2 and hint_of is None:
                b20 = s2.builder.reallocate(b20, extra_capacity=int(2 ** attempt))
            elif o2:  # where the list was built, its free slots spread as in _hint2
                hint = np.where(np.asarray(c0.two.active)[:, None], np.asarray(b20.reference_position),
                                _hint2(c0.two, hint_of, s2.domain))
                b20 = s2.builder.allocate(jnp.asarray(hint, s2.dtype), extra_capacity=int(2 ** attempt), at_least=b20)
            if o3 and attempt == 0 and nb_mod.refit_overflowed(counters, step, "_3d"):
                # a list refitted to thinner water: back to one sized for the full reach (the
                # program of that size is compiled already), and no refit for a while (refit_paused)
                b30 = list3(c0, replacing=b30)
            elif o3:  # larger than the list that overflowed (sized by the same hint, it would be its size)
                b30 = list3(c0, extra=int(2 ** (attempt + 1)), replacing=b30)
            if o3 or short:
                counters["refitted_3d"] = 0
            return driver.Redo((c0, b20, b30))
        t_kept = step * cs_.dt
        for r, name in ((ret, "return interface"), (back, "coupling interface (3-D -> 2-D)")):
            rs = None if r is None else collapse.state_of(new, r)
            if rs is not None and (bool(rs.short) or bool(rs.overflow)):
                what = (f"no free 2-D slot for a new 2-D particle ({s2.initial.capacity} slots)" if bool(rs.short)
                        else "more particles near it than its work arrays hold")
                return driver.Fault(f"{name} at x = {r.x} m: {what}; results after t = {t_kept:.6g} s "
                                    "would be wrong")
        if bool(new.overflow):
            return driver.Fault(f"coupling interface at x = {iface.x} m: more than {iface.buffer} 2-D particles in "
                                f"its band (the interface buffer); results after t = {t_kept:.6g} s would be wrong")
        if f_step >= 0:
            which = "2-D" if int(f_set) == 2 else "3-D"
            st = new.two if int(f_set) == 2 else new.three
            bad = np.flatnonzero(np.asarray(f2 if int(f_set) == 2 else f3))
            msg = f"{which} set: " + faults.fault_message(f_step, cs_.dt, int(f_code), bad, st, t_kept)
            msg += _one_way_hint(int(f_set), int(f_code), bad, st, iface, ret)
            return driver.Fault(msg, f_step, bad)
        return None

    def after_output(carry, chunk, counters):
        # the 3-D buffer follows its content (the step costs by slots, used or not): larger
        # before the next interval's water arrives (by growth_factor: a growing flow keeps
        # growing), smaller once the reach drains, where that saves more than a compilation
        cs, nb2, _ = carry
        want, cap = wanted(cs), cs.three.capacity
        now = (chunk + 1) * cs_.output_every
        remaining = cs_.n_steps - now
        new_cap = cap
        if want > cap:
            g = growth_factor(want, slots_arriving(cs.two, cs.phase, iface, horizon), cs_.output_every)
            new_cap = grown(bucket(int(math.ceil(g * want))), cs_.max_capacity3, remaining)
        elif 2 * cap > 5 * want:
            small = bucket(5 * want // 4)
            if shrink_pays(cap, small, remaining):
                new_cap = small
        nb3 = carry[2]
        if new_cap != cap:
            counters["buffer_resizes_3d"] += 1
            counters["refitted_3d"] = 0
            cs, nb3 = resize(cs, new_cap)
        # the 3-D list sized for the water there now, once that pays: resize and overflow size it
        # for a full reach (list3), and water that has spread thin leaves most of its slots empty.
        # Right after a resize too (its free slots counted: allocate's filling), so that the
        # resized buffer's program is compiled once, for the refitted list
        fitted = nb_mod.refit_at_output(s3.builder, nb3, cs.three.position, cs.three.active, counters, step=now,
                                        remaining_steps=remaining, output_every=cs_.output_every, suffix="_3d")
        if fitted is not None:
            nb3 = fitted
        elif new_cap == cap:
            return None
        return cs, nb2, nb3

    def finish(ds, carry):
        ds.attrs["buffer_slots_3d"] = int(carry[0].three.capacity)
        outflow.warn_if_escaped(ds)
        if not iface.two_way:
            coupling.warn_if_not_one_way(ds.interface_froude.values, ds.interface_depth.values,
                                         int(ds.backflow_particles.values[-1]), case.d, iface.x)
        if ret is not None and not ret.two_way:
            collapse.warn_if_backflow(int(ds.return_backflow_particles.values[-1]), ret.x)
        return ds

    restartable = driver.Restartable(
        builders={"nb2": s2.builder, "nb3": s3.builder},
        split=lambda c: (c[0], {"nb2": c[1], "nb3": c[2]}),
        join=lambda st, lists, counters: (st, lists["nb2"], lists["nb3"]),
        template=start_carry[0], case_toml=case.to_toml(), params=params.as_dict())
    return driver.Program(
        dt=cs_.dt, output_every=cs_.output_every, n_outputs=cs_.n_outputs, dtype=cs_.three.dtype,
        particles=int(np.sum(np.asarray(s2.initial.active))), init=lambda: start_carry, compile=compile_,
        check=check, observe=lambda c: observe(c[0], params),
        dataset=lambda times, records, snaps, meta: _dataset(cs_, times, records, meta, snaps, user),
        snapshot=(lambda c: snapshot(c[0])) if case.output["snapshots"] else None,
        after_output=after_output, finish=finish, restart=restartable,
        counters=("buffer_resizes_3d", "slot_steps_3d", *nb_mod.refit_counters("_3d")))


def run_coupled(case: cases_mod.Case | str, params: Params | None = None, *, progress: bool = False,
                setup_: CoupledSetup | None = None, return_state: bool = False, checkpoint=None,
                resume: bool = False, on_output=None, observables=()):
    """Run a channel case with the coupled 2-D/3-D model; returns the result Dataset
    (the layout of :func:`jaxsph.simulate.run`'s, plus the interface variables).

    checkpoint, resume, on_output, observables: as in :func:`jaxsph.simulate.run` (restart files: both sets, both
    neighbour lists, the 3-D buffer at its size then); a resumed run is the uninterrupted
    one bit for bit. Raises :class:`SimulationError` on a fault or an interruption, with the
    outputs so far in ``.partial``."""
    if isinstance(case, str):
        case = cases_mod.load_case(case)
    cs_ = setup_ or setup_coupled(case, params)
    ds, (cs, _, _) = driver.run(program(cs_, observables), progress=progress, checkpoint=checkpoint, resume=resume,
                                on_output=on_output)
    return (ds, cs) if return_state else ds


def _one_way_hint(which: int, code: int, bad, state, iface: coupling.Interface, ret) -> str:
    """Why a particle left its set's box upstream of an interface: the flow there went
    back, which the one-way coupling cannot carry (the paper's open problem)."""
    if not code & faults.FAULT_OUTSIDE or len(bad) == 0:
        return ""
    x = np.asarray(state.position)[bad, 0]
    if which == 3 and np.any(x < iface.x):
        where, x_i = "3-D particles went back upstream of the interface", iface.x
    elif which == 2 and ret is not None and np.any((x < ret.x) & (x > ret.split)):
        where, x_i = "2-D particles went back upstream of the return interface", ret.x
    else:
        return ""
    return (f". {where} at x = {x_i} m, out of their model's reach: a surge travelling upstream (subcritical flow "
            "there) cannot cross the one-way 2-D/3-D coupling (paper section 1.3); move the interface upstream "
            "of where the flow goes back, or use the full 3-D model")


def snapshot(cs: coupling.CoupledState) -> dict:
    """The real particles of both sets at one output (numpy): 2-D ones at y = 0 (not the
    ghosts, nodes or nurseries, which are the other set's water), 3-D ones (not the images);
    ``set`` says which, ``mass`` is per unit width for a 2-D particle, kg for a 3-D one."""
    two, three = jax.device_get(cs.two), jax.device_get(cs.three)
    phase = np.asarray(cs.phase)
    real2 = np.asarray(two.active) & (phase != coupling.GHOST) & (phase != collapse.NODE) & (phase != collapse.NURSERY)
    real3 = np.asarray(three.active) & ~np.asarray(cs.image)
    n2 = real2.size
    lift = lambda a: np.stack([a[:, 0], np.zeros(n2, a.dtype), a[:, 1]], -1)
    return {"position": np.concatenate([lift(np.asarray(two.position)), np.asarray(three.position)]),
            "velocity": np.concatenate([lift(np.asarray(two.velocity)), np.asarray(three.velocity)]),
            "density": np.concatenate([np.asarray(two.density), np.asarray(three.density)]),
            "active": np.concatenate([real2, real3]),
            "mass": np.concatenate([np.asarray(two.mass), np.asarray(three.mass)]),
            "set": np.concatenate([np.full(n2, 2, np.int8), np.full(real3.size, 3, np.int8)])}


def _dataset(cs_: CoupledSetup, times, records, meta, snaps=(), user=()):
    snaps = io.pad_snapshots(snaps)
    ds = simulate.make_dataset(cs_.three, times, records, snaps, meta, user)
    if snaps:
        ds["particle_mass"] = (("time", "particle"), np.stack([s["mass"] for s in snaps]),
                               {"units": "kg (3-D) or kg m-1 (2-D)", "long_name": "particle mass"})
        ds["particle_set"] = (("time", "particle"), np.stack([s["set"] for s in snaps]),
                              {"long_name": "model of the particle", "flag_values": np.array([2, 3], np.int8),
                               "flag_meanings": "width_averaged_2d full_3d"})
    ds.attrs["model"] = "coupled 2-D/3-D"
    ds.attrs["side_walls"] = str(cs_.two.model.side_walls)  # the 2-D set's (the 3-D set has its walls)
    for name, (units, long_name) in _EXTRA.items():
        ds[name] = ("time", np.stack([np.asarray(r[name]) for r in records]), {"units": units, "long_name": long_name})
    if cs_.ret is not None:
        for name, (units, long_name) in _RETURN.items():
            ds[name] = ("time", np.stack([np.asarray(r[name]) for r in records]),
                        {"units": units, "long_name": long_name})
        ds.attrs.update({"model": "coupled 2-D/3-D/2-D", "return_x_m": cs_.ret.x, "return_width_m": cs_.ret.width})
    ds["total_mass"].attrs["long_name"] = "total fluid mass (width-integrated: 2-D mass x b + 3-D mass)"
    iface = cs_.iface
    ds.attrs.update({"interface_x_m": iface.x, "coupling_direction": "two-way" if iface.two_way else "one-way",
                     "interface_width_m": iface.width, "interface_rows": iface.rows,
                     "interface_band_m": iface.window, "buffer_resizes_3d": int(meta.get("buffer_resizes_3d", 0)),
                     "slot_steps_3d": int(meta.get("slot_steps_3d", 0)),
                     "list_refits_3d": int(meta.get("list_refits_3d", 0)),
                     "refit_overflows_3d": int(meta.get("refit_overflows_3d", 0)),
                     "n_particles": int(records[0]["particles_2d"]) + int(records[0]["particles_3d"])})
    return ds
