"""Poiseuille flow, momentum conservation, neighbour overflow, 3-D symmetry, derivatives."""
import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxsph
from jaxsph import cases, forces, neighbors, simulate, walls
from jaxsph.state import ParticleState, Params


def test_poiseuille_profile_within_5_percent():
    case = jaxsph.load_case("poiseuille")
    ds, state = jaxsph.run(case, return_state=True)
    z = np.asarray(state.position[:, 1])
    u = np.asarray(state.velocity[:, 0])
    f, nu = case.physics["body_force"][0], case.physics["nu_laminar"]
    L = case.domain["z"][1] - case.domain["z"][0]
    u_max = f * L**2 / (8 * nu)
    exact = f * z * (L - z) / (2 * nu)
    # measured 1.6 % of u_max (a wall continuum at rest instead of no-slip gave 7.8 %)
    assert np.max(np.abs(u - exact)) < 0.05 * u_max
    assert np.abs(np.asarray(state.velocity[:, 1])).max() < 0.01 * u_max


def _periodic_box_case(dim=2, n=12, precision="float64"):
    d = 0.01
    L = n * d
    raw = {
        "name": "periodic-box", "dimensions": dim,
        "particles": {"d": d, "jitter": 0.3, "seed": 3},
        "physics": {"gravity": 0.0, "sound_speed": 5.0, "avis": 0.01, "bvis": 0.0, "nu_laminar": 1e-4,
                    "side_walls": False},  # the 2-D side walls would take momentum out
        "time": {"t_end": 0.05, "output_interval": 0.01, "precision": precision},
        "domain": {"x": [0.0, L], "z": [0.0, L], "periodic_x": True, "walls": []},
        "fluid": [{"x": [0.0, L], "z": [0.0, L]}],
    }
    return cases.case_from_dict(raw)


def test_linear_momentum_conserved_to_round_off():
    # periodic along x, no walls: z is bounded only by the box, so keep the run
    # short and the velocities along x; the pair forces cancel pair by pair.
    case = _periodic_box_case()
    s = jaxsph.setup(case)
    rng = np.random.default_rng(0)
    v = rng.normal(scale=0.05, size=s.initial.velocity.shape)
    v[:, 1] *= 0.01
    s.initial = s.initial.replace(velocity=jnp.asarray(v))
    ds, state = jaxsph.run(case, setup_=s, return_state=True)
    m = np.asarray(state.mass)
    p0 = (m[:, None] * v).sum(0)
    p1 = (m[:, None] * np.asarray(state.velocity)).sum(0)
    scale = (m[:, None] * np.abs(v)).sum()
    assert np.all(np.abs(p1 - p0) < 1e-12 * scale * s.n_steps)
    assert float(ds.kinetic_energy[-1]) < float(ds.kinetic_energy[0])  # viscosity dissipates


@dataclasses.dataclass(frozen=True)
class _UndersizedFirst(neighbors.CellListNeighbors):
    """The default builder, but its first list has strip buffers 30 % too short: the
    list itself is complete, its first rebuild inside the first chunk overflows, and
    the driver must re-allocate and re-run the chunk."""

    def allocate(self, position, extra_capacity: int = 0, **kwargs):
        nbrs = super().allocate(position, extra_capacity, **kwargs)
        if extra_capacity:
            return nbrs
        cap = nbrs.cell_list_capacity  # the candidates per particle; a rows list's width after them stays
        return dataclasses.replace(nbrs, cell_list_capacity=(int(0.7 * cap[0]),) + tuple(cap[1:]))


