"""jaxsph: differentiable Tis Isat weakly compressible SPH for free-surface channel flows.

Implements Dzebo, Zagar, Cetina & Petkovsek (2013): cubic-spline WCSPH (Eqs. 3-5)
with eddy viscosities (Eqs. 8-9), non-discrete friction walls and the kernel
water-depth estimator (Eqs. 10-11). See README.md and docs/.
"""
from ._version import __version__
from .cases import Case, CaseError, builtin_cases, load_case
from .io import read_netcdf, write_netcdf
from .simulate import SimulationError, run, setup
from .state import ParticleState, Params

__all__ = ["__version__", "Case", "CaseError", "builtin_cases", "load_case", "read_netcdf",
           "write_netcdf", "SimulationError", "run", "setup", "ParticleState", "Params"]
