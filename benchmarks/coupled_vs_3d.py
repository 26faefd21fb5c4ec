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
    python benchmarks/coupled_vs_3d.py surge-upstream-coupled --with-2d   # two-way; the 2-D run beside
    python benchmarks/coupled_vs_3d.py --from-files C.nc F.nc   # results of `jaxsph run --model coupled / 3d`
    python benchmarks/coupled_vs_3d.py straight-coupled --direction two-way --t-end 1.6 \
        --set 'channel.width=[[-0.6, 0.1], [0.6, 0.1]]' --set 'channel.downstream="wall"'  # a reflected surge

A case the coupled model cannot run yet is reported with the reason. Paste the table into
benchmarks/RESULTS.md with the command, the machine and the date.
"""
from __future__ import annotations

import argparse
import os
import platform
import sys
import time

import numpy as np


def report(name, case, dc, d3, tc=None, t3=None):
    """Print the comparison of a coupled result ``dc`` with the full 3-D result ``d3`` of the same
    case (wall times, particles, axis depth per output against each other and against the 1-D
    model, run here); ``tc``, ``t3``: each run's time with set-up and compilation (s), where
    known. Returns (dc, d3, d1), cut to the outputs both reached."""
    n = min(dc.sizes["time"], d3.sizes["time"])
    if n < max(dc.sizes["time"], d3.sizes["time"]):
        print(f"  compared to t = {float(dc.time[n - 1]):.3f} s, the last output both runs reached; the wall "
              "times are each run's own, to where it stopped")
        dc, d3 = dc.isel(time=slice(0, n)), d3.isel(time=slice(0, n))
    steps = int(round(float(dc.time[-1]) / float(dc.attrs["dt_s"])))  # of the outputs compared
    print(f"{name}: d = {case.d} m, t_end = {float(dc.time[-1]):.3f} s, {steps} steps")
    print(f"  stepping wall time: coupled {dc.attrs['wall_time_s']:.2f} s, full 3-D {d3.attrs['wall_time_s']:.2f} s, "
          f"ratio {dc.attrs['wall_time_s'] / d3.attrs['wall_time_s']:.3f} "
          + (f"(with set-up and compilation: {tc:.1f} s vs {t3:.1f} s)" if tc is not None else ""))
    print(f"  particles at the end: coupled {int(dc.particles_2d[-1])} 2-D + {int(dc.particles_3d[-1])} 3-D "
          f"(3-D buffer {dc.attrs.get('buffer_slots_3d', '?')} slots at the end), full 3-D {int(d3.active_particles[-1])}")
    if "return_mass" in dc:
        print(f"  returned to 2-D at x = {dc.attrs['return_x_m']} m: {float(dc.return_mass[-1]):.4g} kg "
              f"of {float(dc.total_mass[0]):.4g} kg")
    from jaxsph import saint_venant

    d1 = saint_venant.run(case)  # the paper's comparison model, same case, dx = d/2
    print(f"  1-D Saint-Venant (dx = {d1.attrs['cell_size_m']:.3g} m, {d1.attrs['cells']} cells): "
          f"{d1.attrs['wall_time_s']:.2f} s")
    x, x_c = dc.x.values, dc.attrs["interface_x_m"]
    sides = (x < x_c - 1.5 * case.d, x > x_c + 1.5 * case.d)
    print("  time (s)   max |coupled - 3-D| (m)   RMSE (m)   over the wet axis;   RMSE |3-D - 1-D|, |coupled - 1-D| (m);"
          "   RMSE |coupled - 3-D| upstream of x_c - 1.5 d, downstream of x_c + 1.5 d (m)")
    rms = lambda e: float(np.sqrt(np.mean(e ** 2))) if e.size else float("nan")
    for k in range(dc.sizes["time"]):
        a, b = dc.depth.values[k], d3.depth.values[k]
        wet = (a > 0.5 * case.d) | (b > 0.5 * case.d)
        if wet.any():
            diff = (a - b)[wet]
            one = d1.depth.interp(x=dc.x.values).sel(time=float(dc.time[k]), method="nearest").values
            r3, rc = (rms((v - one)[wet]) for v in (b, a))
            up, down = (rms((a - b)[wet & side]) for side in sides)
            print(f"  {float(dc.time[k]):8.3f}   {np.max(np.abs(diff)):10.4f}   {rms(diff):10.4f}"
                  f"   {r3:10.4f}   {rc:10.4f}   {up:10.4f}   {down:10.4f}")
    return dc, d3, d1


def compare(name: str, d: float | None, t_end: float | None, x_return: float | None = None,
            progress: bool = False, save: str | None = None, bvis: float | None = None,
            settings=(), with_2d: bool = False):
    import jaxsph
    from jaxsph import coupled

    case = jaxsph.load_case(name)
    settings = list(settings) + ([] if x_return is None else [f"coupling.x_return={x_return}"])
    if settings:
        case = case.with_settings(settings)
    case = case.with_overrides(d=d, t_end=t_end, bvis=bvis)
    print(f"  bvis = {case.physics['bvis']} in both models; the 2-D set's side walls: {case.side_walls}; "
          f"coupling {case.coupling['direction']}")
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
    dc, d3, d1 = report(name, case, dc, d3, tc, t3)
    runs = [("coupled", dc), ("3d", d3), ("1d", d1)]
    if with_2d:
        d2, t2 = timed(lambda: jaxsph.run(case.with_overrides(dimensions=2), progress=progress))
        runs.append(("2d", d2))
        x, x_c, dd = dc.x.values, dc.attrs["interface_x_m"], case.d
        up, down = x < x_c - 1.5 * dd, x > x_c + 1.5 * dd
        print(f"  width-averaged 2-D run beside it ({t2:.1f} s); in d = {dd} m, at each output: max |coupled - 2-D| "
              "upstream of x_c - 1.5 d, max |coupled - 3-D| downstream of x_c + 1.5 d, max |2-D - 3-D| and RMSE "
              "|coupled - 3-D|, |2-D - 3-D| over the wet axis")
        for k in range(min(dc.sizes["time"], d2.sizes["time"])):
            a, b, c = dc.depth.values[k], d3.depth.values[k], d2.depth.values[k]
            wet = (a > 0.5 * dd) | (b > 0.5 * dd)
            if wet.any():
                rms = lambda v: np.sqrt(np.mean((v - b)[wet] ** 2)) / dd
                print(f"  {float(dc.time[k]):8.3f}   {np.max(np.abs(a - c)[up]) / dd:6.2f}   "
                      f"{np.max(np.abs(a - b)[down]) / dd:6.2f}   {np.max(np.abs(c - b)[wet]) / dd:6.2f}   "
                      f"{rms(a):6.2f}   {rms(c):6.2f}")
        if "interface_mass_upstream" in dc:
            print(f"  through x_c: {float(dc.interface_mass[-1]):.4g} kg downstream, "
                  f"{float(dc.interface_mass_upstream[-1]):.4g} kg upstream")
    if save:
        from jaxsph import io

        for tag, ds in runs:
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
    ap.add_argument("--save", metavar="DIR", help="write the results (netCDF) there, for `jaxsph plot`")
    ap.add_argument("--direction", choices=("one-way", "two-way"), help="the coupling's (default: the case's)")
    ap.add_argument("--set", action="append", default=[], metavar="TABLE.KEY=VALUE",
                    help="a case setting (VALUE in TOML), e.g. channel.downstream='\"wall\"'")
    ap.add_argument("--with-2d", action="store_true",
                    help="also run the width-averaged 2-D model: the coupled run's reference upstream of x_c")
    ap.add_argument("--from-files", nargs=2, metavar=("COUPLED_NC", "FULL_3D_NC"),
                    help="compare two results written by `jaxsph run --model coupled` and `--model 3d` of one "
                         "case (runs too long for one process: --checkpoint-every and --resume) instead of running")
    args = ap.parse_args()
    print(f"# {time.strftime('%Y-%m-%d %H:%M')} {platform.processor() or platform.machine()}, "
          f"{os.cpu_count()} cores; python benchmarks/coupled_vs_3d.py {' '.join(sys.argv[1:])}")
    if args.from_files:
        import tomllib

        import jaxsph

        dc, d3 = (jaxsph.read_netcdf(f) for f in args.from_files)
        raw_c, raw_3 = (tomllib.loads(ds.attrs["case_toml"]) for ds in (dc, d3))
        same = {k: v for k, v in raw_c.items() if k != "dimensions"} == {k: v for k, v in raw_3.items() if k != "dimensions"}
        if not same or "interface_x_m" not in dc.attrs or int(d3.attrs["dimensions"]) != 3:
            raise SystemExit("--from-files: a coupled result and a full 3-D result of the same case, in that order")
        case = jaxsph.cases.case_from_dict(raw_c)
        report(case.name, case, dc, d3)
        return
    for name in args.cases:
        settings = args.set + ([f'coupling.direction="{args.direction}"'] if args.direction else [])
        compare(name, args.d, args.t_end, args.x_return, args.progress, args.save, args.bvis, settings, args.with_2d)


if __name__ == "__main__":
    main()
