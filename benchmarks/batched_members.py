"""Members per hour: an ensemble-difference estimate's runs batched against one run per member.

The job: one EnsembleDifference estimate of the Lobovsky (2014) dam break's gauges H1-H4
(``--members`` lattice seeds x the 2P+1 parameter sets of P = 3 parameters), over the
first ``--t-end`` seconds. Each configuration has its own pool of ``--workers`` local
processes (kept between rounds, so compilation is paid in the warm-up round only); the
rounds are interleaved (batch 1, batch B, batch 1, batch B, ...) with a fresh memo each
round, and the table gives runs per hour per configuration (median and range over the timed
rounds) and the ratio to one run per member, round by round.

    python benchmarks/batched_members.py --d 0.02 --t-end 0.5 --members 4 --batch 1 14 --rounds 3

Paste the table into benchmarks/RESULTS.md with the command and the machine.
"""
from __future__ import annotations

import argparse
import os
import platform
import time

import numpy as np

import jaxsph
from calibration import Problem, datasets, space_from_dict
from calibration.estimators import EnsembleDifference
from calibration.observations import select
from calibration.parallel import LocalProcesses, Runner


def problem(d: float, t_end: float) -> Problem:
    case = jaxsph.load_case("lobovsky2014").with_overrides(d=d, t_end=t_end)
    obs = datasets.lobovsky2014_depths()
    obs = select(obs, obs.time <= t_end)
    space = space_from_dict({"avis": {"lower": 0.002, "upper": 0.05, "start": 0.01},
                             "bvis": {"lower": 2e-4, "upper": 0.005, "start": 0.001},
                             "h_over_d": {"lower": 1.0, "upper": 1.7, "start": 1.1}})
    return Problem(case, space, obs, tau=0.05)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--d", type=float, default=0.02)
    ap.add_argument("--t-end", type=float, default=0.5)
    ap.add_argument("--members", type=int, default=4)
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--batch", type=int, nargs="+", default=[1, 14], help="batch sizes to compare (the first is the reference)")
    ap.add_argument("--rounds", type=int, default=3, help="timed rounds after the warm-up")
    args = ap.parse_args()

    pr = problem(args.d, args.t_end)
    est = EnsembleDifference(members=args.members, rel_step=0.1)
    theta = pr.space.start
    runs = est.runs(0, pr, theta)
    n0 = int(np.sum(np.asarray(pr.setup(0).initial.active)))
    print(f"machine: {platform.node()} ({os.cpu_count()} cores), load {os.getloadavg()}")
    print(f"job: {len(runs)} value runs ({args.members} members x {2 * pr.space.size + 1} parameter sets), "
          f"Lobovsky d = {args.d} m, {n0} particles, {pr.n_steps} steps to t = {args.t_end} s, "
          f"{args.workers} worker processes per configuration")
    pools = {b: LocalProcesses(args.workers, batch=b) for b in args.batch}
    times = {b: [] for b in args.batch}
    ref = None
    try:
        for r in range(args.rounds + 1):
            for b in args.batch:
                runner = Runner([pr], pools[b])
                t0 = time.perf_counter()
                out = runner(runs)
                wall = time.perf_counter() - t0
                bad = sum(isinstance(o, Exception) for o in out)
                if r == 0:
                    print(f"  warm-up, batch {b}: {wall:.1f} s (compilation included){f'; {bad} failed' if bad else ''}")
                    if ref is None:
                        ref = np.stack(out)
                    else:
                        print(f"    largest difference of a prediction from batch {args.batch[0]}'s: "
                              f"{np.max(np.abs(np.stack(out) - ref)):.3g} m")
                    continue
                times[b].append(wall)
                print(f"  round {r}, batch {b}: {wall:.1f} s, {3600 * len(runs) / wall:.0f} runs/h, load {os.getloadavg()[0]:.2f}")
    finally:
        for p in pools.values():
            p.close()
    b0 = args.batch[0]
    print(f"\n| batch | runs per hour, median (range) | ratio to batch {b0}, median (range) |\n|---|---|---|")
    for b in args.batch:
        rate = 3600 * len(runs) / np.asarray(times[b])
        ratio = np.asarray(times[b0]) / np.asarray(times[b])
        print(f"| {b} | {np.median(rate):.0f} ({rate.min():.0f}-{rate.max():.0f}) | "
              f"{np.median(ratio):.2f} ({ratio.min():.2f}-{ratio.max():.2f}) |")


if __name__ == "__main__":
    main()
