"""Our cell-list builder against jax-md's: the same pairs, a safe trigger, overflow flagged."""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxsph import neighbors as nb


def _pairs(idx, n):
    idx = np.asarray(idx)
    keep = (idx[0] < n) & (idx[1] < n)
    a, b = idx[0][keep], idx[1][keep]
    assert np.all(a < b)  # OrderedSparse: i < j, each pair once
    out = set(zip(a.tolist(), b.tolist()))
    assert len(out) == keep.sum()  # no duplicates
    return out


def _within(x, r, domain):
    """Brute-force pair set |x_i - x_j| < r, minimum image along periodic axes."""
    x = np.asarray(x, float)
    dr = x[:, None, :] - x[None, :, :]
    for a, per in enumerate(domain.periodic):
        if per:
            dr[..., a] -= domain.size[a] * np.round(dr[..., a] / domain.size[a])
    d2 = np.sum(dr * dr, -1)
    i, j = np.nonzero(np.triu(d2 < r * r, 1))
    return set(zip(i.tolist(), j.tolist()))


@pytest.mark.parametrize("layout", ["rows", "pairs"])
@pytest.mark.parametrize("dim,periodic", [(2, False), (2, True), (3, False), (3, True)])
def test_same_pair_set_as_jax_md(dim, periodic, layout):
    rng = np.random.default_rng(dim + 10 * periodic)
    upper = (0.5, 0.3, 0.2)[:dim]
    domain = nb.Domain((0.0,) * dim, upper, (periodic,) + (False,) * (dim - 1), "float64")
    n = 700 if dim == 2 else 900
    x = jnp.asarray(rng.uniform(0.0, upper, (n, dim)))
    cutoff, skin = 0.04, 0.01
    ref, ours = nb.JaxMDNeighbors(domain, cutoff, skin), nb.CellListNeighbors(domain, cutoff, skin, layout=layout)
    a, b = ref.allocate(x), ours.allocate(x)
    assert _pairs(b.idx, n) == _pairs(a.idx, n) == _within(x, cutoff + skin, domain)
    assert not b.did_buffer_overflow
    # after a random move of about a skin every particle: rebuilt, still the same set
    x2 = nb.wrap(x + jnp.asarray(rng.normal(0.0, skin, x.shape)), domain)
    b2 = jax.jit(ours.update)(x2, b)
    assert _pairs(b2.idx, n) == _within(x2, cutoff + skin, domain)
    assert not b2.did_buffer_overflow


def test_trigger_ignores_a_uniform_shift_and_keeps_every_pair_within_the_cutoff():
    rng = np.random.default_rng(3)
    domain = nb.Domain((0.0, 0.0), (1.0, 1.0), (False, False), "float64")
    n, cutoff, skin = 600, 0.05, 0.01
    x = jnp.asarray(rng.uniform(0.2, 0.8, (n, 2)))
    ours = nb.CellListNeighbors(domain, cutoff, skin)
    b = ours.allocate(x)
    needs_rebuild = jax.jit(ours.needs_rebuild)
    shifted = x + jnp.array([0.1, -0.05])  # 10 skins: jax-md would rebuild
    assert not bool(needs_rebuild(shifted, b))
    # random moves below the trigger: the old list must still hold every pair within the cutoff
    for k in range(20):
        u = jnp.asarray(rng.normal(0.0, 1.0, x.shape))
        u = u / jnp.max(jnp.linalg.norm(u, axis=-1)) * (0.49 * skin)  # |u_k| < skin / 2: top-2 sum < skin
        moved = shifted + u
        assert not bool(needs_rebuild(moved, b))
        assert _within(moved, cutoff, domain) <= _pairs(b.idx, n)
    # one particle moving a whole skin relative to the rest does trigger
    assert bool(needs_rebuild(shifted.at[0, 0].add(1.01 * skin), b))


def _largest_relative_move(x, u, active, r, domain):
    """Brute force: the largest |u_i - u_j| over active pairs now closer than r."""
    pairs = [(i, j) for i, j in _within(x, r, domain) if active[i] and active[j]]
    u = np.asarray(u, float)
    return max((np.linalg.norm(u[i] - u[j]) for i, j in pairs), default=-np.inf)


