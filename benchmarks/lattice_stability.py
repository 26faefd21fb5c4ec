"""Is a resting lattice a steady state? The cubic lattice against a staggered one, with and without walls.

A 2-D lake ``--level`` deep over a level bed, 1.8 m long, at particle size ``--d``, either periodic in
x (no end walls: only the bed and the free surface) or closed by two vertical end walls (a box). Each
starts from the lattice the cases fill (``cubic``: rows of particles stacked square, d apart) or from
the same particles with alternate rows shifted by +d/4 and -d/4 along x (``staggered``: every row d/2
off its neighbours, a centred-rectangular lattice of the same count and density; the shift keeps every
particle at least d/4 from an end wall). ``--rounds R`` runs R damped runs of ``--interval`` s first,
the velocities set to zero after each (kinetic damping), then the free run of ``--t-end`` s.

Prints, per lattice and domain, the largest particle drift (in d) at each quarter of the free run, the
first output at which it exceeds d/10, the mean drift, the rms speed, the largest drift away from the
end walls, and where the largest drifts start. Then the discrete lattice's second moment
M_zz = -sum_j V_j z_ij^2 W'_ij/r_ij at the first column beside a vertical wall against the interior's and
against the continuum's share 1 - Gamma(l) that the walls' tangential support assumes
(``walls.tangential_wall_support``).

    python benchmarks/lattice_stability.py                     # periodic and closed, both lattices
    python benchmarks/lattice_stability.py --domain closed --lattice staggered --rounds 10
"""
from __future__ import annotations

import argparse
import dataclasses
import time

import jax.numpy as jnp
import numpy as np

import jaxsph
from jaxsph import cases, kernels
from jaxsph.plane_integrals import wall_integrals
from jaxsph.setups import setup
from lake_relaxation import damped_rounds

LENGTH = 1.8


def lake(d: float, level: float, t_end: float, output_interval: float, periodic: bool, snapshots: bool):
    walls = ["z_lower"] if periodic else ["x_lower", "x_upper", "z_lower"]
    return cases.case_from_dict({
        "name": "lake-at-rest", "dimensions": 2, "particles": {"d": d}, "physics": {"side_walls": "off"},
        "time": {"t_end": t_end, "output_interval": output_interval},
        "domain": {"x": [0.0, LENGTH], "z": [0.0, 2.0 * level], "walls": walls, "periodic_x": periodic},
        "fluid": [{"x": [0.0, LENGTH], "z": [0.0, level]}],
        "output": {"snapshots": snapshots, "gauges": {"G1": 0.3}, "profile_points": 91}})


def staggered(state, d: float):
    """The same particles with alternate rows shifted by +-d/4 along x (rows counted from the bed)."""
    x = np.asarray(state.position)
    row = np.round(x[:, -1] / d - 0.5).astype(int)
    shifted = x.copy()
    shifted[:, 0] += np.where(row % 2 == 1, 0.25 * d, -0.25 * d)
    shifted = np.where(np.asarray(state.active)[:, None], shifted, x)
    return dataclasses.replace(state, position=jnp.asarray(shifted, state.position.dtype))


def drift_in_d(ds, d: float, periodic: bool):
    p = ds.particle_position.values
    dp = p - p[:1]
    if periodic:
        dp[..., 0] = (dp[..., 0] + 0.5 * LENGTH) % LENGTH - 0.5 * LENGTH
    return np.linalg.norm(dp, axis=-1) / d, p[0]


def run_one(a, lattice: str, periodic: bool):
    d = a.d
    damped = lake(d, a.level, a.interval, a.interval, periodic, False)
    s = setup(damped)
    state = staggered(s.initial, d) if lattice == "staggered" else s.initial
    t0 = time.perf_counter()
    state, _ = damped_rounds(damped, s, state, a.rounds, d)
    free = lake(d, a.level, a.t_end, a.t_end / 4, periodic, True)
    ds = jaxsph.run(free, setup_=dataclasses.replace(setup(free), initial=state))
    drift, p0 = drift_in_d(ds, d, periodic)
    largest = drift.max(1)
    over = np.nonzero(largest > 0.1)[0]
    v_rms = np.sqrt(2.0 * ds.kinetic_energy.values[-1] / float(ds.total_mass[0]))
    away = (p0[:, 0] > 5 * d) & (p0[:, 0] < LENGTH - 5 * d)
    worst = np.argsort(drift[-1])[-4:]
    name = f"{lattice}, {'periodic' if periodic else 'closed'}" + (f", {a.rounds} damped rounds" if a.rounds else "")
    print(f"{name} ({time.perf_counter() - t0:.0f} s): largest drift (d) at t = {ds.time.values.round(2).tolist()} s: "
          f"{largest.round(3).tolist()}; first > d/10 at "
          f"{'never' if over.size == 0 else f'{float(ds.time[over[0]]):.2f} s'}; mean at the end {drift[-1].mean():.3f} d; "
          f"largest 5 d or more from the end walls {drift[-1, away].max():.3f} d; v_rms at the end {v_rms:.4f} m/s; "
          f"largest start at (x, z) m {[(round(float(p0[i, 0]), 3), round(float(p0[i, 1]), 3)) for i in worst]}")


def wall_moments(h_over_d: float):
    """M_zz of a square lattice (spacing 1, h = h_over_d) in its interior and in its first column
    beside a vertical wall at x = 0, against the continuum's 1 - Gamma(l)."""
    h = h_over_d
    k = np.arange(-8, 9)
    gx, gz = np.meshgrid(k + 0.5, k.astype(float), indexing="ij")
    full = np.stack([gx.ravel(), gz.ravel()], -1)

    def m_zz(points, centre):
        r = points - centre
        dist = np.hypot(r[:, 0], r[:, 1])
        keep = dist > 1e-9
        return float(-(np.asarray(kernels.dkernel_over_r(dist[keep], h, 2, xp=np)) * r[keep, 1] ** 2).sum())

    interior = m_zz(full, np.array([0.5, 0.0]))
    first = m_zz(full[full[:, 0] > 0], np.array([0.5, 0.0]))
    gamma = float(wall_integrals(np.array(0.5), h, 2).volume)
    print(f"square lattice, h/d = {h_over_d}: M_zz interior {interior:.4f}; first column beside a vertical wall "
          f"{first:.4f} (the lattice misses {1 - first / interior:.4f} of it), the continuum's Gamma(d/2) = {gamma:.4f}; "
          f"the first column's vertical pressure support with the walls' tangential support "
          f"M_zz / (1 - Gamma) = {first / (1 - gamma):.4f}, {first / (1 - gamma) / interior - 1:+.2%} of the interior's")


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--d", type=float, default=0.02)
    ap.add_argument("--level", type=float, default=0.15)
    ap.add_argument("--t-end", type=float, default=2.0, help="s of the free run")
    ap.add_argument("--rounds", type=int, default=0, help="damped runs before the free one")
    ap.add_argument("--interval", type=float, default=0.1, help="s per damped run")
    ap.add_argument("--domain", choices=["periodic", "closed", "both"], default="both")
    ap.add_argument("--lattice", choices=["cubic", "staggered", "both"], default="both")
    a = ap.parse_args()
    for periodic in {"periodic": [True], "closed": [False], "both": [True, False]}[a.domain]:
        for lattice in ["cubic", "staggered"] if a.lattice == "both" else [a.lattice]:
            run_one(a, lattice, periodic)
    wall_moments(1.0)


if __name__ == "__main__":
    main()
