"""The coupled 2-D/3-D model against the full 3-D model of the same case, side by side in
one process (issue 5; the paper's Table 3): stepping wall time and its ratio, particles,
and the axis depth difference (max and RMSE over the wet axis) at the output times; with the 1-D
Saint-Venant model of the same case (the paper's reference) and, with --save DIR, the three results
as netCDF for `jaxsph plot`.

    python benchmarks/coupled_vs_3d.py                               # straight-coupled to its t_end
    python benchmarks/coupled_vs_3d.py rajar-case1 --t-end 2 --d 0.039
    python benchmarks/coupled_vs_3d.py straight-chain                # the chain 2-D -> 3-D -> 2-D
    python benchmarks/coupled_vs_3d.py rajar-case1 --x-return 40     # a chain of a case without one
    python benchmarks/coupled_vs_3d.py rajar-case1 --bvis 0.004      # one bvis for both models

A case the coupled model cannot run yet is reported with the reason. Paste the table into
benchmarks/RESULTS.md with the command, the machine and the date.
"""
from __future__ import annotations

import argparse
import os
import platform
import time

import numpy as np


def compare(name: str, d: float | None, t_end: float | None, x_return: float | None = None,
            progress: bool = False, save: str | None = None, bvis: float | None = None):
    import jaxsph
    from jaxsph import coupled

    case = jaxsph.load_case(name)
    if x_return is not None:
        raw = case.raw
        raw.setdefault("coupling", {})["x_return"] = x_return
        case = jaxsph.cases.case_from_dict(raw, path=case.path)
    case = case.with_overrides(d=d, t_end=t_end, bvis=bvis)
    print(f"  bvis = {case.physics['bvis']} in both models; the 2-D set's side walls: {case.side_walls}")
    try:
        cs_ = coupled.setup_coupled(case)
    except jaxsph.CaseError as err:
        print(f"{name}: not runnable coupled: {err}")
        return None
    def timed(fn):
        """A run's dataset and time; a run stopped by a fault gives what it computed (said so)."""
        t0 = time.perf_counter()
        try:
            ds = fn()
        except jaxsph.SimulationError as err:
            print(f"  stopped: {str(err)[:300]}")
            ds = err.partial
        return ds, time.perf_counter() - t0

    dc, tc = timed(lambda: coupled.run_coupled(case, setup_=cs_, progress=progress))
    d3, t3 = timed(lambda: jaxsph.run(case.with_overrides(dimensions=3), progress=progress))
    n = min(dc.sizes["time"], d3.sizes["time"])
    if n < max(dc.sizes["time"], d3.sizes["time"]):
        print(f"  compared to t = {float(dc.time[n - 1]):.3f} s, the last output both runs reached; the wall "
              "times are each run's own, to where it stopped")
        dc, d3 = dc.isel(time=slice(0, n)), d3.isel(time=slice(0, n))
    print(f"{name}: d = {case.d} m, t_end = {float(dc.time[-1]):.3f} s, {dc.attrs['n_steps']} steps")
    print(f"  stepping wall time: coupled {dc.attrs['wall_time_s']:.2f} s, full 3-D {d3.attrs['wall_time_s']:.2f} s, "
          f"ratio {dc.attrs['wall_time_s'] / d3.attrs['wall_time_s']:.3f} "
          f"(with set-up and compilation: {tc:.1f} s vs {t3:.1f} s)")
    print(f"  particles at the end: coupled {int(dc.particles_2d[-1])} 2-D + {int(dc.particles_3d[-1])} 3-D "
          f"(3-D buffer {dc.attrs.get('buffer_slots_3d', '?')} slots at the end), full 3-D {int(d3.active_particles[-1])}")
    if "return_mass" in dc:
        print(f"  returned to 2-D at x = {dc.attrs['return_x_m']} m: {float(dc.return_mass[-1]):.4g} kg "
              f"of {float(dc.total_mass[0]):.4g} kg")
    from jaxsph import saint_venant

    d1 = saint_venant.run(case)  # the paper's comparison model, same case, dx = d/2
    print(f"  1-D Saint-Venant (dx = {d1.attrs['cell_size_m']:.3g} m, {d1.attrs['cells']} cells): "
          f"{d1.attrs['wall_time_s']:.2f} s")
    print("  time (s)   max |coupled - 3-D| (m)   RMSE (m)   over the wet axis;   RMSE |3-D - 1-D|, |coupled - 1-D| (m)")
    for k in range(dc.sizes["time"]):
        a, b = dc.depth.values[k], d3.depth.values[k]
        wet = (a > 0.5 * case.d) | (b > 0.5 * case.d)
        if wet.any():
            diff = (a - b)[wet]
            one = d1.depth.interp(x=dc.x.values).sel(time=float(dc.time[k]), method="nearest").values
            r3, rc = (np.sqrt(np.mean((v - one)[wet] ** 2)) for v in (b, a))
            print(f"  {float(dc.time[k]):8.3f}   {np.max(np.abs(diff)):10.4f}   {np.sqrt(np.mean(diff**2)):10.4f}"
                  f"   {r3:10.4f}   {rc:10.4f}")
    if save:
        from jaxsph import io

        for tag, ds in (("coupled", dc), ("3d", d3), ("1d", d1)):
            print(f"  wrote {io.write_netcdf(ds, os.path.join(save, f'{name}_{tag}.nc'))}")
    return dc, d3


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("cases", nargs="*", default=["straight-coupled"])
    ap.add_argument("--d", type=float, help="particle size (m)")
    ap.add_argument("--t-end", type=float, help="end time (s)")
    ap.add_argument("--x-return", type=float, help="add a 3-D -> 2-D return at this x (m): the chain")
    ap.add_argument("--bvis", type=float, help="the wall coefficient of both models (default: the case's)")
    ap.add_argument("--progress", action="store_true", help="show each run's progress (stderr)")
    ap.add_argument("--save", metavar="DIR", help="write the three results (netCDF) there, for `jaxsph plot`")
    args = ap.parse_args()
    print(f"# {time.strftime('%Y-%m-%d %H:%M')} {platform.processor() or platform.machine()}, "
          f"{os.cpu_count()} cores; python benchmarks/coupled_vs_3d.py {' '.join(args.cases)}")
    for name in args.cases:
        compare(name, args.d, args.t_end, args.x_return, args.progress, args.save, args.bvis)


if __name__ == "__main__":
    main()
