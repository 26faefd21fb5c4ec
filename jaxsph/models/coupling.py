"""2-D/3-D coupling (paper section 1.3, Fig. 2a): the width-averaged 2-D model upstream
of an interface at x_c, the 3-D model downstream, stepped together in one jitted step.

Both particle sets live in fixed-capacity buffers; particles are handed over by masks
and slot allocation. A 2-D slot is in one of three phases:

PLAIN   an ordinary 2-D particle upstream of the window [x_c - W, x_c);
IMAGED  inside the window: it owns n = round(b/d) slots of the 3-D set holding its
        *images* -- copies at the 3-D rows y_k = (k - (n - 1)/2) s, s = b/n, with its
        x, z, velocity (u, 0, w) and density, re-set from it after every step and not
        integrated. They are the upstream neighbours the 3-D particles near x_c lack
        (the issue's "3-D images of the 2-D particles within 2h upstream").
GHOST   past x_c: its images became 3-D particles (they are integrated from now on),
        and the 2-D slot turned into their width average (mean x, z, u, w and
        density of its n copies), not integrated: the downstream neighbours the 2-D
        particles near x_c lack. Freed once the average is past x_c + W.

So nothing jumps: an image becomes a particle where it is, a 2-D particle becomes a
ghost where it is, and the Verlet lists stay valid (a fresh image appears at x_c - W,
further than cutoff + skin from every 3-D particle, so its missing pairs cannot
matter before the next rebuild; where it would be closer the 3-D list is rebuilt at
once). W = cutoff + skin + 2 d.

Mass (width-integrated): a 2-D particle of mass m (kg per m of width) stands for m b
kg of the channel; its n copies carry m s each, so the hand-over conserves mass
exactly, and the copies at spacing s across and d along x and z have the 3-D density
rho0. Counted: sum over 2-D particles not GHOST of m b + 3-D particles + outflow.

The paper's interface is one-way: the 2-D model upstream never learns what happens
downstream except through the ghosts' pressure within 2h. That is right where the
flow at x_c is supercritical (the expansions of channel A); where it is not (a surge
running upstream into the narrow reach, the paper's open problem), the run records the
interface Froude number and the 3-D particles that went back upstream of x_c, and the
driver warns. A two-way interface (``Interface.two_way``) frees a handed-over slot
instead of making it a ghost: the 2-D set sees the 3-D water downstream through moving
rows of ghost nodes, and 3-D water that goes back upstream of x_c is collapsed into 2-D
particles (:mod:`jaxsph.collapse` with side -1).
"""
from __future__ import annotations

import dataclasses
import math
import warnings

import jax
import jax.numpy as jnp
import numpy as np

from ..particles.state import ParticleState

PLAIN, IMAGED, GHOST = 0, 1, 2
NURSERY, NODE = 3, 4  # the return interface's 2-D phases (jaxsph.collapse)


class CouplingError(ValueError):
    """A coupled set-up that cannot work (the message names the field)."""


@dataclasses.dataclass(frozen=True)
class Interface:
    """A 2-D -> 3-D interface (static; lengths in m).

    x: the interface x_c.  width: the channel width b at x_c.  rows: copies across, n.
    window: W, the length of the image band upstream and of the ghost band downstream.
    buffer: most 2-D particles in either band (compacted work arrays; more is reported).
    two_way: a handed-over 2-D slot is freed instead of becoming a ghost; the 2-D set sees
    the 3-D water downstream through fixed ghost nodes, and 3-D water that goes back
    upstream is collapsed into 2-D particles (:mod:`jaxsph.collapse`, side -1).
    """

    x: float
    width: float
    rows: int
    window: float
    buffer: int
    two_way: bool = False  # coupling.direction = "two-way": no ghosts, water crosses back (jaxsph.collapse)

    @property
    def spacing(self) -> float:
        """s = b / n, the copies' spacing across (m)."""
        return self.width / self.rows

    @property
    def y_rows(self) -> np.ndarray:
        return (np.arange(self.rows) - 0.5 * (self.rows - 1)) * self.spacing

    @property
    def hysteresis(self) -> float:
        """An imaged particle is un-imaged only this far (m) upstream of the window's start,
        so a particle hovering at x_c - W is not imaged and freed step after step."""
        return 0.25 * self.window