@pytest.mark.parametrize("dim,periodic", [(2, False), (2, True), (3, False), (3, True)])
def test_the_local_bound_holds_for_every_pair_within_the_cutoff(dim, periodic):
    rng = np.random.default_rng(7 + dim + 10 * periodic)
    upper = (0.5, 0.3, 0.2)[:dim]
    domain = nb.Domain((0.0,) * dim, upper, (periodic,) + (False,) * (dim - 1), "float64")
    n, cutoff = (500, 0.04) if dim == 2 else (700, 0.05)
    for trial in range(6):
        x = rng.uniform(0.0, upper, (n, dim))
        if trial % 2:  # some beyond a bounded face (a fault the driver reports): clipped into the edge cells
            x[:5, -1] = upper[-1] + rng.uniform(0.0, 0.03, 5)
        # a sheared, rotating flow's displacements plus noise and a few fast particles
        grad = rng.normal(0.0, 0.05, (dim, dim))
        u = x @ grad.T + rng.normal(0.0, 1e-3, (n, dim))
        u[rng.integers(0, n, 4)] += rng.normal(0.0, 0.02, (4, dim))
        active = rng.uniform(size=n) > 0.1
        u[~active] = 10.0  # an inactive slot is listed in no pair: it does not count
        bound = float(jax.jit(nb.local_displacement_bound, static_argnums=(3, 4))(
            jnp.asarray(x), jnp.asarray(u), jnp.asarray(active), domain, cutoff))
        brute = _largest_relative_move(x, u, active, cutoff, domain)
        assert brute > 0 and brute <= bound + 1e-12, (trial, brute, bound)
        assert bound < 10.0  # the inactive slots were left out


