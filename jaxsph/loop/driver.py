"""The run loop every model shares (the SPH 2-D/3-D model, the coupled model, the 1-D model).

A model describes one run as a :class:`Program`: its carry (the state and whatever travels
with it, e.g. neighbour lists), a compiled chunk that advances the carry by one output
interval, a check of the chunk's outcome, its observables and the Dataset they make. The
driver (:func:`run`) owns what every run needs the same way:

- the chunks between outputs, timed (``wall_time_s`` is stepping only; ``compile_time_s``
  is the chunk's compilations in this process: the first, and those for buffers re-sized
  after an overflow or by the model between outputs);
- a buffer that overflowed in a chunk (a neighbour list, a coupled model's 3-D slots): the
  check answers :class:`Redo` with re-allocated buffers, and the driver runs the chunk again
  from its start, so an overflow never changes a result;
- a fault (NaN, a particle behind a wall, ...): the check answers :class:`Fault`, and the
  driver raises :class:`SimulationError` with the outputs so far in ``.partial``;
- restart checkpoints every N outputs and on an interruption, and resuming from them
  bit for bit (:mod:`jaxsph.restart`); the state, its outputs and its restart file advance
  together or not at all (:func:`jaxsph.interrupts.deferred`);
- the progress line.
"""
from __future__ import annotations

import dataclasses
import os
import sys
import time as _time
import warnings
from typing import Any, Callable

import jax
import numpy as np

from ..io import restart
from . import interrupts, precision

MAX_REALLOCATIONS = 8


def schedule(t_end: float, output_interval: float, dt_max: float) -> tuple[float, int, int]:
    """Evenly spaced outputs, the last at ``t_end`` (s), every model alike: the interval is
    t_end / ceil(t_end / output_interval) (never longer than asked) and dt (s) the largest
    step up to ``dt_max`` that divides it. Returns (dt, steps per output, outputs)."""
    n_outputs = max(1, int(np.ceil(t_end / output_interval - 1e-9)))
    interval = t_end / n_outputs
    output_every = max(1, int(np.ceil(interval / dt_max)))
    if interval < 0.5 * dt_max:  # the outputs, not stability, set the step: say what it costs
        warnings.warn(f"time.output_interval = {output_interval:g} s is shorter than the stable step {dt_max:.3g} s: "
                      f"the step is the output interval, {dt_max / interval:.3g} times the steps stability needs "
                      f"(an output every {dt_max:.3g} s or more costs nothing extra)", RuntimeWarning, stacklevel=3)
    return interval / output_every, output_every, n_outputs


class SimulationError(RuntimeError):
    """A run that blew up. ``partial`` holds the Dataset of the outputs before it."""

    def __init__(self, message, partial=None, step=None, time=None, particles=None):
        super().__init__(message)
        self.partial = partial
        self.step = step
        self.time = time
        self.particles = particles


class Interrupted(SimulationError):
    """A run stopped by a signal (Ctrl-C, SIGTERM) or a KeyboardInterrupt: no blow-up. The
    outputs so far are in ``partial`` (``status`` "interrupted: ..."), the restart file, if
    one was asked for, is written; ``signal``: the signal's number (None: not known, e.g. a
    KeyboardInterrupt raised by code; :mod:`jaxsph.interrupts`)."""

    def __init__(self, message, partial=None, step=None, time=None, particles=None, signal=None):
        super().__init__(message, partial=partial, step=step, time=time, particles=particles)
        self.signal = signal


@dataclasses.dataclass(frozen=True)
class Redo:
    """The chunk's buffers were too small: run it again from ``carry`` (the chunk's start
    with larger buffers). Counted in ``reallocations``."""

    carry: Any


@dataclasses.dataclass(frozen=True)
class Fault:
    """The chunk went wrong: stop with ``message``; ``step``, ``particles``: where and who
    (None where it is no particle's fault, e.g. an interface buffer)."""

    message: str
    step: int | None = None
    particles: np.ndarray | None = None


