"""Two-way coupling (``[coupling] direction = "two-way"``): water crosses the 2-D/3-D
interface x_c and the return x_r in both directions, particle by particle, with the
width-integrated mass exact; deep water draining upstream runs back upstream through x_c
as in the full 3-D run; a pool across x_c stays still (the reflected bore:
test_reflected_bore.py)."""
import warnings

import jax
import numpy as np
import pytest

import jaxsph
from jaxsph import collapse, coupled, coupling
from helpers import particle_set, three_models

D, B, RHO0 = 0.02, 0.1, 1000.0


def _interface(x, side, **kw):
    args = dict(x=x, width=B, d=D, rho0=RHO0, window=0.05, cutoff=2 * D, max_depth=0.06, slope=0.0, bed_x0=0.0,
                split=0.5, upstream_width=B, x_end=3.0, side=side)
    args.update(kw)
    return collapse.make_return(**args)


def test_3d_water_gone_back_upstream_of_x_c_becomes_2d_particles_exactly():
    """At a two-way x_c (side -1) 3-D water upstream of x_c leaves the 3-D set into its
    layer's transit; a full transit is a 2-D particle at its centre of mass
    with its mean velocity, the rest a nursery whose n images carry it in the 3-D set
    (mass per width times the row spacing), and the width-integrated mass is unchanged."""
    back = _interface(1.0, -1)
    iface = coupling.Interface(x=1.0, width=B, rows=5, window=0.05, buffer=4, two_way=True)
    assert back.rows == iface.rows
    m3 = RHO0 * D * D * back.spacing
    y = (np.arange(5) - 2) * back.spacing
    # six 3-D particles in the bottom layer upstream of x_c, one at 2 d above; one
    # downstream of x_c stays 3-D
    pos3 = [[0.985, yk, 0.01] for yk in y] + [[0.983, 0.0, 0.01], [0.987, 0.0, 0.05], [1.005, 0.0, 0.03]]
    three = particle_set(pos3, m3, cap=8 + 300, velocity=[-0.4, 0.1, 0.02])
    two = particle_set(np.zeros((0, 2)), 0.0, cap=40)
    cs = collapse.attach(coupling.init_state(two, three, iface), back)
    before = sum(coupling.width_integrated_mass(cs, iface))
    cs, ch = jax.jit(lambda c: collapse.exchange(c, back, h=D, dt=1e-4))(cs)
    started, entered = ch.started, ch.entered
    assert bool(started) and not bool(entered)
    phase = np.asarray(cs.phase)
    made = np.flatnonzero((phase == coupling.PLAIN) & np.asarray(cs.two.active))
    assert made.size == 1
    np.testing.assert_allclose(np.asarray(cs.two.mass)[made[0]], RHO0 * D * D, rtol=1e-6)
    np.testing.assert_allclose(np.asarray(cs.two.position)[made[0]], [(5 * 0.985 + 0.983) / 6, 0.01], atol=1e-7)
    np.testing.assert_allclose(np.asarray(cs.two.velocity)[made[0]], [-0.4, 0.02], rtol=1e-6)
    rs = cs.back
    transit = np.asarray(rs.transit)
    np.testing.assert_allclose(transit[[0, 2]], [m3, m3], rtol=1e-5)
    assert np.all(transit[[1, 3]] == 0)
    assert np.asarray(cs.three.active)[7] and not np.asarray(cs.three.active)[:7].any()
    # the nurseries' images: n per layer across the width, mass per width x s, images
    nursery, img = np.asarray(rs.nursery), np.asarray(rs.node3).reshape(back.layers, back.rows)
    m_n = np.asarray(cs.two.mass)[nursery]
    np.testing.assert_allclose(m_n[[0, 2]], m3 / B, rtol=1e-5)
    np.testing.assert_allclose(np.asarray(cs.three.mass)[img], np.repeat(m_n[:, None], 5, 1) * back.spacing,
                               rtol=1e-6)
    np.testing.assert_allclose(np.asarray(cs.three.position)[img[2], 1], y, atol=1e-9)
    np.testing.assert_allclose(np.asarray(cs.three.position)[img[2], ::2],
                               np.repeat(np.asarray(cs.two.position)[nursery[2]][None], 5, 0), atol=1e-9)
    assert np.asarray(cs.image)[img].all()
    assert sum(coupling.width_integrated_mass(cs, iface)) == pytest.approx(before, rel=1e-6)
    assert float(rs.returned) == pytest.approx(7 * m3, rel=1e-6)


