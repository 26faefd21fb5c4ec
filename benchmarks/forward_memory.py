"""Peak memory of the exact forward-mode Jacobian against the window length.

Each measurement runs in a fresh process (peak RSS is per process): the Lobovsky
case at --d, the rollout's value only and the value plus 3 tangents (avis, bvis,
h/d) through ``jax.jvp``, for windows of --steps steps each.

    python benchmarks/forward_memory.py --steps 1000 4000

Forward mode carries one tangent per parameter alongside the state through the
same ``lax.scan``, so its memory must not grow with the number of steps (reverse
mode without checkpointing stores every step's state).
"""
from __future__ import annotations

import argparse
import json
import platform
import resource
import subprocess
import sys
import time


def _child(d, steps, jacobian):
    import numpy as np

    import jaxsph
    from calibration import Problem, datasets, space_from_dict

    sp = space_from_dict({"avis": {"lower": 0.002, "upper": 0.05, "start": 0.01},
                          "bvis": {"lower": 2e-4, "upper": 0.005, "start": 0.001},
                          "h_over_d": {"lower": 1.0, "upper": 1.5, "start": 1.2}})
    case = jaxsph.load_case("lobovsky2014").with_overrides(d=d)
    pr = Problem(case, sp, datasets.lobovsky2014_depths(), tau=0.05)
    n_outputs = max(1, int(round(steps / pr.output_every)))
    theta = sp.start
    t0 = time.perf_counter()
    if jacobian:
        pr.raw_series(theta, tangents=np.eye(3), n_outputs=n_outputs)
    else:
        pr.raw_series(theta, n_outputs=n_outputs)
    wall = time.perf_counter() - t0
    rss_mib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(json.dumps({"steps": n_outputs * pr.output_every, "jacobian": jacobian, "peak_rss_mib": rss_mib,
                      "wall_s": wall, "particles": int(pr.setup(0).initial.active.sum())}))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--d", type=float, default=0.02)
    ap.add_argument("--steps", type=int, nargs="+", default=[1000, 4000])
    ap.add_argument("--child", nargs=3, help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.child:
        _child(float(a.child[0]), int(a.child[1]), a.child[2] == "1")
        return 0
    print(f"# forward-mode memory, Lobovsky d = {a.d} m; {platform.node()}, {platform.machine()}, "
          f"python benchmarks/forward_memory.py --d {a.d} --steps {' '.join(map(str, a.steps))}")
    print(f"{'steps':>7s} {'mode':>10s} {'peak RSS MiB':>13s} {'wall s':>8s}")
    for steps in a.steps:
        for jac in (False, True):
            out = subprocess.run([sys.executable, __file__, "--child", str(a.d), str(steps), "1" if jac else "0"],
                                 capture_output=True, text=True, check=True)
            row = json.loads(out.stdout.strip().splitlines()[-1])
            print(f"{row['steps']:7d} {'value+jvp' if jac else 'value':>10s} {row['peak_rss_mib']:13.0f} "
                  f"{row['wall_s']:8.1f}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
