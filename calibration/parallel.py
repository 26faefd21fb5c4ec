"""Where the independent simulations of an iteration run.

An iteration of a fit needs many independent rollouts: every case, every start
of a multi-start fit, every ensemble member, every difference probe. They are
described as :class:`Run` records and handed to an executor in one batch:

* :class:`InProcess` -- one after the other in this process (tests, notebooks).
* :class:`LocalProcesses` -- a pool of local worker processes (the default of a
  calibration job: one per CPU core).
* :class:`Dask` -- the workers of a ``dask.distributed`` scheduler, so that a fit
  that outgrows one machine moves to a cluster by naming its address.

A :class:`Problem` travels to a worker as its construction arguments plus a
token; each worker keeps the problems it has seen (and their compiled rollouts)
under that token, so a worker compiles a problem once, not once per run.

:class:`Runner` memoises results per (problem, theta, member, kind): the centre
runs of a difference Jacobian, of a rejected trial step and of the noise
estimate are never computed twice.

Value runs of one problem (the members and difference probes of an ensemble estimate) go
to an executor's workers in batches of up to ``batch`` runs, each batch one compiled
program over a leading member axis (:meth:`Problem.predict_batch`, :mod:`jaxsph.batch`):
on a CPU that saves per-program costs (1.23x the runs per hour of one program per run on
2 cores, benchmarks/RESULTS.md), on a GPU it is what fills the device. With several
workers the runs of a problem are shared out so that every worker gets a batch.
"""
from __future__ import annotations

import concurrent.futures as cf
import dataclasses
import multiprocessing
import os
import time

import numpy as np

from .rollout import FaultError, Problem


@dataclasses.dataclass(frozen=True)
class Run:
    """One rollout: problem index, parameters, member (lattice seed), whether the
    forward-mode Jacobian is wanted too, and with ``restart`` > 0 its tangents reset
    to zero every ``restart`` outputs (:class:`calibration.estimators.RestartedTangents`)."""

    problem: int
    theta: tuple
    member: int
    jacobian: bool = False
    restart: int = 0


@dataclasses.dataclass(frozen=True)
class Batch:
    """Value runs of one problem, run as one batched program."""

    runs: tuple

    @property
    def problem(self) -> int:
        return self.runs[0].problem


BATCH = 16
"""The executors' default batch: the most value runs of one problem in one program."""


