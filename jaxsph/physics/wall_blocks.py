"""Solid blocks beside a channel whose width steps (3-D expansions and contractions), and
under a profiled bed (2-D and 3-D: the same blocks in the x-z plane, with the bed's lowest
plane as their cap; :meth:`jaxsph.channels.Channel.bed_blocks`).

A channel of piecewise-constant width b_k on reaches x_k < x < x_{k+1} has, on each side,
the solid {y > b_k/2} beside reach k. It is built from one full plane wall, the *cap*
y = b_max/2 of the widest reach, and for every narrower reach a *block*

    B_k = {x_k < x < x_{k+1}, b_k/2 < y < b_max/2}

(one side shown; a missing x_k or x_{k+1} is -inf or +inf). The kernel volume cut off
by a block follows from the half-space and right-angle tables of :mod:`jaxsph.walls`:
with Q_s(a, c) the kernel volume of the quadrant behind two orthogonal planes at
*signed* distances a, c (a particle may stand in front of one and behind the other),

    Q_s(a, c) = Q(a, c)                          a >= 0, c >= 0
              = Gamma(c) - Q(|a|, c)             a < 0 <= c
              = Gamma(a) - Q(a, |c|)             c < 0 <= a
              = 1 - Gamma(|a|) - Gamma(|c|) + Q(|a|, |c|)   both < 0

the block's volume is V = Q_s(l_f, l_hi) - Q_s(l_f, l_lo) - Q_s(l_cap, l_hi) + Q_s(l_cap, l_lo)
(l_f: distance to the block's face y = b_k/2, l_lo, l_hi: to the planes x = x_k, x_{k+1}
with normal +x, l_cap: to the cap). Its gradient is exact (the chain rule through the
tables), and the pressure-normal and continuity wall terms need nothing else: they are
-grad of the cut-off volume (docs/physics.md, "Channels"), so the edges of a step are as
exact as a flat wall.

Friction and the tangential pressure support act per face, as for a plane, weighted by
omega = (the block's volume) / (the sum of Gamma over the block's face planes the particle
is in front of): 1 along a face far from its ends, falling to 0 past them; near a convex
edge, where a particle faces two faces of one block, the volume is shared between them
in proportion to their Gamma, so it is counted once. The bed's corner with a face is the
bed-plane corner table weighted by the same omega (exact away from the face's ends; an
approximation within 2h of an edge, where three planes meet), and its gradient is the
product's, grad omega included (:class:`BlockGeometry`): omega changes past a block's end,
and without that term the wall force would be no gradient there (water at rest circulates).
A width step's faces are vertical, so the hydrostatic pressure continuation (g.n = 0) adds
nothing there; a bed's faces take it as a plane bed does, weighted by omega
(:func:`jaxsph.walls.wall_acceleration`).
"""
from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

from . import depth, smallmat
from .plane_integrals import ORTHOGONAL_TOL, approach_limit, corner_volume_and_gradient, wall_integrals


@dataclasses.dataclass(frozen=True)
class Block:
    """One solid block (static). Each plane is (unit normal (D,), offset c), n.r = c.

    face: the block's side face (normal into the fluid; vertical, along x or at an angle to
    it where the width tapers).  lo, hi: the planes x = x_k and x = x_{k+1}, normal +x
    (None: the block runs to -inf / +inf).  cap: the full side wall of the widest reach on
    the same side.  lo_face, hi_face: whether the end plane is a face the water sees (a
    step); False where the next block continues the side wall at the same width (a change
    of taper), so that friction, support and contact act at the side faces only.
    """

    face: tuple
    lo: tuple | None
    hi: tuple | None
    cap: tuple
    lo_face: bool = True
    hi_face: bool = True

    def faces(self) -> list:
        """(unit normal into the fluid (D,), offset) of the faces the water sees."""
        out = [(np.asarray(self.face[0], float), float(self.face[1]))]
        if self.hi is not None and self.hi_face:
            out.append((np.asarray(self.hi[0], float), float(self.hi[1])))
        if self.lo is not None and self.lo_face:  # the end face at x_k looks upstream: the plane reversed
            out.append((-np.asarray(self.lo[0], float), -float(self.lo[1])))
        return out


