"""Honest twin experiment on a whole Lobovsky (2014) dam break in 2-D.

Observations: the gauges H1-H4 (the measured record's positions and times, every
``--every``-th sample) of a run at the true parameters whose lattice jitter seed
(1000) no fitting member uses. The fit starts 50 % off in every parameter and uses
the ensemble members 0..M-1, weights from their measured spread (EnsembleNoise).

    python benchmarks/twin.py --optimizer lm --out benchmarks/twin_lm_d0.02.nc
    python benchmarks/twin.py --optimizer nm --out benchmarks/twin_nm_d0.02.nc

Prints the fitted values, 95 % intervals, whether the truth is inside, the number
of simulations and the wall time; writes the fit history as netCDF.
"""
from __future__ import annotations

import argparse
import platform
import sys
import time
import warnings

import numpy as np
import xarray as xr

import jaxsph
from jaxsph import io as io_mod
from calibration import Problem, datasets, space_from_dict
from calibration.estimators import EnsembleDifference
from calibration.fit import EnsembleNoise, assess, levenberg_marquardt, nelder_mead
from calibration.observations import Observations, select
from calibration.parallel import InProcess, LocalProcesses, Runner
from calibration.results import fit_dataset

TRUTH = {"avis": 0.01, "bvis": 0.001, "h_over_d": 1.1}
# the upper h/d sets the neighbour cutoff of every run, so it is kept just above the start
BOUNDS = {"avis": (0.002, 0.05), "bvis": (2e-4, 0.005), "h_over_d": (1.0, 1.7)}


def twin_problem(d, t_end, every, tau, names, seed=1000):
    case = jaxsph.load_case("lobovsky2014").with_overrides(d=d, t_end=t_end)
    real = datasets.lobovsky2014_depths()
    real = select(real, real.time <= t_end)
    keep = np.zeros(real.size, bool)
    for x in np.unique(real.x):
        keep[np.flatnonzero(real.x == x)[::every]] = True
    real = select(real, keep)
    spec = {n: {"lower": BOUNDS[n][0], "upper": BOUNDS[n][1], "start": 1.5 * TRUTH[n]} for n in names}
    space = space_from_dict(spec)
    pr = Problem(case, space, real, tau=tau)
    truth = np.array([TRUTH[n] for n in names])
    dep, _ = pr.raw_series(truth, member=seed)
    # the twin's raw gauge series at the observation rows (the fit filters it like data)
    at_t = pr.interp @ dep
    value = at_t[np.arange(real.size), pr.point_index]
    obs = Observations("depth", real.time, real.x, real.y, value, np.full(real.size, np.nan),
                       source=f"twin: {dict(zip(names, truth))}, lattice seed {seed}, d = {d} m")
    return Problem(case, space, obs, tau=tau), truth


def _write(path, pr, h, truth, res, argv, status):
    ds = fit_dataset([pr], h, res, title="jaxsph twin experiment (Lobovsky 2014, 2-D)",
                     attrs={"command": " ".join(["python", "benchmarks/twin.py"] + (argv or sys.argv[1:]))})
    ds["truth"] = ("parameter", truth, {"long_name": "parameters of the run that made the observations"})
    ds.attrs["status"] = status
    io_mod.write_netcdf(ds, path)


def _assess(path, pr, truth, members, noise, runner, argv):
    """Intervals at a finished fit's optimum (theta_fit of ``path``), sigma measured at
    the fit's start as the fit measured it; the file gains the result variables."""
    old = io_mod.read_netcdf(path)
    res = assess(pr, EnsembleDifference(members=members), old.theta_fit.values, start=pr.space.start,
                 noise=noise, runner=runner)
    new = fit_dataset([pr], [], res)
    keep = old.drop_vars([v for v in old.data_vars if "iteration" not in old[v].dims and v != "truth"])
    ds = xr.merge([keep, new.drop_dims("iteration")], compat="override", combine_attrs="override")
    ds.attrs["assessed"] = (f"interval95, covariance, correlation, identifiable, jacobian, jacobian_se: by "
                            f"calibration.fit.assess at theta_fit, {members} members, jaxsph {jaxsph.__version__} "
                            f"({' '.join(['python', 'benchmarks/twin.py'] + (argv or sys.argv[1:]))}); "
                            f"{res.simulations:.0f} simulations, {res.wall_time_s:.0f} s")
    io_mod.write_netcdf(ds, path)
    return res


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--d", type=float, default=0.02)
    ap.add_argument("--t-end", type=float, default=1.964)
    ap.add_argument("--every", type=int, default=3, help="use every n-th measured sample time")
    ap.add_argument("--tau", type=float, default=0.05)
    ap.add_argument("--members", type=int, default=4)
    ap.add_argument("--params", default="avis,bvis,h_over_d")
    ap.add_argument("--optimizer", choices=["lm", "nm"], default="lm")
    ap.add_argument("--max-iter", type=int, default=8)
    ap.add_argument("--max-evals", type=int, default=60)
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--out", default=None)
    ap.add_argument("--assess", metavar="FIT.nc", default=None,
                    help="no fit: compute the intervals at the optimum stored in FIT.nc and add them to it")
    a = ap.parse_args(argv)
    names = a.params.split(",")
    t0 = time.perf_counter()
    pr, truth = twin_problem(a.d, a.t_end, a.every, a.tau, names)
    print(f"# twin: d = {a.d} m, {pr.n_steps} steps, {int(pr.setup(0).initial.active.sum())} particles, "
          f"{pr.observations.size} observations, members {a.members}, tau {a.tau} s; "
          f"{platform.node()} {platform.processor() or platform.machine()}, jaxsph {jaxsph.__version__}",
          flush=True)
    runner = Runner([pr], InProcess() if a.workers == 1 else LocalProcesses(a.workers))
    noise = EnsembleNoise(0.001)
    history = []

    def callback(it):  # the history so far, rewritten atomically after every evaluation
        history.append(it)
        if a.out:
            _write(a.out, pr, history, truth, None, argv, "running")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        if a.assess:
            res = _assess(a.assess, pr, truth, a.members, noise, runner, argv)
        elif a.optimizer == "lm":
            res = levenberg_marquardt(pr, EnsembleDifference(members=a.members), noise=noise, runner=runner,
                                      max_iter=a.max_iter, callback=callback)
        else:
            res = nelder_mead(pr, members=a.members, noise=noise, runner=runner, max_evals=a.max_evals,
                              callback=callback)
    runner.executor.close()
    print(res.summary())
    for w in caught:
        print(f"warning: {w.message}")
    for k, n in enumerate(names):
        line = f"{n}: truth {truth[k]:.5g}, fit {res.theta[k]:.5g} ({100 * (res.theta[k] / truth[k] - 1):+.1f} %)"
        if res.interval95 is not None:
            lo, hi = res.interval95[k]
            half = 0.5 * (hi - lo) / res.theta[k]
            line += f", 95 % [{lo:.5g}, {hi:.5g}] (+-{100 * half:.1f} %), truth inside: {lo <= truth[k] <= hi}"
        print(line)
    print(f"simulations {res.simulations:.0f}, wall time {res.wall_time_s:.0f} s "
          f"(total with set-up {time.perf_counter() - t0:.0f} s)")
    if a.out and not a.assess:
        _write(a.out, pr, res.history, truth, res, argv, "complete")
    return 0


if __name__ == "__main__":
    sys.exit(main())
