"""The Bellos et al. (1992) flume as a case: its geometry against the source's grid, its
measurements read with their provenance, its three models set up."""
import csv
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

import jaxsph
from jaxsph import coupled, observations, references, saint_venant as sv, setups


def _grid():
    with open(jaxsph.data_dir() / "bellos1992" / "geometry_modfreesurf2d_grid.csv") as f:
        rows = list(csv.DictReader(f))
    col = lambda k: np.array([float(r[k]) for r in rows])
    return col("x_rel_gate_m"), col("width_m"), col("initial_depth_m"), col("bed_elev_m_model_datum")


def test_the_case_s_width_and_reservoir_are_the_source_grid_s():
    """Width within 0.05 m (the grid's own cell) at every grid row; the level reservoir's
    volume within 1 % of the grid's initial water; bed slope and length as the grid's."""
    x, b, h0, z = _grid()
    case = jaxsph.load_case("bellos1992")
    ch = case.channel_geometry
    assert np.max(np.abs(np.asarray(ch.width_at(x)) - b)) <= 0.05
    assert ch.x_start == pytest.approx(x[0] - 0.0625) and ch.x_end == pytest.approx(x[-1] + 0.0625)
    assert ch.slope == pytest.approx((z[0] - z[-1]) / (x[-1] - x[0]), rel=0.01)
    xx = np.linspace(ch.x_start, ch.gate, 100_001)
    surface = float(ch.bed(ch.gate)) + case.channel["reservoir_depth"]
    volume = np.trapezoid(np.asarray(ch.width_at(xx)) * (surface - ch.bed(xx)), xx)
    grid_volume = np.sum(b * h0 * 0.125)  # 0.125 m rows
    assert volume == pytest.approx(grid_volume, rel=0.01)
    # the reservoir's depth at the upstream wall is the grid's
    assert surface - float(ch.bed(ch.x_start)) == pytest.approx(h0[0], abs=0.001)


def test_the_measured_hydrographs_are_read_at_the_case_s_gauges():
    obs = observations.bellos1992()
    assert list(obs.gauge.values) == ["G1", "G2", "G3", "G4", "G5", "G6"]
    assert int(np.isfinite(obs.depth.values).sum()) == 281 and int(np.nansum(obs.inserted.values)) == 2  # G6 at t = 0.01, 1.0 s
    case = jaxsph.load_case("bellos1992")
    gauges = dict(zip(*jaxsph.cases.gauge_positions(case)))
    for g, x in zip(obs.gauge.values, obs.gauge_x.values):
        assert abs(gauges[str(g)][0] - x) <= 0.0625 + 1e-9  # the grid row the source averaged
    ref = references.for_case(case)
    assert ref.scale == 0.15 and set(ref.gauges) == set(obs.gauge.values)
    assert "Bellos" in obs.attrs["provenance"]


def test_the_2d_3d_coupled_and_1d_models_set_up_from_the_one_case():
    case = jaxsph.load_case("bellos1992").with_overrides(d=0.03)
    assert int(setups.setup(case).initial.active.sum()) == 1382
    cs = coupled.setup_coupled(case)
    assert cs.iface.x == pytest.approx(1.062) and int(cs.two.initial.active.sum()) == 1382
    ds = sv.run(case.with_overrides(t_end=2.0))
    # at 2 s the 1-D front has passed G4 and not G6: the wave runs downstream through the throat
    g = ds.gauge_depth.sel(time=2.0, method="nearest")
    assert float(g.sel(gauge="G4")) > 0.03 and float(g.sel(gauge="G6")) == 0.0


def test_validation_scores_every_gauge_and_the_arrivals_against_their_digitised_brackets():
    """The scores of a 1-D run (seconds; the SPH runs are scored the same way from their
    gauge depths): an RMSE per gauge G1-G6 in % of H, and arrivals at the gauges that start
    dry (G4-G6) within or at a distance from the measured bracket; the same run moved later by
    2 s arrives later by the same 2 s at every gauge."""
    from jaxsph import validation

    case = jaxsph.load_case("bellos1992").with_overrides(t_end=12.0)
    ds = sv.run(case)
    ref = references.for_case(case)
    rows = validation.bellos_scores(ds, ref)
    rmse = {r["location"]: r for r in rows if r["quantity"] == "depth RMSE"}
    assert sorted(rmse) == ["G1", "G2", "G3", "G4", "G5", "G6"]
    # the 1-D model's RMSE at the reservoir's far end (G1) against the record: a few % of H
    assert 0.0 < rmse["G1"]["error"] < 10.0
    arrivals = [r for r in rows if r["quantity"].startswith("arrival")]
    assert [r["location"][:2] for r in arrivals] == ["G4", "G5", "G6"]
    for r in arrivals:  # the error is the distance to the bracket of digitised points around 5 mm
        [m] = ref.gauges[r["location"][:2]]
        k = int(np.argmax(m.value > validation.BELLOS_ARRIVAL_M))
        lo, hi, t = m.time[k - 1], m.time[k], r["model"]
        assert r["reference"] == hi and f"between {lo:.2f} and {hi:.2f} s" in r["location"]
        assert r["error"] == pytest.approx(0.0 if lo <= t <= hi else (t - hi if t > hi else t - lo), abs=1e-12)
    late = xr.concat([ds.isel(time=[0]), ds.assign_coords(time=ds.time + 2.0)], "time")  # dry 2 s longer
    moved = [r for r in validation.bellos_scores(late, ref) if r["quantity"].startswith("arrival")]
    for a, b in zip(arrivals, moved):
        assert b["model"] - a["model"] == pytest.approx(2.0, abs=0.05)


