"""Obstacles (jaxsph.obstacles): the kernel volume of a box and its gradient, the terms'
assembly with the plane walls, case validation, and water at rest and in motion around one."""
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxsph
from jaxsph import kernels, obstacles, walls

from helpers import layer_mean_pressure_error

GL_NODES = 40


def _box_quadrature(p, lo, hi, h):
    """The kernel volume inside [lo, hi] seen from ``p``: Gauss-Legendre (GL_NODES per axis)
    on the box cut to the kernel's support box (the integrand is C^2 with knots at r = h, 2h:
    measured error ~1e-5, well below the table errors asserted)."""
    dim = len(p)
    a, b = np.maximum(lo, p - 2 * h), np.minimum(hi, p + 2 * h)
    if np.any(b <= a):
        return 0.0
    x, w = np.polynomial.legendre.leggauss(GL_NODES)
    nodes = [0.5 * (b[k] + a[k]) + 0.5 * (b[k] - a[k]) * x for k in range(dim)]
    weights = [0.5 * (b[k] - a[k]) * w for k in range(dim)]
    grid = np.stack(np.meshgrid(*nodes, indexing="ij"), -1)
    ww = np.prod(np.stack(np.meshgrid(*weights, indexing="ij"), -1), -1)
    r = np.linalg.norm(grid - p, axis=-1)
    return float(np.sum(ww * kernels.shape(r / h, xp=np) / kernels.normalisation(dim, h)))


@pytest.mark.parametrize("dim", [2, 3])
def test_box_volume_and_gradient_match_quadrature(dim):
    """V and grad V of a box against direct integration, at points around a vertex (where
    the 3-D octant table enters), along an edge, over a face and inside the support's
    reach of every part. Tolerances: 2-D uses only the exact (1e-12) half-space and corner
    tables, so the bound is the quadrature's (5e-5 in V, 5e-4 / m in grad V). In 3-D the
    octant table is trilinear at h/32; its interpolation error in dO/dA, measured 1.2e-3
    at h/16, scales with the step squared: ~3e-4 / h = 3e-3 / m at h = 0.1 m, and its O
    error ~2e-4 (0.8e-3 at h/16, quartered)."""
    assert jax.config.jax_enable_x64
    h = 0.1
    lo = np.array([0.0, 0.0, 0.0][:dim])
    hi = np.array([0.5, 0.3, 0.25][:dim])
    ob = obstacles.Obstacle(tuple(lo), tuple(hi))
    rng = np.random.default_rng(1)
    pts = np.concatenate([hi + rng.uniform(-0.15, 0.15, size=(40, dim)),     # about the upper vertex
                          rng.uniform(lo - 0.25, hi + 0.25, size=(40, dim))])  # anywhere near the box
    pts = pts[~np.all((pts > lo) & (pts < hi), -1)]  # particles stand outside the solid
    V, G = (np.asarray(a) for a in jax.jit(lambda x: obstacles.box_volume(x, ob, h))(jnp.asarray(pts)))
    Vq = np.array([_box_quadrature(p, lo, hi, h) for p in pts])
    eps = 1e-4
    Gq = np.stack([[(_box_quadrature(p + eps * e, lo, hi, h) - _box_quadrature(p - eps * e, lo, hi, h)) / (2 * eps)
                    for e in np.eye(dim)] for p in pts])
    v_tol, g_tol = (5e-5, 5e-4) if dim == 2 else (2e-4, 3e-3)
    assert np.abs(V - Vq).max() < v_tol
    assert np.abs(G - Gq).max() < g_tol
    assert np.abs(Gq).max() > 1.0  # the points do sample the wall's push (max |grad V| ~ 0.7 / h)


