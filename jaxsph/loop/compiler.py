"""How jaxsph's programs are compiled: ``jax.jit`` with the XLA options its step needs.

On XLA:CPU (jax 0.10) the default hands reductions and dots to YNNPACK fusions, and for the
SPH step's shapes -- per-particle arithmetic on (N, walls) arrays ending in a short
reduction -- those ran 10-50x slower per element than XLA's own loops (a 98-op fusion on
(7,260, 2) arrays: 1.35 ms per call, ~10 % of a 2-D step). :data:`CPU_OPTIONS` turns them
off for jaxsph's own programs only (per compilation, never through ``XLA_FLAGS``, so other
JAX code in the process is untouched); the 2-D dam break's step is ~5 % faster for it, ~11 %
with :mod:`jaxsph.smallmat` (benchmarks/RESULTS.md). It also compiles them with XLA:CPU's
elemental loop emitter instead of its MLIR fusion emitters: for jaxsph's step programs that
compiles ~13 % faster and steps up to ~12 % faster (a short run is mostly compilation), with
results equal to round-off (benchmarks/compile_options.py). Where this jax's XLA does not
know an option it is left out; on other backends nothing is set.
"""
from __future__ import annotations

import collections
import functools
import threading

import jax
import jax.numpy as jnp
import numpy as np

CPU_OPTIONS = {
    "xla_cpu_experimental_ynn_fusion_type": "",  # no YNNPACK fusions
    "xla_cpu_use_fusion_emitters": False,  # the elemental loop emitter
}


@functools.lru_cache(maxsize=None)
def _known() -> tuple:
    """The options of CPU_OPTIONS this jax accepts (one tiny compilation each, once per process)."""
    known = []
    for key, value in CPU_OPTIONS.items():
        try:
            jax.jit(lambda x: x + 1).lower(jnp.zeros(1)).compile({key: value})
        except Exception:  # an option this XLA does not have: compile without it
            continue
        known.append((key, value))
    return tuple(known)


def options() -> dict:
    """Compiler options for JAX's default backend (jaxsph's programs run there): CPU_OPTIONS
    on CPU, as far as this jax knows them; none elsewhere."""
    return dict(_known()) if jax.default_backend() == "cpu" else {}


def _at_top_level(args) -> bool:
    """Whether a call is outside every JAX trace (jit, grad, vmap): only there may a jit carry
    compiler options (jax refuses them on a nested jit; nested, the outer program's apply)."""
    try:
        from jax._src.core import trace_state_clean
    except ImportError:  # a jax without it: judge by the arguments
        return not any(isinstance(x, jax.core.Tracer) for x in jax.tree_util.tree_leaves(args))
    return trace_state_clean()


class _Jitted:
    """A jitted function compiled with options at the top level and without them when nested
    (inside a user's jit, grad or vmap), so it composes like any ``jax.jit`` function;
    attributes (``lower``, ``trace``, ...) are the top-level function's."""

    def __init__(self, fun, opts, kwargs):
        # the name and docstring only: copying ``fun.__dict__`` too would give a wrapper of a
        # _Jitted (e.g. its jax.vmap, which copies it) that one's _tuned and _plain
        functools.update_wrapper(self, fun, updated=())
        self._tuned = jax.jit(fun, compiler_options=opts, **kwargs)
        self._plain = jax.jit(fun, **kwargs)

    def __call__(self, *args, **kwargs):
        return (self._tuned if _at_top_level((args, kwargs)) else self._plain)(*args, **kwargs)

    def __getattr__(self, name):
        return getattr(self._tuned if _at_top_level(()) else self._plain, name)


def jit(fun, **kwargs):
    """``jax.jit(fun, **kwargs)`` with :func:`options` where called at the top level
    (``lower(...).compile()`` uses them too); nested in another trace, plain ``jax.jit``."""
    opts = options()
    return _Jitted(fun, opts, kwargs) if opts else jax.jit(fun, **kwargs)


EXECUTABLES_KEPT = 16
"""How many compiled programs :func:`compiled` keeps (least recently used dropped first): each
holds one chunk's compiled code for as long as it is kept."""
_executables: collections.OrderedDict = collections.OrderedDict()
_executables_lock = threading.Lock()  # threads of one process (e.g. a thread pool of runs) share it


def _signature(args) -> tuple:
    """What a compilation of a jitted function depends on besides the function: the
    arguments' tree (static fields included), each leaf's shape, dtype and weak type, and
    whether 64-bit types are enabled."""
    leaves, tree = jax.tree.flatten(args)
    return (tree, tuple((np.shape(x), np.dtype(getattr(x, "dtype", type(x))).str, bool(getattr(x, "weak_type", False)))
                        for x in leaves), bool(jax.config.jax_enable_x64))


def compiled(fun, *args):
    """``fun.lower(*args).compile()`` for a jitted ``fun``, kept for the next call with the same
    function and arguments of the same structure, shapes and dtypes (values may differ):
    the runs of one model in a process (a calibration's iterations, its batches of members)
    trace, lower and compile their chunk once instead of once per run. The persistent
    compilation cache (:mod:`jaxsph.xla_cache`) saves only XLA's part, across processes."""
    key = (fun,) + _signature(args)
    with _executables_lock:
        exe = _executables.get(key)
        if exe is not None:
            _executables.move_to_end(key)
            return exe
    exe = fun.lower(*args).compile()  # outside the lock: other threads' compilations go on
    with _executables_lock:
        _executables[key] = exe
        while len(_executables) > EXECUTABLES_KEPT:
            _executables.popitem(last=False)
    return exe
