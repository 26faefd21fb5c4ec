"""Convergence in d of the 2-D width-averaged model's options (physics.side_walls), against
the 1-D model and the full 3-D model of the same case.

    python benchmarks/convergence.py straight          # straight channel: 2-D (width, slab) vs full 3-D, same bvis
    python benchmarks/convergence.py widening          # widening channel: 2-D (width in the dynamics) vs 1-D
    python benchmarks/convergence.py martin-moyce      # front at T = 2..5 for slab and off at a/d = 10, 20, 40
    python benchmarks/convergence.py lobovsky          # gauge RMSE and arrivals, width/slab/off at d = 20, 10, 5 mm
    python benchmarks/convergence.py lobovsky --phases # and each gauge's error per phase of the record

Each part prints a Markdown table; paste it into benchmarks/RESULTS.md with the command and the
machine. Martin & Moyce's tank width is not in the shared sources, so that case's "width" option
cannot be run without one (`--width` gives one, marked as an assumption in the table); Lobovsky's
case has the tank's 0.15 m (data/lobovsky2014/SOURCE.md).
"""
from __future__ import annotations

import argparse
import platform

import numpy as np


def _rmse(a, b):
    ok = np.isfinite(a) & np.isfinite(b)
    return float(np.sqrt(np.mean((a[ok] - b[ok]) ** 2)))


def straight(ds_list):
    """Straight 0.1 m channel (straight-coupled's geometry), dam break, bvis = 0.004: the 2-D
    model's axis depth against the full 3-D model's at every output, at each d."""
    import jaxsph

    print("| d (m) | side walls | axis depth RMSE vs 3-D (m) | in d | max (m) | front 2-D / 3-D (m) |")
    print("|---|---|---|---|---|---|")
    for d in ds_list:
        case = jaxsph.load_case("straight-coupled").with_overrides(d=d, t_end=0.6, bvis=0.004)
        three = jaxsph.run(case.with_overrides(dimensions=3))
        for mode in ("width", "slab"):
            two = jaxsph.run(case.with_overrides(side_walls=mode))
            a, b = two.depth.values, three.depth.values
            wet = (a > 0.5 * d) | (b > 0.5 * d)
            diff = np.where(wet, a - b, np.nan)
            r = _rmse(a[wet], b[wet])
            print(f"| {d} | {mode} | {r:.4f} | {r / d:.2f} | {np.nanmax(np.abs(diff)):.4f} | "
                  f"{float(two.front_x[-1]):.3f} / {float(three.front_x[-1]):.3f} |")


FINE_DX = 0.0005  # m: the 1-D reference at a resolution its front has converged at (to the printed mm)
FRONT_DEPTH = 0.005  # m: a front both models resolve at every d here: where the depth falls below 5 mm


def _front_at_depth(ds, depth):
    """(time,) downstream-most profile point at least ``depth`` deep (m)."""
    x = ds.x.values
    wet = ds.depth.values >= depth
    return np.where(wet.any(1), x[np.where(wet, np.arange(x.size), 0).max(1)], np.nan)


