"""A signal stops a command: never taken for a run that blew up, files consistent and
resumable, the exit status 128 + the signal's number, the computation ended with it.

Signals are real ones (``signal.raise_signal``, ``os.kill``), delivered at moments the
commands' own progress defines: the n-th simulation after the fit's first recorded point,
a compiled chunk under way."""
import os
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

import jaxsph
from jaxsph import cli

from helpers import ctrl_c_raises

JOB = """
name = "interrupted-fit"
[[cases]]
case = "lobovsky2014"
observations = "lobovsky2014"
d = 0.05
t_end = 0.1
[parameters]
h_over_d = { lower = 1.0, upper = 1.5, start = 1.4 }
[estimator]
kind = "ensemble-difference"
members = 1
[optimizer]
max_iter = 2
[observable]
noise = "fixed"
noise_floor = 0.005
[parallel]
workers = 1
"""
COMPARED = ("theta", "loss", "accepted", "start", "simulations", "damping")
pytestmark = pytest.mark.filterwarnings("ignore:parameter 'h_over_d' is not identifiable")


@pytest.fixture(scope="module")
def fit(tmp_path_factory):
    """The job file and its uninterrupted fit's file."""
    folder = tmp_path_factory.mktemp("fit")
    job = folder / "job.toml"
    job.write_text(JOB)
    assert cli.main(["calibrate", str(job), "--out", str(folder / "whole.nc"), "--quiet"]) == 0
    whole = jaxsph.read_netcdf(folder / "whole.nc")
    assert whole.attrs["status"] == "complete" and whole.sizes["iteration"] >= 4
    return job, whole


def signal_at_run(monkeypatch, out, n, signum):
    """Deliver ``signum`` during the ``n``-th simulation (1: the first) after the fit's first
    point is in ``out``, at its second output (a compiled chunk has run, more are to come)."""
    real, seen = jaxsph.run_program, {"n": 0}

    def run_program(program, **kw):
        if not os.path.exists(out):
            return real(program, **kw)
        seen["n"] += 1
        hit = (lambda i, t, r: i == 2 and signal.raise_signal(signum)) if seen["n"] == n else None
        return real(program, **kw, on_output=hit)

    monkeypatch.setattr(jaxsph, "run_program", run_program)
    return seen


def assert_same_fit(path, whole):
    ds = jaxsph.read_netcdf(path)
    assert ds.attrs["status"] == "complete" and ds.sizes["iteration"] == whole.sizes["iteration"]
    for name in COMPARED:
        np.testing.assert_array_equal(ds[name].values, whole[name].values, err_msg=name)
    np.testing.assert_array_equal(ds.theta_fit.values, whole.theta_fit.values)


@pytest.mark.parametrize("moment", [1, 2], ids=["during-a-trial", "during-a-gradient-batch"])
def test_ctrl_c_in_a_fit_stops_it_resumably_and_the_resumed_fit_is_the_uninterrupted_one(moment, fit, tmp_path,
                                                                                        monkeypatch, capsys):
    """Ctrl-C during the trial step after the first iteration (the run is no blow-up: no NaN
    loss, no rejected trial recorded) and during the next iteration's gradient batch: exit
    130, one line saying so, the file "interrupted" with the points before it; the resumed fit
    equals the uninterrupted one entry for entry, its simulation count included."""
    job, whole = fit
    out = tmp_path / "fit.nc"
    args = ["calibrate", str(job), "--out", str(out), "--quiet"]
    with monkeypatch.context() as m:
        seen = signal_at_run(m, out, moment, signal.SIGINT)
        with ctrl_c_raises():  # whatever the disposition the test process started with
            assert cli.main(args) == 130
    assert seen["n"] == moment  # the fit stopped in that run: none after it
    err = capsys.readouterr().err
    assert "fit interrupted by SIGINT (Ctrl-C)" in err and "--resume" in err
    assert "Traceback" not in err and "warning" not in err  # no run "failed", no point rejected for it
    part = jaxsph.read_netcdf(out)
    assert part.attrs["status"].startswith("interrupted") and 1 <= part.sizes["iteration"] < whole.sizes["iteration"]
    assert np.all(np.isfinite(part.loss.values))
    for name in COMPARED:  # what it recorded is the uninterrupted fit's beginning
        np.testing.assert_array_equal(part[name].values, whole[name].values[:part.sizes["iteration"]], err_msg=name)
    assert cli.main(args + ["--resume"]) == 0
    assert_same_fit(out, whole)