def test_a_job_fits_gauges_1_to_5_and_is_judged_on_gauge_6():
    """The built-in observations of a Bellos calibration: G1-G5 (digitised points at t >= 0,
    at the case's gauges), and G6 apart; a job on the case reads them, validated."""
    from calibration import datasets, job as job_mod

    fitted, judged = datasets.bellos1992_depths(), datasets.bellos1992_depths(("G6",))
    case = jaxsph.load_case("bellos1992")
    gauges = dict(zip(*jaxsph.cases.gauge_positions(case)))
    assert set(np.unique(fitted.x)) == {gauges[g][0] for g in ("G1", "G2", "G3", "G4", "G5")}
    assert set(np.unique(judged.x)) == {gauges["G6"][0]} and fitted.time.min() >= 0
    raw = observations.bellos1992()
    digitised = lambda k: int(((raw.time.values[k] >= 0) & (raw.inserted.values[k] == 0)).sum())
    assert fitted.size == sum(digitised(k) for k in range(5)) and judged.size == digitised(5) == 47
    job = job_mod.job_from_dict({"cases": [{"case": "bellos1992", "observations": "bellos1992", "t_end": 20.0}],
                                 "parameters": {"bvis": {"lower": 1e-5, "upper": 0.01, "start": "1d"}}})
    assert job.first_guess and job.problems[0].observations.size == int((fitted.time <= 20.0).sum())  # within t_end
    with pytest.raises(ValueError, match="gauges \\['G7'\\]"):
        datasets.bellos1992_depths(("G7",))
    shipped = job_mod.load_job(Path(__file__).parents[1] / "examples" / "jobs" / "bellos1992.toml")
    assert shipped.first_guess and [lv[0].case.d for lv in shipped.levels] == [0.03, 0.015]
    [pr] = shipped.problems
    assert pr.case.time["t_end"] == 10.0 and pr.observations.size == int((fitted.time <= 10.0).sum())
    assert set(np.unique(pr.observations.x)) == {gauges[g][0] for g in ("G1", "G2", "G3", "G4", "G5")}


def test_a_quick_fit_at_coarse_d_moves_bvis_towards_the_data():
    """A fit of bvis at d = 0.03 m to gauges G1-G5 over the first 4 s (14 digitised points),
    started at 8 times the case's default: a front far too slow (it passes 5 mm at G5 at 2.7 s,
    a second after the measured bracket's 1.69 s). The 1-D model's first guess on the same
    window lies below the start by far more than its search tolerance (measured 0.00014), and
    one Levenberg-Marquardt step of the SPH fit goes more than half the way down (measured
    0.008 -> 0.0023, loss 10.9 -> 8.8: these 14 points do not identify bvis, the job's 0-10 s
    window with its level at d = 0.015 m does). One lattice realisation and a fixed sigma of 3 mm
    (the digitised record gives none): the start's front is a second late, a
    signal no realisation's noise hides, so one member shows the step's direction (the job's
    ensemble and its noise model are tested in tests/test_calibration.py)."""
    from calibration import Problem, datasets, space_from_dict
    from calibration.estimators import EnsembleDifference
    from calibration.first_guess import oned_first_guess
    from calibration.fit import FixedNoise, levenberg_marquardt
    from calibration.observations import select

    case = jaxsph.load_case("bellos1992").with_overrides(d=0.03, t_end=4.0)
    obs = datasets.bellos1992_depths()
    obs = select(obs, obs.time <= 4.0)
    start = 0.008
    pr = Problem(case, space_from_dict({"bvis": {"lower": 1e-5, "upper": 0.02, "start": start}}), obs, tau=0.25)
    fg = oned_first_guess(pr, lower=1e-5, upper=0.02, sigma_floor=0.003)
    assert fg.bvis < start / 4 and not fg.on_bound
    res = levenberg_marquardt(pr, EnsembleDifference(members=1, rel_step=0.2), noise=FixedNoise(0.003),
                              max_iter=1, progress=False)
    first = res.history[0]
    assert first.theta[0] == pytest.approx(start) and res.loss < first.loss
    assert res.theta[0] < start / 2


def test_the_reservoir_gauges_follow_the_measured_drawdown_at_coarse_d():
    """G1 and G2 stand in the reservoir, where the flow is slow and the depth is the lattice's: at
    d = 0.03 m the reservoir is 4-5 whole layers whose top layer stands within d/2 of the level
    surface (fill "level"), so the axis depth there reads the water's to within d/2 = 10 % of H
    (G1 starts at 0.12 m for the grid's 0.133 m). The 2-D model at the defaults over the first
    10 s must follow the measured drawdown within that: depth RMSE < d/2 at G1 and G2 (measured
    7.2 and 4.1 % of H over 0-8 s, the 1-D model 0.7 and 1.6 %)."""
    from jaxsph import validation

    case = jaxsph.load_case("bellos1992").with_overrides(d=0.03, t_end=10.0)
    ds = jaxsph.run(case)
    rows = validation.bellos_scores(ds, references.for_case(case))
    rmse = {r["location"]: r["error"] for r in rows if r["quantity"] == "depth RMSE"}
    half_d = 100 * 0.5 * case.d / case.channel["reservoir_depth"]  # % of H
    assert 0.0 < rmse["G1"] < half_d and 0.0 < rmse["G2"] < half_d
