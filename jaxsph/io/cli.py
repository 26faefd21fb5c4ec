"""Command line: ``jaxsph run CASE --out result.nc``, ``calibrate``, ``gradient-report``, ``cases``, ``schema``."""
from __future__ import annotations

import argparse
import sys

from .. import __version__
from ..physics.coefficients import CALIBRATABLE, COEFFICIENTS


def _positive(text):
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text}") from None
    if not value > 0:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text}")
    return value


def _positive_int(text):
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 1, got {text}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 1, got {text}")
    return value


def _parser():
    ap = argparse.ArgumentParser(prog="jaxsph", description="Tis Isat weakly compressible SPH in JAX.")
    ap.add_argument("--version", action="version", version=f"jaxsph {__version__}")
    sub = ap.add_subparsers(dest="command", required=True)

    r = sub.add_parser("run", help="run a case and write its result Dataset to netCDF")
    r.add_argument("case", help="built-in case name (see `jaxsph cases`) or path to a TOML file")
    r.add_argument("--out", required=True, help="result file (netCDF4), written atomically")
    r.add_argument("--set", action="append", default=[], metavar="TABLE.KEY=VALUE",
                   help="a case setting, VALUE in TOML (a bare word is text), repeatable: e.g. "
                        "--set coupling.direction=two-way --set time.output_interval=0.25")
    r.add_argument("--d", type=_positive, metavar="METRES", help="particle size d (m)")
    r.add_argument("--t-end", type=_positive, metavar="SECONDS", help="end time (s)")
    for name in CALIBRATABLE:  # --avis, --bvis, --h-over-d
        c = COEFFICIENTS[name]
        r.add_argument("--" + name.replace("_", "-"), type=float,
                       help=f"{c.meaning}; accepted {c.lower:g}-{c.upper:g} (default: the case's)")
    r.add_argument("--precision", choices=["float32", "float64"], help="floating-point precision")
    r.add_argument("--model", choices=["2d", "3d", "coupled", "1d"],
                   help="channel cases: the 2-D width-averaged model, the full 3-D one, or the coupled 2-D/3-D "
                        "model (default: coupled where the case has a [coupling] interface, else the case's "
                        "dimensions; `jaxsph cases` lists each case's); 1d: the 1-D Saint-Venant model (any case "
                        "whose water rests on its bed; cell size [oned] dx, default d/2)")
    r.add_argument("--dx", type=_positive, metavar="METRES", help="1-D model: cell size (m)")
    r.add_argument("--snapshots", action="store_true", help="store particle positions/velocities at outputs")
    r.add_argument("--checkpoint-every", type=_positive_int, metavar="N",
                   help="write a restart file OUT.restart.npz every N output intervals (and on interruption)")
    r.add_argument("--resume", action="store_true",
                   help="continue from OUT.restart.npz (written by --checkpoint-every or an interruption)")
    r.add_argument("--no-memory-check", action="store_true",
                   help="go on with a case whose estimated memory exceeds what this machine has (refused otherwise)")
    r.add_argument("--quiet", action="store_true", help="no progress display")

    c = sub.add_parser("calibrate", help="fit avis, bvis, h/d to observations (a calibration job)")
    c.add_argument("job", help="job TOML file (see calibration.job)")
    c.add_argument("--out", required=True, help="fit result (netCDF4), rewritten atomically every iteration")
    c.add_argument("--resume", action="store_true", help="continue from the last iteration stored in --out")
    c.add_argument("--quiet", action="store_true")

    g = sub.add_parser("gradient-report", help="gradient estimators vs macroscopic differences over window lengths")
    g.add_argument("job", help="job TOML file: its first case, observations, parameters and start values")
    g.add_argument("--windows", type=_positive, nargs="+", required=True, metavar="SECONDS",
                   help="window lengths (s) from the start of the event")
    g.add_argument("--members", type=int, default=4, help="ensemble members (default 4)")
    g.add_argument("--ref-step", type=_positive, default=0.1,
                   help="relative step of the reference central difference (default 0.1)")
    g.add_argument("--step", type=_positive, default=0.1,
                   help="relative step of the ensemble-difference estimator (default 0.1, a job's default)")
    g.add_argument("--independent", action="store_true",
                   help="estimators on seeds members..2*members-1, independent of the reference's")
    g.add_argument("--estimators", nargs="+", default=["forward", "ensemble-difference"],
                   choices=["forward", "ensemble-difference", "restarted-tangents"],
                   help="which estimators to judge (default forward, ensemble-difference)")
    g.add_argument("--restart", type=_positive, default=0.25, metavar="SECONDS",
                   help="restart interval of the restarted-tangents estimator (default 0.25 s)")
    g.add_argument("--out", help="report Dataset (netCDF4)")
    g.add_argument("--quiet", action="store_true")

    pl = sub.add_parser("plot", help="the paper's figures from result files and observation CSVs")
    pl.add_argument("files", nargs="+", help="results (.nc: runs of any model, or a calibration result) and "
                                             "observations (.csv, the calibration format)")
    pl.add_argument("--out", metavar="DIR",
                    help="a folder for the figures, one file per figure (default: FIRST_RESULT_figures next to "
                         "it); a name ending in .png or .pdf is refused, since the figures are several files")
    pl.add_argument("--times", type=float, nargs="+", metavar="SECONDS",
                    help="profile and section times (default: the depth observations' times, else 4 outputs)")
    pl.add_argument("--format", default="png", choices=["png", "pdf"])

    v = sub.add_parser("vtk", help="particle snapshots of a result as VTK files for ParaView (.vtp + .pvd)")
    v.add_argument("result", help="a result with snapshots (jaxsph run ... --snapshots)")
    v.add_argument("--out", help="folder (default: RESULT_vtk next to it)")

    va = sub.add_parser("validate", help="run the measured and analytic cases at the default coefficients and "
                                         "score them against their references (a report: Markdown, netCDF, PNGs)")
    va.add_argument("--quick", action="store_true",
                    help="coarse particle sizes: about a minute on 2 cores (default: the fine sizes, tens of minutes)")
    va.add_argument("--out", default="validation", help="folder for validation.md, validation.nc and one PNG "
                                                        "per case (default: ./validation)")
    va.add_argument("--case", nargs="+", dest="only", metavar="NAME",
                    help="only these cases (lobovsky2014, bellos1992, martin-moyce, ritter, stoker)")
    va.add_argument("--quiet", action="store_true")

    sub.add_parser("cases", help="list the built-in cases")
    sc = sub.add_parser("schema", help="print the case TOML reference (every field: accepted values, default, units, "
                                       "meaning); --job: the calibration job file's")
    sc.add_argument("--job", action="store_true", help="the calibration job file's fields instead of the case's")
    sc.add_argument("--markdown", action="store_true", help="as a Markdown table (the one docs/ show)")
    return ap


