"""The wall integrals against brute-force quadrature of their definitions."""
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxsph import kernels, plane_integrals, wall_blocks, walls


def _brute(dim, lam, n=241):
    """Gamma, Sigma, beta1, gamma1 at lam (h = 1) by midpoint sums over the cut-off region."""
    s = (np.arange(n) + 0.5) / n * 4 - 2
    cell = (4 / n) ** dim
    grids = np.meshgrid(*([s] * dim), indexing="ij")
    zeta = grids[-1]
    r = np.sqrt(sum(g**2 for g in grids))
    w = kernels.shape(r, xp=np) / kernels.normalisation(dim, 1.0)
    f = kernels.dkernel_over_r(r, 1.0, dim, xp=np)
    cut = zeta < -lam
    z = np.abs(zeta)
    gam = np.sum(w[cut]) * cell
    beta1 = -np.sum((f * z)[cut]) * cell
    gamma1 = -np.sum((f * z * zeta**2 / np.where(r > 0, r, 1.0) ** 2)[cut]) * cell
    return gam, beta1, gamma1


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("lam", [0.25, 0.5, 1.0, 1.5])
def test_wall_integrals_match_brute_force(dim, lam):
    n = 401 if dim == 2 else 121
    gam, beta1, gamma1 = _brute(dim, lam, n)
    wi = plane_integrals.wall_integrals(jnp.asarray(lam), 1.0, dim)
    # midpoint sums on an n-grid cut at a plane: O(1/n) boundary error
    tol = 3.0 / n
    assert float(wi.volume) == pytest.approx(gam, abs=tol)
    assert float(wi.beta1) == pytest.approx(beta1, abs=tol * 3)
    assert float(wi.gamma1) == pytest.approx(gamma1, abs=tol * 3)


def test_limits_at_the_wall_and_beyond_support():
    for dim in (2, 3):
        wi = plane_integrals.wall_integrals(jnp.asarray([0.0, 2.0, 3.0]), 1.0, dim)
        assert float(wi.volume[0]) == pytest.approx(0.5, abs=1e-9)
        np.testing.assert_allclose(np.asarray(wi)[:, 1:], 0.0, atol=1e-10)


def test_3d_plane_integral_closed_form():
    # Sigma_3(l) = 2 pi int_l^2 W(r) r dr: a polynomial in l, integrated exactly here
    inner = np.polynomial.Polynomial([1, 0, -1.5, 0.75])
    outer = 0.25 * np.polynomial.Polynomial([2, -1]) ** 3
    x = np.polynomial.Polynomial([0, 1])
    ai, ao = (inner * x).integ(), (outer * x).integ()
    for lam in (0.0, 0.3, 0.9, 1.2, 1.8):
        if lam < 1:
            val = ai(1) - ai(lam) + ao(2) - ao(1)
        else:
            val = ao(2) - ao(lam)
        exact = 2 * math.pi * val / math.pi
        assert float(plane_integrals.wall_integrals(jnp.asarray(lam), 1.0, 3).plane) == pytest.approx(exact, abs=1e-10)


@pytest.mark.parametrize("dim", [2, 3])
def test_sigma_is_minus_dgamma_and_derivatives_smooth(dim):
    h = 0.013
    l = jnp.linspace(0.05, 1.95, 37) * h
    vol = lambda x: plane_integrals.wall_integrals(x, h, dim).volume
    dvol = jax.jit(jax.vmap(jax.grad(vol)))(l)
    plane = jax.jit(lambda x: plane_integrals.wall_integrals(x, h, dim).plane)(l)
    np.testing.assert_allclose(dvol, -plane, rtol=1e-6, atol=1e-6 / h)
    # d/dh exists and is finite (h/d is a calibration parameter)
    g = jax.jit(jax.grad(lambda hh: jnp.sum(plane_integrals.wall_integrals(l, hh, dim).beta1)))(h)
    assert np.isfinite(float(g))