def test_a_nursery_whose_water_moves_on_becomes_a_lighter_2d_particle():
    """Sparse water (one 3-D particle, a fifth of a 2-D particle) that crosses x_c upstream
    is not held at the edge of its nursery's cell with a velocity it no longer has: the
    nursery moves with it, and once it is more than d upstream of x_c it becomes a 2-D
    particle of the mass it holds, where it stands, with its velocity; the layer's next
    nursery is empty and the width-integrated mass unchanged."""
    back = _interface(1.0, -1)
    iface = coupling.Interface(x=1.0, width=B, rows=5, window=0.05, buffer=4, two_way=True)
    m3 = RHO0 * D * D * back.spacing
    three = particle_set([[0.995, 0.0, 0.05]], m3, cap=300, velocity=[-0.4, 0.0, 0.0])
    two = particle_set(np.zeros((0, 2)), 0.0, cap=40)
    cs = collapse.attach(coupling.init_state(two, three, iface), back)
    before = sum(coupling.width_integrated_mass(cs, iface))
    step = jax.jit(lambda c: collapse.exchange(c, back, h=D, dt=0.01))
    layer = 2  # z = 0.05 m: the third layer above the bed
    xs = []
    for _ in range(5):  # 0.995 m, then 4 mm upstream per call: out of the cell [0.98, 1.0] at the fifth
        nursery = int(cs.back.nursery[layer])
        cs, _ = step(cs)
        xs.append(float(cs.two.position[nursery, 0]))
    np.testing.assert_allclose(xs, [0.995, 0.991, 0.987, 0.983, 0.979], atol=1e-6)
    phase, mass = np.asarray(cs.phase), np.asarray(cs.two.mass)
    made = np.flatnonzero((phase == coupling.PLAIN) & np.asarray(cs.two.active))
    assert made.tolist() == [nursery]
    np.testing.assert_allclose(mass[nursery], m3 / B, rtol=1e-6)
    np.testing.assert_allclose(np.asarray(cs.two.position)[nursery], [0.979, 0.05], atol=1e-6)
    np.testing.assert_allclose(np.asarray(cs.two.velocity)[nursery], [-0.4, 0.0], atol=1e-6)
    assert float(cs.back.transit[layer]) == 0.0 and mass[int(cs.back.nursery[layer])] == 0.0
    assert sum(coupling.width_integrated_mass(cs, iface)) == pytest.approx(before, rel=1e-6)


def test_2d_water_gone_back_upstream_of_x_r_becomes_3d_particles_exactly():
    """At a two-way return x_r a 2-D particle of the downstream reach more than d/2
    upstream of x_r becomes n 3-D particles where it stands, on the rows across the
    width, with its velocity (u, 0, w), density and rates, mass m s each; its slot is
    freed. Particles of the upstream 2-D reach (x < split) and those within d/2 of x_r
    stay."""
    ret = _interface(1.0, 1, two_way=True)
    iface = coupling.Interface(x=0.2, width=B, rows=5, window=0.05, buffer=4)
    two = particle_set([[0.985, 0.01], [0.97, 0.03], [0.995, 0.01], [0.4, 0.01]], RHO0 * D * D, cap=60,
                       velocity=[-0.3, 0.05])
    two = two.replace(acceleration=two.acceleration.at[:].set(np.array([0.5, -0.2])))
    three = particle_set(np.zeros((0, 3)), 0.0, cap=400)
    cs = collapse.attach(coupling.init_state(two, three, iface), ret)
    before = sum(coupling.width_integrated_mass(cs, iface, ret))
    cs, ch = jax.jit(lambda c: collapse.exchange(c, ret, h=D, dt=0.0))(cs)
    started, entered = ch.started, ch.entered
    assert bool(entered) and not bool(started)
    a2 = np.asarray(cs.two.active)
    assert not a2[0] and not a2[1] and a2[2] and a2[3]
    real3 = np.asarray(cs.three.active) & ~np.asarray(cs.image)
    assert real3.sum() == 10
    p3, v3 = np.asarray(cs.three.position)[real3], np.asarray(cs.three.velocity)[real3]
    np.testing.assert_allclose(np.asarray(cs.three.mass)[real3], RHO0 * D * D * ret.spacing, rtol=1e-6)
    np.testing.assert_allclose(np.sort(p3[:, 0]), [0.97] * 5 + [0.985] * 5, atol=1e-7)
    np.testing.assert_allclose(np.sort(p3[p3[:, 0] > 0.98, 1]), ret.y_rows, atol=1e-7)
    np.testing.assert_allclose(v3, [[-0.3, 0.0, 0.05]] * 10, rtol=1e-6)
    np.testing.assert_allclose(np.asarray(cs.three.acceleration)[real3], [[0.5, 0.0, -0.2]] * 10, rtol=1e-6)
    assert sum(coupling.width_integrated_mass(cs, iface, ret)) == pytest.approx(before, rel=1e-6)
    assert float(cs.ret.entered) == pytest.approx(2 * RHO0 * D * D * B, rel=1e-6)
    assert int(cs.ret.backflow) == 0 and not bool(cs.short)


SURGE = "data/cases/surge-upstream-coupled.toml"


@pytest.fixture(scope="module")
def surge_runs():
    return three_models(SURGE)