def widening(ds_list):
    """Dam break (0.15 m reservoir) into a channel widening from 0.2 to 0.6 m over x = 0.3-1.3 m
    (tests/test_width.py's case), to 1 s: gauge depths 0.1 and 0.3 m into the widening against
    the 1-D model with the same friction law, with and without b(x) in the dynamics; the fronts
    at each output (both models' outputs are at the same times, jaxsph.driver.schedule): the
    foremost particle against the 1-D front (the last cell deeper than 1e-3 H),
    both against the 1-D model at its own dx = d/2 and at FINE_DX, and the front of water
    FRONT_DEPTH deep in both, read from 301 profile points."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))
    import test_width
    from jaxsph import cases, saint_venant as sv, simulate

    mm = FRONT_DEPTH * 1e3
    print(f"| d (m) | model | max gauge depth error vs 1-D (m) | in d | front at 1 s: SPH / 1-D (dx = d/2) / "
          f"1-D (dx = {FINE_DX * 1e3:g} mm) (m) | max \\|front − 1-D front (fine)\\| for t ≥ 0.3 s (in d) | "
          f"{mm:g}-mm front at 1 s: SPH / 1-D fine (m) |")
    print("|---|---|---|---|---|---|---|")
    for d in ds_list:
        raw = test_width._taper(d, 1.0, reservoir=0.15).raw
        raw["output"]["profile_points"] = 301
        case = cases.case_from_dict(raw)
        one, fine = sv.run(case), sv.run(case, dx=FINE_DX)
        for label, kw in (("width in the dynamics", {}), ("former (friction only)", {"width_dynamics": False})):
            two = simulate.run(case, setup_=simulate.setup(case, **kw))
            t = two.time.values
            at = lambda ds, var: ds[var].sel(time=t, method="nearest", tolerance=1e-9).values  # the same times
            err = float(np.nanmax(np.abs(two.gauge_depth.values - at(one, "gauge_depth"))))
            late = t >= 0.3 - 1e-9
            gap = float(np.max(np.abs(two.front_x.values - at(fine, "front_x"))[late]))
            k = int(np.argmin(np.abs(t - 1.0)))
            deep2 = _front_at_depth(two, FRONT_DEPTH)[k]
            deep1 = np.interp(t[k], fine.time.values, _front_at_depth(fine, FRONT_DEPTH))
            print(f"| {d} | {label} | {err:.4f} | {err / d:.2f} | {float(two.front_x[k]):.3f} / "
                  f"{at(one, 'front_x')[k]:.3f} / {at(fine, 'front_x')[k]:.3f} | {gap / d:.1f} | "
                  f"{deep2:.3f} / {deep1:.3f} |", flush=True)


def martin_moyce(width):
    """Front Z = x/a at T = t sqrt(2g/a) = 2..5 against the measurement, a/d = 10, 20, 40."""
    import jaxsph
    from jaxsph import observations

    a = 0.05715
    obs = observations.martin_moyce1952()
    oT, oZ = obs.T.values, obs.Z.values
    modes = ["slab", "off"] + (["width"] if width else [])
    print("| a/d | side walls | Z at T = 2, 3, 4, 5 | max rel. error vs measured (2 <= T <= 5) |")
    print("|---|---|---|---|")
    for n in (10, 20, 40):
        for mode in modes:
            case = jaxsph.load_case("martin-moyce").with_overrides(d=a / n, t_end=0.3, side_walls=mode)
            if mode == "width":
                raw = case.raw
                raw["domain"]["width"] = width
                case = jaxsph.cases.case_from_dict(raw)
            ds = jaxsph.run(case)
            T = ds.time.values * np.sqrt(2 * 9.81 / a)
            Z = ds.front_x.values / a
            zs = np.interp([2, 3, 4, 5], T, Z)
            sel = (oT >= 2) & (oT <= 5)
            err = f"{np.max(np.abs(np.interp(oT[sel], T, Z) / oZ[sel] - 1)):.3f}"
            label = mode + (f" (b = {width} m, ASSUMED)" if mode == "width" else "")
            print(f"| {n} | {label} | {', '.join(f'{z:.2f}' for z in zs)} | {err} |", flush=True)


PHASES = (0.0, 0.8, 1.2, 1.5, 1.7, None)  # s: first wave, impact on the far wall, the wave back, the rest


def lobovsky_phases(ds, ref, H=0.3, edges=PHASES):
    """Per gauge and phase of the record (``edges``, s; None: the run's end): the model's mean
    error (bias) and RMSE against each measured series, and that series' mean, all in % of
    H; the model interpolated to the measured times. {gauge: [(bias, rmse, measured) per
    series] per phase}."""
    t = ds.time.values
    ends = [t[-1] if e is None else e for e in edges]
    out = {}
    for gauge in GAUGES:
        model = ds.gauge_depth.sel(gauge=gauge).values
        rows = []
        for lo, hi in zip(ends[:-1], ends[1:]):
            per = []
            for m in ref.gauges[gauge]:
                sel = (m.time >= lo) & (m.time < hi) & (m.time <= t[-1])
                e = np.interp(m.time[sel], t, model) - m.value[sel]
                per.append((100 * e.mean() / H, 100 * np.sqrt(np.mean(e ** 2)) / H, 100 * m.value[sel].mean() / H))
            rows.append(per)
        out[gauge] = rows
    return out


def print_phases(label, phases, edges=PHASES):
    names = [f"{lo}-{'end' if hi is None else hi} s" for lo, hi in zip(edges[:-1], edges[1:])]
    print(f"\n{label}: bias (RMSE) per measured series, % of H; measured means in brackets")
    print("| gauge | " + " | ".join(names) + " |")
    print("|---" * (len(names) + 1) + "|")
    for gauge, rows in phases.items():
        cells = [", ".join(f"{b:+.1f} ({r:.1f}) [{m:.0f}]" for b, r, m in per) for per in rows]
        print(f"| {gauge} | " + " | ".join(cells) + " |")


def lobovsky(ds_list, modes, phases=False):
    """Lobovsky H = 300 mm at the default coefficients: the validation's scores (RMSE in % of H
    over the whole record and the first wave, arrival at H2-H4) per side-wall option and d;
    with ``phases``, each run's error per phase of the record too (:func:`lobovsky_phases`)."""
    import time

    import jaxsph
    from jaxsph import references, validation

    case0 = jaxsph.load_case("lobovsky2014")
    ref = references.for_case(case0)
    print("| d (m) | side walls | RMSE H1 / H2 / H3 / H4 (% of H) | first wave (t <= 0.8 s) | arrival H2 / H3 / H4 (s) | run (s) |")
    print("|---|---|---|---|---|---|")
    by_phase = []
    for d in ds_list:
        for mode in modes:
            t0 = time.perf_counter()
            ds = jaxsph.run(case0.with_overrides(d=d, side_walls=mode))
            wall = time.perf_counter() - t0
            rows = validation.lobovsky_scores(ds, ref)
            whole = {r["location"]: r["error"] for r in rows if r["quantity"] == "water level RMSE"}
            first = {r["location"]: r["error"] for r in rows if "first wave" in r["quantity"]}
            arrival = {r["location"]: r["model"] for r in rows if r["quantity"] == "arrival time"}
            scatter = {r["location"]: r["reference"] for r in rows if r["quantity"] == "water level RMSE"}
            join = lambda v, keys, f: " / ".join(format(v[k], f) for k in keys)
            print(f"| {d} | {mode} | {join(whole, GAUGES, '.1f')} | {join(first, GAUGES, '.1f')} | "
                  f"{join(arrival, GAUGES[1:], '.3f')} | {wall:.0f} |", flush=True)
            if phases:
                by_phase.append((f"d = {d} m, {mode}", lobovsky_phases(ds, ref)))
    print(f"| measured scatter | | — / {join(scatter, GAUGES[1:], '.1f')} | | mean of the repetitions | |")
    for label, ph in by_phase:
        print_phases(label, ph)


GAUGES = ("H1", "H2", "H3", "H4")


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("part", choices=["straight", "widening", "martin-moyce", "lobovsky"])
    ap.add_argument("--d", type=float, nargs="+", help="particle sizes (m)")
    ap.add_argument("--modes", nargs="+", default=["width", "slab", "off"], help="lobovsky: side-wall options")
    ap.add_argument("--phases", action="store_true", help="lobovsky: each gauge's error per phase of the record")
    ap.add_argument("--width", type=float, help="martin-moyce: a tank width (m) to run 'width' with (an assumption)")
    args = ap.parse_args()
    print(f"machine: {platform.machine()}, {platform.processor() or 'cpu'}; command: convergence.py {args.part}")
    if args.part == "straight":
        straight(args.d or [0.04, 0.02, 0.01])
    elif args.part == "widening":
        widening(args.d or [0.02, 0.01, 0.005])
    elif args.part == "lobovsky":
        lobovsky(args.d or [0.02, 0.01, 0.005], args.modes, args.phases)
    else:
        martin_moyce(args.width)


if __name__ == "__main__":
    main()