def test_neighbour_overflow_gives_same_result():
    # a 2-D dam break to its splash onto the far wall (t = 0.5 s at d = 30 mm)
    case = jaxsph.load_case("lobovsky2014").with_overrides(d=0.03, t_end=0.5)
    raw = case.raw
    raw["time"]["precision"] = "float64"
    raw["time"]["output_interval"] = 0.05
    big = cases.case_from_dict({**raw, "neighbors": {"capacity_multiplier": 3.0, "skin": 0.05}})
    small = cases.case_from_dict({**raw, "neighbors": {"capacity_multiplier": 1.0, "skin": 0.05}})
    ds_big, st_big = jaxsph.run(big, return_state=True)
    undersized = simulate.setup(small, builder_factory=lambda dom, cutoff, skin: _UndersizedFirst(dom, cutoff, skin, 1.0))
    ds_small, st_small = jaxsph.run(small, setup_=undersized, return_state=True)
    assert ds_small.attrs["neighbor_reallocations"] >= 1
    assert ds_big.attrs["neighbor_reallocations"] == 0
    np.testing.assert_allclose(np.asarray(st_small.position), np.asarray(st_big.position), atol=1e-10)
    np.testing.assert_allclose(ds_small.depth.values, ds_big.depth.values, atol=1e-10)


@pytest.fixture(scope="module")
def dambreak_3d():
    case = jaxsph.load_case("dambreak-3d").with_overrides(d=0.012, t_end=0.15)  # 10 across; wave at gauges by ~0.1 s
    raw = case.raw
    raw["time"]["precision"] = "float64"
    case = cases.case_from_dict(raw)
    return case, *jaxsph.run(case, return_state=True)


def test_3d_dam_break_stays_symmetric(dambreak_3d):
    case, ds, state = dambreak_3d
    left = ds.gauge_depth.sel(gauge="g1_left").values
    right = ds.gauge_depth.sel(gauge="g1_right").values
    H = case.fluid[0]["z"][1]
    assert left.max() > 0.1 * H  # the wave reached the gauges
    # float64 round-off grows through the chaotic particle dynamics; 1e-6 H is far
    # below any physical asymmetry (a particle displaced by d changes depths by ~d/4).
    np.testing.assert_allclose(left, right, atol=1e-6 * H)
    x = np.asarray(state.position)
    mirrored = x * np.array([1.0, -1.0, 1.0])
    key = lambda p: np.lexsort((np.round(p[:, 1], 6), np.round(p[:, 2], 6), np.round(p[:, 0], 6)))
    # same particle set after mirroring y -> -y
    a = x[key(x)]
    b = mirrored[key(mirrored)]
    assert np.abs(a - b).max() < 1e-6 * H


def test_a_3d_dam_break_whose_list_is_refitted_to_its_collapsing_column_is_the_same_run(dambreak_3d, monkeypatch):
    """The column's list sized anew for the water as it collapses (every output where that
    saves a fifth of the pair slots: the compilation cost set to 0, as a run this short would
    never pay it) lists the same pairs in other slots: the run is the default run's to the
    round-off of another summation order. Measured: one refit (which then overflowed and was
    re-allocated, as the water piled up at the far wall), positions within 2.6e-15 m after the
    510 steps in float64. Bound 1e-9 H: room for that round-off to grow through the chaotic
    dynamics (test_3d_dam_break_stays_symmetric allows 1e-6 H for the mirror's), far below what
    a pair missing for one step would do."""
    case, ds, state = dambreak_3d
    monkeypatch.setattr(jaxsph.neighbors, "REFIT_PAIR_SLOT_STEPS", 0.0)
    ds_r, state_r = jaxsph.run(case, return_state=True)
    assert ds.attrs["list_refits"] == 0 and ds_r.attrs["list_refits"] >= 1
    assert ds_r.attrs["neighbor_reallocations"] >= ds_r.attrs["refit_overflows"]
    H = case.fluid[0]["z"][1]
    np.testing.assert_allclose(np.asarray(state_r.position), np.asarray(state.position), atol=1e-9 * H)
    np.testing.assert_allclose(ds_r.gauge_depth.values, ds.gauge_depth.values, atol=1e-9 * H)


