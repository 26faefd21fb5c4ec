"""A differentiable map from parameters to predicted observations.

``Problem`` fixes everything that must not change with the parameters: the time
step (that of the most restrictive corner of the parameter box), the neighbour
cutoff (for the largest h/d), the output grid, the observation points and the
time filter. ``Problem.predict(theta, member)`` runs the whole event under
``lax.scan`` and returns the filtered predictions at the observation rows; it is
a pure function of ``theta`` and can be differentiated with ``jax.jvp``.

Realisations ("members") differ only by the seed of a small lattice jitter, so an
ensemble samples the particle-scale chaos at fixed parameters.
"""
from __future__ import annotations

import dataclasses
import uuid
import weakref

import jax
import jax.numpy as jnp
import numpy as np

from jaxsph import cases as cases_mod, compiler, depth as depth_mod, simulate, width as width_mod
from jaxsph.state import Params

from .observations import Observations
from .parameters import ParameterSpace


def gaussian_filter_matrix(t: np.ndarray, tau: float) -> np.ndarray:
    """(T, T) row-normalised Gaussian smoothing in time with standard deviation tau (s).

    tau = 0 gives the identity. Rows are renormalised near the ends of the record,
    so a constant series is left unchanged.
    """
    if tau <= 0:
        return np.eye(t.size)
    with np.errstate(over="ignore"):  # a tau far below the sampling interval: the identity, as it should
        w = np.exp(-0.5 * ((t[:, None] - t[None, :]) / tau) ** 2)
    return w / w.sum(1, keepdims=True)


def interpolation_matrix(t_grid: np.ndarray, t_obs: np.ndarray) -> np.ndarray:
    """(K, T) linear interpolation from the output grid to observation times."""
    k = np.clip(np.searchsorted(t_grid, t_obs) - 1, 0, t_grid.size - 2)
    w1 = np.clip((t_obs - t_grid[k]) / (t_grid[k + 1] - t_grid[k]), 0.0, 1.0)
    m = np.zeros((t_obs.size, t_grid.size))
    m[np.arange(t_obs.size), k] = 1.0 - w1
    m[np.arange(t_obs.size), k + 1] += w1
    return m


class FaultError(RuntimeError):
    """A calibration run blew up (NaN or a particle through a wall)."""


