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
import itertools
import math

import jax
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


def periodic_box(domain: Domain):
    """Per axis the period (m) of a periodic axis, None for a bounded one (for
    :func:`jaxsph.forces.rates`)."""
    return tuple(float(sz) if per else None for sz, per in zip(domain.size, domain.periodic))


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


def half_shell(dim: int) -> np.ndarray:
    """(S, D) cell offsets whose first non-zero component is positive, plus 0:
    every pair of neighbouring cells is visited once (S = 5 in 2-D, 14 in 3-D)."""
    offs = [o for o in itertools.product((-1, 0, 1), repeat=dim)
            if next((c for c in o if c != 0), 1) > 0]
    return np.array(offs, np.int32)


@dataclasses.dataclass(frozen=True)
class CellListNeighbors:
    """Cell-list builder of our own, pure JAX (jit, GPU), returning jax-md's
    ``NeighborList`` in the ``OrderedSparse`` format with exactly the pair set of
    jax-md's builder for the same cutoff + skin (tested).

    Why not jax-md's: it gathers all 3^D neighbour cells per particle and compacts
    an (N, 3^D x cell capacity) candidate matrix, which costs several force
    evaluations. Here the particles are sorted by cell (one argsort), each cell is a
    contiguous range of the sorted order, and only the half shell of neighbour cells
    is searched (each cell pair once; within a cell, later slots only): 5 instead of
    9 cells in 2-D, 14 instead of 27 in 3-D.

    Rebuild trigger: the list holds pairs within cutoff + skin, and stays valid while
    no pair distance changed by more than skin. A pair distance changes by at most
    |u_i - c| + |u_j - c| for displacements u since the build and *any* common
    shift c (a uniform translation changes no distance), so the list is rebuilt when
    the two largest |u_k - c| sum above the skin, c the mean displacement. That is
    safe and, in a flow that moves as a whole, rebuilds far less often than jax-md's
    "any particle moved more than skin / 2".

    cutoff: interaction radius (m). skin: Verlet skin (m). capacity_multiplier:
    head-room of the pair and cell buffers at allocation.
    """

    domain: Domain
    cutoff: float
    skin: float
    capacity_multiplier: float = 1.25

    def __post_init__(self):
        size = self.domain.size
        cell = self.cutoff + self.skin
        grid = np.maximum(np.floor(size / cell).astype(int), 1)
        for a, per in enumerate(self.domain.periodic):
            if per and grid[a] < 3:
                raise ValueError(f"periodic axis {a}: the domain length {size[a]} m holds fewer than 3 cells of "
                                 f"cutoff + skin = {cell:.4g} m; accepted: length >= {3 * cell:.4g} m")
        object.__setattr__(self, "_grid", tuple(int(g) for g in grid))
        object.__setattr__(self, "_cell", tuple(float(x) for x in size / grid))  # >= cutoff + skin

    def __hash__(self):
        return id(self)

    @property
    def dim(self) -> int:
        return len(self.domain.lower)

    # --- pieces of the build (pure functions of positions) ------------------------
    def _cell_coords(self, position):
        lo = jnp.asarray(self.domain.lower, position.dtype)
        cell = jnp.asarray(self._cell, position.dtype)
        c = jnp.floor((position - lo) / cell).astype(jnp.int32)
        grid = jnp.asarray(self._grid, jnp.int32)
        per = jnp.asarray(self.domain.periodic)
        # clamping is monotone and moves no pair of particles more than one cell apart,
        # so particles beyond a non-periodic face (a fault the driver reports) are still paired right
        return jnp.where(per, jnp.mod(c, grid), jnp.clip(c, 0, grid - 1))

    def _min_image(self, dr):
        # broadcasting arithmetic, not a vmapped displacement function: XLA fuses it
        # with the gathers (measured 2.5x faster on the candidate matrix)
        if not self.domain.any_periodic:
            return dr
        size = jnp.asarray(self.domain.size, dr.dtype)
        return jnp.where(jnp.asarray(self.domain.periodic), dr - size * jnp.round(dr / size), dr)

    def _flat(self, c):
        flat = c[..., 0]
        for a in range(1, self.dim):
            flat = flat * self._grid[a] + c[..., a]
        return flat

    def _build(self, position, cell_capacity: int, max_occupancy: int):
        n, dim = position.shape
        n_cells = math.prod(self._grid)
        coords = self._cell_coords(position)
        cid = self._flat(coords)
        order = jnp.argsort(cid, stable=True).astype(jnp.int32)
        scid = cid[order]
        cells = jnp.arange(n_cells, dtype=jnp.int32)
        start = jnp.searchsorted(scid, cells, side="left").astype(jnp.int32)
        count = jnp.searchsorted(scid, cells, side="right").astype(jnp.int32) - start
        cell_overflow = jnp.max(count) > cell_capacity

        shell = jnp.asarray(half_shell(dim))  # (S, D); shell[0] is the own cell (all zeros)
        grid = jnp.asarray(self._grid, jnp.int32)
        per = jnp.asarray(self.domain.periodic)
        sc = coords[order]  # (N, D) cell of each sorted particle
        nb = sc[:, None, :] + shell[None]  # (N, S, D)
        inside = jnp.all(per | ((nb >= 0) & (nb < grid)), -1)
        nb_flat = self._flat(jnp.mod(nb, grid))
        k = jnp.arange(cell_capacity, dtype=jnp.int32)
        rank = jnp.arange(n, dtype=jnp.int32)
        own = jnp.all(shell == 0, -1)  # (S,)
        # own cell: the slots after this particle's; other cells: the whole range
        first = jnp.where(own[None, :], rank[:, None] + 1, start[nb_flat])  # (N, S)
        last = start[nb_flat] + count[nb_flat]
        slot = first[:, :, None] + k[None, None, :]  # (N, S, K)
        ok = inside[:, :, None] & (slot < last[:, :, None])
        slot = jnp.where(ok, slot, 0)
        xs = position[order]
        dr = self._min_image(xs[:, None, None, :] - xs[slot])
        cut2 = (self.cutoff + self.skin) ** 2
        ok = ok & (jnp.sum(dr * dr, -1) < cut2)
        a = jnp.broadcast_to(order[:, None, None], slot.shape)
        b = order[slot]
        lo_i, hi_i = jnp.minimum(a, b), jnp.maximum(a, b)
        ok = ok.reshape(-1)
        occupancy = jnp.sum(ok.astype(jnp.int32))
        dest = jnp.where(ok, jnp.cumsum(ok.astype(jnp.int32)) - 1, max_occupancy)
        pairs_ = jnp.stack([lo_i.reshape(-1), hi_i.reshape(-1)], -1)
        idx = jnp.full((max_occupancy, 2), n, jnp.int32).at[dest].set(pairs_, mode="drop").T
        return idx, occupancy, cell_overflow

    def _list(self, position, idx, occupancy, cell_overflow, cell_capacity, max_occupancy, error=None):
        err = error if error is not None else partition.PartitionError(jnp.zeros((), jnp.uint8))
        err = err.update(partition.PEC.NEIGHBOR_LIST_OVERFLOW, occupancy > max_occupancy)
        err = err.update(partition.PEC.CELL_LIST_OVERFLOW, cell_overflow)
        return partition.NeighborList(idx, position, err, cell_capacity, max_occupancy,
                                      partition.OrderedSparse, self._cell[0], None, self._update_fn)

    # --- the builder interface ---------------------------------------------------
    def allocate(self, position, extra_capacity: int = 0):
        """Host side: size the cell and pair buffers for ``position`` (N, D) with head-room."""
        position = jnp.asarray(position)
        n = position.shape[0]
        cid = np.asarray(self._flat(self._cell_coords(position)))
        max_count = int(np.bincount(cid, minlength=1).max())
        cell_capacity = int(math.ceil(max_count * self.capacity_multiplier)) + int(extra_capacity)
        cand = n * len(half_shell(self.dim)) * cell_capacity
        _, occupancy, _ = jax.jit(self._build, static_argnums=(1, 2))(position, cell_capacity, cand)
        max_occupancy = max(int(int(occupancy) * self.capacity_multiplier) + n * int(extra_capacity), 1)
        idx, occupancy, over = jax.jit(self._build, static_argnums=(1, 2))(position, cell_capacity, max_occupancy)
        return self._list(position, idx, occupancy, over, cell_capacity, max_occupancy)

    def needs_rebuild(self, position, neighbors):
        u = self._min_image(position - neighbors.reference_position)
        u = u - jnp.mean(u, 0)
        moved = jnp.sqrt(jnp.sum(u * u, -1))
        top2 = jax.lax.top_k(moved, 2)[0] if moved.shape[0] > 1 else jnp.concatenate([moved, moved])
        return top2[0] + top2[1] > self.skin

    def rebuild(self, position, neighbors):
        idx, occupancy, over = self._build(position, neighbors.cell_list_capacity, neighbors.max_occupancy)
        return self._list(position, idx, occupancy, over, neighbors.cell_list_capacity,
                          neighbors.max_occupancy, neighbors.error)

    def _update_fn(self, position, neighbors, **kwargs):
        return self.update(position, neighbors)

    def update(self, position, neighbors):
        """Jittable: rebuild if the trigger says so, else return ``neighbors``."""
        return jax.lax.cond(self.needs_rebuild(position, neighbors), self.rebuild,
                            lambda x, nb: nb, position, neighbors)


def pairs(neighbors):
    """(2, M) pair indices of a neighbour list."""
    return neighbors.idx


def overflowed(neighbors) -> bool:
    return bool(neighbors.did_buffer_overflow)
