"""The step's cost with one obstacle against none, at the same particle count, interleaved.

    python benchmarks/obstacle_cost.py --dim 3 --d 0.02 --rounds 12 --chunk 100
    python benchmarks/obstacle_cost.py --dim 2 --d 0.005 --rounds 12 --chunk 200

The same dam break (a column at the upstream end of a closed tank) with and without a box on
the tank floor downstream of it: the same particles, so the same count. Each round runs one
chunk of ``--chunk`` steps of each (with, without, with, without, ...), both from the start of
the flow, so that every round compares the same phase; a chunk whose neighbour list
overflows is redone after re-allocation, and the near-wall buffer grows between chunks as
the run's does (``setups.grown_wall_capacity``), both outside the timed chunks. Prints
ms/step of each and the per-round ratio, median and range (goal: <= 1.2).
"""
from __future__ import annotations

import argparse
import dataclasses
import os
import platform
import time

import numpy as np


def case(dim: int, d: float, obstacle: bool):
    import jaxsph

    y = {"y": [-0.3, 0.3]} if dim == 3 else {}
    raw = {"name": "obstacle-cost" + ("" if obstacle else "-none"), "dimensions": dim, "particles": {"d": d},
           "time": {"t_end": 2.0, "output_interval": 0.1},
           "domain": {"x": [0.0, 1.6], **y, "z": [0.0, 0.8],
                      "walls": ["x_lower", "x_upper", "z_lower"] + (["y_lower", "y_upper"] if dim == 3 else [])},
           "fluid": [{"x": [0.0, 0.6], **y, "z": [0.0, 0.3]}]}
    if obstacle:
        raw["obstacles"] = [{"name": "box", "x": [1.0, 1.16], **({"y": [-0.1, 0.1]} if dim == 3 else {}),
                             "z": [0.0, 0.16]}]
    return jaxsph.case_from_dict(raw)


class Runner:
    """One run advanced chunk by chunk (its own compiled chunk, re-allocations outside the timing)."""

    def __init__(self, c, chunk):
        import jaxsph
        from jaxsph import setups

        self.s = jaxsph.setup(c)
        self.chunk = chunk
        self.nbrs = setups.initial_neighbors(self.s.builder, self.s.initial.position, self.s.model.d,
                                                self.s.initial.active)
        self.state = self.s.initial
        self.model = self.s.model
        self.step = 0
        self._compile()
        self.state, self.nbrs = self._advance(start=True)[:2]

    def _compile(self):
        from jaxsph import stepping

        self.fn = stepping.make_advance(self.model, self.s.domain, self.s.builder, self.s.dt, self.chunk)

    def _advance(self, start=False):
        import jax

        out = self.fn(self.state, self.nbrs, self.s.params, self.step, start)
        jax.block_until_ready(out[0].position)
        return out

    def timed_chunk(self) -> float:
        """ms per step of the next chunk (redone after a re-allocation, untimed)."""
        from jaxsph import setups, walls

        while True:
            t0 = time.perf_counter()
            state, nbrs, f_step = self._advance()[:3]
            ms = 1e3 * (time.perf_counter() - t0) / self.chunk
            if not self.s.builder.overflowed(nbrs):
                break
            self.nbrs = self.s.builder.reallocate(self.nbrs)
            self._compile()
            self._advance()  # compile outside the timing
        if int(f_step) >= 0:
            raise RuntimeError(f"fault at step {int(f_step)}")
        self.state, self.nbrs, self.step = state, nbrs, self.step + self.chunk
        n = self.state.position.shape[0]
        h = self.model.h_over_d_max * self.model.d
        near = int(walls.near_wall_count(self.state.position, self.model.walls, h))
        cap = self.model.wall_capacity or n
        grown = setups.grown_wall_capacity(near, cap, n) or n
        if grown != cap:
            self.model = dataclasses.replace(self.model, wall_capacity=None if grown >= n else grown)
            self._compile()
        return ms


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dim", type=int, default=3, choices=(2, 3))
    ap.add_argument("--d", type=float, default=0.02)
    ap.add_argument("--rounds", type=int, default=12)
    ap.add_argument("--chunk", type=int, default=100)
    args = ap.parse_args()
    import jaxsph

    print(f"machine: {platform.node()} ({os.cpu_count()} cores), load {os.getloadavg()}; jaxsph {jaxsph.__version__}")
    runs = {"obstacle": Runner(case(args.dim, args.d, True), args.chunk),
            "none": Runner(case(args.dim, args.d, False), args.chunk)}
    n = int(np.sum(np.asarray(runs["none"].s.initial.active)))
    print(f"{args.dim}-D dam break, d = {args.d} m, {n} particles, dt = {runs['none'].s.dt:.3g} s, "
          f"chunks of {args.chunk} steps, {args.rounds} rounds")
    print("| round | steps | with obstacle (ms/step) | without (ms/step) | ratio |\n|---|---|---|---|---|")
    ratios = []
    for r in range(args.rounds):
        a = runs["obstacle"].timed_chunk()
        b = runs["none"].timed_chunk()
        ratios.append(a / b)
        print(f"| {r} | {runs['none'].step - args.chunk}-{runs['none'].step} | {a:.2f} | {b:.2f} | {a / b:.3f} |")
    print(f"ratio median {np.median(ratios):.3f}, range {min(ratios):.3f}-{max(ratios):.3f}; load {os.getloadavg()}")


if __name__ == "__main__":
    main()
