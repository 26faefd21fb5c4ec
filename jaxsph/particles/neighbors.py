"""Neighbour search behind one small interface, built on jax-md's neighbour-list types.

A builder (a :class:`Builder`: :class:`CellListNeighbors`, the default;
:class:`JaxMDNeighbors`, jax-md's own) has

- ``allocate(position, extra_capacity=0) -> NeighborList``: host side, sizes the buffers;
- ``reallocate(neighbors, extra_capacity)``: host side, a larger list built where
  ``neighbors`` was (the driver's answer to an overflow, see :mod:`jaxsph.driver`);
- ``update(position, neighbors, active=None) -> NeighborList``: jittable, fixed shapes;
- ``pairs(neighbors)``: the pair layout :func:`jaxsph.forces.rates` takes;
- ``overflowed(neighbors) -> bool``: host side, whether a list lost pairs;
- ``restorable`` and ``restore(arrays, dtype)``: a list again from :func:`list_arrays`
  (restart files).

Lists are jax-md ``NeighborList`` objects in the ``OrderedSparse`` format (each pair once,
sentinel index N for empty slots), so jax-md tooling keeps working and a faster builder
can replace this one without touching the physics. Nothing outside this module reads a
builder's private fields.

jax-md's cell list wants coordinates in [0, box); the builder shifts by the
domain's lower corner.
"""
from __future__ import annotations

import dataclasses
import functools
import importlib
import importlib.util
import itertools
import math
import sys
import types

import jax
import jax.numpy as jnp
import numpy as np

from ..loop import compiler
from ..models import collective


def _jax_md(*names):
    """jax-md's modules ``names`` (e.g. partition, space). Where the process has not imported
    jax-md yet, they are imported without the package's ``__init__``, which imports all of
    jax-md (rigid bodies, energies, neural networks: ~6 s and ~120 small compilations) for
    the two modules used here; a later ``import jax_md`` runs the package as usual and finds
    these modules already loaded."""
    if "jax_md" in sys.modules:
        return [importlib.import_module(f"jax_md.{n}") for n in names]
    spec = importlib.util.find_spec("jax_md")
    stub = types.ModuleType("jax_md")
    stub.__path__, stub.__spec__ = list(spec.submodule_search_locations), spec
    sys.modules["jax_md"] = stub
    try:
        return [importlib.import_module(f"jax_md.{n}") for n in names]
    finally:
        del sys.modules["jax_md"]


partition, space = _jax_md("partition", "space")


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


class Builder:
    """What every neighbour builder shares (the interface of the module docstring): the
    overflow flag of its lists, and no restoring from arrays unless it says so."""

    restorable = False

    @staticmethod
    def overflowed(neighbors) -> bool:
        """Whether ``neighbors`` lost pairs (host side, after a chunk)."""
        return overflowed(neighbors)

    def restore(self, arrays: dict, dtype):
        raise ValueError(f"{type(self).__name__}: its lists cannot be restored from a restart file; "
                         "use the 'cells' neighbour builder")

    @staticmethod
    def pair_slots(neighbors) -> int:
        """The pair slots a force evaluation with ``neighbors`` runs over, listed or empty:
        the pair loop's work (both layouts: the length of the list's (2, M) index array)."""
        return int(neighbors.idx.shape[-1])

    def refit(self, neighbors, position, active=None, *, remaining_steps: int):
        """Host side: a list sized for the particles as they are now instead of ``neighbors``,
        where that pays (:func:`refit_pays`), else None. A builder that cannot size a list
        for its content answers None."""
        return None


@dataclasses.dataclass(frozen=True)
class JaxMDNeighbors(Builder):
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

    def __hash__(self):  # by value, as the dataclass's equality: equal settings build the same lists
        return hash(tuple(getattr(self, f.name) for f in dataclasses.fields(self)))

    def _shift(self, position):
        return position - jnp.asarray(self.domain.lower, position.dtype)

    def allocate(self, position, extra_capacity: int = 0):
        return self._fns.allocate(self._shift(position), extra_capacity)

    def reallocate(self, neighbors, extra_capacity: int = 0):
        """A larger list built where ``neighbors`` was built (see CellListNeighbors.reallocate)."""
        return self._fns.allocate(neighbors.reference_position, extra_capacity)  # already shifted

    def update(self, position, neighbors, active=None):
        """``active`` is ignored: jax-md lists inactive slots too (the pair loop masks them)."""
        return self._fns.update(self._shift(position), neighbors)

    def pairs(self, neighbors):
        """The list's (2, M) pair indices (see :func:`pairs`)."""
        return neighbors.idx

    # not restorable (Builder.restorable): jax-md's list carries functions made at allocation


# Rows are sized about the mean row, not the longest: a flowing set's longest row is 1.5-2x its
# mean (benchmarks/RESULTS.md), and padding costs what a pair costs. ROW_WIDTH: the
# width over the mean row at allocation; SPILL: the spill list's length over the pairs listed
# then, for the excess of the longer rows (measured in dam breaks).
# Past 1.25x the mean row (2-D) a dam break had 0.2-0.9 % of its pairs, past 1.3x (3-D, rows less
# even) 2-4 % (3-D: 1.5x the mean still 0.5-1.2 %); the spill has 2-4x that.
ROW_WIDTH = {2: 1.25, 3: 1.3}
SPILL = {2: 0.03, 3: 0.1}
LADDER_STEPS = 128
"""Sizes per power of two that a list's length-per-particle buffers (the spill list, the
pairs layout's list) are rounded up to (:func:`on_ladder`)."""


