"""3-D -> 2-D coupling at a return interface x_r: the chain 2-D -> 3-D -> 2-D (paper
section 1.3: "particles within |0.5 d| of the axis ... moved onto the axis"; the paper
names the downstream return to 2-D as its next saving).

Downstream of the width changes the 3-D particles no longer stand in rows across the
width, so the return cannot be the inverse of :mod:`jaxsph.coupling`'s copies. The
paper moves the 3-D particles near the axis onto it and drops the rest; that conserves
mass only on average. Here the width-integrated mass is handed over exactly:

* A 3-D particle that crosses x_r leaves the 3-D set; its mass (and its mass-weighted
  x, z, u, w, density) goes into the *transit* of its layer (z binned by d above the
  bed at x_r). Each layer's transit is a 2-D particle being filled, its *nursery*: a
  slot of the 2-D set at the transit's centre of mass, moving with its mean velocity,
  with mass transit / b (kg per m of width), not integrated. When the transit reaches
  one 2-D particle, rho0 d^2 b, the nursery becomes an ordinary 2-D particle where it
  stands (nothing jumps) and the remainder starts the layer's next nursery. A steady
  flux u through a layer fills a nursery in d / u, so the 2-D particles it makes are
  spaced d along x, as on the lattice. Sparse water (a partly wet top layer, a splash)
  fills it more slowly than it moves: once its centre leaves its cell (d past the line,
  its layer's height with d/2 leeway) the nursery becomes a lighter 2-D particle of
  the mass it holds, where it stands, and the layer starts an empty one. (Held at the
  cell's edge instead, a nursery kept the velocity of water that had moved on: where
  that differed from its neighbours', their continuity saw a convergence that never
  happened, and a splash that went back upstream at x_c raised their density by up to
  8 % and pushed the water there upstream.)
* Neighbours across x_r are given by fixed *nodes* instead of copies: 2-D ghost nodes
  on the lattice (x_r - (i + 1/2) d, z_bed + (j + 1/2) d), i < C, carry the width
  average of the 3-D flow there; 3-D image nodes (x_r + (i + 1/2) d, y_k, z_bed +
  (j + 1/2) d) carry the 2-D flow. Velocity and density are Shepard interpolations
  (the width average of the 3-D set uses the 2-D kernel in x-z over all its particles,
  whatever their y: the 2-D kernel is the 3-D one integrated across the width), and a
  node's mass is that of the lattice cell's wet fraction, clip(D/d - j, 0, 1), from
  the (width-averaged) kernel-sum depth D at its x (Eqs. 10-11). Fixed nodes never
  invalidate a Verlet list; a node above the water has no mass and acts on nothing.

The 2-D list is rebuilt in a step that starts a new nursery (its slot was free); the
3-D list never needs it. Mass (kg, width-integrated): 2-D particles (nurseries
included) x b + 3-D particles + outflow; nodes are not counted. One-way, 2-D particles
that go back upstream of x_r are counted and the driver warns; two-way (``two_way``), each
becomes n 3-D particles where it stands.

The same machinery, mirrored (``side = -1``), is the 3-D -> 2-D half of a two-way
interface x_c: 3-D water that goes back upstream of x_c fills nurseries there, whose n
images the 3-D set sees; the 2-D set sees the 3-D water downstream through ghost nodes
on rows that move with the flow (:func:`_belt`); the 3-D set sees the 2-D water through
:mod:`jaxsph.coupling`'s images.
"""
from __future__ import annotations

import dataclasses
import math
import warnings
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..physics import kernels
from .coupling import NODE, NURSERY, PLAIN  # the 2-D phases (NURSERY, NODE: this interface's)


