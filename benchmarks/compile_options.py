"""XLA:CPU options against compile time and step time, interleaved in fresh processes.

A short run is mostly compilation; a long one is mostly stepping. This runs one case under
each candidate set of compiler options (added to ``jaxsph.compiler.CPU_OPTIONS``), each in a
fresh process without the persistent compilation cache, in rounds that interleave the
options (order reversed every other round), and prints per option the XLA compilation time
(cProfile's ``backend_compile_and_load``), the stepping time per step and the run's result
(final mass and front), so that a faster compiler that changes the answer shows:

    python benchmarks/compile_options.py [--case coupled|3d|2d] [--rounds 3]
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys

CANDIDATES = {
    "default": {},  # jaxsph.compiler.CPU_OPTIONS as shipped
    "fusion-emitters": {"xla_cpu_use_fusion_emitters": True},  # XLA:CPU's own default emitters
    "no-expensive-llvm": {"xla_llvm_disable_expensive_passes": True},
    "codegen-split-1": {"xla_cpu_parallel_codegen_split_count": 1},
    "O1": {"xla_backend_optimization_level": 1},
    "O2": {"xla_backend_optimization_level": 2},
}


def child(case_kind: str, opts: dict) -> dict:
    os.environ.pop("JAX_COMPILATION_CACHE_DIR", None)
    import cProfile
    import pstats
    import time

    from jaxsph import compiler

    compiler.CPU_OPTIONS.update(opts)
    import jaxsph
    from jaxsph import coupled

    if case_kind == "coupled":
        case = jaxsph.load_case("surge-upstream-coupled").with_overrides(t_end=0.3)
        runner = coupled.run_coupled
    elif case_kind == "3d":
        case = jaxsph.load_case("dambreak-3d").with_overrides(d=0.01, t_end=0.1)
        runner = jaxsph.run
    else:
        case = jaxsph.load_case("lobovsky2014").with_overrides(d=0.01, t_end=0.3)
        runner = jaxsph.run
    prof = cProfile.Profile()
    t0 = time.perf_counter()
    prof.enable()
    ds = runner(case)
    prof.disable()
    total = time.perf_counter() - t0
    stats = pstats.Stats(prof).stats
    xla = sum(v[3] for k, v in stats.items() if k[2] == "backend_compile_and_load")
    mass = float(ds.total_mass.values[-1])
    front = float(ds.front_x.values[-1])
    return {"total_s": total, "xla_s": xla, "step_ms": 1e3 * ds.attrs["wall_time_s"] / ds.attrs["n_steps"],
            "mass": mass, "front": front, "options": sorted(compiler.options())}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--case", choices=["coupled", "3d", "2d"], default="coupled")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--only", nargs="*", default=None, help="names of CANDIDATES to run")
    ap.add_argument("--child", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child is not None:
        print(json.dumps(child(args.case, json.loads(args.child))))
        return
    names = args.only or list(CANDIDATES)
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, python {platform.python_version()}; "
          f"load {os.getloadavg()[0]:.2f}; case {args.case}")
    got = {n: [] for n in names}
    for r in range(args.rounds):
        for n in (names if r % 2 == 0 else names[::-1]):
            out = subprocess.run([sys.executable, __file__, "--case", args.case, "--child", json.dumps(CANDIDATES[n])],
                                 capture_output=True, text=True, check=True)
            res = json.loads(out.stdout.strip().splitlines()[-1])
            got[n].append(res)
            print(f"round {r} {n:>18s}: total {res['total_s']:6.1f} s, XLA {res['xla_s']:6.1f} s, "
                  f"step {res['step_ms']:7.2f} ms, mass {res['mass']:.7g}, front {res['front']:.5f} "
                  f"(options in force: {', '.join(res['options'])})", flush=True)
    print("\n| options | XLA compilation (s), median (range) | step (ms), median (range) | total (s), median |")
    print("|---|---|---|---|")
    for n in names:
        f = lambda k: [g[k] for g in got[n]]
        med = lambda k: f"{statistics.median(f(k)):.2f} ({min(f(k)):.2f}-{max(f(k)):.2f})"
        print(f"| {n} | {med('xla_s')} | {med('step_ms')} | {statistics.median(f('total_s')):.1f} |")


if __name__ == "__main__":
    main()
