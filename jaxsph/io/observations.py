"""Measured data shipped in ``data/`` as xarray objects with units and provenance.

Every loader reads a file copied from ``../shared/data`` together with its SOURCE.md;
nothing here is synthetic. Non-dimensional measurements are returned both in their
published scaling and in SI units for the geometry the case files use.
"""
from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np
import xarray as xr

from .cases import data_dir

G = 9.81


class DataFileError(ValueError):
    """A measurement file is missing, malformed or has unexpected columns."""


def _read_csv(path: Path, required: list[str]) -> list[dict]:
    if not path.exists():
        raise DataFileError(f"{path}: measurement file not found (data/ folder: {data_dir()})")
    with path.open(newline="") as f:
        reader = csv.DictReader(f)
        missing = [c for c in required if c not in (reader.fieldnames or [])]
        if missing:
            raise DataFileError(f"{path}: missing column(s) {missing}; found {reader.fieldnames}")
        rows = list(reader)
    if not rows:
        raise DataFileError(f"{path}: no data rows")
    return rows


def _float(path, row_no, column, text):
    try:
        v = float(text)
    except ValueError:
        raise DataFileError(f"{path}, row {row_no}: column '{column}' is not a number: {text!r}") from None
    if not math.isfinite(v):
        raise DataFileError(f"{path}, row {row_no}: column '{column}' is not finite: {text!r}")
    return v


def _source(folder: Path) -> str:
    src = folder / "SOURCE.md"
    return src.read_text() if src.exists() else ""


def lobovsky2014(H: float = 0.3) -> xr.Dataset:
    """Lobovsky et al. (2014) water levels, H = 300 mm (data/lobovsky2014).

    Returns a Dataset with dims (series, sample): ``water_level`` (m), ``time`` (s),
    ``gauge`` name and ``gauge_x`` (m from the upstream wall) per series. Gauge H1
    has one series, H2-H4 two (repeated experiments); the samples are 300 Hz.
    """
    path = data_dir() / "lobovsky2014" / "water_levels_H300.csv"
    cols = ["gauge", "source_file_series", "x_from_upstream_wall_m", "t_sqrt_g_over_H", "h_over_H"]
    rows = _read_csv(path, cols)
    series: dict[str, dict] = {}
    for k, r in enumerate(rows, start=2):
        s = series.setdefault(r["source_file_series"], {"gauge": r["gauge"], "x": r["x_from_upstream_wall_m"],
                                                       "t": [], "h": []})
        s["t"].append(_float(path, k, "t_sqrt_g_over_H", r["t_sqrt_g_over_H"]))
        s["h"].append(_float(path, k, "h_over_H", r["h_over_H"]))
    names = sorted(series)
    n = max(len(series[s]["t"]) for s in names)
    t = np.full((len(names), n), np.nan)
    h = np.full((len(names), n), np.nan)
    for i, s in enumerate(names):
        t[i, : len(series[s]["t"])] = series[s]["t"]
        h[i, : len(series[s]["h"])] = series[s]["h"]
    scale_t = math.sqrt(H / G)
    return xr.Dataset(
        {
            "water_level": (("series", "sample"), h * H, {"units": "m", "long_name": "measured water level"}),
            "time": (("series", "sample"), t * scale_t,
                     {"units": "s", "long_name": "time after the gate is lifted"}),
        },
        coords={
            "series": ("series", np.asarray(names, dtype=object), {"long_name": "source file series"}),
            "gauge": ("series", np.asarray([series[s]["gauge"] for s in names], dtype=object),
                      {"long_name": "gauge name"}),
            "gauge_x": ("series", np.asarray([float(series[s]["x"]) for s in names]),
                        {"units": "m", "long_name": "gauge distance from the upstream wall"}),
        },
        attrs={"title": "Lobovsky et al. (2014) dam break, water levels, H = 300 mm",
               "H_m": H, "source_file": str(path.relative_to(data_dir())), "provenance": _source(path.parent)},
    )


def _padded(series: dict, names: list, keys: tuple) -> list:
    """One (gauges, samples) array per key of ``series[name][key]`` lists, NaN-padded to the longest."""
    n = max(len(series[g][keys[0]]) for g in names)
    out = [np.full((len(names), n), np.nan) for _ in keys]
    for i, g in enumerate(names):
        for a, key in zip(out, keys):
            a[i, :len(series[g][key])] = series[g][key]
    return out


