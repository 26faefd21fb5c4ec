"""Where a short coupled run of a stepped channel spends its time: tracing, XLA compilation, stepping.

A short coupled run is mostly compilation (the step program of a channel with width steps, once
per 3-D buffer size); this prints the split for the coupled notebook's quick run (Rajar case 3,
channel B, d = 0.1 m, interface at 1 m, 5 m reservoir, to 0.75 s):

    python benchmarks/coupled_compile.py [--d 0.1] [--t-end 0.75]

Run it from two checkouts (e.g. ``git worktree add /tmp/old REV``) one after the other on an idle
machine to compare; it reports the time inside JAX's tracing (``jit_lower``) and XLA's compiler
(``backend_compile_and_load``) from cProfile, so the split does not depend on the run's own timers.
"""
from __future__ import annotations

import argparse
import cProfile
import platform
import pstats
import time


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--d", type=float, default=0.1)
    ap.add_argument("--t-end", type=float, default=0.75)
    args = ap.parse_args(argv)

    import jaxsph
    from jaxsph import coupled

    base = jaxsph.load_case("rajar-case3")
    raw = base.raw
    raw["particles"]["d"] = args.d
    raw["time"].update(t_end=args.t_end, output_interval=0.25)
    raw["coupling"]["x_interface"] = 1.0
    raw["channel"]["width"][0][0] = -5.0
    case = jaxsph.cases.case_from_dict(raw, path=base.path)
    prof = cProfile.Profile()
    t0 = time.perf_counter()
    prof.enable()
    ds = coupled.run_coupled(case)
    prof.disable()
    total = time.perf_counter() - t0
    stats = pstats.Stats(prof).stats
    cum = lambda name: sum(v[3] for k, v in stats.items() if k[2] == name)
    print(f"machine: {platform.machine()} {platform.processor() or ''}, jaxsph {jaxsph.__version__}")
    print(f"coupled run: total {total:.1f} s, tracing {cum('jit_lower'):.1f} s, "
          f"XLA compilation {cum('backend_compile_and_load'):.1f} s, stepping {ds.attrs['wall_time_s']:.1f} s "
          f"({ds.attrs['n_steps']} steps, {ds.attrs.get('buffer_resizes_3d', 0)} 3-D buffer resizes)")


if __name__ == "__main__":
    main()