def bounded_against(blocks) -> list:
    """For each face the blocks' faces list (in :func:`block_geometry`'s order), the normals of
    the plane walls its block does not reach behind: a block that ends at a plane (its lo or hi)
    lies on the fluid side of every wall parallel to that plane beyond it, so the wall's
    half-space and the block do not overlap and no corner between them is counted
    (:func:`jaxsph.walls.wall_geometry`). A wall whose solid lies at lower x than a block
    bounded at lo has the normal lo's normal (+x); beyond hi, minus hi's."""
    out = []
    for b in blocks:
        ends = ([np.asarray(b.lo[0], float)] if b.lo is not None else []) + \
               ([-np.asarray(b.hi[0], float)] if b.hi is not None else [])
        out += [tuple(ends)] * len(b.faces())
    return out


def _dist(position, plane):
    n, c = plane
    return smallmat.matmul(position, jnp.asarray(n, position.dtype)) - c


def signed_half(l, h, dim):
    """(Gamma_s(l), dGamma_s/dl): kernel volume behind a plane at signed distance l."""
    wi = wall_integrals(jnp.abs(l), h, dim)
    return jnp.where(l >= 0, wi.volume, 1.0 - wi.volume), -wi.plane


def signed_quadrant(a, c, h, dim, cos_phi: float = 0.0):
    """(Q_s, dQ_s/da, dQ_s/dc) for signed distances a, c (module docstring) of two planes
    whose normals meet at n_a . n_c = cos_phi (static; 0: a right angle). Where the signs
    differ, one plane is reversed (the region in front of it is behind the reversed plane),
    and the reversed pair meets at -cos_phi: its corner table is the other one."""
    A, C = jnp.abs(a), jnp.abs(c)
    wa, wc = wall_integrals(A, h, dim), wall_integrals(C, h, dim)
    pa, pc = a >= 0, c >= 0
    q, qa, qc = corner_volume_and_gradient(A, C, h, dim, cos_phi)
    if cos_phi == 0.0:  # both pairs meet at a right angle: one table
        qm, qam, qcm = q, qa, qc
    else:
        qm, qam, qcm = corner_volume_and_gradient(A, C, h, dim, -cos_phi)
    val = jnp.where(pa & pc, q, jnp.where(pc, wc.volume - qm, jnp.where(pa, wa.volume - qm,
                                                                          1.0 - wa.volume - wc.volume + q)))
    same = pa == pc
    da = jnp.where(pc, jnp.where(same, qa, qam), -wa.plane - jnp.where(same, qa, qam))
    dc = jnp.where(pa, jnp.where(same, qc, qcm), -wc.plane - jnp.where(same, qc, qcm))
    return val, da, dc


class BlockGeometry:
    """Per particle: the blocks' extra gradient and the faces' distances and weights.

    volume (N,): the kernel volume the blocks cut off (-).
    extra_gradient (N, D): -grad of the blocks' cut-off volume (adds to the walls'
    corner gradient).  face_normals (F, D) numpy, into the fluid.  face_distance (N, F) m.
    face_weight (N, F): omega, 0 where the particle is behind the face plane.
    face_integrals: the wall integrals (N, F) at max(face distance, 0) (weight 0 behind a face).
    face_weight_gradient (N, F, D): grad of omega (1/m), where omega is neither clipped nor 0,
    so that a term weighted by omega (the bed's corner) has its exact gradient.
    """

    def __init__(self, volume, extra_gradient, face_normals, face_distance, face_weight, face_integrals,
                 face_weight_gradient):
        self.face_weight_gradient = face_weight_gradient
        self.face_integrals = face_integrals
        self.volume = volume
        self.extra_gradient = extra_gradient
        self.face_normals = face_normals
        self.face_distance = face_distance
        self.face_weight = face_weight


