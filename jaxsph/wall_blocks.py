"""Solid blocks beside a channel whose width steps (3-D expansions and contractions).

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
approximation within 2h of an edge, where three planes meet).
Faces are vertical, so the hydrostatic pressure continuation (g.n = 0) adds nothing.
"""
from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np


@dataclasses.dataclass(frozen=True)
class Block:
    """One solid block (static). Each plane is (unit normal (D,), offset c), n.r = c.

    face: the block's side face (normal into the fluid).  lo, hi: the planes x = x_k and
    x = x_{k+1}, normal +x (None: the block runs to -inf / +inf).  cap: the full side
    wall of the widest reach on the same side.
    """

    face: tuple
    lo: tuple | None
    hi: tuple | None
    cap: tuple


def _dist(position, plane):
    n, c = plane
    return position @ jnp.asarray(n, position.dtype) - c


def signed_half(l, h, dim):
    """(Gamma_s(l), dGamma_s/dl): kernel volume behind a plane at signed distance l."""
    from .walls import wall_integrals

    wi = wall_integrals(jnp.abs(l), h, dim)
    return jnp.where(l >= 0, wi.volume, 1.0 - wi.volume), -wi.plane


def signed_quadrant(a, c, h, dim):
    """(Q_s, dQ_s/da, dQ_s/dc) for signed distances a, c (module docstring)."""
    from .walls import corner_volume, corner_volume_gradient, wall_integrals

    A, C = jnp.abs(a), jnp.abs(c)
    q = corner_volume(A, C, h, dim)
    qa, qc = corner_volume_gradient(A, C, h, dim)
    wa, wc = wall_integrals(A, h, dim), wall_integrals(C, h, dim)
    pa, pc = a >= 0, c >= 0
    val = jnp.where(pa & pc, q, jnp.where(pc, wc.volume - q, jnp.where(pa, wa.volume - q,
                                                                         1.0 - wa.volume - wc.volume + q)))
    da = jnp.where(pc, qa, -wa.plane - qa)
    dc = jnp.where(pa, qc, -wc.plane - qc)
    return val, da, dc


class BlockGeometry:
    """Per particle: the blocks' extra gradient and the faces' distances and weights.

    volume (N,): the kernel volume the blocks cut off (-).
    extra_gradient (N, D): -grad of the blocks' cut-off volume (adds to the walls'
    corner gradient).  face_normals (F, D) numpy, into the fluid.  face_distance (N, F) m.
    face_weight (N, F): omega, 0 where the particle is behind the face plane.
    face_integrals: the wall integrals (N, F) at max(face distance, 0) (weight 0 behind a face).
    """

    def __init__(self, volume, extra_gradient, face_normals, face_distance, face_weight, face_integrals):
        self.face_integrals = face_integrals
        self.volume = volume
        self.extra_gradient = extra_gradient
        self.face_normals = face_normals
        self.face_distance = face_distance
        self.face_weight = face_weight


def block_geometry(position, blocks, h, dim: int) -> BlockGeometry:
    dtype = position.dtype
    grad = jnp.zeros_like(position)
    total = jnp.zeros(position.shape[:1], dtype)
    from .walls import wall_integrals

    normals, dists, weights, integrals = [], [], [], []
    for b in blocks:
        lf, lcap = _dist(position, b.face), _dist(position, b.cap)
        nf, ncap = (jnp.asarray(p[0], dtype) for p in (b.face, b.cap))
        vol = jnp.zeros(position.shape[:1], dtype)
        for sign, end in ((1.0, b.hi), (-1.0, b.lo)):
            if end is None:
                if sign > 0:  # the block runs to +inf: the half-spaces behind face and cap
                    for s2, l_, n_ in ((1.0, lf, nf), (-1.0, lcap, ncap)):
                        v, dv = signed_half(l_, h, dim)
                        vol = vol + s2 * v
                        grad = grad - s2 * dv[:, None] * n_
                continue  # a block from -inf: its x < x_k quadrant is empty
            le, ne = _dist(position, end), jnp.asarray(end[0], dtype)
            for s2, l_, n_ in ((1.0, lf, nf), (-1.0, lcap, ncap)):
                v, da, dc = signed_quadrant(l_, le, h, dim)
                s = sign * s2
                vol = vol + s * v
                grad = grad - s * (da[:, None] * n_ + dc[:, None] * ne)
        vol = jnp.maximum(vol, 0.0)
        total = total + vol
        faces = [(np.asarray(b.face[0], float), lf)]
        if b.hi is not None:
            faces.append((np.asarray(b.hi[0], float), _dist(position, b.hi)))
        if b.lo is not None:
            faces.append((-np.asarray(b.lo[0], float), -_dist(position, b.lo)))
        # omega: the block's volume shared among the faces the particle is in front of,
        # in proportion to their planes' Gamma (near a convex edge it faces two), so the
        # block is counted once by friction, support and the bed's corner
        fis = [wall_integrals(jnp.maximum(l_, 0.0), h, dim) for _, l_ in faces]
        gam = [jnp.where(l_ > 0, fi.volume, 0.0) for (_, l_), fi in zip(faces, fis)]
        total_g = sum(gam)
        w = jnp.where(total_g > 1e-12, jnp.clip(vol / jnp.maximum(total_g, 1e-12), 0.0, 1.0), 0.0)
        for (n_, l_), g, fi in zip(faces, gam, fis):
            normals.append(n_)
            dists.append(l_)
            weights.append(jnp.where(g > 0, w, 0.0))
            integrals.append(fi)
    stack = lambda k: jnp.stack([getattr(fi, k) for fi in integrals], -1)
    face_integrals = type(integrals[0])(*(stack(k) for k in integrals[0]._fields))
    return BlockGeometry(total, grad, np.stack(normals), jnp.stack(dists, -1), jnp.stack(weights, -1),
                         face_integrals)


def inside_any(position, blocks):
    """(N,) bool: inside some block's solid (a fault)."""
    out = jnp.zeros(position.shape[:1], bool)
    for b in blocks:
        ins = (_dist(position, b.face) < 0) & (_dist(position, b.cap) > 0)
        if b.hi is not None:
            ins = ins & (_dist(position, b.hi) < 0)
        if b.lo is not None:
            ins = ins & (_dist(position, b.lo) > 0)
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