@dataclasses.dataclass(frozen=True, eq=False)
class Return:
    """A 3-D -> 2-D interface (static; lengths in m).

    x: x_r.  width: b at x_r (constant downstream of it).  rows: n = round(b/d) node rows.
    layers: transit layers L and node layers.  columns: node columns C on either side.
    slope: bed slope, bed_x0: x where the bed is at z = 0; or bed_points: a profiled bed's
    ((x, z), ...) (piecewise linear, level beyond; :mod:`jaxsph.channels`), which the layers
    and nodes then stand on.  split: 2-D particles upstream
    of it belong to the upstream 2-D reach (width b_c), the others to this one (b).
    band2, band3: most particles of either set near x_r (compacted work arrays).
    """

    x: float
    width: float
    rows: int
    layers: int
    columns: int
    d: float
    rho0: float
    slope: float
    bed_x0: float
    split: float
    upstream_width: float
    band2: int
    band3: int
    x_end: float = math.inf  # the channel's downstream end
    side: int = 1  # +1: the 3-D set upstream of x (a return x_r); -1: downstream of it (x_c, two-way)
    two_way: bool = False  # 2-D water going back upstream of x_r is multiplied across the width (side +1)
    entry: int = 0  # most 2-D particles that go back into the 3-D reach in one step (two-way)
    bed_points: tuple | None = None  # a profiled bed's ((x, z), ...); None: the plane of slope

    @property
    def spacing(self) -> float:
        return self.width / self.rows

    @property
    def key(self) -> str:
        """The CoupledState field holding this interface's ReturnState."""
        return "ret" if self.side > 0 else "back"

    @property
    def line(self) -> float:
        """Where 3-D water leaves into the 2-D set (m): x_r, or x_c."""
        return self.x

    @property
    def y_rows(self) -> np.ndarray:
        return (np.arange(self.rows) - 0.5 * (self.rows - 1)) * self.spacing

    def bed(self, x):
        """The bed's elevation (m) at ``x`` (numpy on the host, jax in a step)."""
        if self.bed_points is None:
            return -self.slope * (x - self.bed_x0)
        xs, zs = (np.asarray(v, float) for v in zip(*self.bed_points))
        if isinstance(x, (np.ndarray, float, int)):
            return np.interp(x, xs, zs)
        return jnp.interp(x, jnp.asarray(xs, x.dtype), jnp.asarray(zs, x.dtype))

    @property
    def node_xz2(self) -> np.ndarray:
        """(C L, 2) the 2-D ghost nodes on the 3-D side (upstream of x_r, downstream of x_c)."""
        i, j = np.meshgrid(np.arange(self.columns), np.arange(self.layers), indexing="ij")
        x = self.line - self.side * (i.ravel() + 0.5) * self.d
        return np.stack([x, self.bed(x) + (j.ravel() + 0.5) * self.d], -1)

    @property
    def node_xz3(self) -> np.ndarray:
        """(C L, 2) x, z of the 3-D image node columns downstream of x_r (each on n rows)."""
        i, j = np.meshgrid(np.arange(self.columns), np.arange(self.layers), indexing="ij")
        x = self.x + (i.ravel() + 0.5) * self.d
        return np.stack([x, self.bed(x) + (j.ravel() + 0.5) * self.d], -1)

    @property
    def node_xyz3(self) -> np.ndarray:
        """(C L n, 3) the 3-D image nodes: column-layer major, row minor."""
        xz = np.repeat(self.node_xz3, self.rows, 0)
        y = np.tile(self.y_rows, self.columns * self.layers)
        return np.stack([xz[:, 0], y, xz[:, 1]], -1)

    @property
    def particle_mass(self) -> float:
        """kg of the channel one 2-D particle stands for: rho0 d^2 b."""
        return self.rho0 * self.d**2 * self.width