@pytest.mark.parametrize("dim", [2, 3])
def test_corner_volume_matches_brute_force(dim):
    n = 401 if dim == 2 else 121
    s = (np.arange(n) + 0.5) / n * 4 - 2
    grids = np.meshgrid(*([s] * dim), indexing="ij")
    r = np.sqrt(sum(g**2 for g in grids))
    w = kernels.shape(r, xp=np) / kernels.normalisation(dim, 1.0)
    for l1, l2 in ((0.5, 0.5), (0.2, 1.1), (1.5, 0.7)):
        cut = (grids[0] < -l1) & (grids[-1] < -l2)
        brute = w[cut].sum() * (4 / n) ** dim
        val = float(plane_integrals.corner_volume(jnp.asarray(l1), jnp.asarray(l2), 1.0, dim))
        assert val == pytest.approx(brute, abs=3.0 / n)
    assert float(plane_integrals.corner_volume(jnp.asarray(0.0), jnp.asarray(0.0), 1.0, dim)) == pytest.approx(0.25, abs=1e-8)


@pytest.mark.parametrize("dim", [2, 3])
def test_corner_gradient_is_the_derivative_of_the_corner_volume(dim):
    """The one-pass analytic gradient against autodiff of Q (float64), also in h
    (h/d is calibrated), including distances behind a wall and beyond 2h."""
    assert jax.config.jax_enable_x64  # conftest: the comparison needs float64
    h = 0.013
    rng = np.random.default_rng(0)
    l1, l2 = (jnp.asarray(rng.uniform(-0.2 * h, 2.3 * h, 500)) for _ in range(2))
    one = jnp.ones_like(l1)
    vol = lambda x, y, hh=h: plane_integrals.corner_volume(x, y, hh, dim)
    a, b = jax.jit(lambda x, y: (jax.jvp(vol, (x, y), (one, 0 * one))[1], jax.jvp(vol, (x, y), (0 * one, one))[1]))(l1, l2)
    g1, g2 = jax.jit(lambda x, y: plane_integrals.corner_volume_gradient(x, y, h, dim))(l1, l2)
    scale = float(jnp.max(jnp.abs(a)))  # ~26 / h: interpolation round-off is ~1e-14 of it
    np.testing.assert_allclose(g1, a, atol=1e-12 * scale)
    np.testing.assert_allclose(g2, b, atol=1e-12 * scale)
    dh = jax.jit(jax.grad(lambda hh: jnp.sum(plane_integrals.corner_volume_gradient(l1, l2, hh, dim)[0])))(h)
    dh_ref = jax.jit(jax.grad(lambda hh: jnp.sum(jax.jvp(lambda x, y: vol(x, y, hh), (l1, l2), (one, 0 * one))[1])))(h)
    assert float(dh) == pytest.approx(float(dh_ref), rel=1e-10)


def test_plane_wall_rejects_zero_normal():
    with pytest.raises(ValueError, match="non-zero"):
        walls.plane_wall([0, 0], [0, 0])


@pytest.mark.parametrize("dim", [2, 3])
def test_near_wall_compaction_equals_full_evaluation(dim):
    """wall_geometry with a near-wall buffer gives the full evaluation's values, both when
    the buffer holds every near-wall particle and when it is too small (the fallback)."""
    rng = np.random.default_rng(3)
    h = 0.01
    box = np.array([0.3, 0.2, 0.15][:dim])
    planes = []
    for a in range(dim):  # a closed box in 2-D; in 3-D three walls and corners (compile time grows with them)
        e = np.eye(dim)[a]
        planes += [walls.plane_wall(np.zeros(dim), e)] + ([walls.plane_wall(box * e, -e)] if dim == 2 else [])
    ws = walls.make_walls(planes, dim, jnp.float32)
    x = jnp.asarray(rng.uniform(0.0, 1.0, (800, dim)) * box, jnp.float32)
    near = int(walls.near_wall_count(x, ws, h))
    # brute force: within 2h of a wall
    xn = np.asarray(x)
    close = (xn < 2 * h) | ((xn > box - 2 * h) if dim == 2 else False)
    expect = int(np.sum(np.any(close, -1)))
    assert near == expect and 0 < near < 800
    full = jax.jit(lambda x: walls.wall_geometry(x, ws, h, dim))(x)
    # the same arithmetic in another fusion: round-off of the 16-term Hermite sums (x 4 tables,
    # 4 corners) only, bounded by 64 float32 ulps of the largest value
    tol = 64 * float(jnp.finfo(jnp.float32).eps)
    scale = {k: float(jnp.max(jnp.abs(v))) for k, v in zip(full.integrals._fields, full.integrals)}
    for cap in (near, near - 1):  # the buffer holds them all; one too few (the fallback)
        got = jax.jit(lambda x: walls.wall_geometry(x, ws, h, dim, cap))(x)
        for k, a, b in zip(full.integrals._fields, full.integrals, got.integrals):
            np.testing.assert_allclose(b, a, rtol=0, atol=tol * scale[k], err_msg=f"{k}, capacity {cap}")
        np.testing.assert_allclose(got.corner_gradient, full.corner_gradient, rtol=0,
                                   atol=tol * float(jnp.max(jnp.abs(full.corner_gradient))))
        far = ~np.any(close, -1)
        assert np.all(np.asarray(got.integrals.volume)[far] == 0.0)


