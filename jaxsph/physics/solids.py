"""Solids: what water flows around besides the plane walls, one type per module behind one protocol.

A plane wall's terms are closed functions of the particle's distance to it
(:mod:`jaxsph.physics.walls`). A *solid* has faces of finite extent: its kernel volume, the
gradient of that volume and its faces' weights come from the plane and corner tables of
:mod:`jaxsph.physics.plane_integrals`, and the walls' code evaluates them for the particles
within its reach. The walls (:class:`jaxsph.physics.walls.Walls`) hold a tuple of solid sets,
one per type present, each a static, hashable value (it is part of the compiled step's key).

The types:

- :class:`jaxsph.physics.wall_blocks.Blocks`: the blocks beside a channel whose width steps
  or tapers (3-D) and under a profiled bed (2-D and 3-D), against the plane walls they meet;
- :class:`jaxsph.physics.obstacles.Obstacles`: solid boxes standing in the flow (``[[obstacles]]``).

Adding a type is its module (a class with the members of :class:`Solids`) and its place in
:data:`TYPES`; the walls, the depth estimator, the contact condition, the faults, the set-up's
fill and buffer sizes and the results' depth datum read it through the protocol.
"""
from __future__ import annotations

from typing import Protocol, runtime_checkable

import jax.numpy as jnp
import numpy as np

from . import obstacles, wall_blocks


@runtime_checkable
class Solids(Protocol):
    """A set of solids of one type (static, hashable).

    capacity: how many particles the set's terms are evaluated for, compacted (None: every
    particle; more near than this falls back to all, exact and slower).
    RAISES_DATUM: whether the depth over a solid is measured from its top (:meth:`datum`).

    Arrays: position (N, D) m; l (N, W) the particles' distances to the plane walls (m);
    normals (W, D) the plane walls' unit normals; h the smoothing length (m).
    """

    capacity: int | None
    RAISES_DATUM: bool

    @classmethod
    def from_case(cls, case, channel, dim: int) -> "Solids":
        """The case's solids of this type (``channel``: the part of the case's channel the model
        simulates, None for a box case); an empty set where it has none."""

    def __bool__(self) -> bool:
        """Whether the set has members (an empty set is left out of the walls)."""

    def sized(self, *, d: float, h_max: float, lower, upper, height: float | None) -> "Solids":
        """The same set with its :attr:`capacity` for a box [lower, upper] (m), particles of
        size d (m), kernels up to h_max (m) and water up to ``height`` above the box's floor."""

    def inside(self, position, xp=jnp):
        """(N,) bool: inside a solid (a fault; the initial fill leaves those particles out).
        ``xp=np``: on numpy arrays (the set-up's fill, before anything is compiled)."""

    def near(self, position, h):
        """(N,) bool: within 2h of a face or inside: in the near-wall set of the walls' tables."""

    def reach(self, position, h):
        """(N,) bool: whose terms may be non-zero (a superset); the set's terms are evaluated for these."""

    def terms(self, position, l, normals, h, dim: int):
        """(extra gradient (N, D), (face distance (N, F), face weight (N, F), face integrals
        (N, F) :class:`jaxsph.physics.plane_integrals.WallIntegrals`)): minus the gradient of the
        solids' kernel volume, which the plane walls' terms do not hold (with the corners the set
        makes with the planes), and per face the plane terms' inputs, each face's terms weighted
        (friction, tangential support, the hydrostatic continuation of faces that are not vertical)."""

    def face_normals(self) -> np.ndarray:
        """(F, D) numpy: the faces' unit normals into the fluid, in :meth:`terms`' order."""

    def face_friction(self) -> np.ndarray:
        """(F,) numpy: 1.0 for a face with Eq. (9) friction, 0.0 for a frictionless one."""

    def contact_velocity(self, position, velocity, *, l_contact, dt):
        """The drift velocity (N, D) with no penetration of the faces (as a plane's, within the
        faces' extent): a particle may approach a face only as far as ``l_contact`` (m) in ``dt`` (s)."""

    def plan_fraction(self, omega, points, normals, offsets, h, d):
        """The depth estimator's omega (M,) at horizontal ``points`` (M, D-1) less the part of a
        resting lattice's kernel sum the solids take in plan (:func:`jaxsph.physics.depth.wall_fraction`;
        normals (K, D-1), offsets (K,): the vertical plane walls in plan); ``omega`` itself where
        the depth over the solid is measured from its top instead (:meth:`datum`)."""

    def datum(self, points, z, labels):
        """What depth at horizontal ``points`` (M, D-1) is measured from: (z (M,) m, labels), given
        the bed's (or the other solids') ``z`` and ``labels``."""


#: The solid types, in the order the walls hold their sets (blocks' faces first).
TYPES = (wall_blocks.Blocks, obstacles.Obstacles)


def from_case(case, channel, dim: int) -> tuple:
    """The case's solid sets, one per type it has (:data:`TYPES`' order)."""
    return solid_sets(*(kind.from_case(case, channel, dim) for kind in TYPES))


def solid_sets(*sets) -> tuple:
    """The non-empty ones of ``sets``, in the order given (the walls' faces follow it)."""
    for s in sets:
        if not isinstance(s, Solids):
            raise TypeError(f"{type(s).__name__} is not a set of solids (jaxsph.physics.solids.Solids)")
    return tuple(s for s in sets if s)


def member_of(solids: tuple, kind):
    """The set of type ``kind`` among ``solids``, or an empty one of that type."""
    for s in solids:
        if isinstance(s, kind):
            return s
    return kind(())
