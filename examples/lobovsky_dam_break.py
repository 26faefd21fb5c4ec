"""Run the Lobovsky et al. (2014) dam break and compare the gauge water levels with
the measurements shipped in data/lobovsky2014/.

    python examples/lobovsky_dam_break.py [--d 0.01] [--bvis 0.001] [--out lobovsky.nc]

Prints, per gauge, the RMS difference between the simulated depth and each measured
series over the measured time span, and writes the result Dataset.
"""
import argparse

import numpy as np

import jaxsph
from jaxsph import observations


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--d", type=float, default=0.01, help="particle size (m); H/d = 0.3/d")
    ap.add_argument("--bvis", type=float, default=None, help="wall eddy-viscosity coefficient (Eq. 9)")
    ap.add_argument("--out", default="lobovsky.nc")
    args = ap.parse_args()

    case = jaxsph.load_case("lobovsky2014").with_overrides(d=args.d, bvis=args.bvis)
    ds = jaxsph.run(case, progress=True)
    jaxsph.write_netcdf(ds, args.out)
    obs = observations.lobovsky2014()
    print(f"{'series':8s} {'gauge':5s} {'x (m)':>7s} {'RMS diff (mm)':>14s} {'peak meas/sim (mm)':>20s}")
    for k in range(obs.sizes["series"]):
        o = obs.isel(series=k)
        ok = np.isfinite(o.time.values) & (o.time.values <= float(ds.time[-1]))
        t, h = o.time.values[ok], o.water_level.values[ok]
        sim = np.interp(t, ds.time.values, ds.gauge_depth.sel(gauge=str(o.gauge.values)).values)
        rms = 1e3 * np.sqrt(np.mean((sim - h) ** 2))
        print(f"{str(o.series.values):8s} {str(o.gauge.values):5s} {float(o.gauge_x):7.3f} {rms:14.1f} "
              f"{1e3 * h.max():9.1f} / {1e3 * sim.max():.1f}")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
