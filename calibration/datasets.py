"""The shipped measurements as :class:`Observations` in the documented long format.

``data/lobovsky2014/depth_observations.csv`` and
``data/martin_moyce1952/front_observations.csv`` are derived, by
:func:`write_derived_files`, from the files copied from ../shared/data (their
SOURCE.md says where those come from); nothing is added or smoothed.
"""
from __future__ import annotations

import numpy as np

from jaxsph import data_dir, observations as raw_obs

from .observations import Observations, load_csv, write_csv

LOBOVSKY_FILE = "lobovsky2014/depth_observations.csv"
MARTIN_MOYCE_FILE = "martin_moyce1952/front_observations.csv"


def _lobovsky_from_source() -> Observations:
    ds = raw_obs.lobovsky2014()
    t, x, h = [], [], []
    for k in range(ds.sizes["series"]):
        s = ds.isel(series=k)
        ok = np.isfinite(s.time.values)
        t.append(s.time.values[ok])
        h.append(s.water_level.values[ok])
        x.append(np.full(ok.sum(), float(s.gauge_x)))
    t, x, h = (np.concatenate(a) for a in (t, x, h))
    return Observations("depth", t, x, np.full(t.size, np.nan), h, np.full(t.size, np.nan),
                        source="Lobovsky et al. (2014), data/lobovsky2014/water_levels_H300.csv")


def _martin_moyce_from_source() -> Observations:
    ds = raw_obs.martin_moyce1952()
    n = ds.sizes["time"]
    return Observations("front", ds.time.values, np.full(n, np.nan), np.full(n, np.nan), ds.front_x.values,
                        np.full(n, np.nan), source="Martin & Moyce (1952) via PySPH, data/martin_moyce1952/")


def write_derived_files() -> None:
    write_csv(_lobovsky_from_source(), data_dir() / LOBOVSKY_FILE)
    write_csv(_martin_moyce_from_source(), data_dir() / MARTIN_MOYCE_FILE)


BELLOS_FITTED = ("G1", "G2", "G3", "G4", "G5")
"""The Bellos gauges a calibration fits; G6 is the one it is judged on (the gauge further
downstream is kept outside the project)."""


def bellos1992_depths(gauges=BELLOS_FITTED) -> Observations:
    """Depths at the named gauges of the Bellos flume (default G1-G5), depth format, at the
    ``bellos1992`` case's gauge positions on the axis: the digitised points at t >= 0 only
    (the source's hand-added zero depths and its digitising artefacts before the gate opens
    are not measurements to fit)."""
    import jaxsph

    ds = raw_obs.bellos1992()
    known = [str(g) for g in ds.gauge.values]
    bad = [g for g in gauges if g not in known]
    if bad:
        raise ValueError(f"gauges {bad}: accepted {known}")
    at = dict(zip(*jaxsph.gauge_positions(jaxsph.load_case("bellos1992"))))
    t, x, h = [], [], []
    for k, g in enumerate(known):
        if g not in gauges:
            continue
        s = ds.isel(series=k)
        ok = np.isfinite(s.time.values) & (s.time.values >= 0) & (s.inserted.values == 0)
        t.append(s.time.values[ok])
        h.append(s.depth.values[ok])
        x.append(np.full(ok.sum(), float(at[g][0])))
    t, x, h = (np.concatenate(a) for a in (t, x, h))
    return Observations("depth", t, x, np.full(t.size, np.nan), h, np.full(t.size, np.nan),
                        source=f"Bellos et al. (1992), digitised, gauges {', '.join(gauges)}: "
                               "data/bellos1992/hydrographs.csv")


def lobovsky2014_depths() -> Observations:
    """Water levels at gauges H1-H4 (all 7 measured series, 300 Hz), depth format."""
    return load_csv(data_dir() / LOBOVSKY_FILE)


def martin_moyce_front() -> Observations:
    """Surge-front positions, a = 2.25 in column (series pysph_mm_data_2), front format."""
    return load_csv(data_dir() / MARTIN_MOYCE_FILE)
