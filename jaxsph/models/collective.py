"""What one member of a batch of runs asks of the whole batch.

A batch (:mod:`jaxsph.batch`) runs several members of one case -- lattice realisations,
parameter sets -- as one compiled program, ``jax.vmap``-ed over a leading member axis named
:data:`AXIS`. A branch taken per step (rebuild the neighbour list, evaluate the wall tables
for every particle) must then be taken by the batch as a whole: under ``vmap`` a ``lax.cond``
whose predicate differs between members becomes a select that runs both branches for all
of them, every step. :func:`any_member` reduces the predicate over the batch first (a
``psum`` over the named axis, whose result is the same for all members), so the branch stays
a branch: taken for every member when one member needs it, skipped otherwise.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

AXIS = "member"
"""The name of a batch's member axis (``jax.vmap(..., axis_name=AXIS)``)."""


def any_member(predicate, axis: str | None):
    """``predicate`` (scalar bool) of one member, true for all when it holds for any member of
    the batch along ``axis``; ``axis`` None (not batched): ``predicate`` itself."""
    if axis is None:
        return predicate
    return jax.lax.psum(jnp.asarray(predicate).astype(jnp.int32), axis) > 0