def _plan(blocks):
    """The static layout of :func:`block_geometry` (numpy): every quadrant and half-space
    term of every block, and every face, as rows of planes with their block and sign, so
    that the tables are evaluated once on (N, terms) arrays instead of once per term (the
    traced graph of a channel with four blocks was ~10^4 operations, most of its compile time)."""
    quad, half, faces = [], [], []  # (plane a, plane c, sign, block), (plane, sign, block), (normal, offset, block)
    for k, b in enumerate(blocks):
        for sign, end in ((1.0, b.hi), (-1.0, b.lo)):
            if end is None:
                if sign > 0:  # the block runs to +inf: the half-spaces behind face and cap
                    half += [(b.face, 1.0, k), (b.cap, -1.0, k)]
                continue  # a block from -inf: its x < x_k quadrant is empty
            quad += [(b.face, end, sign, k), (b.cap, end, -sign, k)]
        faces += [(n, c, k) for n, c in b.faces()]
    return quad, half, faces


COS_DECIMALS = 9  # a corner's n_a . n_c, rounded: the key of its table (plane_integrals.wedge_table)


def _cos(row) -> float:
    """n_a . n_c of a quadrant row's two planes (static), 0.0 for a right angle."""
    c = float(np.dot(np.asarray(row[0][0], float), np.asarray(row[1][0], float)))
    return 0.0 if abs(c) < 1e-12 else round(c, COS_DECIMALS)


def _planes(rows, dtype):
    return (jnp.asarray(np.stack([np.asarray(r[0], float) for r in rows]), dtype),
            jnp.asarray(np.array([float(r[1]) for r in rows]), dtype))


