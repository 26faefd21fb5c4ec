"""The chain 2-D -> 3-D -> 2-D (jaxsph.collapse): the 3-D -> 2-D return's exact mass
hand-over, its nodes on a uniform flow, and a dam break through both interfaces of a
straight channel against the full 3-D run of the same channel."""
import warnings

import jax
import numpy as np
import pytest

import jaxsph
from jaxsph import collapse, coupled, coupling
from helpers import assert_interface_matches_full_3d, particle_set

CASE = "data/cases/straight-chain.toml"
D, B, RHO0 = 0.02, 0.1, 1000.0


def _return(**kw):
    args = dict(x=1.0, width=B, d=D, rho0=RHO0, window=0.05, cutoff=2 * D, max_depth=0.06, slope=0.0, bed_x0=0.0,
                split=0.5, upstream_width=B, x_end=3.0)
    args.update(kw)
    return collapse.make_return(**args)


def _state(two, three, ret):
    iface = coupling.Interface(x=0.2, width=B, rows=5, window=0.05, buffer=4)
    return collapse.attach(coupling.init_state(two, three, iface), ret), iface


def test_return_hands_over_the_width_integrated_mass_exactly():
    ret = _return()
    assert ret.rows == 5 and ret.particle_mass == pytest.approx(RHO0 * D * D * B)
    m3 = RHO0 * D * D * ret.spacing  # a 3-D lattice particle: 1/5 of a 2-D one across b
    # six 3-D particles just past x_r in the bottom layer, one across the width at 2 d above
    y = (np.arange(5) - 2) * ret.spacing
    pos3 = [[1.001, yk, 0.01] for yk in y] + [[1.003, 0.0, 0.01], [1.002, 0.0, 0.05]]
    three = particle_set(pos3, m3, cap=7 + 300, velocity=[0.8, 0.1, -0.05])
    two = particle_set(np.zeros((0, 2)), 0.0, cap=40)
    cs, iface = _state(two, three, ret)
    before = sum(coupling.width_integrated_mass(cs, iface, ret))
    cs, ch = jax.jit(lambda c: collapse.exchange(c, ret, h=D, dt=1e-4))(cs)
    started = ch.started
    assert bool(started)  # layer 0 held 6/5 of a 2-D particle: one made, a new nursery
    phase = np.asarray(cs.phase)
    made = np.flatnonzero((phase == coupling.PLAIN) & np.asarray(cs.two.active))
    assert made.size == 1
    p = np.asarray(cs.two.position)[made[0]]
    np.testing.assert_allclose(np.asarray(cs.two.mass)[made[0]], RHO0 * D * D, rtol=1e-6)
    # at the centre of mass of what crossed, with its mean velocity
    np.testing.assert_allclose(p, [(5 * 1.001 + 1.003) / 6, 0.01], atol=1e-7)
    np.testing.assert_allclose(np.asarray(cs.two.velocity)[made[0]], [0.8, -0.05], rtol=1e-6)
    # the rest is in transit: 1/5 of a 2-D particle in layer 0, 1/5 in layer 2
    transit = np.asarray(cs.ret.transit)
    np.testing.assert_allclose(transit[[0, 2]], [m3, m3], rtol=1e-5)
    assert np.all(transit[[1, 3]] == 0)
    nursery = np.asarray(cs.ret.nursery)
    np.testing.assert_allclose(np.asarray(cs.two.mass)[nursery[[0, 2]]], m3 / B, rtol=1e-5)
    assert not np.asarray(cs.three.active)[:7].any() and np.all(np.asarray(cs.three.mass)[:7] == 0)
    m2d, m3d, out = coupling.width_integrated_mass(cs, iface, ret)
    assert m3d == 0 and out == 0
    assert m2d == pytest.approx(before, rel=1e-6)
    assert float(cs.ret.returned) == pytest.approx(7 * m3, rel=1e-6)


