"""Case validation, netCDF round trip and atomic writes, fault detection, CLI."""
import dataclasses
import math
import os
import pickle
import re
import tomllib
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

import jaxsph
from jaxsph import cases, cli, observations
from jaxsph.io import files as io


def _base():
    return jaxsph.load_case("hydrostatic").raw


def _error(raw):
    with pytest.raises(jaxsph.CaseError) as info:
        cases.case_from_dict(raw)
    return str(info.value)


def test_malformed_toml_names_file_and_position(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text('name = "x"\ndimensions = 2\n[particles\nd = 0.01\n')
    with pytest.raises(jaxsph.CaseError, match="malformed TOML") as info:
        jaxsph.load_case(p)
    assert "bad.toml" in str(info.value) and "line" in str(info.value)


def test_unknown_key_lists_accepted_keys():
    raw = _base()
    raw["physics"]["bviss"] = 0.1
    msg = _error(raw)
    assert "physics.bviss" in msg and "bvis" in msg and "avis" in msg


@pytest.mark.parametrize("section,key,value,expect", [
    ("physics", "h_over_d", 2.5, "physics.h_over_d"),
    ("physics", "avis", -0.1, "physics.avis"),
    ("particles", "d", 0.0, "particles.d"),
    ("time", "cfl", 0.9, "time.cfl"),
])
def test_out_of_range_names_field_and_range(section, key, value, expect):
    raw = _base()
    raw[section][key] = value
    msg = _error(raw)
    assert expect in msg
    lo_hi = {"h_over_d": ("1", "2"), "avis": ("0", "1"), "d": ("0.0001", "10"), "cfl": ("0.01", "0.5")}[key]
    assert all(b in msg for b in lo_hi), msg


def test_wrong_type_and_missing_field():
    raw = _base()
    raw["particles"]["d"] = "fine"
    assert "particles.d" in _error(raw)
    raw = _base()
    del raw["time"]["t_end"]
    assert "time.t_end" in _error(raw)
    raw = _base()
    raw["fluid"][0]["z"] = [0.0, 0.5]
    assert "fluid[0].z" in _error(raw)


def test_unknown_builtin_lists_builtins():
    with pytest.raises(jaxsph.CaseError, match="lobovsky2014"):
        jaxsph.load_case("no-such-case")


def test_every_builtin_case_validates_and_round_trips_through_toml(tmp_path):
    names = jaxsph.builtin_cases()
    assert {"hydrostatic", "hydrostatic-3d", "ritter", "stoker", "poiseuille", "lobovsky2014",
            "martin-moyce"} <= set(names)
    for name in names:
        case = jaxsph.load_case(name)
        p = tmp_path / f"{name}.toml"
        p.write_text(case.to_toml())
        again = jaxsph.load_case(p)
        assert again.raw == case.raw


def test_a_case_is_immutable_and_changes_make_validated_copies():
    case = jaxsph.load_case("lobovsky2014")
    for change in (lambda: case.time.__setitem__("t_end", 1.0), lambda: case.physics.update(bvis=0.1),
                   lambda: case.fluid.append({}), lambda: case.fluid[0]["x"].__setitem__(1, 0.7),
                   lambda: case.output["gauges"].pop("H1")):
        with pytest.raises(TypeError, match="immutable"):
            change()
    with pytest.raises(dataclasses.FrozenInstanceError):
        case.d = 0.01
    raw = case.raw  # an editable copy: editing it leaves the case as it was
    raw["time"]["t_end"] = 0.1
    assert case.time["t_end"] != 0.1
    shorter = case.with_overrides(t_end=0.1, bvis=0.02)
    assert (shorter.time["t_end"], shorter.physics["bvis"]) == (0.1, 0.02)
    assert case.time["t_end"] != 0.1 and case.physics["bvis"] != 0.02
    with pytest.raises(jaxsph.CaseError, match="physics.bvis"):  # a copy is validated like a file
        case.with_overrides(bvis=-1.0)
    assert pickle.loads(pickle.dumps(case)) == case  # travels to worker processes


def test_lobovsky_case_matches_measurement_geometry():
    case = jaxsph.load_case("lobovsky2014")
    obs = observations.lobovsky2014()
    gauges = case.output["gauges"]
    for name, x in zip(obs.gauge.values, obs.gauge_x.values):
        assert gauges[name] == pytest.approx(x, abs=1e-4)
    assert case.domain["x"] == [0.0, 1.61]
    assert case.fluid[0]["x"] == [0.0, 0.6] and case.fluid[0]["z"] == [0.0, 0.3]
    # measured series start at rest at the column height and end at t* = 11.23
    h1 = obs.water_level.sel(series="H1_2")
    assert float(h1[0]) == pytest.approx(0.3)
    assert float(obs.time.max()) * math.sqrt(9.81 / 0.3) == pytest.approx(11.23, abs=0.01)


@pytest.fixture(scope="module")
def short_run():
    case = jaxsph.load_case("hydrostatic").with_overrides(t_end=0.02)
    raw = case.raw
    raw["time"]["output_interval"] = 0.01
    raw["output"]["snapshots"] = True
    return jaxsph.run(cases.case_from_dict(raw))


def test_netcdf_round_trip_keeps_values_and_attributes(short_run, tmp_path):
    ds = short_run
    path = io.write_netcdf(ds, tmp_path / "r.nc")
    umask = os.umask(0)
    os.umask(umask)
    assert path.stat().st_mode & 0o777 == 0o666 & ~umask  # not mkstemp's private 0600
    back = io.read_netcdf(path)
    for name in ds.data_vars:
        np.testing.assert_array_equal(back[name].values, ds[name].values)
        assert back[name].attrs.get("units") == ds[name].attrs.get("units"), name
    for key in ("case_toml", "jaxsph_version", "jaxsph_commit", "jax_version", "jaxlib_version", "jax_backend",
                "device_kind", "paper_doi", "param_avis", "param_bvis", "param_h_over_d",
                "n_steps", "n_particles", "wall_time_s", "particle_steps_per_s", "status"):
        assert back.attrs[key] == ds.attrs[key]
    assert back.depth.attrs["units"] == "m"
    assert list(back.gauge.values) == ["centre"]
    # the stored case reproduces the run's case
    case = cases.case_from_dict(cases.tomllib.loads(back.attrs["case_toml"]))
    assert case.time["t_end"] == 0.02


def test_provenance_names_the_commit_and_the_software_that_made_a_result(tmp_path):
    """A result's provenance: this clone's commit (as git reports it), JAX's versions and device,
    the paper's DOI; outside a clone, a commit that says why it is unknown."""
    import subprocess

    import jax
    import jaxlib

    prov = jaxsph.provenance()
    root = Path(jaxsph.__file__).resolve().parent.parent
    if (root / ".git").exists():
        head = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True,
                              check=True).stdout.strip()
        assert re.fullmatch(r"[0-9a-f]{40}(\+modified)?", prov["jaxsph_commit"])
        assert prov["jaxsph_commit"].split("+")[0] == head
    else:
        assert prov["jaxsph_commit"].startswith("unknown")
    assert prov["jax_version"] == jax.__version__ and prov["jaxlib_version"] == jaxlib.__version__
    assert prov["jax_backend"] == jax.default_backend() and prov["device_kind"] == jax.devices()[0].device_kind
    assert prov["jaxsph_version"] == jaxsph.__version__ and prov["paper_doi"] in prov["references"]
    assert io._git_commit(tmp_path) == "unknown: not run from a git clone"
    assert all(isinstance(v, (str, int)) for v in prov.values())  # netCDF attribute types


