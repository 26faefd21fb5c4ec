"""Symplectic kick-drift-kick (velocity Verlet) with a fixed time step.

Position and density are the "coordinates" (both drift with the half-step
velocity), velocity the "momentum":

    v'      = v + dt/2 a(x, rho)                     (kick)
    x_new   = x + dt v'                              (drift; neighbours updated)
    rho_new = rho + dt drho(x_new, v')               (density drift, Eq. 5)
    a_new   = a(x_new, rho_new, v')
    v_new   = v' + dt/2 a_new                        (kick)

One pass over the pairs per step (continuity and momentum share the pair
geometry; the new acceleration is kept in the state for the next kick). Pressure
and position are at the same time level: kicking density by half steps instead
(pressure lagging position by dt/2) was measured to be unstable at
dt = 0.25 h/c_s with h = d. Viscous terms use the half-step velocity, the usual
explicit choice. A fixed dt keeps the loop static under ``lax.scan`` and
differentiable.
"""
from __future__ import annotations

import math
from typing import Callable

import jax.numpy as jnp

from ..particles.state import ParticleState


def time_step(*, h: float, c_s: float, nu_max: float, accel_max: float, cfl: float = 0.25) -> float:
    """dt = min(cfl h / c_s, 0.125 h^2 / nu_max, 0.25 sqrt(h / a_max)) (s).

    Acoustic CFL (Monaghan 1994), viscous diffusion limit and body-force limit.
    """
    limits = [cfl * h / c_s]
    if nu_max > 0:
        limits.append(0.125 * h * h / nu_max)
    if accel_max > 0:
        limits.append(0.25 * math.sqrt(h / accel_max))
    return float(min(limits))


def kick_drift_kick(rates_fn: Callable, update_fn: Callable, wrap_fn: Callable, dt: float,
                    contact_fn: Callable | None = None):
    """Build ``init_fn(state, nbrs) -> state`` and ``step_fn(state, nbrs) -> (state, nbrs)``.

    rates_fn(state, nbrs, density_step) -> (accel, drho, rho_new); update_fn(position, nbrs, active) -> nbrs;
    wrap_fn(position) -> position (periodic wrap, identity otherwise); contact_fn(position, v_half) -> v_half
    (the walls' no-penetration limit on the drift velocity, :func:`jaxsph.walls.contact_velocity`).
    """

    def init_fn(state: ParticleState, nbrs) -> ParticleState:
        a, dr, _ = rates_fn(state, nbrs, 0.0)
        return state.replace(acceleration=a, density_rate=dr)

    def step_fn(state: ParticleState, nbrs, moving=True):
        """One step; with ``moving`` False (traced bool) a step of length zero: nothing
        moves and the rates are those of ``init_fn`` at the state -- so a scan can start
        a run with it and need no separately compiled force evaluation."""
        step = dt if moving is True else jnp.where(moving, dt, 0.0)
        half = 0.5 * step
        active = state.active[:, None]
        v_half = state.velocity + half * state.acceleration
        if contact_fn is not None:
            limited = contact_fn(state.position, v_half)
            v_half = limited if moving is True else jnp.where(moving, limited, v_half)
        x = wrap_fn(state.position + step * v_half * active)
        nbrs = update_fn(x, nbrs, state.active)
        mid = state.replace(position=x, velocity=v_half)
        a, dr, rho = rates_fn(mid, nbrs, step)
        new = mid.replace(velocity=v_half + half * a, density=rho, acceleration=a, density_rate=dr)
        return new, nbrs

    return init_fn, step_fn