def batches(runs, batch: int, parts: int = 1) -> list:
    """``runs`` as work items: Jacobian runs alone, value runs of one problem in
    :class:`Batch` es of at most ``batch`` runs and at least ``parts`` of them where there
    are enough runs (one per worker), as even as possible; ``batch`` 1: every run alone."""
    if batch < 1:
        raise ValueError(f"batch = {batch}: accepted range >= 1")
    items = [r for r in runs if r.jacobian]
    by_problem: dict = {}
    for r in runs:
        if not r.jacobian:
            by_problem.setdefault(r.problem, []).append(r)
    for group in by_problem.values():
        if batch == 1:
            items += group
            continue
        k = max(-(-len(group) // batch), min(parts, len(group)))
        items += [Batch(tuple(part)) for part in np.array_split(np.array(group, dtype=object), k)]
    return items


def _flatten(items, results) -> dict:
    """The items' results by run."""
    out = {}
    for item, res in zip(items, results):
        if isinstance(item, Batch):
            out.update(zip(item.runs, res))
        else:
            out[item] = res
    return out


def _execute(problem: Problem, item):
    """The result of a run (a list of them for a :class:`Batch`), or the FaultError of a
    run that blew up (returned, not raised: one failed probe must not lose the rest)."""
    if isinstance(item, Batch):
        if len(item.runs) > 1 and hasattr(problem, "predict_batch"):
            return problem.predict_batch([r.theta for r in item.runs], [r.member for r in item.runs])
        return [_execute(problem, r) for r in item.runs]
    run = item
    theta = np.asarray(run.theta, float)
    try:
        if run.jacobian:
            # restart only when asked: a problem-like object without restarted tangents still serves
            extra = {"restart": run.restart} if run.restart else {}
            return problem.predict_and_jacobian(theta, member=run.member, **extra)
        return problem.predict(theta, member=run.member)
    except FaultError as err:
        return err


def _execute_remote(problem: Problem, run: Run):
    # unpickling ``problem`` returned this worker's own copy (see Problem.__reduce__)
    return _execute(problem, run)


def _init_worker(enable_x64: bool):
    # the parent's precision mode, so that a worker compiles (and finds in a shared
    # compilation cache) exactly the parent's programs
    import signal

    # Ctrl-C reaches the terminal's whole process group: the fit (the parent) stops, and
    # ends its workers, and a worker's own KeyboardInterrupt would only print a traceback
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    import jax

    jax.config.update("jax_enable_x64", enable_x64)


class _Executor:
    batch: int = BATCH
    parts: int = 1

    def __post_init__(self):
        if isinstance(self.batch, bool) or not isinstance(self.batch, int) or self.batch < 1:
            raise ValueError(f"batch = {self.batch!r}: accepted a whole number >= 1")

    def map(self, problems, runs):
        """The results of ``runs``, in order (value runs in batches, see :func:`batches`)."""
        items = batches(runs, self.batch, self.parts)
        by_run = _flatten(items, self._map(problems, items))
        return [by_run[r] for r in runs]


@dataclasses.dataclass(frozen=True)
class InProcess(_Executor):
    """Run everything in this process, in order; value runs of a problem in batches of
    up to ``batch`` (1: each run alone)."""

    batch: int = BATCH

    def _map(self, problems, items):
        return [_execute(problems[it.problem], it) for it in items]

    def close(self, now: bool = False):
        pass


@dataclasses.dataclass
class LocalProcesses(_Executor):
    """A pool of ``workers`` local processes (default: one per CPU core); value runs of a
    problem in batches of up to ``batch``, shared out so that each worker gets one.

    Processes are started with 'spawn' (JAX is not fork-safe) on first use; each
    compiles the rollouts it is given once (seconds) and keeps them.
    """

    workers: int | None = None
    batch: int = BATCH

    def __post_init__(self):
        super().__post_init__()
        if self.workers is not None and self.workers < 1:
            raise ValueError(f"workers = {self.workers}: accepted range >= 1")
        self._pool = None

    @property
    def parts(self) -> int:
        return self.workers or os.cpu_count() or 1

    def _map(self, problems, runs):
        if self._pool is None:
            n = self.parts
            import jax

            self._pool = cf.ProcessPoolExecutor(n, mp_context=multiprocessing.get_context("spawn"),
                                                initializer=_init_worker,
                                                initargs=(bool(jax.config.jax_enable_x64),))
        futures = [self._pool.submit(_execute_remote, problems[r.problem], r) for r in runs]
        return [f.result() for f in futures]

    def close(self, now: bool = False):
        """Shut the pool down; ``now`` (a stop): end the workers' runs instead of waiting for them."""
        if self._pool is not None:
            # the pool's worker processes: concurrent.futures has no public way to end a running task
            workers = list(getattr(self._pool, "_processes", {}).values()) if now else []
            self._pool.shutdown(wait=not now, cancel_futures=True)
            for proc in workers:
                proc.terminate()
            for proc in workers:
                proc.join(10)
            self._pool = None


@dataclasses.dataclass
class Dask(_Executor):
    """The workers of a running dask.distributed scheduler at ``address``
    (e.g. "tcp://10.0.0.5:8786"), or an existing ``distributed.Client``; value runs of a
    problem in batches of up to ``batch``."""

    address: object
    batch: int = BATCH

    def __post_init__(self):
        super().__post_init__()
        try:
            import distributed
        except ImportError as err:  # optional dependency
            raise ImportError("a dask scheduler was named but dask.distributed is not installed: "
                              "pip install 'jaxsph[cluster]'") from err
        self._client = (self.address if isinstance(self.address, distributed.Client)
                        else distributed.Client(self.address))

    def _map(self, problems, runs):
        futures = [self._client.submit(_execute_remote, problems[r.problem], r, pure=False) for r in runs]
        return self._client.gather(futures)

    def close(self, now: bool = False):
        """Close the client this executor opened (a stop: the job's futures are released with it)."""
        if not isinstance(self.address, str):
            return
        self._client.close()


class Runner:
    """Runs batches of :class:`Run` on an executor, memoising the results."""

    def __init__(self, problems, executor=None):
        self.problems = list(problems)
        self.executor = executor or InProcess()
        self._cache = {}
        self._answers = {}  # (problem, theta, member) -> the key of a Jacobian run, which has the value too
        self.simulations = 0.0  # forward-run equivalents actually computed
        self.wall_time_s = 0.0

    @staticmethod
    def _key(r: Run):
        return (r.problem, tuple(np.round(np.asarray(r.theta, float), 15).tolist()), r.member, r.jacobian,
                r.restart if r.jacobian else 0)

    def cost(self, r: Run) -> float:
        # one jvp with P tangents costs about 1 + P forward runs
        return 1.0 + (self.problems[r.problem].space.size if r.jacobian else 0)

    def _have(self, k):
        return k in self._cache or (not k[3] and k[:3] in self._answers)

    def __call__(self, runs):
        """Results of ``runs`` in order: y (K,) for a value run, (y, jacobian (K, P)) otherwise."""
        t0 = time.perf_counter()
        jac, val = {}, {}
        for r in runs:
            k = self._key(r)
            if self._have(k):
                continue
            (jac if r.jacobian else val).setdefault(k if r.jacobian else k[:3], r)
        # a Jacobian run also answers its value run
        answered = {k[:3] for k in jac}
        todo = list(jac.values()) + [r for base, r in val.items() if base not in answered]
        if todo:
            for r, res in zip(todo, self.executor.map(self.problems, todo)):
                k = self._key(r)
                self._cache[k] = res
                if r.jacobian:
                    self._answers.setdefault(k[:3], k)
                self.simulations += self.cost(r)
        self.wall_time_s += time.perf_counter() - t0
        return [self._lookup(r) for r in runs]

    def _lookup(self, r: Run):
        k = self._key(r)
        if k in self._cache:
            return self._cache[k]
        res = self._cache[self._answers[k[:3]]]
        return res if isinstance(res, Exception) else res[0]  # a failed run fails its value too
