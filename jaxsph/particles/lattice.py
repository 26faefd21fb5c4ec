"""Initial particle sets: fluid blocks filled on a cubic lattice of spacing d at
hydrostatic density (the gate is removed at t = 0, so a reservoir starts at rest
with p = rho0 g (surface - z))."""
from __future__ import annotations

import numpy as np

from ..physics import eos


def block_shape(lower, upper, d: float) -> np.ndarray:
    """Particles along each axis of :func:`block_lattice`'s box (its count without its positions)."""
    return np.maximum(1, np.floor((np.asarray(upper, float) - np.asarray(lower, float)) / d + 1e-6).astype(int))


def fluid_count(blocks, dim: int, d: float) -> int:
    """How many particles :func:`fluid_particles` makes, without making them."""
    axes = ["x", "y", "z"] if dim == 3 else ["x", "z"]
    return int(sum(np.prod(block_shape([b[a][0] for a in axes], [b[a][1] for a in axes], d).astype(float))
                   for b in blocks))


def block_lattice(lower, upper, d: float) -> tuple[np.ndarray, np.ndarray]:
    """Cell-centred lattice in the box [lower, upper] (m); returns positions (n, D)
    and the block's top z (the lattice's free surface, whole layers).

    Only whole cells that fit are filled (a block that is not a multiple of d is
    filled from its lower corner and comes out smaller): rounding up would put
    the last particle closer than d/2 to a wall at the block's upper face.
    """
    lower = np.asarray(lower, float)
    counts = block_shape(lower, upper, d)
    axes = [lower[a] + (np.arange(counts[a]) + 0.5) * d for a in range(len(lower))]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, len(lower))
    return grid, lower[-1] + counts[-1] * d


def fluid_particles(blocks, dim: int, d: float, *, rho0, c_s, gamma, g, jitter=0.0, seed=0):
    """Positions, velocities, densities of all fluid blocks (float64 numpy).

    jitter: uniform perturbation of each coordinate in [-jitter/2, jitter/2] d,
    seeded (realisations of the initial lattice differ only by ``seed``).
    """
    pos, vel, rho = [], [], []
    axes = ["x", "y", "z"] if dim == 3 else ["x", "z"]
    for block in blocks:
        lo = [block[a][0] for a in axes]
        hi = [block[a][1] for a in axes]
        p, top = block_lattice(lo, hi, d)
        pos.append(p)
        v = np.zeros_like(p) if block.get("velocity") is None else np.broadcast_to(
            np.asarray(block["velocity"], float), p.shape).copy()
        vel.append(v)
        rho.append(np.asarray(eos.hydrostatic_density(top - p[:, -1], rho0, c_s, gamma, g, xp=np)))
    return jittered(np.concatenate(pos), d, jitter, seed), np.concatenate(vel), np.concatenate(rho)


def jittered(pos, d: float, jitter: float = 0.0, seed: int = 0):
    """Positions with every coordinate perturbed uniformly in [-jitter/2, jitter/2] d (seeded)."""
    if jitter <= 0:
        return pos
    rng = np.random.default_rng(seed)
    return pos + (rng.random(pos.shape) - 0.5) * jitter * d
