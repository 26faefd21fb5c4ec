"""A 2-D lake at rest after a damped pre-run: does a relaxed lattice keep its particles within d/10?

Level water ``--level`` deep over a level bed in a closed 1.8 m channel at particle size ``--d``.
First ``--rounds`` runs of ``--interval`` s each, the velocities set to zero after each (kinetic
damping: the lattice settles without the energy it gains); then the free run of ``--t-end`` s from
the settled state. Prints the largest move of each damped round (in d), and for the free run the
largest particle drift at each output, the mean drift at its end, the rms speed and the particles
that drift most (start x, z in m; drift in d). ``--rounds 0``: the unrelaxed lattice, the reference.

    python benchmarks/lake_relaxation.py --rounds 0            # the lattice as a case fills it
    python benchmarks/lake_relaxation.py --rounds 30           # 3 s of damping first
"""
from __future__ import annotations

import argparse
import dataclasses
import time

import jax.numpy as jnp
import numpy as np

import jaxsph
from jaxsph import cases
from jaxsph.setups import setup


def lake(d: float, level: float, t_end: float, output_interval: float, snapshots: bool):
    return cases.case_from_dict({
        "name": "lake-at-rest", "dimensions": 2, "particles": {"d": d},
        "time": {"t_end": t_end, "output_interval": output_interval}, "physics": {"side_walls": False},
        "output": {"snapshots": snapshots, "gauges": {"G1": 0.3}, "profile_points": 91},
        "channel": {"bed": [[0.0, 0.0], [1.8, 0.0]], "x_gate": 0.9, "reservoir_depth": level,
                    "tailwater_depth": level, "downstream": "wall"}})


def damped_rounds(case, setup_, state, rounds: int, d: float):
    """``rounds`` runs of ``case`` (its t_end each) from ``state``, the velocities set to zero after
    each (kinetic damping); returns the last state and each round's largest move (in d)."""
    moves = []
    for _ in range(rounds):
        _, end = jaxsph.run(case, setup_=dataclasses.replace(setup_, initial=state), return_state=True)
        moves.append(float(np.max(np.linalg.norm(np.asarray(end.position - state.position), axis=1))) / d)
        state = dataclasses.replace(end, velocity=jnp.zeros_like(end.velocity))
    return state, moves


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--d", type=float, default=0.01)
    ap.add_argument("--level", type=float, default=0.15)
    ap.add_argument("--rounds", type=int, default=10, help="damped runs before the free one")
    ap.add_argument("--interval", type=float, default=0.1, help="s per damped run")
    ap.add_argument("--t-end", type=float, default=2.0, help="s of the free run")
    a = ap.parse_args()
    d = a.d
    damped = lake(d, a.level, a.interval, a.interval, False)
    s, t0 = setup(damped), time.perf_counter()
    state, moves = damped_rounds(damped, s, s.initial, a.rounds, d)
    print(f"{a.rounds} damped rounds of {a.interval} s ({time.perf_counter() - t0:.0f} s): largest move per "
          f"round (d) {np.round(moves, 3).tolist()}")
    free = lake(d, a.level, a.t_end, a.t_end / 4, True)
    ds = jaxsph.run(free, setup_=dataclasses.replace(setup(free), initial=state))
    p = ds.particle_position.values
    drift = np.linalg.norm(p - p[:1], axis=-1) / d
    v_rms = np.sqrt(2.0 * ds.kinetic_energy.values.max() / float(ds.total_mass[0]))
    print(f"free run to {a.t_end} s: largest drift at the outputs (d) {[round(float(v), 3) for v in drift.max(1)]}; "
          f"mean at the end {drift[-1].mean():.3f} d; v_rms max {v_rms:.4f} m/s "
          f"({v_rms / np.sqrt(9.81 * a.level):.1%} of sqrt(gH))")
    worst = np.argsort(drift[-1])[-5:]
    print("largest drifts: (x0, z0) m, drift d:",
          [(round(float(p[0, i, 0]), 3), round(float(p[0, i, 1]), 3), round(float(drift[-1, i]), 2)) for i in worst])


if __name__ == "__main__":
    main()