def test_box_volume_along_a_face_is_the_plane_wall_and_far_away_zero():
    """Over the middle of a large box's top face the box is a plane wall: V = Gamma(l) and
    grad V = Sigma(l) e_z exactly (to float64 round-off: only the exact tables enter
    there); beyond 2h of the box V and grad V are 0."""
    h = 0.05
    ob = obstacles.Obstacle((0.0, 0.0, 0.0), (1.0, 1.0, 0.2))
    l = np.array([0.001, 0.02, 0.05, 0.09])
    pts = np.stack([np.full(4, 0.5), np.full(4, 0.5), 0.2 + l], -1)
    volume = jax.jit(lambda x: obstacles.box_volume(x, ob, h))
    V, G = (np.asarray(a) for a in volume(jnp.asarray(pts)))
    wi = walls.wall_integrals(jnp.asarray(l), h, 3)
    np.testing.assert_allclose(V, np.asarray(wi.volume), rtol=0, atol=1e-12)
    np.testing.assert_allclose(G[:, 2], -np.asarray(wi.plane), rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(G[:, :2], 0.0, atol=1e-9)
    far = jnp.asarray([[1.0 + 2.01 * h, 0.5, 0.1], [0.5, 0.5, 0.2 + 2.01 * h]])
    Vf, Gf = volume(far)
    assert np.all(np.asarray(Vf) == 0.0) and np.abs(np.asarray(Gf)).max() < 1e-12


def _walls_with_box(dim, dtype=jnp.float64):
    box = obstacles.Obstacle(*(((0.4, 0.0), (0.6, 0.1)) if dim == 2 else ((0.4, -0.1, 0.0), (0.6, 0.1, 0.1))))
    planes = [walls.plane_wall([0.0] * dim, [0.0] * (dim - 1) + [1.0])]
    return walls.make_walls(planes, dim, dtype, (obstacles.Obstacles((box,)),)), box


def test_the_walls_take_a_solid_type_through_the_protocol_alone():
    """A solid type the walls have never seen (here a class of its own that delegates to the
    obstacles' functions) acts through jaxsph.physics.solids.Solids alone: the walls' geometry,
    faults and contact with it are the built-in obstacles' to the last bit. A set that is not a
    Solids is refused, an empty one left out."""
    import dataclasses

    from jaxsph.physics import solids

    @dataclasses.dataclass(frozen=True)
    class Boxes:  # the protocol's members, nothing else
        inner: obstacles.Obstacles
        RAISES_DATUM = True

        @property
        def capacity(self):
            return self.inner.capacity

        @classmethod
        def from_case(cls, case, channel, dim):
            return cls(obstacles.Obstacles.from_case(case, channel, dim))

        def __bool__(self):
            return bool(self.inner)

        def sized(self, **kw):
            return Boxes(self.inner.sized(**kw))

        def __getattr__(self, name):  # inside, near, reach, terms, faces, contact, plan_fraction, datum
            return getattr(self.inner, name)

    dim = 2
    ws, box = _walls_with_box(dim)
    planes = [walls.plane_wall([0.0] * dim, [0.0] * (dim - 1) + [1.0])]
    sets = (Boxes(obstacles.Obstacles((box,))), Boxes(obstacles.Obstacles(())))
    other = walls.make_walls(planes, dim, jnp.float64, sets)
    assert len(other.solids) == 1 and isinstance(other.solids[0], solids.Solids)
    x = jnp.asarray(np.random.default_rng(4).uniform([0.0, 0.0], [1.0, 0.4], (200, dim)))
    h = 0.03
    a, b = walls.wall_geometry(x, ws, h, dim), walls.wall_geometry(x, other, h, dim)
    for u, v in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)):
        np.testing.assert_array_equal(np.asarray(u), np.asarray(v))
    assert np.any(np.asarray(walls.behind_wall(x, other)))  # inside the box: a fault
    np.testing.assert_array_equal(np.asarray(walls.behind_wall(x, ws)), np.asarray(walls.behind_wall(x, other)))
    v = jnp.asarray(np.random.default_rng(5).normal(size=(200, dim)))
    np.testing.assert_array_equal(np.asarray(walls.contact_velocity(x, v, ws, l_contact=0.001, dt=0.01)),
                                  np.asarray(walls.contact_velocity(x, v, other, l_contact=0.001, dt=0.01)))
    with pytest.raises(TypeError, match="not a set of solids"):
        walls.make_walls(planes, dim, jnp.float64, ((box,),))


