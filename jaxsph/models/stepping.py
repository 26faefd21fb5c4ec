"""The SPH model's pure step functions: ``init_fn, step_fn`` (Eqs. 4-5 through
:func:`jaxsph.forces.rates`, kick-drift-kick, wall contact, outflow and escapes) and the
compiled chunk of steps between two outputs, with its fault record."""
from __future__ import annotations

import jax
import jax.numpy as jnp

from ..loop import compiler
from ..particles import neighbors as nb_mod
from ..physics import forces, integrator, walls as walls_mod
from . import faults
from .outflow import escape_open_faces, outflow


def make_step(model: forces.Model, domain: nb_mod.Domain, builder, dt: float, escape_faces=None):
    """Pure ``init_fn(state, nbrs, params)`` and ``step_fn(state, nbrs, params)``.

    escape_faces: the faces through which particles leaving the box leave the particle set
    (:func:`escape_open_faces`; those that are walls excepted): None, every face; ``TOP``,
    the top alone (the coupled model's sets, whose faces along x are interfaces: a particle
    outside one is a fault, :func:`jaxsph.faults.fault_check`).
    """
    box = nb_mod.periodic_box(domain)

    def fns(params):
        rates_fn = lambda s, nbrs, ds: forces.rates(s, builder.pairs(nbrs), params, model, ds, periodic_box=box)
        contact = None
        if model.walls.count:
            l_c = walls_mod.CONTACT_FRACTION * model.d
            contact = lambda x, v: walls_mod.contact_velocity(x, v, model.walls, l_contact=l_c, dt=dt)
        return integrator.kick_drift_kick(rates_fn, builder.update, lambda x: nb_mod.wrap(x, domain), dt,
                                          contact)

    def init_fn(state, nbrs, params):
        return fns(params.astype(state.position.dtype))[0](state, nbrs)

    def step_fn(state, nbrs, params, moving=True):
        state, nbrs = fns(params.astype(state.position.dtype))[1](state, nbrs, moving)
        if model.outflow_x is not None:
            state = outflow(state, model.outflow_x)
        state = escape_open_faces(state, model, domain, escape_faces)
        return state, nbrs

    return init_fn, step_fn


def scan_steps(step_fn, carry, n_steps: int, start):
    """``lax.scan`` of ``n_steps`` steps of ``step_fn(carry, k, moving) -> carry`` (k: the
    step's index in the chunk, from 1), led by the zero-length step of
    :func:`jaxsph.integrator.kick_drift_kick` where ``start`` (traced bool) is set: a run's
    first chunk computes its initial rates there, so one compiled program holds the only
    force evaluation (a separate initial one was a second compilation of it). Elsewhere
    that leading pass is skipped (``lax.cond``), so a chunk costs n_steps steps."""
    def body(c, k):
        lead = k == 0
        return jax.lax.cond(lead & ~start, lambda c: c, lambda c: step_fn(c, k, ~lead), c), None

    out, _ = jax.lax.scan(body, carry, jnp.arange(n_steps + 1, dtype=jnp.int32))
    return out


def make_advance(model, domain, builder, dt, n_steps: int):
    """Jitted ``advance(state, nbrs, params, step0, start=False)`` running ``n_steps``
    steps; ``start`` first sets the state's rates (the initial state of a run).

    Returns (state, nbrs, fault_step, fault_code, fault_mask); fault_step is -1 when
    every step was sound, else the global index of the first faulty step (step0 for a
    fault in the initial state).
    """
    _, step_fn = make_step(model, domain, builder, dt)

    def advance(state, nbrs, params, step0, start=False):
        def step(carry, k, moving):
            s, nb, f_step, f_code, f_mask = carry
            s, nb = step_fn(s, nb, params, moving)
            code, bad = faults.fault_check(s, model, domain)
            first = (f_step < 0) & (code > 0)
            f_step = jnp.where(first, step0 + k, f_step)
            f_code = jnp.where(first, code, f_code)
            f_mask = jnp.where(first, bad, f_mask)
            return s, nb, f_step, f_code, f_mask

        init = (state, nbrs, jnp.asarray(-1, jnp.int32), jnp.asarray(0, jnp.int32),
                jnp.zeros(state.active.shape, bool))
        return scan_steps(step, init, n_steps, jnp.asarray(start, bool))

    return compiler.jit(advance)
