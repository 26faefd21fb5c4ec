"""Particle-steps per second of the 2-D and 3-D dam break, and the split between one
SPH force evaluation (momentum + continuity + walls) and one neighbour rebuild.

    python benchmarks/step_rate.py [--steps 200] [--precision float32]

Prints one row per case; all numbers of a row come from the same particles in the
same process. Results go to benchmarks/RESULTS.md by hand, with the machine.
"""
from __future__ import annotations

import argparse
import os
import platform
import time

import jax
import jax.numpy as jnp
import numpy as np


def _best(fn, repeat=5):
    fn()  # compile / warm
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - t0)
    return min(times)


def measure(case_name, d, steps, precision):
    import jaxsph
    from jaxsph import cases, forces, simulate

    case = jaxsph.load_case(case_name).with_overrides(d=d)
    raw = case.raw
    raw["time"]["precision"] = precision
    case = cases.case_from_dict(raw)
    s = simulate.setup(case)
    n = int(np.sum(np.asarray(s.initial.active)))
    state0 = s.initial
    nbrs = s.builder.allocate(state0.position)

    rates = jax.jit(lambda st, nb: forces.rates(st, nb.idx, s.params, s.model,
                                                simulate.nb_mod.displacement_fn(s.domain), s.dt))
    t_force = _best(lambda: rates(state0, nbrs))

    # forced rebuild: every particle displaced by more than skin/2 triggers jax-md's rebuild
    shift = jnp.zeros_like(state0.position).at[:, -1].set(0.6 * s.builder.skin)
    upd = jax.jit(s.builder.update)
    x_moved = state0.position + shift  # against nbrs (reference = state0): always rebuilds

    def rebuild():
        return upd(x_moved, nbrs).idx
    t_rebuild = _best(rebuild)

    advance = simulate.make_advance(s.model, s.domain, s.builder, s.dt, steps)
    init_fn, _ = simulate.make_step(s.model, s.domain, s.builder, s.dt)
    st = jax.jit(init_fn)(state0, nbrs, s.params)
    compiled = advance.lower(st, nbrs, s.params, jnp.asarray(0, jnp.int32)).compile()
    out = compiled(st, nbrs, s.params, jnp.asarray(0, jnp.int32))  # warm, and leaves the gate region
    jax.block_until_ready(out)
    st2, nb2 = out[0], out[1]
    t0 = time.perf_counter()
    out = compiled(st2, nb2, s.params, jnp.asarray(steps, jnp.int32))
    jax.block_until_ready(out)
    t_step = (time.perf_counter() - t0) / steps
    overflow = bool(out[1].did_buffer_overflow)
    pairs = int(jnp.sum(nbrs.idx[0] < n))
    return {"case": case_name, "dim": case.dimensions, "d": d, "particles": n, "pairs": pairs,
            "capacity": int(nbrs.idx.shape[1]), "force_ms": 1e3 * t_force, "rebuild_ms": 1e3 * t_rebuild,
            "rebuild_over_force": t_rebuild / t_force, "step_ms": 1e3 * t_step,
            "particle_steps_per_s": n / t_step, "overflow": overflow}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--precision", default="float32", choices=["float32", "float64"])
    args = ap.parse_args()
    if args.precision == "float64":
        jax.config.update("jax_enable_x64", True)
    print(f"# {platform.node()} {platform.processor() or platform.machine()}, {os.cpu_count()} cpus, "
          f"jax {jax.__version__}, {jax.devices()[0].platform}, {args.precision}, {args.steps} steps")
    rows = [measure("lobovsky2014", 0.005, args.steps, args.precision),  # 120 x 60 = 7,200 particles
            measure("dambreak-3d", 0.005, args.steps, args.precision)]
    keys = ["case", "dim", "particles", "pairs", "force_ms", "rebuild_ms", "rebuild_over_force",
            "step_ms", "particle_steps_per_s", "overflow"]
    print("| " + " | ".join(keys) + " |")
    print("|" + "---|" * len(keys))
    for r in rows:
        print("| " + " | ".join(f"{r[k]:.3g}" if isinstance(r[k], float) else str(r[k]) for k in keys) + " |")


if __name__ == "__main__":
    main()
