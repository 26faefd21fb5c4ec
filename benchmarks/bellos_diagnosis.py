"""Why the Bellos flume's SPH front is late: the 2-D front's convergence in d, the friction of
its thin tip (Eq. 9), its side walls, and the plan-form of the expansion (coupled and full
3-D runs), each against the digitised record and the 1-D model.

Each VARIANT is one run of the ``bellos1992`` case to ``--t-end`` (a model, a particle size,
coefficient or side-wall changes); each writes ``OUT/VARIANT.nc`` and a row of the summary
table (``OUT/summary.md``, appended):

    python benchmarks/bellos_diagnosis.py 2d:0.03 2d:0.015 2d:0.0075 --t-end 8 --out /tmp/bd
    python benchmarks/bellos_diagnosis.py 2d:0.015:bvis=0 2d:0.015:side_walls=off --t-end 8 --out /tmp/bd
    python benchmarks/bellos_diagnosis.py coupled:0.03 3d:0.03 1d 1d:manning=0 --t-end 8 --out /tmp/bd

VARIANT: ``MODEL[:D][:KEY=VALUE...]`` with MODEL one of 2d, 3d, coupled, 1d; KEY a key of the
case's ``[physics]`` table (``bvis``, ``avis``, ``side_walls`` ...) or, for 1d, of its ``[oned]``
table (``manning``, ``friction`` = sph-2d or sph-3d: Eq. 9's law at the variant's d and bvis);
``seed``/``jitter``: a lattice realisation (the calibration's members).

Columns: the time the depth at G5 and G6 first exceeds 5 mm (the measured bracket beside it),
the front's position (the furthest x on the axis where the depth exceeds 5 mm) at 1, 2, 3, 4 s, the depth
RMSE per gauge over the run's span (% of H = 0.15 m), particles, the run's wall time (set-up, compilation
and stepping; "-" in a ``--rescore`` table).
"""
from __future__ import annotations

import argparse
import os
import platform
import time
from pathlib import Path

import jax
import numpy as np
import xarray as xr

import jaxsph
from jaxsph import references, validation

LEVEL = validation.BELLOS_ARRIVAL_M


def parse(variant: str):
    parts = variant.split(":")
    model, d, settings = parts[0], None, {}
    for p in parts[1:]:
        if "=" in p:
            k, v = p.split("=", 1)
            try:
                settings[k] = float(v)
            except ValueError:
                settings[k] = v
        else:
            d = float(p)
    if model not in ("2d", "3d", "coupled", "1d"):
        raise SystemExit(f"variant {variant!r}: model {model!r} is not one of 2d, 3d, coupled, 1d")
    return model, d, settings


def run(variant: str, t_end: float):
    model, d, settings = parse(variant)
    case = jaxsph.load_case("bellos1992")
    if model == "1d":
        oned = {k: settings.pop(k) for k in ("manning", "friction", "dx") if k in settings}
        if oned.get("friction", "manning") != "manning":
            oned.setdefault("manning", 0.0)
        case = case.with_settings([f"oned.{k}={v!r}" if isinstance(v, str) else f"oned.{k}={v}"
                                   for k, v in oned.items()])
        case = case.with_overrides(d=d, t_end=t_end, **settings)
        t0 = time.perf_counter()
        ds = jaxsph.saint_venant.run(case)
        return case, ds, time.perf_counter() - t0
    lattice = {k: settings.pop(k) for k in ("jitter", "seed") if k in settings}
    case = case.with_overrides(d=d, t_end=t_end, dimensions=3 if model == "3d" else None, **settings)
    if lattice:
        case = case.with_lattice(jitter=float(lattice.get("jitter", 0.05)), seed=int(lattice.get("seed", 0)))
    t0 = time.perf_counter()
    if model == "coupled":
        ds = jaxsph.coupled.run_coupled(case, progress=True)
    else:
        ds = jaxsph.simulate.run(case, progress=True)
    return case, ds, time.perf_counter() - t0


def arrival(t, h):
    wet = np.flatnonzero(h > LEVEL)
    if wet.size == 0:
        return float("nan")
    k = wet[0]
    return float(t[0]) if k == 0 else float(np.interp(LEVEL, h[k - 1:k + 1], t[k - 1:k + 1]))


def file_name(variant):
    return variant.replace(":", "_").replace("=", "-") + ".nc"


def front(x, h):
    """The furthest x on the axis where the depth exceeds the arrival level (m)."""
    wet = np.flatnonzero(h > LEVEL)
    return float("nan") if wet.size == 0 else float(x[wet[-1]])


def row(variant, case, ds, wall):
    ref = references.for_case(case)
    t = ds.time.values
    cells = [variant]
    for g in ("G5", "G6"):
        cells.append(f"{arrival(t, ds.gauge_depth.sel(gauge=g).values):.2f}")
    x = ds.x.values
    for when in (1.0, 2.0, 3.0, 4.0):
        cells.append(f"{front(x, ds.depth.interp(time=when).values):.2f}" if when <= t[-1] else "-")
    rows = validation.bellos_scores(ds, ref)
    for g in ("G1", "G2", "G3", "G4", "G5", "G6"):
        [r] = [r for r in rows if r["quantity"] == "depth RMSE" and r["location"] == g]
        cells.append(f"{r['error']:.1f}")
    n = next((ds.attrs[k] for k in ("n_particles", "particles", "cells") if k in ds.attrs), "-")
    cells += [str(n), f"{wall:.0f}" if np.isfinite(wall) else "-"]
    return "| " + " | ".join(cells) + " |"


def record(summary, line):
    """Print a row and append it to the summary table."""
    print(line, flush=True)
    with open(summary, "a") as f:
        f.write(line + "\n")


HEADER = ("| variant | G5 arrival (s) | G6 arrival (s) | front x at 1 s | 2 s | 3 s | 4 s "
          "| RMSE G1 | G2 | G3 | G4 | G5 | G6 (% of H) | particles | run (s) |\n"
          "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("variants", nargs="+")
    ap.add_argument("--t-end", type=float, default=8.0)
    ap.add_argument("--out", required=True)
    ap.add_argument("--rescore", action="store_true",
                    help="print the rows of variants already run (OUT/VARIANT.nc), running nothing")
    a = ap.parse_args()
    if a.rescore:
        print(HEADER)
        for v in a.variants:
            ds = xr.open_dataset(Path(a.out) / file_name(v))  # the reference needs the gauges and H only
            print(row(v, jaxsph.load_case("bellos1992"), ds, float("nan")))
        return
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    summary = out / "summary.md"
    if not summary.exists():
        summary.write_text(f"machine {platform.node()} ({os.cpu_count()} cores), jax {jax.__version__}, "
                           f"jaxsph {jaxsph.__version__}, "
                           f"t_end {a.t_end} s; measured arrivals (depth > 5 mm) between the digitised points: "
                           "G5 0.00-1.69 s, G6 2.73-4.38 s\n\n" + HEADER + "\n")
    for v in a.variants:
        try:
            case, ds, wall = run(v, a.t_end)
        except jaxsph.SimulationError as err:  # a blow-up is a result of the variant: its row says so
            record(summary, f"| {v} | stopped: {str(err).splitlines()[0][:160]} |")
            continue
        jaxsph.io.write_netcdf(ds, out / file_name(v))
        record(summary, row(v, case, ds, wall))


if __name__ == "__main__":
    main()
