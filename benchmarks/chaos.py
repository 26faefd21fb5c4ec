"""Predictability horizon and noise floor of the real model (issue 3's first measurement).

    python benchmarks/chaos.py [--d 0.02] [--members 8] [--t-end 1.964] [--delta 0.1]

On the lobovsky2014 case (2-D, side-wall friction on), float64:
1. tangent growth: forward-mode d(gauge depths)/d(theta) against central finite
   differences (relative step 1e-6) over the whole event; growth rate of the tangent
   norm and the horizon = first output time where they disagree by 10 %;
2. noise floor: spread of the gauge depths across ``members`` realisations that
   differ only by a seeded lattice jitter (0.05 d) at fixed parameters, against the
   systematic change of the ensemble mean for a +10 % change of each parameter,
   for the raw depths and for Gaussian time filters tau = 0.02, 0.05, 0.1 s.
Prints the tables that benchmarks/RESULTS.md records.
"""
from __future__ import annotations

import argparse
import os
import platform
import time

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

import jaxsph  # noqa: E402
from calibration import Parameter, ParameterSpace, Problem  # noqa: E402
from calibration.observations import Observations  # noqa: E402
from calibration.rollout import gaussian_filter_matrix  # noqa: E402

GAUGES = {"H1": 0.300, "H2": 0.865, "H3": 1.114, "H4": 1.3625}


def make_problem(d, t_end, delta):
    raw = jaxsph.load_case("lobovsky2014").with_overrides(d=d, t_end=t_end, delta=delta).raw
    raw["time"]["precision"] = "float64"
    case = jaxsph.cases.case_from_dict(raw)
    t = np.array([0.0, t_end])
    xs = np.array(list(GAUGES.values()))
    obs = Observations("depth", np.repeat(t, xs.size), np.tile(xs, t.size), np.full(t.size * xs.size, np.nan),
                       np.full(t.size * xs.size, 0.1), np.full(t.size * xs.size, np.nan))
    space = ParameterSpace((Parameter("avis", 0.001, 0.1, 0.01), Parameter("bvis", 1e-5, 0.01, 0.001),
                            Parameter("h_over_d", 1.0, 1.5, 1.1)))
    return Problem(case, space, obs, tau=0.0, output_interval=0.01), space


def horizon(problem, space, theta):
    rows = []
    for k, name in enumerate(space.names):
        e = np.zeros(space.size)
        e[k] = 1.0
        dep, _, ddep, _ = problem.raw_series(theta, tangents=e[None])
        step = 1e-6 * theta[k]
        up, _ = problem.raw_series(theta + step * e)
        dn, _ = problem.raw_series(theta - step * e)
        fd = (up - dn) / (2 * step)
        jv = ddep[0]
        norm_j = np.linalg.norm(jv, axis=1)
        err = np.linalg.norm(jv - fd, axis=1) / np.maximum(np.linalg.norm(fd, axis=1), 1e-300)
        t = problem.t_grid
        bad = np.flatnonzero((err > 0.1) & (t > 0.05))
        t_h = t[bad[0]] if bad.size else np.inf
        n_h = int(round(t_h / problem.dt)) if np.isfinite(t_h) else problem.n_steps
        # growth rate from the tangent norm beyond the horizon (log-linear fit)
        late = (t > min(t_h, t[-1]) * 0.5) & (norm_j > 0)
        rate = np.polyfit(t[late] / problem.dt, np.log(norm_j[late]), 1)[0] if late.sum() > 3 else np.nan
        rows.append((name, n_h, t_h, rate, norm_j.max()))
    return rows


def noise(problem, space, theta, members, taus, params=None, split=None):
    def series(th, m):
        return problem.raw_series(th, member=m)[0]  # (T, 4)

    base = np.stack([series(theta, m) for m in range(members)])
    out = []
    t = problem.t_grid
    windows = {"all": t >= 0} if split is None else {"all": t >= 0, f"t<{split}": t < split, f"t>={split}": t >= split}
    for k, name in enumerate(space.names):
        if params and name not in params:
            continue
        th = theta.copy()
        th[k] *= 1.1
        pert = np.stack([series(th, m) for m in range(members)])
        for tau in taus:
            f = gaussian_filter_matrix(t, tau)
            b = np.einsum("st,mtg->msg", f, base)
            p = np.einsum("st,mtg->msg", f, pert)
            for wname, w in windows.items():
                bw, pw = b[:, w], p[:, w]
                spread = np.sqrt(np.mean(np.var(bw, axis=0, ddof=1)))  # per-realisation rms spread (m)
                paired = pw - bw  # common random numbers: same lattice
                change = np.sqrt(np.mean(np.mean(paired, 0) ** 2))  # rms change of the mean (m)
                se = np.sqrt(np.mean(np.var(paired, 0, ddof=1) / members))
                out.append((name, tau, wname, spread, change, se, change / max(se, 1e-300)))
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--d", type=float, default=0.02)
    ap.add_argument("--members", type=int, default=8)
    ap.add_argument("--t-end", type=float, default=1.964)
    ap.add_argument("--delta", type=float, default=0.1)
    ap.add_argument("--skip-horizon", action="store_true")
    ap.add_argument("--params", nargs="*", default=None, help="subset of avis bvis h_over_d for the noise table")
    ap.add_argument("--split", type=float, default=0.8, help="window boundary (s) of the noise table")
    args = ap.parse_args()
    problem, space = make_problem(args.d, args.t_end, args.delta)
    theta = np.array([0.01, 0.001, 1.1])
    print(f"# {platform.node()}, {os.cpu_count()} cpus, jax {jax.__version__}, float64; lobovsky2014 d = {args.d} m, "
          f"delta = {args.delta}, {int(problem.setup(0).initial.active.sum())} particles, dt = {problem.dt:.3g} s, "
          f"{problem.n_steps} steps, theta = {theta.tolist()}")
    t0 = time.time()
    if not args.skip_horizon:
        print("| parameter | horizon (steps) | horizon (s) | tangent growth per step | max tangent norm |")
        print("|---|---|---|---|---|")
        for name, n_h, t_h, rate, mx in horizon(problem, space, theta):
            print(f"| {name} | {n_h} | {t_h:.3f} | {rate:.4f} (e-fold every {1 / rate if rate > 0 else np.inf:.0f}) "
                  f"| {mx:.3g} |")
    print("\n| parameter (+10 %) | tau (s) | window | realisation spread (mm) | change of ensemble mean (mm) | "
          "s.e. of change (mm) | change / s.e. |")
    print("|---|---|---|---|---|---|---|")
    for name, tau, wname, spread, change, se, snr in noise(problem, space, theta, args.members,
                                                            [0.0, 0.02, 0.05, 0.1], args.params, args.split):
        print(f"| {name} | {tau} | {wname} | {1e3 * spread:.2f} | {1e3 * change:.2f} | {1e3 * se:.2f} | {snr:.1f} |")
    print(f"# wall time {time.time() - t0:.0f} s")


if __name__ == "__main__":
    main()
