"""Particle-steps per second of the 2-D and 3-D dam break, and the split between one
SPH force evaluation (momentum + continuity + walls) and one neighbour rebuild.

    python benchmarks/step_rate.py [--steps 200] [--precision float32] [--builders jax-md cells]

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


def measure(case_name, d, steps, precision, builder="cells", h_over_d=None):
    import jaxsph
    from jaxsph import cases, forces, simulate

    case = jaxsph.load_case(case_name).with_overrides(d=d)
    raw = case.raw
    raw["time"]["precision"] = precision
    raw.setdefault("neighbors", {})["builder"] = builder
    if h_over_d is not None:
        raw["physics"]["h_over_d"] = h_over_d
    case = cases.case_from_dict(raw)
    s = simulate.setup(case)
    n = int(np.sum(np.asarray(s.initial.active)))
    state0 = s.initial
    nbrs = s.builder.allocate(state0.position)

    box = simulate.nb_mod.periodic_box(s.domain)
    rates = jax.jit(lambda st, nb: forces.rates(st, simulate.nb_mod.pairs(nb, s.builder), s.params, s.model, s.dt,
                                                periodic_box=box))
    t_force = _best(lambda: rates(state0, nbrs))

    # a forced rebuild: jax-md's trigger fires when every particle moved 0.6 skin; ours
    # ignores a uniform shift (it changes no distance), so its rebuild is called directly
    x_moved = state0.position + jnp.zeros_like(state0.position).at[:, -1].set(0.6 * s.builder.skin)
    upd = jax.jit(getattr(s.builder, "rebuild", s.builder.update))
    t_rebuild = _best(lambda: upd(x_moved, nbrs).idx)

    advance = simulate.make_advance(s.model, s.domain, s.builder, s.dt, steps)
    init_fn, step_fn = simulate.make_step(s.model, s.domain, s.builder, s.dt)
    st = jax.jit(init_fn)(state0, nbrs, s.params)
    compiled = advance.lower(st, nbrs, s.params, jnp.asarray(0, jnp.int32)).compile()
    out = compiled(st, nbrs, s.params, jnp.asarray(0, jnp.int32))  # warm, and leaves the gate region
    jax.block_until_ready(out)
    st2, nb2 = out[0], out[1]
    reallocations = 0
    for extra in (0, 1, 2, 4):  # as the driver does: an overflowing chunk is re-run with a larger buffer
        if extra:
            reallocations += 1
            nb2 = s.builder.allocate(st2.position, extra_capacity=extra)
            compiled = advance.lower(st2, nb2, s.params, jnp.asarray(0, jnp.int32)).compile()
            jax.block_until_ready(compiled(st2, nb2, s.params, jnp.asarray(0, jnp.int32)))
        t0 = time.perf_counter()
        out = compiled(st2, nb2, s.params, jnp.asarray(steps, jnp.int32))
        jax.block_until_ready(out)
        t_step = (time.perf_counter() - t0) / steps
        overflow = bool(out[1].did_buffer_overflow)
        if not overflow:
            break

    @jax.jit
    def count(st, nb):  # rebuilds over the same steps: a rebuild resets the reference positions
        def body(c, _):
            s_, nb_, k = c
            s2, nb2_ = step_fn(s_, nb_, s.params)
            return (s2, nb2_, k + jnp.any(nb2_.reference_position != nb_.reference_position)), None
        return jax.lax.scan(body, (st, nb, jnp.asarray(0, jnp.int32)), None, length=steps)[0][2]
    rebuilds = int(count(st2, nb2))
    pairs = int(jnp.sum(nbrs.idx[0] < n))
    return {"case": case_name, "builder": builder, "dim": case.dimensions, "d": d,
            "h_over_d": float(s.params.h_over_d), "particles": n, "pairs": pairs,
            "capacity": int(nbrs.idx.shape[1]), "force_ms": 1e3 * t_force, "rebuild_ms": 1e3 * t_rebuild,
            "rebuild_over_force": t_rebuild / t_force, "steps_per_rebuild": steps / max(rebuilds, 1),
            "amortised_rebuild_share": (rebuilds / steps) * t_rebuild / t_step, "step_ms": 1e3 * t_step,
            "particle_steps_per_s": n / t_step, "overflow": overflow, "reallocations": reallocations}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--precision", default="float32", choices=["float32", "float64"])
    ap.add_argument("--builders", nargs="+", default=["jax-md", "cells"], choices=["jax-md", "cells"])
    ap.add_argument("--cases", nargs="+", default=None)
    ap.add_argument("--h-over-d", type=float, default=None, help="override the cases' h/d")
    args = ap.parse_args()
    if args.precision == "float64":
        jax.config.update("jax_enable_x64", True)
    print(f"# {platform.node()} {platform.processor() or platform.machine()}, {os.cpu_count()} cpus, "
          f"jax {jax.__version__}, {jax.devices()[0].platform}, {args.precision}, {args.steps} steps")
    rows = []
    for case, d in (("lobovsky2014", 0.005), ("dambreak-3d", 0.005)):  # 7,200 and 19,200 particles
        if args.cases and case not in args.cases:
            continue
        for builder in args.builders:
            rows.append(measure(case, d, args.steps, args.precision, builder, args.h_over_d))
    keys = ["case", "builder", "dim", "particles", "h_over_d", "pairs", "force_ms", "rebuild_ms",
            "rebuild_over_force", "steps_per_rebuild", "amortised_rebuild_share", "step_ms",
            "particle_steps_per_s", "reallocations", "overflow"]
    print("| " + " | ".join(keys) + " |")
    print("|" + "---|" * len(keys))
    for r in rows:
        print("| " + " | ".join(f"{r[k]:.3g}" if isinstance(r[k], float) else str(r[k]) for k in keys) + " |")


if __name__ == "__main__":
    main()
