"""Input and output: cases and channels, result files (:mod:`jaxsph.io.files`), restart files,
VTK, measured data and references, validation, plots and the command line.

The result-file functions answer here too (``jaxsph.io.write_netcdf`` is
``jaxsph.io.files.write_netcdf``), as code that names a module by its own name expects
(``jaxsph.SHORTCUTS``).
"""


import importlib


def __getattr__(name: str):
    files = importlib.import_module(".files", __name__)
    if name.startswith("_") or not hasattr(files, name):
        raise AttributeError(f"module 'jaxsph.io' has no attribute {name!r}")
    return getattr(files, name)