# --- solid blocks beside a stepped channel (3-D expansions) ----------------------
def _expansion_blocks():
    from jaxsph.channels import Channel

    chan = Channel(width=((-1.0, 0.2), (0.0, 0.2), (0.0, 0.6), (1.0, 0.6)))
    return chan.blocks()


def _block_quadrature(p, h, blocks, n=64):
    """Kernel volume inside the blocks around p, by the midpoint rule on the support cube."""
    from jaxsph import kernels

    g = (np.arange(n) + 0.5) / n * 4 * h - 2 * h
    X, Y, Z = np.meshgrid(g, g, g, indexing="ij")
    r = np.sqrt(X**2 + Y**2 + Z**2)
    w = np.asarray(kernels.kernel(jnp.asarray(r), h, 3)) * (4 * h / n) ** 3
    x, y = p[0] + X, p[1] + Y
    inside = np.zeros_like(r, bool)
    for b in blocks:
        yf = -b.face[1] / b.face[0][1]  # face plane y = yf
        ycap = -b.cap[1] / b.cap[0][1]
        lo_y, hi_y = min(yf, ycap), max(yf, ycap)
        sel = (y > lo_y) & (y < hi_y)
        if b.hi is not None:
            sel &= x < b.hi[1]
        if b.lo is not None:
            sel &= x > b.lo[1]
        inside |= sel
    return float(np.sum(w[inside]))


def _block_terms(blocks, h, pts):
    """The blocks' volume, gradient and face weights at ``pts`` (N, 3), in one jitted program."""
    from types import SimpleNamespace

    from jaxsph import wall_blocks

    def terms(x):
        g = wall_blocks.block_geometry(x, blocks, h, 3)
        return g.volume, g.extra_gradient, g.face_weight

    volume, extra_gradient, face_weight = jax.jit(terms)(jnp.asarray(pts))
    return SimpleNamespace(volume=volume, extra_gradient=extra_gradient, face_weight=face_weight)


def test_block_volume_matches_quadrature_at_a_step_and_gradient_is_its_derivative():
    """The signed-quadrant volumes (jaxsph.wall_blocks) against direct integration of
    the kernel over the solid beside an expansion from 0.2 to 0.6 m at x = 0, at points
    in the narrow reach, at the convex edge, in front of the step face, and in the
    concave corner of the step face and the wide wall; and -grad of the volume (autodiff)
    against the gradient the walls use."""
    from jaxsph import wall_blocks

    blocks = _expansion_blocks()
    h = 0.04
    pts = np.array([[-0.5, 0.08, 0.0],   # narrow reach, 0.02 from its wall
                    [-0.02, 0.09, 0.0],  # just upstream of the convex edge
                    [0.03, 0.12, 0.0],   # beside the edge, downstream, in front of the step face
                    [0.05, 0.25, 0.0],   # in front of the step face
                    [0.02, 0.28, 0.0],   # concave corner of step face and wide wall
                    [0.5, 0.0, 0.0]])    # far from every block
    geo = _block_terms(blocks, h, pts)
    for p, v in zip(pts, np.asarray(geo.volume)):
        # midpoint rule on 64^3 nodes, the kernel cut by a face inside a cell: ~1e-4 absolute
        assert v == pytest.approx(_block_quadrature(p, h, blocks), abs=5e-4), p  # measured <= 1.2e-4
    vol = lambda x: jnp.sum(wall_blocks.block_geometry(x, blocks, h, 3).volume)
    g = jax.jit(jax.grad(vol))(jnp.asarray(pts))
    np.testing.assert_allclose(np.asarray(geo.extra_gradient), -np.asarray(g), rtol=1e-6, atol=1e-6 / h)
    # omega: 1 along a face far from its ends, 0 behind it
    w = np.asarray(geo.face_weight)
    assert w[0].max() == pytest.approx(1.0, abs=1e-6) and w[5].max() == 0.0
    assert bool(wall_blocks.inside_any(jnp.asarray([[-0.5, 0.15, 0.0]]), blocks)[0])
    assert not bool(wall_blocks.inside_any(jnp.asarray(pts), blocks).any())