def make_return(x: float, width: float, d: float, rho0: float, window: float, cutoff: float, max_depth: float,
                slope: float, bed_x0: float, split: float, upstream_width: float, x_end: float, *,
                side: int = 1, two_way: bool = False, bed_points: tuple | None = None) -> Return:
    """A return x_r (side +1) or the 3-D -> 2-D half of a two-way interface x_c (side -1)."""
    rows = max(1, int(round(width / d)))
    layers = int(math.ceil(max_depth / d)) + 2
    columns = int(math.ceil(window / d))
    span = columns + 2 * math.ceil(cutoff / d) + 2  # node columns plus a kernel support each side
    return Return(x=float(x), width=float(width), rows=rows, layers=layers, columns=columns, d=float(d),
                  rho0=float(rho0), slope=float(slope), bed_x0=float(bed_x0), split=float(split),
                  upstream_width=float(upstream_width),
                  band2=int(2 * span * (layers + 2)), band3=int(2 * span * (layers + 2) * rows), x_end=float(x_end),
                  side=int(side), two_way=bool(two_way), entry=2 * layers,
                  bed_points=None if bed_points is None else tuple((float(a), float(z)) for a, z in bed_points))


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class ReturnState:
    """transit: (L,) kg (width-integrated) crossed into each layer and not yet a whole 2-D
    particle; sums: (L, 5) its mass-weighted x, z, u, w, density.  nursery: (L,) int32
    the layers' nursery slots in the 2-D set.  node2: (C L,) int32 2-D slots of the ghost
    nodes; node3: (C L n,) int32 3-D slots of the image nodes (x_r), or (L n,) of the
    nurseries' images (x_c).  returned: () kg crossed into the 2-D set so far.  entered:
    () kg of 2-D water multiplied back into the 3-D set so far (two-way x_r).  belt: (L, 2)
    at x_c, each layer's ghost-node row's shift along x (m, in [-d/2, d/2)) and the speed it
    moves at (m/s); head: (L,) int32 the row's slot that is its first column.  backflow:
    () int32, most 2-D particles seen upstream of x_r.  short: () bool, no free 2-D slot
    for a nursery (the run stops).  overflow: () bool, a band held more particles than
    its work array."""

    transit: jnp.ndarray
    sums: jnp.ndarray
    nursery: jnp.ndarray
    node2: jnp.ndarray
    node3: jnp.ndarray
    returned: jnp.ndarray
    entered: jnp.ndarray
    belt: jnp.ndarray
    head: jnp.ndarray
    backflow: jnp.ndarray
    short: jnp.ndarray
    overflow: jnp.ndarray

    def replace(self, **kw) -> "ReturnState":
        return dataclasses.replace(self, **kw)


def state_of(cs, ret: Return) -> ReturnState:
    return getattr(cs, ret.key)


def _with(cs, ret: Return, rs: ReturnState):
    return cs.replace(**{ret.key: rs})


def _free(state, k):
    free = np.flatnonzero(~np.asarray(state.active) & (np.asarray(state.mass) == 0))
    if free.size < k:
        raise ValueError(f"{k} free slots needed for the return interface's nodes, {free.size} left")
    return free[:k]


def attach(cs, ret: Return):
    """``cs`` (a :class:`jaxsph.coupling.CoupledState`) with the interface's node and
    nursery slots taken from the free slots of both sets (host side, once). At x_r the
    3-D slots are the image nodes; at x_c (side -1) they are the nurseries' images, n
    per layer (the 3-D set's view of the water in transit; x_c's 2-D particles have
    their own moving images, :mod:`jaxsph.coupling`)."""
    two, three = cs.two, cs.three
    ng, nl = ret.columns * ret.layers, ret.layers
    s2 = _free(two, ng + nl)
    node2, nursery = s2[:ng], s2[ng:]
    park = np.stack([np.full(nl, ret.line), ret.bed(ret.line) + (np.arange(nl) + 0.5) * ret.d], -1)
    if ret.side > 0:
        node3 = _free(three, ng * ret.rows)
        xyz3 = ret.node_xyz3
    else:
        node3 = _free(three, nl * ret.rows)
        xyz3 = np.stack([np.repeat(park[:, 0], ret.rows), np.tile(ret.y_rows, nl), np.repeat(park[:, 1], ret.rows)], -1)
    dt2, dt3 = two.position.dtype, three.position.dtype
    two = two.replace(position=two.position.at[node2].set(jnp.asarray(ret.node_xz2, dt2))
                      .at[nursery].set(jnp.asarray(park, dt2)),
                      velocity=two.velocity.at[s2].set(0.0), density=two.density.at[s2].set(ret.rho0),
                      active=two.active.at[s2].set(True))
    three = three.replace(position=three.position.at[node3].set(jnp.asarray(xyz3, dt3)),
                          velocity=three.velocity.at[node3].set(0.0), density=three.density.at[node3].set(ret.rho0),
                          active=three.active.at[node3].set(True))
    phase = cs.phase.at[node2].set(NODE).at[nursery].set(NURSERY)
    image = cs.image.at[node3].set(True)
    f = jnp.float32 if dt3 == jnp.float32 else dt3
    rs = ReturnState(transit=jnp.zeros((nl,), f), sums=jnp.zeros((nl, 5), f),
                     nursery=jnp.asarray(nursery, jnp.int32), node2=jnp.asarray(node2, jnp.int32),
                     node3=jnp.asarray(node3, jnp.int32), returned=jnp.zeros((), f), entered=jnp.zeros((), f),
                     belt=jnp.zeros((nl, 2), f), head=jnp.zeros((nl,), jnp.int32),
                     backflow=jnp.zeros((), jnp.int32), short=jnp.zeros((), bool), overflow=jnp.zeros((), bool))
    return _with(cs.replace(two=two, three=three, phase=phase, image=image), ret, rs)