def saint_venant_error():
    from ..models.saint_venant import OneDError

    return OneDError


def _run(args) -> int:
    from ..loop import interrupts
    from ..models import simulate
    from . import cases, files as io

    case = cases.load_case(args.case)
    if args.set:
        case = case.with_settings(args.set)
    io.check_writable(args.out, inputs=[case.path])  # before the run, not after it
    raw = case.raw
    if args.precision:
        raw.setdefault("time", {})["precision"] = args.precision
    if args.snapshots:
        raw.setdefault("output", {})["snapshots"] = True
    if args.model is None:
        args.model = case.model
    dims = {"2d": 2, "3d": 3}.get(args.model)
    if (args.checkpoint_every is not None or args.resume) and args.model == "1d":
        raise cases.CaseError("--checkpoint-every/--resume: the SPH models (2d, 3d, coupled); a 1-D run takes "
                              "seconds")
    if args.dx is not None and args.model != "1d":
        raise cases.CaseError("--dx: only for --model 1d (the SPH models take --d)")
    case = cases.case_from_dict(raw, path=case.path).with_overrides(
        d=args.d, t_end=args.t_end, dimensions=dims, **{name: getattr(args, name) for name in CALIBRATABLE})
    if args.model == "1d":
        from ..models import saint_venant

        s = saint_venant.setup(case, dx=args.dx)
        n, what = s.grid.x.size, f"1-D Saint-Venant, dx = {s.grid.dx:.3g} m"
        runner = lambda: saint_venant.run(case, setup_=s, progress=not args.quiet)
    else:
        from . import restart

        ck = None
        if args.checkpoint_every is not None or args.resume:
            every = 10 if args.checkpoint_every is None else args.checkpoint_every
            ck = restart.Checkpoint(f"{args.out}.restart.npz", every=every)
            from pathlib import Path

            if args.resume and not Path(ck.path).exists():
                print(f"note: --resume: no restart file {ck.path}; the run starts from t = 0", file=sys.stderr)
            elif not args.resume and Path(ck.path).exists():
                print(f"note: {ck.path} exists from an earlier run; this run's restart files replace it (--resume "
                      "continues from it instead)", file=sys.stderr)
        if args.model == "coupled":
            from ..models import coupled

            s = coupled.setup_coupled(case, check_memory=not args.no_memory_check)
            n, what = int(s.two.initial.active.sum()) + int(s.three.initial.active.sum()), \
                f"coupled 2-D/3-D (interface x = {s.iface.x:g} m, {s.iface.rows} rows across)"
            runner = lambda: coupled.run_coupled(case, setup_=s, progress=not args.quiet, checkpoint=ck,
                                                 resume=args.resume)
        else:
            s = simulate.setup(case, check_memory=not args.no_memory_check)
            n, what = int(s.initial.active.sum()), f"{case.dimensions}-D"
            runner = lambda: simulate.run(case, setup_=s, progress=not args.quiet, checkpoint=ck,
                                          resume=args.resume)
    interrupts.check()  # a stop signal during the set-up whose exception Python dropped
    if not args.quiet:
        size = f"{n} cells" if args.model == "1d" else f"{n} particles, d = {case.d:g} m"
        if args.model != "1d":
            from ..loop import memory

            est = memory.estimate(case, particles=n)
            size += f" (about {memory.gib(est.bytes)} of memory" + (
                f" of {memory.gib(est.available)} available)" if est.available is not None else ")")
        print(f"jaxsph {__version__}: case '{case.name}', {what}, {size}, "
              f"dt = {s.dt:.3g} s, {s.n_steps} steps, {case.time['precision']}", file=sys.stderr)
    from .restart import RestartError

    try:
        ds = runner()
    except RestartError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except simulate.Interrupted as err:  # a stop, not a failure: the partial result and restart file
        where, failed = io.write_or_keep(err.partial, args.out)
        print(f"{err}; partial result written to {where}" + (f" (could not write {failed})" if failed else "")
              + ("; continue with --resume" if args.checkpoint_every is not None or args.resume else ""),
              file=sys.stderr)
        return interrupts.exit_status(err.signal)
    except (simulate.SimulationError, saint_venant_error()) as err:
        print(f"error: {err}", file=sys.stderr)
        if err.partial is not None:
            where, failed = io.write_or_keep(err.partial, args.out)
            print(f"partial result written to {where}" + (f" (could not write {failed})" if failed else ""),
                  file=sys.stderr)
        return 3
    where, failed = io.write_or_keep(ds, args.out)
    if failed:
        print(f"error: could not write {failed}; the result is kept in {where}", file=sys.stderr)
        return 2
    if not args.quiet:
        print(f"wrote {args.out}: {ds.attrs['n_steps']} steps in {ds.attrs['wall_time_s']:.1f} s "
              f"(+{ds.attrs['compile_time_s']:.1f} s compile), "
              + (f"{ds.attrs['cell_steps_per_s']:.3g} cell-steps/s" if args.model == "1d"
                 else f"{ds.attrs['particle_steps_per_s']:.3g} particle-steps/s"), file=sys.stderr)
    return 0