@dataclasses.dataclass(frozen=True)
class Restartable:
    """How a program's carry goes into a restart file and back.

    builders: the neighbour builders by the names the file stores their lists under (each
    must be ``restorable``). split(carry) -> (state pytree, {name: neighbour list});
    join(state, lists, counters) -> carry (a model whose buffers can be resized re-builds
    what depends on their size here). template: a state pytree of the stored structure.
    identity: the case (TOML) and parameters (dict) the file must have been written for.
    """

    builders: dict
    split: Callable
    join: Callable
    template: Any
    case_toml: str
    params: dict


@dataclasses.dataclass
class Program:
    """One run as the driver sees it.

    init() -> carry: the initial carry (its first chunk sets the initial rates).
    compile(carry, step) -> chunk: a compiled ``chunk(carry, step) -> (carry, report)``
    for the carry's buffer sizes, advancing ``output_every`` steps from global step ``step``.
    check(start, end, report, step, attempt, counters) -> None | :class:`Redo` | :class:`Fault`:
    the outcome of a chunk run from ``start`` at global step ``step`` (``attempt``: how often
    it was redone).
    observe(carry) -> dict of host arrays: one output's records.
    dataset(times, records, snapshots, meta) -> Dataset: the result (``meta``: wall and
    compile times, steps, counters, status).
    snapshot(carry) -> dict: particle fields at an output (None: no snapshots).
    after_output(carry, chunk, counters) -> carry or None: a carry with resized buffers
    (compiled again) after output ``chunk``, or None to go on as it is.
    finish(ds, carry) -> ds: attributes and warnings of a completed run.
    counters: integer counters of the run besides ``reallocations`` (recorded in meta and
    restart files), updated by the hooks.
    unit: what ``particles`` counts, for the progress line (which follows an output's
    ``active_particles`` record where the model keeps one). dtype: the run's floating-point
    precision (:func:`jaxsph.precision.scope` holds around the whole run; None: float32).
    """

    dt: float
    output_every: int
    n_outputs: int
    particles: int
    init: Callable
    compile: Callable
    check: Callable
    observe: Callable
    dataset: Callable
    snapshot: Callable | None = None
    after_output: Callable | None = None
    finish: Callable | None = None
    restart: Restartable | None = None
    counters: tuple = ()
    unit: str = "particle"
    dtype: Any = None

    @property
    def n_steps(self) -> int:
        return self.output_every * self.n_outputs


SMOOTHING = 0.3
"""Weight of the newest interval in the progress line's wall time per step (an exponential
average over the outputs, as tqdm's): the rate and ETA follow the run's recent pace."""


class Progress:
    """One-line progress display on stderr: steps, simulated time, particle-steps/s, ETA.

    The rate and the ETA follow the recent outputs (:data:`SMOOTHING`), not the mean since the
    start: a coupled run's steps slow down several-fold as its 3-D set fills, and a mean from
    the start would promise a fraction of the time that is left. ``particles`` (at
    :meth:`update`): the particles stepped now (a coupled run's 2-D and 3-D particles, a run
    with outflow's remaining ones); the rate is their number over the recent wall time per
    step. ``clock``: seconds (tests pass a fake).
    """

    def __init__(self, total_steps, dt, n_particles, enabled=True, stream=None, unit="particle", first_step=0,
                 clock=_time.perf_counter):
        # first_step: where this process began (a resumed run): rate and ETA count its own steps only
        self.total, self.dt, self.n, self.unit, self.first = total_steps, dt, n_particles, unit, first_step
        self.enabled = enabled
        self.stream = stream or sys.stderr
        self.tty = getattr(self.stream, "isatty", lambda: False)()
        self.clock = clock
        self.t0 = clock()
        self.last = -1e9
        self.at = None  # (steps, time) of the previous update; None: (first_step, t0)
        self.per_step = None  # s of wall time per step, smoothed

    def update(self, steps, final=False, particles=None):
        if not self.enabled:
            return
        now = self.clock()
        s0, t0 = self.at if self.at is not None else (self.first, self.t0)
        if steps > s0:
            sample = (now - t0) / (steps - s0)
            self.per_step = sample if self.per_step is None else SMOOTHING * sample + (1 - SMOOTHING) * self.per_step
            self.at = (steps, now)
        if particles is not None:
            self.n = int(particles)
        if not final and now - self.last < (0.5 if self.tty else 10.0):
            return
        self.last = now
        per_step = max(self.per_step or 0.0, 1e-12)
        rate = self.n / per_step if self.per_step else 0.0
        eta = (self.total - steps) * per_step
        line = (f"step {steps}/{self.total}  t = {steps * self.dt:.4f} s  "
                f"{rate:.3g} {self.unit}-steps/s  ETA {eta:.0f} s")
        end = "\n" if (final or not self.tty) else ""
        self.stream.write(("\r" if self.tty else "") + line + end)
        self.stream.flush()