def test_a_tapered_channels_wall_gradient_is_the_gradient_of_the_volume_it_counts():
    """Beside a taper's vertex with the widest reach (and along the taper, and at its
    vertex with the narrow reach) the walls' corner gradient is the autodiff gradient of
    the cut-off volume the walls count: the right-angle corners, less the blocks, plus the
    bed's corner with each face weighted by omega. Without grad omega in the last term
    (omega falls from 1 to 0 past the vertex) the wall force is no gradient there and a
    lake at rest circulates along the bed corner (docs/physics.md, "Channels")."""
    from jaxsph import wall_blocks
    from jaxsph.channels import Channel

    chan = Channel(width=((0.0, 0.16), (0.06, 0.16), (0.14, 0.10), (0.2, 0.10)))
    planes = [walls.plane_wall(p, n) for _, p, n in chan.walls(3)]
    ws = walls.make_walls(planes, 3, jnp.float64, (wall_blocks.Blocks(tuple(chan.blocks())),))
    h = 0.013
    x = np.concatenate([np.linspace(0.035, 0.09, 12), [0.12, 0.135, 0.145, 0.16]])
    y = np.asarray(chan.width_at(x)) / 2 - 0.006  # 0.006 m from the side wall (in y)
    pts = np.concatenate([np.stack([x, y, np.full_like(x, z)], -1) for z in (0.005, 0.012)])
    pts = jnp.asarray(np.concatenate([pts, pts * np.array([1.0, -1.0, 1.0])]))  # both sides
    wn = np.asarray(ws.normals)
    corners = walls.corner_pairs(ws)

    def counted(r):
        l = walls.wall_distances(r, ws)
        bg = wall_blocks.block_geometry(r, ws.members(wall_blocks.Blocks).blocks, h, 3)
        total = sum(plane_integrals.corner_volume(l[:, a], l[:, b], h, 3) for a, b in corners)
        total = total - bg.volume
        for a in range(len(wn)):
            for f, n_f in enumerate(bg.face_normals):
                if abs(float(wn[a] @ n_f)) < walls.ORTHOGONAL_TOL:
                    q = plane_integrals.corner_volume(l[:, a], jnp.maximum(bg.face_distance[:, f], 0.0), h, 3)
                    total = total + bg.face_weight[:, f] * q
        return jnp.sum(total)

    want = np.asarray(jax.jit(jax.grad(counted))(pts))
    got = np.asarray(jax.jit(lambda r: walls.wall_geometry(r, ws, h, 3).corner_gradient)(pts))
    blocks = ws.members(wall_blocks.Blocks).blocks
    w = np.asarray(jax.jit(lambda r: wall_blocks.block_geometry(r, blocks, h, 3).face_weight)(pts))
    assert ((w > 0.05) & (w < 0.95)).any()  # omega changes among these points
    # the tables' Hermite interpolation is differentiated exactly either way: round-off
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-9 / h)


def test_near_wall_compaction_with_blocks_equals_full_evaluation():
    """The near-wall buffer with a stepped channel's blocks: the same values as the full
    evaluation (a buffer too small falls back to that evaluation itself, as without
    blocks: test_near_wall_compaction_equals_full_evaluation)."""
    from jaxsph.channels import Channel

    chan = Channel(width=((-1.0, 0.2), (0.0, 0.2), (0.0, 0.6), (1.0, 0.6)))
    planes = [walls.plane_wall(p, n) for _, p, n in chan.walls(3)]
    ws = walls.make_walls(planes, 3, jnp.float64, (wall_blocks.Blocks(tuple(chan.blocks())),))
    rng = np.random.default_rng(3)
    n = 400
    x = np.stack([rng.uniform(-0.9, 0.9, n), rng.uniform(-0.09, 0.09, n), rng.uniform(0.005, 0.3, n)], -1)
    wide = x[:, 0] > 0
    x[wide, 1] *= 3.0  # inside the local width on both sides of the step
    x = jnp.asarray(x)
    h = 0.03
    full = jax.jit(lambda x: walls.wall_geometry(x, ws, h, 3))(x)
    near = int(walls.near_wall_count(x, ws, h))
    assert 0 < near < n
    for cap in (near + 10,):
        got = jax.jit(lambda x: walls.wall_geometry(x, ws, h, 3, cap))(x)
        np.testing.assert_allclose(got.corner_gradient, full.corner_gradient, rtol=1e-12, atol=1e-12)
        for a, b in zip(got.integrals, full.integrals):
            np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12)
        fa, fb = got.faces, full.faces
        np.testing.assert_array_equal(fa[0], fb[0])
        np.testing.assert_allclose(fa[2], fb[2], rtol=1e-12, atol=1e-12)  # weights
        for a, b in zip(fa[3], fb[3]):
            np.testing.assert_allclose(a * (fb[2] > 0), b * (fb[2] > 0), rtol=1e-12, atol=1e-12)