def _gradient_report(args) -> int:
    from calibration import job as job_mod, report

    try:
        job = job_mod.load_job(args.job)
        if args.members < 2:
            raise job_mod.JobError(f"--members = {args.members}: accepted range >= 2 (the noise model needs a spread)")
        t_end = job.problems[0].case.time["t_end"]
        bad = [w for w in args.windows if w > t_end * (1 + 1e-9)]
        if bad:
            raise job_mod.JobError(f"--windows {bad}: accepted range (0, {t_end}] s (the job's t_end)")
    except job_mod.JobError as err:
        print(f"error in job: {err}", file=sys.stderr)
        return 2
    theta, _ = job_mod.job_start(job, progress=not args.quiet)
    executor = job_mod.executor_for(job)
    try:
        estimators = report.default_estimators(args.members, step=args.step, independent=args.independent,
                                               names=args.estimators, restart_s=args.restart)
        results = report.gradient_quality(job.problems[0], args.windows, theta=theta, members=args.members,
                                          estimators=estimators,
                                          ref_step=args.ref_step, executor=executor, progress=not args.quiet)
    finally:
        executor.close()
    names = job.problems[0].space.names
    print("\n".join(report.format_window(r, names) for r in results))
    if args.out:
        from . import files as io

        ds = report.to_dataset(results, names, {"job": str(args.job), "members": args.members,
                                                "ref_step": args.ref_step, "estimator_step": args.step,
                                                "restart_s": args.restart,
                                                "independent_members": int(args.independent),
                                                "command": "jaxsph gradient-report " + " ".join(sys.argv[2:])})
        io.write_netcdf(ds, args.out)
    return 0