def run(program: Program, *, progress: bool = False, checkpoint=None, resume: bool = False,
        on_output: Callable | None = None):
    """Run ``program`` to its last output; returns (Dataset, final carry).

    checkpoint: a :class:`jaxsph.restart.Checkpoint`; with ``resume=True`` the run continues
    from its file when it exists (the program must be :class:`Restartable`).
    on_output: ``on_output(index, time, record)`` after each output this process records
    (``index`` 0 is the initial state, ``time`` in s, ``record`` the output's host arrays), in
    the block where the state and its outputs advance together: a signal it raises, or one
    that arrives meanwhile, takes effect after that output (e.g. a live plot, a stop
    criterion that raises KeyboardInterrupt; a resumed run reports its new outputs only).
    Raises :class:`SimulationError` on a fault and on a buffer that keeps overflowing, and
    :class:`Interrupted` (a SimulationError) on an interruption (KeyboardInterrupt), with the
    outputs so far in ``.partial``.
    """
    with precision.scope(program.dtype), interrupts.watching():
        return _run(program, progress, checkpoint, resume, on_output)


def _unfit(path, err) -> "restart.RestartError":
    return restart.RestartError(f"{path}: its arrays do not fit this run's program ({type(err).__name__}: "
                                f"{str(err).splitlines()[0][:300]}): damaged, or written by another version")


def _joined(p: Program, path, state, lists, counters, records):
    """The carry of a restart file's state and lists, checked to be this program's: its
    outputs' records have the shapes this program observes."""
    try:
        carry = p.restart.join(state, lists, counters)
        probe = jax.device_get(p.observe(carry))
    except (TypeError, ValueError, IndexError) as err:
        raise _unfit(path, err) from None
    if isinstance(probe, dict):
        stored = records[0] if records else {}
        wrong = sorted(set(probe) ^ set(stored)) + [k for k in set(probe) & set(stored)
                                                     if np.shape(probe[k]) != np.shape(stored[k])]
        if wrong:
            raise restart.RestartError(f"{path}: its outputs' records {wrong} are not this run's: damaged, or "
                                       "written by another version of jaxsph or with other observables; resume "
                                       "with those, or remove the file to start from t = 0")
    return carry