def test_water_running_back_upstream_crosses_the_interface_with_the_mass_exact(surge_runs):
    """The deep water below the gate drains upstream through x_c: a fifth of the 3-D set's
    water crosses back into the 2-D set (measured 21 % by 0.8 s), none is stranded
    upstream of x_c in the 3-D set, and the width-integrated mass is exact: the 3-D set
    loses what crossed upstream less what crossed downstream (float32 sums of ~1e3
    particles: round-off ~1e-7)."""
    case, ds, _, _ = surge_runs
    m0 = float(ds.total_mass[0])
    np.testing.assert_allclose(ds.total_mass.values + ds.outflow_mass.values, m0, rtol=1e-6)
    up, down = ds.interface_mass_upstream.values, ds.interface_mass.values
    assert up[-1] > 0.15 * float(ds.mass_3d[0])
    np.testing.assert_allclose(float(ds.mass_3d[0]) - ds.mass_3d.values, up - down, atol=1e-6 * m0)
    assert int(ds.backflow_particles[-1]) == 0
    assert ds.attrs["coupling_direction"] == "two-way"
    assert np.all(ds.interface_velocity.values[ds.time.values >= 0.3] < 0)  # flowing upstream at x_c


def test_the_surge_through_the_interface_is_the_2d_model_upstream_and_the_3d_model_downstream(surge_runs):
    """The coupled run is the width-averaged model upstream of x_c and the 3-D model
    downstream: at every output its axis depth equals the 2-D run's upstream of x_c - 1.5 d
    and the full 3-D run's downstream of x_c + 1.5 d within d (the issue's bound; measured
    0.73 d and 0.20 d at d = 0.02 m), and the change of depth across x_c (x_c -+ 1.5 d) the
    full run's own within d. The width-averaged model itself differs from the full 3-D one
    by up to 1.16 d at the bore running upstream, which is why the reach upstream is judged
    against it. The water that went upstream through x_c (the depth-integrated gain
    upstream of x_c) is at least 0.8 of what the 2-D run passes: the two width-averaged
    runs may differ by as much as the 2-D run differs from the full 3-D one (0.80 of its
    gain; measured 0.93)."""
    case, ds, full, flat = surge_runs
    d, x_c = case.d, ds.attrs["interface_x_m"]
    x = ds.x.values
    up, down = x < x_c - 1.5 * d, x > x_c + 1.5 * d
    change = lambda dep: np.interp(x_c + 1.5 * d, x, dep) - np.interp(x_c - 1.5 * d, x, dep)
    for k in range(ds.sizes["time"]):
        c = ds.depth.values[k]
        assert np.max(np.abs(c - flat.depth.values[k])[up]) < d, float(ds.time[k])
        assert np.max(np.abs(c - full.depth.values[k])[down]) < d, float(ds.time[k])
        assert abs(change(c) - change(full.depth.values[k])) < d, float(ds.time[k])
    dx = x[1] - x[0]
    gain = lambda dep: (np.sum(dep[-1][x < x_c]) - np.sum(dep[0][x < x_c])) * dx
    g_c, g_2, g_3 = gain(ds.depth.values), gain(flat.depth.values), gain(full.depth.values)
    assert g_2 < g_3 and g_c > 0.8 * g_2, (g_c, g_2, g_3)


def test_a_pool_across_a_two_way_interface_stays_still():
    """Still water both sides of the gate and through a two-way interface, closed ends:
    no particle of still water moves d/2 (it would have left its lattice cell), nothing
    crosses the interface either way, no warning (two-way)."""
    raw = jaxsph.load_case(SURGE).raw
    raw.pop("domain", None)
    raw["channel"].update(width=[[-0.6, 0.1], [0.6, 0.1]], x_gate=0.0, reservoir_depth=3 * D, tailwater_depth=3 * D)
    raw["coupling"]["x_interface"] = 0.35
    raw["time"].update(t_end=0.3, output_interval=0.1)
    case = jaxsph.cases.case_from_dict(raw)
    cs_ = coupled.setup_coupled(case)
    assert cs_.iface.x == pytest.approx(0.36)  # on a lattice column boundary
    x0 = np.asarray(cs_.two.initial.position)
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        ds, state = coupled.run_coupled(case, setup_=cs_, return_state=True)
    np.testing.assert_allclose(ds.total_mass.values + ds.outflow_mass.values, float(ds.total_mass[0]), rtol=1e-6)
    assert float(ds.interface_mass[-1]) == 0.0 and float(ds.interface_mass_upstream[-1]) == 0.0
    kept = np.asarray(state.two.active) & np.isin(np.asarray(state.phase), [coupling.PLAIN, coupling.IMAGED])
    moved = np.linalg.norm(np.asarray(state.two.position) - x0, axis=1)[kept]
    assert kept.sum() > 0 and moved.max() < 0.5 * D, float(moved.max())
    np.testing.assert_allclose(ds.depth.values[-1][ds.depth.values[0] > 0], 3 * D, atol=D)
