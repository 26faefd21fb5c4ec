"""Friction laws of the 1-D model, one of them the SPH models' own wall friction (Eq. 9).

The 1-D model removes momentum at the rate k (1/s), ``dQ/dt = -k Q``:

    Manning          k = g n^2 |u| / R^(4/3)                      R = A / (b + 2h)
    eddy viscosity   k = bvis |u| (C_bed / h + side)              (this module's derivation)

The second is Eq. (9)'s wall friction summed over the particle lattice of a uniform flow.
A particle at distance l from a plane wall, moving along it at speed u, decelerates at
(jaxsph.walls.wall_acceleration, tangential velocity)

    a(l) = kappa nu_b(l) / l * F(l) u,   nu_b = bvis d^2 |u| / l,   F = beta1 + (beta1 - gamma1) / (3 (D - 1))

so the shear stress on the wall from the lattice layers l_k = (k + 1/2) d (mass rho d per unit
wall area each) is

    tau / rho = C |u| u bvis,   C(h/d) = kappa d^3 sum_k F(l_k) / l_k^2       (dimensionless)

Eq. (9) is thus a quadratic law with a constant friction factor c_f = C bvis (Chezy-like),
where Manning's c_f = g n^2 / R^(1/3) falls with depth; the two agree at one hydraulic
radius (:func:`manning_equivalent`). A section of depth h and width b:

    3-D model:  the bed and both side walls of the channel:  side = 2 C / b
    2-D model:  its bed (C of the 2-D lattice) and, by ``physics.side_walls``,
      "width": the width average of the 3-D side walls (jaxsph.width.side_wall_friction):
               side = 2 C_3 / b, the 3-D model's own side term
      "slab":  the two side walls at +-d/2 of the paper's slab: side = 8 kappa_3 F_3(d/2),
               independent of b and growing like 1/d (why the paper's 2-D bvis is smaller)
      "off":   side = 0

The derivation assumes the lattice of a resolved flow (first layer d/2 from the wall) and a
uniform velocity over the section; a sheared profile puts less than the mean speed next to the wall, so the SPH model's friction at
the same bvis is somewhat lower than this law's. It is a first guess for bvis, not an identity.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from . import forces, plane_integrals, walls, width as width_mod


class Manning(NamedTuple):
    """Manning's law; ``coefficient`` n (s m^-1/3)."""

    coefficient: float = 0.0
    kind = "manning"
    units = "s m-1/3"

    def rate(self, n, h, speed, b, g, floor):
        # the hydraulic radius of a rectangular section; b = inf: per unit width (no side walls)
        radius = jnp.where(jnp.isinf(b), h, b * h / (b + 2.0 * h))
        return g * n**2 * speed / jnp.maximum(radius, floor) ** (4.0 / 3.0)


class EddyViscosity(NamedTuple):
    """Eq. (9)'s wall friction of an SPH model as a 1-D law; ``coefficient`` bvis (-).

    bed: C(h/d) of the bed. The side walls' part: ``side_per_width`` / b (3-D model: 2 C,
    both walls of the channel) plus ``side_rate`` (1/m, the 2-D model's walls at +-d/2).
    """

    coefficient: float
    bed: float
    side_per_width: float
    side_rate: float
    model: str
    h_over_d: float
    d: float
    kind = "eddy-viscosity"
    units = "1"

    def rate(self, bvis, h, speed, b, g, floor):
        return bvis * speed * (self.bed / jnp.maximum(h, floor) + self.side_per_width / b + self.side_rate)


def friction_factor(h_over_d: float, dim: int) -> float:
    """C(h/d) of a plane wall under the lattice of a D-dimensional SPH model (see the module
    docstring): the wall shear stress is rho C bvis u^2."""
    if not 1.0 <= h_over_d <= 2.0:
        raise ValueError(f"h_over_d = {h_over_d}: accepted [1, 2]")
    d, h = 1.0, float(h_over_d)
    layers = (np.arange(int(math.ceil(2.0 * h / d)) + 1) + 0.5) * d
    layers = layers[layers < 2.0 * h]
    f = _tangential(layers, h, dim)
    return float(forces.viscous_kappa(dim) * d**3 * np.sum(f / layers**2))


def side_wall_rate(h_over_d: float, d: float) -> float:
    """The 2-D width-averaged model's side-wall friction per unit bvis and speed (1/m):
    every particle decelerates at this times bvis |u| u (jaxsph.walls.side_wall_friction)."""
    l_b = 0.5 * d
    return float(8.0 * forces.viscous_kappa(3) * _tangential(np.asarray([l_b]), h_over_d * d, 3)[0])


def _tangential(l, h, dim):
    wi = plane_integrals.wall_integrals(np.asarray(l, float), float(h), dim)
    return np.asarray(walls.tangential_factor(wi.beta1, wi.gamma1, dim), float)


def eddy_viscosity(bvis: float, *, h_over_d: float, d: float, model: str, side_walls="width") -> EddyViscosity:
    """The 1-D law of the ``model`` ('2d' or '3d') SPH model's wall friction at ``h_over_d``, ``d`` (m);
    ``side_walls`` the 2-D model's ("width", "slab" or "off"; True/False as slab/off)."""
    side_walls = width_mod.side_walls_mode(side_walls)
    if model not in ("2d", "3d"):
        raise ValueError(f"model = {model!r}: accepted '2d' or '3d'")
    if not d > 0:
        raise ValueError(f"d = {d}: accepted > 0 m")
    dim = 2 if model == "2d" else 3
    bed = friction_factor(h_over_d, dim)
    if model == "3d":
        return EddyViscosity(float(bvis), bed, 2.0 * bed, 0.0, model, float(h_over_d), float(d))
    if side_walls is width_mod.SideWalls.WIDTH:
        return EddyViscosity(float(bvis), bed, 2.0 * friction_factor(h_over_d, 3), 0.0, model, float(h_over_d), float(d))
    side = side_wall_rate(h_over_d, d) if side_walls is width_mod.SideWalls.SLAB else 0.0
    return EddyViscosity(float(bvis), bed, 0.0, side, model, float(h_over_d), float(d))


def manning_equivalent(law: EddyViscosity, *, depth: float, width: float, g: float = 9.81) -> float:
    """Manning's n (s m^-1/3) with the same friction as ``law`` in a section of ``depth`` and
    ``width`` (m): k_Manning = k_law at any speed (both are quadratic)."""
    k_per_speed = law.rate(law.coefficient, depth, 1.0, width, g, 1e-12)
    radius = width * depth / (width + 2.0 * depth)
    return float(math.sqrt(float(k_per_speed) * radius ** (4.0 / 3.0) / g))