def test_the_blocks_terms_of_the_particles_within_their_reach_alone_equal_the_full_evaluation():
    """A stepped channel's blocks evaluated only for the particles within reach of a block
    (wall_blocks.within_reach, compacted into the Blocks' capacity slots): the same wall geometry
    as evaluating them for every particle, with or without the near-wall buffer around it;
    a block buffer too small falls back to the full evaluation (the same values). The
    particles beyond reach (most of them here) have no block term at all in the full
    evaluation: weight 0, and no extra gradient."""
    from jaxsph import wall_blocks
    from jaxsph.channels import Channel

    chan = Channel(width=((-1.0, 0.2), (0.0, 0.2), (0.0, 0.6), (0.5, 0.6), (0.7, 0.4), (1.0, 0.4)))
    planes = [walls.plane_wall(p, n) for _, p, n in chan.walls(3)]
    ws = walls.make_walls(planes, 3, jnp.float64, (wall_blocks.Blocks(tuple(chan.blocks())),))
    rng = np.random.default_rng(5)
    n = 600
    x = rng.uniform(-0.95, 0.95, n)
    y = rng.uniform(-0.5, 0.5, n) * (np.asarray(chan.width_at(x)) - 0.01)
    pts = jnp.asarray(np.stack([x, y, rng.uniform(0.005, 0.1, n)], -1))
    h = 0.03
    reach = np.asarray(wall_blocks.within_reach(pts, ws.members(wall_blocks.Blocks).blocks, h))
    assert 0 < reach.sum() < n // 2
    full = jax.jit(lambda p: walls.wall_geometry(p, ws, h, 3))(pts)
    assert np.all(np.asarray(full.faces[2])[~reach] == 0.0)  # no block weight beyond reach
    near = int(walls.near_wall_count(pts, ws, h))
    for cap, blocks_cap in ((near + 10, int(reach.sum()) + 5), (None, 3)):
        sized = ws._replace(solids=(wall_blocks.Blocks(ws.solids[0].blocks, capacity=blocks_cap),))
        got = jax.jit(lambda p: walls.wall_geometry(p, sized, h, 3, cap))(pts)
        np.testing.assert_allclose(got.corner_gradient, full.corner_gradient, rtol=1e-12, atol=1e-12)
        for a, b in zip(got.integrals, full.integrals):
            np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(got.faces[2], full.faces[2], rtol=1e-12, atol=1e-12)  # weights
        for a, b in zip(got.faces[3], full.faces[3]):  # face integrals, where they carry weight
            np.testing.assert_allclose(a * (full.faces[2] > 0), b * (full.faces[2] > 0), rtol=1e-12, atol=1e-12)
    # the static buffer holds a lattice (d = 0.01 m, h = 1.3 d) filling the channel, and is
    # well below its count (what the compaction saves)
    d = 0.01
    lat = np.stack(np.meshgrid(np.arange(-0.995, 1.0, d), np.arange(-0.295, 0.3, d),
                               np.arange(0.005, 0.1, d), indexing="ij"), -1).reshape(-1, 3)
    lat = lat[np.abs(lat[:, 1]) < np.asarray(chan.width_at(lat[:, 0])) / 2]
    cap = wall_blocks.capacity(ws.members(wall_blocks.Blocks).blocks, d, 1.3 * d, (-1.0, -0.3, 0.0), (1.0, 0.3, 0.1))
    blocks = ws.members(wall_blocks.Blocks).blocks
    within = int(np.sum(np.asarray(wall_blocks.within_reach(jnp.asarray(lat), blocks, 1.3 * d))))
    assert within <= cap < lat.shape[0] // 2, (within, cap, lat.shape[0])