def block_geometry(position, blocks, h, dim: int) -> BlockGeometry:
    dtype = position.dtype
    n_blocks = len(blocks)
    quad, half, faces = _plan(blocks)
    grad = jnp.zeros_like(position)
    vol = jnp.zeros(position.shape[:1] + (n_blocks,), dtype)
    dvol = jnp.zeros(position.shape[:1] + (n_blocks, dim), dtype)  # grad of each block's volume
    # the quadrants, one evaluation per corner angle (a right angle, and the angles of a
    # tapered face with the end planes)
    for cos_phi in sorted({_cos(q) for q in quad}):
        rows = [q for q in quad if _cos(q) == cos_phi]
        na, ca = _planes([q[0] for q in rows], dtype)
        nc, cc = _planes([q[1] for q in rows], dtype)
        sign = np.array([q[2] for q in rows])
        member = np.zeros((len(rows), n_blocks))
        member[np.arange(len(rows)), [q[3] for q in rows]] = sign
        v, da, dc = signed_quadrant(smallmat.matmul(position, na.T) - ca, smallmat.matmul(position, nc.T) - cc,
                                    h, dim, cos_phi)  # (N, Q)
        sgn = jnp.asarray(sign, dtype)
        mem = jnp.asarray(member, dtype)
        vol = vol + jnp.dot(v, mem)
        grad = grad - smallmat.matmul(da * sgn, na) - smallmat.matmul(dc * sgn, nc)
        dvol = dvol + jnp.einsum("nq,qb,qd->nbd", da, mem, na) + jnp.einsum("nq,qb,qd->nbd", dc, mem, nc)
    if half:
        nh, ch = _planes([r[0] for r in half], dtype)
        sign = np.array([r[1] for r in half])
        member = np.zeros((len(half), n_blocks))
        member[np.arange(len(half)), [r[2] for r in half]] = sign
        v, dv = signed_half(smallmat.matmul(position, nh.T) - ch, h, dim)
        mem = jnp.asarray(member, dtype)
        vol = vol + smallmat.matmul(v, mem)
        grad = grad - smallmat.matmul(dv * jnp.asarray(sign, dtype), nh)
        dvol = dvol + jnp.einsum("nq,qb,qd->nbd", dv, mem, nh)
    dvol = jnp.where((vol > 0.0)[..., None], dvol, 0.0)
    vol = jnp.maximum(vol, 0.0)  # (N, B)
    normals = np.stack([f[0] for f in faces])
    fn = jnp.asarray(normals, dtype)
    lf = smallmat.matmul(position, fn.T) - jnp.asarray(np.array([f[1] for f in faces]), dtype)  # (N, F)
    fi = wall_integrals(jnp.maximum(lf, 0.0), h, dim)
    # omega: the block's volume shared among the faces the particle is in front of,
    # in proportion to their planes' Gamma (near a convex edge it faces two), so the
    # block is counted once by friction, support and the bed's corner
    of_block = np.array([f[2] for f in faces])
    gam = jnp.where(lf > 0, fi.volume, 0.0)
    face_member = np.zeros((len(faces), n_blocks))
    face_member[np.arange(len(faces)), of_block] = 1.0
    total_g = smallmat.matmul(gam, jnp.asarray(face_member, dtype))  # (N, B)
    g_safe = jnp.maximum(total_g, 1e-12)
    ratio = vol / g_safe
    w = jnp.where(total_g > 1e-12, jnp.clip(ratio, 0.0, 1.0), 0.0)
    weights = jnp.where(gam > 0, w[:, of_block], 0.0)
    # grad omega = grad V / G - V grad G / G^2 where 0 < V/G < 1, with grad G the sum over the
    # faces in front of dGamma/dl n = -(the kernel's integral over the plane) n
    dgam = jnp.where(lf > 0, -fi.plane, 0.0)  # (N, F)
    dtotal_g = jnp.einsum("nf,fb,fd->nbd", dgam, jnp.asarray(face_member, dtype), fn)
    dw = dvol / g_safe[..., None] - (ratio / g_safe)[..., None] * dtotal_g
    dw = jnp.where(((total_g > 1e-12) & (ratio > 0.0) & (ratio < 1.0))[..., None], dw, 0.0)
    dweights = jnp.where((gam > 0)[..., None], dw[:, of_block], 0.0)
    return BlockGeometry(jnp.sum(vol, -1), grad, normals, lf, weights, fi, dweights)


def inside_any(position, blocks, xp=jnp):
    """(N,) bool: inside some block's solid (a fault). ``xp=np``: on numpy arrays (the set-up's
    fill, no JAX operation to compile)."""
    dist = _dist if xp is jnp else (lambda x, plane: x @ np.asarray(plane[0], float) - plane[1])
    out = xp.zeros(position.shape[:1], bool)
    for b in blocks:
        ins = (dist(position, b.face) < 0) & (dist(position, b.cap) > 0)
        if b.hi is not None:
            ins = ins & (dist(position, b.hi) < 0)
        if b.lo is not None:
            ins = ins & (dist(position, b.lo) > 0)
        out = out | ins
    return out


def near_any(position, blocks, h):
    """(N,) bool: within 2h of a block face (its plane, in front of it) or inside."""
    out = jnp.zeros(position.shape[:1], bool)
    for b in blocks:
        for plane, sgn in ((b.face, 1.0), (b.hi, 1.0), (b.lo, -1.0)):
            if plane is None:
                continue
            l_ = sgn * _dist(position, plane)
            out = out | (jnp.abs(l_) < 2.0 * h)
    return out | inside_any(position, blocks)


