"""One-way against two-way coupling of the same case, side by side in one process
(``[coupling] direction``): stepping wall time and its ratio, where a one-way run stops or
warns, the water through the interface each way, and the axis depth two-way - one-way
(max and RMSE over the wet axis, m and in d) at the output times both runs reached.

    python benchmarks/two_way.py rajar-case1 --d 0.078 --t-end 45
    python benchmarks/two_way.py rajar-case4 --d 0.058 --t-end 19.5 --progress

Where the flow at the interface stays supercritical the two runs should agree to within
the SPH noise (the two-way ghosts are nodes on rows that move with the flow, the one-way
ghosts the handed-over particles' own copies); where it does not, the one-way run warns or
stops. Paste the table into benchmarks/RESULTS.md with the command, the machine and the date.
"""
from __future__ import annotations

import argparse
import os
import platform
import time
import warnings

import numpy as np


def run(case, direction: str, progress: bool):
    import jaxsph
    from jaxsph import coupled

    raw = case.raw
    raw.pop("domain", None)
    raw.setdefault("coupling", {})["direction"] = direction
    case = jaxsph.cases.case_from_dict(raw, path=case.path)
    t0 = time.perf_counter()
    note = ""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", RuntimeWarning)
        try:
            ds = coupled.run_coupled(case, progress=progress)
        except jaxsph.SimulationError as err:
            note = f"stopped: {str(err)[:240]}"
            ds = err.partial
    warned = [str(w.message)[:200] for w in caught if issubclass(w.category, RuntimeWarning)]
    return ds, time.perf_counter() - t0, note, warned


def compare(name: str, d: float | None, t_end: float | None, progress: bool = False):
    import jaxsph

    case = jaxsph.load_case(name).with_overrides(d=d, t_end=t_end)
    out = {}
    for direction in ("one-way", "two-way"):
        out[direction] = run(case, direction, progress)
    d1, d2 = out["one-way"][0], out["two-way"][0]
    print(f"{name}: d = {case.d} m, t_end = {case.time['t_end']} s")
    for tag, (ds, wall, note, warned) in out.items():
        print(f"  {tag}: to t = {float(ds.time[-1]):.3f} s, {ds.attrs['n_steps']} steps, stepping "
              f"{ds.attrs['wall_time_s']:.1f} s ({ds.attrs['wall_time_s'] / max(ds.attrs['n_steps'], 1) * 1e3:.2f} "
              f"ms/step; with set-up and compilation {wall:.1f} s); x_c = {ds.attrs['interface_x_m']:.4g} m; "
              f"through x_c {float(ds.interface_mass[-1]):.4g} kg downstream, "
              f"{float(ds.interface_mass_upstream[-1]):.4g} kg upstream; lowest wet interface Fr "
              f"{np.min(np.where(ds.interface_depth.values > case.d, ds.interface_froude.values, np.inf)):.3g}; "
              f"backflow particles {int(ds.backflow_particles[-1])}")
        for line in ([note] if note else []) + warned:
            print(f"    {line}")
    n = min(d1.sizes["time"], d2.sizes["time"])
    print("  time (s)   max |two-way - one-way| (m, d)   RMSE (m, d)   over the wet axis")
    for k in range(n):
        a, b = d2.depth.values[k], d1.depth.values[k]
        wet = (a > 0.5 * case.d) | (b > 0.5 * case.d)
        if wet.any():
            e = np.abs(a - b)[wet]
            r = np.sqrt(np.mean(e**2))
            print(f"  {float(d1.time[k]):8.3f}   {e.max():8.4f} {e.max() / case.d:6.2f}   {r:8.4f} {r / case.d:6.2f}")
    return d1, d2


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("cases", nargs="*", default=["straight-coupled"])
    ap.add_argument("--d", type=float, help="particle size (m)")
    ap.add_argument("--t-end", type=float, help="end time (s)")
    ap.add_argument("--progress", action="store_true", help="show each run's progress (stderr)")
    args = ap.parse_args()
    print(f"# {time.strftime('%Y-%m-%d %H:%M')} {platform.processor() or platform.machine()}, "
          f"{os.cpu_count()} cores; python benchmarks/two_way.py {' '.join(args.cases)}")
    for name in args.cases:
        compare(name, args.d, args.t_end, args.progress)


if __name__ == "__main__":
    main()