@dataclasses.dataclass
class Problem:
    """One case, its observations and the fixed numerics of its calibration runs.

    case: the case (its jitter is replaced by ``jitter``). space: fitted parameters.
    observations: depth or front observations (validated against the case).
    tau: time filter standard deviation (s) applied to predictions (and, through
    :meth:`filtered_observations`, to the data). output_interval: spacing (s) of
    the prediction grid. jitter: lattice jitter (fraction of d) of the members.
    """

    case: cases_mod.Case
    space: ParameterSpace
    observations: Observations
    tau: float = 0.05
    output_interval: float | None = None
    jitter: float = 0.05
    base: Params | None = None
    token: str | None = None

    def __post_init__(self):
        self.token = self.token or uuid.uuid4().hex
        _REBUILT.setdefault(self.token, self)
        self.observations.validate_for(self.case)
        self.base = self.base or simulate.params_from_case(self.case)
        corners = self.space.bound_corners(self.base)
        hd_max = self.space.h_over_d_max or float(self.base.h_over_d)
        dts = [simulate.setup(self.case, p, h_over_d_max=hd_max).dt for p in corners]
        self.dt = min(dts)
        self.h_over_d_max = hd_max
        self._setups = {}
        s0 = self.setup(0)
        interval = self.output_interval or min(self.case.time["output_interval"], max(self.tau / 4, 1e-3))
        self.output_every = max(1, int(round(interval / self.dt)))
        self.n_outputs = int(np.ceil(self.case.time["t_end"] / (self.output_every * self.dt) - 1e-9))
        self.t_grid = np.arange(self.n_outputs + 1) * self.output_every * self.dt
        obs = self.observations
        if obs.kind == "depth":
            self.points, self.point_index = obs.points()
        else:
            self.points, self.point_index = np.zeros((0, 2)), np.zeros(obs.size, int)
        self.filter = gaussian_filter_matrix(self.t_grid, self.tau)
        self.interp = interpolation_matrix(self.t_grid, obs.time)
        self._dim = s0.model.dim
        self._jit_cache = {}
        self._templates = {}

    def __reduce__(self):
        # Pickled as its arguments (compiled functions do not travel); a worker that
        # unpickles the same token again gets back its first copy, compiled rollouts included.
        return _rebuild, (self.token, (self.case, self.space, self.observations, self.tau,
                                       self.output_interval, self.jitter, self.base))

    # --- realisations -------------------------------------------------------
    def member_case(self, member: int):
        raw = self.case.raw
        raw.setdefault("particles", {})["jitter"] = self.jitter
        raw["particles"]["seed"] = int(member)
        return cases_mod.case_from_dict(raw, path=self.case.path)

    def setup(self, member: int):
        if member not in self._setups:
            self._setups[member] = simulate.setup(self.member_case(member), self.base,
                                                  h_over_d_max=self.h_over_d_max, dt=self.dt)
        return self._setups[member]

    @property
    def n_steps(self) -> int:
        return self.n_outputs * self.output_every

    # --- the differentiable run ---------------------------------------------
    def _series_fn(self, s, n_outputs, restart=0):
        init_fn, step_fn = simulate.make_step(s.model, s.domain, s.builder, s.dt)
        dim, d, rho0 = s.model.dim, s.model.d, s.model.rho0
        pts = jnp.asarray(self.points[:, : dim - 1], s.dtype)
        space, base, every = self.space, self.base, self.output_every

        def observe(st, params):
            h = params.h_over_d * d
            mass = width_mod.local_mass(st.mass, st.position, s.model.section)
            dep = depth_mod.depth_at(pts, st.position, mass, st.active, rho0=rho0, h=h, dim=dim, walls=s.model.walls, d=d)
            front = depth_mod.wave_front(st.position[:, 0], st.active, d)
            return dep, front

        def series(theta, state0, nbrs0):
            params = space.params([theta[k] for k in range(space.size)], base)
            st = init_fn(state0, nbrs0, params)
            dep0, front0 = observe(st, params)

            def outer(carry, k):
                def inner(c, _):
                    return step_fn(c[0], c[1], params), None

                if restart:  # restarted tangents: the state's tangent is reset every `restart` outputs
                    reset = (k > 0) & (k % restart == 0)
                    st0 = jax.tree.map(lambda a: jnp.where(reset, jax.lax.stop_gradient(a), a)
                                       if jnp.issubdtype(a.dtype, jnp.inexact) else a, carry[0])
                    carry = (st0, carry[1])
                (st, nb), _ = jax.lax.scan(inner, carry, None, length=every)
                return (st, nb), observe(st, params)

            (st, nb), (dep, front) = jax.lax.scan(outer, (st, nbrs0), jnp.arange(n_outputs))
            dep = jnp.concatenate([dep0[None], dep], 0)
            front = jnp.concatenate([front0[None], front], 0)
            ok = jnp.all(jnp.isfinite(st.position)) & jnp.all(jnp.isfinite(st.velocity))
            return dep, front, ok, nb.did_buffer_overflow

        return series

    def _compiled(self, n_outputs, kind, restart=0):
        # One compiled function for all members: they differ only in the initial
        # state (same model, domain, cutoff); jit re-specialises if a buffer size differs.
        key = (n_outputs, kind, restart)
        if key not in self._jit_cache:
            s = self.setup(0)
            series = self._series_fn(s, n_outputs, restart)
            if kind == "value":
                fn = compiler.jit(series)
            else:
                def fn(theta, tangent, state0, nbrs0):
                    return jax.jvp(lambda th: series(th, state0, nbrs0)[:2], (theta,), (tangent,))
                fn = compiler.jit(fn)
            self._jit_cache[key] = fn
        return self._jit_cache[key]

    def _neighbors(self, member, extra=0):
        # jax-md's allocate creates a new cell-list function (a static field of the
        # NeighborList) on every call, which would recompile the rollout. So one list
        # is allocated per buffer size and each member's list is an *update* of it: the
        # members' lattices differ by < skin/2, so the updated list is valid, and
        # jax-md rebuilds it whenever a particle moves further.
        if extra not in self._templates:
            s0 = self.setup(0)
            self._templates[extra] = s0.builder.allocate(s0.initial.position, extra_capacity=extra)
            self._update = compiler.jit(s0.builder.update)
        nbrs = self._update(self.setup(member).initial.position, self._templates[extra])
        return nbrs

    def raw_series(self, theta, member: int = 0, tangents=None, n_outputs=None, restart: int = 0):
        """(depth (T, P), front (T,)) on the output grid, unfiltered; with ``tangents``
        (P_theta, n) also their directional derivatives (forward mode, exact; with
        ``restart`` > 0 the state's tangent is reset to zero every ``restart`` outputs)."""
        n_outputs = n_outputs or self.n_outputs
        s = self.setup(member)
        theta = jnp.asarray(theta, s.dtype)
        for extra in (0, 2, 4, 8, 16):
            nbrs = self._neighbors(member, extra)
            out = self._compiled(n_outputs, "value")(theta, s.initial, nbrs)
            dep, front, ok, overflow = out
            if not bool(overflow):
                break
        else:
            raise FaultError("neighbour buffer still overflowing after re-allocation")
        if not bool(ok):
            raise FaultError(f"run blew up (non-finite state) at theta = {np.asarray(theta).tolist()}, "
                             f"member {member}")
        if tangents is None:
            return np.asarray(dep, float), np.asarray(front, float)
        fn = self._compiled(n_outputs, "jvp", restart)
        d_dep, d_front = [], []
        for v in np.atleast_2d(tangents):
            (_, _), (ddep, dfront) = fn(theta, jnp.asarray(v, s.dtype), s.initial, nbrs)
            d_dep.append(np.asarray(ddep, float))
            d_front.append(np.asarray(dfront, float))
        return np.asarray(dep, float), np.asarray(front, float), np.stack(d_dep), np.stack(d_front)

    def to_observations(self, dep, front):
        """Filter the output-grid series in time and sample them at the observation rows (K,)."""
        if self.observations.kind == "depth":
            filt = self.filter @ dep  # (T, P)
            at_t = self.interp @ filt  # (K, P)
            return at_t[np.arange(self.observations.size), self.point_index]
        return self.interp @ (self.filter @ front)

    def predict(self, theta, member: int = 0):
        """Filtered predictions (K,) at the observation rows for parameters ``theta``."""
        return self.to_observations(*self.raw_series(theta, member))

    def predict_and_jacobian(self, theta, member: int = 0, restart: int = 0):
        """Predictions (K,) and their forward-mode Jacobian (K, P): exact, or with tangents
        restarted every ``restart`` outputs."""
        dep, front, ddep, dfront = self.raw_series(theta, member, tangents=np.eye(self.space.size), restart=restart)
        y = self.to_observations(dep, front)
        jac = np.stack([self.to_observations(a, b) for a, b in zip(ddep, dfront)], -1)
        return y, jac

    def filtered_observations(self):
        """The observed values with the predictions' time filter applied per point
        (a dense gauge record is smoothed like the simulated one; points with fewer
        than 3 samples per tau are left unchanged)."""
        obs = self.observations
        out = obs.value.copy()
        if self.tau <= 0:
            return out
        groups = self.point_index if obs.kind == "depth" else np.zeros(obs.size, int)
        for g in np.unique(groups):
            rows = np.flatnonzero(groups == g)
            t = obs.time[rows]
            order = np.argsort(t)
            if rows.size < 3 or np.median(np.diff(t[order])) > self.tau / 3:
                continue
            out[rows[order]] = gaussian_filter_matrix(t[order], self.tau) @ obs.value[rows[order]]
        return out


# token -> Problem: unpickling in a process that already holds the problem (the
# one that made it, a worker that has seen it) returns that copy, compiled rollouts included
_REBUILT = weakref.WeakValueDictionary()


def _rebuild(token, args):
    problem = _REBUILT.get(token)
    if problem is None:
        problem = Problem(*args, token=token)
        _rebuilt_strong.append(problem)  # a worker keeps what it has compiled
    return problem


_rebuilt_strong: list = []