def test_contact_velocity_limits_only_the_approach_to_a_wall():
    """No-penetration at contact: the drift may bring a particle no closer than l_c to a
    plane; receding, tangential and far particles keep their velocity exactly, one already
    inside l_c stops approaching but is not pushed out."""
    w = walls.make_walls([walls.plane_wall([0, 0, 0], [0, 0, 1])], 3, jnp.float64)
    l_c, dt = 0.002, 1e-3
    pos = jnp.asarray([[0, 0, 0.05], [0, 0, 0.0025], [0, 0, 0.0025], [0, 0, 0.001], [0, 0, 0.0021]])
    vel = jnp.asarray([[1.0, 0, -3.0], [0.5, 0.2, -2.0], [0.5, 0.2, 0.3], [0.3, 0, -1.0], [0, 0, -0.05]])
    out = np.asarray(walls.contact_velocity(pos, vel, w, l_contact=l_c, dt=dt))
    np.testing.assert_array_equal(out[0], vel[0])  # far: more than |v| dt from l_c
    np.testing.assert_allclose(out[1], [0.5, 0.2, -0.5], rtol=1e-12)  # stops exactly at l_c
    np.testing.assert_array_equal(out[2], vel[2])  # receding
    np.testing.assert_array_equal(out[3], [0.3, 0, 0])  # inside l_c: approach removed, no push
    np.testing.assert_array_equal(out[4], vel[4])  # slow enough to stay outside l_c
    lo = np.asarray(pos[:, 2]) + dt * out[:, 2]
    assert np.all(lo >= min(l_c, 0.001) - 1e-15)


def test_contact_velocity_keeps_particles_out_of_a_width_steps_block():
    """No-penetration at a contraction's faces (wall_blocks.contact_velocity): the block
    beside a narrow reach x > 20 m, 0.1 < y < 0.4 m. A particle flowing at the end face
    stops at l_c from it, one in front of the opening passes, one beside the narrow side
    face stops approaching it (its u kept), one further than the drift from both faces
    keeps its velocity exactly; and no particle that moves less than l_c per drift ends
    inside the block, at the convex edge included."""
    from jaxsph import wall_blocks

    block = wall_blocks.Block(face=((0.0, -1.0, 0.0), -0.1), lo=((1.0, 0.0, 0.0), 20.0), hi=None,
                              cap=((0.0, -1.0, 0.0), -0.4))
    l_c, dt = 0.005, 1e-3
    pos = jnp.asarray([[19.994, 0.15, 0.05], [19.994, 0.05, 0.05], [21.0, 0.097, 0.05], [19.99, 0.093, 0.05]])
    vel = jnp.asarray([[2.0, 0.3, 0.0], [2.0, 0.0, 0.0], [0.8, 1.0, 0.0], [2.0, 0.5, 0.0]])
    out = np.asarray(wall_blocks.contact_velocity(pos, vel, [block], l_contact=l_c, dt=dt))
    np.testing.assert_allclose(out[0], [1.0, 0.3, 0.0], rtol=1e-12)  # reaches x = 20 - l_c exactly
    np.testing.assert_array_equal(out[1], vel[1])  # into the narrow reach: no face in the way
    np.testing.assert_allclose(out[2], [0.8, 0.0, 0.0], atol=1e-12)  # inside l_c of the side face
    np.testing.assert_array_equal(out[3], vel[3])  # 1 cm upstream, 7 mm in: neither face reached
    rng = np.random.default_rng(0)
    p = np.c_[20.0 + rng.uniform(-0.02, 0.0, 4000), rng.uniform(0.08, 0.12, 4000), np.full(4000, 0.05)]
    out_of = ~np.asarray(wall_blocks.inside_any(jnp.asarray(p), [block]))
    v = rng.normal(size=(4000, 3))
    v *= (0.9 * l_c / dt) * rng.uniform(size=(4000, 1)) / np.linalg.norm(v, axis=1, keepdims=True)
    drifted = p + dt * np.asarray(wall_blocks.contact_velocity(jnp.asarray(p), jnp.asarray(v), [block],
                                                               l_contact=l_c, dt=dt))
    assert out_of.all()
    assert not np.asarray(wall_blocks.inside_any(jnp.asarray(drifted), [block])).any()
    # without the condition some would have entered (the test can fail)
    assert np.asarray(wall_blocks.inside_any(jnp.asarray(p + dt * v), [block])).any()


