"""Gradient (Jacobian) estimators, as configuration objects.

Every estimator answers the same question: at parameters theta, what is the
expected filtered prediction y(theta) (K,) over lattice realisations, and its
Jacobian dy/dtheta (K, P)? They differ in how they pay for it:

* :class:`ForwardMode` -- the exact derivative of each member's rollout
  (``jax.jvp``, one tangent per parameter; memory flat in the number of steps).
  Valid only inside the predictability horizon: beyond it the tangents of an SPH
  rollout grow exponentially (particle-scale chaos) and carry no information
  about the expected observable (benchmarks/chaos.py measures the horizon).
* :class:`EnsembleDifference` -- central differences of the ensemble mean at
  macroscopic steps (a few per cent of theta) with common random numbers (each
  member keeps its lattice at theta +- step). This is the slope of the smoothed,
  expected loss itself, so it stays meaningful over a whole event; its noise is
  the paired spread / sqrt(members), reported with the estimate.
"""
from __future__ import annotations

import dataclasses
import time

import numpy as np

from .rollout import Problem


@dataclasses.dataclass
class Estimate:
    """y (K,) ensemble-mean filtered prediction; jacobian (K, P); members_y (M, K);
    jacobian_se (K, P) standard error of the Jacobian entries where the estimator has
    one (else None); simulations: number of forward-run equivalents; wall_time_s."""

    y: np.ndarray
    jacobian: np.ndarray
    members_y: np.ndarray
    jacobian_se: np.ndarray | None
    simulations: float
    wall_time_s: float


@dataclasses.dataclass(frozen=True)
class ForwardMode:
    """Exact forward-mode Jacobian, averaged over ``members`` realisations.

    Use for windows inside the predictability horizon (short runs, tests)."""

    members: int = 1

    def __call__(self, problem: Problem, theta) -> Estimate:
        t0 = time.perf_counter()
        ys, js = [], []
        for m in range(self.members):
            y, j = problem.predict_and_jacobian(np.asarray(theta, float), member=m)
            ys.append(y)
            js.append(j)
        js = np.stack(js)
        se = js.std(0, ddof=1) / np.sqrt(self.members) if self.members > 1 else None
        # one jvp costs about 2-3 forward runs; counted as 1 + P tangents
        return Estimate(np.mean(ys, 0), js.mean(0), np.stack(ys), se,
                        self.members * (1 + problem.space.size), time.perf_counter() - t0)


@dataclasses.dataclass(frozen=True)
class EnsembleDifference:
    """Central differences of the ensemble-mean prediction at a macroscopic step.

    members: realisations (lattice-jitter seeds 0..members-1), the same at theta and at
    theta +- step (common random numbers). rel_step: step as a fraction of theta
    itself (default 5 %), clipped to stay inside the bounds.
    """

    members: int = 8
    rel_step: float = 0.05

    def __call__(self, problem: Problem, theta) -> Estimate:
        t0 = time.perf_counter()
        theta = np.asarray(theta, float)
        sp = problem.space
        steps = self.rel_step * np.abs(theta)
        steps = np.minimum(steps, 0.49 * np.minimum(theta - sp.lower, sp.upper - theta))
        ys = np.stack([problem.predict(theta, member=m) for m in range(self.members)])
        diffs = np.empty((self.members, ys.shape[1], sp.size))
        for k in range(sp.size):
            e = np.zeros(sp.size)
            e[k] = steps[k]
            for m in range(self.members):
                diffs[m, :, k] = (problem.predict(theta + e, member=m)
                                  - problem.predict(theta - e, member=m)) / (2 * steps[k])
        se = diffs.std(0, ddof=1) / np.sqrt(self.members) if self.members > 1 else None
        return Estimate(ys.mean(0), diffs.mean(0), ys, se, self.members * (1 + 2 * sp.size),
                        time.perf_counter() - t0)
