"""Validation: the shipped measured and analytic cases run at the default coefficients,
scored against their references (``jaxsph validate``).

Cases and scores:

- ``lobovsky2014``: per-gauge RMSE of the water level against each measured series
  (% of H, the whole record and the first wave, unfiltered), next to the measurement's own
  scatter (the RMSE between the repeated series of H2-H4); arrival times of the front at H2-H4 (the first
  time the level exceeds ARRIVAL_FRACTION of H).
- ``bellos1992``: per-gauge depth RMSE (% of H at the gate) against the digitised hydrographs of
  G1-G6, and the front's arrival at the gauges that start dry, scored against the bracket of
  digitised points it falls between (:func:`bellos_scores`).
- ``cadam-hump``: the dam break over a triangular hump (its bed a profile) in the 2-D SPH model and,
  as ``cadam-hump-1d``, in the 1-D model (cells of d / 2): per-gauge depth RMSE (% of the 0.75 m
  reservoir) against the digitised hydrographs of G4-G20, and the front's arrival at G4 and G10
  scored as Bellos's (:func:`gauge_scores`).
- ``martin-moyce``: the surge front Z = z/a against Martin & Moyce's points: the largest
  relative error for 2 <= T <= 5 and the RMS relative error over all points.
- ``ritter``: the depth RMSE (% of H) within the rarefaction and the front position over
  Ritter's 2 c0 t, at t sqrt(g/H) = 6 (the SPH front lags the ideal one).
- ``stoker``: the plateau depth over Stoker's h_m and the bore speed over Stoker's s.

The report is a Dataset with one row per score (``case``, ``quantity``, ``location``,
``model``, ``reference``, ``error`` and their ``units``, the run's ``d_m`` and
``wall_time_s``), written as netCDF and Markdown, with one PNG per case.
"""
from __future__ import annotations

import dataclasses
import math
import time as _time
from pathlib import Path

import numpy as np
import xarray as xr

from ..physics import analytic
from . import cases as cases_mod, files as io, references

G = 9.81
ARRIVAL_FRACTION = 0.05  # the front has arrived at a gauge when its level exceeds 5 % of H
FIRST_WAVE_S = 0.8  # Lobovsky: before the wave reflected from the far wall returns to H4 (~1 s)


@dataclasses.dataclass(frozen=True)
class Run:
    """One validation run: the built-in case, its particle size (m) per level, and the model
    (None: the case's own, :attr:`jaxsph.cases.Case.model`; another one names the run
    ``<case>-<model>``)."""

    case: str
    d_full: float
    d_quick: float
    model: str | None = None

    @property
    def name(self) -> str:
        """The run's name in the report and its figure's file name."""
        return self.case if self.model is None else f"{self.case}-{self.model}"


BELLOS_ARRIVAL_M = 0.005  # Bellos: the front has arrived at a gauge when its depth exceeds 5 mm

CASES = (
    Run("lobovsky2014", d_full=0.005, d_quick=0.02),      # H/d = 60, 15
    Run("bellos1992", d_full=0.015, d_quick=0.03),        # H/d = 10, 5 at the gate
    Run("martin-moyce", d_full=0.05715 / 40, d_quick=0.05715 / 10),  # a/d = 40, 10
    Run("ritter", d_full=0.005, d_quick=0.01),            # H/d = 20, 10
    Run("stoker", d_full=0.1 / 17, d_quick=0.1 / 17),     # H/d = 17: the tailwater is 3 whole layers
    Run("cadam-hump", d_full=0.05, d_quick=0.1),          # 2-D SPH, H/d = 15, 7.5
    Run("cadam-hump", d_full=0.0375, d_quick=0.1, model="1d"),  # the 1-D model's cells d / 2: 0.019, 0.05 m
)


def _row(case, quantity, where, model, reference, error, units, error_units):
    return {"case": case, "quantity": quantity, "location": where, "model": float(model),
            "reference": float(reference), "error": float(error), "units": units, "error_units": error_units}


# --- scores -------------------------------------------------------------------------

def lobovsky_scores(ds: xr.Dataset, ref: references.Reference) -> list[dict]:
    """Rows for a Lobovsky run ``ds`` against its measured :class:`~jaxsph.references.Reference`
    (``references.for_case``): the whole record's scores, and the RMSE over the first wave
    (t <= FIRST_WAVE_S)."""
    rows = _lobovsky_scores(ds, ref)
    first = _lobovsky_scores(ds.sel(time=slice(0.0, FIRST_WAVE_S)), ref)
    for r in first:
        if r["quantity"] == "water level RMSE":
            rows.append({**r, "quantity": f"water level RMSE, first wave (t <= {FIRST_WAVE_S} s)"})
    return rows