def test_write_is_atomic_when_writing_fails(short_run, tmp_path):
    path = tmp_path / "r.nc"
    io.write_netcdf(short_run, path)
    before = path.read_bytes()
    bad = short_run.copy()
    bad.attrs["unserialisable"] = {"a": 1}  # netCDF attributes cannot hold dicts
    with pytest.raises(TypeError, match="unserialisable|dict"):  # xarray's refusal, raised inside the temporary write
        io.write_netcdf(bad, path)
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["r.nc"]  # no temporary left behind


@pytest.mark.parametrize("fault", ["nan", "behind_wall"])
def test_fault_is_detected_reported_and_partial_result_kept(fault):
    raw = jaxsph.load_case("hydrostatic").with_overrides(t_end=0.05).raw
    raw["time"]["output_interval"] = 0.01
    case = cases.case_from_dict(raw)
    s = jaxsph.setup(case)
    v = np.asarray(s.initial.velocity).copy()
    x = np.asarray(s.initial.position)
    k = int(np.argmax(x[:, 0]))  # a particle on the right edge, top layer
    if fault == "nan":
        v[k, 0] = np.nan
    elif fault == "behind_wall":
        # the drift cannot take a particle through a plane (walls.contact_velocity): put one there
        k = int(np.argmin(x[:, 1]))
        x = x.copy()
        x[k, 1] = -0.25 * case.d
        s.initial = s.initial.replace(position=jnp.asarray(x, s.initial.position.dtype))
    s.initial = s.initial.replace(velocity=jnp.asarray(v, s.initial.velocity.dtype))
    with pytest.raises(jaxsph.SimulationError) as info:
        jaxsph.run(case, setup_=s)
    err = info.value
    assert k in err.particles.tolist()
    # a NaN or a particle behind a wall is in the initial state (step 0, checked with its initial rates)
    assert err.step == 0
    words = {"nan": "non-finite", "behind_wall": "behind a wall"}[fault]
    assert words in str(err) and "step 0 " in str(err)
    assert err.partial is not None and err.partial.sizes["time"] == 1
    assert err.partial.attrs["status"].startswith("stopped")