def box_margin(d: float, h_over_d: float, skin_h: float) -> float:
    """How far (m) each set's box reaches past the interface: the band W plus 2 d
    (W = 2 h + skin + 2 d, skin = skin_h h)."""
    h = h_over_d * d
    return 2.0 * h + skin_h * h + 4.0 * d


def make_interface(x: float, width: float, d: float, cutoff: float, skin: float, max_depth: float,
                   two_way: bool = False) -> Interface:
    rows = max(1, int(round(width / d)))
    window = cutoff + skin + 2.0 * d
    # particles of the 2-D set in a band of length W (+ hysteresis), at twice the lattice density
    buffer = int(2 * math.ceil(1.25 * window / d + 2) * math.ceil(max_depth / d + 2))
    return Interface(x=float(x), width=float(width), rows=rows, window=float(window), buffer=buffer,
                     two_way=bool(two_way))


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class CoupledState:
    """The two particle sets and the interface's bookkeeping.

    two: the 2-D set (N2 slots).  three: the 3-D set (N3 slots).
    phase: (N2,) int32, PLAIN / IMAGED / GHOST.  links: (N2, n) int32, the 3-D slots
    of a slot's images or copies (N3: none).  image: (N3,) bool, the slot holds an
    image (not integrated, not counted).  handed: () kg per m of width, the 2-D mass
    handed to the 3-D set so far.  backflow: () int32, the most 3-D particles upstream of x_c - d at
    any step (0 for a one-way interface that works).  overflow: () bool, a band held
    more 2-D particles than the interface's buffer (the run is then wrong: reported).
    short: () bool, the 3-D buffer had too few free slots for the images wanted (the
    driver grows the buffer and runs the chunk again).  outflow3: () kg, the mass of
    3-D particles that left through the outflow and whose slots a resize took back
    (:func:`resize_three`; the others still hold theirs, inactive).
    """

    two: ParticleState
    three: ParticleState
    phase: jnp.ndarray
    links: jnp.ndarray
    image: jnp.ndarray
    handed: jnp.ndarray
    backflow: jnp.ndarray
    overflow: jnp.ndarray
    short: jnp.ndarray
    outflow3: jnp.ndarray
    ret: object = None  # jaxsph.collapse.ReturnState of a chain 2-D -> 3-D -> 2-D, else None
    back: object = None  # jaxsph.collapse.ReturnState of a two-way interface's 3-D -> 2-D half, else None

    def replace(self, **kw) -> "CoupledState":
        return dataclasses.replace(self, **kw)


def init_state(two: ParticleState, three: ParticleState, iface: Interface) -> CoupledState:
    n2, n3 = two.capacity, three.capacity
    return CoupledState(two=two, three=three, phase=jnp.full((n2,), PLAIN, jnp.int32),
                        links=jnp.full((n2, iface.rows), n3, jnp.int32), image=jnp.zeros((n3,), bool),
                        handed=jnp.zeros((), two.mass.dtype), backflow=jnp.zeros((), jnp.int32),
                        overflow=jnp.zeros((), bool), short=jnp.zeros((), bool),
                        outflow3=jnp.zeros((), three.mass.dtype))


def _imaged(phase, links, k, n2, n3):
    """The IMAGED slots compacted (k of them, n2 = none): (index, ok, source, their 3-D
    slots (k, n)): every per-step scatter of the interface works on these k rows, not on
    all N2 (the band holds at most k)."""
    idx = jnp.nonzero(phase == IMAGED, size=k, fill_value=n2)[0]
    ok = idx < n2
    src = jnp.minimum(idx, n2 - 1)
    return idx, ok, src, jnp.where(ok[:, None], links[src], n3)


def exchange(cs: CoupledState, iface: Interface):
    """The interface after a step of both sets: un-image, image, move the images,
    hand over, average the ghosts, free them (module docstring).

    Returns (state, new (N3,) bool: slots that became images now).
    """
    cs = _free_returned_images(cs, iface)
    cs, new = _image_entering(cs, iface)
    cs, imaged = _move_images(cs, iface, new)
    cs = _hand_over(cs, iface, imaged)
    if not iface.two_way:
        cs = _average_ghosts(cs, iface)
    real3 = cs.three.active & ~cs.image
    backflow = jnp.maximum(cs.backflow, jnp.sum(real3 & (cs.three.position[:, 0] < iface.x - iface.spacing),
                                                dtype=jnp.int32))
    return cs.replace(backflow=backflow), new


