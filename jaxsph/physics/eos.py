"""Tait equation of state of weakly compressible SPH.

    p = B [ (rho/rho0)^gamma - 1 ],   B = c_s^2 rho0 / gamma

With c_s = 10 sqrt(g H_max) the density varies by about 1 % (Mach number 0.1),
which is the usual weakly compressible compromise between stiffness (time step
~ h / c_s) and incompressibility.
"""
from __future__ import annotations

import math

import jax.numpy as jnp


def tait_b(c_s, rho0, gamma):
    """Stiffness B (Pa)."""
    return c_s**2 * rho0 / gamma


def pressure(rho, rho0, c_s, gamma):
    """Pressure (Pa) from density (kg/m^D)."""
    return tait_b(c_s, rho0, gamma) * ((rho / rho0) ** gamma - 1.0)


def density(p, rho0, c_s, gamma):
    """Inverse of :func:`pressure`: density for a given pressure (p > -B)."""
    return rho0 * (1.0 + p / tait_b(c_s, rho0, gamma)) ** (1.0 / gamma)


def hydrostatic_density(depth_below_surface, rho0, c_s, gamma, g, xp=jnp):
    """Density at ``depth_below_surface`` (m) of a resting column, p = rho0 g depth."""
    p = rho0 * g * xp.clip(depth_below_surface, 0.0, None)
    return density(p, rho0, c_s, gamma)


def default_sound_speed(g: float, h_max: float) -> float:
    """The project's default c_s = 10 sqrt(g H_max) (m/s)."""
    return 10.0 * math.sqrt(g * h_max)