def test_a_particle_through_an_open_face_leaves_and_is_counted():
    """A face that is not a wall (here the tank's top) is open: a particle thrown through
    it leaves the set, its mass is counted in escaped_mass (not outflow_mass), the run
    completes with a warning naming the count."""
    raw = jaxsph.load_case("hydrostatic").with_overrides(t_end=0.03).raw
    raw["time"]["output_interval"] = 0.01
    case = cases.case_from_dict(raw)
    assert "z_upper" not in case.domain["walls"]
    s = jaxsph.setup(case)
    x = np.asarray(s.initial.position).copy()
    k = int(np.argmax(x[:, 0] + x[:, 1]))  # the top layer's right-most particle ...
    x[k, 1] = case.domain["z"][1] - 0.5 * case.d  # ... lifted far above the water, just below the top
    v = np.asarray(s.initial.velocity).copy()
    v[k, 1] = 5.0  # through the top within the first output interval
    s.initial = s.initial.replace(position=jnp.asarray(x, s.initial.position.dtype),
                                  velocity=jnp.asarray(v, s.initial.velocity.dtype))
    with pytest.warns(RuntimeWarning, match=r"1 particle\(s\) left the domain through a face that is not a wall"):
        ds, state = jaxsph.run(case, setup_=s, return_state=True)
    assert ds.attrs["status"] == "complete"
    m_k = float(s.initial.mass[k])
    assert ds.escaped_particles.values.tolist() == [0, 1, 1, 1]
    np.testing.assert_allclose(ds.escaped_mass.values, [0.0, m_k, m_k, m_k], rtol=1e-6)
    np.testing.assert_allclose(ds.total_mass + ds.escaped_mass, float(ds.total_mass[0]), rtol=1e-6)
    assert float(ds.outflow_mass.max()) == 0.0
    assert not bool(state.active[k]) and float(state.position[k, 1]) > case.domain["z"][1]
    assert ds.escaped_mass.attrs["units"] == "kg m-1"


def test_cases_lists_each_case_with_the_model_it_runs(capsys):
    """`jaxsph cases`: one aligned line per built-in case with its default model (coupled where the
    case has a coupling interface, else 2-D or 3-D by its dimensions, a profiled bed too)."""
    assert cli.main(["cases"]) == 0
    lines = capsys.readouterr().out.splitlines()
    names = jaxsph.builtin_cases()
    assert len(lines) == len(names) + 1 and lines[0].split() == ["case", "model", "description"]
    start = lines[0].index("model")
    listed = {ln.split()[0]: ln[start:].split()[0] for ln in lines[1:]}
    assert all(ln[start - 2:start] == "  " for ln in lines[1:])  # one column, whatever the names' lengths
    expect = {n: {"2d": "2-D", "3d": "3-D", "coupled": "coupled", "1d": "1-D"}[jaxsph.load_case(n).model]
              for n in names}
    assert listed == expect
    assert listed["rajar-case1"] == "coupled" and listed["ritter"] == "2-D" and listed["dambreak-3d"] == "3-D"
    assert listed["cadam-hump"] == "2-D"  # a profiled bed: the SPH models take it


