"""Particle state and parameters as pytree dataclasses.

Particles live in fixed-capacity buffers: every array has the capacity N as its
leading axis and ``active`` masks the slots in use, so a jitted step never changes
shape when later features (coupling, outflow) create or remove particles.
"""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from ..physics.coefficients import COEFFICIENTS


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class ParticleState:
    """State of N particle slots in D dimensions (D = 2: x, z; D = 3: x, y, z).

    position: (N, D) m.  velocity: (N, D) m/s.
    density: (N,) kg/m^D (kg/m^2 in 2-D: the 2-D model works per unit width).
    mass: (N,) kg/m^(3-D) per slot (rho0 d^D on the initial lattice).
    active: (N,) bool, slots in use.
    acceleration: (N, D) m/s^2 and density_rate: (N,) kg/m^D/s at the current
    state, kept so that the kick-drift-kick step needs one force evaluation.
    """

    position: jnp.ndarray
    velocity: jnp.ndarray
    density: jnp.ndarray
    mass: jnp.ndarray
    active: jnp.ndarray
    acceleration: jnp.ndarray
    density_rate: jnp.ndarray

    def replace(self, **kw) -> "ParticleState":
        return dataclasses.replace(self, **kw)

    @property
    def capacity(self) -> int:
        return int(self.position.shape[0])

    @property
    def dim(self) -> int:
        return int(self.position.shape[1])


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Params:
    """The coefficients (a pytree of scalars, differentiable): one field per entry of
    :data:`jaxsph.coefficients.COEFFICIENTS`, its defaults and ranges read from there.

    avis: Eq. (8) particle-particle eddy-viscosity coefficient (-), paper 0.01.
    bvis: Eq. (9) wall-particle eddy-viscosity coefficient (-), paper 0.001.
    h_over_d: smoothing length ratio h/d (-), paper 1.0, accepted 1.0-2.0.
    nu_laminar: laminar kinematic viscosity (m^2/s), 0 in the paper's runs.
    delta: delta-SPH density diffusion coefficient (-), 0 = off (the paper's scheme);
        default 0.1, set by the hydrostatic measurements (docs/physics.md).
    """

    avis: jnp.ndarray | float = COEFFICIENTS["avis"].default
    bvis: jnp.ndarray | float = COEFFICIENTS["bvis"].default
    h_over_d: jnp.ndarray | float = COEFFICIENTS["h_over_d"].default
    nu_laminar: jnp.ndarray | float = COEFFICIENTS["nu_laminar"].default
    delta: jnp.ndarray | float = COEFFICIENTS["delta"].default

    def replace(self, **kw) -> "Params":
        return dataclasses.replace(self, **kw)

    def as_dict(self) -> dict:
        return {f.name: float(getattr(self, f.name)) for f in dataclasses.fields(self)}

    def astype(self, dtype) -> "Params":
        """The coefficients as arrays of ``dtype``, the run's precision. A step computes its
        scalars (h = h/d d, ...) in it whatever JAX's 64-bit mode is: with the mode on, Python
        floats would be traced as float64 and a float32 run's h rounded once more, which makes
        another realisation of a chaotic flow."""
        return Params(**{f.name: jnp.asarray(getattr(self, f.name), dtype) for f in dataclasses.fields(self)})


PARAM_RANGES = {name: (c.lower, c.upper) for name, c in COEFFICIENTS.items()}


def check_params(params: Params) -> None:
    """Raise ValueError naming the field and its accepted range."""
    for name, (lo, hi) in PARAM_RANGES.items():
        value = float(getattr(params, name))
        if not (lo <= value <= hi):
            raise ValueError(f"parameter '{name}' = {value} is outside its accepted range [{lo}, {hi}]")