def _run(program, progress, checkpoint, resume, on_output):
    p = program
    rs = p.restart
    counters = {"reallocations": 0, **{name: 0 for name in p.counters}}
    times, records, snaps = [], [], []
    step, wall = 0, 0.0

    def record(carry):
        records.append(jax.device_get(p.observe(carry)))
        times.append(step * p.dt)
        if p.snapshot is not None:
            snaps.append(p.snapshot(carry))
        if on_output is not None:
            on_output(len(times) - 1, times[-1], records[-1])

    if resume and checkpoint is None:
        raise ValueError("resume=True needs checkpoint= (the restart file to continue from)")
    if checkpoint is not None and rs is None:
        raise ValueError("checkpoint: this model's runs cannot be written to a restart file")
    resumed = resume and os.path.exists(checkpoint.path)
    if resumed:
        if not all(getattr(b, "restorable", False) for b in rs.builders.values()):
            raise ValueError("resume: only the 'cells' neighbour builder can be restored from a restart file")
        state, lists, step, times[:], records[:], snaps[:], wall, counters["reallocations"] = restart.load(
            checkpoint.path, state_template=rs.template, builders=rs.builders, case_toml=rs.case_toml,
            params=rs.params)
        if step % p.output_every or not 0 <= step <= p.n_steps or len(times) != step // p.output_every + 1 \
                or len(records) != len(times):
            raise restart.RestartError(f"{checkpoint.path}: its step {step} and its {len(times)} outputs do not belong "
                                       f"to this run (an output every {p.output_every} steps, {p.n_steps} in all): "
                                       "damaged, or written for another schedule")
        for name, value in restart.load_counters(checkpoint.path).items():
            if name in counters:
                counters[name] = value
        carry = _joined(p, checkpoint.path, state, lists, counters, records)
    else:
        carry = p.init()
        record(carry)

    def save_checkpoint():
        if checkpoint is None:
            return
        state, lists = rs.split(carry)
        try:
            restart.save(checkpoint.path, state=state, lists=lists, step=step, times=times, records=records,
                         snapshots=snaps, wall=wall, reallocations=counters["reallocations"],
                         case_toml=rs.case_toml, params=rs.params,
                         counters={k: v for k, v in counters.items() if k != "reallocations"})
        except OSError as err:  # a full disk: the run itself goes on (the restart file is a safety net)
            warnings.warn(f"could not write the restart file {checkpoint.path}: {err.strerror or err}; the run "
                          "goes on without it", RuntimeWarning, stacklevel=2)

    def meta(status="complete"):
        return {"wall_time_s": wall, "compile_time_s": compile_s, "n_steps": step, **counters, "status": status}

    def stop(msg, status, error=SimulationError, **where):
        return error(msg, partial=p.dataset(times, records, snaps, meta(status + msg)), **where)

    compile_s = 0.0

    def compiled(c):
        nonlocal compile_s
        t0 = _time.perf_counter()
        fn = p.compile(c, step)
        compile_s += _time.perf_counter() - t0
        return fn

    prog = Progress(p.n_steps, p.dt, p.particles, enabled=progress, unit=p.unit, first_step=step)
    try:
        try:
            chunk_fn = compiled(carry)
        except (TypeError, ValueError) as err:  # a resumed carry of arrays the program was not written for
            if not resumed:
                raise
            raise _unfit(checkpoint.path, err) from None
        for chunk in range(step // p.output_every, p.n_outputs):
            start = carry
            for attempt in range(MAX_REALLOCATIONS + 1):  # an interrupt in here leaves the run as it was
                interrupts.check()
                t0 = _time.perf_counter()
                end, report = chunk_fn(start, step)
                jax.block_until_ready((end, report))
                wall += _time.perf_counter() - t0
                interrupts.check()  # a signal whose KeyboardInterrupt Python dropped stops the run here
                verdict = p.check(start, end, report, step, attempt, counters)
                if not isinstance(verdict, Redo):
                    break
                counters["reallocations"] += 1
                start = verdict.carry
                chunk_fn = compiled(start)
            else:
                raise stop(f"buffers still overflowing after {MAX_REALLOCATIONS} re-allocations", "stopped: ",
                           step=step, time=step * p.dt)
            if isinstance(verdict, Fault):
                at = {} if verdict.step is None else {"step": verdict.step, "time": verdict.step * p.dt}
                raise stop(verdict.message, "stopped: ", particles=verdict.particles, **at)
            with interrupts.deferred():  # the state and its outputs advance together
                carry = end
                step += p.output_every
                record(carry)
            if p.after_output is not None and chunk < p.n_outputs - 1:
                resized = p.after_output(carry, chunk, counters)
                if resized is not None:
                    carry = resized
                    chunk_fn = compiled(carry)
            stepped = records[-1].get("active_particles") if isinstance(records[-1], dict) else None
            prog.update(step, particles=None if stepped is None else int(np.sum(stepped)))  # a batch's: all members
            if checkpoint is not None and (chunk + 1) % checkpoint.every == 0:
                with interrupts.deferred():
                    save_checkpoint()
    except KeyboardInterrupt:
        with interrupts.deferred(resend=False):  # a second Ctrl-C does not cut the file short
            save_checkpoint()
        signum = interrupts.pending() or interrupts.received()
        interrupts.acted_on()
        msg = restart.interrupted_message(times[-1], step, checkpoint, signum)
        raise stop(msg, "interrupted: ", error=Interrupted, step=step, time=step * p.dt, signal=signum) from None
    prog.update(step, final=True)
    ds = p.dataset(times, records, snaps, meta())
    if p.finish is not None:
        ds = p.finish(ds, carry)
    return ds, carry
