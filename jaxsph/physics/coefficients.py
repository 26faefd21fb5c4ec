"""The model's coefficients, defined once: their names, defaults, accepted ranges, units and
meanings, and which of them a calibration fits.

:class:`jaxsph.Params` holds them (a pytree), the case schema's ``[physics]`` table accepts
them, ``jaxsph run`` takes the calibratable ones as options, and ``calibration`` fits those:
each reads this table. Plain Python (no JAX), so the command line's ``--help`` and the case
schema do not wait for JAX.
"""
from __future__ import annotations

from typing import NamedTuple


class Coefficient(NamedTuple):
    """One coefficient: its ``default``, accepted closed range [``lower``, ``upper``], ``units``
    (CF, "" for dimensionless), ``meaning``, and whether calibration fits it."""

    default: float
    lower: float
    upper: float
    units: str
    meaning: str
    calibratable: bool = False


COEFFICIENTS = {
    "avis": Coefficient(0.01, 0.0, 1.0, "", "eddy-viscosity coefficient between particles, Eq. 8: "
                        "nu_a = avis d^2 |v_ij| / l_a", calibratable=True),
    "bvis": Coefficient(0.001, 0.0, 1.0, "", "eddy-viscosity coefficient wall-particle, Eq. 9: "
                        "nu_b = bvis d^2 |v| / l_b", calibratable=True),
    "h_over_d": Coefficient(1.0, 1.0, 2.0, "", "smoothing length h / d (the paper: 1.0; support 2h)",
                            calibratable=True),
    "nu_laminar": Coefficient(0.0, 0.0, 10.0, "m2 s-1", "laminar kinematic viscosity, added to both eddy "
                              "viscosities"),
    "delta": Coefficient(0.1, 0.0, 1.0, "", "delta-SPH density-diffusion coefficient (0: off)"),
}

CALIBRATABLE = tuple(name for name, c in COEFFICIENTS.items() if c.calibratable)
