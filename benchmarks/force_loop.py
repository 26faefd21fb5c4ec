"""The SPH pair loop (continuity with delta-SPH, then momentum with Eq. 8 viscosity) in jaxsph
against the same loop compiled with numba, on the same particles and the same pair list, in one run.

    pip install numba        # benchmark-only dependency
    python benchmarks/force_loop.py [--case benchmarks/peer/colagrossi_db2d.toml] [--column 2.42 1.2]

The model is the case's without walls (the pair loop alone: what numba implements). The numba loop is a
plain serial loop over the OrderedSparse pairs, two passes (density, then momentum), float32 like the
JAX run; its result is checked against jaxsph's before timing. Prints ms per evaluation and the ratio.
"""
from __future__ import annotations

import argparse
import dataclasses
import math
import os
import platform
import sys
import time

import numpy as np


def _numba_loop():
    import numba

    @numba.njit(fastmath=True, inline="always")
    def kernel(q, h, w_norm):
        """W'(r) and W'(r)/r of the cubic spline for 0 <= q < 2 (jaxsph.kernels)."""
        if q < 1.0:
            return (-3.0 * q + 2.25 * q * q) / (w_norm * h), (-3.0 + 2.25 * q) / (w_norm * h * h)
        return -0.75 * (2.0 - q) ** 2 / (w_norm * h), -0.75 * (2.0 - q) ** 2 / q / (w_norm * h * h)

    @numba.njit(cache=False, fastmath=True)
    def loop(x, v, m, rho0_state, pi, pj, n, h, w_norm, rho0, c_s, gamma, delta, avis, nu_lam, d, kappa,
             eps_v, dt, g, out_a, out_drho):
        dim = x.shape[1]
        eta2 = (0.1 * h) ** 2
        b = c_s * c_s * rho0 / gamma
        out_drho[:] = 0.0
        out_a[:] = 0.0
        for k in range(pi.shape[0]):
            i, j = pi[k], pj[k]
            if i >= n or j >= n:
                continue
            r2 = 0.0
            for a in range(dim):
                dr = x[i, a] - x[j, a]
                r2 += dr * dr
            r = math.sqrt(r2)
            q = r / h
            if q >= 2.0:
                continue
            dw, f = kernel(q, h, w_norm)
            inv_r = 1.0 / r if r > 0 else 1.0
            div = 0.0
            gdr = 0.0
            for a in range(dim):
                dr = x[i, a] - x[j, a]
                div += (v[i, a] - v[j, a]) * dw * dr * inv_r
                gdr += dr * g[a]
            rho_h = -rho0 * gdr / (c_s * c_s)
            diff = delta * h * c_s * 2.0 * (rho0_state[j] - rho0_state[i] - rho_h) * (-f * r2) / (r2 + eta2)
            out_drho[i] += m[j] * div + diff * m[j] / rho0_state[j]
            out_drho[j] += m[i] * div - diff * m[i] / rho0_state[i]
        rho = rho0_state + dt * out_drho
        p = b * ((rho / rho0) ** gamma - 1.0)
        for k in range(pi.shape[0]):
            i, j = pi[k], pj[k]
            if i >= n or j >= n:
                continue
            r2 = 0.0
            s2 = 0.0
            for a in range(dim):
                dr = x[i, a] - x[j, a]
                dv = v[i, a] - v[j, a]
                r2 += dr * dr
                s2 += dv * dv
            r = math.sqrt(r2)
            q = r / h
            if q >= 2.0:
                continue
            dw, f = kernel(q, h, w_norm)
            inv_r = 1.0 / r if r > 0 else 1.0
            press = -(p[i] / rho[i] ** 2 + p[j] / rho[j] ** 2)
            nu = nu_lam + avis * d * d * math.sqrt(s2 + eps_v * eps_v) / math.sqrt(r2 + eta2)
            vis = kappa * nu / (0.5 * (rho[i] + rho[j])) * f
            ve = 0.0
            for a in range(dim):
                ve += (v[i, a] - v[j, a]) * (x[i, a] - x[j, a]) * inv_r
            for a in range(dim):
                e = (x[i, a] - x[j, a]) * inv_r
                fa = press * dw * e + vis * ((v[i, a] - v[j, a]) + ve * e / 3.0)
                out_a[i, a] += m[j] * fa
                out_a[j, a] -= m[i] * fa
        for i in range(n):
            for a in range(dim):
                out_a[i, a] += g[a]
        return rho

    return loop


