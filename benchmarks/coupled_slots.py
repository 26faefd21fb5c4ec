"""What an empty 3-D slot costs in a coupled step: one coupled state in 3-D buffers of
several sizes, chunks interleaved.

    jaxsph run rajar-case1 --model coupled --d 0.039 --t-end 45 --out R.nc --checkpoint-every 10
    python benchmarks/coupled_slots.py R.nc.restart.npz --case rajar-case1 --d 0.039 --t-end 45 \
        --slots 24576 32768 --chunk 40 --rounds 5

The restart file's state (both sets, at the output it was written) is put in 3-D buffers of
each ``--slots`` size (:func:`jaxsph.coupling.resize_three`: its particles and images first,
free slots after, as a run's resize does) with a list sized as a run sizes it; each size's
chunk of ``--chunk`` steps is compiled once, then every round runs one chunk of each size
from that same state (size 1, size 2, size 1, ...), so that each round compares the same
phase of the flow. Prints ms per step of each, per round and median with range, and the
cost of an empty slot per step from the first two sizes (their difference over the slots
added). The case, d and t_end must be those the restart file was written with.
"""
from __future__ import annotations

import argparse
import dataclasses
import os
import platform
import time

import numpy as np


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("restart", help="a coupled run's restart file (jaxsph run ... --checkpoint-every N)")
    ap.add_argument("--case", default="rajar-case1")
    ap.add_argument("--d", type=float, default=0.039)
    ap.add_argument("--t-end", type=float, default=45.0)
    ap.add_argument("--slots", type=int, nargs="+", default=[24576, 32768])
    ap.add_argument("--chunk", type=int, default=40)
    ap.add_argument("--rounds", type=int, default=5)
    args = ap.parse_args()

    import jax
    import jax.numpy as jnp

    import jaxsph
    from jaxsph import coupled, coupling, neighbors, precision, restart

    print(f"machine: {platform.node()} ({os.cpu_count()} cores), load {os.getloadavg()}; jaxsph {jaxsph.__version__}")
    case = jaxsph.load_case(args.case).with_overrides(d=args.d, t_end=args.t_end)
    cs_ = dataclasses.replace(coupled.setup_coupled(case), output_every=args.chunk)
    prog = coupled.program(cs_)
    rs, s3 = prog.restart, cs_.three
    with precision.scope(s3.dtype):
        state, lists, step, *_ = restart.load(args.restart, state_template=rs.template, builders=rs.builders,
                                             case_toml=rs.case_toml, params=rs.params)
        nb2 = lists["nb2"]
        live = int(np.sum(np.asarray(state.three.active)))
        print(f"{args.case}, coupled, d = {args.d} m, t = {step * cs_.dt:.2f} s: {live} 3-D particles and images "
              f"in {state.three.capacity} slots; chunks of {args.chunk} steps")
        park = np.array([0.5 * (lo + hi) for lo, hi in zip(s3.domain.lower, s3.domain.upper)])
        park[-1] = s3.domain.upper[-1]
        carries, chunks = {}, {}
        for n in args.slots:
            st = coupling.resize_three(state, n, park, s3.model.rho0)
            hint = neighbors.disordered(coupled.dense_block(n, cs_.iface, s3.domain, s3.model.d, case.max_fluid_height),
                                        s3.model.d, s3.domain)
            nb3 = s3.builder.allocate(st.three.position, active=st.three.active, sized_for=jnp.asarray(hint, s3.dtype))
            carries[n] = (st, nb2, nb3)
            t0 = time.perf_counter()
            chunks[n] = prog.compile(carries[n], step)
            jax.block_until_ready(chunks[n](carries[n], step)[0])  # its first run, outside the timing
            print(f"{n} slots: compiled and run once in {time.perf_counter() - t0:.1f} s", flush=True)
        per = {n: [] for n in args.slots}
        print("| round | " + " | ".join(f"{n} slots (ms/step)" for n in args.slots) + " |")
        print("|---|" + "---|" * len(args.slots))
        for r in range(args.rounds):
            for n in args.slots:
                t0 = time.perf_counter()
                end, report = chunks[n](carries[n], step)
                jax.block_until_ready((end, report))
                per[n].append((time.perf_counter() - t0) / args.chunk * 1e3)
            print(f"| {r} | " + " | ".join(f"{per[n][-1]:.2f}" for n in args.slots) + " |", flush=True)
    for n in args.slots:
        print(f"{n} slots: median {np.median(per[n]):.2f} ms/step, range {min(per[n]):.2f}-{max(per[n]):.2f}")
    if len(args.slots) >= 2:
        a, b = args.slots[:2]
        diffs = [(y - x) / (b - a) * 1e3 for x, y in zip(per[a], per[b])]
        empty = float(np.median(diffs))
        occupied = (np.median(per[a]) * 1e3 - empty * (a - live)) / live  # the rest, per slot in use
        print(f"an empty slot: median {empty:.2f} us per step (range {min(diffs):.2f}-{max(diffs):.2f}); "
              f"a slot in use: {occupied:.2f} us per step (the rest of {a} slots' step); load {os.getloadavg()}")


if __name__ == "__main__":
    main()