def test_cli_runs_a_case_and_writes_a_result(tmp_path, capsys):
    out = tmp_path / "r.nc"
    rc = cli.main(["run", "hydrostatic", "--out", str(out), "--t-end", "0.01", "--d", "0.02"])
    assert rc == 0
    ds = jaxsph.read_netcdf(out)
    assert ds.attrs["particle_size_m"] == 0.02
    assert ds.attrs["status"] == "complete"
    assert float(ds.time[-1]) == pytest.approx(0.01, rel=0.05)
    err = capsys.readouterr().err
    assert "particle-steps/s" in err and "ETA" in err


def test_settings_change_a_case_as_its_file_would_and_bad_ones_name_the_field():
    """Case.with_settings: TOML values and bare words; a channel case's derived domain follows
    a new channel, a domain set by hand or by a setting stays; every bad setting is a CaseError
    that names the setting or the field and what is accepted."""
    case = jaxsph.load_case("rajar-case4")
    two = case.with_settings(["coupling.direction=two-way", 'channel.downstream="wall"', "physics.bvis=0.002"])
    assert (two.coupling["direction"], two.channel["downstream"], two.physics["bvis"]) == ("two-way", "wall", 0.002)
    assert case.coupling["direction"] == "one-way"  # the original is unchanged
    longer = case.with_settings(["channel.width=[[-33.0, 0.4], [40.0, 0.4]]"])
    assert longer.domain["x"][1] == pytest.approx(40.0) and case.domain["x"][1] == pytest.approx(35.0)
    by_hand = case.with_settings(["domain.x=[-33.0, 45.0]", "channel.width=[[-33.0, 0.4], [40.0, 0.4]]"])
    assert by_hand.domain["x"][1] == pytest.approx(45.0)
    assert by_hand.with_settings(["physics.avis=0.02"]).domain["x"][1] == pytest.approx(45.0)
    for bad, says in [("coupling.directionx=two-way", "coupling.directionx"),
                      ("coupling.direction=sideways", "coupling.direction"),
                      ("time.t_end=-1", "time.t_end"),
                      ("coupling.direction=one way", "not a TOML value"),
                      ("direction=two-way", "TABLE.KEY=VALUE"),
                      ("coupling.x_interface.x=1", "TABLE.KEY=VALUE"),
                      ("name.x=1", "'name' is a value")]:
        with pytest.raises(jaxsph.CaseError, match=re.escape(says)):
            case.with_settings([bad])


def test_cli_run_takes_case_settings_and_records_them(tmp_path, capsys):
    out = tmp_path / "r.nc"
    rc = cli.main(["run", "hydrostatic", "--out", str(out), "--t-end", "0.01", "--d", "0.02", "--quiet",
                   "--set", "time.output_interval=0.005", "--set", "physics.avis=0.02"])
    assert rc == 0
    ds = jaxsph.read_netcdf(out)
    np.testing.assert_allclose(ds.time.values, [0.0, 0.005, 0.01], atol=1e-3)
    recorded = tomllib.loads(ds.attrs["case_toml"])
    assert recorded["physics"]["avis"] == 0.02 and recorded["time"]["output_interval"] == 0.005
    assert cli.main(["run", "hydrostatic", "--out", str(tmp_path / "bad.nc"), "--set", "physics.avis=7"]) == 2
    msg = capsys.readouterr().err
    assert "physics.avis" in msg and "Traceback" not in msg
    assert not (tmp_path / "bad.nc").exists()


def test_cli_reports_bad_input_without_traceback(tmp_path, capsys):
    assert cli.main(["run", "hydrostatic", "--out", str(tmp_path / "r.nc"), "--h-over-d", "3"]) == 2
    msg = capsys.readouterr().err
    assert "physics.h_over_d" in msg and "Traceback" not in msg
    assert not (tmp_path / "r.nc").exists()


