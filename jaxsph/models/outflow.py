"""Particles that leave the simulation: through a channel's open downstream end (outflow)
and through a box face that is not a wall (a splash over an open top). Neither is a fault;
both keep their mass in their (inactive) slot, so that the results count it."""
from __future__ import annotations

import warnings

import jax
import jax.numpy as jnp
import numpy as np

from ..particles import neighbors as nb_mod
from ..particles.state import ParticleState
from ..physics import forces, walls as walls_mod
from . import collective


def outflow(state: ParticleState, x_out: float) -> ParticleState:
    """Particles beyond the open downstream end ``x_out`` (m) leave: their slots become
    inactive (at rest, so they stay where they left)."""
    gone = state.active & (state.position[:, 0] > x_out)
    return state.replace(active=state.active & ~gone,
                         velocity=jnp.where(gone[:, None], 0.0, state.velocity),
                         acceleration=jnp.where(gone[:, None], 0.0, state.acceleration))


TOP = "top"  # the box's upper face along its last axis (z): ``faces=TOP`` below


def outside_box(position, domain: nb_mod.Domain, faces=None):
    """(N,) bool: beyond one of the box's bounded (not periodic) faces; ``faces=TOP``: beyond its top."""
    hi = jnp.asarray(domain.upper, position.dtype)
    if faces == TOP:
        return position[:, -1] > hi[-1]
    if faces is not None:
        raise ValueError(f"faces = {faces!r}: accepted None (every bounded face) or outflow.TOP")
    lo = jnp.asarray(domain.lower, position.dtype)
    bounded = ~jnp.asarray(domain.periodic)
    return jnp.any(bounded & ((position < lo) | (position > hi)), -1)


def escape_open_faces(state: ParticleState, model: forces.Model, domain: nb_mod.Domain,
                      faces=None) -> ParticleState:
    """Particles beyond a box face that is not a wall (a splash over an open top) leave
    the particle set: inactive, at rest where they left, their mass kept so that
    :func:`escaped` counts it. A particle beyond a wall's face is behind that wall: a
    fault (:func:`fault_check`), never an escape. ``faces``: every face (None) or the top
    alone (:data:`TOP`: the coupled model's sets, whose other faces are interfaces, where a
    particle outside is a fault)."""
    gone = state.active & outside_box(state.position, domain, faces)
    if model.walls.count:  # the wall distances only in a step where some particle is outside
        gone = jax.lax.cond(collective.any_member(jnp.any(gone), model.batch_axis),
                            lambda g: g & ~walls_mod.behind_wall(state.position, model.walls), lambda g: g, gone)
    return state.replace(active=state.active & ~gone,
                         velocity=jnp.where(gone[:, None], 0.0, state.velocity),
                         acceleration=jnp.where(gone[:, None], 0.0, state.acceleration))


def escaped(state: ParticleState, model: forces.Model, domain: nb_mod.Domain, faces=None):
    """(N,) bool: the slots whose particle escaped through an open face
    (:func:`escape_open_faces` with the same ``faces``): inactive, with mass, outside the
    box and not beyond the open downstream end (those left as outflow)."""
    gone = ~state.active & (state.mass > 0) & outside_box(state.position, domain, faces)
    if model.outflow_x is not None:
        gone &= ~(state.position[:, 0] > model.outflow_x)
    return gone


def warn_if_escaped(ds) -> None:
    """A warning naming how many particles, and how much mass, left through open faces."""
    if "escaped_particles" not in ds or int(ds.escaped_particles[-1]) == 0:
        return
    mass = ds.escaped_mass
    first = float(ds.time[np.argmax(ds.escaped_particles.values > 0)])
    warnings.warn(f"{int(ds.escaped_particles[-1])} particle(s) left the domain through a face that is not a wall "
                  f"(first by t = {first:.4g} s), {float(mass[-1]):.4g} {mass.units}, "
                  f"{100 * float(mass[-1]) / float(ds.total_mass[0]):.3g} % of the initial mass: "
                  "they left the simulation (escaped_mass); raise the domain's open faces to keep them",
                  RuntimeWarning, stacklevel=3)
