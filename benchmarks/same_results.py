"""Did a change keep the arithmetic? Run a fixed set of short cases with one checkout, again with
another, and compare every variable of their results exactly.

    python benchmarks/same_results.py run DIR         # from the checkout under test (PYTHONPATH)
    python benchmarks/same_results.py compare DIR_A DIR_B

The set: Ritter 2-D with snapshots; Lobovsky at d = 20 mm with capacity_multiplier = 1 (its
neighbour buffer re-allocates); straight-coupled (a 3-D buffer resize); straight-chain (the
return interface); the 1-D model of Ritter; hydrostatic 3-D; and the solids: the hump's
profiled bed (2-D, its blocks), the expansion's width step (coupled, 3-D blocks), the
obstacle in a 3-D dam break, the tapered 3-D flume.
"""
from __future__ import annotations

import copy
import glob
import os
import sys
import warnings


def run(out: str) -> None:
    from jaxsph import cases, coupled, saint_venant, simulate

    warnings.simplefilter("ignore")
    os.makedirs(out, exist_ok=True)
    case = lambda name, **kw: cases.load_case(name).with_overrides(**kw)

    def tight(c):
        raw = copy.deepcopy(c.raw)
        raw.setdefault("neighbors", {})["capacity_multiplier"] = 1.0
        return cases.case_from_dict(raw, path=c.path)

    jobs = {
        "ritter": lambda: simulate.run(case("ritter", t_end=0.3), snapshots=True),
        "lobovsky_tight": lambda: simulate.run(tight(case("lobovsky2014", d=0.02, t_end=0.4))),
        "coupled": lambda: coupled.run_coupled(case("straight-coupled", t_end=0.3)),
        "chain": lambda: coupled.run_coupled(case("straight-chain", t_end=0.3)),
        "oned": lambda: saint_venant.run(case("ritter", t_end=0.3)),
        "hydro3d": lambda: simulate.run(case("hydrostatic-3d", t_end=0.05)),
        "hump": lambda: simulate.run(case("cadam-hump", d=0.1, t_end=1.0), snapshots=True),
        "expansion": lambda: coupled.run_coupled(case("expansion-coupled", t_end=0.3)),
        "obstacle3d": lambda: simulate.run(case("dambreak-obstacle-3d", t_end=0.2)),
        "taper3d": lambda: simulate.run(case("flume-converging-diverging-3d", t_end=0.2)),
    }
    for name, job in jobs.items():
        ds = job()
        print(name, {k: ds.attrs.get(k) for k in ("n_steps", "neighbor_reallocations", "buffer_resizes_3d")},
              flush=True)
        ds.to_netcdf(os.path.join(out, f"{name}.nc"))


def compare(a: str, b: str) -> None:
    import numpy as np
    import xarray as xr

    timing = ("wall_time_s", "compile_time_s", "particle_steps_per_s", "cell_steps_per_s")
    for f in sorted(glob.glob(os.path.join(a, "*.nc"))):
        x, y = xr.open_dataset(f), xr.open_dataset(os.path.join(b, os.path.basename(f)))
        diff = []
        for v in [*x.data_vars, *x.coords]:
            if v not in y or x[v].shape != y[v].shape:
                diff.append((v, "missing or reshaped"))
            elif x[v].dtype.kind in "fiub" and not np.array_equal(x[v].values, y[v].values, equal_nan=True):
                diff.append((v, float(np.nanmax(np.abs(x[v].values.astype(float) - y[v].values.astype(float))))))
        attrs = [k for k in x.attrs if k not in timing and str(x.attrs[k]) != str(y.attrs.get(k))]
        print(os.path.basename(f), "identical" if not diff else diff, "attributes differing:", attrs,
              "new variables:", [v for v in y.data_vars if v not in x])


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "run":
        run(sys.argv[2])
    elif len(sys.argv) == 4 and sys.argv[1] == "compare":
        compare(sys.argv[2], sys.argv[3])
    else:
        sys.exit(__doc__)
