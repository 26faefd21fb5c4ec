"""A dam break over a hump in the coupled model against the full 3-D run: the axis depths.

    python benchmarks/coupled_bed.py [--d 0.02] [--t-end 2.0] [--direction one-way] [--level]

A 4 m flume 0.3 m wide closed at both ends, a 0.15 m reservoir over the first metre, a dry bed, a
0.05 m x 0.6 m triangular hump from x = 2.0 m (the profiled bed's blocks in both models); the coupled
model 2-D upstream of x_c = 1.5 m and 3-D downstream (the hump in the 3-D part, the bed level at the
interface), against the full 3-D model of the same case. The axis depth RMSE between them (in d) at
every output, and the front; the stepping times.
"""
from __future__ import annotations

import argparse
import platform

import numpy as np

import jaxsph
from jaxsph import cases, coupled


def case_of(d, t_end, direction, x_c=1.5, level=False):
    raw = {"name": "hump-coupled", "dimensions": 3, "particles": {"d": d},
           "time": {"t_end": t_end, "output_interval": t_end / 10},
           "channel": {"width": [[0.0, 0.3], [4.0, 0.3]], "bed": [[0.0, 0.0], [2.0, 0.0], [2.3, 0.05], [2.6, 0.0],
                                                                  [4.0, 0.0]],
                       "x_gate": 1.0, "reservoir_depth": 0.15, "downstream": "wall"},
           "coupling": {"x_interface": x_c, "direction": direction},
           "output": {"profile_points": 161}}
    if level:  # the same flume over a level bed: what the coupling alone does
        raw["channel"]["bed"] = [[0.0, 0.0], [4.0, 0.0]]
    return cases.case_from_dict(raw)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--d", type=float, default=0.02)
    ap.add_argument("--t-end", type=float, default=2.0)
    ap.add_argument("--direction", default="one-way", choices=["one-way", "two-way"])
    ap.add_argument("--level", action="store_true", help="a level bed instead of the hump (the reference)")
    args = ap.parse_args(argv)
    print(f"machine {platform.machine()} {platform.node()}, jax {__import__('jax').__version__}, "
          f"jaxsph {jaxsph.__version__}; d = {args.d} m, to {args.t_end} s, {args.direction}"
          f"{', level bed' if args.level else ''}")
    case = case_of(args.d, args.t_end, args.direction, level=args.level)
    cp = coupled.run_coupled(case)
    full = jaxsph.run(cases.case_from_dict({k: v for k, v in case.raw.items() if k != "coupling"}))
    x = cp.x.values
    down = x > 1.6
    for k, t in enumerate(cp.time.values):
        dc, df = cp.depth.values[k], full.depth.values[k]
        rmse = float(np.sqrt(np.mean((dc[down] - df[down]) ** 2))) / args.d
        print(f"t = {t:.2f} s: axis depth RMSE (x > 1.6 m) {rmse:.3f} d, max {np.max(np.abs(dc - df)) / args.d:.2f} d; "
              f"front {float(cp.front_x[k]):.3f} / {float(full.front_x[k]):.3f} m; over the apex "
              f"{float(cp.depth.sel(x=2.3, method='nearest')[k]):.4f} / {float(full.depth.sel(x=2.3, method='nearest')[k]):.4f} m")
    print(f"mass: coupled {float(cp.total_mass[-1] / cp.total_mass[0] - 1):.2e}, 3-D {float(full.total_mass[-1] / full.total_mass[0] - 1):.2e}; "
          f"stepping {cp.attrs['wall_time_s']:.1f} s coupled, {full.attrs['wall_time_s']:.1f} s 3-D "
          f"({cp.attrs['n_steps']} / {full.attrs['n_steps']} steps)")


if __name__ == "__main__":
    main()