def _band(active, x, lo, hi, k):
    idx = jnp.nonzero(active & (x >= lo) & (x < hi), size=k, fill_value=x.shape[0])[0]
    ok = idx < x.shape[0]
    return jnp.minimum(idx, x.shape[0] - 1), ok, jnp.sum(active & (x >= lo) & (x < hi)) > k


def _nodes(xz, pos_xz, vel_xz, rho, mass, ok, h, rho0, d, per_width, bed):
    """Shepard velocity and density at node points ``xz`` (M, 2) from particles (their
    x, z), and each node's wet fraction of its cell from the kernel-sum depth (Eq. 10,
    1-D kernel along x, divided by ``per_width``: the width for a 3-D set, 1 for 2-D)."""
    diff = xz[:, None, :] - pos_xz[None, :, :]
    r = kernels.safe_distance(jnp.sum(diff * diff, -1))
    vol = jnp.where(ok, mass / rho, 0.0)
    wv = kernels.kernel(r, h, 2) * vol[None, :]
    s = jnp.sum(wv, 1)
    wet = s > 1e-3 * per_width  # s ~ per_width inside the water
    inv = jnp.where(wet, 1.0 / jnp.where(wet, s, 1.0), 0.0)
    vel = (wv @ vel_xz) * inv[:, None]
    dens = jnp.where(wet, (wv @ rho) * inv, rho0)
    rx = kernels.safe_distance((xz[:, :1] - pos_xz[None, :, 0]) ** 2)
    depth = kernels.kernel(rx, h, 1) @ jnp.where(ok, mass / rho0, 0.0) / per_width
    frac = jnp.clip((depth - (xz[:, 1] - bed - 0.5 * d)) / d, 0.0, 1.0)
    return vel, dens, frac


class Exchanged(NamedTuple):
    """What an exchange changed that the neighbour lists must know. started: () bool, a
    nursery slot was newly taken (rebuild the 2-D list; at x_c the 3-D list too: the
    nursery's images moved there).  arrived: () bool, a ghost node moved to x_c, among 2-D
    particles (rebuild the 2-D list).  entered: () bool, 2-D water was multiplied into new 3-D
    slots (two-way x_r: rebuild the 3-D list).  jumped: (N2,) bool, 2-D node slots moved
    to where no 2-D particle is within reach (their missing pairs cannot matter: set their
    reference positions, so that the list's trigger does not fire)."""

    started: jnp.ndarray
    entered: jnp.ndarray
    jumped: jnp.ndarray
    arrived: jnp.ndarray


def exchange(cs, ret: Return, h, dt: float):
    """The interface after a step of both sets (module docstring). Returns (state,
    :class:`Exchanged`)."""
    # the in-transit water moves with its mean velocity (its nursery is closed once out of its cell)
    rs = state_of(cs, ret)
    cs = _with(cs, ret, rs.replace(sums=rs.sums.at[:, :2].add(rs.sums[:, 2:4] * dt)))
    cs = _leave_three(cs, ret)
    cs, started = _start_particles(cs, ret)
    cs = _place_nurseries(cs, ret)
    cs, jumped, arrived = _set_nodes(cs, ret, h, dt)
    entered = jnp.zeros((), bool)
    if ret.side < 0:
        cs = _image_nurseries(cs, ret)
    elif ret.two_way:
        cs, entered = _enter_three(cs, ret)
    if ret.side > 0:
        cs = _count_backflow(cs, ret)
    return cs, Exchanged(started, entered, jumped, arrived)