def _free_returned_images(cs: CoupledState, iface: Interface) -> CoupledState:
    """1. The images of particles that went back upstream out of the window are freed."""
    two, three = cs.two, cs.three
    n2, n3, k = two.capacity, three.capacity, iface.buffer
    back = (cs.phase == IMAGED) & (two.position[:, 0] < iface.x - iface.window - iface.hysteresis)
    _, ok0, src0, slots0 = _imaged(cs.phase, cs.links, k, n2, n3)
    freed = jnp.zeros((n3,), bool).at[jnp.where(back[src0][:, None] & ok0[:, None], slots0, n3).reshape(-1)].set(
        True, mode="drop")
    three = three.replace(active=three.active & ~freed, mass=jnp.where(freed, 0.0, three.mass))
    return cs.replace(three=three, image=cs.image & ~freed, links=jnp.where(back[:, None], n3, cs.links),
                      phase=jnp.where(back, PLAIN, cs.phase))


def _image_entering(cs: CoupledState, iface: Interface):
    """2. Particles entering the window get n free 3-D slots (free: inactive and massless;
    an outflowed slot keeps its mass, so it is counted, never reused). Returns (state,
    new (N3,) bool: the slots taken)."""
    two, three = cs.two, cs.three
    n3, n, k = three.capacity, iface.rows, iface.buffer
    x2 = two.position[:, 0]
    want = two.active & (cs.phase == PLAIN) & (x2 >= iface.x - iface.window) & (x2 < iface.x + iface.window)
    rank = jnp.cumsum(want, dtype=jnp.int32) - 1
    free = ~three.active & (three.mass == 0)
    free_list = jnp.nonzero(free, size=k * n, fill_value=n3)[0].astype(jnp.int32)
    take = want & (rank < k) & ((rank + 1) * n <= jnp.sum(free, dtype=jnp.int32))
    slot = jnp.clip(rank, 0, k - 1)[:, None] * n + jnp.arange(n, dtype=jnp.int32)[None, :]
    n_new = jnp.sum(take, dtype=jnp.int32) * n  # ranks 0.. took free_list[:n_new]
    new = jnp.zeros((n3,), bool).at[jnp.where(jnp.arange(k * n) < n_new, free_list, n3)].set(True, mode="drop")
    return cs.replace(links=jnp.where(take[:, None], free_list[slot], cs.links),
                      phase=jnp.where(take, IMAGED, cs.phase),
                      short=cs.short | jnp.any(want & (rank < k) & ~take),
                      overflow=cs.overflow | jnp.any(want & (rank >= k))), new


def _move_images(cs: CoupledState, iface: Interface, new):
    """3. The images follow their 2-D particles (spread across the width, mass times the
    row spacing). Returns (state, the imaged rows (ok, source, slots) for the hand-over)."""
    two, three = cs.two, cs.three
    n2, n3, n, k = two.capacity, three.capacity, iface.rows, iface.buffer
    _, ok, src, slots2 = _imaged(cs.phase, cs.links, k, n2, n3)
    overflow = cs.overflow | (jnp.sum((cs.phase == IMAGED).astype(jnp.int32)) > k)
    slots = slots2.reshape(-1)
    rep = lambda a: jnp.repeat(a, n)
    y = jnp.tile(jnp.asarray(iface.y_rows, three.position.dtype), k)
    pos = jnp.stack([rep(two.position[src, 0]), y, rep(two.position[src, 1])], -1)
    vel = jnp.stack([rep(two.velocity[src, 0]), jnp.zeros_like(y), rep(two.velocity[src, 1])], -1)
    put = lambda a, v: a.at[slots].set(v, mode="drop")
    three = three.replace(
        position=put(three.position, pos), velocity=put(three.velocity, vel),
        density=put(three.density, rep(two.density[src])),
        mass=put(three.mass, rep(two.mass[src]) * iface.spacing),
        active=put(three.active, True),
        # an image's own rates are not used while it is one; the last ones computed
        # (with the full neighbourhood near x_c) start its first kick as a particle
        acceleration=jnp.where(new[:, None], 0.0, three.acceleration),
        density_rate=jnp.where(new, 0.0, three.density_rate))
    return cs.replace(three=three, image=cs.image.at[slots].set(True, mode="drop"), overflow=overflow), (ok, src, slots2)


