"""Channels: validation, the initial layout against the paper's
particle counts, and the open outflow's mass accounting."""
import numpy as np
import pytest

import jaxsph
from jaxsph import cases, simulate, wall_blocks
from jaxsph.cases import CaseError


def _fill_count(name, dim, d=None, x_min=None, x_max=None):
    case = cases.load_case(name)
    chan = case.channel_geometry
    ph = case.physics
    pos, _ = chan.fill(dim, d or case.d, rho0=ph["rho0"], c_s=20.0, gamma=ph["gamma"], g=ph["gravity"])
    keep = np.ones(len(pos), bool)
    if x_min is not None:
        keep &= pos[:, 0] >= x_min
    if x_max is not None:
        keep &= pos[:, 0] < x_max
    return int(keep.sum())


@pytest.mark.parametrize("name, dim, d, x_min, x_max, table2", [
    ("rajar-case1", 2, 0.039, None, None, 8350),
    ("rajar-case1", 3, 0.039, None, None, 83663),
    ("rajar-case1", 2, 0.02, None, None, 33403),
    ("rajar-case1", 3, 0.02, None, None, 668487),
    ("rajar-case2", 2, None, None, 32.0, 9252),     # coupled model: 2-D upstream of the expansion
    ("rajar-case2", 3, None, 32.0, None, 46326),    # ... and 3-D below it
    ("rajar-case2", 3, None, None, None, 129710),   # full 3-D
    ("rajar-case3", 2, None, None, None, 10968),
])
def test_rajar_counts_match_table_2(name, dim, d, x_min, x_max, table2):
    """The reconstructed layout (data/rajar/README.md) reproduces Table 2's particle counts
    at t = 0 within the issue's 5 % (channel B's other counts are inconsistent, see README)."""
    n = _fill_count(name, dim, d, x_min, x_max)
    assert abs(n / table2 - 1) < 0.05, (n, table2)


def _raw(**channel):
    return {"name": "c", "dimensions": 2, "particles": {"d": 0.02},
            "time": {"t_end": 0.1, "output_interval": 0.05},
            "channel": {"width": [[-0.5, 0.4], [1.0, 0.4]], "x_gate": 0.0, "reservoir_depth": 0.2, **channel}}


@pytest.mark.parametrize("channel, message", [
    ({"width": [[0.0, 0.4], [-1.0, 0.4]]}, "upstream of the point before it"),
    ({"width": [[0.0, 0.4], [1.0, -0.1]]}, "must be > 0"),
    ({"width": [[0.0, 0.4], [0.5, 0.4], [0.5, 0.8], [0.5, 1.0], [1.0, 1.0]]}, "three times"),
    ({"x_gate": 2.0}, "lies outside the channel"),
    ({"x_gate": None}, "x_gate is required"),
    ({"reservoir_depth": 0.01}, "below one particle"),
    ({"outflow_x": 0.5}, "downstream is not"),
    ({"slope": 0.5}, "channel.slope = 0.5 is out of range"),
])
def test_channel_errors_name_the_field(channel, message):
    raw = _raw(**channel)
    raw["channel"] = {k: v for k, v in raw["channel"].items() if v is not None}
    with pytest.raises(CaseError, match=message):
        cases.case_from_dict(raw)


def test_channel_refuses_fluid_blocks_and_3d_tapers_at_its_ends():
    raw = _raw()
    raw["fluid"] = [{"x": [0.0, 0.2], "z": [0.0, 0.2]}]
    with pytest.raises(CaseError, match="remove the \\[\\[fluid\\]\\] blocks"):
        cases.case_from_dict(raw)
    taper = _raw()
    taper["channel"]["width"] = [[-0.5, 0.4], [0.5, 0.4], [1.0, 0.6]]
    with pytest.raises(CaseError, match="the width tapers from 0.4 m at x = 0.5 m to 0.6 m at x = 1.0 m, up to the "
                                        "end of the channel .* in 3-D a taper lies between reaches of constant width"):
        cases.case_from_dict(taper).with_overrides(dimensions=3)
    # a taper between reaches of constant width: blocks whose side faces are at an angle to x
    taper["channel"]["width"] = [[-0.5, 0.4], [0.5, 0.4], [0.8, 0.6], [1.0, 0.6]]
    t3 = cases.case_from_dict(taper).with_overrides(dimensions=3)
    faces = [b.face[0] for b in t3.channel_geometry.blocks()]
    assert len(faces) == 4 and sum(abs(n[0]) > 0.1 for n in faces) == 2  # the tapered reach's, both sides
    # sudden steps are walls in 3-D: channel A's expansion gives a solid block per side
    a3 = cases.load_case("rajar-case1").with_overrides(dimensions=3)
    assert len(a3.channel_geometry.blocks()) == 2
    three = cases.case_from_dict(_raw()).with_overrides(dimensions=3)  # constant width: side walls are planes
    assert three.domain["y"] == [-0.2, 0.2]


