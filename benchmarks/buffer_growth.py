"""The coupled 3-D buffer's growth: :func:`jaxsph.coupled.growth_factor` against a fixed factor
of 2, whole coupled runs in alternating fresh processes.

    python benchmarks/buffer_growth.py rajar-case1 --d 0.078 --t-end 45 --rounds 1

Each round runs the case once with each policy (growth_factor, fixed 2, growth_factor, ...),
each in its own process (no compiled program shared). Prints per run the stepping time
(``wall_time_s``), the elapsed time with set-up and compilations, the resizes, the 3-D
slot-steps (``slot_steps_3d``: the work as a count, independent of the machine's speed) and
the largest axis depth at the end; then the medians' ratios. The slot-steps are the figure
to compare across days; the times only within one invocation.
"""
from __future__ import annotations

import argparse
import os
import platform
import sys
import time

import numpy as np


def one_run(case_name: str, d: float, t_end: float, fixed: bool):
    import jaxsph
    from jaxsph import coupled

    if fixed:
        coupled.growth_factor = lambda *a, **k: 2.0
    case = jaxsph.load_case(case_name).with_overrides(d=d, t_end=t_end)
    t0 = time.perf_counter()
    ds = coupled.run_coupled(case)
    print(f"RESULT {ds.attrs['wall_time_s']:.2f} {time.perf_counter() - t0:.2f} {int(ds.attrs['buffer_resizes_3d'])} "
          f"{int(ds.attrs['slot_steps_3d'])} {int(ds.attrs['buffer_slots_3d'])} {float(ds.depth.values[-1].max()):.6f}",
          flush=True)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("case", nargs="?", default="rajar-case1")
    ap.add_argument("--d", type=float, default=0.078)
    ap.add_argument("--t-end", type=float, default=45.0)
    ap.add_argument("--rounds", type=int, default=1)
    ap.add_argument("--one", action="store_true", help=argparse.SUPPRESS)  # one run (a child process)
    ap.add_argument("--fixed", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.one:
        return one_run(args.case, args.d, args.t_end, args.fixed)
    import jaxsph

    print(f"machine: {platform.node()} ({os.cpu_count()} cores), load {os.getloadavg()}; jaxsph {jaxsph.__version__}")
    print(f"{args.case}, coupled, d = {args.d} m, to {args.t_end} s")
    runs = {"growth_factor": [], "fixed 2": []}
    print("| round | growth | stepping (s) | elapsed (s) | resizes | 3-D slot-steps | slots at the end | largest axis depth at the end (m) |")
    print("|---|---|---|---|---|---|---|---|")
    from alternating import alternating_runs

    base = [sys.executable, __file__, args.case, "--d", str(args.d), "--t-end", str(args.t_end), "--one"]
    for r, label, vals in alternating_runs(args.rounds, {"growth_factor": base, "fixed 2": base + ["--fixed"]}):
        runs[label].append([float(v) for v in vals])
        print(f"| {r} | {label} | " + " | ".join(vals) + " |", flush=True)
    a, b = (np.median(np.asarray(v), 0) for v in runs.values())
    print(f"growth_factor / fixed 2, medians: stepping {a[0] / b[0]:.3f}, elapsed {a[1] / b[1]:.3f}, "
          f"slot-steps {a[3] / b[3]:.3f}; load {os.getloadavg()}")


if __name__ == "__main__":
    main()