def test_the_command_line_keeps_compiled_programs_on_disk(tmp_path, monkeypatch):
    """xla_cache.enable (called by `jaxsph run/calibrate/gradient-report`): JAXSPH_CACHE_DIR or
    the user cache folder, 'off' to disable, and a JAX_COMPILATION_CACHE_DIR of the user's kept."""
    import jax
    from jax.experimental.compilation_cache import compilation_cache

    from jaxsph import xla_cache

    mine = os.environ.get("JAX_COMPILATION_CACHE_DIR")
    if mine:
        assert xla_cache.enable() == Path(mine)  # the user's (here: the test session's) own cache wins
    old = (jax.config.jax_compilation_cache_dir, jax.config.jax_persistent_cache_min_compile_time_secs)
    for name in ("JAX_COMPILATION_CACHE_DIR", "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS",
                 "JAX_COMPILATION_CACHE_MAX_SIZE"):
        monkeypatch.setenv(name, "")  # restored after the test
        monkeypatch.delenv(name)
    monkeypatch.setenv("JAXSPH_CACHE_DIR", "off")
    assert xla_cache.enable() is None
    monkeypatch.setenv("JAXSPH_CACHE_DIR", str(tmp_path / "xla"))
    try:
        assert xla_cache.enable() == tmp_path / "xla" and (tmp_path / "xla").is_dir()
        assert jax.config.jax_compilation_cache_dir == str(tmp_path / "xla")
        assert os.environ["JAX_COMPILATION_CACHE_DIR"] == str(tmp_path / "xla")  # worker processes inherit it
        monkeypatch.delenv("JAXSPH_CACHE_DIR")
        monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "home-cache"))
        monkeypatch.delenv("JAX_COMPILATION_CACHE_DIR")
        assert xla_cache.enable() == tmp_path / "home-cache" / "jaxsph" / "xla"
    finally:
        jax.config.update("jax_compilation_cache_dir", old[0])
        jax.config.update("jax_persistent_cache_min_compile_time_secs", old[1])
        compilation_cache.reset_cache()


def _generated_table(path, flag):
    text = (Path(__file__).resolve().parents[1] / path).read_text()
    begin = f"<!-- generated by `jaxsph schema{flag} --markdown`: edit the schema, not this table -->\n"
    assert begin in text, f"{path}: the generated table's marker is missing"
    return text.split(begin, 1)[1].split("\n<!-- end of generated table -->", 1)[0]


def test_schema_reference_in_the_docs_is_the_validators_own(capsys):
    """`jaxsph schema` (case) and `jaxsph schema --job` print every field the validators accept, with
    a default, units and a meaning; docs/guide.md and docs/calibration.md show exactly that output."""
    from calibration import job as job_mod

    rows = cases.schema_rows()
    fields = {f for f, *_ in rows}
    for sec, schema in cases.SCHEMA.items():
        assert {(sec + "." if sec else "") + k for k in schema} <= fields
    assert all(len(r) == 5 and r[4] for r in rows), "every field has a meaning"
    assert dict((f, u) for f, _, _, u, _ in rows)["physics.nu_laminar"] == "m2 s-1"
    assert cli.main(["schema"]) == 0
    text = capsys.readouterr().out
    assert all(f in text for f in fields)
    assert _generated_table("docs/guide.md", "") == cases.describe_schema(markdown=True)
    job_rows = job_mod.job_schema_rows()
    assert {f.split(".", 1)[1] for f, *_ in job_rows if f.startswith("estimator.")} == set(job_mod._EST)
    assert cli.main(["schema", "--job", "--markdown"]) == 0
    assert capsys.readouterr().out.rstrip("\n") == _generated_table("docs/calibration.md", " --job")
    # the defaults the job uses are the ones the schema shows
    job = job_mod.job_from_dict({"cases": [{"case": "martin-moyce", "observations": "martin-moyce", "d": 0.02,
                                            "t_end": 0.05}], "parameters": {"bvis": {"lower": 1e-4, "upper": 1e-2}}})
    assert job.estimator.members == job_mod._EST["members"][1]["ensemble-difference"]
    assert job.estimator.rel_step == job_mod._EST["rel_step"][1] and job.problems[0].tau == job_mod._OBS["tau"][1]
