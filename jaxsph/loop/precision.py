"""Floating-point precision per run, as a case chooses it (``[time] precision``).

JAX makes 64-bit arrays only in its 64-bit mode (``jax_enable_x64``), and by default that
mode is one switch for the whole process. jaxsph turns it on only around the work of a
float64 run -- building its set-up, compiling and running its program -- with
:func:`scope`, so that a float64 case never changes how other JAX code in the process (or
a float32 run after it) computes. A float32 run leaves the process's mode as it is.

Working by hand with a float64 set-up's arrays (its step function, its state) outside
:func:`jaxsph.run` does the same: ``with jaxsph.precision.scope(s.dtype): ...`` (or turn
the mode on for the whole process, ``jax.config.update("jax_enable_x64", True)``).
"""
from __future__ import annotations

import contextlib

import jax
import numpy as np

NAMES = ("float32", "float64")


def dtype_of(name: str):
    """The numpy dtype of a precision name ("float32" or "float64")."""
    if name not in NAMES:
        raise ValueError(f"precision {name!r}: accepted {' or '.join(NAMES)}")
    return np.dtype(name)


@contextlib.contextmanager
def scope(dtype):
    """Arrays made and programs traced inside hold ``dtype`` (a dtype, a precision name or
    None, meaning float32): float64 turns JAX's 64-bit mode on for the block only."""
    wide = dtype is not None and np.dtype(dtype) == np.float64
    if wide and not jax.config.jax_enable_x64:
        with jax.enable_x64(True):
            yield
    else:
        yield