def _pair_state(v_scale, coincident=False):
    d = 0.01
    x = np.array([[0.0, 0.05], [0.6 * d, 0.05], [0.3 * d, 0.055]])
    if coincident:
        x[1] = x[0]
    n = len(x)
    return ParticleState(position=jnp.asarray(x), velocity=jnp.full((n, 2), v_scale),
                         density=jnp.full((n,), 1001.0), mass=jnp.full((n,), 0.1),
                         active=jnp.ones(n, bool), acceleration=jnp.zeros((n, 2)),
                         density_rate=jnp.zeros(n))


@pytest.mark.parametrize("coincident", [False, True])
def test_derivatives_finite_at_zero_velocity_and_coincident_particles(coincident):
    d = 0.01
    model = forces.Model(dim=2, d=d, rho0=1000.0, gamma=7.0, c_s=10.0, gravity=(0.0, -9.81),
                         body_force=(0.0, 0.0),
                         walls=walls.make_walls([walls.plane_wall([0, 0], [0, 1])], 2, jnp.float64),
                         side_walls=True)
    pairs = jnp.array([[0, 0, 1], [1, 2, 2]])
    state = _pair_state(0.0, coincident)

    def loss(avis, bvis, hd, vel):
        p = Params(avis=avis, bvis=bvis, h_over_d=hd)
        a, dr, _ = forces.rates(state.replace(velocity=vel), pairs, p, model, 1e-4)
        return jnp.sum(a**2) + jnp.sum(dr**2)

    grads = jax.jit(jax.grad(loss, argnums=(0, 1, 2, 3)))(0.01, 0.001, 1.2, state.velocity)
    for g in jax.tree_util.tree_leaves(grads):
        assert np.all(np.isfinite(np.asarray(g)))


def test_a_one_layer_film_spreads_over_the_bed_without_crossing_it():
    """A puddle three particles deep collapses into a film thinner than d (docs/physics.md,
    walls, "Contact"): its particles have p ~ 0, the continuum's push (~ max(p, 0)) cannot
    hold them, and without the contact condition they settled to 0.079 d by 0.3 s (and, in
    expansion-coupled, through the bed). With it: never closer than l_c = 0.1 d, no tension
    at contact, a spreading front slower than the shallow-water bound 2 sqrt(g H) t, and
    no energy gained (the contact is inelastic, the walls have friction)."""
    d, H, t_end = 0.01, 0.03, 0.3
    raw = {"name": "film", "description": "a puddle spreading into a film", "source": "test",
           "dimensions": 3, "particles": {"d": d}, "physics": {"bvis": 0.001},
           "time": {"t_end": t_end, "output_interval": 0.02},
           "domain": {"x": [-0.25, 0.25], "y": [-0.25, 0.25], "z": [0.0, 0.1],
                      "walls": ["x_lower", "x_upper", "y_lower", "y_upper", "z_lower"]},
           "fluid": [{"x": [-0.04, 0.04], "y": [-0.04, 0.04], "z": [0.0, H]}],
           "output": {"profile_x": [-0.25, 0.25], "profile_points": 51, "snapshots": True}}
    ds = jaxsph.run(cases.case_from_dict(raw))
    pos = ds.particle_position.values
    z = pos[..., 2]
    l_c = walls.CONTACT_FRACTION * d
    assert z.min() >= l_c * (1 - 1e-4)  # float32 positions of ~0.05 m: round-off 4e-9 m
    contact = z < 1.5 * l_c
    assert contact[-1].sum() > 10  # the film reached the bed
    assert np.all(ds.particle_density.values[contact] >= ds.attrs["rho0_kg_m3"])
    r = np.hypot(pos[-1, :, 0], pos[-1, :, 1]).max()
    r0 = np.hypot(pos[0, :, 0], pos[0, :, 1]).max()
    assert r0 + 0.1 < r < r0 + 2 * math.sqrt(9.81 * H) * t_end
    energy = ds.kinetic_energy.values + ds.potential_energy.values
    assert energy[-1] < energy[0]
