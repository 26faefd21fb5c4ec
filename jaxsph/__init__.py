"""jaxsph: differentiable Tis Isat weakly compressible SPH for free-surface channel flows.

Implements Dzebo, Zagar, Cetina & Petkovsek (2013): cubic-spline WCSPH (Eqs. 3-5)
with eddy viscosities (Eqs. 8-9), non-discrete friction walls and the kernel
water-depth estimator (Eqs. 10-11). See README.md and docs/.

``jaxsph.__all__`` is the public API (what calibration and user code build on): the case,
the SPH model's set-up, step, observables and run, ensembles run as one batch
(:mod:`jaxsph.models.batch`), the run loop (:mod:`jaxsph.loop.driver`), the 1-D model
(:mod:`jaxsph.models.saint_venant`), precision, measured data and result files. The names
and the submodules are imported on first use, so that ``import jaxsph`` and the command
line's ``--help`` do not wait for JAX.
"""
from __future__ import annotations

import importlib
import importlib.abc
import importlib.util
import sys

from ._version import __version__

#: The package's layers, from the equations up (README.md, "Layout"): each a folder of modules.
LAYERS = {
    "physics": ("kernels", "eos", "plane_integrals", "walls", "wall_blocks", "obstacles", "friction", "width",
                "solids", "forces", "integrator", "depth", "smallmat", "coefficients", "analytic"),
    "particles": ("state", "lattice", "neighbors"),
    "models": ("setups", "stepping", "faults", "outflow", "simulate", "batch", "collective", "observables",
               "coupling", "collapse", "coupled", "saint_venant"),
    "loop": ("driver", "interrupts", "memory", "precision", "compiler", "xla_cache"),
    "io": ("cases", "channels", "files", "restart", "vtk", "observations", "references", "validation", "plot", "cli"),
}
#: A module by its own name: ``jaxsph.walls`` is ``jaxsph.physics.walls`` (attribute and import alike).
#: ``jaxsph.io`` is the input/output layer's package; its result-file functions (``jaxsph.io.files``)
#: answer there too, as ``jaxsph.io.write_netcdf``.
SHORTCUTS = {module: f"{layer}.{module}" for layer, modules in LAYERS.items() for module in modules}
SHORTCUTS.pop("files")

# name -> "module" (the name there) or "module:attribute", modules by their shortcut
_EXPORTS = {
    # the case
    "Case": "cases", "CaseError": "cases", "builtin_cases": "cases", "load_case": "cases",
    "case_from_dict": "cases", "read_toml": "cases", "dump_toml": "cases", "data_dir": "cases",
    "gauge_positions": "cases",
    # the SPH model: set-up, step, observe, run
    "Setup": "setups", "setup": "setups", "params_from_case": "setups",
    "make_step": "stepping", "make_advance": "stepping",
    "observe_points": "simulate", "check_chunk": "simulate", "run": "simulate",
    "setup_coupled": "coupled", "run_coupled": "coupled", "run_ensemble": "batch:run",
    "ParticleState": "state", "Params": "state", "PARAM_RANGES": "state",
    "eddy_viscosity": "friction",
    # the run loop every model shares
    "Program": "driver", "Redo": "driver", "Fault": "driver", "SimulationError": "driver", "Interrupted": "driver",
    "run_program": "driver:run",
    "jit": "compiler",
    # results
    "read_netcdf": "io.files", "write_netcdf": "io.files", "ResultFileError": "io.files", "provenance": "io.files",
    # what a run measures
    "Observable": "observables",
}
# modules that are part of the public API as a whole
MODULES = ("batch", "coefficients", "driver", "interrupts", "memory", "observables", "observations", "precision",
           "saint_venant")

__all__ = ["__version__", *_EXPORTS, *MODULES]


def _module(name: str):
    return importlib.import_module(f".{SHORTCUTS.get(name, name)}", __name__)


def __getattr__(name: str):
    if name in _EXPORTS:
        module, _, attribute = _EXPORTS[name].partition(":")
        value = getattr(_module(module), attribute or name)
    elif name in SHORTCUTS or name in LAYERS:
        value = _module(name)
    else:
        raise AttributeError(f"module 'jaxsph' has no attribute {name!r}")
    globals()[name] = value
    return value


def __dir__():
    return sorted({*globals(), *__all__})


class _ShortcutFinder(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    """``import jaxsph.walls`` / ``from jaxsph.walls import Walls``: the module of its layer
    (:data:`SHORTCUTS`), one module object under both names, imported on first use."""

    def find_spec(self, fullname, path=None, target=None):
        package, _, name = fullname.partition(".")
        if package == __name__ and name in SHORTCUTS:
            return importlib.util.spec_from_loader(fullname, self)
        return None

    def create_module(self, spec):
        module = importlib.import_module(f"{__name__}.{SHORTCUTS[spec.name.partition('.')[2]]}")
        self._spec = module.__spec__
        return module

    def exec_module(self, module):
        module.__spec__ = self._spec  # the import machinery set the shortcut's; the module keeps its own


if not any(isinstance(f, _ShortcutFinder) for f in sys.meta_path):
    sys.meta_path.append(_ShortcutFinder())