def test_sigterm_stops_jaxsph_calibrate_with_143_and_its_file_resumes(fit, tmp_path):
    """The ``jaxsph`` command itself (its console entry) in a process of its own: SIGTERM
    during the first trial step ends it with status 143 and the file "interrupted"."""
    job, whole = fit
    out = tmp_path / "fit.nc"
    script = textwrap.dedent(f"""
        import os, signal, jaxsph
        from jaxsph import cli
        real, seen = jaxsph.run_program, {{"n": 0}}
        def run_program(program, **kw):
            if os.path.exists({str(out)!r}):
                seen["n"] += 1
                if seen["n"] == 1:
                    kw["on_output"] = lambda i, t, r: i == 2 and os.kill(os.getpid(), signal.SIGTERM)
            return real(program, **kw)
        jaxsph.run_program = run_program
        import sys
        sys.argv = ["jaxsph", "calibrate", {str(job)!r}, "--out", {str(out)!r}, "--quiet"]
        cli.console_main()
        """)
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 143, proc.stderr[-3000:]
    assert "fit interrupted by SIGTERM" in proc.stderr and "Traceback" not in proc.stderr
    assert jaxsph.read_netcdf(out).attrs["status"].startswith("interrupted")
    assert cli.main(["calibrate", str(job), "--out", str(out), "--quiet", "--resume"]) == 0
    assert_same_fit(out, whole)


def test_sigterm_ends_jaxsph_run_within_a_chunk_whatever_its_output_interval(tmp_path):
    """One output interval of 2 x 10^6 steps (hours of computation): SIGTERM while its compiled
    chunk runs ends the process within seconds (the chunk is not run to its end in XLA's
    threads), status 143, the partial result written; the same at start-up, during the
    compilation (no crash at the interpreter's shutdown beside a running compilation)."""
    out = tmp_path / "h.nc"
    args = ["run", "hydrostatic", "--d", "0.02", "--set", "time.t_end=1000", "--set", "time.output_interval=1000",
            "--out", str(out), "--quiet"]
    script = textwrap.dedent(f"""
        import dataclasses, os, signal, sys, threading
        from jaxsph import cli, simulate
        real = simulate.program
        def program(*a, **k):  # SIGTERM 2 s into the first compiled chunk
            p = real(*a, **k)
            compile_ = p.compile
            def compiled(carry, step):
                chunk = compile_(carry, step)
                def timed(carry, step):
                    threading.Timer(2.0, os.kill, (os.getpid(), signal.SIGTERM)).start()
                    print("chunk", flush=True)
                    return chunk(carry, step)
                return timed
            return dataclasses.replace(p, compile=compiled)
        simulate.program = program
        sys.argv = ["jaxsph", *{args!r}]
        cli.console_main()
        """)
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 143, proc.stderr[-3000:]
    assert "chunk" in proc.stdout and "interrupted by SIGTERM at t = 0 s" in proc.stderr
    part = jaxsph.read_netcdf(out)
    assert part.attrs["status"].startswith("interrupted") and part.sizes["time"] == 1
    # the whole command: set-up, compilation, 2 s of the chunk, the partial file; the chunk alone
    # would take hours
    assert time.perf_counter() - t0 < 120
    out.unlink()
    # at start-up: the signal as the command begins (set-up, compilation)
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen([sys.executable, "-m", "jaxsph.io.cli", *args[:-1]], stderr=subprocess.PIPE, text=True,
                            env=env)
    time.sleep(1.0)
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(120) == 143, proc.stderr.read()[-3000:]
    assert "SIGTERM" in proc.stderr.read()