def test_near_wall_compaction_with_obstacles_equals_full_evaluation():
    """The near-wall buffer holds the particles near obstacles too, and the obstacles' own
    buffer those near an obstacle: the same terms as the full evaluation (float64, to
    round-off), also when the obstacles' buffer is too small (the full evaluation then).
    In 2-D: the compaction is the same code in 3-D (whose box volumes are checked above),
    where its three compilations cost ~40 s of the suite."""
    dim = 2
    ws, box = _walls_with_box(dim)
    rng = np.random.default_rng(2)
    n = 300
    x = rng.uniform([0.0] * dim, [1.0] + [0.2] * (dim - 2) + [0.4], (n, dim))
    if dim == 3:
        x[:, 1] -= 0.1
    x = jnp.asarray(x[~np.asarray(obstacles.inside_any(jnp.asarray(x), (box,)))])
    h = 0.03
    full = jax.jit(lambda x: walls.wall_geometry(x, ws, h, dim))(x)
    near = int(walls.near_wall_count(x, ws, h))
    assert 0 < near < x.shape[0]
    near_box = int(np.sum(np.asarray(obstacles.near_any(x, (box,), h))))
    assert 0 < near_box < near
    # the faces' weighted volumes (what the terms take): omega alone is a ratio of two
    # volumes that are both ~1e-7 at the support's edge, where round-off reaches 1e-9 in it
    weighted = lambda g: np.asarray(g.faces[2]) * np.asarray(g.faces[3].volume)
    # both buffers; the obstacles' too small (falls back)
    for cap, ob_cap in ((near + 5, near_box + 3), (near + 5, near_box - 1)):
        sized = ws._replace(solids=(obstacles.Obstacles((box,), capacity=ob_cap),))
        got = jax.jit(lambda x: walls.wall_geometry(x, sized, h, dim, cap))(x)
        np.testing.assert_allclose(got.corner_gradient, full.corner_gradient, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(weighted(got), weighted(full), rtol=1e-12, atol=1e-12)
    assert np.abs(np.asarray(full.corner_gradient)).max() > 1.0  # the box's push is in it
    assert full.faces[0].shape == (2 * dim, dim) and np.all(full.faces[4] == 1.0)


def test_weights_share_the_box_among_the_faces_a_particle_sees():
    """omega = 1 in front of the middle of a face, 0 behind a face's plane; beyond a convex
    edge the two faces' weighted volumes add to the box's volume (counted once)."""
    h = 0.05
    ob = obstacles.Obstacle((0.0, 0.0), (1.0, 0.5))
    pts = jnp.asarray([[0.5, 0.53], [1.03, 0.25], [1.02, 0.52]])  # over the top, beside, beyond the edge
    og = obstacles.geometry(pts, (ob,), h, 2)
    w, lf = np.asarray(og.face_weight), np.asarray(og.face_distance)
    gam = np.where(lf > 0, np.asarray(og.face_integrals.volume), 0.0)
    normals = og.face_normals
    top = int(np.argmax(normals[:, 1])), int(np.argmax(normals[:, 0]))
    assert w[0, top[0]] == pytest.approx(1.0, abs=1e-9) and w[1, top[1]] == pytest.approx(1.0, abs=1e-9)
    assert np.all(w[lf <= 0] == 0.0)
    assert np.sum(w[2] * gam[2]) == pytest.approx(float(og.volume[2]), rel=1e-9)
    assert 0 < float(og.volume[2]) < gam[2].sum()


def test_contact_keeps_particles_out_of_an_obstacle():
    """A particle driven at an obstacle's face stops at the contact distance and slides on;
    one driven at its convex edge along the diagonal is held by both faces. Drifts of a
    quarter of the contact distance per step (a run's: v dt << 0.1 d)."""
    ob = obstacles.Obstacle((0.0, 0.0), (1.0, 0.5))
    l_c, dt = 0.001, 5e-5
    x = jnp.asarray([[0.5, 0.52], [1.02, 0.52]])
    v = jnp.asarray([[0.3, -5.0], [-5.0, -5.0]])
    drift = jax.jit(lambda x: x + dt * obstacles.contact_velocity(x, v, (ob,), l_contact=l_c, dt=dt))
    for _ in range(200):
        x = drift(x)
        assert not bool(obstacles.inside_any(x, (ob,)).any())
    assert float(x[0, 1]) >= 0.5 + l_c - 1e-12 and float(x[0, 0]) > 0.5  # slides along the top
    # the edge particle lands on the top or against the side face and slides along it
    assert (float(x[1, 0]) >= 1.0 + l_c - 1e-12) or (float(x[1, 1]) >= 0.5 + l_c - 1e-12)


def _tank(dim, **extra):
    """A 0.3 m tank (2-D) with a 0.1 m high obstacle standing on its bed in the middle and
    water to 0.1 m at rest (3-D: a 0.16 m square tank, the obstacle 0.06 m square)."""
    if dim == 2:
        raw = {"name": "rest-obstacle", "dimensions": 2, "particles": {"d": 0.01},
               "time": {"t_end": 1.0, "output_interval": 0.05},
               "domain": {"x": [0.0, 0.3], "z": [0.0, 0.3], "walls": ["x_lower", "x_upper", "z_lower"]},
               "fluid": [{"x": [0.0, 0.1], "z": [0.0, 0.1]}, {"x": [0.2, 0.3], "z": [0.0, 0.1]},
                         {"x": [0.1, 0.2], "z": [0.05, 0.1]}],
               "obstacles": [{"name": "step", "x": [0.1, 0.2], "z": [0.0, 0.05]}],
               "output": {"gauges": {"beside": 0.05, "over": 0.15}}}
    else:
        y = [-0.08, 0.08]
        raw = {"name": "rest-obstacle-3d", "dimensions": 3, "particles": {"d": 0.01},
               "time": {"t_end": 1.0, "output_interval": 0.05},
               "domain": {"x": [0.0, 0.16], "y": y, "z": [0.0, 0.3],
                          "walls": ["x_lower", "x_upper", "y_lower", "y_upper", "z_lower"]},
               "fluid": [{"x": [0.0, 0.05], "y": y, "z": [0.0, 0.1]}, {"x": [0.11, 0.16], "y": y, "z": [0.0, 0.1]},
                         {"x": [0.05, 0.11], "y": [-0.08, -0.03], "z": [0.0, 0.1]},
                         {"x": [0.05, 0.11], "y": [0.03, 0.08], "z": [0.0, 0.1]},
                         {"x": [0.05, 0.11], "y": [-0.03, 0.03], "z": [0.05, 0.1]}],
               "obstacles": [{"name": "box", "x": [0.05, 0.11], "y": [-0.03, 0.03], "z": [0.0, 0.05]}],
               "output": {"gauges": {"beside": [0.025, 0.0], "over": [0.08, 0.0]}}}
    for key, value in extra.items():
        raw.setdefault(key, {}).update(value) if isinstance(value, dict) else raw.__setitem__(key, value)
    return jaxsph.case_from_dict(raw)


def test_water_at_rest_around_an_obstacle_stays_at_rest_2d():
    """The hydrostatic test's bounds (tests/test_hydrostatic.py, derived there), with an
    obstacle standing on the bed under half the water: rms speed < 5 % of sqrt(gH)
    (measured 1.6 %), drift median < d/2 and max < 2 d (measured 0.20 d, 0.66 d), layer
    pressure within 3 %, no particle in the solid, mass exact; the gauges read H beside the
    obstacle and H minus its height over it (the depth over an obstacle is measured from
    its top) within the paper's +-d/2."""
    case = _tank(2)
    s = jaxsph.setup(case)
    ds, state = jaxsph.run(case, setup_=s, snapshots=True, return_state=True)
    H, d = 0.1, case.d
    mass = float(ds.total_mass[0])
    assert np.sqrt(2.0 * float(ds.kinetic_energy.max()) / mass) < 0.05 * math.sqrt(9.81 * H)
    disp = np.linalg.norm(ds.particle_position.values[-1] - ds.particle_position.values[0], axis=-1)
    assert np.median(disp) < 0.5 * d and disp.max() < 2.0 * d
    assert layer_mean_pressure_error(ds, case, n_last=5) < 0.03
    assert not bool(obstacles.inside_any(state.position, s.model.walls.members(obstacles.Obstacles).obstacles).any())
    assert float(ds.total_mass[-1]) == mass
    np.testing.assert_allclose(ds.gauge_depth.values[-1], [H, H - 0.05], atol=0.5 * d)
    assert list(ds.gauge_datum.values) == ["bed", "top of obstacle step"]
    np.testing.assert_allclose(ds.gauge_datum_z.values, [0.0, 0.05])


@pytest.mark.parametrize("raw, message", [
    ({"x": [0.25, 0.35], "z": [0.0, 0.05]}, r"obstacles\[0\] \('o'\)\.x = \[0.25, 0.35\] lies outside domain.x"),
    ({"x": [0.1, 0.105], "z": [0.0, 0.05]}, r"obstacles\[0\] \('o'\)\.x .* thinner than one particle"),
    ({"x": [0.1, 0.1], "z": [0.0, 0.05]}, r"obstacles\[0\]\.x = \[0.1, 0.1\]: expected \[lower, upper\] with upper > lower"),
    ({"x": [0.05, 0.15], "z": [0.0, 0.05]}, r"obstacles\[0\] \('o'\) overlaps fluid\[0\]"),
    ({"x": [0.1, 0.2], "y": [0.0, 0.1], "z": [0.0, 0.05]}, r"obstacles\[0\] \('o'\)\.y must not be given in 2-D"),
])
def test_bad_obstacles_are_refused_naming_the_field(raw, message):
    with pytest.raises(jaxsph.CaseError, match=message):
        _tank(2, obstacles=[{"name": "o", **raw}])


def test_overlapping_obstacles_and_other_models_are_refused():
    two = [{"x": [0.1, 0.2], "z": [0.0, 0.05]}, {"x": [0.15, 0.25], "z": [0.04, 0.06]}]
    with pytest.raises(jaxsph.CaseError, match=r"obstacles\[1\] overlaps obstacles\[0\]"):
        _tank(2, obstacles=two, fluid=[{"x": [0.0, 0.1], "z": [0.0, 0.1]}])
    with pytest.raises(jaxsph.CaseError, match=r"obstacles\[0\].* \.y is required in 3-D|obstacles\[0\]\.y is required"):
        _tank(3, obstacles=[{"x": [0.05, 0.11], "z": [0.0, 0.05]}])
    with pytest.raises(jaxsph.CaseError, match="obstacles: the 1-D model has no obstacles"):
        jaxsph.saint_venant.setup(_tank(2))


def test_dam_break_against_an_obstacle_on_the_axis_stays_symmetric_3d():
    """A 3-D dam break (float64) whose front hits and overtops a box centred on the axis:
    the particles stay mirror images of each other about y = 0 to round-off, which grows
    chaotically (measured 1.3e-12 d at 0.2 s, 6e-9 d at 0.3 s); a term that breaks the
    symmetry (a wrong sign or face in y) moves particles by a fraction of d. No particle
    enters the box (the run would stop with a fault) and the mass is exact."""
    d = 0.02
    raw = {"name": "dambreak-obstacle-symmetry", "dimensions": 3, "particles": {"d": d},
           "time": {"t_end": 0.2, "output_interval": 0.05, "precision": "float64"},
           "domain": {"x": [0.0, 0.4], "y": [-0.1, 0.1], "z": [0.0, 0.4],
                      "walls": ["x_lower", "x_upper", "y_lower", "y_upper", "z_lower"]},
           "fluid": [{"x": [0.0, 0.1], "y": [-0.1, 0.1], "z": [0.0, 0.16]}],
           "obstacles": [{"name": "box", "x": [0.2, 0.26], "y": [-0.03, 0.03], "z": [0.0, 0.04]}],
           "output": {"gauges": {"front": [0.17, 0.0], "over": [0.23, 0.0]}, "snapshots": True}}
    ds = jaxsph.run(jaxsph.case_from_dict(raw))
    p = ds.particle_position.values
    flip = np.array([1.0, -1.0, 1.0])
    mirror = np.array([np.argmin(np.linalg.norm(p[0] - q * flip, axis=1)) for q in p[0]])
    np.testing.assert_allclose(p[0][mirror] * flip, p[0], atol=1e-12)
    assert float(ds.front_x[-1]) > 0.3  # the front has passed the box
    assert float(ds.gauge_depth.values[-1, 1]) > 0.5 * d  # and water stands on its top
    for k in range(len(ds.time)):
        assert np.abs(p[k][mirror] * flip - p[k]).max() < 1e-8 * d, float(ds.time[k])
    assert float(ds.total_mass[-1]) == float(ds.total_mass[0])


@pytest.mark.parametrize("dim", [2, 3])
def test_an_obstacle_in_a_channel_starts_dry_and_is_refused_outside_its_width(dim):
    """A sill standing on a channel's bed inside the reservoir: the level fill leaves it dry
    (no particle inside, the water over it one layer per d above its top), the depth over it
    is measured from its top; in 3-D an obstacle reaching beyond the channel's width, and any
    obstacle in the coupled model, are refused naming the field."""
    d = 0.02
    sill = {"name": "sill", "x": [-0.4, -0.3], "z": [0.0, 0.06]}
    if dim == 3:
        sill["y"] = [-0.05, 0.05]
    raw = {"name": "channel-sill", "dimensions": dim, "particles": {"d": d},
           "channel": {"width": [[-0.6, 0.1], [0.5, 0.1], [0.5, 0.2], [1.0, 0.2]], "x_gate": 0.0,
                       "reservoir_depth": 0.12},
           "coupling": {"x_interface": 0.35},
           "time": {"t_end": 0.1, "output_interval": 0.05}, "obstacles": [sill],
           "output": {"gauges": {"over": -0.35 if dim == 2 else [-0.35, 0.0]}}}
    case = jaxsph.case_from_dict(raw)
    s = jaxsph.setup(case)
    x = s.initial.position[np.asarray(s.initial.active)]
    assert not bool(obstacles.inside_any(x, s.model.walls.members(obstacles.Obstacles).obstacles).any())
    over = np.asarray((x[:, 0] > -0.4) & (x[:, 0] < -0.3))
    assert int(over.sum()) > 0 and float(np.min(np.asarray(x[over, -1]))) == pytest.approx(0.06 + 0.5 * d)
    assert s.model.walls.members(obstacles.Obstacles).obstacles[0].name == "sill"
    if dim == 3:
        wide = dict(raw, obstacles=[dict(sill, y=[-0.06, 0.05])])
        with pytest.raises(jaxsph.CaseError, match=r"obstacles\[0\] \('sill'\)\.y .* outside the channel"):
            jaxsph.case_from_dict(wide)
    with pytest.raises(jaxsph.CaseError, match="obstacles: the coupled model does not take obstacles"):
        jaxsph.setup_coupled(case)


def test_the_datum_of_no_points_is_empty():
    """A 3-D obstacle case without gauges: the gauges' datum is an empty array, not an
    error (the result's gauge_datum coordinate has length 0)."""
    ob = obstacles.Obstacle(lower=(0.5, -0.02, 0.0), upper=(0.56, 0.02, 0.06))
    z, labels = obstacles.datum(np.zeros((0, 2)), (ob,), np.zeros(0))
    assert z.shape == (0,) and labels == []
    z, labels = obstacles.datum(np.array([[0.53, 0.0], [0.4, 0.0]]), (ob,), np.zeros(2))
    assert z.tolist() == [0.06, 0.0] and labels[1] == "bed"
