"""The coupled model against the full 3-D and the width-averaged 2-D model of one case, each
run as a small ensemble: one SPH run is one realisation of a chaotic particle flow (a
change of the output interval, or of avis by 1e-5, moves a splash and what follows it), so
a single coupled run against a single 3-D run cannot tell the coupling's error from
chance. Members differ by avis (1 + 1e-5 k); every model is judged against the mean axis
depth of the full 3-D members.

    python benchmarks/coupled_ensemble.py straight-coupled --members 4 --t-end 1.6 \\
        --set 'channel.width=[[-0.6, 0.1], [0.6, 0.1]]' --set 'channel.downstream="wall"' \\
        --set 'coupling.direction="two-way"' --after 1.1     # a dry-bed bore reflected through x_c
    python benchmarks/coupled_ensemble.py bore-reflected-coupled --members 2 --after 1.2

Prints per member: the RMSE over the wet axis (in d) against the 3-D mean, its mean and
largest value over the outputs at and after ``--after`` (s), the largest |difference| there,
split at x_c (upstream against the 2-D mean, downstream against the 3-D mean), and the mass
that crossed x_c upstream. Paste it into benchmarks/RESULTS.md with the command, the machine
and the date.
"""
from __future__ import annotations

import argparse
import os
import platform
import sys
import time

import numpy as np


def main():
    import jaxsph
    from jaxsph import coupled

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("case")
    ap.add_argument("--members", type=int, default=3)
    ap.add_argument("--t-end", type=float)
    ap.add_argument("--d", type=float)
    ap.add_argument("--after", type=float, default=0.0, help="judge the outputs from this time on (s)")
    ap.add_argument("--set", action="append", default=[], metavar="TABLE.KEY=VALUE")
    args = ap.parse_args()
    print(f"# {time.strftime('%Y-%m-%d %H:%M')} {platform.machine()}, {os.cpu_count()} cores; "
          f"python benchmarks/coupled_ensemble.py {' '.join(sys.argv[1:])}")
    case0 = jaxsph.load_case(args.case)
    if args.set:
        case0 = case0.with_settings(args.set)
    case0 = case0.with_overrides(d=args.d, t_end=args.t_end)
    avis = case0.physics["avis"]
    runs = {}
    for model in ("coupled", "3-D", "2-D"):
        for k in range(args.members):
            case = case0.with_overrides(avis=avis * (1 + 1e-5 * k))
            t0 = time.perf_counter()
            ds = coupled.run_coupled(case) if model == "coupled" else jaxsph.run(
                case.with_overrides(dimensions=3 if model == "3-D" else 2))
            runs[model, k] = ds
            print(f"  {model} member {k}: {time.perf_counter() - t0:.1f} s", flush=True)
    d = case0.d
    x_c = runs["coupled", 0].attrs["interface_x_m"]
    mean = {m: np.mean([runs[m, k].depth.values for k in range(args.members)], 0) for m in ("3-D", "2-D")}
    t = runs["3-D", 0].time.values
    x = runs["3-D", 0].x.values
    late = t >= args.after - 1e-9
    up, down = x < x_c - 1.5 * d, x > x_c + 1.5 * d
    print(f"d = {d} m, x_c = {x_c} m, outputs t >= {args.after} s; in d against the 3-D members' mean "
          "(upstream of x_c - 1.5 d: against the 2-D members' mean)")
    print("  model    member  RMSE mean  RMSE max  max|diff|  RMS down  RMS up  max down  max up  through x_c upstream")
    for (model, k), ds in runs.items():
        a = ds.depth.values[late]
        f, w = mean["3-D"][late], mean["2-D"][late]
        wet = (a > 0.5 * d) | (f > 0.5 * d)
        rmse = np.array([np.sqrt(np.mean((a[i] - f[i])[wet[i]] ** 2)) for i in range(len(a))]) / d
        rms_down = np.mean(np.sqrt(np.mean((a - f)[:, down] ** 2, 1))) / d
        rms_up = np.mean(np.sqrt(np.mean((a - w)[:, up] ** 2, 1))) / d
        crossed = f"{float(ds.interface_mass_upstream[-1]):.3f} kg" if "interface_mass_upstream" in ds else ""
        print(f"  {model:8s} {k:6d}  {rmse.mean():9.2f} {rmse.max():9.2f} {np.abs(a - f).max() / d:10.2f}"
              f" {rms_down:9.2f} {rms_up:7.2f} {np.abs(a - f)[:, down].max() / d:9.2f}"
              f" {np.abs(a - w)[:, up].max() / d:7.2f}  {crossed}")


if __name__ == "__main__":
    main()
