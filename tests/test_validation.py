"""``jaxsph validate --quick``: the shipped measured cases at the default coefficients
against their measurements, and the report it writes. The analytic cases' scores
(``validation.ritter_scores``, ``stoker_scores``) are asserted in tests/test_dambreak.py
on that file's finer runs, so the suite runs each of them once."""
import dataclasses

import numpy as np
import pytest
import xarray as xr

import jaxsph
from jaxsph import cli, observations, references, validation


MEASURED = ("lobovsky2014", "martin-moyce", "cadam-hump-1d")  # the hump in 2-D SPH: tests/test_bed.py


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    out = tmp_path_factory.mktemp("validation")
    assert cli.main(["validate", "--quick", "--case", *MEASURED, "--out", str(out), "--quiet"]) == 0
    return out, xr.open_dataset(out / "validation.nc").load()


def _row(rep, case, quantity, location):
    k = np.flatnonzero((rep.case.values == case) & (rep.quantity.values == quantity) & (rep["location"].values == location))
    assert k.size == 1, (case, quantity, location)
    return {v: rep[v].values[k[0]] for v in rep.data_vars}


def test_the_report_is_complete(quick):
    out, rep = quick
    names = list(MEASURED)
    assert sorted(p.name for p in out.iterdir()) == sorted([f"{n}.png" for n in names] + ["validation.md", "validation.nc"])
    assert set(rep.case.values.tolist()) == set(names)
    assert rep.attrs["level"] == "quick" and rep.attrs["jaxsph_version"] == jaxsph.__version__
    assert rep.attrs["paper_doi"] == jaxsph.provenance()["paper_doi"]
    for c in (c for c in validation.CASES if c.name in MEASURED):  # at its quick size, its run time recorded
        rows = rep.case.values == c.name
        assert np.all(rep.d_m.values[rows] == c.d_quick) and np.all(rep.wall_time_s.values[rows] > 0)
    md = (out / "validation.md").read_text()
    assert md.count("\n| ") == rep.sizes["row"] + 1  # a header and one line per score
    # every gauge's RMSE (whole record, first wave) and every dry-bed gauge's arrival
    lob = rep.quantity.values[rep.case.values == "lobovsky2014"]
    assert sorted(set(lob.tolist())) == ["arrival time", "water level RMSE",
                                         f"water level RMSE, first wave (t <= {validation.FIRST_WAVE_S} s)"]
    assert lob.size == 4 + 3 + 4


def test_lobovsky_first_wave_within_the_goal_and_arrivals_follow_the_front(quick):
    """Over the first wave (t <= 0.8 s, before the wave reflected from the far wall returns),
    where the repeated experiments agree within 0.6-1.1 % of H, the coarse model's RMSE is
    below the issue's goal of 7 % of H at every gauge (measured 1.4-5.4 %). Over the whole
    record the repetitions themselves differ by up to 11 % of H (H2): no tighter bound than
    that scatter can be derived there, so the report prints it beside the model's."""
    _, rep = quick
    assert jaxsph.load_case("lobovsky2014").side_walls == "width"  # the tank's 0.15 m (SOURCE.md)
    first = f"water level RMSE, first wave (t <= {validation.FIRST_WAVE_S} s)"
    for gauge in ("H1", "H2", "H3", "H4"):
        row = _row(rep, "lobovsky2014", first, gauge)
        assert row["error"] < 7.0, (gauge, row["error"])
        if gauge != "H1":  # one series only at H1
            assert row["reference"] < 1.2
    # the front reaches the dry-bed gauges in order, each within the first wave
    arrivals = [_row(rep, "lobovsky2014", "arrival time", g)["model"] for g in ("H2", "H3", "H4")]
    assert np.all(np.diff(arrivals) > 0) and arrivals[-1] < validation.FIRST_WAVE_S


def test_scores_are_what_they_say():
    """The Martin-Moyce score against a run that is the measurement itself is zero; the
    Lobovsky score of the measured series against itself is zero RMSE and zero arrival error."""
    ref = references.for_case(jaxsph.load_case("martin-moyce"))
    m = ref.measured_front
    fake = xr.Dataset({"front_x": ("time", m.value)}, coords={"time": m.time})
    rows = validation.martin_moyce_scores(fake, ref)
    assert abs(rows[0]["error"]) < 1e-9 and abs(rows[1]["error"]) < 1e-9
    lob = references.for_case(jaxsph.load_case("lobovsky2014"))
    (h1,) = lob.gauges["H1"]  # H1's single series
    ds = xr.Dataset({"gauge_depth": (("time", "gauge"), h1.value[:, None])}, coords={"time": h1.time, "gauge": ["H1"]})
    rows = validation.lobovsky_scores(ds, dataclasses.replace(lob, gauges={"H1": [h1]}))  # the record, the first wave
    assert len(rows) == 2 and all(r["error"] == pytest.approx(0.0, abs=1e-9) for r in rows)
    # the reference is the shipped file's series, in SI units of the case
    obs = observations.lobovsky2014()
    t = obs.time.values[int(np.flatnonzero(obs.gauge.values == "H1")[0])]
    assert np.array_equal(h1.time, t[np.isfinite(t)]) and lob.scale == 0.3


def test_validate_refuses_a_file_as_its_folder_and_an_unknown_case(tmp_path, capsys):
    f = tmp_path / "report.png"
    f.write_text("")
    assert cli.main(["validate", "--quick", "--out", str(f), "--quiet"]) == 2
    assert "not a folder" in capsys.readouterr().err
    assert cli.main(["validate", "--quick", "--case", "nosuch", "--out", str(tmp_path / "v")]) == 2
    assert "unknown case" in capsys.readouterr().err


def _readme_table():
    from pathlib import Path
    import re

    text = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    m = re.search(r"<!-- generated by `jaxsph validate --quick` \(jax (\S+)\): (.*?) -->\n(.*?)\n<!-- end of generated table -->",
                  text, re.S)
    assert m, "README's generated validation table is missing"
    return m.group(1), m.group(3).splitlines()


def test_the_readme_shows_the_quick_validation_this_code_writes(quick):
    """README's table is `jaxsph validate --quick`'s own: every case it scores, and for the cases the
    suite runs here the very rows this code writes (the same software computes the same numbers; a
    table made with another JAX cannot be compared to the digit, and is then only checked for its rows)."""
    _, rep = quick
    version, rows = _readme_table()
    assert rows[:2] == validation.table(rep).splitlines()[:2]
    assert {r.split("|")[1].strip() for r in rows[2:]} == {c.name for c in validation.CASES}
    ours = validation.table(rep).splitlines()[2:]
    shown = [r for r in rows[2:] if r.split("|")[1].strip() in MEASURED]
    assert [r.split("|")[1:5] for r in shown] == [r.split("|")[1:5] for r in ours]  # case, d, quantity, location
    if version != rep.attrs["jax_version"]:
        pytest.skip(f"README's table was made with jax {version}, this is {rep.attrs['jax_version']}: regenerate it")
    assert shown == ours