def within_reach(position, blocks, h):
    """(N,) bool: within 2h of some block's solid, along every bounding plane: in front of
    its face by less than 2h (or behind it) and within 2h of its x range. A superset of
    the points whose kernel support meets a block (the solid is the intersection of those
    half-spaces); beyond it every term of :func:`block_geometry` is zero or weighted by
    omega = 0. Tighter than :func:`near_any`, whose planes run through the fluid."""
    out = jnp.zeros(position.shape[:1], bool)
    for b in blocks:
        near = _dist(position, b.face) < 2.0 * h
        if b.lo is not None:
            near = near & (_dist(position, b.lo) > -2.0 * h)
        if b.hi is not None:
            near = near & (_dist(position, b.hi) < 2.0 * h)
        out = out | near
    return out


CAPACITY_MARGIN = 1.5  # particles the region can hold beyond its volume / d^D (compression, a loose lattice)


def capacity(blocks, d: float, h_max: float, lower, upper, height: float | None = None) -> int:
    """Slots for the particles :func:`within_reach` of the blocks (static), from the
    region's volume inside the domain box (``lower``, ``upper``, m), in particles of d^D,
    times CAPACITY_MARGIN. More particles than this fall back to evaluating the blocks for
    every particle passed (exact, slower).

    A block beside a width step (3-D, its face vertical): a 2h layer in front of its face
    over its x range widened by 2h at each end, and at each end a 2h band across the block's
    own width (face to cap) plus 2h, up to ``height`` (m) above the box's floor (None: the
    box's height). A block of a profiled bed (its face not vertical, 2-D or 3-D): a 2h layer
    above its face over its x range widened by 2h at each end (its ends are the neighbouring
    blocks' or a wall's: no band across it), across the box's width in 3-D."""
    lower, upper = np.asarray(lower, float), np.asarray(upper, float)
    size = upper - lower
    dim = size.size
    height = size[-1] if height is None else min(float(height), size[-1])
    two_h = 2.0 * h_max
    total = 0.0
    for b in blocks:
        x0 = lower[0] if b.lo is None else max(lower[0], float(b.lo[1]) - two_h)
        x1 = upper[0] if b.hi is None else min(upper[0], float(b.hi[1]) + two_h)
        nf, cf = np.asarray(b.face[0], float), float(b.face[1])
        if abs(nf[-1]) > 1e-12:  # a bed's block: its face rises along x
            across = size[1] if dim == 3 else 1.0
            total += across * max(x1 - x0, 0.0) / abs(nf[-1]) * two_h  # the face's length over x1 - x0
            continue
        if dim != 3:
            raise ValueError(f"wall_blocks.capacity: a width step's block in a box of {dim} dimensions; they are 3-D")
        along = abs(nf[0]) / max(abs(nf[1]), 1e-12)  # a tapered face is longer than its x range
        total += height * max(x1 - x0, 0.0) * float(np.sqrt(1.0 + along ** 2)) * two_h
        nc, cc = np.asarray(b.cap[0], float), float(b.cap[1])
        for end, x_e in ((b.lo, x0), (b.hi, x1)):
            if end is None:
                continue
            y_face = (cf - nf[0] * x_e) / nf[1] if abs(nf[1]) > 1e-12 else 0.0
            width = abs(nc[0] * x_e + nc[1] * y_face - cc)  # face to cap at that end
            total += height * two_h * (width + two_h)
    return int(np.ceil(CAPACITY_MARGIN * total / d ** dim)) + 1