def _leave_three(cs, ret: Return):
    """1. 3-D particles past the line (downstream of x_r, upstream of x_c) leave the 3-D
    set into their layer's transit."""
    three, rs, L = cs.three, state_of(cs, ret), ret.layers
    x3, z3 = three.position[:, 0], three.position[:, 2]
    past = x3 >= ret.line if ret.side > 0 else x3 < ret.line
    cross = three.active & ~cs.image & past
    layer = jnp.clip(jnp.floor((z3 - ret.bed(x3)) / ret.d), 0, L - 1).astype(jnp.int32)
    m = jnp.where(cross, three.mass, 0.0).astype(rs.transit.dtype)
    q = jnp.stack([x3, z3, three.velocity[:, 0], three.velocity[:, 2], three.density], -1).astype(m.dtype)
    tgt = jnp.where(cross, layer, L)
    rs = rs.replace(transit=rs.transit.at[tgt].add(m, mode="drop"), sums=rs.sums.at[tgt].add(m[:, None] * q, mode="drop"),
                    returned=rs.returned + jnp.sum(m))
    three = three.replace(active=three.active & ~cross, mass=jnp.where(cross, 0.0, three.mass),
                          velocity=jnp.where(cross[:, None], 0.0, three.velocity))
    return _with(cs.replace(three=three), ret, rs)


def _outside_cell(ret: Return, transit, mean):
    """(L,) bool: the layer's water in transit (its mean x, z: ``mean[:, :2]``) has moved out
    of its cell, the d past the line along x and its layer's height (with d/2 leeway) in z."""
    d = ret.d
    lo, hi = (ret.line, ret.line + d) if ret.side > 0 else (ret.line - d, ret.line)
    bottom = ret.bed(ret.line) + jnp.arange(ret.layers, dtype=mean.dtype) * d
    out = (mean[:, 0] < lo) | (mean[:, 0] > hi) | (mean[:, 1] < bottom - 0.5 * d) | (mean[:, 1] > bottom + 1.5 * d)
    return (transit > 0) & out


def _start_particles(cs, ret: Return):
    """2. A full nursery becomes a 2-D particle where it stands, and the rest of its transit
    starts the next one in a free 2-D slot; a nursery whose water moved out of its cell
    (:func:`_outside_cell`: sparse water, a splash) becomes a 2-D particle of the mass it
    holds, and the layer's next one starts empty. Returns (state, whether a slot was taken)."""
    two, rs, phase = cs.two, state_of(cs, ret), cs.phase
    n2, L, d = two.capacity, ret.layers, ret.d
    transit, sums = rs.transit, rs.sums
    mean = sums / jnp.where(transit > 0, transit, 1.0)[:, None]
    whole = transit >= ret.particle_mass * (1.0 - 1e-6)  # float32 sums of 3-D masses fall short by round-off
    full = whole | _outside_cell(ret, transit, mean)
    free2 = ~two.active & (two.mass == 0)
    free_list = jnp.nonzero(free2, size=L, fill_value=n2)[0].astype(jnp.int32)
    rank = jnp.cumsum(full, dtype=jnp.int32) - 1
    slot = free_list[jnp.clip(rank, 0, L - 1)]
    ok = full & (slot < n2)
    old = rs.nursery
    done = jnp.where(ok, old, n2)
    # a whole particle's remainder below 1e-4 of a particle is round-off: the particle takes it
    excess = jnp.where(whole, transit - ret.particle_mass, 0.0)
    exact = whole & (excess > 1e-4 * ret.particle_mass)
    excess = jnp.where(exact, excess, 0.0)
    set2 = lambda a, v: a.at[done].set(v.astype(a.dtype), mode="drop")
    two = two.replace(position=set2(two.position, mean[:, :2]), velocity=set2(two.velocity, mean[:, 2:4]),
                      density=set2(two.density, mean[:, 4]),
                      mass=set2(two.mass, jnp.where(exact, ret.rho0 * d * d, transit / ret.width)))
    phase = phase.at[done].set(PLAIN, mode="drop")
    rest = jnp.concatenate([jnp.full((L, 1), ret.line, mean.dtype), mean[:, 1:]], -1) * excess[:, None]
    fresh = jnp.where(ok, slot, n2)
    phase = phase.at[fresh].set(NURSERY, mode="drop")
    two = two.replace(active=two.active.at[fresh].set(True, mode="drop"),
                      acceleration=two.acceleration.at[fresh].set(0.0, mode="drop"),
                      density_rate=two.density_rate.at[fresh].set(0.0, mode="drop"))
    rs = rs.replace(transit=jnp.where(ok, excess, transit), sums=jnp.where(ok[:, None], rest, sums),
                    nursery=jnp.where(ok, slot, old), short=rs.short | jnp.any(full & ~ok))
    return _with(cs.replace(two=two, phase=phase), ret, rs), jnp.any(ok)