def test_return_nodes_carry_the_other_sets_uniform_flow():
    """A uniform layer 3 d deep, 3-D upstream of x_r and 2-D downstream: the ghost nodes
    get its width average and the image nodes its 2-D values, and the nodes below the
    surface the lattice mass. With h = d the 1-D cubic spline sums to 1/d on a lattice
    of spacing d (a partition of unity), so the kernel-sum depth is exact: 3 d."""
    ret = _return(x=1.0)
    s = ret.spacing
    cols = np.arange(-12, 0) + 0.5
    xs, ys, zs = np.meshgrid(1.0 + cols * D, (np.arange(5) - 2) * s, (np.arange(3) + 0.5) * D, indexing="ij")
    pos3 = np.stack([xs.ravel(), ys.ravel(), zs.ravel()], -1)
    three = particle_set(pos3, RHO0 * D * D * s, cap=len(pos3) + 400, velocity=[0.6, 0.0, 0.02], density=1003.0)
    xs2, zs2 = np.meshgrid(1.0 + (np.arange(12) + 0.5) * D, (np.arange(3) + 0.5) * D, indexing="ij")
    pos2 = np.stack([xs2.ravel(), zs2.ravel()], -1)
    two = particle_set(pos2, RHO0 * D * D, cap=len(pos2) + 100, velocity=[0.6, 0.02], density=1003.0)
    cs, _ = _state(two, three, ret)
    rs = cs.ret
    layer = np.tile(np.arange(ret.layers), ret.columns)
    wet = layer < 3
    # each side's nodes near x_r see the other side's nodes (the kernel reaches across):
    # the exact nodes are a fixed point (from massless ones, passes converge to it)
    m_g, m_i = np.where(wet, RHO0 * D * D, 0.0), np.repeat(np.where(wet, RHO0 * D * D * s, 0.0), ret.rows)
    two, three = cs.two, cs.three
    cs = cs.replace(two=two.replace(mass=two.mass.at[rs.node2].set(m_g), density=two.density.at[rs.node2].set(1003.0),
                                    velocity=two.velocity.at[rs.node2].set(np.array([0.6, 0.02]))),
                    three=three.replace(mass=three.mass.at[rs.node3].set(m_i),
                                        density=three.density.at[rs.node3].set(1003.0),
                                        velocity=three.velocity.at[rs.node3].set(np.array([0.6, 0.0, 0.02]))))
    cs, _ = jax.jit(lambda c: collapse.exchange(c, ret, h=D, dt=0.0))(cs)
    g = np.asarray(rs.node2)
    np.testing.assert_allclose(np.asarray(cs.two.mass)[g], np.where(wet, RHO0 * D * D, 0.0), rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(np.asarray(cs.two.velocity)[g][wet], [[0.6, 0.02]] * wet.sum(), rtol=1e-6)
    np.testing.assert_allclose(np.asarray(cs.two.density)[g][wet], 1003.0, rtol=1e-6)
    np.testing.assert_allclose(np.asarray(cs.two.position)[g], ret.node_xz2, atol=1e-12)
    i3 = np.asarray(rs.node3)
    wet3 = np.repeat(wet, ret.rows)
    np.testing.assert_allclose(np.asarray(cs.three.mass)[i3], np.where(wet3, RHO0 * D * D * s, 0.0), rtol=1e-6,
                               atol=1e-9)
    np.testing.assert_allclose(np.asarray(cs.three.velocity)[i3][wet3], [[0.6, 0.0, 0.02]] * wet3.sum(), rtol=1e-6)
    assert np.asarray(cs.image)[i3].all()  # not integrated, not counted
    assert not bool(rs.overflow) and int(rs.backflow) == 0


@pytest.fixture(scope="module")
def chain_runs():
    case = jaxsph.load_case(CASE)
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)  # supercritical at both interfaces: no warning
        ds, state = coupled.run_coupled(case, return_state=True)
    full = jaxsph.run(case.with_overrides(dimensions=3))
    return case, ds, state, full


def test_chain_conserves_mass_and_returns_what_crossed(chain_runs):
    case, ds, state, _ = chain_runs
    m0 = float(ds.total_mass[0])
    np.testing.assert_allclose(ds.total_mass.values + ds.outflow_mass.values, m0, rtol=1e-6)
    assert float(ds.return_mass[-1]) > 5 * float(coupled.setup_coupled(case).ret.particle_mass)
    # what entered the 3-D set and is no longer in it came out downstream (float32 sums)
    np.testing.assert_allclose(ds.interface_mass.values - ds.mass_3d.values, ds.return_mass.values,
                               atol=1e-6 * m0)
    cs_ = coupled.setup_coupled(case)
    assert sum(coupling.width_integrated_mass(state, cs_.iface, cs_.ret)) == pytest.approx(m0, rel=1e-6)
    assert ds.attrs["model"] == "coupled 2-D/3-D/2-D" and ds.attrs["return_x_m"] == 0.5


def test_chain_depth_continuous_at_the_return_and_equal_to_full_3d(chain_runs):
    """As for the 2-D -> 3-D interface (test_coupling): the change of axis depth across
    x_r (x_r -+ 1.5 d) equals the full 3-D run's own change there within d once the
    front is 5 d past x_r (measured: at most 0.46 d), and the axis depth equals the
    full 3-D run's within d wherever either is wet (measured 0.95 d, at 0.65 s just
    below x_r: the 2-D reach upstream brings the water later, as in test_coupling; the
    return adds no step)."""
    case, ds, _, full = chain_runs
    assert_interface_matches_full_3d(ds, full, ds.attrs["return_x_m"], case.d, min_passed=4)


def test_chain_makes_no_overlapping_particles(chain_runs):
    """A 2-D particle made at x_r is never closer than 0.5 d to another whole one within
    the node band (measured: 0.63 d at the closest, 0.65 s). (The 2-D -> 3-D side is
    tested in test_coupling. Here, with x_c = 0.2 m in the thin tail of the wave, an
    image came within 0.40 d of a 3-D particle at 0.65 s: images appear where no 3-D
    particle is, then follow the 2-D model, whose water is up to 0.8 d shallower there
    than the 3-D model's; that approach is the two models' difference, not a
    placement.)"""
    case, ds, _, _ = chain_runs
    s = ds.return_min_spacing.values
    seen = np.isfinite(s)
    assert seen.sum() >= 3
    assert np.all(s[seen] > 0.5 * case.d)
    assert int(ds.return_backflow_particles[-1]) == 0
    assert np.all(ds.return_froude.values[ds.return_depth.values > case.d] > 1.0)


def test_chain_setup_errors_name_the_field():
    raw = jaxsph.load_case(CASE).raw
    raw["coupling"]["x_return"] = 0.3
    with pytest.raises(jaxsph.CaseError, match=r"coupling.x_return = 0.3 m: accepted \[0.44"):
        jaxsph.cases.case_from_dict(raw)
    raw["coupling"] = {"x_return": 0.8}
    with pytest.raises(jaxsph.CaseError, match="x_return needs coupling.x_interface"):
        jaxsph.cases.case_from_dict(raw)
    raw = jaxsph.load_case(CASE).raw
    raw["channel"]["width"] = [[-0.6, 0.1], [0.9, 0.1], [0.9, 0.2], [1.6, 0.2]]
    with pytest.raises(jaxsph.CaseError, match="x_return = 0.5 m: the width must be constant"):
        coupled.setup_coupled(jaxsph.cases.case_from_dict(raw))