def _hand_over(cs: CoupledState, iface: Interface, imaged) -> CoupledState:
    """4. A particle past x_c gives its images to the 3-D set and becomes a ghost (two-way:
    its slot is freed; the ghost nodes show the 2-D set its copies)."""
    ok, src, slots2 = imaged
    n3 = cs.three.capacity
    cross = (cs.phase == IMAGED) & (cs.two.position[:, 0] >= iface.x)
    image = cs.image.at[jnp.where(cross[src][:, None] & ok[:, None], slots2, n3).reshape(-1)].set(False, mode="drop")
    handed = cs.handed + jnp.sum(jnp.where(cross, cs.two.mass, 0.0))
    if iface.two_way:
        two = cs.two.replace(active=cs.two.active & ~cross, mass=jnp.where(cross, 0.0, cs.two.mass))
        return cs.replace(two=two, image=image, phase=jnp.where(cross, PLAIN, cs.phase),
                          links=jnp.where(cross[:, None], n3, cs.links), handed=handed)
    return cs.replace(image=image, phase=jnp.where(cross, GHOST, cs.phase), handed=handed)


def _average_ghosts(cs: CoupledState, iface: Interface) -> CoupledState:
    """5. Ghosts: the width average of their copies; freed past the ghost band."""
    two, three, phase, links = cs.two, cs.three, cs.phase, cs.links
    n2, n3, k = two.capacity, three.capacity, iface.buffer
    gidx = jnp.nonzero(phase == GHOST, size=k, fill_value=n2)[0]
    overflow = cs.overflow | (jnp.sum((phase == GHOST).astype(jnp.int32)) > k)
    gok = gidx < n2
    gsrc = jnp.minimum(gidx, n2 - 1)
    cp = jnp.minimum(links[gsrc], n3 - 1)  # (k, n)
    mean = lambda a: jnp.mean(a[cp], 1)
    gpos = jnp.stack([mean(three.position[:, 0]), mean(three.position[:, 2])], -1)
    gvel = jnp.stack([mean(three.velocity[:, 0]), mean(three.velocity[:, 2])], -1)
    tgt = jnp.where(gok, gidx, n2)
    leave = gok & (gpos[:, 0] > iface.x + iface.window)
    two = two.replace(position=two.position.at[tgt].set(gpos.astype(two.position.dtype), mode="drop"),
                      velocity=two.velocity.at[tgt].set(gvel.astype(two.velocity.dtype), mode="drop"),
                      density=two.density.at[tgt].set(mean(three.density).astype(two.density.dtype), mode="drop"),
                      active=two.active.at[jnp.where(leave, gidx, n2)].set(False, mode="drop"),
                      mass=two.mass.at[jnp.where(leave, gidx, n2)].set(0.0, mode="drop"))  # a free slot
    gone = jnp.zeros((n2,), bool).at[jnp.where(leave, gidx, n2)].set(True, mode="drop")
    return cs.replace(two=two, phase=jnp.where(gone, PLAIN, phase), links=jnp.where(gone[:, None], n3, links),
                      overflow=overflow)