def test_the_near_wall_buffer_grows_with_its_content():
    """A dam break spreads over its bed: more particles come within 2h of it than the set-up's
    near-wall buffer holds (walls.wall_geometry would fall back to every particle). The run
    grows the buffer after an output and goes on with the compacted tables; since those are
    the full evaluation's arithmetic fused differently (the compaction test above), the run
    ends where the run without a buffer ends, to round-off grown through the flow (float64)."""
    import dataclasses

    from jaxsph import cases, simulate

    raw = cases.load_case("ritter").with_overrides(d=0.01, t_end=0.09).raw
    raw["time"].update(output_interval=0.03, precision="float64")
    case = cases.case_from_dict(raw)
    s = simulate.setup(case)
    n = s.initial.position.shape[0]
    runs = {}
    for cap in (40, None):  # 40 slots: fewer than the bed's first layer; None: no buffer, every particle
        s_cap = dataclasses.replace(s, model=dataclasses.replace(s.model, wall_capacity=cap))
        runs[cap] = simulate.run(case, setup_=s_cap, return_state=True)
    (ds, st), (_, ref) = runs[40], runs[None]
    grown = ds.attrs["near_wall_slots"]
    assert 40 < grown < n
    near = int(walls.near_wall_count(st.position, s.model.walls, s.model.h_over_d_max * s.model.d))
    assert near <= grown  # the last outputs ran with every near-wall particle in the buffer
    # float64 round-off of a position (~1e-16 m) grown through the run at the dam break's measured
    # rate, an e-fold every 120 steps (benchmarks/chaos.py, RESULTS.md); measured: equal bit for bit
    bound = 1e-16 * np.exp(ds.attrs["n_steps"] / 120)
    np.testing.assert_allclose(np.asarray(st.position), np.asarray(ref.position), rtol=0, atol=bound)


def test_a_corner_at_any_angle_has_the_kernel_volume_of_its_sector():
    """The corner table of two vertical planes whose normals meet at cos phi (a tapered
    side wall and an end plane): at the corner line itself the kernel volume behind both is
    the sector's share (pi - phi) / (2 pi) of the kernel (exact), at phi -> 90 degrees the
    right-angle table (to 1e-8, its Richardson-extrapolated trapezoid sums), and its gradient
    is the derivative of its interpolant."""
    from jaxsph import plane_integrals

    for c in (0.3, -0.4, 0.05):
        v = float(plane_integrals.corner_volume(jnp.asarray(0.0), jnp.asarray(0.0), 1.0, 3, c))
        assert v == pytest.approx((math.pi - math.acos(c)) / (2 * math.pi), abs=1e-7)
        g = plane_integrals.corner_volume_gradient(jnp.asarray(0.3), jnp.asarray(0.45), 0.5, 3, c)
        auto = jax.grad(lambda a: plane_integrals.corner_volume(a, jnp.asarray(0.45), 0.5, 3, c))(jnp.asarray(0.3))
        assert float(g[0]) == pytest.approx(float(auto), rel=1e-9)
    near = plane_integrals.wedge_table(1e-12, 3)
    for a, b in zip(near, plane_integrals.corner_table(3)):
        np.testing.assert_allclose(a, b, atol=1e-8)


def _tapered_quadrature(p, h, width, n=96):
    """Kernel volume of the solid beside a channel of piecewise-linear ``width`` ((x, b), ...)
    up to its widest half-width, around p, by the midpoint rule on the support cube."""
    from jaxsph import kernels

    g = (np.arange(n) + 0.5) / n * 4 * h - 2 * h
    X, Y, Z = np.meshgrid(g, g, g, indexing="ij")
    w = np.asarray(kernels.kernel(jnp.asarray(np.sqrt(X**2 + Y**2 + Z**2)), h, 3)) * (4 * h / n) ** 3
    xs, bs = zip(*width)
    half = 0.5 * np.interp(p[0] + X, xs, bs)
    y = np.abs(p[1] + Y)
    return float(np.sum(w[(y > half) & (y < 0.5 * max(bs))]))