def _place_nurseries(cs, ret: Return):
    """Every nursery: its transit's centre of mass, mean velocity and density; mass per width."""
    two, rs, L, d = cs.two, state_of(cs, ret), ret.layers, ret.d
    dtype = cs.three.position.dtype
    transit, nursery = rs.transit, rs.nursery
    has = transit > 0
    mean = rs.sums / jnp.where(has, transit, 1.0)[:, None]
    park = jnp.stack([jnp.full((L,), ret.line, dtype), ret.bed(ret.line) + (jnp.arange(L, dtype=dtype) + 0.5) * d], -1)
    npos = jnp.where(has[:, None], mean[:, :2].astype(dtype), park)
    two = two.replace(position=two.position.at[nursery].set(npos.astype(two.position.dtype)),
                      velocity=two.velocity.at[nursery].set(jnp.where(has[:, None], mean[:, 2:4], 0.0).astype(dtype)),
                      density=two.density.at[nursery].set(jnp.where(has, mean[:, 4], ret.rho0).astype(dtype)),
                      mass=two.mass.at[nursery].set((transit / ret.width).astype(two.mass.dtype)))
    return cs.replace(two=two)


def _belt(rs, ret: Return, dt, dtype):
    """At x_c: each layer's row of ghost nodes moves upstream with the width-averaged 3-D
    flow at its first column, so that the 2-D particles made from the water going back
    keep their spacing to it (fixed nodes fell behind them, d/2 to 3 d/2 away, and the
    changing kernel gradient held the backflow back at the interface). Past -d/2 the row's
    first slot moves to its far end, beyond the reach of every 2-D particle (no pair is
    missed). Downstream, past +d/2, the last slot moves to x_c, among the 2-D particles
    there (the 2-D list is rebuilt): a row held at +d/2 stood d to 2 d from the particles
    handed over at x_c, and the forward flow's axis depth moved 1.3 d from the full 3-D
    run's against 0.8 d. Returns (node positions (C L, 2), shift, head, (C L,) bool the
    slots that moved to the far end, () bool whether one moved to x_c)."""
    d, L, C = ret.d, ret.layers, ret.columns
    shift = rs.belt[:, 0] + rs.belt[:, 1] * dt
    fwd, bwd = shift >= 0.5 * d, shift < -0.5 * d
    shift = shift - d * fwd + d * bwd
    head = (rs.head - fwd.astype(jnp.int32) + bwd.astype(jnp.int32)) % C
    i, j = np.arange(C * L) // L, np.arange(C * L) % L  # node2's slots: column major, layer minor
    k = (jnp.asarray(i) - head[j]) % C
    x = ret.line + (k + 0.5).astype(dtype) * d + shift[j].astype(dtype)
    xz = jnp.stack([x, ret.bed(x) + (jnp.asarray(j, dtype) + 0.5) * d], -1)
    return xz, shift, head, bwd[j] & (k == C - 1), jnp.any(fwd)


