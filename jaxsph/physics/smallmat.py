"""Products over a short axis (walls, wall faces, a particle's D components) as elementwise work.

Why not ``@``: XLA:CPU (jax 0.10) hands every dot to a YNNPACK fusion, and for the wall terms'
thin shapes, e.g. (N, 4) @ (4, 2), that fusion also swallows the elementwise arithmetic around
it and runs ~1 ms per call at 7,260 particles, 10 % of a 2-D step (benchmarks/RESULTS.md). Written as a sum of broadcast products over the short axis the same product is
plain elementwise work that XLA fuses with its neighbours, on any backend.
"""
from __future__ import annotations

import jax.numpy as jnp


def matmul(a, b):
    """``a @ b`` for ``a`` (..., K) and ``b`` (K,) or (K, M), K small and static (unrolled)."""
    a, b = jnp.asarray(a), jnp.asarray(b)
    k = a.shape[-1]
    if b.shape[0] != k:
        raise ValueError(f"matmul: a has {k} columns, b has {b.shape[0]} rows")
    if k == 0:
        return jnp.zeros(a.shape[:-1] + b.shape[1:], jnp.result_type(a, b))
    if b.ndim == 1:
        return sum(a[..., i] * b[i] for i in range(k))
    return sum(a[..., i, None] * b[i] for i in range(k))