def on_ladder(n: int) -> int:
    """``n`` (slots) rounded up to the next of :data:`LADDER_STEPS` sizes per power of two, at
    most 1/128 (0.8 %) more. Why: lists sized for nearly the same water (an ensemble's lattice
    realisations, a run's re-allocations and refits) then have one size and share one compiled
    step; sized exactly, three seeds of one dam break compiled three programs for 19,970, 19,977
    and 19,995 pair slots."""
    n = int(n)
    if n <= LADDER_STEPS:
        return n
    step = 1 << (n.bit_length() - 1 - (LADDER_STEPS.bit_length() - 1))
    return -(-n // step) * step


REFIT_PAIR_SLOT_STEPS = 5e8
"""What a list sized anew must save (pair slots x steps) to be worth its compilations: about two
compilations of a coupled 3-D step (the late Rajar case 1 chunk at d = 0.039 m: ~0.09 us per pair
slot and step, ~25 s to compile the step and the build; benchmarks/RESULTS.md)."""
REFIT_FRACTION = 0.8
"""A list is sized anew only when that leaves at most this fraction of its pair slots (no churn
over small changes)."""


def refit_pays(slots_now: int, slots_new: int, remaining_steps: int) -> bool:
    """Whether a list of ``slots_new`` pair slots had better replace one of ``slots_now`` for
    the remaining steps (:data:`REFIT_FRACTION`, :data:`REFIT_PAIR_SLOT_STEPS`). A count, not
    a measured time, so that the same run re-sizes at the same steps every time."""
    return (slots_new <= REFIT_FRACTION * slots_now
            and (slots_now - slots_new) * int(remaining_steps) > REFIT_PAIR_SLOT_STEPS)


REFIT_PAUSE_OUTPUTS = 10
"""Outputs a run keeps a larger list after a refitted one overflowed before it refits again: a
flow that outgrew one list (water arriving, deepening) would outgrow the next, each overflow
running a chunk twice."""


def refit_paused(overflows: int, overflow_step: int, step: int, output_every: int) -> bool:
    """Whether a run whose refitted list last overflowed at ``overflow_step`` (``overflows`` so
    far) is still within :data:`REFIT_PAUSE_OUTPUTS` outputs of it at ``step``."""
    return int(overflows) > 0 and int(step) - int(overflow_step) < REFIT_PAUSE_OUTPUTS * int(output_every)


def refit_counters(suffix: str = "") -> tuple:
    """The driver counters of a run whose list ``suffix`` names (e.g. "_3d") is refitted:
    list_refits, refit_overflows (counts, in the result's attributes), and the refit's own
    state, refitted (1 while the list in use is a refitted one) and refit_overflow_step, kept
    as counters so that restart files carry them."""
    return tuple(name + suffix for name in ("list_refits", "refit_overflows", "refitted", "refit_overflow_step"))


def refit_at_output(builder, neighbors, position, active, counters: dict, *, step: int, remaining_steps: int,
                    output_every: int, suffix: str = ""):
    """After an output at global ``step``: ``builder.refit`` of ``neighbors`` unless refits are
    paused (:func:`refit_paused`), counted in ``counters`` (:func:`refit_counters`); the new
    list, or None to keep the one in use."""
    if refit_paused(counters["refit_overflows" + suffix], counters["refit_overflow_step" + suffix], step,
                    output_every):
        return None
    fitted = builder.refit(neighbors, position, active, remaining_steps=remaining_steps)
    if fitted is not None:
        counters["list_refits" + suffix] += 1
        counters["refitted" + suffix] = 1
    return fitted


def refit_overflowed(counters: dict, step: int, suffix: str = "") -> bool:
    """At an overflow of the list at global ``step``: whether the list in use was a refitted
    one; if so it is counted and refits pause (:func:`refit_paused`). Either way the list that
    replaces it is not a refitted one."""
    if not counters.get("refitted" + suffix, 0):
        return False
    counters["refit_overflows" + suffix] += 1
    counters["refit_overflow_step" + suffix] = int(step)
    counters["refitted" + suffix] = 0
    return True


LAYOUTS = ("rows", "pairs")
TRIGGERS = ("local", "global")
"""The rebuild triggers of :class:`CellListNeighbors` (its ``trigger``)."""
# pairs per row of a lattice from which rows are faster (measured: 5.8 none; 13.6, and 14.7 in 3-D: 1.1-1.2x)
ROWS_FROM = 8.0


DISORDER = 0.25
"""Half-width of the jitter (in lattice spacings, per axis) of :func:`disordered`."""


def disordered(position, spacing: float, domain: Domain, active=None) -> np.ndarray:
    """Host side: the ``active`` (N,) positions of ``position`` (N, D) (None: all), each moved
    by a seeded uniform jitter of +-DISORDER ``spacing`` (m) per axis and kept inside the
    domain; (M, D), M the active count. A hint to size a list on (``allocate(sized_for=)``)
    for a set that starts on a lattice: a lattice has fewer pairs within a radius than the
    same fluid has once it moves (3-D, cutoff + skin = 2.2 d: 32 neighbours against
    4/3 pi 2.2^3 = 44.6 of a disordered fluid; 2-D: 12 against 15.2), so a list sized on it
    overflows within the first steps and is re-allocated and its chunk compiled again. A
    jitter of +-d/4 gives a dam break's developed rows (mean 14.6 against 14.9 pairs per
    row, the 90th percentile and the longest equal; benchmarks/RESULTS.md)."""
    x = np.asarray(position)
    if active is not None:
        x = x[np.asarray(active, bool)]
    rng = np.random.default_rng(0)
    lo, hi = np.asarray(domain.lower, np.float64), np.asarray(domain.upper, np.float64)
    inside = 1e-6 * np.maximum(hi - lo, 1.0)
    moved = x + rng.uniform(-DISORDER * spacing, DISORDER * spacing, x.shape)
    return np.clip(moved, lo + inside, hi - inside).astype(x.dtype)


def choose_layout(dim: int, d: float, cutoff: float, skin: float) -> str:
    """"rows" where a lattice of spacing ``d`` (m) has at least ROWS_FROM pairs per row
    (half the particles within cutoff + skin), else "pairs" (see CellListNeighbors)."""
    r = (cutoff + skin) / d
    half_ball = 0.5 * (math.pi * r**2 if dim == 2 else 4.0 / 3.0 * math.pi * r**3)
    return "rows" if half_ball >= ROWS_FROM else "pairs"


def _packed_pairs(order, slot, ok, length: int):
    """The pairs layout: every found candidate (i < j, sentinel N) packed at the front of one
    (2, ``length``) list. Returns (list, pairs found)."""
    n = order.shape[0]
    a_ = jnp.broadcast_to(order[:, None], slot.shape)
    b_ = order[slot]
    lo_i, hi_i = jnp.minimum(a_, b_).reshape(-1), jnp.maximum(a_, b_).reshape(-1)
    per_row = jnp.sum(ok, 1, dtype=jnp.int32)
    occupancy = jnp.sum(per_row)
    dest = jnp.where(ok, (jnp.cumsum(per_row) - per_row)[:, None] + row_ranks(ok), length).reshape(-1)
    base = jnp.full((length,), n, jnp.int32)
    idx = jnp.stack([base.at[dest].set(lo_i, mode="drop"), base.at[dest].set(hi_i, mode="drop")])
    return idx, occupancy


def _rows_and_spill(order, slot, ok, width: int, spill: int):
    """The rows layout: each particle's pairs packed to the front of its row of ``width``,
    the pairs past the row width in a spill list of ``spill``. Both are *gathered*: a row's
    k-th pair is its k-th found candidate (``_kth_true``), so the work is per listed slot,
    not per candidate (a scatter of every candidate, most of them dropped, costs about as
    much as the rest of a 3-D rebuild). Returns (list (2, N width + spill), the pairs past
    the rows' width)."""
    n = order.shape[0]
    packed, before, count = _packed_rows(ok)  # row q: the sorted particle order[q]
    inv = jnp.zeros((n,), jnp.int32).at[order].set(jnp.arange(n, dtype=jnp.int32))
    k = jnp.broadcast_to(jnp.arange(width, dtype=jnp.int32)[None, :], (n, width))
    has = k < count[:, None]
    at = jnp.where(has, _kth_true(packed, before, k), 0)
    # rows in particle order, by a scatter of whole rows: a gather would fuse into the stack
    # below, which XLA:CPU evaluates per stacked row, so the search would run twice
    partner = jnp.zeros((n, width), jnp.int32).at[order].set(
        jnp.where(has, order[jnp.take_along_axis(slot, at, 1)], n), unique_indices=True)
    row = jnp.broadcast_to(jnp.arange(n, dtype=jnp.int32)[:, None], partner.shape)
    listed = partner < n
    # jax-md's OrderedSparse convention in the list itself (i < j, sentinel n); the row
    # owner is recovered as the slot's row (see pairs)
    idx = jnp.stack([jnp.where(listed, jnp.minimum(row, partner), n).reshape(-1),
                     jnp.where(listed, jnp.maximum(row, partner), n).reshape(-1)])
    # spill: the rows' excess one after another in particle order (the order allocate's
    # host-side cut gives too); slot e belongs to the particle whose excess covers it
    excess = jnp.maximum(count - width, 0)[inv]
    upto = jnp.cumsum(excess)
    e = jnp.arange(spill, dtype=jnp.int32)
    owner = jnp.minimum(jnp.searchsorted(upto, e, side="right").astype(jnp.int32), n - 1)
    used = e < upto[-1]
    q = inv[owner]
    rank = width + e - (upto[owner] - excess[owner])
    at_s = jnp.where(used, _kth_true(packed[q], before[q], rank[:, None])[:, 0], 0)
    other = order[slot[q, at_s]]
    lo_s = jnp.where(used, jnp.minimum(owner, other), n)
    hi_s = jnp.where(used, jnp.maximum(owner, other), n)
    return jnp.concatenate([idx, jnp.stack([lo_s, hi_s])], 1), upto[-1]


def _packed_rows(ok):
    """Rows of ``ok`` (N, C) bool as 32-bit words: (words (N, W) uint32, bit j of word w entry
    32 w + j; before (N, W) int32, the True entries in the words before; count (N,) int32)."""
    n, c = ok.shape
    words = -(-c // 32)
    bits = jnp.pad(ok, ((0, 0), (0, 32 * words - c))).reshape(n, words, 32).astype(jnp.uint32)
    packed = jnp.sum(bits << jnp.arange(32, dtype=jnp.uint32), 2, dtype=jnp.uint32)  # (N, words)
    counts = jax.lax.population_count(packed).astype(jnp.int32)
    before = [jnp.zeros((n,), jnp.int32)]
    for w in range(words - 1):
        before.append(before[-1] + counts[:, w])
    return packed, jnp.stack(before, 1), before[-1] + counts[:, -1]


def row_ranks(ok):
    """(N, C) int32: per entry the number of True entries before it in its row of ``ok`` (N, C).

    The row-wise exclusive cumulative sum, from bit counts: each row packed into 32-bit words
    (a sum of distinct bits), the rank the population count of its word below the entry plus
    the counts of the words before. ``jnp.cumsum`` along rows is a reduce-window on XLA:CPU,
    ~9 ns per entry here, which made it the largest op of the rebuild (benchmarks/RESULTS.md); this is elementwise work and one short reduction.
    """
    n, c = ok.shape
    packed, before, _ = _packed_rows(ok)
    below = jnp.asarray((np.uint64(1) << np.arange(32, dtype=np.uint64)) - np.uint64(1), jnp.uint32)
    # broadcast along each word (no gather): (N, words, 32) -> (N, C)
    in_word = jax.lax.population_count(packed[:, :, None] & below).astype(jnp.int32)
    return (in_word + before[:, :, None]).reshape(n, -1)[:, :c]


def _kth_true(packed, before, k):
    """The column of the k-th (0-based) True entry of rows given by :func:`_packed_rows`:
    packed, before (..., W), k (..., Q) int32 with k < the row's count -> (..., Q) int32.

    The inverse of :func:`row_ranks`, elementwise: the word is the last whose count before
    is <= k, the bit within it found by halving (is the k-th set bit in the lower half?)."""
    words = packed.shape[-1]
    word = jnp.broadcast_to(packed[..., :1], k.shape)
    base = jnp.broadcast_to(before[..., :1], k.shape)
    w_at = jnp.zeros(k.shape, jnp.int32)
    for w in range(1, words):
        here = before[..., w:w + 1] <= k
        word = jnp.where(here, packed[..., w:w + 1], word)
        base = jnp.where(here, before[..., w:w + 1], base)
        w_at = jnp.where(here, w, w_at)
    j = (k - base).astype(jnp.uint32)
    pos = jnp.zeros(k.shape, jnp.uint32)
    for half in (16, 8, 4, 2, 1):
        low = word & np.uint32((1 << half) - 1)
        c = jax.lax.population_count(low)
        up = c <= j
        j = jnp.where(up, j - c, j)
        word = jnp.where(up, word >> np.uint32(half), low)
        pos = jnp.where(up, pos + np.uint32(half), pos)
    return 32 * w_at + pos.astype(jnp.int32)


def _cell_order(cid, n_cells: int):
    """Stable argsort of the cell indices ``cid`` (N,) in [0, n_cells], by sorts of unique
    32-bit keys digit * N + index (one such sort is ~4x faster than a two-operand argsort on
    XLA:CPU): one sort where cell * N + index fits 32 bits; else two, least significant digit
    first (the cell's low bits, then its high bits with the first order as the tie-break, so
    the order is the stable argsort's: a long channel's grid of ~10^6 cells); else the argsort."""
    n = cid.shape[0]
    index = jnp.arange(n, dtype=jnp.uint32)

    def by(digit, tie):  # the stable order of ``digit``, ties by ``tie`` (a permutation of 0..N-1)
        return (jnp.sort(digit.astype(jnp.uint32) * np.uint32(n) + tie) % np.uint32(n)).astype(jnp.int32)

    if (n_cells + 1) * n < 2**32:
        return by(cid, index)
    low = 32 - max(1, int(math.ceil(math.log2(n))))  # bits of the first digit: (2^low - 1) N + N - 1 < 2^32
    if ((n_cells >> low) + 1) * n < 2**32:
        first = by(cid & ((1 << low) - 1), index)
        return first[by((cid >> low)[first], index)]
    return jnp.argsort(cid, stable=True).astype(jnp.int32)


def _cells_of(position, domain: Domain, cell, grid, xp=jnp):
    """Cell of each position (N, D) int32 on a grid of ``grid`` cells of ``cell`` (m) per axis
    from the domain's lower corner; ``xp=np`` on the host (eager jnp ops would compile a
    program per shape). Clamping is monotone and moves no pair of particles more than one
    cell apart, so particles beyond a non-periodic face (a fault the driver reports) are
    still paired right."""
    lo = xp.asarray(domain.lower, position.dtype)
    c = xp.floor((position - lo) / xp.asarray(cell, position.dtype)).astype(xp.int32)
    g = xp.asarray(grid, xp.int32)
    return xp.where(xp.asarray(domain.periodic), xp.mod(c, g), xp.clip(c, 0, g - 1))


def _flat_cell(c, grid):
    """Flat index of cell coordinates ``c`` (..., D), the last axis fastest."""
    flat = c[..., 0]
    for a in range(1, len(grid)):
        flat = flat * grid[a] + c[..., a]
    return flat


def check_grid(domain: Domain, cutoff: float, n: int):
    """The cells of :func:`local_displacement_bound` for ``n`` slots: (cells per axis, cell size
    per axis (m)), each cell a little wider than ``cutoff`` (by more than the round-off of a
    position's cell), so that two particles closer than cutoff are in the same or adjacent
    cells; wider where a cutoff-sized grid would have more than 4 cells per slot (a long
    channel), which keeps the bound valid and its grid small."""
    size = np.asarray(domain.size, float)
    width = max(1.001 * float(cutoff), float(np.prod(size) / (4.0 * max(n, 1))) ** (1.0 / size.size))
    grid = np.maximum(np.floor(size / width).astype(int), 1)
    return tuple(int(g) for g in grid), tuple(float(c) for c in size / grid)


def local_displacement_bound(position, u, active, domain: Domain, cutoff: float):
    """A bound (m) on |u_i - u_j| over every pair of active particles now closer than ``cutoff``:
    position (N, D) now, u (N, D) displacements since the list's build (minimum image),
    active (N,) bool or None (all).

    The particles are binned by their position now into cells at least ``cutoff`` wide
    (:func:`check_grid`), so such a pair is in one cell or in two adjacent ones. With a
    cell's mean displacement as the common shift (any shift changes no distance),
    |u_i - u_j| <= |u_i - U_c| + |U_c - U_c'| + |u_j - U_c'| for i in cell c and j in c'
    (c' = c or a neighbour): the bound is the largest over occupied cells of the two largest
    deviations in a cell, and over adjacent occupied cells of their largest deviations plus
    the difference of their means. Where the flow moves as a whole *locally* (a front, a jet,
    a sloshing tank) the deviations stay small although the displacements are large, so the
    bound is far below the global one of :meth:`CellListNeighbors.needs_rebuild`.
    """
    n, dim = position.shape
    grid, cell = check_grid(domain, cutoff, n)
    n_cells = math.prod(grid)
    cid = _flat_cell(_cells_of(position, domain, cell, grid), grid)
    act = jnp.ones((n,), bool) if active is None else active
    cid = jnp.where(act, cid, n_cells)  # inactive slots: one sentinel cell, left out
    sums = jax.ops.segment_sum(jnp.concatenate([jnp.ones((n, 1), u.dtype), u], 1), cid, n_cells + 1)[:n_cells]
    count, mean = sums[:, 0], sums[:, 1:] / jnp.maximum(sums[:, :1], 1)
    own = jnp.minimum(cid, n_cells - 1)
    dev = jnp.where(act, jnp.sqrt(jnp.sum((u - mean[own]) ** 2, -1)), -jnp.inf)
    top = jax.ops.segment_max(dev, cid, n_cells + 1)[:n_cells]
    at_top = act & (dev >= top[own])
    # the second largest and, in the same scatter, whether the largest is tied (two slots at it:
    # the largest and the smallest index at it differ): one scatter, not two
    slot = jnp.arange(n, dtype=u.dtype)
    rest = jax.ops.segment_max(jnp.stack([jnp.where(at_top, -jnp.inf, dev), jnp.where(at_top, slot, -1.0),
                                          jnp.where(at_top, -slot, -float(n))], 1), cid, n_cells + 1)[:n_cells]
    second = jnp.where(rest[:, 1] > -rest[:, 2], top, rest[:, 0])
    if n > 2 ** jnp.finfo(u.dtype).nmant:  # slot numbers not exact in this dtype: the largest twice
        second = top
    occupied = count > 0
    top = jnp.where(occupied, top, -jnp.inf)
    bound = jnp.max(jnp.where(occupied, top + jnp.maximum(second, 0.0), -jnp.inf))
    top_g, mean_g = top.reshape(grid), mean.reshape(grid + (dim,))

    def shifted(a, offset, fill):
        """``a`` on the grid, entry c holding a[c + offset] (``fill`` past a bounded face)."""
        for ax, o in enumerate(offset):
            if o == 0:
                continue
            if domain.periodic[ax]:
                a = jnp.roll(a, -o, ax)
            else:
                pad = [(0, 0)] * a.ndim
                pad[ax] = (0, 1) if o > 0 else (1, 0)
                a = jax.lax.slice_in_dim(jnp.pad(a, pad, constant_values=fill), 1 if o > 0 else 0,
                                         (1 if o > 0 else 0) + grid[ax], axis=ax)
        return a

    # each unordered pair of adjacent cells once: offsets whose first non-zero component is +1
    for offset in itertools.product((-1, 0, 1), repeat=dim):
        if next((o for o in offset if o != 0), 0) <= 0:
            continue
        gap = jnp.sqrt(jnp.sum((mean_g - shifted(mean_g, offset, 0.0)) ** 2, -1))
        bound = jnp.maximum(bound, jnp.max(top_g + shifted(top_g, offset, -jnp.inf) + gap))
    return bound


@dataclasses.dataclass(frozen=True)
class CellListNeighbors(Builder):
    """Cell-list builder of our own, pure JAX (jit, GPU), returning jax-md's
    ``NeighborList`` in the ``OrderedSparse`` format with exactly the pair set of
    jax-md's builder for the same cutoff + skin (tested).

    Why not jax-md's: it gathers all 3^D neighbour cells per particle and compacts
    an (N, 3^D x cell capacity) candidate matrix, which costs several force
    evaluations. Here the particles are sorted by cell (one argsort), so every
    column of cells along z is a contiguous range of the sorted order, and only the
    half shell is searched (each pair of cells once; within a cell, later slots
    only), as a few strips of that range (see ``_build``).

    Layouts (``layout``): the list is jax-md's OrderedSparse (i < j, sentinel N) either way.
    "pairs": the pairs packed at the front of one (2, M) list, M the pairs at allocation
    times ``capacity_multiplier``. "rows": one row per particle (see :func:`pairs` and
    :class:`jaxsph.forces.PairRows`), each pair once, in the row of the particle that
    found it, so the pair loop reads the i side without a gather and sums it without a
    scatter. For the rows to be of even length the half shell must be a half *space* to
    within a thin band: cells are ``x_slices`` thin along x too (default 4 for rows, 1 for
    pairs), and a particle owns the pairs in the later x columns (plus, within its own x
    column, the later y columns and the later z cells). The row width is ``ROW_WIDTH`` times
    the mean row at allocation; a longer row's excess goes to a packed spill list at the
    list's end (``SPILL`` times the pairs listed then, or the allocation's own excess times
    ``capacity_multiplier``, doubled per unit of ``extra_capacity``), and a spill list too
    short overflows the list (the driver re-allocates). ``cell_list_capacity`` is
    (candidates per particle, row width) for rows, (candidates per particle,) for pairs.
    Rows pay for their padding where rows are short (h/d = 1 in 2-D: ~6 pairs per row) and
    win where they are long (benchmarks/RESULTS.md); :func:`choose_layout`
    picks by that.

    Rebuild trigger: the list holds pairs within cutoff + skin, and stays valid while
    no pair distance changed by more than skin. A pair distance changes by at most
    |u_i - c| + |u_j - c| for displacements u since the build and *any* common
    shift c (a uniform translation changes no distance), so the list is rebuilt when
    the two largest |u_k - c| sum above the skin, c the mean displacement -- and only
    where also the local bound (:func:`local_displacement_bound`: the same argument per
    cell of the particles' positions now, each cell's mean displacement as its shift)
    exceeds it. Both are safe; the first rebuilds far less often than jax-md's "any
    particle moved more than skin / 2" in a flow that moves as a whole, the second in a
    developed flow whose parts move as wholes (a front, a jet, a sloshing tank), where
    it is evaluated only on the steps the first fires.

    trigger: "local" (the two bounds above) or "global" (the first alone: more rebuilds, no
    per-cell check; the same run to round-off, tests/test_neighbors.py).

    cutoff: interaction radius (m). skin: Verlet skin (m). capacity_multiplier:
    head-room of the rows and candidate buffers at allocation. z_slices, x_slices: cells
    per cutoff + skin along z (the strips' axis) and along x. batch_axis: the member axis's
    name where the lists of a batch of members are updated together (:mod:`jaxsph.batch`):
    all are rebuilt when one member's trigger fires (:func:`jaxsph.collective.any_member`).
    """

    domain: Domain
    cutoff: float
    skin: float
    capacity_multiplier: float = 1.25
    z_slices: int = 4
    x_slices: int | None = None
    layout: str = "rows"
    batch_axis: str | None = None
    trigger: str = "local"

    def __post_init__(self):
        if self.layout not in LAYOUTS:
            raise ValueError(f"neighbour layout {self.layout!r}: accepted {', '.join(LAYOUTS)}")
        if self.trigger not in TRIGGERS:
            raise ValueError(f"neighbour trigger {self.trigger!r}: accepted {', '.join(TRIGGERS)}")
        if self.x_slices is None:
            object.__setattr__(self, "x_slices", 4 if self.rows else 1)
        size = self.domain.size
        cell = np.full(len(size), self.cutoff + self.skin)
        cell[-1] /= self.z_slices  # thin cells along the strips' axis: strips end within r / z_slices of the range needed
        cell[0] /= self.x_slices  # thin along x: rows of even length (class docstring)
        grid = np.maximum(np.floor(size / cell).astype(int), 1)
        if self.domain.periodic[-1]:
            raise ValueError("CellListNeighbors needs the last axis (z) bounded: it searches strips along it")
        for a, per in enumerate(self.domain.periodic):
            reach = self.x_slices if a == 0 else 1  # cells searched on either side along the axis
            r = self.cutoff + self.skin
            if per and grid[a] < 2 * reach + 1:  # else an image cell is searched twice
                raise ValueError(f"periodic axis {a}: the domain length {size[a]} m is too short for the cell list "
                                 f"of cutoff + skin = {r:.4g} m; accepted: length >= "
                                 f"{(2 * reach + 1) * r / reach:.4g} m")
        object.__setattr__(self, "_grid", tuple(int(g) for g in grid))
        object.__setattr__(self, "_cell", tuple(float(x) for x in size / grid))  # >= cutoff + skin

    @property
    def rows(self) -> bool:
        """Whether the list's pairs are in rows (see :func:`pairs`)."""
        return self.layout == "rows"

    def __hash__(self):  # by value, as the dataclass's equality: equal settings build the same lists
        return hash(tuple(getattr(self, f.name) for f in dataclasses.fields(self)))

    @property
    def dim(self) -> int:
        return len(self.domain.lower)

    # --- pieces of the build (pure functions of positions) ------------------------
    def _cell_coords(self, position, xp=jnp):
        """Cell of each position (N, D) int32 (:func:`_cells_of` on the list's grid)."""
        return _cells_of(position, self.domain, self._cell, self._grid, xp)

    def _min_image(self, dr):
        if not self.domain.any_periodic:
            return dr
        size = jnp.asarray(self.domain.size, dr.dtype)
        return jnp.where(jnp.asarray(self.domain.periodic), dr - size * jnp.round(dr / size), dr)

    def _flat(self, c):
        return _flat_cell(c, self._grid)

    def _strip_offsets(self):
        """Column offsets (over all axes but the last) of the half shell's strips of
        2k + 1 cells along the last axis: first non-zero component positive (up to
        x_slices columns along x, one along y)."""
        reach = [range(-self.x_slices, self.x_slices + 1)] + [range(-1, 2)] * (self.dim - 2)
        return np.array([o for o in itertools.product(*reach[:self.dim - 1])
                         if next((c for c in o if c != 0), 0) > 0], np.int32).reshape(-1, self.dim - 1)

    def cell_order(self, position, active=None):
        """(N,) int32: the particles sorted by the list's cells (the order a rebuild sorts them
        into; inactive slots last)."""
        return self._sorted_cells(position, active)[2]

    def _sorted_cells(self, position, active):
        """(cell coordinates (N, D), cell ids (N,): inactive slots the sentinel n_cells, the
        cell-sorted order (N,))."""
        n_cells = math.prod(self._grid)
        coords = self._cell_coords(position)
        cid = self._flat(coords)
        if active is not None:
            cid = jnp.where(active, cid, n_cells)
        return coords, cid, _cell_order(cid, n_cells)

    def _strips(self, position, active=None):
        """The half shell of every particle as ranges of the cell-sorted order: (order (N,),
        first (N, 1 + S), length (N, 1 + S)), row k for the particle ``order[k]``, the own strip
        (the later slots of its cell and the k next cells along z) first, then the S strips of
        the neighbouring columns (2k + 1 cells each, see ``_build``); an inactive slot's are empty.

        active: (N,) bool or None; inactive slots (e.g. particles that left through an
        outflow) get the sentinel cell n_cells, sort after every real cell and are
        listed in no pair, so a pile of them never fills a strip.
        """
        n, dim = position.shape
        n_cells = math.prod(self._grid)
        gz = self._grid[-1]
        coords, cid, order = self._sorted_cells(position, active)
        scid = cid[order]
        # each cell's range of the sorted order from the counts (searchsorted is a loop on XLA:CPU)
        per_cell = jnp.zeros((n_cells + 1,), jnp.int32).at[cid].add(1)[:n_cells]
        end = jnp.cumsum(per_cell).astype(jnp.int32)
        start = end - per_cell
        sc = coords[order]  # (N, D) cell of each sorted particle
        cz = sc[:, -1]
        rank = jnp.arange(n, dtype=jnp.int32)
        kz = self.z_slices
        real = scid < n_cells  # an inactive slot's strips are empty
        own_last = jnp.where(real, end[jnp.minimum(scid - cz + jnp.minimum(cz + kz, gz - 1), n_cells - 1)], 0)
        firsts, lasts = [(rank + 1)[:, None]], [own_last[:, None]]
        offs = self._strip_offsets()
        if offs.size:
            grid_c = jnp.asarray(self._grid[:-1], jnp.int32)
            per_c = jnp.asarray(self.domain.periodic[:-1])
            col = sc[:, None, :-1] + jnp.asarray(offs)[None]  # (N, S, D-1)
            inside = jnp.all(per_c | ((col >= 0) & (col < grid_c)), -1)
            col = jnp.mod(col, grid_c)
            col_flat = col[..., 0]
            for a in range(1, dim - 1):
                col_flat = col_flat * self._grid[a] + col[..., a]
            first = start[col_flat * gz + jnp.maximum(cz - kz, 0)[:, None]]
            last = end[col_flat * gz + jnp.minimum(cz + kz, gz - 1)[:, None]]
            firsts.append(first)
            lasts.append(jnp.where(inside & real[:, None], last, first))
        first, last = jnp.concatenate(firsts, 1), jnp.concatenate(lasts, 1)
        return order, first, jnp.maximum(last - first, 0)

    @functools.cached_property
    def _most_candidates_jit(self):
        """Jitted: the most candidates (the strips' lengths summed) of any particle."""
        return compiler.jit(lambda position, active: jnp.max(jnp.sum(self._strips(position, active)[2], 1)))

    def _build(self, position, capacity: tuple, row_width, active=None):
        """Pairs within cutoff + skin, by strips of the sorted order. Rows: ``row_width`` =
        (K, S), returns (idx (2, N K + S): rows of K and the spill list, the pairs past the
        rows' width, candidate overflow); pairs: ``row_width`` is the list's length M and the
        count is the pairs found.

        With the last axis fastest in the cell index, the cells of a column along it
        are one contiguous range of the cell-sorted particles, so the half shell is
        a few contiguous strips: the particle's own cell after it plus the next k
        cells (the own strip), and the half shell's neighbouring columns' 2k + 1
        cells around it (x_slices columns in 2-D, 3 x_slices + 1 in 3-D), cells being
        r / k thin along z (k = z_slices, r = cutoff + skin). A strip then spans
        z +- (r + r/k) instead of three whole cells (``_strips``). A particle's strips
        are laid end to end in one row of ``capacity = (C,)`` candidates, C the most
        any particle has at allocation with head-room; more overflows the list.
        ``active``: see ``_strips``.
        """
        order, slot, ok, over = self._candidates(position, capacity[0], active)
        if self.rows:
            idx, count = _rows_and_spill(order, slot, ok, *row_width)
        else:
            idx, count = _packed_pairs(order, slot, ok, row_width)
        return idx, count, over

    def _candidates(self, position, cand: int, active):
        """Each particle's candidates, its strips laid end to end in one row of ``cand``
        (``_build``): (order (N,): the cell-sorted particles, slot (N, cand): a row's
        candidates as positions in that order, ok (N, cand): a candidate within cutoff +
        skin, over: a row longer than ``cand``). Row q belongs to particle order[q]."""
        n, dim = position.shape
        order, first, length = self._strips(position, active)
        # padded to the longest such row, not every strip to the longest strip: 3-D strips r/4
        # thin hold either no lattice column or a whole one, and were padded ~4x. Candidate c
        # lies in the last strip s whose offset begin_s <= c, at slot first_s + c - begin_s, a
        # sum telescoping over the strips (elementwise; no search, no gather)
        begin, running = [], jnp.zeros((n,), jnp.int32)
        for s_ in range(first.shape[1]):  # unrolled: a cumulative sum is slow on XLA:CPU
            begin.append(running)
            running = running + length[:, s_]
        over = jnp.any(running > cand)
        c = jnp.arange(cand, dtype=jnp.int32)[None, :]
        shift = [first[:, s_] - begin[s_] for s_ in range(first.shape[1])]
        slot = c + shift[0][:, None]
        for s_ in range(1, first.shape[1]):
            slot = slot + jnp.where(begin[s_][:, None] <= c, (shift[s_] - shift[s_ - 1])[:, None], 0)
        ok = c < running[:, None]
        slot = jnp.where(ok, slot, 0)
        xs = position[order]
        # per component: scalar gathers (see forces.rates)
        r2 = 0.0
        for a in range(dim):
            xa = xs[:, a]
            da = xa[:, None] - xa[slot]
            if self.domain.periodic[a]:
                size = float(self.domain.size[a])
                da = da - size * jnp.round(da / size)
            r2 = r2 + da * da
        return order, slot, ok & (r2 < (self.cutoff + self.skin) ** 2), over

    def _list(self, position, idx, count, cell_overflow, cell_capacity, max_occupancy, error=None):
        """The NeighborList of a build; ``count``: rows: the pairs past the row width (overflow
        when more than the spill list holds), pairs: the pairs found (overflow past M)."""
        err = error if error is not None else partition.PartitionError(jnp.zeros((), jnp.uint8))
        limit = self._row_width(position.shape[0], cell_capacity, max_occupancy)[1] if self.rows else max_occupancy
        err = err.update(partition.PEC.NEIGHBOR_LIST_OVERFLOW, count > limit)
        err = err.update(partition.PEC.CELL_LIST_OVERFLOW, cell_overflow)
        return partition.NeighborList(idx, position, err, cell_capacity, max_occupancy,
                                      partition.OrderedSparse, self._cell[0], None, self._update_fn)

    @staticmethod
    def _row_width(n: int, cell_capacity: tuple, max_occupancy: int):
        """(row width, spill length) of a rows list: the width is kept with the candidate
        capacity (static, as it is), the spill is the rest of the list."""
        width = int(cell_capacity[1])
        return width, int(max_occupancy) - n * width

    # --- the builder interface ---------------------------------------------------
    @functools.cached_property
    def _build_jit(self):
        return compiler.jit(self._build, static_argnums=(1, 2))

    def allocate(self, position, extra_capacity: int = 0, *, active=None, sized_for=None, at_least=None,
                 filling: bool = False):
        """Host side: size the candidate and pair buffers for ``position`` (N, D) with head-room.

        sized_for: (M, D) positions, M <= N, to size the buffers for as well (e.g. a dense
        lattice of as many particles as slots, for a buffer that fills during the run); the
        list then holds the pairs of ``position``, of its ``active`` (N,) slots (None: all),
        with no buffer smaller than those pairs need (where they are denser than the hint).

        One build, with rows as long as the strips allow, is cut to the sized row width:
        each row's pairs are packed at its front, so this is the list a build at that width
        gives, for one compilation instead of two.

        at_least: a list (of N slots) this one replaces after it overflowed: no buffer is
        smaller than its, and its candidate buffer grows by an eighth of its size per unit of
        ``extra_capacity`` (sized at the same positions again, it would be the same size).

        filling: the listed particles stand for a buffer that fills (free slots that water will
        take, as in a coupled run's 3-D set): the buffers whose length follows the number of
        particles (the rows layout's spill list, the pairs layout's list) are sized for all N
        slots holding water like theirs, i.e. scaled by N over the particles listed. The rows
        and candidates are per slot already.
        """
        position = jnp.asarray(position)
        n = position.shape[0]
        act = jnp.ones((n,), bool) if active is None else jnp.asarray(active, bool)
        sizing, sizing_active = position, act
        if sized_for is not None:  # padded to N rows (inactive), so that both builds share one compilation
            hint = np.asarray(sized_for)
            if hint.ndim != 2 or hint.shape[1] != position.shape[1] or not 0 < hint.shape[0] <= n:
                raise ValueError(f"sized_for has shape {hint.shape}: accepted (M, {position.shape[1]}), "
                                 f"0 < M <= {n}")
            sizing = jnp.asarray(np.concatenate([hint, np.repeat(hint[:1], n - hint.shape[0], 0)]), position.dtype)
            sizing_active = jnp.arange(n) < hint.shape[0]
        most = int(self._most_candidates_jit(sizing, sizing_active))
        if sized_for is not None:  # and for the particles listed now, which may be denser than the hint
            most = max(most, int(self._most_candidates_jit(position, act)))
        # head-room, and per unit of extra_capacity an eighth more (a re-allocation sizes at the
        # list's reference positions, where the candidates fitted: it must grow by itself)
        grow = lambda n: int(extra_capacity) * max(-(-n // 8), 1)  # an eighth of n per unit of extra capacity
        cand = max(int(math.ceil(most * self.capacity_multiplier)) + grow(most), 1)
        if at_least is not None:  # a re-allocation: larger than the buffer it replaces
            if at_least.reference_position.shape[0] != n:
                raise ValueError(f"at_least: a list of {at_least.reference_position.shape[0]} slots for "
                                 f"positions of {n}")
            old = int(at_least.cell_list_capacity[0])
            cand = max(cand, old + grow(old))
        cell_capacity = (cand,)
        live = max(int(np.sum(np.asarray(sizing_active))), 1)
        fill = n / live if filling else 1.0
        if not self.rows:
            return self._allocate_pairs(position, act, sizing, sizing_active, cell_capacity, n * cand,
                                        sized_for is not None, extra_capacity, at_least, fill)
        idx, _, over = self._build_jit(sizing, cell_capacity, (cand, 0), sizing_active)
        count = np.sum(np.asarray(idx[0, :n * cand]).reshape(n, cand) < n, 1)
        listed = int(count.sum())
        mean = listed / live
        width = max(int(math.ceil(ROW_WIDTH[self.dim] * mean)), 1)
        spill = self._spill(int(np.sum(np.maximum(count - width, 0))), listed, extra_capacity, fill)
        if at_least is not None:
            spill = max(spill, self._row_width(n, at_least.cell_list_capacity, at_least.max_occupancy)[1])
        if sized_for is not None:
            idx, _, over = self._build_jit(position, cell_capacity, (cand, 0), act)
        full = np.asarray(idx)[:, :n * cand].reshape(2, n, cand)
        excess = np.sum(np.maximum(np.sum(full[0] < n, 1) - width, 0))
        if sized_for is not None:  # the list must hold its own pairs, with the same head-room
            spill = max(spill, int(math.ceil(int(excess) * self.capacity_multiplier)))
        spill = min(on_ladder(spill), max(n * (cand - width), 1))  # never more than the candidates past the width
        return self._list(position, jnp.asarray(self._cut_rows(full, width, spill)), jnp.asarray(excess), over,
                          cell_capacity + (width,), n * width + spill)

    def _spill(self, excess: int, listed: int, extra_capacity: int, fill: float) -> int:
        """The spill list's length (rows layout) for ``excess`` pairs past the row width of
        ``listed`` pairs: head-room, a floor of SPILL, ``fill`` (allocate's filling), doubled per
        unit of ``extra_capacity``."""
        return on_ladder(max(int(math.ceil(excess * self.capacity_multiplier * fill)),
                             int(math.ceil(SPILL[self.dim] * listed * fill)), 1) << int(extra_capacity))

    def fitted_pair_slots(self, neighbors, active=None, *, filling: bool = False) -> int:
        """Host side: about the pair slots of a list that :meth:`allocate` would size for the
        pairs ``neighbors`` holds (its rows' counts: the same head-room rules, ``filling`` as
        there), without building one. ``active``: (N,) bool, the slots listed (None: all)."""
        idx = np.asarray(neighbors.idx[0])
        n = neighbors.reference_position.shape[0]
        live = max(int(n if active is None else np.sum(np.asarray(active))), 1)
        fill = n / live if filling else 1.0
        if not self.rows:
            found = int(np.sum(idx < n))
            return on_ladder(max(int(found * self.capacity_multiplier * fill), 1))
        width, _ = self._row_width(n, neighbors.cell_list_capacity, neighbors.max_occupancy)
        count = np.sum(idx[:n * width].reshape(n, width) < n, 1)
        spilled = int(np.sum(idx[n * width:] < n))
        listed = int(count.sum()) + spilled
        new_width = max(int(math.ceil(ROW_WIDTH[self.dim] * listed / live)), 1)
        excess = int(np.sum(np.maximum(count - new_width, 0))) + spilled
        spill = self._spill(excess, listed, 0, fill)
        return n * new_width + min(spill, max(n * (int(neighbors.cell_list_capacity[0]) - new_width), 1))

    def refit(self, neighbors, position, active=None, *, remaining_steps: int):
        """Host side: a list sized for the particles as they are now (:meth:`allocate` at
        ``position`` (N, D), its ``active`` (N,) slots, with its own head-room) instead of
        ``neighbors``, where its fewer pair slots pay for the compilations over the
        ``remaining_steps`` (:func:`refit_pays`); else None. Estimated from the pairs
        ``neighbors`` holds first (no build where it would not pay), decided on the list built.

        Why: a list sized for a buffer that fills (the dense block of a coupled run's 3-D
        reach, a dam break's initial column) is mostly empty once the water has spread thin:
        its rows and candidates are as long as the deepest water needs (benchmarks/RESULTS.md).
        The new list holds the same pairs (a rebuild now), in other slots: the pair sums differ
        by round-off only. It is sized ``filling`` (see :meth:`allocate`): the free slots of a
        buffer take water like the present water, and a spill list sized for the present
        particles alone is outgrown while they arrive (the excess past the row width grows with
        them: benchmarks/RESULTS.md)."""
        now = self.pair_slots(neighbors)
        if not refit_pays(now, self.fitted_pair_slots(neighbors, active, filling=True), remaining_steps):
            return None
        new = self.allocate(position, active=active, filling=True)
        return new if refit_pays(now, self.pair_slots(new), remaining_steps) else None

    @staticmethod
    def _cut_rows(idx, width: int, spill: int):
        """Host side: full rows (2, N, C) cut to ``width``, their excess in a spill list of
        ``spill`` slots in row order (as ``_build`` writes it); (2, N width + spill)."""
        n = idx.shape[1]
        rows = idx[:, :, :width]
        if rows.shape[2] < width:
            rows = np.pad(rows, ((0, 0), (0, 0), (0, width - rows.shape[2])), constant_values=n)
        beyond = idx[:, :, width:].transpose(1, 2, 0).reshape(-1, 2)  # row by row, in column order
        beyond = beyond[beyond[:, 0] < n][:spill].T
        out = np.full((2, spill), n, idx.dtype)
        out[:, :beyond.shape[1]] = beyond
        return np.concatenate([rows.reshape(2, -1), out], 1)

    def _allocate_pairs(self, position, act, sizing, sizing_active, cell_capacity, cand, hinted, extra_capacity,
                        at_least=None, fill: float = 1.0):
        """allocate for the (2, M) layout: one build at the largest pair count the strips
        allow, cut to the sized buffer (its pairs are packed at the front). ``fill``: the
        pairs found are scaled by it (``allocate``'s ``filling``)."""
        n = position.shape[0]
        idx, occupancy, over = self._build_jit(sizing, cell_capacity, cand, sizing_active)
        max_occupancy = max(int(int(occupancy) * self.capacity_multiplier * fill) + n * int(extra_capacity), 1,
                            at_least.max_occupancy if at_least is not None else 0)
        if hinted:  # the list must hold its own pairs, with the same head-room
            idx, occupancy, over = self._build_jit(position, cell_capacity, cand, act)
            max_occupancy = max(max_occupancy, int(int(occupancy) * self.capacity_multiplier))
        max_occupancy = on_ladder(max_occupancy)
        idx = np.asarray(idx)[:, :max_occupancy]  # on the host: no compilation per buffer size
        if idx.shape[1] < max_occupancy:
            idx = np.pad(idx, ((0, 0), (0, max_occupancy - idx.shape[1])), constant_values=n)
        return self._list(position, jnp.asarray(idx), occupancy, over, cell_capacity, max_occupancy)

    def reallocate(self, neighbors, extra_capacity: int = 0):
        """Host side: a larger list built at the positions ``neighbors`` was built at.

        The driver re-runs an overflowing chunk with it: the pairs then come in the
        order of the original build, the rebuilds happen at the same steps, and the
        run is bit for bit the one a large enough buffer gives. (Re-allocating at the
        chunk's current positions would reorder the pairs, and the round-off of a
        different summation order grows through the chaotic dynamics.) Never smaller
        than ``neighbors`` in any buffer; ``extra_capacity`` grows them (the driver doubles
        it per retry).
        """
        return self.allocate(neighbors.reference_position, extra_capacity, at_least=neighbors)

    def stackable(self, lists, active=None):
        """Host side: ``lists`` (one per member of a batch, :mod:`jaxsph.batch`) in buffers of
        one size, each buffer the largest of the lists', so that they stack on a member axis.
        A list of another size is re-built where it was built (its reference positions;
        ``active``: per list the (N,) bool slots to list, None: all), so it holds the same
        pairs; each fits, since no buffer is smaller than its own."""
        lists = list(lists)
        cap = tuple(int(c) for c in np.max([nb.cell_list_capacity for nb in lists], 0))
        n = lists[0].reference_position.shape[0]
        if self.rows:
            occupancy = n * cap[1] + max(self._row_width(n, nb.cell_list_capacity, nb.max_occupancy)[1]
                                         for nb in lists)
        else:
            occupancy = max(int(nb.max_occupancy) for nb in lists)
        out = []
        for k, nb in enumerate(lists):
            if tuple(nb.cell_list_capacity) != cap or int(nb.max_occupancy) != occupancy:
                act = jnp.ones((n,), bool) if active is None else jnp.asarray(active[k], bool)
                like = nb.set(cell_list_capacity=cap, max_occupancy=occupancy,
                              error=partition.PartitionError(jnp.zeros((), jnp.uint8)))
                nb = self._rebuild_jit(nb.reference_position, like, act)
            out.append(nb)
        return out

    @functools.cached_property
    def _rebuild_jit(self):
        return compiler.jit(self.rebuild)

    def needs_rebuild(self, position, neighbors, active=None):
        """Jittable: whether a pair outside the list may have come within cutoff (class
        docstring, "Rebuild trigger"); the same for every member of a batch. ``active``
        (N,) bool: the slots the list lists (None: all)."""
        u = self._min_image(position - neighbors.reference_position)
        w = u - jnp.mean(u, 0)
        moved = jnp.sqrt(jnp.sum(w * w, -1))
        # the two largest by two reductions: lax.top_k is a sort on XLA:CPU, ~50x slower here
        k = jnp.argmax(moved)
        second = jnp.max(jnp.where(jnp.arange(moved.shape[0]) == k, -jnp.inf, moved)) if moved.shape[0] > 1 \
            else moved[k]
        globally = moved[k] + second > self.skin
        if self.trigger == "global":
            return collective.any_member(globally, self.batch_axis)
        # only where the global bound fires, the local one (a few scatters): valid too, and
        # much tighter in a developed flow, it saves most of those rebuilds
        locally = lambda: collective.any_member(
            globally & (local_displacement_bound(position, u, active, self.domain, self.cutoff) > self.skin),
            self.batch_axis)
        return jax.lax.cond(collective.any_member(globally, self.batch_axis), locally, lambda: jnp.asarray(False))

    def rebuild(self, position, neighbors, active=None):
        cap = neighbors.cell_list_capacity
        width = (self._row_width(position.shape[0], cap, neighbors.max_occupancy) if self.rows
                 else neighbors.max_occupancy)
        idx, count, over = self._build(position, cap[:1], width, active)
        return self._list(position, idx, count, over, cap,
                          neighbors.max_occupancy, neighbors.error)

    def pairs(self, neighbors):
        """The list's pairs as :func:`jaxsph.forces.rates` takes them (see :func:`pairs`)."""
        if not self.rows:
            return neighbors.idx
        from ..physics.forces import PairRows

        n = neighbors.reference_position.shape[0]
        width, _ = self._row_width(n, neighbors.cell_list_capacity, neighbors.max_occupancy)
        lo, hi = (neighbors.idx[k, :n * width].reshape(n, width) for k in (0, 1))
        row = jnp.arange(n, dtype=lo.dtype)[:, None]
        return PairRows(jnp.where(lo < n, lo + hi - row, n), neighbors.idx[:, n * width:])

    restorable = True  # a list is its arrays (list_arrays) and this builder (restore)

    def restore(self, arrays: dict, dtype):
        """The list stored as :func:`list_arrays` gave it (a restart file), as it was: its
        pairs in their order, its buffer sizes, its build positions (``dtype``)."""
        err = partition.PartitionError(jnp.asarray(arrays["error"]))
        cap = tuple(int(c) for c in np.atleast_1d(arrays["cell_list_capacity"]))
        return self._list(jnp.asarray(arrays["reference_position"], dtype), jnp.asarray(arrays["idx"]),
                          jnp.zeros((), jnp.int32), jnp.zeros((), bool), cap, int(arrays["max_occupancy"]), err)

    def _update_fn(self, position, neighbors, **kwargs):
        return self.update(position, neighbors)

    def update(self, position, neighbors, active=None):
        """Jittable: rebuild if the trigger says so, else return ``neighbors``.
        ``active`` (N,) bool: list only pairs of active slots (None: all)."""
        if active is None:
            active = jnp.ones(position.shape[:1], bool)
        rebuild = self.needs_rebuild(position, neighbors, active)
        return jax.lax.cond(rebuild, self.rebuild,
                            lambda x, nb, act: nb, position, neighbors, active)


def pairs(neighbors, builder=None):
    """The pairs of a neighbour list for :func:`jaxsph.forces.rates`: (2, M) pair indices,
    or, for a builder that lists them in rows (``builder.rows``, e.g.
    :class:`CellListNeighbors`), :class:`jaxsph.forces.PairRows`: slot k < N width of the
    list is in row k // width, and its partner is the one of its two indices that is not
    the row; the slots after them are the spill list, (i, j) pairs as they are."""
    return neighbors.idx if builder is None else builder.pairs(neighbors)


def list_arrays(neighbors) -> dict:
    """A neighbour list's arrays by name (host numpy), for a restart file; a builder's
    ``restore`` makes the list again from them."""
    return {"idx": np.asarray(neighbors.idx), "reference_position": np.asarray(neighbors.reference_position),
            "error": np.asarray(neighbors.error.code),
            "cell_list_capacity": np.asarray(neighbors.cell_list_capacity, np.int64),
            "max_occupancy": np.asarray(neighbors.max_occupancy, np.int64)}


def overflowed(neighbors) -> bool:
    return bool(neighbors.did_buffer_overflow)
