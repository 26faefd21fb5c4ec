"""The persistent XLA compilation cache of the command line.

Compiling a step program costs more than running many of its steps (a coupled Rajar step:
~19 s to compile, 3.7 ms to run; docs/physics.md), and the same programs come back: the
same case run again, a calibration's worker processes each compiling what the others did,
a coupled run returning to a buffer size it had. The ``jaxsph`` command therefore keeps
compiled programs on disk (JAX's persistent compilation cache), in ``$JAXSPH_CACHE_DIR``,
else ``$XDG_CACHE_HOME/jaxsph/xla`` (``~/.cache/jaxsph/xla``); where the ``filelock`` package
is installed JAX keeps it under MAX_BYTES (least recently used entries go first), otherwise it
grows until removed (``rm -r ~/.cache/jaxsph``). ``JAXSPH_CACHE_DIR=off`` turns it off; a
``JAX_COMPILATION_CACHE_DIR`` the user set is left as it is. The Python API does not touch
JAX's configuration: call :func:`enable` there to get the same.
"""
from __future__ import annotations

import importlib.util
import os
import warnings
from pathlib import Path

ENV = "JAXSPH_CACHE_DIR"
MAX_BYTES = 2 * 1024**3
MIN_COMPILE_S = 0.0  # every program: a run's set-up compiles hundreds of small ones, quick each, seconds together


def default_dir() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "jaxsph" / "xla"


def enable(path: str | os.PathLike | None = None) -> Path | None:
    """Keep compiled programs in ``path`` (default: ``$JAXSPH_CACHE_DIR`` or :func:`default_dir`);
    returns the folder in use, or None when the cache is off. Worker processes started
    afterwards inherit it (through the environment)."""
    if path is None and os.environ.get("JAX_COMPILATION_CACHE_DIR"):  # the user's own choice
        return Path(os.environ["JAX_COMPILATION_CACHE_DIR"])
    value = os.environ.get(ENV) if path is None else os.fspath(path)
    if value is not None and value.strip().lower() in ("", "off", "0", "none", "false"):
        return None
    folder = Path(value) if value else default_dir()
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        warnings.warn(f"compilation cache {folder}: {err}; compiling without it", RuntimeWarning, stacklevel=2)
        return None
    import jax
    from jax.experimental.compilation_cache import compilation_cache

    jax.config.update("jax_compilation_cache_dir", str(folder))
    # a run compiles many sub-second programs too (observables, list sizing, jax-md's on import)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", MIN_COMPILE_S)
    os.environ["JAX_COMPILATION_CACHE_DIR"] = str(folder)
    os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = str(MIN_COMPILE_S)
    if importlib.util.find_spec("filelock") is not None:  # JAX bounds the cache's size only with it
        jax.config.update("jax_compilation_cache_max_size", MAX_BYTES)
        os.environ["JAX_COMPILATION_CACHE_MAX_SIZE"] = str(MAX_BYTES)
    compilation_cache.reset_cache()  # importing jaxsph compiled a little already: the cache is set up anew
    return folder