def _lobovsky_scores(ds, ref):
    H = ref.scale
    t_model = ds.time.values
    rows = []
    for gauge in sorted(ref.gauges):
        series = ref.gauges[gauge]
        model = ds.gauge_depth.sel(gauge=gauge).values
        rmse = float(np.mean([references.series_rmse(t_model, model, m) for m in series])) / H
        scatter = float("nan")
        if len(series) == 2:  # the repeated experiments against each other, on the first's times in the model's span
            a, b = series
            span = a.time <= t_model[-1]
            a = references.Measured(a.time[span], a.value[span], a.label)
            scatter = references.series_rmse(b.time, b.value, a) / H
        rows.append(_row("lobovsky2014", "water level RMSE", gauge, 100 * rmse, 100 * scatter, 100 * rmse,
                         "% of H", "% of H"))
        level = ARRIVAL_FRACTION * H
        first = lambda t, h: float(t[np.argmax(h > level)]) if np.any(h > level) else float("nan")
        if series[0].value[0] < level:  # a gauge on the dry bed (not H1, inside the column)
            measured = float(np.mean([first(m.time, m.value) for m in series]))
            arrival = first(t_model, model)
            rows.append(_row("lobovsky2014", "arrival time", gauge, arrival, measured, arrival - measured, "s", "s"))
    return rows


def bellos_scores(ds: xr.Dataset, ref: references.Reference, level: float = BELLOS_ARRIVAL_M) -> list[dict]:
    """Rows for a run of the Bellos flume (any model: its gauge depths) against the digitised
    hydrographs (:func:`gauge_scores`)."""
    return gauge_scores("bellos1992", ds, ref, level)


def gauge_scores(name: str, ds: xr.Dataset, ref: references.Reference, level: float = BELLOS_ARRIVAL_M) -> list[dict]:
    """Rows of case ``name`` for a run (any model: its gauge depths) against digitised
    hydrographs: per gauge the depth RMSE (% of H at the gate) over the measured samples in the
    run's span, and at each gauge that starts dry the front's arrival (depth > ``level``, m)
    against the measured one, which lies between the last digitised point below the level and
    the first above it: the error is 0 inside that bracket, else the distance to it (s)."""
    H, t_model = ref.scale, ds.time.values
    rows = []
    for gauge in sorted(ref.gauges, key=lambda g: int(g[1:])):
        [m] = ref.gauges[gauge]
        model = ds.gauge_depth.sel(gauge=gauge).values
        rmse = references.series_rmse(t_model, model, m)
        rows.append(_row(name, "depth RMSE", gauge, 100 * rmse / H, 0.0, 100 * rmse / H, "% of H", "% of H"))
        span = m.time <= t_model[-1]
        t, h = m.time[span], m.value[span]
        if h.size == 0 or h[0] > level or not np.any(h > level):
            continue  # a gauge in the reservoir, or no arrival in the run's span
        k = int(np.argmax(h > level))
        lo, hi = (float(t[k - 1]) if k > 0 else 0.0), float(t[k])
        wet = np.flatnonzero(model > level)
        arrival = float("nan") if wet.size == 0 else float(
            np.interp(level, model[wet[0] - 1: wet[0] + 1], t_model[wet[0] - 1: wet[0] + 1]) if wet[0] > 0
            else t_model[0])
        error = 0.0 if lo <= arrival <= hi else (arrival - hi if arrival > hi else arrival - lo)
        rows.append(_row(name, f"arrival (depth > {1000 * level:g} mm)",
                         f"{gauge} (measured between {lo:.2f} and {hi:.2f} s)", arrival, hi, error, "s", "s"))
    return rows


def martin_moyce_scores(ds: xr.Dataset, ref: references.Reference) -> list[dict]:
    """Rows for a Martin-Moyce run against its measured front (``references.for_case``)."""
    a, m = ref.scale, ref.measured_front
    rel = references.front_error(ds.time.values, ds.front_x.values, m)
    ok = m.time <= float(ds.time[-1])
    z = m.value[ok]
    T = m.time[ok] * math.sqrt(2 * G / a)
    band = (T >= 2.0) & (T <= 5.0)
    k = int(np.argmax(np.where(band, np.abs(rel), -1.0)))
    return [
        _row("martin-moyce", "front Z = z/a, largest error", f"T = {T[k]:.2f} (2 <= T <= 5)",
             (1 + rel[k]) * z[k] / a, z[k] / a, 100 * rel[k], "1", "%"),
        _row("martin-moyce", "front Z = z/a, RMS relative error", f"{ok.sum()} points, T <= {T.max():.2f}",
             float("nan"), float("nan"), 100 * math.sqrt(np.mean(rel**2)), "1", "%"),
    ]