def contact_velocity(position, velocity, blocks, *, l_contact, dt):
    """The drift velocity (N, D) with no penetration of the blocks' faces: as
    :func:`jaxsph.walls.contact_velocity` for a plane, a particle in front of a face
    and within the face's extent may approach it only as far as ``l_contact`` (m) within
    the next drift of ``dt`` (s).

    A face's extent is widened by ``l_contact`` so that both faces of a convex edge
    guard it: a particle within l_contact of the edge cannot cut it in one drift (the
    flow into a contraction pressed one through the contraction's face in Rajar case 4,
    where the plane walls' contact condition did not reach). Only the normal component
    is limited, only within l_contact of a face: resolved flow keeps d/2 from it.
    """
    for b in blocks:
        d_face = _dist(position, b.face)  # > 0 in front of the side face
        d_lo = None if b.lo is None else -_dist(position, b.lo)  # > 0 upstream of the block
        d_hi = None if b.hi is None else _dist(position, b.hi)  # > 0 downstream of it
        beside = d_face < l_contact  # in line with the block's end faces
        along = jnp.ones_like(beside)  # in line with its side face
        if d_lo is not None:
            along = along & (d_lo < l_contact)
        if d_hi is not None:
            along = along & (d_hi < l_contact)
        faces = [(d_face, np.asarray(b.face[0], float), along)]
        if d_lo is not None and b.lo_face:
            faces.append((d_lo, -np.asarray(b.lo[0], float), beside))
        if d_hi is not None and b.hi_face:
            faces.append((d_hi, np.asarray(b.hi[0], float), beside))
        for l, normal, extent in faces:
            n = jnp.asarray(normal, position.dtype)
            dv = jnp.where(extent & (l >= 0), approach_limit(smallmat.matmul(velocity, n), l, l_contact, dt), 0.0)
            velocity = velocity + dv[:, None] * n[None, :]
    return velocity


def _plan_volume(points, block, h, d):
    """The lattice sum inside one block's rectangle {behind its face, in front of its
    cap, lo < x < hi}: [Q(face, hi) - Q(face, lo)] - [Q(cap, hi) - Q(cap, lo)] with Q the
    signed quadrant behind both planes (a missing hi: the half plane; a missing lo: 0).
    A block beside a tapered reach (its face at an angle to x, so that the lattice is not
    aligned with it) takes the continuum's 2-D kernel volumes instead (the wall tables':
    :func:`signed_quadrant` at the face's angle)."""
    dist = lambda plane: points @ jnp.asarray(plane[0], points.dtype) - plane[1]
    oblique = abs(float(block.face[0][0])) > 1e-12
    if oblique:
        half = lambda l: signed_half(l, h, 2)[0]
        quad = lambda l, plane, end: signed_quadrant(l, dist(end), h, 2,
                                                     round(float(np.dot(plane[0], end[0])), 9) or 0.0)[0]
    else:
        half = lambda l: depth.lattice_signed_half(l, h, d)
        quad = lambda l, plane, end: depth.lattice_signed_quadrant(l, dist(end), h, d)

    def behind(plane):  # the sum behind ``plane`` and upstream of hi, downstream of lo
        l = dist(plane)
        upper = half(l) if block.hi is None else quad(l, plane, block.hi)
        lower = 0.0 if block.lo is None else quad(l, plane, block.lo)
        return upper - lower

    return jnp.maximum(behind(block.face) - behind(block.cap), 0.0)


def _plan_blocks(blocks, normals, offsets):
    """The width-step blocks (vertical faces) in the horizontal plane, a block that runs to -inf / +inf cut at the
    upstream / downstream end wall where there is one (that region is the wall's; depth's
    lattice sums, :func:`jaxsph.physics.depth.wall_fraction`)."""
    flat = lambda plane: None if plane is None else (np.asarray(plane[0], float)[:2], float(plane[1]))
    up = [c for n, c in zip(normals, offsets) if np.allclose(n, (1.0, 0.0))]
    down = [-c for n, c in zip(normals, offsets) if np.allclose(n, (-1.0, 0.0))]
    out = []
    for b in blocks:
        if abs(float(np.asarray(b.face[0], float)[-1])) >= depth.VERTICAL_TOL:
            continue  # a block of a profiled bed: under the column, as the bed (module docstring)
        lo, hi = flat(b.lo), flat(b.hi)
        if lo is None and up:
            lo = (np.array([1.0, 0.0]), max(up))
        if hi is None and down:
            hi = (np.array([1.0, 0.0]), min(down))
        out.append(Block(face=flat(b.face), lo=lo, hi=hi, cap=flat(b.cap)))
    return tuple(out)


