"""Files a command writes and reads: a write that fails keeps the result elsewhere, a killed
writer's temporary file is cleaned up, an output never overwrites an input, a restart file
that cannot be read is named as such (exit 2, no traceback), and what a run does with an
existing or a missing restart file is said."""
import os
import subprocess
import sys

import numpy as np
import pytest
import xarray as xr
from hypothesis import HealthCheck, given, settings, strategies as st

import jaxsph
from jaxsph import cli
from jaxsph.io import files as io

RUN = ["--t-end", "0.2", "--d", "0.02", "--quiet"]  # the restart tests' hydrostatic run (compiled once)


def test_a_result_the_disk_cannot_take_is_kept_in_the_temporary_folder(tmp_path, monkeypatch, capsys):
    """netCDF's own error for a full disk ("NetCDF: HDF error", a RuntimeError, not an
    OSError): the run's result goes to a file in the temporary folder, named in one line,
    exit 2; nothing is left in the full folder."""
    full = tmp_path / "full"
    full.mkdir()
    real = xr.Dataset.to_netcdf

    def to_netcdf(self, path=None, *args, **kwargs):
        if path is not None and os.path.dirname(os.path.abspath(path)) == str(full):
            open(path, "ab").close()
            raise RuntimeError("NetCDF: HDF error")
        return real(self, path, *args, **kwargs)

    monkeypatch.setattr(xr.Dataset, "to_netcdf", to_netcdf)
    monkeypatch.setenv("TMPDIR", str(tmp_path / "spare"))
    (tmp_path / "spare").mkdir()
    import tempfile

    monkeypatch.setattr(tempfile, "tempdir", None)  # TMPDIR is read again
    assert cli.main(["run", "hydrostatic", "--out", str(full / "r.nc"), *RUN]) == 2
    err = capsys.readouterr().err
    assert "could not write" in err and "NetCDF: HDF error" in err and "Traceback" not in err
    kept = list((tmp_path / "spare").glob("jaxsph-r-*.nc"))
    assert len(kept) == 1 and str(kept[0]) in err
    ds = io.read_netcdf(kept[0])
    assert ds.attrs["status"] == "complete" and ds.sizes["time"] > 1
    assert list(full.iterdir()) == []  # neither the result nor its temporary file
    with pytest.raises(OSError, match="NetCDF: HDF error"):  # the Python API: an OSError naming the file
        jaxsph.write_netcdf(ds, full / "again.nc")


def test_a_temporary_file_a_killed_writer_left_is_removed_by_the_next_write(tmp_path):
    """SIGKILL during a write leaves ``.NAME.PID.XXXX.tmp``: the next write of NAME removes
    those whose writer is gone, and leaves a living writer's alone."""
    gone = subprocess.Popen([sys.executable, "-c", "pass"])
    gone.wait()
    left = tmp_path / f".r.nc.{gone.pid}.k1ll.tmp"
    left.write_bytes(b"")
    living = tmp_path / f".r.nc.{os.getppid()}.w0rk.tmp"
    living.write_bytes(b"")
    other = tmp_path / f".s.nc.{gone.pid}.k1ll.tmp"  # another file's
    other.write_bytes(b"")
    io.write_text(tmp_path / "r.nc", "x")
    assert not left.exists() and living.exists() and other.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([living.name, other.name, "r.nc"])


def test_a_sigkilled_write_leaves_a_temporary_that_the_next_write_removes(tmp_path):
    """The same with a real SIGKILL: a process killed inside the atomic block."""
    target = tmp_path / "big.nc"
    code = ("import os, signal, sys\nfrom jaxsph import io\n"
            f"with io.atomic_path({str(target)!r}) as tmp:\n"
            "    open(tmp, 'wb').write(b'half a file')\n"
            "    os.kill(os.getpid(), signal.SIGKILL)\n")
    proc = subprocess.run([sys.executable, "-c", code])
    assert proc.returncode == -9
    [left] = list(tmp_path.glob(".big.nc.*.tmp"))
    assert not target.exists()
    io.write_text(target, "whole")
    assert not left.exists() and target.read_text() == "whole"


