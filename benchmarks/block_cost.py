"""The 3-D step of a channel with width steps, the blocks' terms evaluated only for the
particles within reach of a block against for every particle near a wall, interleaved.

    python benchmarks/block_cost.py step-pool --d 0.01 --rounds 8 --chunk 50
    python benchmarks/block_cost.py rajar-case1 --d 0.078 --rounds 8 --chunk 50
    python benchmarks/block_cost.py rajar-case1 --d 0.078 --coupled --t-end 45 --rounds 2

"step-pool": water at rest, 0.06 m deep, in a channel widening from 0.1 to 0.3 m at x = 0.2 m
with a 1 m long wide reach (most of the water away from the steps, as below an expansion
late in a dam break); otherwise a built-in case or a TOML file, run in 3-D.
The same case and particles, two compiled steps: the model as set up (the blocks' ``capacity``
from :func:`jaxsph.wall_blocks.capacity`) and the same with ``capacity = None``. Each
round runs one chunk of each (compacted, full, compacted, full, ...) from the same state
(the full run's), so that every round compares the same phase of the flow; re-allocations
and near-wall buffer growth happen outside the timed chunks (``obstacle_cost.Runner``).
Prints ms/step of each and the per-round ratio, median and range, and the positions'
largest difference after the first chunk (round-off: the same arithmetic, fused apart).

``--coupled``: whole coupled runs to ``--t-end`` instead, one fresh process each, the two
variants alternating (compacted, full, compacted, ...); prints each run's stepping time
(``wall_time_s``) and the medians' ratio. The coupled 3-D set's blocks are where a reach
wider than the blocks' steps holds most of its water.
"""
from __future__ import annotations

import argparse
import copy
import dataclasses
import os
import platform
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))


def load(name: str, d: float):
    import jaxsph

    if name == "step-pool":
        return jaxsph.case_from_dict({
            "name": "step-pool", "description": "water at rest across a sudden expansion (benchmarks/block_cost.py)",
            "dimensions": 3, "particles": {"d": d}, "time": {"t_end": 1.0, "output_interval": 0.05},
            "channel": {"width": [[-0.1, 0.1], [0.2, 0.1], [0.2, 0.3], [1.2, 0.3]], "x_gate": 0.0,
                        "reservoir_depth": 0.06, "tailwater_depth": 0.06}})
    return jaxsph.load_case(name).with_overrides(d=d, dimensions=3)


def coupled_run(case_name: str, d: float, t_end: float, full: bool):
    """One coupled run in this process; ``full``: the blocks evaluated for every particle."""
    import jaxsph
    from jaxsph import coupled, wall_blocks

    if full:
        wall_blocks.capacity = lambda *a, **k: 1 << 30  # never fewer slots than the set: no compaction
    case = jaxsph.load_case(case_name).with_overrides(d=d, t_end=t_end)
    ds = coupled.run_coupled(case)
    print(f"RESULT {ds.attrs['wall_time_s']:.2f} {int(ds.attrs['n_steps'])} {int(ds.particles_3d[-1])} "
          f"{float(ds.depth.values[-1].max()):.6f}", flush=True)


def coupled_rounds(args):
    from alternating import alternating_runs

    times = {"within reach": [], "all near walls": []}
    print("| round | variant | stepping (s) | steps | 3-D particles at the end | largest axis depth at the end (m) |")
    print("|---|---|---|---|---|---|")
    base = [sys.executable, __file__, args.case, "--d", str(args.d), "--t-end", str(args.t_end), "--one"]
    for r, label, (wall, steps, n3, depth) in alternating_runs(
            args.rounds, {"within reach": base, "all near walls": base + ["--full"]}):
        times[label].append(float(wall))
        print(f"| {r} | {label} | {float(wall):.1f} | {steps} | {n3} | {depth} |", flush=True)
    a, b = (np.median(v) for v in times.values())
    print(f"stepping median {a:.1f} s (within reach) / {b:.1f} s (all near walls): ratio {a / b:.3f}; "
          f"load {os.getloadavg()}")


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("case", nargs="?", default="step-pool")
    ap.add_argument("--d", type=float, default=0.01)
    ap.add_argument("--rounds", type=int, default=8)
    ap.add_argument("--chunk", type=int, default=50)
    ap.add_argument("--coupled", action="store_true", help="whole coupled runs in alternating processes")
    ap.add_argument("--t-end", type=float, default=45.0, help="--coupled: the runs' end (s)")
    ap.add_argument("--one", action="store_true", help=argparse.SUPPRESS)  # one coupled run (a child process)
    ap.add_argument("--full", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.one:
        return coupled_run(args.case, args.d, args.t_end, args.full)
    import jaxsph
    from jaxsph import wall_blocks
    from obstacle_cost import Runner

    print(f"machine: {platform.node()} ({os.cpu_count()} cores), load {os.getloadavg()}; jaxsph {jaxsph.__version__}")
    if args.coupled:
        return coupled_rounds(args)
    case = load(args.case, args.d)
    compact = Runner(case, args.chunk)
    full = copy.copy(compact)  # the same set-up and neighbour builder; its own model and step
    unsized = tuple(dataclasses.replace(s, capacity=None) for s in full.model.walls.solids)
    full.model = dataclasses.replace(full.model, walls=full.model.walls._replace(solids=unsized))
    full._compile()
    full._advance()  # its compilation, outside the timing (the result is not kept)
    n = int(np.sum(np.asarray(full.s.initial.active)))
    blocks = compact.model.walls.members(wall_blocks.Blocks)
    print(f"{args.case}, 3-D, d = {args.d} m: {n} particles, {len(blocks.blocks)} blocks, block buffer "
          f"{blocks.capacity} slots, dt = {full.s.dt:.3g} s, chunks of {args.chunk} steps")
    print("| round | steps | blocks within reach (ms/step) | blocks for all near walls (ms/step) | ratio |\n|---|---|---|---|---|")
    ratios = []
    for r in range(args.rounds):
        compact.state, compact.nbrs, compact.step = full.state, full.nbrs, full.step  # the same phase
        a = compact.timed_chunk()
        b = full.timed_chunk()
        if r == 0:
            diff = float(np.max(np.abs(np.asarray(compact.state.position) - np.asarray(full.state.position))))
        ratios.append(a / b)
        print(f"| {r} | {full.step - args.chunk}-{full.step} | {a:.2f} | {b:.2f} | {a / b:.3f} |", flush=True)
    print(f"ratio median {np.median(ratios):.3f}, range {min(ratios):.3f}-{max(ratios):.3f}; "
          f"positions after the first chunk differ by {diff:.2e} m at most; load {os.getloadavg()}")


if __name__ == "__main__":
    main()