def test_tapered_blocks_match_quadrature_and_the_gradient_is_their_derivative():
    """A 3-D channel narrowing linearly from 0.5 to 0.2 m over 0.4 m between two straight
    reaches: the blocks beside it (side faces at an angle to x, their corner tables at that
    angle) against direct integration at points along the taper, at its two vertices (a
    concave and a convex change of direction) and in the straight reaches; -grad of the
    volume (autodiff) against the walls' gradient; no end face where the blocks continue
    each other at the same width or a taper meets the widest reach. Midpoint rule on 96^3 nodes with faces cutting cells:
    ~1e-4 absolute (as for the steps' blocks)."""
    from jaxsph import wall_blocks
    from jaxsph.channels import Channel

    width = ((-1.0, 0.5), (-0.2, 0.5), (0.2, 0.2), (1.0, 0.2))
    blocks = tuple(Channel(width=width).blocks())
    assert len(blocks) == 4 and all(len(b.faces()) == 1 for b in blocks)  # side faces only: the walls run on
    h = 0.04
    pts = np.array([[-0.22, 0.22, 0.0],  # the wide reach just upstream of the taper (concave vertex)
                    [-0.19, 0.22, 0.0],  # at the taper's start, in front of its face
                    [0.0, 0.15, 0.0],    # along the taper
                    [0.0, -0.16, 0.0],   # the other side
                    [0.19, 0.08, 0.0],   # at the taper's end (convex vertex)
                    [0.23, 0.08, 0.0],   # the narrow reach just downstream
                    [0.6, 0.0, 0.0]])    # far from every wall
    geo = _block_terms(blocks, h, pts)
    for p, v in zip(pts, np.asarray(geo.volume)):
        assert v == pytest.approx(_tapered_quadrature(p, h, width), abs=5e-4), p
    vol = lambda x: jnp.sum(wall_blocks.block_geometry(x, blocks, h, 3).volume)
    g = jax.jit(jax.grad(vol))(jnp.asarray(pts))
    np.testing.assert_allclose(np.asarray(geo.extra_gradient), -np.asarray(g), rtol=1e-6, atol=1e-6 / h)
    assert np.abs(np.asarray(g)[2]).max() > 1.0  # the taper's face pushes there


@pytest.mark.parametrize("dim", [2, 3])
def test_eq9_eddy_friction_of_a_particle_nearer_than_d_over_2_is_the_first_layer_s(dim):
    """Eq. (9)'s wall gap l_b is at least d/2, a particle's own half-size: a particle sliding
    along a plane bed at any l between the contact distance (0.1 d) and d/2 is rubbed as the
    first lattice layer is, times only the kernel's own continuum factor tangential_factor(l)
    / tangential_factor(d/2) (<= 1.44 at 0.1 d; with l_b = l it was 36 times); beyond d/2
    the term is Eq. (9)'s bvis d^2 |v| / l^2 exactly, and the laminar term keeps its 1/l down
    to 0.1 d (Poiseuille's wall stress)."""
    d = 0.02
    w = walls.make_walls([walls.plane_wall([0.0] * dim, [0.0] * (dim - 1) + [1.0])], dim, jnp.float64)
    fractions = np.array([0.1, 0.2, 0.3, 0.4, 0.5, 0.75, 1.0, 1.5])
    pos = np.zeros((fractions.size, dim))
    pos[:, -1] = fractions * d
    vel = np.zeros_like(pos)
    vel[:, 0] = 1.5
    pos, vel = jnp.asarray(pos), jnp.asarray(vel)

    def friction(bvis, nu_laminar):
        geom = walls.wall_geometry(pos, w, d, dim)
        a = walls.wall_acceleration(geom, vel, jnp.full(len(pos), 1000.0), jnp.zeros(len(pos)), w, d=d, dim=dim,
                                    gravity=jnp.zeros(dim), bvis=bvis, nu_laminar=nu_laminar, kappa=1.0,
                                    velocity_eps=1e-12)
        return -np.asarray(a[:, 0])

    f = np.array([float(walls.tangential_factor(*(lambda wi: (wi.beta1, wi.gamma1))(
        walls.wall_integrals(jnp.asarray(fr * d), d, dim)), dim)) for fr in fractions])
    eddy = friction(1e-3, 0.0)
    first = eddy[fractions == 0.5][0]
    near = fractions <= 0.5
    np.testing.assert_allclose(eddy[near] / first, f[near] / f[fractions == 0.5][0], rtol=1e-10)
    assert np.all(eddy[near] <= 1.45 * first)
    np.testing.assert_allclose(eddy[~near], 1e-3 * d**2 * 1.5 / (fractions[~near] * d) ** 2 * f[~near] * 1.5,
                               rtol=1e-10)
    laminar = friction(0.0, 1e-3)
    np.testing.assert_allclose(laminar, 1e-3 / (fractions * d) * f * 1.5, rtol=1e-10)
