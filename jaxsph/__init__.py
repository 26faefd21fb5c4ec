"""jaxsph: differentiable Tis Isat weakly compressible SPH for free-surface channel flows.

Implements Dzebo, Zagar, Cetina & Petkovsek (2013): cubic-spline WCSPH (Eqs. 3-5)
with eddy viscosities (Eqs. 8-9), non-discrete friction walls and the kernel
water-depth estimator (Eqs. 10-11). See README.md and docs/.

The names below and the submodules (``jaxsph.cases``, ``jaxsph.simulate``, ...) are imported
on first use, so that ``import jaxsph`` and the command line's ``--help`` do not wait for JAX.
"""
from __future__ import annotations

import importlib

from ._version import __version__

_EXPORTS = {
    "Case": "cases", "CaseError": "cases", "builtin_cases": "cases", "load_case": "cases",
    "read_netcdf": "io", "write_netcdf": "io",
    "SimulationError": "simulate", "run": "simulate", "setup": "simulate",
    "ParticleState": "state", "Params": "state",
}

__all__ = ["__version__", *_EXPORTS]


def __getattr__(name: str):
    if name in _EXPORTS:
        value = getattr(importlib.import_module(f".{_EXPORTS[name]}", __name__), name)
    else:
        try:
            value = importlib.import_module(f".{name}", __name__)
        except ModuleNotFoundError as err:
            if err.name != f"{__name__}.{name}":
                raise
            raise AttributeError(f"module 'jaxsph' has no attribute {name!r}") from None
    globals()[name] = value
    return value


def __dir__():
    return sorted([*globals(), *_EXPORTS])