def test_initial_layout_level_surface_on_the_sloping_bed():
    case = cases.case_from_dict(_raw(slope=0.05, tailwater_depth=0.04))
    chan = case.channel_geometry
    d = case.d
    s = simulate.setup(case)
    x, z = np.asarray(s.initial.position, float).T
    eps = 1e-6  # m: float32 positions
    bed = chan.bed(x)
    assert np.all(z - bed >= 0.5 * d - eps)  # no particle closer than d/2 (vertically) to the bed
    res, tail = chan.surface()
    for lo, hi, surf in ((-0.5, 0.0, res), (0.0, 1.0, tail)):
        sel = (x > lo) & (x < hi)
        for xc in np.unique(x[sel]):
            top = z[x == xc].max() + 0.5 * d
            depth = surf - chan.bed(xc)
            assert abs(top - chan.bed(xc) - depth) <= 0.5 * d + eps  # the level fill: the top within d/2
    # the water's faces lie on the gate (columns counted from it both ways)
    assert x[x < 0].max() == pytest.approx(-0.5 * d, abs=eps) and x[x > 0].min() == pytest.approx(0.5 * d, abs=eps)


def test_open_outflow_counts_mass_and_is_no_fault():
    """A dam break in a short sloping channel with an open end: particles leave freely,
    and active + outflow mass is the initial mass."""
    raw = _raw(slope=0.01, downstream="outflow")
    raw["channel"]["width"] = [[-0.4, 0.4], [0.6, 0.4]]
    raw["time"] = {"t_end": 0.6, "output_interval": 0.1}
    case = cases.case_from_dict(raw)
    ds = simulate.run(case, progress=False)
    m0 = float(ds.total_mass[0])
    assert float(ds.outflow_mass[0]) == 0.0
    assert float(ds.outflow_mass[-1]) > 0.0  # the front (2 sqrt(g H) ~ 2.8 m/s) passed x = 0.6 m at ~0.2 s
    np.testing.assert_allclose(ds.total_mass + ds.outflow_mass, m0, rtol=1e-6)
    left = int(ds.active_particles[0]) - int(ds.active_particles[-1])
    m_particle = m0 / int(ds.active_particles[0])
    assert float(ds.outflow_mass[-1]) == pytest.approx(left * m_particle, rel=1e-5)
    assert ds.attrs["status"] == "complete"
    # the rate counts the particles stepped, between the counts at the start and at the end
    stepped = ds.attrs["particle_steps_per_s"] * ds.attrs["wall_time_s"]
    n_steps = ds.attrs["n_steps"]
    assert int(ds.active_particles[-1]) * n_steps < stepped < int(ds.active_particles[0]) * n_steps


def test_water_at_rest_on_a_sloping_bed_stays_level():
    """A level pool over a bed sloping at 5 % between two end walls stays at rest and
    level: the tilted bed's pressure continuation and friction hold it (a tangential
    error would slide it downhill at up to g sin(theta) = 0.49 m/s^2, i.e. 0.15 m/s
    after 0.3 s, against the bound below of 0.05 sqrt(gH) = 0.055 m/s)."""
    raw = {"name": "rest", "dimensions": 2, "particles": {"d": 0.01},
           "time": {"t_end": 0.3, "output_interval": 0.05}, "physics": {"side_walls": False},
           "channel": {"width": [[0.0, 0.4], [1.0, 0.4]], "x_gate": 0.5, "slope": 0.05,
                       "reservoir_depth": 0.1, "tailwater_depth": 0.1, "downstream": "wall"}}
    case = cases.case_from_dict(raw)
    d = case.d
    ds = simulate.run(case, progress=False)
    chan = case.channel_geometry
    x = ds.x.values
    inner = (x > 0.05) & (x < 0.95)  # 2h off the end walls
    level = 0.1  # the level fill: each column's top within d/2 of it
    surface = ds.depth.values[:, inner] + chan.bed(x[inner])
    # WCSPH's acoustic noise floor at H/d ~ 10, as for the resting column (tests/test_hydrostatic.py)
    h_max = 0.1 + 0.05 * 1.0
    v_rms = np.sqrt(2.0 * ds.kinetic_energy.values.max() / float(ds.total_mass[0]))
    assert v_rms < 0.05 * np.sqrt(9.81 * h_max)
    # level within the paper's +-d/2 of SPH depth (measured within 0.21 d after 0.5 s)
    assert np.all(np.abs(surface[-1] - level) < 0.5 * d)