@dataclasses.dataclass(frozen=True)
class Blocks:
    """The blocks of a channel (:class:`Block`'s: beside its width steps and tapers in 3-D,
    under a profiled bed in 2-D and 3-D) as a set of solids (:class:`jaxsph.physics.solids.Solids`).

    blocks: the static blocks, in the channel's order (width steps first, then the bed's).
    capacity: the particles within reach their terms are evaluated for (:func:`capacity`;
    None: every particle).
    """

    blocks: tuple
    capacity: int | None = None

    RAISES_DATUM = False  # the depth over a bed's block is measured from the bed (the channel's)

    @classmethod
    def from_case(cls, case, channel, dim: int) -> "Blocks":
        """The blocks beside the channel's width steps (3-D) and under its profiled bed."""
        if channel is None:
            return cls(())
        return cls((tuple(channel.blocks()) if dim == 3 else ()) + tuple(channel.bed_blocks(dim)))

    def __bool__(self) -> bool:
        return bool(self.blocks)

    def sized(self, *, d, h_max, lower, upper, height) -> "Blocks":
        return dataclasses.replace(self, capacity=capacity(self.blocks, d, h_max, lower, upper, height))

    def inside(self, position, xp=jnp):
        return inside_any(position, self.blocks, xp)

    def near(self, position, h):
        return near_any(position, self.blocks, h)

    def reach(self, position, h):
        return within_reach(position, self.blocks, h)

    def terms(self, position, l, normals, h, dim: int):
        """The blocks' gradient with the plane walls' corners at their faces (module docstring).

        The corner of a plane wall (the bed, an end wall) with a face is the plane-pair table
        weighted by omega; none where the face's block ends before the wall (a bed's block at
        an end wall: no overlap, :func:`bounded_against`)."""
        bg = block_geometry(position, self.blocks, h, dim)
        grad = bg.extra_gradient
        fn = bg.face_normals
        wn = np.asarray(normals)
        ends = bounded_against(self.blocks)
        pairs = [(a, f) for a in range(len(wn)) for f in range(len(fn))
                 if abs(float(wn[a] @ fn[f])) < ORTHOGONAL_TOL and not any(np.allclose(wn[a], e, atol=1e-9)
                                                                         for e in ends[f])]
        if pairs:  # all in one evaluation (N, P), as the plane walls' corners
            ia, jf = (np.array(v) for v in zip(*pairs))
            lf = jnp.maximum(bg.face_distance[:, jf], 0.0)
            q, dq_a, dq_f = corner_volume_and_gradient(l[:, ia], lf, h, dim)
            w = bg.face_weight[:, jf]
            fnj = jnp.asarray(np.stack([fn[f] for f in jf]), position.dtype)
            # grad (omega Q) = omega grad Q + Q grad omega: without the second term the force is
            # no gradient where omega changes (past a block's end) and water at rest circulates
            grad = (grad + smallmat.matmul(w * dq_a, normals[ia]) + smallmat.matmul(w * dq_f, fnj)
                    + jnp.einsum("np,npd->nd", q, bg.face_weight_gradient[:, jf]))
        return grad, (bg.face_distance, bg.face_weight, bg.face_integrals)

    def face_normals(self) -> np.ndarray:
        return np.concatenate([np.stack([n for n, _ in b.faces()]) for b in self.blocks])

    def face_friction(self) -> np.ndarray:
        return np.ones(sum(len(b.faces()) for b in self.blocks))

    def contact_velocity(self, position, velocity, *, l_contact, dt):
        return contact_velocity(position, velocity, self.blocks, l_contact=l_contact, dt=dt)

    def plan_fraction(self, omega, points, normals, offsets, h, d):
        for block in _plan_blocks(self.blocks, normals, offsets):
            omega = omega - _plan_volume(points, block, h, d)
        return omega

    def datum(self, points, z, labels):
        return z, labels
