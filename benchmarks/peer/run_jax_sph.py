"""Time JAX-SPH's 2-D dam break (run with the peer environment's python, see setup_jax_sph.sh).

    benchmarks/.venv-jax-sph/bin/python benchmarks/peer/run_jax_sph.py --steps 200 --precision float32

Builds the solver the way JAX-SPH's own simulate() does (WCSPH, its jax-md-derived neighbour list,
semi-implicit Euler, one jitted step per call) and times the steps after the first (compilation),
re-allocating the list on overflow as its loop does. Prints one JSON line.

With ``--serve`` it stays up and answers one JSON line per command line on stdin (for
benchmarks/peer_rounds.py, which interleaves it with jaxsph): ``{"advance": n, "timed": true}`` runs n
steps and answers the step reached and ms/step over them; a step whose list overflowed is re-allocated
and the step run again: the overflowed step and the re-allocation are left out of the time, the
step run again is in it (as jaxsph's side does with its chunks).
"""
import argparse
import json
import os
import sys
import time


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--precision", choices=["float32", "float64"], default="float32")
    ap.add_argument("--backend", default="jaxmd_vmap", choices=["jaxmd_vmap", "jaxmd_scan", "matscipy"])
    ap.add_argument("--dx", type=float, default=0.02)
    ap.add_argument("--serve", action="store_true", help="answer advance commands on stdin (peer_rounds.py)")
    a = ap.parse_args()
    import jax
    jax.config.update("jax_enable_x64", a.precision == "float64")
    if not hasattr(jax, "tree_map"):  # removed in jax 0.6; JAX-SPH 0.1.0's vendored jax-md imports it
        jax.tree_map = jax.tree_util.tree_map
    import numpy as np
    from omegaconf import OmegaConf

    from jax_sph import partition
    from jax_sph.case_setup import load_case
    from jax_sph.defaults import check_cfg, set_defaults
    from jax_sph.integrator import si_euler
    from jax_sph.jax_md.partition import Sparse
    from jax_sph.solver import WCSPH
    from jax_sph.utils import Tag

    here = os.path.dirname(os.path.abspath(__file__))
    cfg = set_defaults()
    cfg = OmegaConf.merge(cfg, OmegaConf.create({  # JAX-SPH's cases/db.yaml values
        "config": os.path.join(here, "jax_sph_db.yaml"), "dtype": a.precision,
        "case": {"source": "jax_sph_db.py", "dim": 2, "dx": a.dx, "g_ext_magnitude": 1.0,
                 "u_ref": 2 ** 0.5, "viscosity": 5e-5,
                 "special": {"L_wall": 5.366, "H_wall": 2.0, "L": 2.0, "H": 1.0, "W": 0.2, "box_offset": 0.1}},
        "solver": {"is_bc_trick": True, "density_evolution": True, "artificial_alpha": 0.1,
                   "t_end": 12.0, "dt": 3e-4},
        "nl": {"backend": a.backend}}))
    check_cfg(cfg)
    Case = load_case(here, "jax_sph_db.py")
    case = Case(cfg)
    stdout = sys.stdout
    sys.stdout = open(os.devnull, "w")  # initialize() prints its set-up
    try:
        cfg, box, state, g_ext_fn, bc_fn, nw_fn, eos_fn, key, disp, shift = case.initialize()
    finally:
        sys.stdout = stdout
    solver = WCSPH(disp, eos_fn, g_ext_fn, cfg.case.dx, cfg.case.dim, cfg.solver.dt, cfg.case.c_ref,
                   cfg.solver.eta_limiter, cfg.solver.name, cfg.kernel.name, cfg.solver.is_bc_trick,
                   cfg.solver.density_evolution, cfg.solver.artificial_alpha, cfg.solver.free_slip,
                   cfg.solver.density_renormalize, cfg.solver.heat_conduction)
    forward = solver.forward_wrapper()
    n = int((state["tag"] != Tag.PAD_VALUE).sum())
    nl = partition.neighbor_list(disp, box, r_cutoff=solver._kernel_fn.cutoff, backend=cfg.nl.backend,
                                 capacity_multiplier=1.25, mask_self=False, format=Sparse,
                                 num_particles_max=state["r"].shape[0], num_partitions=cfg.nl.num_partitions,
                                 pbc=np.array(cfg.case.pbc))
    nbrs = nl.allocate(state["r"], num_particles=n)
    advance = jax.jit(si_euler(cfg.solver.tvf, forward, shift, bc_fn, nw_fn))
    state, nbrs = advance(0.0, state, nbrs)  # compile, initial accelerations
    jax.block_until_ready(state["v"])
    dt = cfg.solver.dt
    if a.serve:
        return serve(advance, state, nbrs, lambda st: nl.allocate(st["r"], num_particles=n), dt,
                     {"code": "jax-sph 0.1.0 (PyPI)", "jax": jax.__version__, "backend": a.backend,
                      "precision": a.precision, "particles": n})
    for _ in range(20):  # warm: leave the start, settle the list size
        state, nbrs = advance(dt, state, nbrs)
    jax.block_until_ready(state["v"])
    realloc = 0
    t0 = time.perf_counter()
    for _ in range(a.steps):
        new, new_nbrs = advance(dt, state, nbrs)
        if new_nbrs.did_buffer_overflow:
            realloc += 1
            nbrs = nl.allocate(state["r"], num_particles=n)
            new, new_nbrs = advance(dt, state, nbrs)
        state, nbrs = new, new_nbrs
    jax.block_until_ready(state["v"])
    el = time.perf_counter() - t0
    print(json.dumps({"code": "jax-sph 0.1.0 (PyPI)", "jax": jax.__version__, "backend": a.backend,
                      "precision": a.precision, "particles": n,
                      "fluid_particles": int((state["tag"] == Tag.FLUID).sum()), "kernel": cfg.kernel.name,
                      "cutoff": float(solver._kernel_fn.cutoff), "dx": cfg.case.dx, "steps": a.steps,
                      "ms_per_step": 1e3 * el / a.steps, "reallocations": realloc,
                      "finite": bool(np.isfinite(np.asarray(state["r"])).all())}))


def serve(advance, state, nbrs, allocate, dt, info):
    """Answer {"advance": n, "timed": bool} lines on stdin with {"step", "ms_per_step", "reallocations"}."""
    import jax
    import numpy as np

    out = sys.stdout
    sys.stdout = sys.stderr  # replies only on the real stdout
    step, realloc = 0, 0
    out.write(json.dumps({**info, "ready": True}) + "\n")
    out.flush()
    for line in sys.stdin:
        cmd = json.loads(line)
        if cmd.get("quit"):
            break
        el = 0.0
        for _ in range(int(cmd["advance"])):
            t0 = time.perf_counter()
            new, new_nbrs = advance(dt, state, nbrs)
            jax.block_until_ready(new["v"])
            if new_nbrs.did_buffer_overflow:  # re-allocate (untimed) and time the step run again
                realloc += 1
                nbrs = allocate(state)
                jax.block_until_ready(advance(dt, state, nbrs))  # a new list size compiles: untimed
                t0 = time.perf_counter()
                new, new_nbrs = advance(dt, state, nbrs)
                jax.block_until_ready(new["v"])
            el += time.perf_counter() - t0
            state, nbrs = new, new_nbrs
            step += 1
        out.write(json.dumps({"step": step, "ms_per_step": 1e3 * el / max(int(cmd["advance"]), 1),
                              "reallocations": realloc,
                              "finite": bool(np.isfinite(np.asarray(state["r"])).all())}) + "\n")
        out.flush()


if __name__ == "__main__":
    main()
