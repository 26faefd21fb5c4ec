"""float32 (default) against float64 on the core's validation cases, side by side: each figure the
tests judge, in both precisions, with the test's bound (issue 4, goal 4).

    python benchmarks/precision.py            # ritter (H/d = 20), stoker (member 1), hydrostatic 2-D

The metrics are the tests' own (tests/test_dambreak.py, tests/helpers.py); the float32/float64
difference of the depth profiles is reported too. Paste the table into benchmarks/RESULTS.md.
"""
from __future__ import annotations

import math
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))


def _case(name, precision, **raw_particles):
    import jaxsph

    base = jaxsph.load_case(name)
    raw = base.raw
    raw.setdefault("time", {})["precision"] = precision
    raw.setdefault("particles", {}).update(raw_particles)
    return jaxsph.cases.case_from_dict(raw, path=base.path)


def main():
    import jax

    jax.config.update("jax_enable_x64", True)  # float64 runs; float32 cases still run in float32
    import jaxsph
    from helpers import layer_mean_pressure_error, ritter_metrics, stoker_metrics

    print(f"# {platform.node()} {platform.machine()}, {os.cpu_count()} cpus, jax {jax.__version__}, "
          f"{time.strftime('%Y-%m-%d %H:%M')}", flush=True)
    rows, profiles = [], {}
    for prec in ("float32", "float64"):
        case = _case("ritter", prec, d=0.005)
        ds = jaxsph.run(case, progress=False)
        rmse, front = ritter_metrics(case, ds)
        rows += [("ritter H/d 20", "depth RMSE / H", prec, rmse, "< 0.08"),
                 ("ritter H/d 20", "front / (2 sqrt(gH) t)", prec, front, ">= 0.8")]
        profiles[("ritter", prec)] = (ds.depth.values, case.fluid[0]["z"][1])
        case = _case("stoker", prec, seed=1, jitter=0.05)
        ds = jaxsph.run(case, progress=False)
        plateau, speed = stoker_metrics(case, ds)
        rows += [("stoker member 1", "plateau / h_m", prec, plateau, "1 +- 0.05 (3-member mean)"),
                 ("stoker member 1", "bore speed / s", prec, speed, "1 +- 0.05 (3-member mean)")]
        profiles[("stoker", prec)] = (ds.depth.values, case.fluid[0]["z"][1])
        case = _case("hydrostatic", prec)
        ds = jaxsph.run(case, progress=False, snapshots=True)
        H = case.fluid[0]["z"][1]
        v_rms = float(np.sqrt(2.0 * ds.kinetic_energy.values.max() / float(ds.total_mass[0])))
        rows += [("hydrostatic 2-D", "layer pressure error", prec,
                  layer_mean_pressure_error(ds, case, n_last=5), "< 0.03"),
                 ("hydrostatic 2-D", "v_rms / sqrt(gH)", prec, v_rms / math.sqrt(9.81 * H), "< 0.05")]
    print("| case | figure | precision | value | test bound |")
    print("|---|---|---|---|---|")
    for r in rows:
        print(f"| {r[0]} | {r[1]} | {r[2]} | {r[3]:.4g} | {r[4]} |")
    for name in ("ritter", "stoker"):
        (a, H), (b, _) = profiles[(name, "float32")], profiles[(name, "float64")]
        print(f"{name}: max |depth_f32 - depth_f64| / H over all outputs {np.max(np.abs(a - b)) / H:.3g}, "
              f"at the last output {np.max(np.abs(a[-1] - b[-1])) / H:.3g}")


if __name__ == "__main__":
    main()