def _best(fn, repeat=9):
    fn()
    ts = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return min(ts)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--case", default="benchmarks/peer/colagrossi_db2d.toml")
    ap.add_argument("--column", type=float, nargs=2, default=[2.42, 1.2])
    a = ap.parse_args(argv)
    import jax
    import jax.numpy as jnp

    from jaxsph import cases, forces, kernels, simulate, walls

    case = cases.load_case(a.case)
    raw = case.raw
    raw["fluid"][0]["x"], raw["fluid"][0]["z"] = [0.0, a.column[0]], [0.0, a.column[1]]
    case = cases.case_from_dict(raw, path=case.path)
    s = simulate.setup(case)
    model = dataclasses.replace(s.model, walls=walls.make_walls([], s.model.dim, s.dtype), side_walls=False)
    rng = np.random.default_rng(0)
    st = s.initial
    # a flow state: jittered positions, random velocities of 1 m/s, densities 0.1 % off
    st = st.replace(position=st.position + jnp.asarray(rng.normal(0, 0.05 * case.d, st.position.shape), s.dtype),
                    velocity=jnp.asarray(rng.normal(0, 1.0, st.velocity.shape), s.dtype),
                    density=st.density * jnp.asarray(1 + 1e-3 * rng.standard_normal(st.density.shape), s.dtype))
    nbrs = s.builder.allocate(st.position)
    n = st.position.shape[0]
    prm = s.params
    jrates = jax.jit(lambda st, pairs: forces.rates(st, pairs, prm, model, s.dt))
    rows = simulate.nb_mod.pairs(nbrs, s.builder)  # the solver's layout (forces.PairRows)
    acc_j, drho_j, rho_j = jax.block_until_ready(jrates(st, rows))
    t_jax = _best(lambda: jax.block_until_ready(jrates(st, rows)))
    t_jax_pairs = _best(lambda: jax.block_until_ready(jrates(st, nbrs.idx)))  # the same pairs as (2, M)

    loop = _numba_loop()
    f32 = np.float32
    x, v = np.asarray(st.position), np.asarray(st.velocity)
    m, rho = np.asarray(st.mass), np.asarray(st.density)
    pi, pj = (np.ascontiguousarray(np.asarray(nbrs.idx[k])) for k in (0, 1))
    h = f32(float(prm.h_over_d) * case.d)
    args = (x, v, m, rho, pi, pj, n, h, f32(kernels.normalisation(model.dim, float(h))), f32(model.rho0),
            f32(model.c_s), f32(model.gamma), f32(prm.delta), f32(prm.avis), f32(prm.nu_laminar), f32(model.d),
            f32(forces.viscous_kappa(model.dim)), f32(model.velocity_eps), f32(s.dt),
            np.asarray(model.gravity, np.float32))
    out_a, out_d = np.zeros_like(x), np.zeros_like(rho)
    loop(*args, out_a, out_d)
    err_a = np.max(np.abs(out_a - np.asarray(acc_j))) / np.max(np.abs(np.asarray(acc_j)))
    err_d = np.max(np.abs(out_d - np.asarray(drho_j))) / np.max(np.abs(np.asarray(drho_j)))
    t_nb = _best(lambda: loop(*args, out_a, out_d))
    pairs = int(np.sum(pi < n))
    print(f"# {platform.node()} {platform.processor() or platform.machine()}, {os.cpu_count()} cpus, "
          f"jax {jax.__version__}, numba {__import__('numba').__version__}, float32")
    print(f"particles {n}, pairs in list {pairs} (capacity {pi.size}), agreement: accel {err_a:.1e}, "
          f"drho {err_d:.1e} (relative to max)")
    print("| loop | ms per evaluation | ns per listed pair |")
    print("|---|---|---|")
    print(f"| jaxsph (XLA), rows | {1e3 * t_jax:.3g} | {1e9 * t_jax / pairs:.3g} |")
    print(f"| jaxsph (XLA), (2, M) pair list | {1e3 * t_jax_pairs:.3g} | {1e9 * t_jax_pairs / pairs:.3g} |")
    print(f"| numba (serial) | {1e3 * t_nb:.3g} | {1e9 * t_nb / pairs:.3g} |")
    print(f"ratio jaxsph / numba: {t_jax / t_nb:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
