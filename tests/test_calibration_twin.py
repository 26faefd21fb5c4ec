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


def test_a_fit_across_resolutions_recovers_a_hidden_bvis_at_both_levels(tmp_path):
    """A two-level ladder (d = a/6, then a/8) on a twin of a narrow column: the Martin & Moyce
    column in a synthetic flume 10 mm wide (side walls "width": their friction 2 bvis |v| v / b
    is the channel's, not the lattice's, so bvis means the same at both d). Observations: the
    front of a run at bvis = 0.001, d = a/6, lattice seed 1000, every 0.01 s. Both levels' 95 %
    intervals hold the truth, the levels agree, and the files record each level."""
    import jaxsph
    from calibration import job as job_mod

    a = 0.05715
    raw = jaxsph.load_case("martin-moyce").raw
    raw["domain"]["width"] = 0.01
    raw["physics"] = {"side_walls": "width"}
    raw["source"] = "synthetic: the Martin & Moyce column in a 10 mm flume (a twin, no measurement)"
    case_file = tmp_path / "narrow.toml"
    case_file.write_text(jaxsph.dump_toml(raw))
    twin = jaxsph.load_case(str(case_file)).with_overrides(d=a / 6, t_end=0.3, bvis=0.001)
    ds = jaxsph.run(twin.with_lattice(jitter=0.05, seed=1000))
    t = np.arange(0.02, 0.3 + 1e-9, 0.01)
    front = np.interp(t, ds.time.values, ds.front_x.values)
    obs = tmp_path / "front.csv"
    obs.write_text("time_s,front_x_m\n" + "".join(f"{ti:.4f},{xi:.6f}\n" for ti, xi in zip(t, front)))
    job_file = tmp_path / "ladder.toml"
    job_file.write_text(f'''name = "ladder twin"
[[cases]]
case = "{case_file}"
observations = "{obs}"
d = [{a / 6}, {a / 8}]
t_end = 0.3
[parameters]
bvis = {{ lower = 1e-4, upper = 0.005, start = 0.0005 }}
[estimator]
members = 8
[observable]
tau = 0.02
[parallel]
workers = 1
''')
    job = job_mod.load_job(job_file)
    assert [pr.case.d for pr in job.levels[1]] == [a / 8]
    res = job_mod.run_job(job, tmp_path / "fit.nc", progress=False)
    out = jaxsph.read_netcdf(tmp_path / "fit.nc")
    assert out.sizes["level"] == 2 and out.attrs["status"] == "complete"
    np.testing.assert_allclose(out.level_d.values, [a / 6, a / 8])
    for k in range(2):
        lo, hi = out.level_interval95.values[k, 0]
        assert lo <= 0.001 <= hi, (k, lo, hi)
        assert (tmp_path / f"fit.level{k}.nc").is_file()
    assert out.levels_agree.values.tolist() == [1]
    assert res.levels is not None and "level 1" in res.summary()
