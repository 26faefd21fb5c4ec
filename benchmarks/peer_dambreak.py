"""jaxsph against JAX-SPH (PyPI 0.1.0) on JAX-SPH's own 2-D dam break, side by side in one run.

    benchmarks/peer/setup_jax_sph.sh            # once: the peer's environment, benchmarks/.venv-jax-sph
    python benchmarks/peer_dambreak.py --steps 500

Same case for both (tank 5.366 x 2.0, column 2 x 1, dx = 0.02, dt = 3e-4, kernel support 3 dx: JAX-SPH's
quintic spline at h = dx, our cubic spline at h = 1.5 dx), float32. JAX-SPH represents the tank by 2,244
wall particles (7,244 in all); our walls are non-discrete, so the same dam break is 5,000 particles, and a
taller column of 121 x 60 = 7,260 fluid particles gives the equal-count row. The peer runs in its own
environment (its pinned jax 0.4.29) as a subprocess, after ours, on the same machine.
Prints one row per run and the ratios; paste them into benchmarks/RESULTS.md with the machine line.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
PEER_PYTHON = HERE / ".venv-jax-sph" / "bin" / "python"


def ours(steps, precision, column=(2.0, 1.0), case_file=HERE / "peer" / "colagrossi_db2d.toml", dt=3e-4,
         d=None):
    import jax
    import jax.numpy as jnp
    import numpy as np

    from jaxsph import cases, simulate

    case = cases.load_case(str(case_file))
    raw = case.raw
    raw["time"]["precision"] = precision
    if d is not None:
        raw["particles"]["d"] = d
    if case.dimensions == 2:
        raw["fluid"][0]["x"] = [0.0, column[0]]
        raw["fluid"][0]["z"] = [0.0, column[1]]
    case = cases.case_from_dict(raw, path=case.path)
    s = simulate.setup(case, dt=dt)
    n = int(np.sum(np.asarray(s.initial.active)))
    init_fn, _ = simulate.make_step(s.model, s.domain, s.builder, s.dt)
    nbrs = s.builder.allocate(s.initial.position)
    st = jax.jit(init_fn)(s.initial, nbrs, s.params)
    chunk = 100
    advance = simulate.make_advance(s.model, s.domain, s.builder, s.dt, chunk)
    compiled = advance.lower(st, nbrs, s.params, jnp.asarray(0, jnp.int32)).compile()
    out = compiled(st, nbrs, s.params, jnp.asarray(0, jnp.int32))  # warm-up chunk
    jax.block_until_ready(out)
    st, nbrs = out[0], out[1]
    done, el, realloc = chunk, 0.0, 0
    while done < chunk + steps:
        t0 = time.perf_counter()
        out = compiled(st, nbrs, s.params, jnp.asarray(done, jnp.int32))
        jax.block_until_ready(out)
        el += time.perf_counter() - t0
        if bool(out[1].did_buffer_overflow):  # as the driver does: re-allocate, redo the chunk (untimed)
            realloc += 1
            nbrs = s.builder.allocate(st.position, extra_capacity=1)
            compiled = advance.lower(st, nbrs, s.params, jnp.asarray(0, jnp.int32)).compile()
            continue
        if int(out[2]) >= 0:
            raise RuntimeError(f"our run faulted at step {int(out[2])}")
        st, nbrs = out[0], out[1]
        done += chunk
    timed = done - chunk
    return {"code": "jaxsph", "jax": jax.__version__, "precision": precision, "dim": case.dimensions,
            "particles": n, "dx": case.d, "h_over_d": float(s.params.h_over_d), "steps": timed,
            "ms_per_step": 1e3 * el / timed, "reallocations": realloc,
            "finite": bool(np.isfinite(np.asarray(st.position)).all())}


def peer(steps, precision, backend="jaxmd_vmap"):
    if not PEER_PYTHON.exists():
        raise SystemExit(f"{PEER_PYTHON} missing: run benchmarks/peer/setup_jax_sph.sh first")
    out = subprocess.run([str(PEER_PYTHON), str(HERE / "peer" / "run_jax_sph.py"), "--steps", str(steps),
                          "--precision", precision, "--backend", backend],
                         capture_output=True, text=True, check=True, env={**os.environ, "JAX_PLATFORMS": "cpu"})
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=500)
    ap.add_argument("--peer-steps", type=int, default=None, help="default: --steps")
    ap.add_argument("--no-peer", action="store_true")
    ap.add_argument("--float64", action="store_true", help="also our float64 row")
    ap.add_argument("--three-d", action="store_true", help="also our 3-D dam break (dambreak-3d, d = 5 mm)")
    a = ap.parse_args(argv)
    import jax

    print(f"# {platform.node()} {platform.processor() or platform.machine()}, {os.cpu_count()} cpus, "
          f"python {platform.python_version()}, {time.strftime('%Y-%m-%d %H:%M')}", flush=True)
    rows = [dict(ours(a.steps, "float32"), run="same dam break"),
            dict(ours(a.steps, "float32", column=(2.42, 1.2)), run="equal particle count")]
    if a.float64:
        jax.config.update("jax_enable_x64", True)
        rows.append(dict(ours(a.steps, "float64", column=(2.42, 1.2)), run="equal particle count"))
    if a.three_d:
        rows.append(dict(ours(a.steps, "float32", case_file=Path("data/cases/dambreak-3d.toml"), dt=None, d=0.005),
                         run="3-D dam break"))
    if not a.no_peer:
        rows.append(dict(peer(a.peer_steps or a.steps, "float32"), run="JAX-SPH dam break"))
    keys = ["code", "run", "dim", "precision", "particles", "ms_per_step", "particle_steps_per_s", "steps",
            "reallocations", "finite"]
    print("| " + " | ".join(keys) + " |")
    print("|" + "---|" * len(keys))
    for r in rows:
        r.setdefault("dim", 2)
        r["particle_steps_per_s"] = r["particles"] / (r["ms_per_step"] * 1e-3)
        print("| " + " | ".join(f"{r[k]:.4g}" if isinstance(r[k], float) else str(r[k]) for k in keys) + " |")
    if not a.no_peer:
        pr = rows[-1]
        for r in rows[:-1]:
            if r["dim"] == 2:
                print(f"ratio JAX-SPH / jaxsph ({r['run']}, {r['precision']}): ms/step {pr['ms_per_step'] / r['ms_per_step']:.2f}, "
                      f"particle-steps/s {r['particle_steps_per_s'] / pr['particle_steps_per_s']:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
