"""A real fit with a held-out check: the Lobovsky (2014) gauges, some fitted, one held out.

Fits ``--names`` to the gauges ``--fit`` (default H1-H3) of the whole measured record at
``--d``, then scores the case's default coefficients and the fit on the fitted gauges and on the
held-out ones (``--hold``, default H4): RMSE of the ensemble-mean prediction against the filtered
record, in % of H = 0.3 m. Writes the fit's netCDF (``--out``) and prints the table for RESULTS.md.

    python benchmarks/real_fit.py --d 0.01 --names avis bvis --members 4 --max-iter 4 --out fit.nc
    python benchmarks/real_fit.py --d 0.01 --names avis bvis h_over_d --fit H1 H2 H3 H4 --fit-until 0.8

``--fit-until T`` fits the first part of the record at the ``--fit`` gauges and holds out the rest
(t > T) at every gauge named.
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
from calibration.fit import EnsembleNoise, levenberg_marquardt
from calibration.observations import select
from calibration.parallel import LocalProcesses, Run, Runner
from calibration.results import fit_dataset

GAUGES = {"H1": 0.3, "H2": 0.865, "H3": 1.114, "H4": 1.3625}
BOUNDS = {"avis": (0.002, 0.05), "bvis": (2e-4, 0.005), "h_over_d": (1.0, 1.5)}
H = 0.3


def inside(name, value):
    """``value`` moved just inside ``name``'s bounds (LM starts strictly inside them)."""
    lo, hi = BOUNDS[name]
    return min(max(float(value), lo * 1.001), hi * 0.999)


def problem(case, names, gauges, tau, after=0.0):
    """The fit of ``names`` to ``gauges`` over ``after`` < t <= the case's t_end."""
    obs = datasets.lobovsky2014_depths()
    obs = select(obs, np.isin(obs.x, [GAUGES[g] for g in gauges]) & (obs.time <= case.time["t_end"])
                 & (obs.time > after))
    base = jaxsph.params_from_case(case)
    spec = {n: {"lower": BOUNDS[n][0], "upper": BOUNDS[n][1],
                "start": inside(n, getattr(base, n))} for n in names}
    return Problem(case, space_from_dict(spec), obs, tau=tau)


def rmse_percent(pr, runner, index, theta, members):
    ys = runner([Run(index, tuple(np.asarray(theta, float)), m) for m in range(members)])
    y = np.mean(np.stack(ys), 0)
    return 100 * float(np.sqrt(np.mean((y - pr.filtered_observations()) ** 2))) / H


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--d", type=float, default=0.01)
    ap.add_argument("--t-end", type=float, default=None, help="default: the whole record (the case's t_end)")
    ap.add_argument("--names", nargs="+", default=["avis", "bvis"], choices=sorted(BOUNDS))
    ap.add_argument("--fit", nargs="+", default=["H1", "H2", "H3"], choices=sorted(GAUGES))
    ap.add_argument("--hold", nargs="*", default=["H4"], choices=sorted(GAUGES))
    ap.add_argument("--fit-until", type=float, default=None,
                    help="fit the record up to this time (s) only, and hold out the rest of it at every gauge")
    ap.add_argument("--members", type=int, default=4)
    ap.add_argument("--max-iter", type=int, default=4)
    ap.add_argument("--tau", type=float, default=0.05)
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--out", default="real_fit.nc")
    args = ap.parse_args()

    case = jaxsph.load_case("lobovsky2014").with_overrides(d=args.d, t_end=args.t_end)
    if args.fit_until is not None:
        fitted = problem(case.with_overrides(t_end=args.fit_until), args.names, args.fit, args.tau)
        later = sorted(set(args.fit) | set(args.hold))
        held = problem(case, args.names, later, args.tau, after=args.fit_until)
        hold_label = "+".join(later) + f" after {args.fit_until} s"
    else:
        fitted = problem(case, args.names, args.fit, args.tau)
        held = problem(case, args.names, args.hold, args.tau) if args.hold else None
        hold_label = "+".join(args.hold)
    base = jaxsph.params_from_case(case)
    default = np.array([float(getattr(base, n)) for n in args.names])
    print(f"machine: {platform.node()} ({os.cpu_count()} cores), load {os.getloadavg()}; jaxsph {jaxsph.__version__}")
    print(f"Lobovsky at d = {args.d} m, {int(np.sum(np.asarray(fitted.setup(0).initial.active)))} particles, "
          f"{fitted.n_steps} steps to {fitted.case.time['t_end']} s; fitting {args.names} to {args.fit}, "
          f"holding out {hold_label}")
    executor = LocalProcesses(args.workers)
    problems = [fitted] + ([held] if held is not None else [])
    runner = Runner(problems, executor)
    t0 = time.perf_counter()
    try:
        start = np.array([inside(n, v) for n, v in zip(args.names, default)])
        res = levenberg_marquardt(fitted, EnsembleDifference(members=args.members), start=start,
                                  noise=EnsembleNoise(0.001), max_iter=args.max_iter, runner=runner, progress=True)
        fit_wall = time.perf_counter() - t0
        jaxsph.write_netcdf(fit_dataset([fitted], res.history, res, title="Lobovsky real fit (benchmarks/real_fit.py)",
                                        attrs={"held_out": hold_label, "fitted_gauges": " ".join(args.fit),
                                               "fitted_until_s": fitted.case.time["t_end"]}),
                            args.out)
        rows = [("fitted " + "+".join(args.fit), fitted, 0)]
        if held is not None:
            rows.append(("held out " + hold_label, held, 1))
        print(res.summary())
        iters = sum(1 for it in res.history if it.gradient is not None)
        print(f"fit: {iters} iterations, {res.simulations:.0f} simulations, {fit_wall:.0f} s "
              f"({fit_wall / max(iters, 1) / 60:.1f} min per iteration)")
        print("\n| gauges | RMSE at the defaults (% of H) | RMSE at the fit (% of H) | change |\n|---|---|---|---|")
        for label, pr, k in rows:
            before = rmse_percent(pr, runner, k, default, args.members)
            after = rmse_percent(pr, runner, k, res.theta, args.members)
            print(f"| {label} | {before:.2f} | {after:.2f} | {100 * (after - before) / before:+.0f} % |")
    finally:
        executor.close()


if __name__ == "__main__":
    main()