def _set_nodes(cs, ret: Return, h, dt):
    """3. The nodes on either side, from the other set (both from the state before either
    changes); the step drifted them with their velocity: back onto the lattice. At x_c
    (side -1) only the 2-D ghost nodes, on rows that move with the flow (:func:`_belt`):
    the 3-D set sees the 2-D water through images. Returns (state, (N2,) bool the node
    slots that jumped to the far end of their row, () bool whether one jumped to x_c)."""
    two, three, rs = cs.two, cs.three, state_of(cs, ret)
    d, xr = ret.d, ret.x
    dtype = three.position.dtype
    reach = 2.0 * h + d
    span = ret.columns * d + reach + (d if ret.side < 0 else 0.0)  # at x_c the rows reach d/2 further
    line = ret.line
    lo3, hi3 = (line - span, line + reach) if ret.side > 0 else (line - reach, line + span)
    i3, ok3, over3 = _band(three.active, three.position[:, 0], lo3, hi3, ret.band3)
    over2, jumped, arrived = False, jnp.zeros((two.capacity,), bool), jnp.zeros((), bool)
    if ret.side > 0:
        xz2 = jnp.asarray(ret.node_xz2, dtype)
    else:
        xz2, shift, head, wrapped, arrived = _belt(rs, ret, dt, dtype)
        jumped = jumped.at[rs.node2].set(wrapped)
    if ret.side > 0:
        i2, ok2, over2 = _band(two.active, two.position[:, 0], xr - reach, xr + span, ret.band2)
        xz3 = jnp.asarray(ret.node_xz3, dtype)
        v3n, r3n, f3n = _nodes(xz3, two.position[i2], two.velocity[i2], two.density[i2], two.mass[i2], ok2, h,
                               ret.rho0, d, 1.0, ret.bed(xz3[:, 0]))
    p3 = three.position[i3][:, jnp.array([0, 2])]
    v3 = three.velocity[i3][:, jnp.array([0, 2])]
    v2n, r2n, f2n = _nodes(xz2, p3, v3, three.density[i3], three.mass[i3], ok3, h, ret.rho0, d, ret.width,
                           ret.bed(xz2[:, 0]))
    two = two.replace(position=two.position.at[rs.node2].set(xz2.astype(two.position.dtype)),
                      velocity=two.velocity.at[rs.node2].set(v2n.astype(dtype)),
                      density=two.density.at[rs.node2].set(r2n.astype(dtype)),
                      mass=two.mass.at[rs.node2].set((ret.rho0 * d * d * f2n).astype(dtype)))
    if ret.side < 0:
        first = head * ret.layers + jnp.arange(ret.layers)  # each layer's first column
        rs = rs.replace(belt=jnp.stack([shift, v2n[first, 0]], -1).astype(rs.belt.dtype), head=head)
    if ret.side > 0:
        rep = lambda a: jnp.repeat(a, ret.rows, 0)
        vel3 = jnp.stack([v3n[:, 0], jnp.zeros_like(v3n[:, 0]), v3n[:, 1]], -1)
        three = three.replace(position=three.position.at[rs.node3].set(jnp.asarray(ret.node_xyz3, dtype)),
                              velocity=three.velocity.at[rs.node3].set(rep(vel3).astype(dtype)),
                              density=three.density.at[rs.node3].set(rep(r3n).astype(dtype)),
                              mass=three.mass.at[rs.node3].set(rep(ret.rho0 * d * d * ret.spacing * f3n).astype(dtype)))
    return _with(cs.replace(two=two, three=three), ret, rs.replace(overflow=rs.overflow | over2 | over3)), jumped, arrived


def _image_nurseries(cs, ret: Return):
    """3'. At x_c: every nursery's n images in the 3-D set (its x, z, velocity (u, 0, w)
    and density on the rows across the width, mass per width times the row spacing), so
    that the 3-D set sees the water in transit where the 2-D set does."""
    two, three, rs, n = cs.two, cs.three, state_of(cs, ret), ret.rows
    dtype = three.position.dtype
    src = rs.nursery
    rep = lambda a: jnp.repeat(a, n)
    y = jnp.tile(jnp.asarray(ret.y_rows, dtype), ret.layers)
    pos = jnp.stack([rep(two.position[src, 0]), y, rep(two.position[src, 1])], -1)
    vel = jnp.stack([rep(two.velocity[src, 0]), jnp.zeros_like(y), rep(two.velocity[src, 1])], -1)
    put = lambda a, v: a.at[rs.node3].set(v.astype(a.dtype))
    three = three.replace(position=put(three.position, pos), velocity=put(three.velocity, vel),
                          density=put(three.density, rep(two.density[src])),
                          mass=put(three.mass, rep(two.mass[src]) * ret.spacing))
    return cs.replace(three=three)