def ritter_scores(case: cases_mod.Case, ds: xr.Dataset, tstar: float = 6.0) -> tuple[float, float]:
    """(depth RMSE / H within |x - x_gate| < c0 t, front position / (2 c0 t)) at t sqrt(g/H) = tstar."""
    H = case.fluid[0]["z"][1]
    x_gate = case.fluid[0]["x"][1]
    snap = ds.sel(time=tstar * math.sqrt(H / G), method="nearest")
    t = float(snap.time)
    if abs(t * math.sqrt(G / H) - tstar) >= 0.1:
        raise ValueError(f"ritter_scores: no output near t sqrt(g/H) = {tstar} (nearest {t * math.sqrt(G / H):.3f})")
    c0 = math.sqrt(G * H)
    x = ds.x.values - x_gate
    m = (x > -c0 * t) & (x < c0 * t)
    rmse = math.sqrt(np.mean((snap.depth.values[m] - analytic.ritter_depth(x[m], t, H)) ** 2)) / H
    return rmse, (float(snap.front_x) - x_gate) / (2 * c0 * t)


def stoker_scores(case: cases_mod.Case, ds: xr.Dataset) -> tuple[float, float]:
    """(plateau depth / h_m at the last output, mean bore speed x_b/t over s for t* in [5, 6])."""
    h_l, h_r = case.fluid[0]["z"][1], case.fluid[1]["z"][1]
    x_gate = case.fluid[0]["x"][1]
    h_m, u_m, s = analytic.stoker_state(h_l, h_r)
    c_m = math.sqrt(G * h_m)

    def bore_position(x, depth):
        level = 0.5 * (h_m + h_r)
        k = np.where((depth[:-1] >= level) & (depth[1:] < level))[0][-1]
        return x[k] + (depth[k] - level) / (depth[k] - depth[k + 1]) * (x[k + 1] - x[k])

    x = ds.x.values - x_gate
    t = float(ds.time[-1])
    # plateau: between the rarefaction's foot and the bore, 15 % margins off both ends
    xa, xb = (u_m - c_m) * t, s * t
    m = (x > xa + 0.15 * (xb - xa)) & (x < xb - 0.15 * (xb - xa))
    plateau = float(ds.depth.values[-1][m].mean()) / h_m
    # the bore speed as x_bore(t)/t since the gate opened (s for the self-similar solution),
    # averaged over t* in [5, 6]: the breaking bore's level crossing jitters by ~1 %
    late = ds.time.values * math.sqrt(G / h_l) >= 5.0
    ratios = [bore_position(x, dep) / (tt * s) for dep, tt in zip(ds.depth.values[late], ds.time.values[late])]
    if len(ratios) < 5:
        raise ValueError("stoker_scores: fewer than 5 outputs after t sqrt(g/h_l) = 5")
    return plateau, float(np.mean(ratios))


# --- the runner -----------------------------------------------------------------------

def _run_case(name, d, progress, model=None):
    from ..models import simulate

    case = cases_mod.load_case(name).with_overrides(d=d)
    t0 = _time.perf_counter()
    if (model or case.model) == "1d":  # the 1-D model (cells of d / 2)
        from ..models import saint_venant

        ds = saint_venant.run(case, progress=progress)
    else:
        ds = simulate.run(case, progress=progress)
    return case, ds, _time.perf_counter() - t0


def score(name: str, case, ds) -> tuple[list[dict], object]:
    """(rows, figure) of one finished run of the validation case ``name``; the figure is
    ``jaxsph plot``'s, with the case's reference (:mod:`jaxsph.references`) overlaid."""
    from . import plot

    ref = references.for_case(case)
    if name == "lobovsky2014":
        return lobovsky_scores(ds, ref), plot.hydrographs([ds], reference=ref)
    if name == "bellos1992":
        return bellos_scores(ds, ref), plot.hydrographs([ds], reference=ref)
    if name == "cadam-hump":
        return gauge_scores(name, ds, ref), plot.hydrographs([ds], reference=ref)
    if name == "martin-moyce":
        return martin_moyce_scores(ds, ref), plot.front([ds], reference=ref)
    if name == "ritter":
        H = case.fluid[0]["z"][1]
        rmse, front = ritter_scores(case, ds)
        rows = [_row("ritter", "depth RMSE within the rarefaction", "t sqrt(g/H) = 6", 100 * rmse, 0.0, 100 * rmse,
                     "% of H", "% of H"),
                _row("ritter", "front / (2 c0 t)", "t sqrt(g/H) = 6", front, 1.0, 100 * (front - 1.0), "1", "%")]
        return rows, plot.profiles([ds], times=[6.0 * math.sqrt(H / G)], reference=ref)
    if name == "stoker":
        plateau, bore = stoker_scores(case, ds)
        rows = [_row("stoker", "plateau depth / h_m", "t sqrt(g/H) = 6", plateau, 1.0, 100 * (plateau - 1.0), "1", "%"),
                _row("stoker", "bore speed / s", "t sqrt(g/H) in [5, 6]", bore, 1.0, 100 * (bore - 1.0), "1", "%")]
        return rows, plot.profiles([ds], times=[float(ds.time[-1])], reference=ref)
    raise ValueError(f"validation case {name!r}: accepted {[c.case for c in CASES]}")


