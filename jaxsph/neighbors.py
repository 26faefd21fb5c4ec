"""Neighbour search behind a small swappable interface, built on jax-md.

A builder has ``allocate(position, extra_capacity=0) -> NeighborList`` (host side,
sizes the buffer) and ``update(position, neighbors) -> NeighborList`` (jittable,
fixed shape). Lists are jax-md ``NeighborList`` objects in the ``OrderedSparse``
format (each pair once, sentinel index N for empty slots), so jax-md tooling keeps
working and a faster builder can replace this one without touching the physics.

jax-md's cell list wants coordinates in [0, box); the builder shifts by the
domain's lower corner. ``did_buffer_overflow`` is checked by the driver between
chunks of steps, which then re-allocates and re-runs the chunk.
"""
from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np
from jax_md import partition, space


@dataclasses.dataclass(frozen=True)
class Domain:
    """Axis-aligned box [lower, upper] (m); ``periodic[a]`` per axis; ``dtype`` of positions."""

    lower: tuple
    upper: tuple
    periodic: tuple
    dtype: str = "float32"

    @property
    def size(self) -> np.ndarray:
        return np.asarray(self.upper, float) - np.asarray(self.lower, float)

    @property
    def any_periodic(self) -> bool:
        return any(self.periodic)


def displacement_fn(domain: Domain):
    """r_a - r_b, minimum image along periodic axes.

    jax-md's ``space.periodic`` wraps every axis; non-periodic axes are made safe
    by a box that is twice as large there, so no wrapped image is ever within range.
    """
    if not domain.any_periodic:
        disp, _ = space.free()
        return disp
    box = jnp.asarray(_periodic_box(domain), dtype=domain.dtype)
    disp, _ = space.periodic(box)
    return disp


def _periodic_box(domain: Domain) -> np.ndarray:
    size = domain.size
    return np.where(np.asarray(domain.periodic), size, 2.0 * size)


def wrap(position, domain: Domain):
    """Map positions back into the box along periodic axes."""
    if not domain.any_periodic:
        return position
    lo = jnp.asarray(domain.lower, position.dtype)
    size = jnp.asarray(domain.size, position.dtype)
    wrapped = lo + jnp.mod(position - lo, size)
    return jnp.where(jnp.asarray(domain.periodic), wrapped, position)


@dataclasses.dataclass(frozen=True)
class JaxMDNeighbors:
    """jax-md cell-list neighbour builder (OrderedSparse).

    cutoff: interaction radius (m), 2 h_max.  skin: Verlet skin (m); the list holds
    pairs within cutoff + skin and is rebuilt when a particle moved more than skin/2.
    """

    domain: Domain
    cutoff: float
    skin: float
    capacity_multiplier: float = 1.25

    def __post_init__(self):
        box = _periodic_box(self.domain) if self.domain.any_periodic else self.domain.size
        fns = partition.neighbor_list(
            displacement_fn(self.domain), jnp.asarray(box, dtype=self.domain.dtype), self.cutoff,
            dr_threshold=self.skin, capacity_multiplier=self.capacity_multiplier,
            format=partition.OrderedSparse)
        object.__setattr__(self, "_fns", fns)

    def __hash__(self):
        return id(self)

    def _shift(self, position):
        return position - jnp.asarray(self.domain.lower, position.dtype)

    def allocate(self, position, extra_capacity: int = 0):
        return self._fns.allocate(self._shift(position), extra_capacity)

    def update(self, position, neighbors):
        return self._fns.update(self._shift(position), neighbors)


def pairs(neighbors):
    """(2, M) pair indices of a neighbour list."""
    return neighbors.idx


def overflowed(neighbors) -> bool:
    return bool(neighbors.did_buffer_overflow)