def test_parts_that_move_as_wholes_keep_their_list_until_they_meet():
    """Two blocks approaching each other by many skins: the global bound fires from the first
    skin, the local one only once they are in adjacent cells -- before any pair of the two
    blocks is within the cutoff, and the kept list holds every pair within it meanwhile."""
    domain = nb.Domain((0.0, 0.0), (2.0, 1.0), (False, False), "float64")
    cutoff, skin, d = 0.05, 0.005, 0.02
    g = np.stack(np.meshgrid(np.arange(10) * d, np.arange(10) * d, indexing="ij"), -1).reshape(-1, 2)
    x = jnp.asarray(np.concatenate([g + [0.3, 0.3], g + [1.3, 0.3]]))  # 0.82 m apart
    n = x.shape[0]
    ours = nb.CellListNeighbors(domain, cutoff, skin)
    b = ours.allocate(x)
    left = jnp.arange(n)[:, None] < n // 2
    needs_rebuild = jax.jit(ours.needs_rebuild)
    fired = None
    for k in range(1, 100):
        s_ = 0.005 * k  # each block 0.005 m per move: a skin between the blocks every move
        moved = x + jnp.where(left, jnp.array([s_, 0.0]), jnp.array([-s_, 0.0]))
        cross = {p for p in _within(moved, cutoff, domain) if (p[0] < n // 2) != (p[1] < n // 2)}
        if bool(needs_rebuild(moved, b)):
            fired = k
            break
        assert not cross and _within(moved, cutoff, domain) <= _pairs(b.idx, n), k
    # the blocks' facing edges close 0.01 m per move from 0.82 m: the global bound (the two
    # largest moves about the mean, 0.01 m) fires from the first move; the local one's cells
    # (a little over the cutoff wide) are adjacent at the earliest at a gap of two cells, at the
    # latest at the cutoff
    cell = nb.check_grid(domain, cutoff, n)[1][0]
    assert cutoff < cell < 1.1 * cutoff
    assert fired is not None and (0.82 - 2 * cell) / 0.01 <= fired <= (0.82 - cutoff) / 0.01, fired
    # the global trigger alone (neighbors.trigger = "global") fires at the first move
    first = x + jnp.where(left, jnp.array([0.005, 0.0]), jnp.array([-0.005, 0.0]))
    assert bool(jax.jit(dataclasses.replace(ours, trigger="global").needs_rebuild)(first, b))


def test_the_local_trigger_rebuilds_less_and_gives_the_same_run_to_round_off():
    """Lobovsky's dam break (d = 0.03 m, float64) for 1,000 steps (0.42 s: the collapse and the
    run-up on the far wall) with either trigger. A pair missed by a rebuild skipped wrongly would
    be a force of order g on a particle, a displacement of order g dt^2 ~ 2e-6 m within a step;
    the runs differ only by the summation order of other rebuild steps: round-off (measured
    9e-14 m). Rebuilds measured: 132 local, 407 global."""
    import jaxsph
    from jaxsph import compiler, simulate, stepping

    case = jaxsph.load_case("lobovsky2014").with_overrides(d=0.03)
    raw = case.raw
    raw["time"]["precision"] = "float64"
    end = {}
    for trigger in ("local", "global"):
        raw.setdefault("neighbors", {})["trigger"] = trigger
        s = simulate.setup(jaxsph.cases.case_from_dict(raw, path=case.path))
        init, step_fn = stepping.make_step(s.model, s.domain, s.builder, s.dt)
        step = compiler.jit(lambda st, nb: step_fn(st, nb, s.params))
        nbl = s.builder.allocate(s.initial.position, active=s.initial.active)
        st, rebuilds = compiler.jit(lambda st, nb: init(st, nb, s.params))(s.initial, nbl), 0
        for _ in range(1000):
            st, new = step(st, nbl)
            rebuilds += int(not np.array_equal(np.asarray(new.reference_position), np.asarray(nbl.reference_position)))
            nbl = new
        assert not nbl.did_buffer_overflow
        end[trigger] = np.asarray(st.position), rebuilds
    assert end["local"][1] < 0.5 * end["global"][1], (end["local"][1], end["global"][1])
    np.testing.assert_allclose(end["local"][0], end["global"][0], rtol=0, atol=1e-9)


def test_the_trigger_is_chosen_in_the_case_and_refused_when_unknown():
    import jaxsph
    from jaxsph import simulate

    case = jaxsph.load_case("hydrostatic")
    assert simulate.setup(case).builder.trigger == "local"
    raw = case.raw
    raw.setdefault("neighbors", {})["trigger"] = "global"
    assert simulate.setup(jaxsph.cases.case_from_dict(raw, path=case.path)).builder.trigger == "global"
    raw["neighbors"]["trigger"] = "never"
    with pytest.raises(ValueError, match="neighbors.trigger"):
        jaxsph.cases.case_from_dict(raw, path=case.path)
    with pytest.raises(ValueError, match="trigger 'never'"):
        nb.CellListNeighbors(nb.Domain((0.0, 0.0), (1.0, 1.0), (False, False)), 0.04, 0.01, trigger="never")


@pytest.mark.parametrize("layout", ["rows", "pairs"])
def test_overflow_of_pair_or_cell_buffer_is_flagged_and_reallocation_fixes_it(layout):
    rng = np.random.default_rng(4)
    domain = nb.Domain((0.0, 0.0), (1.0, 1.0), (False, False), "float64")
    x = jnp.asarray(rng.uniform(0.3, 0.7, (400, 2)))
    ours = nb.CellListNeighbors(domain, 0.05, 0.01, capacity_multiplier=1.0, layout=layout)
    b = ours.allocate(x)
    crowded = x.at[:, :].multiply(0.5).at[:, :].add(0.25)  # twice the density in a quarter of the area
    over = jax.jit(ours.rebuild)(crowded, b)
    assert bool(over.did_buffer_overflow)
    again = ours.allocate(crowded)
    assert not bool(again.did_buffer_overflow)
    assert _pairs(again.idx, 400) == _within(crowded, 0.06, domain)


@pytest.mark.parametrize("layout", ["rows", "pairs"])
def test_a_list_sized_on_a_sparser_hint_holds_its_own_pairs(layout):
    """A list sized for a hint (a buffer that fills during the run) whose own particles are
    already denser than the hint somewhere (a coupled run's 3-D set beside its interface):
    its buffers are sized for both, so the list holds its own pairs from the start instead
    of overflowing at its first chunk. Here the hint is a uniform cloud and the particles
    the same count crowded into a quarter of the area (twice the density)."""
    rng = np.random.default_rng(4)
    domain = nb.Domain((0.0, 0.0), (1.0, 1.0), (False, False), "float64")
    hint = rng.uniform(0.3, 0.7, (400, 2))
    crowded = jnp.asarray(0.5 * hint + 0.25)
    ours = nb.CellListNeighbors(domain, 0.05, 0.01, capacity_multiplier=1.0, layout=layout)
    b = ours.allocate(crowded, sized_for=hint)
    assert not bool(b.did_buffer_overflow)
    assert _pairs(b.idx, 400) == _within(crowded, 0.06, domain)
    assert not bool(jax.jit(ours.rebuild)(crowded, b).did_buffer_overflow)  # and so does its rebuild


@pytest.mark.parametrize("dim", [2, 3])
def test_a_list_sized_on_a_disordered_lattice_holds_the_moving_fluids_pairs(dim):
    """A set that starts on a lattice has fewer pairs within cutoff + skin than the same
    water has once it moves (3-D, 2.2 d: 32 lattice neighbours against 44.6 in a disordered
    fluid of that density), so a list sized on the lattice overflows when the particles
    leave it. Sized on :func:`disordered` (the lattice jittered by +-d/4), it holds the
    pairs of the lattice moved by another, independent jitter of the same size, and lists
    exactly the lattice's own pairs."""
    d = 0.02  # 3-D in rows (where the lattice-sized list overflows), 2-D in pairs (the layout chosen there)
    n_ = (16, 8, 8)[:dim] if dim == 3 else (24, 16)
    upper = tuple(k * d + 0.1 for k in n_)
    domain = nb.Domain((0.0,) * dim, upper, (False,) * dim, "float64")
    grid = np.stack(np.meshgrid(*[np.arange(k) for k in n_], indexing="ij"), -1).reshape(-1, dim)
    x = (grid + 0.5) * d + 0.05
    hint = nb.disordered(x, d, domain)
    assert hint.shape == x.shape and np.max(np.abs(hint - x)) <= nb.DISORDER * d + 1e-12
    moved = jnp.asarray(x + np.random.default_rng(1).uniform(-0.25 * d, 0.25 * d, x.shape))
    ours = nb.CellListNeighbors(domain, 2.0 * d, 0.2 * d, layout="rows" if dim == 3 else "pairs")
    on_lattice = ours.allocate(jnp.asarray(x))
    sized = ours.allocate(jnp.asarray(x), sized_for=hint)
    assert _pairs(sized.idx, len(x)) == _within(x, 2.2 * d, domain)
    if dim == 3:  # the problem is real here (in 2-D the pairs layout's head-room nearly covers it: 1.25 vs 1.27)
        assert bool(jax.jit(ours.rebuild)(moved, on_lattice).did_buffer_overflow)
    after = jax.jit(ours.rebuild)(moved, sized)
    assert not bool(after.did_buffer_overflow)
    assert _pairs(after.idx, len(x)) == _within(moved, 2.2 * d, domain)
    assert nb.disordered(x, d, domain, active=np.arange(len(x)) < 10).shape == (10, dim)  # the active slots alone


@pytest.mark.parametrize("layout", ["rows", "pairs"])
def test_a_list_that_replaces_an_overflowed_one_is_larger_where_sized_alike(layout):
    """A list sized for the same positions as the one it replaces (a buffer sized on a hint,
    whose flow then crowded it) grows its candidate buffer by an eighth of the old one per
    unit of extra capacity and shrinks no buffer: without ``at_least`` it would come out the
    very size that overflowed. A list of another slot count is refused."""
    rng = np.random.default_rng(4)
    domain = nb.Domain((0.0, 0.0), (1.0, 1.0), (False, False), "float64")
    x = jnp.asarray(rng.uniform(0.3, 0.7, (400, 2)))
    ours = nb.CellListNeighbors(domain, 0.05, 0.01, capacity_multiplier=1.0, layout=layout)
    b = ours.allocate(x)
    assert ours.allocate(x, 2).cell_list_capacity == ours.allocate(x, 2).cell_list_capacity
    c = ours.allocate(x, 2, at_least=ours.allocate(x, 2))
    old = int(ours.allocate(x, 2).cell_list_capacity[0])
    assert int(c.cell_list_capacity[0]) == old + 2 * -(-old // 8)
    assert int(c.max_occupancy) >= int(ours.allocate(x, 2).max_occupancy)
    assert _pairs(c.idx, 400) == _pairs(b.idx, 400)
    with pytest.raises(ValueError, match="at_least"):
        ours.allocate(x[:300], at_least=b)


def test_a_periodic_axis_too_short_for_three_cells_is_refused():
    domain = nb.Domain((0.0, 0.0), (0.1, 1.0), (True, False))
    with pytest.raises(ValueError, match="periodic axis 0"):
        nb.CellListNeighbors(domain, 0.04, 0.01)


@pytest.mark.parametrize("layout", ["rows", "pairs"])
@pytest.mark.parametrize("dim", [2, 3])
def test_inactive_slots_are_in_no_pair(dim, layout):
    """Slots marked inactive (particles gone through an outflow) are left out of the list,
    and the active ones keep exactly their pairs, even when the inactive ones pile up in
    one place (beyond the domain, clamped into its last cells)."""
    rng = np.random.default_rng(5 + dim)
    upper = (0.5, 0.3, 0.2)[:dim]
    domain = nb.Domain((0.0,) * dim, upper, (False,) * dim, "float64")
    n = 700
    x = rng.uniform(0.0, upper, (n, dim))
    active = rng.random(n) > 0.3
    x[~active, 0] = upper[0] + 0.01 + 1e-3 * rng.random((~active).sum())  # a pile past the end
    x = jnp.asarray(x)
    cutoff, skin = 0.04, 0.01
    ours = nb.CellListNeighbors(domain, cutoff, skin, layout=layout)
    b = ours.allocate(x)
    b2 = jax.jit(ours.rebuild)(x, b, jnp.asarray(active))
    got = _pairs(b2.idx, n)
    act = set(np.flatnonzero(active).tolist())
    assert all(i in act and j in act for i, j in got)
    want = {(i, j) for i, j in _within(x, cutoff + skin, domain) if i in act and j in act}
    assert got == want
    assert not b2.did_buffer_overflow


@pytest.mark.parametrize("row_width", [None, 0.4])
@pytest.mark.parametrize("dim", [2, 3])
def test_rows_hold_each_pair_once_in_the_row_of_one_of_its_particles(dim, row_width, monkeypatch):
    """The cell builder's rows (forces.PairRows via neighbors.pairs) and their spill list are
    the list's pairs: every listed pair (i, j) appears once, in row i or row j or in the
    spill, and never as (i, i); rows narrower than most (0.4 of the mean) spill, the same set."""
    if row_width is not None:
        monkeypatch.setitem(nb.ROW_WIDTH, dim, row_width)
    rng = np.random.default_rng(20 + dim)
    upper = (0.5, 0.3, 0.2)[:dim]
    domain = nb.Domain((0.0,) * dim, upper, (True,) + (False,) * (dim - 1), "float64")
    n = 700
    x = jnp.asarray(rng.uniform(0.0, upper, (n, dim)))
    ours = nb.CellListNeighbors(domain, 0.04, 0.01)
    first = ours.allocate(x)
    x2 = nb.wrap(x + jnp.asarray(rng.normal(0.0, 0.002, x.shape)), domain)
    # the host-side cut of allocate and the jitted rebuild: the same layout
    for pos, b in ((x, first), (x2, jax.jit(ours.rebuild)(x2, first))):
        assert not b.did_buffer_overflow
        pr = nb.pairs(b, ours)
        rows, spill = np.asarray(pr.j), np.asarray(pr.spill)
        width = rows.shape[1]
        assert rows.shape == (n, width) and spill.shape == (2, b.max_occupancy - n * width)
        owner = np.broadcast_to(np.arange(n)[:, None], rows.shape)
        listed = rows < n
        assert not np.any(rows[listed] == owner[listed])
        got = list(zip(np.minimum(owner, rows)[listed].tolist(), np.maximum(owner, rows)[listed].tolist()))
        spilled = _pairs(spill, n)
        # a random set's rows vary: some spill even at the default width, most at 0.4 of the mean
        assert len(spilled) > (0.3 * len(got) if row_width else 0)
        got += list(spilled)
        assert len(got) == len(set(got))
        assert set(got) == _pairs(b.idx, n) == _within(pos, 0.05, domain)


def test_a_spill_list_too_short_overflows_and_a_new_allocation_fixes_it():
    """Rows sized on a lattice (every row equal, nothing to spill) meet a disordered set:
    the spill fills, the list says it overflowed, and a list allocated there holds every pair."""
    domain = nb.Domain((0.0, 0.0), (1.0, 1.0), (False, False), "float64")
    g = (np.arange(20) + 0.5) * 0.02
    lattice = jnp.asarray(np.stack(np.meshgrid(g + 0.3, g + 0.3), -1).reshape(-1, 2))
    ours = nb.CellListNeighbors(domain, 0.03, 0.005, capacity_multiplier=1.0)
    b = ours.allocate(lattice)
    width, spill = ours._row_width(400, b.cell_list_capacity, b.max_occupancy)
    assert spill > 0 and not b.did_buffer_overflow
    rng = np.random.default_rng(8)
    shaken = lattice + jnp.asarray(rng.normal(0.0, 0.01, lattice.shape))
    over = jax.jit(ours.rebuild)(shaken, b)
    assert bool(over.did_buffer_overflow)
    again = ours.allocate(shaken)
    assert not bool(again.did_buffer_overflow)
    assert _pairs(again.idx, 400) == _within(shaken, 0.035, domain)


def test_list_lengths_lie_on_a_ladder_so_that_nearly_equal_water_shares_one_length():
    """on_ladder never shortens, adds at most 1/128, is monotone and idempotent, with 128
    lengths per power of two; an allocation's spill list (rows) and list (pairs) lie on it and
    hold every pair, and a list that nearly the same water needs (the three lattice
    realisations of a dam break, exactly sized at 19,970, 19,977 and 19,995 pair slots) has one
    length."""
    n = np.arange(1, 70_000)
    up = np.array([nb.on_ladder(int(k)) for k in n])
    assert np.all(up >= n) and np.all(up <= n * (1.0 + 1.0 / nb.LADDER_STEPS))
    assert np.all(np.diff(up) >= 0)
    assert all(nb.on_ladder(int(k)) == k for k in np.unique(up))
    lengths = np.unique(up)
    assert np.sum((lengths >= 2**14) & (lengths < 2**15)) == nb.LADDER_STEPS
    assert len({nb.on_ladder(k) for k in (19_970, 19_977, 19_995)}) == 1
    domain = nb.Domain((0.0, 0.0), (1.0, 1.0), (False, False), "float64")
    g = (np.arange(40) + 0.5) * 0.02
    lattice = np.stack(np.meshgrid(g + 0.1, g + 0.1), -1).reshape(-1, 2)
    x = jnp.asarray(nb.disordered(lattice, 0.02, domain))
    for layout in ("rows", "pairs"):
        ours = nb.CellListNeighbors(domain, 0.03, 0.005, layout=layout)
        b = ours.allocate(x)
        width, spill = ours._row_width(1600, b.cell_list_capacity, b.max_occupancy) if ours.rows \
            else (0, int(b.max_occupancy))
        assert spill > nb.LADDER_STEPS and nb.on_ladder(spill) == spill, (layout, spill)
        assert not bool(b.did_buffer_overflow)
        assert _pairs(b.idx, 1600) == _within(x, 0.035, domain)
        assert ours.fitted_pair_slots(b) == ours.pair_slots(b)  # the estimate rounds alike


@pytest.mark.parametrize("row_width", [None, 0.4])
def test_rates_from_rows_equal_rates_from_the_pair_list(row_width, monkeypatch):
    """forces.rates on the rows layout (with a spill list, most of it at 0.4 of the mean
    width) is the same sum as on (2, M) pairs (float64)."""
    import jaxsph
    from jaxsph import forces, simulate

    if row_width is not None:
        monkeypatch.setitem(nb.ROW_WIDTH, 2, row_width)

    case = jaxsph.load_case("lobovsky2014").with_overrides(d=0.03)
    raw = case.raw
    raw["time"]["precision"] = "float64"
    raw.setdefault("neighbors", {})["layout"] = "rows"  # h/d = 1 in 2-D would choose pairs
    s = simulate.setup(jaxsph.cases.case_from_dict(raw, path=case.path))
    assert s.builder.rows
    rng = np.random.default_rng(7)
    st = s.initial.replace(velocity=jnp.asarray(rng.normal(0.0, 0.3, s.initial.velocity.shape)))
    b = s.builder.allocate(st.position)
    pr = nb.pairs(b, s.builder)
    assert (int(np.sum(np.asarray(pr.spill) < st.capacity)) > 0) == (row_width is not None)
    rates = jax.jit(lambda st, pairs, p: forces.rates(st, pairs, p, s.model, 1e-4))
    by_rows, by_pairs = rates(st, pr, s.params), rates(st, b.idx, s.params)
    for r, p in zip(by_rows, by_pairs):
        np.testing.assert_allclose(np.asarray(r), np.asarray(p), rtol=1e-11, atol=1e-11 * float(jnp.max(jnp.abs(p))))


def test_layout_is_chosen_by_the_pairs_per_row_and_refused_when_unknown():
    # 2-D at h/d = 1 (cutoff 2 d, skin 0.1 h): ~7 pairs per row -> pairs; h/d = 1.5 or 3-D -> rows
    assert nb.choose_layout(2, 0.01, 0.02, 0.001) == "pairs"
    assert nb.choose_layout(2, 0.01, 0.03, 0.0015) == "rows"
    assert nb.choose_layout(3, 0.01, 0.02, 0.002) == "rows"
    domain = nb.Domain((0.0, 0.0), (1.0, 1.0), (False, False))
    with pytest.raises(ValueError, match="layout 'dense'"):
        nb.CellListNeighbors(domain, 0.04, 0.01, layout="dense")


@pytest.mark.parametrize("n, n_cells", [(24576, 1000), (24576, 958_737), (2**20, 2**30)])
def test_the_cell_order_is_the_stable_argsort(n, n_cells):
    """neighbors._cell_order by one sort of 32-bit keys (a small grid), by two (a long
    channel's ~10^6 cells at 24,576 slots: the keys need 35 bits) or by the argsort (keys of
    50 bits): the stable argsort of the cell ids every time, the sentinel cell n_cells last."""
    from jaxsph.neighbors import _cell_order

    rng = np.random.default_rng(2)
    cid = rng.integers(0, min(n_cells, 3000), n) * max(1, n_cells // 3000)  # many ties
    cid[rng.random(n) < 0.1] = n_cells  # free slots
    cid[:5] = [0, n_cells - 1, n_cells - 1, 0, n_cells]
    got = np.asarray(jax.jit(_cell_order, static_argnums=1)(jnp.asarray(cid, jnp.int32), n_cells))
    np.testing.assert_array_equal(got, np.argsort(cid, kind="stable"))


def test_kth_true_inverts_the_row_ranks():
    """neighbors._kth_true (the rows' gather of their k-th found candidate) is the inverse of
    row_ranks on random rows of several words, empty and full rows included."""
    from jaxsph.neighbors import _kth_true, _packed_rows, row_ranks

    rng = np.random.default_rng(1)
    ok = rng.random((60, 147)) < rng.random((60, 1))
    ok[3], ok[4] = False, True
    packed, before, count = _packed_rows(jnp.asarray(ok))
    np.testing.assert_array_equal(np.asarray(count), ok.sum(1))
    k = np.broadcast_to(np.arange(147), ok.shape)
    got = np.asarray(_kth_true(packed, before, jnp.asarray(k, jnp.int32)))
    ranks = np.asarray(row_ranks(jnp.asarray(ok)))
    for i in range(ok.shape[0]):
        cols = np.flatnonzero(ok[i])
        np.testing.assert_array_equal(got[i, :cols.size], cols)
        np.testing.assert_array_equal(ranks[i, cols], np.arange(cols.size))


@pytest.mark.parametrize("layout", ["rows", "pairs"])
def test_a_list_refitted_to_a_filling_buffer_holds_the_pairs_of_the_buffer_full(layout):
    """A coupled run's 3-D buffer fills while it runs: a list refitted when half its slots hold
    water must hold the pairs of all its slots holding water like that (here: the other half of
    the same reach, water one and six layers deep by turns, whose rows are uneven, so that the
    excess past the row width grows with the particles). Sized for the half alone (no
    ``filling``), the same list overflows once the rest arrives: that is what the test guards."""
    d = 0.02
    domain = nb.Domain((0.0, 0.0, 0.0), (1.2, 0.2, 0.2), (False, False, False), "float64")
    cells = np.array([(i, j, k) for i in range(48) for j in range(8) for k in range(1 + 5 * ((i // 4) % 2))], float)
    rng = np.random.default_rng(3)
    x = jnp.asarray((cells + 0.5) * d + [0.02, 0.02, 0.0] + rng.uniform(-0.2 * d, 0.2 * d, cells.shape))
    half, every = jnp.asarray(cells[:, 0] < 24), jnp.ones((len(x),), bool)
    deep = (np.stack(np.meshgrid(np.arange(28), np.arange(8), np.arange(6), indexing="ij"), -1).reshape(-1, 3)
            + 0.5) * d + [0.02, 0.02, 0.0]  # as many positions as slots: the reach full to six layers
    ours = nb.CellListNeighbors(domain, 2.0 * d, 0.2 * d, layout=layout)
    full = ours.allocate(x, active=half, sized_for=nb.disordered(deep, d, domain))
    fitted = ours.refit(full, x, half, remaining_steps=10**9)
    assert fitted is not None and ours.pair_slots(fitted) <= nb.REFIT_FRACTION * ours.pair_slots(full)
    filled = ours.rebuild(x, fitted, every)
    assert not bool(filled.did_buffer_overflow)
    assert _pairs(filled.idx, len(x)) == _within(x, 2.2 * d, domain)
    assert bool(ours.rebuild(x, ours.allocate(x, active=half), every).did_buffer_overflow)


@pytest.mark.parametrize("layout", ["rows", "pairs"])
def test_a_list_refitted_to_water_spread_thin_holds_its_pairs_in_fewer_slots(layout):
    """A 3-D list sized for a reach full of water (a block six layers deep, as a coupled run
    sizes its 3-D set) holding water that has spread into two layers: ``refit`` sizes one for
    the water as it is, with the same pairs (those within cutoff + skin) in fewer slots, its
    size as ``fitted_pair_slots`` estimated from the old list; it answers None where the
    saving would not pay for the compilations (few steps left) or is under a fifth (a list
    already fitted), and the refitted list's rates are the old list's to round-off."""
    from jaxsph import forces, walls as walls_mod

    d = 0.02
    domain = nb.Domain((0.0, 0.0, 0.0), (1.2, 0.2, 0.2), (False, False, False), "float64")
    grid = lambda nx, nz: ((np.stack(np.meshgrid(np.arange(nx), np.arange(8), np.arange(nz), indexing="ij"), -1)
                            .reshape(-1, 3) + 0.5) * d + [0.02, 0.02, 0.0])
    deep, thin = grid(16, 6), grid(48, 2)  # 768 positions each
    rng = np.random.default_rng(3)
    x = jnp.asarray(thin + rng.uniform(-0.2 * d, 0.2 * d, thin.shape))
    ours = nb.CellListNeighbors(domain, 2.0 * d, 0.2 * d, layout=layout)
    full = ours.allocate(x, sized_for=nb.disordered(deep, d, domain))
    assert ours.refit(full, x, remaining_steps=1) is None  # not worth two compilations
    estimate = ours.fitted_pair_slots(full)
    fitted = ours.refit(full, x, remaining_steps=10**9)
    assert fitted is not None and not bool(fitted.did_buffer_overflow)
    assert ours.pair_slots(fitted) == estimate <= nb.REFIT_FRACTION * ours.pair_slots(full)
    assert _pairs(fitted.idx, len(x)) == _pairs(full.idx, len(x)) == _within(x, 2.2 * d, domain)
    assert ours.refit(fitted, x, remaining_steps=10**9) is None  # fitted already: less than a fifth to gain
    # the same pair sums in other slots
    from jaxsph.state import ParticleState, Params

    n = len(x)
    st = ParticleState(position=x, velocity=jnp.asarray(rng.normal(0.0, 0.3, (n, 3))),
                       density=jnp.full((n,), 1000.0) + jnp.asarray(rng.normal(0.0, 1.0, n)),
                       mass=jnp.full((n,), 1000.0 * d**3), active=jnp.ones((n,), bool),
                       acceleration=jnp.zeros((n, 3)), density_rate=jnp.zeros((n,)))
    bed = walls_mod.make_walls([walls_mod.plane_wall((0.0, 0.0, 0.0), (0.0, 0.0, 1.0))], 3, jnp.float64)
    model = forces.Model(dim=3, d=d, rho0=1000.0, gamma=7.0, c_s=20.0, gravity=(0.0, 0.0, -9.81),
                         body_force=(0.0, 0.0, 0.0), walls=bed)
    params = Params(avis=0.01, bvis=0.001, h_over_d=1.0)
    rates = jax.jit(lambda pairs: forces.rates(st, pairs, params, model, 1e-4))
    for a, b in zip(rates(ours.pairs(fitted)), rates(ours.pairs(full))):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-12, atol=1e-12 * float(jnp.max(jnp.abs(b))))