def _enter_three(cs, ret: Return):
    """3'. Two-way x_r: a 2-D particle that went back upstream of x_r - d/2 becomes n 3-D
    particles where it stands, on the rows across the width (its x, z, velocity (u, 0, w),
    rates and density; mass per width times the row spacing: the width-integrated mass is
    exact), and its 2-D slot is freed. Returns (state, whether 3-D slots were taken)."""
    two, three, rs, n = cs.two, cs.three, state_of(cs, ret), ret.rows
    n2, n3, k = two.capacity, three.capacity, ret.entry
    x2 = two.position[:, 0]
    back = two.active & (cs.phase == PLAIN) & (x2 > ret.split) & (x2 < ret.x - 0.5 * ret.d)
    idx = jnp.nonzero(back, size=k, fill_value=n2)[0]
    ok = idx < n2
    src = jnp.minimum(idx, n2 - 1)
    free = ~three.active & (three.mass == 0)
    enough = jnp.sum(ok, dtype=jnp.int32) * n <= jnp.sum(free, dtype=jnp.int32)
    take = ok & enough
    slots = jnp.where(take[:, None], jnp.nonzero(free, size=k * n, fill_value=n3)[0].reshape(k, n), n3).reshape(-1)
    dtype = three.position.dtype
    rep = lambda a: jnp.repeat(a[src], n)
    y = jnp.tile(jnp.asarray(ret.y_rows, dtype), k)
    zero = jnp.zeros_like(y)
    put = lambda a, v: a.at[slots].set(v.astype(a.dtype), mode="drop")
    three = three.replace(
        position=put(three.position, jnp.stack([rep(two.position[:, 0]), y, rep(two.position[:, 1])], -1)),
        velocity=put(three.velocity, jnp.stack([rep(two.velocity[:, 0]), zero, rep(two.velocity[:, 1])], -1)),
        acceleration=put(three.acceleration, jnp.stack([rep(two.acceleration[:, 0]), zero,
                                                        rep(two.acceleration[:, 1])], -1)),
        density=put(three.density, rep(two.density)), density_rate=put(three.density_rate, rep(two.density_rate)),
        mass=put(three.mass, rep(two.mass) * ret.spacing), active=put(three.active, jnp.ones_like(y, bool)))
    gone = jnp.where(take, idx, n2)
    moved = jnp.sum(jnp.where(take, two.mass[src], 0.0)) * ret.width
    two = two.replace(active=two.active.at[gone].set(False, mode="drop"), mass=two.mass.at[gone].set(0.0, mode="drop"))
    rs = rs.replace(entered=rs.entered + moved.astype(rs.entered.dtype),
                    overflow=rs.overflow | (jnp.sum(back, dtype=jnp.int32) > k))
    cs = cs.replace(two=two, three=three, short=cs.short | (jnp.any(ok) & ~enough))
    return _with(cs, ret, rs), jnp.any(take)


def _count_backflow(cs, ret: Return):
    """4. 2-D particles that went back upstream of x_r (one-way: the driver warns; two-way:
    none stay there)."""
    two, rs = cs.two, state_of(cs, ret)
    x2 = two.position[:, 0]
    back = two.active & (cs.phase == PLAIN) & (x2 > ret.split) & (x2 < ret.x - 0.5 * ret.d)
    return _with(cs, ret, rs.replace(backflow=jnp.maximum(rs.backflow, jnp.sum(back, dtype=jnp.int32))))


def width_of(ret: Return, x):
    """b (m) a 2-D particle at x stands for: the upstream reach's width or this one's."""
    return jnp.where(x < ret.split, ret.upstream_width, ret.width)


def warn_if_backflow(backflow: int, x_r: float):
    """Warn where 2-D particles went back upstream of the one-way return interface."""
    if backflow > 0:
        warnings.warn(f"return interface at x = {x_r} m: up to {backflow} 2-D particles went back upstream of it. "
                      "The 3-D -> 2-D return is one-way: a surge travelling upstream from the 2-D reach does not "
                      "enter the 3-D model; move the return downstream or use the full 3-D model",
                      RuntimeWarning, stacklevel=3)
