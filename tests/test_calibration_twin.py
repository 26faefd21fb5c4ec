"""Calibration runs that take the longest: the twin fit, and the same runs on worker processes and
dask (a file of its own so that the parallel test runner can put it beside the other calibration tests)."""
import numpy as np
import pytest

from helpers import tiny_front_problem as _tiny_front_problem


def test_local_processes_and_dask_give_the_in_process_results():
    from calibration.parallel import Dask, InProcess, LocalProcesses, Run, Runner

    pr = _tiny_front_problem(t_end=0.05)
    runs = [Run(0, (0.001,), m) for m in range(3)]
    # one run per program (batch 1) everywhere: the same programs, so identical results
    here = Runner([pr], InProcess(batch=1))(runs)
    pool = LocalProcesses(2, batch=1)  # each worker imports jax and compiles the rollout itself (~40 s)
    try:
        there = Runner([pr], pool)(runs)
    finally:
        pool.close()
    distributed = pytest.importorskip("distributed")
    with distributed.Client(processes=False, n_workers=1, threads_per_worker=2, dashboard_address=None) as client:
        on_dask = Runner([pr], Dask(client, batch=1))(runs)
    for a, b, c in zip(here, there, on_dask):
        # the same compiled program on the same CPU: identical
        np.testing.assert_array_equal(b, a)
        np.testing.assert_array_equal(c, a)


def test_twin_fit_recovers_bvis_from_50_percent_off():
    """An honest twin: observations from lattice seed 1000 at bvis = 0.001, fitted
    by members 0-7 from bvis = 0.0005, weights from the measured member spread (8 members:
    the intervals' realisation term is a covariance of the members' answers, and from 4 of
    them, 3 degrees of freedom, it is uncertain by a factor ~2).

    Measured: bvis = 0.00110 in 4 iterations (72 simulations), 95 % interval [0.00091, 0.00128].
    """
    from calibration.estimators import EnsembleDifference
    from calibration.fit import EnsembleNoise, levenberg_marquardt

    pr = _tiny_front_problem(truth=0.001)
    res = levenberg_marquardt(pr, EnsembleDifference(members=8), noise=EnsembleNoise(0.001), progress=False)
    lo, hi = res.interval95[0]
    assert lo <= 0.001 <= hi
    # the point estimate: measured 9.6 % off the truth; the bound is 3x that (the interval above is
    # the statistical statement, +-17 %, this one guards the optimiser's convergence)
    assert res.theta[0] == pytest.approx(0.001, rel=0.29)
    # the fit moved decisively from the start: the loss fell by more than half
    assert res.loss < 0.5 * res.history[0].loss
    assert res.identifiable[0]