def _plot(args) -> int:
    from pathlib import Path

    from calibration.observations import ObservationError

    from . import plot

    first = next((Path(f) for f in args.files if f.endswith(".nc")), Path(args.files[0]))
    out = Path(args.out) if args.out else first.with_name(first.stem + "_figures")
    if out.suffix.lower() in (".png", ".pdf"):
        print(f"error: --out {out}: names a folder, and the figures are several files (profiles, hydrographs, "
              f"front, ...); give a folder, e.g. --out {out.with_suffix('')}_figures", file=sys.stderr)
        return 2
    if out.exists() and not out.is_dir():
        print(f"error: --out {out}: exists and is not a folder", file=sys.stderr)
        return 2
    try:
        from calibration.observations import load_csv

        written = plot.plot_files(args.files, out, times=args.times, fmt=args.format, read_observations=load_csv)
    except (plot.PlotError, ObservationError, OSError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    for name, path in written.items():
        print(f"{name}: {path}", file=sys.stderr)
    return 0


def main(argv=None) -> int:
    """The command line; returns the exit status: 0 done, 2 bad input, 3 a run stopped by a
    fault, 128 + the signal's number for a command that a signal stopped (130 Ctrl-C, 143
    SIGTERM; its files are consistent and resumable)."""
    args = _parser().parse_args(argv)
    from ..loop import interrupts

    with interrupts.stop_on_signals():
        return _command(args)


def _command(args) -> int:
    from ..loop import interrupts

    try:
        return _dispatch(args)
    except KeyboardInterrupt:  # outside a run's own handling (imports, set-up, compilation): nothing was written
        signum = interrupts.received()
        print(f"interrupted by {interrupts.name(signum)}: nothing more is written", file=sys.stderr)
        return interrupts.exit_status(signum)


def _dispatch(args) -> int:
    from ..loop import interrupts
    from .cases import CaseError
    from .files import ResultFileError
    try:
        if args.command in ("run", "calibrate", "gradient-report", "validate"):
            from ..loop import xla_cache

            xla_cache.enable()  # the same programs come back: the same case again, a fit's workers
        if args.command == "run":
            return _run(args)
        if args.command == "calibrate":
            from pathlib import Path

            from calibration import job as job_mod

            from . import files as io

            try:
                job = job_mod.load_job(args.job)
                io.check_not_input(args.out, [args.job, *job_mod.input_files(job)])
                if not (args.resume and Path(args.out).is_file()):
                    io.check_writable(args.out)  # before the first iteration, not after it
                result = job_mod.run_job(job, args.out, resume=args.resume, progress=not args.quiet)
            except job_mod.FitInterrupted as err:  # a stop, not a failure: the file is resumable
                print(err, file=sys.stderr)
                return interrupts.exit_status(err.signal)
            except io.ResultFileError as err:  # the --out file, not the job
                print(f"error: {err}", file=sys.stderr)
                return 2
            except (job_mod.JobError, ValueError) as err:
                print(f"error in job: {err}", file=sys.stderr)
                return 2
            except OSError as err:  # the result file became unwritable during the fit (disk full, permissions)
                print(f"error: could not write {io.describe_write_error(err, args.out)}; the iterations written before "
                      "are in it (continue with --resume once it can be written)", file=sys.stderr)
                return 2
            print(result.summary(), file=sys.stderr)
            return 0
        if args.command == "gradient-report":
            return _gradient_report(args)
        if args.command == "plot":
            return _plot(args)
        if args.command == "validate":
            from . import validation

            try:
                rep = validation.validate(quick=args.quick, out=args.out, only=args.only, progress=not args.quiet)
            except (ValueError, OSError) as err:
                print(f"error: {err}", file=sys.stderr)
                return 2
            print(validation.markdown(rep))
            print(f"wrote {args.out}/validation.md, validation.nc and one PNG per case", file=sys.stderr)
            return 0
        if args.command == "vtk":
            from pathlib import Path

            from . import files as io, vtk

            src = Path(args.result)
            if not src.exists():
                print(f"error: {src}: no such file", file=sys.stderr)
                return 2
            try:
                pvd = vtk.write_snapshots(io.read_netcdf(src), Path(args.out) if args.out else
                                          src.with_name(src.stem + "_vtk"))
            except (vtk.VTKError, io.ResultFileError) as err:
                print(f"error: {err}", file=sys.stderr)
                return 2
            print(f"wrote {pvd} (open it in ParaView)", file=sys.stderr)
            return 0
        if args.command == "cases":
            from .cases import builtin_cases, load_case

            listed = [(name, load_case(name)) for name in builtin_cases()]
            width = max(len(name) for name, _ in listed)
            label = {"2d": "2-D", "3d": "3-D", "coupled": "coupled", "1d": "1-D"}
            print(f"{'case':{width}s}  {'model':7s}  description")
            for name, c in listed:
                print(f"{name:{width}s}  {label[c.model]:7s}  {c.description}")
            return 0
        if args.command == "schema":
            from .cases import describe_schema, schema_table

            if args.job:
                from calibration.job import job_schema_rows

                print(schema_table(job_schema_rows(), markdown=args.markdown))
            else:
                print(describe_schema(markdown=args.markdown))
            return 0
    except CaseError as err:
        print(f"error in case: {err}", file=sys.stderr)
        return 2
    except ResultFileError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    return 1


def console_main() -> None:
    """The ``jaxsph`` command: :func:`main`, and a command that a signal stopped exits at once
    once its files are written and its messages flushed, without waiting for the compiled
    chunk still running in XLA's threads (up to an output interval's computation, which
    no signal can cut short) or for the interpreter's shutdown beside them. Output piped into a
    reader that closed it (``jaxsph schema | head``) ends the command quietly."""
    import os

    try:
        status = main()
    except BrokenPipeError:
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # no second error at exit's flush
        sys.exit(1)
    if status >= 128:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(status)
    sys.exit(status)


if __name__ == "__main__":
    console_main()
