"""Water depth (Eqs. 10-11) next to walls: the kernel sum's part behind a vertical wall,
counted on the lattice continued through it (jaxsph.depth.wall_fraction)."""
import jax
import numpy as np
import pytest

import jaxsph
from jaxsph import cases, depth, simulate, wall_blocks

# A resting lattice's kernel sum ripples in the interior by < 0.4 % of a layer in the
# x-y plane (2-D kernel) and 0.35 % on the x line at h/d in [1, 2]: 0.04 d at H/d = 10.
# The bound is the d/10; without the correction the wall reads H/2 = 5 d low.
TOL = 0.1


def _depth(s, points, hd, walls=True):
    st, case = s.initial, s.case
    at = jax.jit(lambda p, x, m, a: depth.depth_at(p, x, m, a, rho0=s.model.rho0, h=hd * case.d, dim=case.dimensions,
                                                   walls=s.model.walls if walls else None, d=case.d))
    return np.asarray(at(np.asarray(points, float), st.position, st.mass, st.active))


@pytest.mark.parametrize("hd", [1.0, 1.3, 2.0])
def test_resting_water_reads_its_depth_up_to_the_walls_2d(hd):
    s = simulate.setup(jaxsph.load_case("hydrostatic"))  # 0.2 m tank, 0.1 m of water, d = 0.01 m
    H, d = 0.1, s.case.d
    x = np.linspace(0.0, 0.2, 81)[:, None]  # from wall to wall
    assert np.abs(_depth(s, x, hd) - H).max() < TOL * d
    plain = _depth(s, x, hd, walls=False)
    assert plain[0] == pytest.approx(0.5 * H, rel=0.02)  # the cut kernel: half of it at the wall


@pytest.mark.parametrize("hd", [1.0, 1.3])
def test_resting_water_reads_its_depth_along_the_walls_and_in_the_corners_3d(hd):
    s = simulate.setup(jaxsph.load_case("hydrostatic-3d"))  # 0.08 x 0.08 m box, 0.1 m of water
    H, d = 0.1, s.case.d
    x, y = np.linspace(0.0, 0.08, 33), np.linspace(-0.04, 0.04, 33)
    pts = np.stack(np.meshgrid(x, y, indexing="ij"), -1).reshape(-1, 2)
    assert np.abs(_depth(s, pts, hd) - H).max() < TOL * d
    corner = _depth(s, [[0.0, -0.04]], hd, walls=False)[0]
    assert corner == pytest.approx(0.25 * H, rel=0.05)


def test_resting_water_reads_its_depth_beside_a_sudden_expansion_3d():
    """A 3-D channel widening from 0.1 to 0.3 m at x = 0.2 m: the solid blocks beside the
    narrow reach cut the plan (their faces, their convex edges, the step's faces and the
    concave corners of the wide reach), the end walls cut the blocks."""
    raw = {"name": "step-pool", "dimensions": 3, "particles": {"d": 0.02},
           "time": {"t_end": 0.1, "output_interval": 0.05},
           "channel": {"width": [[-0.3, 0.1], [0.2, 0.1], [0.2, 0.3], [0.6, 0.3]], "x_gate": 0.0,
                       "reservoir_depth": 0.1, "tailwater_depth": 0.1}}
    s = simulate.setup(cases.case_from_dict(raw))
    assert len(s.model.walls.members(wall_blocks.Blocks).blocks) == 2
    H, d = 0.1, s.case.d
    x, y = np.linspace(-0.3, 0.6, 91), np.linspace(-0.15, 0.15, 31)
    pts = np.stack(np.meshgrid(x, y, indexing="ij"), -1).reshape(-1, 2)
    inside = np.abs(pts[:, 1]) <= 0.5 * np.where(pts[:, 0] < 0.2, 0.1, 0.3) + 1e-9
    assert np.abs(_depth(s, pts[inside], 1.0) - H).max() < TOL * d


def test_a_sloping_bed_needs_no_correction():
    """The bed (not vertical) does not cut the horizontal kernel; the end walls do: a level
    pool over a 5 % slope reads surface - bed from wall to wall."""
    raw = {"name": "rest", "dimensions": 2, "particles": {"d": 0.01},
           "time": {"t_end": 0.1, "output_interval": 0.05},
           "channel": {"width": [[0.0, 0.4], [1.0, 0.4]], "x_gate": 0.5, "slope": 0.05,
                       "reservoir_depth": 0.1, "tailwater_depth": 0.1, "downstream": "wall"}}
    s = simulate.setup(cases.case_from_dict(raw))
    normals, _ = depth.vertical_walls(s.model.walls, 2)
    assert normals.shape[0] == 2  # the end walls, not the bed
    chan, d = s.case.channel_geometry, s.case.d
    # the level fill: each column (i + 1/2) d from the upstream wall holds round(D/d) layers;
    # where the count steps by one layer, the kernel (h = d) spreads it over the neighbouring
    # columns (1/6 of a layer each), so the check takes the columns level with both neighbours
    cols = (np.arange(100) + 0.5) * d
    layers = np.round((0.1 - chan.bed(cols)) / d) * d
    padded = np.concatenate([layers[:1], layers, layers[-1:]])  # the walls: the lattice continued
    flat = (padded[:-2] == layers) & (padded[2:] == layers)
    assert flat[0] and flat[-1] and flat.sum() > 50
    dep = _depth(s, cols[:, None], 1.0)
    assert np.abs(dep - layers)[flat].max() < TOL * d


def test_omega_is_a_fraction_and_the_error_is_named():
    s = simulate.setup(jaxsph.load_case("hydrostatic"))
    om = np.asarray(depth.wall_fraction(np.linspace(0, 0.2, 41)[:, None].astype(np.float32), s.model.walls,
                                        s.case.d, s.case.d, 2))
    assert om[0] == pytest.approx(0.5, abs=1e-6) and om[-1] == pytest.approx(0.5, abs=1e-6)
    assert np.all(om[5:-5] == 1.0)  # beyond 2h of both walls
    with pytest.raises(ValueError, match="d="):
        depth.depth_at(np.zeros((1, 1)), s.initial.position, s.initial.mass, s.initial.active,
                       rho0=1000.0, h=0.01, dim=2, walls=s.model.walls)
