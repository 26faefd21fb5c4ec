"""Fitting: Levenberg-Marquardt with an estimator's Jacobian, a derivative-free
Nelder-Mead baseline on the same ensemble-mean loss, and the uncertainty of the fit.

The loss is the ensemble-mean weighted least squares of the filtered observables,

    L(theta) = 1/(2K) sum_k ((E_m y_k(theta) - y_obs,k) / sigma_k)^2,

optimised in the unconstrained coordinates of :class:`ParameterSpace`.
"""
from __future__ import annotations

import dataclasses
import math
import sys
import time
import warnings

import numpy as np

from .estimators import Estimate
from .rollout import Problem


@dataclasses.dataclass
class Iteration:
    theta: np.ndarray
    loss: float
    gradient: np.ndarray | None
    jacobian: np.ndarray | None
    accepted: bool
    damping: float
    simulations: float
    wall_time_s: float


@dataclasses.dataclass
class FitResult:
    names: list
    theta: np.ndarray
    loss: float
    history: list
    covariance: np.ndarray | None = None
    interval95: np.ndarray | None = None  # (P, 2)
    correlation: np.ndarray | None = None
    identifiable: np.ndarray | None = None
    simulations: float = 0.0
    wall_time_s: float = 0.0
    y: np.ndarray | None = None
    y_obs: np.ndarray | None = None

    def summary(self) -> str:
        lines = [f"loss {self.loss:.4g} after {len(self.history)} iterations, "
                 f"{self.simulations:.0f} simulations, {self.wall_time_s:.0f} s"]
        for k, n in enumerate(self.names):
            ci = "" if self.interval95 is None else f"  95 %: [{self.interval95[k, 0]:.4g}, {self.interval95[k, 1]:.4g}]"
            flag = "" if self.identifiable is None or self.identifiable[k] else "  NOT IDENTIFIABLE"
            lines.append(f"  {n:10s} {self.theta[k]:.5g}{ci}{flag}")
        return "\n".join(lines)


def _as_list(problems):
    problems = list(problems) if isinstance(problems, (list, tuple)) else [problems]
    names = problems[0].space.names
    for pr in problems[1:]:
        if pr.space.names != names or not np.allclose(pr.space.lower, problems[0].space.lower) \
                or not np.allclose(pr.space.upper, problems[0].space.upper):
            raise ValueError("all problems of one fit must share the same parameters and bounds")
    return problems


def joint_estimate(problems, estimator, theta) -> Estimate:
    """One estimate over several problems (cases): rows stacked, costs summed."""
    ests = [estimator(pr, theta) for pr in problems]
    se = None if any(e.jacobian_se is None for e in ests) else np.concatenate([e.jacobian_se for e in ests])
    return Estimate(np.concatenate([e.y for e in ests]), np.concatenate([e.jacobian for e in ests]),
                    np.concatenate([e.members_y for e in ests], axis=1)
                    if len({e.members_y.shape[0] for e in ests}) == 1 else ests[0].members_y,
                    se, sum(e.simulations for e in ests), sum(e.wall_time_s for e in ests))


def observed(problems) -> np.ndarray:
    return np.concatenate([pr.filtered_observations() for pr in problems])


def residuals(problems, y, sigma):
    return (y - observed(problems)) / sigma


def effective_samples(problem) -> float:
    if isinstance(problem, (list, tuple)):
        return sum(effective_samples(p) for p in problem)
    """Independent observations: a time-filtered dense record decorrelates over
    about sqrt(2 pi) tau, so K samples spanning T carry ~T / (sqrt(2 pi) tau)."""
    obs = problem.observations
    if problem.tau <= 0:
        return float(obs.size)
    groups = problem.point_index if obs.kind == "depth" else np.zeros(obs.size, int)
    total = 0.0
    for g in np.unique(groups):
        t = np.sort(obs.time[groups == g])
        span = t[-1] - t[0] if t.size > 1 else 0.0
        total += min(t.size, max(1.0, span / (math.sqrt(2 * math.pi) * problem.tau)))
    return total


def uncertainty(problems, theta, jac, r, sigma):
    """Covariance (P, P) of theta from the Jacobian (K, P) of the predictions and
    the weighted residuals r (K,): (J^T W J)^-1 s^2, inflated by K / K_eff for
    the time correlation of filtered records, s^2 the reduced chi-square (at least 1)."""
    k, p = jac.shape
    jw = jac / sigma[:, None]
    problems = _as_list(problems)
    space = problems[0].space
    k_eff = effective_samples(problems)
    dof = max(k_eff - p, 1.0)
    s2 = max(float(r @ r) * (k_eff / k) / dof, 1.0)
    info = jw.T @ jw * (k_eff / k)
    try:
        cov = np.linalg.inv(info) * s2
    except np.linalg.LinAlgError:
        cov = np.full((p, p), np.inf)
    sd = np.sqrt(np.clip(np.diag(cov), 0, np.inf))
    ci = np.stack([theta - 1.96 * sd, theta + 1.96 * sd], -1)
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov / np.outer(sd, sd)
    width = space.upper - space.lower
    identifiable = np.isfinite(sd) & (2 * 1.96 * sd < width)
    for name, ok in zip(space.names, identifiable):
        if not ok:
            warnings.warn(f"parameter '{name}' is not identifiable from these observations: its 95 % interval "
                          f"is wider than its bounds", stacklevel=2)
    return cov, ci, corr, identifiable


