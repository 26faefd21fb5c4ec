"""Step time of two checkouts of jaxsph side by side, interleaved (A, B, A, B, ...), over the
same run: did a change of the code around the step (not of its arithmetic) change its speed?

    python benchmarks/before_after.py OLD_CHECKOUT NEW_CHECKOUT [--case lobovsky2014 --d 0.01
        --t-end 0.4 --rounds 5]

Each round runs the case once in a fresh process of each checkout (its own ``import jaxsph``),
and reads the result's ``wall_time_s`` (stepping only, compilation excluded) and ``n_steps``.
Prints ms per step for each side (median and range over the rounds) and the ratio NEW / OLD
of the medians, with the machine's load average before and after.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys

SNIPPET = """
import json, sys, warnings
warnings.simplefilter("ignore")
import jaxsph
case = jaxsph.load_case({case!r}).with_overrides(d={d!r}, t_end={t_end!r})
ds = jaxsph.run(case)
print(json.dumps({{"wall": float(ds.attrs["wall_time_s"]), "steps": int(ds.attrs["n_steps"]),
                  "particles": int(ds.attrs["n_particles"]), "front": float(ds.front_x[-1])}}))
"""


def one(tree: str, args) -> dict:
    env = {**os.environ, "PYTHONPATH": tree}
    code = SNIPPET.format(case=args.case, d=args.d, t_end=args.t_end)
    out = subprocess.run([sys.executable, "-c", code], cwd=tree, env=env, capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("old")
    ap.add_argument("new")
    ap.add_argument("--case", default="lobovsky2014")
    ap.add_argument("--d", type=float, default=0.01)
    ap.add_argument("--t-end", type=float, default=0.4)
    ap.add_argument("--rounds", type=int, default=5)
    args = ap.parse_args(argv)
    print(f"# {platform.machine()} {os.cpu_count()} cores, load before {os.getloadavg()}")
    times = {"old": [], "new": []}
    fronts = {"old": set(), "new": set()}
    for r in range(args.rounds):
        for side in ("old", "new"):
            res = one(getattr(args, side), args)
            ms = 1e3 * res["wall"] / res["steps"]
            times[side].append(ms)
            fronts[side].add(res["front"])
            print(f"round {r} {side}: {ms:.3f} ms/step ({res['steps']} steps, {res['particles']} particles)",
                  flush=True)
    for side in ("old", "new"):
        t = times[side]
        print(f"{side}: median {statistics.median(t):.3f} ms/step, range {min(t):.3f}-{max(t):.3f}")
    print(f"ratio new/old of the medians: {statistics.median(times['new']) / statistics.median(times['old']):.3f}")
    print(f"same final front on both sides: {fronts['old'] == fronts['new']} ({sorted(fronts['old'] | fronts['new'])})")
    print(f"# load after {os.getloadavg()}")


if __name__ == "__main__":
    main()
