"""Blow-up detection inside the compiled steps: non-finite values, a particle behind a wall,
a particle outside its box (in a coupled model's sets, whose upstream faces are interfaces).
:func:`fault_check` gives a bitmask and the offending particles; :func:`fault_message` the
diagnostic the driver reports."""
from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from ..particles import neighbors as nb_mod
from ..particles.state import ParticleState
from ..physics import forces, walls as walls_mod
from .outflow import outside_box

FAULT_NONFINITE = 1
FAULT_BEHIND_WALL = 2
FAULT_OUTSIDE = 4
_FAULT_NAMES = {FAULT_NONFINITE: "non-finite position/velocity/density",
                FAULT_BEHIND_WALL: "particle behind a wall (or inside a solid block or obstacle)",
                FAULT_OUTSIDE: "particle outside the domain"}


def fault_check(state: ParticleState, model: forces.Model, domain: nb_mod.Domain):
    """(code, bad) for one state: bitmask of FAULT_* and the (N,) offending particles."""
    act = state.active
    finite = (jnp.all(jnp.isfinite(state.position), -1) & jnp.all(jnp.isfinite(state.velocity), -1)
              & jnp.isfinite(state.density))
    nonfinite = act & ~finite
    if model.walls.count:
        behind = act & walls_mod.behind_wall(state.position, model.walls)
    else:
        behind = jnp.zeros_like(act)
    outside = act & outside_box(state.position, domain)
    code = (FAULT_NONFINITE * jnp.any(nonfinite) + FAULT_BEHIND_WALL * jnp.any(behind)
            + FAULT_OUTSIDE * jnp.any(outside)).astype(jnp.int32)
    return code, nonfinite | behind | outside


def fault_message(step: int, dt: float, code: int, bad, state: ParticleState, t_kept: float) -> str:
    """The diagnostic of a fault found by :func:`fault_check` at ``step``."""
    what = ", ".join(name for bit, name in _FAULT_NAMES.items() if code & bit)
    pos = np.asarray(state.position)[bad[:5]]
    return (f"simulation stopped at step {step} (t = {step * dt:.6g} s): {what}; "
            f"{bad.size} particle(s), first indices {bad[:10].tolist()}, "
            f"their positions at the end of that output interval {np.array2string(pos, precision=4)}; "
            f"results up to t = {t_kept:.6g} s are kept")