def _sigma(problems, noise_floor):
    s = np.concatenate([pr.observations.sigma for pr in problems])
    return np.where(np.isfinite(s), s, noise_floor)


def levenberg_marquardt(problems, estimator, *, start=None, noise_floor=0.005, max_iter=10,
                        tol=1e-3, damping=1e-2, progress=True, callback=None, history=None) -> FitResult:
    """Levenberg-Marquardt on the unconstrained coordinates with ``estimator``'s Jacobian.

    noise_floor: sigma (m) for observations without one (measure it: benchmarks/chaos.py).
    tol: stop when the relative loss decrease of an accepted step is below tol.
    callback(iteration) is called after every iteration (e.g. to append to a file).
    problems: one :class:`Problem` or several sharing the parameters (a joint fit).
    history: iterations of an interrupted fit to resume from (its last accepted
    iterate and damping are the starting point).
    """
    problems = _as_list(problems)
    sp = problems[0].space
    history = list(history or [])
    accepted = [it for it in history if it.accepted]
    if accepted:
        start, damping = accepted[-1].theta, accepted[-1].damping
    theta = np.asarray(sp.start if start is None else start, float)
    u = sp.to_unconstrained(theta)
    sigma = _sigma(problems, noise_floor)
    t_start = time.perf_counter() - (history[-1].wall_time_s if history else 0.0)
    sims = history[-1].simulations if history else 0.0

    def evaluate(th):
        est: Estimate = joint_estimate(problems, estimator, th)
        r = residuals(problems, est.y, sigma)
        return est, r, 0.5 * float(r @ r) / r.size

    est, r, loss = evaluate(theta)
    sims += est.simulations
    lam = damping
    rel = np.inf
    n_done = sum(1 for it in history if it.gradient is not None)
    for it in range(n_done, max_iter):
        ju = (est.jacobian / sigma[:, None]) * sp.dtheta_du(theta)[None, :]
        g = ju.T @ r / r.size
        a = ju.T @ ju / r.size
        history.append(Iteration(theta.copy(), loss, g.copy(), est.jacobian.copy(), True, lam, sims,
                                 time.perf_counter() - t_start))
        if callback:
            callback(history[-1])
        if progress:
            print(f"iteration {it}: loss {loss:.5g}  theta {dict(zip(sp.names, np.round(theta, 6).tolist()))}  "
                  f"{sims:.0f} simulations", file=sys.stderr)
        improved = False
        for _ in range(6):
            step = -np.linalg.solve(a + lam * np.diag(np.diag(a) + 1e-12), g)
            step = np.clip(step, -2.0, 2.0)  # at most a factor ~e^2 in the sigmoid's odds per step
            th_new = sp.from_unconstrained(u + step)
            est_new, r_new, loss_new = evaluate(th_new)
            sims += est_new.simulations
            if loss_new < loss:
                improved = True
                rel = (loss - loss_new) / loss
                u, theta, est, r, loss = u + step, th_new, est_new, r_new, loss_new
                lam = max(lam / 3, 1e-6)
                break
            history.append(Iteration(th_new.copy(), loss_new, None, None, False, lam, sims,
                                     time.perf_counter() - t_start))
            if callback:
                callback(history[-1])
            lam *= 4
        if not improved or rel < tol:
            break
    history.append(Iteration(theta.copy(), loss, None, est.jacobian.copy(), True, lam, sims,
                             time.perf_counter() - t_start))
    if callback:
        callback(history[-1])
    cov, ci, corr, ident = uncertainty(problems, theta, est.jacobian, r, sigma)
    return FitResult(sp.names, theta, loss, history, cov, ci, corr, ident, sims,
                     time.perf_counter() - t_start, est.y, observed(problems))


def nelder_mead(problems, *, members=8, start=None, noise_floor=0.005, max_evals=60,
                progress=True, callback=None) -> FitResult:
    """Derivative-free baseline: Nelder-Mead (scipy) on the same ensemble-mean loss."""
    from scipy.optimize import minimize

    problems = _as_list(problems)
    sp = problems[0].space
    theta0 = np.asarray(sp.start if start is None else start, float)
    sigma = _sigma(problems, noise_floor)
    t_start = time.perf_counter()
    history = []

    def loss_u(u):
        th = sp.from_unconstrained(np.asarray(u, float))
        y = np.concatenate([np.mean([pr.predict(th, member=m) for m in range(members)], 0) for pr in problems])
        r = residuals(problems, y, sigma)
        val = 0.5 * float(r @ r) / r.size
        history.append(Iteration(th.copy(), val, None, None, True, 0.0,
                                 members * len(problems) * (len(history) + 1), time.perf_counter() - t_start))
        if callback:
            callback(history[-1])
        if progress:
            print(f"evaluation {len(history)}: loss {val:.5g}  theta {np.round(th, 6).tolist()}", file=sys.stderr)
        return val

    res = minimize(loss_u, sp.to_unconstrained(theta0), method="Nelder-Mead",
                   options={"maxfev": max_evals, "xatol": 1e-2, "fatol": 1e-6})
    theta = sp.from_unconstrained(np.asarray(res.x, float))
    return FitResult(sp.names, theta, float(res.fun), history, simulations=members * len(problems) * len(history),
                     wall_time_s=time.perf_counter() - t_start)