def report(rows: list[dict], runs: dict, quick: bool) -> xr.Dataset:
    """The report Dataset (dim ``row``) of the scores ``rows`` and the runs' {case: (d, wall s)}."""
    from .._version import __version__

    col = lambda k: np.asarray([r[k] for r in rows], dtype=object if isinstance(rows[0][k], str) else float)
    data = {k: ("row", col(k)) for k in ("case", "quantity", "location", "units", "error_units")}
    data.update({
        "model": ("row", col("model"), {"long_name": "the model's value (units: the row's units)"}),
        "reference": ("row", col("reference"),
                      {"long_name": "the reference's value: measured, analytic, or the measurement's scatter"}),
        "error": ("row", col("error"), {"long_name": "model against reference (units: the row's error_units)"}),
        "d_m": ("row", np.asarray([runs[r["case"]][0] for r in rows]), {"units": "m", "long_name": "particle size"}),
        "wall_time_s": ("row", np.asarray([runs[r["case"]][1] for r in rows]),
                        {"units": "s", "long_name": "the case's run time (compilation included)"}),
    })
    return xr.Dataset(data, attrs={"Conventions": io.CONVENTIONS, "title": "jaxsph validation report",
                                   "source": f"jaxsph {__version__}", **io.provenance(),
                                   "level": "quick" if quick else "full",
                                   "coefficients": "each case's defaults (jaxsph schema)"})


def table(rep: xr.Dataset) -> str:
    """The report's scores as a Markdown table (one row per score; the run times are not in it, so
    that the same software on the same machine writes the same table: the one README shows)."""
    out = ["| case | d (m) | quantity | location | model | reference | error |", "|---|---|---|---|---|---|---|"]
    fmt = lambda v: "—" if not np.isfinite(v) else f"{v:.4g}"
    for i in range(rep.sizes["row"]):
        r = {k: rep[k].values[i] for k in rep.data_vars}
        out.append(f"| {r['case']} | {r['d_m']:.4g} | {r['quantity']} | {r['location']} | {fmt(r['model'])} {r['units']} "
                   f"| {fmt(r['reference'])} | {fmt(r['error'])} {r['error_units']} |")
    return "\n".join(out)


def markdown(rep: xr.Dataset) -> str:
    """The report as Markdown: what made it, the table of scores (:func:`table`), the run times."""
    a = rep.attrs
    runs = {}
    for c, w in zip(rep.case.values, rep.wall_time_s.values):
        runs.setdefault(str(c), float(w))
    out = [f"# jaxsph validation ({a['level']}, jaxsph {a['jaxsph_version']}, jax {a.get('jax_version', '?')}, "
           f"{a.get('jax_backend', '?')})", "", table(rep), "",
           "Lobovsky: reference = the RMSE between the repeated measured series (the measurement's "
           "own scatter); arrival: the first time the level exceeds "
           f"{100 * ARRIVAL_FRACTION:.0f} % of H. Ritter and Stoker: the analytic shallow-water solutions.", "",
           "Run times (compilation included): " + ", ".join(f"{c} {w:.0f} s" for c, w in runs.items()) + "."]
    return "\n".join(out) + "\n"


def validate(*, quick: bool = False, out=None, only=None, progress: bool = False) -> xr.Dataset:
    """Run the validation cases (all, or those named in ``only``) and return the report;
    with ``out`` (a folder), write ``validation.nc``, ``validation.md`` and one PNG per case."""
    from . import plot

    names = sorted({c.case for c in CASES} | {c.name for c in CASES})
    chosen = [c for c in CASES if only is None or c.case in only or c.name in only]
    unknown = set(only or ()) - set(names)
    if unknown:
        raise ValueError(f"validate: unknown case(s) {sorted(unknown)}; accepted {names}")
    out = None if out is None else Path(out)
    if out is not None:
        if out.exists() and not out.is_dir():
            raise ValueError(f"--out {out}: exists and is not a folder (the report is a folder of files)")
        out.mkdir(parents=True, exist_ok=True)
    rows, runs = [], {}
    for c in chosen:
        d = c.d_quick if quick else c.d_full
        case, ds, wall = _run_case(c.case, d, progress, c.model)
        r, fig = score(c.case, case, ds)
        rows += [{**row, "case": c.name} for row in r]
        runs[c.name] = (d, wall)
        if out is not None:
            plot.save(fig, out / f"{c.name}.png")
    rep = report(rows, runs, quick)
    if out is not None:
        io.write_netcdf(rep, out / "validation.nc")
        io.write_text(out / "validation.md", markdown(rep))
    return rep
