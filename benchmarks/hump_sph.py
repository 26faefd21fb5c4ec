"""The dam break over the triangular hump (`cadam-hump`) in the 2-D SPH model: depth RMSE per gauge
against the digitised record, across d, beside the 1-D model on the same window.

    python benchmarks/hump_sph.py [--d 0.075 0.05 0.0375] [--t-end 40]

The case as it is (per unit width: the channel's width is not known, so no side walls; the
bed's hump as the profile's blocks, jaxsph.channels.Channel.bed_blocks), at the default
coefficients; the 1-D model at dx = 0.05 m (Manning n = 0.0125, the source's own choice) beside it.
"""
from __future__ import annotations

import argparse
import platform
import time

import jaxsph
from jaxsph import references, saint_venant as sv

GAUGES = ("G4", "G10", "G13", "G20")
H = 0.75


def scores(ds, ref):
    return [100 * references.series_rmse(ds.time.values, ds.gauge_depth.sel(gauge=g).values, ref.gauges[g][0]) / H
            for g in GAUGES]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--d", type=float, nargs="+", default=[0.075, 0.05, 0.0375])
    ap.add_argument("--t-end", type=float, default=40.0)
    args = ap.parse_args(argv)
    print(f"machine {platform.machine()} {platform.node()}, jax {__import__('jax').__version__}, "
          f"jaxsph {jaxsph.__version__}; t_end {args.t_end} s")
    print("| model | d or dx (m) | particles | " + " | ".join(f"{g} RMSE (% of 0.75 m)" for g in GAUGES)
          + " | mass change | run (s) |")
    print("|---" * (len(GAUGES) + 5) + "|")
    base = jaxsph.load_case("cadam-hump").with_overrides(t_end=args.t_end)
    ref = references.for_case(base)
    t0 = time.perf_counter()
    ds = sv.run(base, dx=0.05)
    print("| 1-D | 0.05 | - | " + " | ".join(f"{v:.1f}" for v in scores(ds, ref))
          + f" | - | {time.perf_counter() - t0:.1f} |", flush=True)
    for d in args.d:
        case = base.with_overrides(d=d)
        t0 = time.perf_counter()
        ds = jaxsph.run(case)
        wall = time.perf_counter() - t0
        mass = float(ds.total_mass[-1] / ds.total_mass[0] - 1.0)
        print(f"| 2-D SPH | {d} | {int(ds.active_particles[0])} | " + " | ".join(f"{v:.1f}" for v in scores(ds, ref))
              + f" | {mass:.1e} | {wall:.1f} |", flush=True)


if __name__ == "__main__":
    main()