def bellos1992() -> xr.Dataset:
    """Bellos, Soulis & Sakkas (1992) depth hydrographs at gauges 1-6 on the flume's axis
    (data/bellos1992, digitised from the paper by Martin & Gorelick 2005).

    Returns a Dataset with dims (series, sample), one series per gauge: ``depth`` (m) and
    ``time`` (s, after the gate is removed), NaN-padded; ``gauge`` ("G1" ... "G6"), ``gauge_x``
    (m from the gate, positive downstream) and ``inserted`` (1 where the source's point is a
    hand-added zero depth before the wave arrives, not a digitised one).
    """
    path = data_dir() / "bellos1992" / "hydrographs.csv"
    rows = _read_csv(path, ["gauge", "x_rel_gate_m", "t_s", "h_m", "origin"])
    series: dict[str, dict] = {}
    for k, r in enumerate(rows, start=2):
        s = series.setdefault(f"G{r['gauge'].strip()}", {"x": _float(path, k, "x_rel_gate_m", r["x_rel_gate_m"]),
                                                           "t": [], "h": [], "inserted": []})
        s["t"].append(_float(path, k, "t_s", r["t_s"]))
        s["h"].append(_float(path, k, "h_m", r["h_m"]))
        if r["origin"] not in ("digitised", "inserted_zero_depth"):
            raise DataFileError(f"{path}, row {k}: origin {r['origin']!r}: accepted digitised, inserted_zero_depth")
        s["inserted"].append(r["origin"] == "inserted_zero_depth")
    names = sorted(series, key=lambda g: int(g[1:]))
    t, h, ins = _padded(series, names, ("t", "h", "inserted"))
    return xr.Dataset(
        {"depth": (("series", "sample"), h, {"units": "m", "long_name": "measured water depth on the axis"}),
         "time": (("series", "sample"), t, {"units": "s", "long_name": "time after the gate is removed"}),
         "inserted": (("series", "sample"), ins, {"long_name": "1: a zero depth added by hand in the source, "
                                                                "before the wave arrives; 0: digitised"})},
        coords={"series": ("series", np.arange(len(names))),
                "gauge": ("series", np.asarray(names, dtype=object), {"long_name": "gauge name"}),
                "gauge_x": ("series", np.asarray([series[g]["x"] for g in names]),
                            {"units": "m", "long_name": "gauge position from the gate, positive downstream"})},
        attrs={"title": "Bellos, Soulis & Sakkas (1992) dam break in a converging-diverging flume, dry bed",
               "source_file": str(path.relative_to(data_dir())), "provenance": _source(path.parent)},
    )


def cadam_hump() -> xr.Dataset:
    """The dam break over a triangular hump (EU-CADAM; data/cadam_triangular_hump, points
    digitised from a published figure, distributed with Ersing et al.'s MIT-licensed code):
    depth hydrographs at G4, G10, G13, G20 (4, 10, 13, 20 m below the dam).

    Returns a Dataset with dims (series, sample), one series per gauge: ``depth`` (m) and
    ``time`` (s), NaN-padded, the points in the source's order (its times are not monotonic
    along the steep fronts); ``gauge`` and ``gauge_x`` (m from the channel's upstream wall).
    """
    path = data_dir() / "cadam_triangular_hump" / "depth_timeseries.csv"
    rows = _read_csv(path, ["gauge", "x_from_upstream_wall_m", "x_from_dam_m", "source_row", "t_s", "h_m"])
    series: dict[str, dict] = {}
    for k, r in enumerate(rows, start=2):
        s = series.setdefault(r["gauge"].strip(), {"x": _float(path, k, "x_from_upstream_wall_m",
                                                              r["x_from_upstream_wall_m"]), "t": [], "h": []})
        s["t"].append(_float(path, k, "t_s", r["t_s"]))
        s["h"].append(_float(path, k, "h_m", r["h_m"]))
    names = sorted(series, key=lambda g: int(g[1:]))
    t, h = _padded(series, names, ("t", "h"))
    return xr.Dataset(
        {"depth": (("series", "sample"), h, {"units": "m", "long_name": "measured water depth"}),
         "time": (("series", "sample"), t, {"units": "s", "long_name": "time after the dam is removed"})},
        coords={"series": ("series", np.arange(len(names))),
                "gauge": ("series", np.asarray(names, dtype=object), {"long_name": "gauge name"}),
                "gauge_x": ("series", np.asarray([series[g]["x"] for g in names]),
                            {"units": "m", "long_name": "gauge position from the channel's upstream wall"})},
        attrs={"title": "Dam break over a triangular bottom hump (EU-CADAM), digitised depth hydrographs",
               "source_file": str(path.relative_to(data_dir())), "provenance": _source(path.parent)},
    )


def martin_moyce1952(series: str = "pysph_mm_data_2", a: float = 0.05715) -> xr.Dataset:
    """Martin & Moyce (1952) surge-front position of a column of width a, height 2a.

    Returns ``front_x`` (m from the back wall) against ``time`` (s) for column width
    ``a`` (m; the default 2.25 in matches series ``pysph_mm_data_2``), and the
    published scaled values ``T`` = t sqrt(2g/a) and ``Z`` = z/a.
    """
    path = data_dir() / "martin_moyce1952" / "surge_front_pysph.csv"
    rows = _read_csv(path, ["series", "n_squared", "a_inch", "T_eq_t_sqrt_2g_over_a", "Z_eq_z_over_a"])
    known = sorted({r["series"] for r in rows})
    if series not in known:
        raise DataFileError(f"series = {series!r}: accepted values are {known}")
    sel = [(k, r) for k, r in enumerate(rows, start=2) if r["series"] == series]
    T = np.array([_float(path, k, "T_eq_t_sqrt_2g_over_a", r["T_eq_t_sqrt_2g_over_a"]) for k, r in sel])
    Z = np.array([_float(path, k, "Z_eq_z_over_a", r["Z_eq_z_over_a"]) for k, r in sel])
    t = T * math.sqrt(a / (2 * G))
    return xr.Dataset(
        {"front_x": ("time", Z * a, {"units": "m", "long_name": "surge-front distance from the back wall"}),
         "T": ("time", T, {"units": "1", "long_name": "t sqrt(2 g / a)"}),
         "Z": ("time", Z, {"units": "1", "long_name": "front distance / a"})},
        coords={"time": ("time", t, {"units": "s", "long_name": "time after release"})},
        attrs={"title": f"Martin & Moyce (1952) surge front, {series}", "a_m": a,
               "a_inch": float(sel[0][1]["a_inch"]), "n_squared": float(sel[0][1]["n_squared"]),
               "source_file": str(path.relative_to(data_dir())), "provenance": _source(path.parent)},
    )