def resize_three(cs: CoupledState, capacity: int, park, rho0: float, escaped=None) -> CoupledState:
    """The state with the 3-D set in a buffer of ``capacity`` slots (host side, between
    chunks): its particles and images (the active slots) and the ``escaped`` slots (N3,)
    bool (particles that left over the box's top, :func:`jaxsph.outflow.escaped`: kept, so
    that the results go on counting them as escaped; None: none) first, in their order, then
    free slots (inactive, massless, at rest at ``park`` (D,)). The slots of particles that
    left through the outflow are taken back, their mass added to ``outflow3``; the links
    (and a chain's nodes) follow their slots, 'none' becomes ``capacity``. Slot order is no
    physics: the pairs are summed in another order, equal to round-off."""
    three = jax.device_get(cs.three)
    n3 = three.position.shape[0]
    act = np.asarray(three.active)
    mass = np.asarray(three.mass)
    escaped = np.zeros_like(act) if escaped is None else np.asarray(escaped) & ~act
    keep = np.flatnonzero(act | escaped)
    if keep.size > capacity:
        raise ValueError(f"3-D buffer of {capacity} slots: {keep.size} particles, images and escaped particles "
                         "are in use")
    gone = float(np.sum(mass[~act & ~escaped], dtype=np.float64))
    new_of = np.full(n3 + 1, capacity, np.int64)  # old slot (n3: 'none') -> new slot
    new_of[keep] = np.arange(keep.size)
    extra = capacity - keep.size

    def put(a, fill):
        a = np.asarray(a)
        tail = np.broadcast_to(np.asarray(fill, a.dtype), (extra,) + a.shape[1:])
        return jnp.asarray(np.concatenate([a[keep], tail]))

    three = three.replace(position=put(three.position, park), velocity=put(three.velocity, 0.0),
                          density=put(three.density, rho0), mass=put(three.mass, 0.0),
                          active=put(three.active, False), acceleration=put(three.acceleration, 0.0),
                          density_rate=put(three.density_rate, 0.0))
    remap = lambda idx: jnp.asarray(new_of[np.asarray(idx)].astype(np.int32))
    ret, back = cs.ret, cs.back
    if ret is not None:
        ret = ret.replace(node3=remap(ret.node3))
    if back is not None:
        back = back.replace(node3=remap(back.node3))
    return cs.replace(three=three, image=put(cs.image, False), links=remap(cs.links), ret=ret, back=back,
                      short=jnp.zeros((), bool),
                      outflow3=jnp.asarray(float(cs.outflow3) + gone, cs.outflow3.dtype))


def min_real_x(cs: CoupledState):
    """Smallest x (m) of a 3-D particle that is not an image (+inf if none)."""
    real = cs.three.active & ~cs.image
    return jnp.min(jnp.where(real, cs.three.position[:, 0], jnp.inf))


def width_integrated_mass(cs: CoupledState, iface: Interface, ret=None):
    """(2-D mass x b, 3-D mass, outflow mass) in kg, float64 on the host. With a return
    interface ``ret`` (:mod:`jaxsph.collapse`), a 2-D particle of the downstream reach
    counts with its width, its nurseries (water in transit) included, its nodes not."""
    two, three = jax.device_get((cs.two, cs.three))
    phase, image = np.asarray(cs.phase), np.asarray(cs.image)
    m2 = np.asarray(two.mass, np.float64)
    m3 = np.asarray(three.mass, np.float64)
    a2, a3 = np.asarray(two.active), np.asarray(three.active)
    b = np.full(m2.shape, iface.width)
    counted = a2 & (phase != GHOST) & (phase != NODE)
    out2 = 0.0
    if ret is not None:
        b = np.where(np.asarray(two.position)[:, 0] < ret.split, iface.width, ret.width)
        out2 = float(np.sum(m2[~a2]) * ret.width)  # the downstream 2-D reach's outflow
    m2d = float(np.sum((m2 * b)[counted]))
    m3d = float(np.sum(m3[a3 & ~image]))
    out = float(np.sum(m3[~a3])) + out2 + float(cs.outflow3)
    return m2d, m3d, out


def warn_if_not_one_way(froude, depth, backflow, d, x_c):
    """Warn where the one-way interface is wrong: water at x_c flowing subcritically
    (Fr < 1), or 3-D particles that went back upstream of it (the paper's open problem)."""
    froude, depth = np.asarray(froude), np.asarray(depth)
    wet = depth > d
    sub = wet & (froude < 1.0)
    if int(backflow) > 0 or np.any(sub):
        what = []
        if np.any(sub):
            what.append(f"the flow at the interface was subcritical (Fr < 1) at {int(sub.sum())} output(s), "
                        f"lowest Fr = {float(np.min(froude[sub])):.3g}")
        if int(backflow) > 0:
            what.append(f"up to {int(backflow)} 3-D particles went back upstream of x_c")
        warnings.warn(f"coupling interface at x = {x_c} m: " + "; ".join(what) + ". The 2-D/3-D coupling is one-way "
                      "(paper section 1.3): a disturbance travelling upstream into the 2-D reach is not "
                      "represented there; rerun it two-way (`--set coupling.direction=two-way`, "
                      "or case.with_settings(['coupling.direction=two-way'])), move the interface upstream or "
                      "use the full 3-D model",
                      RuntimeWarning, stacklevel=3)