def test_cross_sections_follow_the_local_width():
    """depth_section's points across y span the widest section; those outside the local
    width b(x) are NaN (here channel A: 0.4 m above the expansion, 1.2 m below)."""
    case = cases.load_case("rajar-case1")
    raw = case.raw
    raw["output"]["sections"] = [10.0, 32.22]
    raw["output"]["section_points"] = 13
    sx, sy, inside = simulate.section_grid(cases.case_from_dict(raw, path=case.path))
    np.testing.assert_allclose(sy[[0, -1]], [-0.6, 0.6])
    assert inside[1].all()
    np.testing.assert_array_equal(inside[0], np.abs(sy) <= 0.2 + 1e-12)
    with pytest.raises(CaseError, match="output.sections\\[0\\] = 99.0 m lies outside"):
        raw["output"]["sections"] = [99.0]
        cases.case_from_dict(raw, path=case.path)


def test_3d_pool_across_a_sudden_expansion_stays_at_rest_and_level():
    """Water at rest in a 3-D channel widening from 0.1 to 0.3 m at x = 0.2 m: the solid
    blocks beside the narrow reach (jaxsph.wall_blocks) hold it at the narrow walls, the
    convex edges and the step faces. A step face that did not hold would let the pool
    fill the space behind it at ~sqrt(g H) ~ 1 m/s; measured v_rms 1.2-1.7 % of sqrt(gH)
    over 0.2 s (2.5 % at 0.3 s), the resting column's noise floor (tests/test_hydrostatic.py)."""
    raw = {"name": "step-pool", "dimensions": 3, "particles": {"d": 0.02},
           "time": {"t_end": 0.2, "output_interval": 0.05},
           "channel": {"width": [[-0.3, 0.1], [0.2, 0.1], [0.2, 0.3], [0.6, 0.3]], "x_gate": 0.0,
                       "reservoir_depth": 0.1, "tailwater_depth": 0.1},
           "output": {"sections": [0.1, 0.4], "section_points": 7, "snapshots": True}}
    case = cases.case_from_dict(raw)
    d, H = case.d, 0.1
    s = simulate.setup(case)
    assert len(s.model.walls.members(wall_blocks.Blocks).blocks) == 2
    ds = simulate.run(case, setup_=s, progress=False)  # a particle inside a block would stop it
    v_rms = np.sqrt(2.0 * ds.kinetic_energy.values.max() / float(ds.total_mass[0]))
    assert v_rms < 0.05 * np.sqrt(9.81 * H)
    disp = np.linalg.norm(ds.particle_position.values[-1] - ds.particle_position.values[0], axis=-1)
    assert np.median(disp) < 0.5 * d and disp.max() < 2.0 * d  # measured 0.05 d, 1.3 d (at the edges)
    x = ds.x.values
    inner = (x > -0.3 + 2 * d) & (x < 0.6 - 2 * d)
    assert np.all(np.abs(ds.depth.values[-1, inner] - H) < 0.5 * d)
    sec = ds.depth_section.values[-1]
    # across the narrow section (3 of 7 points inside 0.1 m) and the wide one, 2h off the walls
    y = ds.y.values
    wide = np.abs(y) < 0.15 - 2 * d
    assert np.all(np.abs(sec[1, wide] - H) < 0.5 * d)
    assert np.isnan(sec[0, np.abs(y) > 0.05 + 1e-9]).all()


@pytest.mark.parametrize("fill", ["level", "cells"])
def test_the_initial_water_is_level_and_of_the_right_volume(fill):
    """A reservoir 0.142 m deep at the gate over a bed sloping at 2 % (d = 0.015 m: 9.47 layers
    at the gate, ~10.8 at the upstream wall). "level": every column's top (bed + n d) within
    d/2 of the level surface and the volume within half a layer over the reservoir (round-off
    of each column's depth, of either sign); "cells" (Table 2's layout): every cell the water
    reaches into, so each top lies in [surface, surface + d) and the volume is too large by
    up to one layer (the spurious rise the level fill removes)."""
    d, depth, slope, length = 0.015, 0.142, 0.02, 1.5
    raw = {"name": "fill", "dimensions": 2, "particles": {"d": d},
           "time": {"t_end": 0.1, "output_interval": 0.1},
           "channel": {"width": [[-length, 0.4], [1.0, 0.4]], "x_gate": 0.0, "slope": slope,
                       "reservoir_depth": depth, "downstream": "wall", "fill": fill}}
    chan = cases.case_from_dict(raw).channel_geometry
    pos, _ = chan.fill(2, d, rho0=1000.0, c_s=20.0, gamma=7.0, g=9.81)
    cols, counts = np.unique(np.round(pos[:, 0], 9), return_counts=True)
    top = chan.bed(cols) + counts * d
    excess = top - depth  # the top of each column above the level surface (m)
    volume = counts.sum() * d * d  # per unit width (m^2)
    exact = np.sum(depth - chan.bed(cols)) * d  # the same columns filled to the level surface
    layer = length * d  # one layer over the reservoir
    if fill == "level":
        assert np.all(np.abs(excess) <= 0.5 * d + 1e-12)
        assert abs(volume - exact) <= 0.5 * layer
    else:
        assert np.all((excess >= -1e-12) & (excess < d))
        assert 0.0 < volume - exact <= layer


