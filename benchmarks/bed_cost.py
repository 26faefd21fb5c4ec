"""The step's cost with a profiled bed (the hump's blocks) against the level bed, interleaved.

    python benchmarks/bed_cost.py [--d 0.05] [--t-end 1.0] [--rounds 5] [--dim 2]

The dam break over the triangular hump (`cadam-hump`, per unit width in 2-D; 3-D: 0.3 m wide)
against the same case over a level bed (the bed's profile flattened: no blocks), each run
``t_end`` simulated seconds of the same phase (the reservoir's first collapse), in fresh runs
alternating (bed, level, bed, level ...); the stepping time per step (``wall_time_s`` /
``n_steps``: compilation excluded) with its median and range.
"""
from __future__ import annotations

import argparse
import platform

import numpy as np

import jaxsph
from jaxsph import cases


def case_of(profiled: bool, d: float, t_end: float, dim: int):
    raw = jaxsph.load_case("cadam-hump").raw
    raw.pop("domain", None)
    raw["particles"]["d"] = d
    raw["time"].update(t_end=t_end, output_interval=t_end / 4)
    if not profiled:
        raw["channel"]["bed"] = [[0.0, 0.0], [38.0, 0.0]]
    if dim == 3:
        raw["dimensions"] = 3
        raw["channel"]["width"] = [[0.0, 0.3], [38.0, 0.3]]
        raw["output"]["gauges"] = {k: [v, 0.0] for k, v in raw["output"]["gauges"].items()}
    return cases.case_from_dict(raw)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--d", type=float, default=0.05)
    ap.add_argument("--t-end", type=float, default=1.0)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--dim", type=int, default=2)
    args = ap.parse_args(argv)
    print(f"machine {platform.machine()} {platform.node()}, jax {__import__('jax').__version__}, "
          f"jaxsph {jaxsph.__version__}; d = {args.d} m, {args.dim}-D, t_end = {args.t_end} s")
    times = {True: [], False: []}
    for r in range(args.rounds):
        for profiled in (True, False):
            ds = jaxsph.run(case_of(profiled, args.d, args.t_end, args.dim))
            times[profiled].append(1e3 * ds.attrs["wall_time_s"] / ds.attrs["n_steps"])
            print(f"round {r} {'hump' if profiled else 'level'}: {times[profiled][-1]:.3f} ms/step "
                  f"({ds.attrs['n_steps']} steps, {int(ds.active_particles[0])} particles)", flush=True)
    med = {k: float(np.median(v)) for k, v in times.items()}
    ratio = np.array(times[True]) / np.array(times[False])
    print(f"hump {med[True]:.3f} ({min(times[True]):.3f}-{max(times[True]):.3f}) ms/step, level {med[False]:.3f} "
          f"({min(times[False]):.3f}-{max(times[False]):.3f}); ratio per round median {np.median(ratio):.3f} "
          f"({ratio.min():.3f}-{ratio.max():.3f})")


if __name__ == "__main__":
    main()