def test_an_output_that_names_an_input_is_refused_before_anything_runs(tmp_path, capsys):
    case = tmp_path / "case.toml"
    case.write_text(jaxsph.load_case("hydrostatic").to_toml())
    before = case.read_text()
    assert cli.main(["run", str(case), "--out", str(case), "--quiet"]) == 2
    assert "is an input of this command" in capsys.readouterr().err and case.read_text() == before
    obs = tmp_path / "obs.csv"
    obs.write_text("time_s,x_m,depth_m\n0.05,0.1,0.05\n")
    job = tmp_path / "job.toml"
    job.write_text(f'[[cases]]\ncase = "{case}"\nobservations = "{obs}"\n'
                   '[parameters]\nbvis = {lower = 1e-4, upper = 0.01, start = 0.001}\n'
                   '[observable]\nnoise = "fixed"\n[estimator]\nmembers = 1\n')
    for out in (job, case, obs):
        text = out.read_text()
        assert cli.main(["calibrate", str(job), "--out", str(out), "--quiet"]) == 2
        err = capsys.readouterr().err
        assert f"--out {out}: is an input" in err and "error in job" not in err and out.read_text() == text


def test_a_restart_file_that_cannot_be_read_is_named_and_a_missing_or_replaced_one_is_said(tmp_path, capsys):
    out = tmp_path / "r.nc"
    args = ["run", "hydrostatic", "--out", str(out), *RUN, "--checkpoint-every", "1"]
    ck = tmp_path / "r.nc.restart.npz"
    assert cli.main(args + ["--resume"]) == 0  # no restart file yet: from t = 0, and it says so
    assert "no restart file" in capsys.readouterr().err and ck.exists()
    assert cli.main(args) == 0  # a fresh run over an existing restart file: it says so
    assert "exists from an earlier run" in capsys.readouterr().err
    whole = ck.read_bytes()
    for what, content in [("truncated", whole[: len(whole) // 2]), ("junk", b"not a restart file\n" * 10),
                          ("one array", None)]:
        if content is None:
            with open(ck, "wb") as f:
                np.save(f, np.arange(3))
        else:
            ck.write_bytes(content)
        assert cli.main(args + ["--resume"]) == 2, what
        err = capsys.readouterr().err
        assert "restart file" in err and ("unreadable" in err or "not a restart file" in err), (what, err)
        assert "Traceback" not in err and "pickled" not in err


@pytest.fixture(scope="module")
def finished_restart_file(tmp_path_factory):
    """A restart file written at a hydrostatic run's last output (a resume from it runs no step)."""
    from jaxsph import restart

    folder = tmp_path_factory.mktemp("restart")
    case = jaxsph.load_case("hydrostatic").with_overrides(t_end=0.2, d=0.02)
    ck = restart.Checkpoint(folder / "r.npz", every=1)
    whole = jaxsph.run(case, checkpoint=ck)
    return case, ck.path.read_bytes(), whole


MUTATIONS = ("truncate", "flip", "drop", "reshape", "retype", "step")


@settings(max_examples=60, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_a_mutated_restart_file_resumes_or_is_refused_as_a_restart_file(data, finished_restart_file,
                                                                        tmp_path_factory):
    """Bytes cut or flipped, a member dropped, an array of another shape or type, a step that is
    no output's: the resume gives the run's result or a RestartError naming the file, never
    another exception."""
    import io as io_

    from jaxsph import restart

    case, good, whole = finished_restart_file
    path = tmp_path_factory.mktemp("mutant") / "r.npz"
    kind = data.draw(st.sampled_from(MUTATIONS))
    if kind == "truncate":
        path.write_bytes(good[: data.draw(st.integers(0, len(good) - 1))])
    elif kind == "flip":
        b = bytearray(good)
        b[data.draw(st.integers(0, len(b) - 1))] ^= data.draw(st.integers(1, 255))
        path.write_bytes(bytes(b))
    else:
        with np.load(io_.BytesIO(good)) as z:
            arrays = {k: z[k] for k in z.files}
        key = data.draw(st.sampled_from(sorted(arrays)))
        if kind == "drop":
            del arrays[key]
        elif kind == "reshape":
            arrays[key] = np.zeros(np.shape(arrays[key]) + (data.draw(st.integers(1, 3)),))
        elif kind == "retype":
            arrays[key] = np.asarray("text")
        else:
            arrays["step"] = np.asarray(data.draw(st.integers(-5, 10 ** 6)), np.int64)
        with open(path, "wb") as f:
            np.savez(f, **arrays)
    try:
        ds = jaxsph.run(case, checkpoint=restart.Checkpoint(path, every=1), resume=True)
    except restart.RestartError as err:
        assert str(path) in str(err), str(err)
    else:
        assert ds.sizes["time"] == whole.sizes["time"]