def test_a_lake_at_rest_in_a_tapered_3d_channel_stays_at_rest_and_level():
    """A closed 3-D channel narrowing linearly from 0.16 to 0.10 m between two straight
    reaches (side walls at 21 degrees to x there), water 0.06 m deep and level: the
    hydrostatic test's bounds (tests/test_hydrostatic.py: rms speed < 5 % of sqrt(gH), the
    scheme's acoustic noise being ~2 %; median drift < d/2; layer-mean pressure within 3 % of
    hydrostatic over the last outputs; largest drift < 2 d), the depth level within the
    paper's +-d/2 in the wide, tapered and narrow reaches, no particle behind a wall or in
    a block, the mass exact. (Measured: largest drift 0.90 d, against 0.73 d in a straight
    channel of the wide reach's width; before the bed corner's weight had its gradient,
    2.78 d: bed-layer particles sliding along the oblique wall out of the taper, docs/physics.md,
    "Channels".)"""
    import math

    from jaxsph import walls as walls_mod
    from helpers import layer_mean_pressure_error

    d, H = 0.01, 0.06
    raw = {"name": "tapered-lake", "dimensions": 3, "particles": {"d": d},
           "channel": {"width": [[0.0, 0.16], [0.06, 0.16], [0.14, 0.10], [0.2, 0.10]], "x_gate": 0.1,
                       "reservoir_depth": H, "tailwater_depth": H},
           "time": {"t_end": 0.4, "output_interval": 0.05},
           "output": {"gauges": {"wide": [0.03, 0.0], "taper": [0.1, 0.0], "narrow": [0.17, 0.0]}}}
    case = cases.case_from_dict(raw)
    s = jaxsph.setup(case)
    assert sum(abs(b.face[0][0]) > 0.1 for b in s.model.walls.members(wall_blocks.Blocks).blocks) == 2  # the oblique faces
    ds, state = jaxsph.run(case, setup_=s, return_state=True, snapshots=True)
    mass = float(ds.total_mass[0])
    assert np.sqrt(2.0 * float(ds.kinetic_energy.max()) / mass) < 0.05 * math.sqrt(9.81 * H)
    disp = np.linalg.norm(ds.particle_position.values[-1] - ds.particle_position.values[0], axis=-1)
    assert np.median(disp) < 0.5 * d and disp.max() < 2.0 * d
    np.testing.assert_allclose(ds.gauge_depth.values, H, atol=0.5 * d)
    assert layer_mean_pressure_error(ds, case, n_last=3, H=H) < 0.03
    assert not bool(walls_mod.behind_wall(state.position, s.model.walls).any())
    assert float(ds.total_mass[-1]) == mass


def test_a_dam_break_through_x_c_into_a_3d_taper_is_the_full_3d_run():
    """The coupled model below x_c in a channel that widens by a linear taper (0.1 -> 0.3 m
    over 0.4 m, 14 degrees each side; the oblique side walls are the 3-D set's): the
    width-integrated mass is exact with its outflow (float32 sums of ~1e3 particles), every
    3-D particle came through the interface, and the axis depth is the full 3-D run's within d
    at every output, across x_c too (the issue's bound; measured to 1 s: max 0.79 d, RMSE
    <= 0.30 d, `python benchmarks/coupled_vs_3d.py expansion-coupled --t-end 1.0 --set
    'channel.width=[[-0.6, 0.1], [0.6, 0.1], [1.0, 0.3], [1.6, 0.3]]'`)."""
    import warnings

    from jaxsph import coupled
    from helpers import assert_interface_matches_full_3d

    raw = cases.load_case("expansion-coupled").raw
    raw["channel"]["width"] = [[-0.6, 0.1], [0.6, 0.1], [1.0, 0.3], [1.6, 0.3]]
    case = cases.case_from_dict(raw)  # to 0.8 s
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)  # supercritical at x_c: no one-way warning
        ds = coupled.run_coupled(case)
    full = jaxsph.run(case.with_overrides(dimensions=3))
    m0 = float(ds.total_mass[0])
    np.testing.assert_allclose(ds.total_mass.values + ds.outflow_mass.values, m0, rtol=1e-6)
    np.testing.assert_allclose(ds.interface_mass.values, ds.mass_3d.values + ds.outflow_mass.values, rtol=1e-6)
    assert float(ds.front_x[-1]) > 1.0, float(ds.front_x[-1])  # the front went through the taper
    assert_interface_matches_full_3d(ds, full, ds.attrs["interface_x_m"], case.d, min_passed=3)
