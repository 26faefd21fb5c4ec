"""The paper's figures from result files: axis profiles at chosen times (SPH, 1-D and measurements
on one axes), hydrographs at gauges and observation points, wave-front position against time,
cross-sections, and a calibration's fit history and fitted series (``jaxsph plot``).

Where the result's case names a reference (:mod:`jaxsph.references`: Ritter's or Stoker's
analytic profile, Lobovsky's measured gauges, Martin & Moyce's measured front) the figures
overlay it, name it in the legend and give the first result's error against it in the title.

Figures are built on :class:`matplotlib.figure.Figure` objects (no pyplot state, no display
needed) and written atomically (a temporary file renamed into place), PNG or PDF. Every axis
carries its quantity and unit.
"""
from __future__ import annotations

import itertools
import os
from pathlib import Path

import numpy as np
import xarray as xr

from . import references

MAX_PANELS = 6
REFERENCE_STYLE = {"color": "k", "ls": "--", "lw": 1.0}
MEASURED_STYLE = {"ls": "none", "marker": ".", "ms": 1.5}


class PlotError(ValueError):
    """Files or options that cannot be plotted; the message says which."""


def _figure(n_panels: int, *, width=7.0, height=2.4):
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, 0.8 + height * n_panels), layout="constrained")
    axes = fig.subplots(n_panels, 1, squeeze=False)[:, 0]
    return fig, list(axes)


def label(ds: xr.Dataset) -> str:
    """A legend label for a result: its model and case."""
    model = ds.attrs.get("model")
    if not model:
        model = f"SPH {ds.attrs.get('dimensions', '?')}-D"
    elif "Saint-Venant" not in str(model):
        model = f"SPH {model}"
    return f"{model}, {ds.attrs.get('case', '')}".strip(", ")


def is_fit(ds: xr.Dataset) -> bool:
    return "loss" in ds and "iteration" in ds.dims


def default_times(results, observations, n=4) -> list:
    """Observation times of depth data (up to MAX_PANELS), else ``n`` output times of the
    first result, evenly spread after t = 0."""
    depth_obs = [o for o in observations if o.kind == "depth"]
    if depth_obs:
        t = np.unique(np.concatenate([o.time for o in depth_obs]))
        if t.size <= MAX_PANELS:
            return [float(v) for v in t]
        return [float(v) for v in t[np.linspace(0, t.size - 1, MAX_PANELS).round().astype(int)]]
    t = results[0].time.values
    t = t[t > 0]
    if t.size == 0:
        return []
    return [float(v) for v in t[np.unique(np.linspace(0, t.size - 1, n).round().astype(int))]]


def check_times(times, results) -> list:
    """``times`` (s) if every one lies within every result's outputs (to half an output
    interval: a panel shows the nearest output); else :class:`PlotError` naming the times and
    the accepted range."""
    lo = max(float(ds.time.values[0]) - _half_interval(ds, 0.0) for ds in results)
    hi = min(float(ds.time.values[-1]) + _half_interval(ds, 0.0) for ds in results)
    bad = [t for t in times if not (np.isfinite(t) and lo <= t <= hi)]
    if bad:
        raise PlotError(f"--times {' '.join(f'{t:g}' for t in bad)}: outside the results' outputs; accepted range "
                        f"[{max(lo, 0.0):g}, {hi:g}] s")
    return [float(t) for t in times]


def reference_of(results) -> references.Reference | None:
    """The reference of the first result whose case names one (:func:`references.for_result`)."""
    for ds in results:
        ref = references.for_result(ds)
        if ref is not None:
            return ref
    return None


def datum_spans(ds: xr.Dataset) -> list:
    """(x0, x1, what) of each stretch of the axis where the first result's depth is measured
    from something else than the bed (its ``datum``: the top of an obstacle), x in m."""
    if "datum" not in ds.coords:
        return []
    x, spans = ds.x.values, []
    for what, run in itertools.groupby(range(len(x)), key=lambda k: str(ds.datum.values[k])):
        run = list(run)
        if what != "bed":
            spans.append((float(x[run[0]]), float(x[run[-1]]), what))
    return spans


def profiles(results, observations=(), times=None, reference=None):
    """Axis depth against x, one panel per time; observations within half an output
    interval of the time as markers; an analytic ``reference`` (:class:`references.Reference`)
    at the first result's output time, its RMSE against that result in the title; where the
    depth is measured from an obstacle's top, the stretch shaded and named."""
    times = default_times(results, observations) if times is None else list(times)
    if not times:
        raise PlotError("no output time after t = 0 to plot a profile at")
    fig, axes = _figure(len(times))
    for ax, t in zip(axes, times):
        for ds in results:
            snap = ds.sel(time=t, method="nearest")
            ax.plot(ds.x.values, snap.depth.values, label=f"{label(ds)} (t = {float(snap.time):.3g} s)")
        title = f"t = {t:.3g} s"
        if reference is not None and reference.depth is not None:
            first = results[0].sel(time=t, method="nearest")
            t_ref, x = float(first.time), results[0].x.values
            ax.plot(x, reference.depth(x, t_ref), label=f"{reference.name} (t = {t_ref:.3g} s)", **REFERENCE_STYLE)
            rmse = references.profile_rmse(x, first.depth.values, t_ref, reference)
            title += f"; RMSE {label(results[0])} vs {reference.name}: {100 * rmse / reference.scale:.1f} % of H"
        half = _half_interval(results[0])
        for obs in observations:
            if obs.kind != "depth":
                continue
            m = np.abs(obs.time - t) <= half
            if m.any():
                ax.errorbar(obs.x[m], obs.value[m], yerr=_sigma(obs, m), fmt="o", ms=3, color="k",
                            label=f"observed ({_name(obs)})")
        for x0, x1, what in datum_spans(results[0]):
            ax.axvspan(x0, x1, color="0.85", zorder=0, label=f"depth from the {what}")
        ax.set_title(title, fontsize="medium")
        ax.set_xlabel("x along the channel axis (m)")
        ax.set_ylabel("depth (m)")
        ax.legend(fontsize="small")
    return fig


def hydrographs(results, observations=(), reference=None):
    """Depth against time at each gauge of the first result and at each observation point;
    a measured ``reference``'s series at a gauge of the same name, their mean RMSE against the
    first result in the title."""
    first = results[0]
    points = []  # every result's gauges (a 1-D run and an SPH run need not name the same ones)
    for ds in results:
        for g, x in zip(ds.gauge.values, ds.gauge_x.values):
            if (str(g), float(x)) not in points:
                points.append((str(g), float(x)))
    for obs in observations:
        if obs.kind == "depth":
            for x in np.unique(obs.x):
                if all(abs(x - px) > 1e-9 for _, px in points):
                    points.append((f"x = {x:g} m", float(x)))
    if not points:
        raise PlotError("no gauges in the results and no depth observations: no hydrograph to draw")
    points = points[:MAX_PANELS]
    fig, axes = _figure(len(points))
    for ax, (name, x) in zip(axes, points):
        for ds in results:
            if name in [str(g) for g in ds.gauge.values]:
                series, where = ds.gauge_depth.sel(gauge=name).values, ""
            else:  # a result without that gauge: its axis depth there
                series, where = ds.depth.interp(x=x).values, " (axis depth)" if not name.startswith("x = ") else ""
            line, = ax.plot(ds.time.values, series, label=label(ds) + where)
            if "arrival_time" in ds and name in [str(g) for g in ds.gauge.values]:
                t_a = float(ds.arrival_time.sel(gauge=name))
                if np.isfinite(t_a):
                    ax.axvline(t_a, color=line.get_color(), ls=":", lw=1,
                               label=f"arrival {t_a:.3g} s (> {ds.arrival_time.attrs.get('arrival_depth_m', 0):g} m)")
        for obs in observations:
            m = (obs.kind == "depth") & (np.abs(obs.x - x) < 1e-9)
            if np.any(m):
                ax.errorbar(obs.time[m], obs.value[m], yerr=_sigma(obs, m), fmt="o", ms=3, color="k",
                            label=f"observed ({_name(obs)})")
        title = name if name.startswith("x = ") else f"gauge {name} (x = {x:g} m)"
        measured = reference.gauges.get(name, []) if reference is not None else []
        for k, series in enumerate(measured):
            ax.plot(series.time, series.value, color=f"{0.3 + 0.3 * k:.1f}", label=series.label, **MEASURED_STYLE)
        if measured and name in [str(g) for g in first.gauge.values]:
            model = first.gauge_depth.sel(gauge=name).values
            rmse = np.mean([references.series_rmse(first.time.values, model, m) for m in measured])
            title += f"; RMSE {label(first)} vs measured: {100 * rmse / reference.scale:.1f} % of H"
        ax.set_title(title, fontsize="medium")
        ax.set_xlabel("time (s)")
        ax.set_ylabel("depth (m)")
        ax.legend(fontsize="small")
    return fig


def front(results, observations=(), reference=None):
    """Wave-front position against time; a ``reference``'s analytic or measured front, with the
    first result's error against it in the title."""
    fig, (ax,) = _figure(1, height=3.5)
    for ds in results:
        ax.plot(ds.time.values, ds.front_x.values, label=label(ds))
    first = results[0]
    if reference is not None and reference.front is not None:
        t = first.time.values
        ax.plot(t, reference.front(t), label=reference.name, **REFERENCE_STYLE)
        ratio = (float(first.front_x[-1]) - reference.front(0.0)) / (reference.front(t[-1]) - reference.front(0.0))
        ax.set_title(f"distance run by the front to t = {t[-1]:.3g} s, {label(first)} / analytic: {ratio:.2f}",
                     fontsize="medium")
    if reference is not None and reference.measured_front is not None:
        m = reference.measured_front
        ax.plot(m.time, m.value, color="k", label=m.label, **{**MEASURED_STYLE, "marker": "o", "ms": 3})
        rel = references.front_error(first.time.values, first.front_x.values, m)
        ax.set_title(f"RMS relative front error, {label(first)}: {100 * np.sqrt(np.mean(rel ** 2)):.1f} % "
                     f"({rel.size} measured points)", fontsize="medium")
    for obs in observations:
        if obs.kind == "front":
            ax.errorbar(obs.time, obs.value, yerr=_sigma(obs, slice(None)), fmt="o", ms=3, color="k",
                        label=f"observed ({_name(obs)})")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("front position x (m)")
    ax.legend(fontsize="small")
    return fig


def sections(results, times):
    """Depth across each cross-section, one panel per section, a line per result and time."""
    first = results[0]
    if first.sizes.get("section", 0) == 0:
        raise PlotError("the results have no cross-sections (output.sections)")
    n = min(first.sizes["section"], MAX_PANELS)
    fig, axes = _figure(n)
    for k, ax in enumerate(axes):
        for ds in results:
            if ds.sizes.get("section", 0) <= k:
                continue
            for t in times:
                snap = ds.depth_section.sel(time=t, method="nearest").isel(section=k)
                ax.plot(ds.y.values, snap.values, label=f"{label(ds)}, t = {float(snap.time):.3g} s")
        ax.set_title(f"section x = {float(first.section_x[k]):g} m")
        ax.set_xlabel("y across the channel from its axis (m)")
        ax.set_ylabel("depth (m)")
        ax.legend(fontsize="small")
    return fig


def _overlay(ax, observations, kind, x):
    """Observations of ``kind`` at x (m) as markers with their sigma."""
    for obs in observations:
        m = (obs.kind == kind) & (np.abs(obs.x - x) < 1e-9)
        if np.any(m):
            ax.errorbar(obs.time[m], obs.value[m], yerr=_sigma(obs, m), fmt="o", ms=3, color="k",
                        label=f"observed ({_name(obs)})")


def discharges(results, observations=()):
    """Discharge through each cross-section against time, one panel per section; discharge
    observations at a section's x as markers."""
    first = results[0]
    if first.sizes.get("section", 0) == 0 or "discharge" not in first:
        raise PlotError("the results have no discharge (output.sections; results written before it was recorded)")
    n = min(first.sizes["section"], MAX_PANELS)
    fig, axes = _figure(n)
    for k, ax in enumerate(axes):
        for ds in results:
            if "discharge" in ds and ds.sizes.get("section", 0) > k:
                ax.plot(ds.time.values, ds.discharge.isel(section=k).values, label=label(ds))
        _overlay(ax, observations, "discharge", float(first.section_x[k]))
        ax.set_title(f"discharge through x = {float(first.section_x[k]):g} m")
        ax.set_xlabel("time (s)")
        ax.set_ylabel(f"Q ({first.discharge.attrs.get('units', '')})")
        ax.legend(fontsize="small")
    return fig


def velocities(results, observations=()):
    """Depth-averaged velocity against time at each gauge of the first result; velocity
    observations at a gauge's x as markers."""
    first = results[0]
    if first.sizes.get("gauge", 0) == 0 or "gauge_velocity" not in first:
        raise PlotError("the results have no gauge velocities (output.gauges; results written before they were "
                        "recorded)")
    names = [str(g) for g in first.gauge.values][:MAX_PANELS]
    fig, axes = _figure(len(names))
    for ax, name in zip(axes, names):
        for ds in results:
            if "gauge_velocity" in ds and name in [str(g) for g in ds.gauge.values]:
                ax.plot(ds.time.values, ds.gauge_velocity.sel(gauge=name).values, label=label(ds))
        _overlay(ax, observations, "velocity", float(first.gauge_x.sel(gauge=name)))
        ax.set_title(f"gauge {name} (x = {float(first.gauge_x.sel(gauge=name)):g} m)")
        ax.set_xlabel("time (s)")
        ax.set_ylabel("depth-averaged u (m/s)")
        ax.legend(fontsize="small")
    return fig


def envelope(results):
    """The maximum-depth envelope along the axis (and the bed or datum it stands on)."""
    if "max_depth" not in results[0]:
        raise PlotError("the results have no max_depth (written before it was recorded)")
    fig, (ax,) = _figure(1, height=3.5)
    for ds in results:
        if "max_depth" in ds:
            ax.plot(ds.x.values, ds.max_depth.values, label=label(ds))
    ax.set_title("largest depth on the axis over the run", fontsize="medium")
    ax.set_xlabel("x along the channel axis (m)")
    ax.set_ylabel("max depth (m)")
    ax.legend(fontsize="small")
    return fig


def fit_history(fit: xr.Dataset):
    """Loss and each parameter against iteration of a calibration result."""
    names = [str(p) for p in fit.parameter.values]
    fig, axes = _figure(1 + len(names), height=2.0)
    it = fit.iteration.values
    axes[0].semilogy(it, fit.loss.values, "o-")
    axes[0].set_ylabel(f"loss ({fit.loss.attrs.get('units', '1')})")
    for ax, name in zip(axes[1:], names):
        ax.plot(it, fit.theta.sel(parameter=name).values, "o-")
        ax.set_ylabel(f"{name} (1)")  # avis, bvis, h/d are dimensionless
    for ax in axes:
        ax.set_xlabel("iteration (1)")
    axes[0].set_title(fit.attrs.get("title", "calibration"))
    return fig


def fit_series(fit: xr.Dataset):
    """A calibration result's observed values against its simulated series at the fit (and at
    the start), one panel per observation point of depth data and one for a front record (up
    to MAX_PANELS), the RMSE in the title."""
    if "simulated" not in fit:
        raise PlotError("the calibration result has no fitted series (a fit in progress, or one without a result)")
    x_all = fit.obs_x.values
    # a file that does not say: a front's rows have no x
    kind = fit.obs_kind.values.astype(str) if "obs_kind" in fit.coords else np.where(np.isnan(x_all), "front", "depth")
    panels = ([("front", None)] if np.any(kind == "front") else []) + \
        [("depth", x) for x in np.unique(x_all[kind == "depth"])]
    panels = panels[:MAX_PANELS]
    fig, axes = _figure(len(panels))
    units = fit.observed.attrs.get("units", "m")
    for ax, (what, x) in zip(axes, panels):
        m = (kind == "front") if what == "front" else (kind == "depth") & (x_all == x)
        order = np.argsort(fit.obs_time.values[m])
        t = fit.obs_time.values[m][order]
        obs, sim = fit.observed.values[m][order], fit.simulated.values[m][order]
        scale, unit = (100.0, "cm") if what == "front" else (1000.0, "mm")
        ax.plot(t, obs, color="k", label="observed (filtered)", **{**MEASURED_STYLE, "marker": "o", "ms": 2})
        title = ("wave front" if what == "front" else f"x = {x:g} m") + ": RMSE"
        if "simulated_start" in fit:
            start = fit.simulated_start.values[m][order]
            ax.plot(t, start, ls=":", color="C1", label="simulated at the start")
            title += f" {scale * np.sqrt(np.mean((start - obs) ** 2)):.1f} {unit} at the start,"
        ax.plot(t, sim, "-", color="C0", label="simulated at the fit")
        ax.set_title(f"{title} {scale * np.sqrt(np.mean((sim - obs) ** 2)):.1f} {unit} at the fit", fontsize="medium")
        ax.set_xlabel("time (s)")
        ax.set_ylabel(f"filtered {'front position' if what == 'front' else 'depth'} ({units})")
        ax.legend(fontsize="small")
    return fig


def _name(obs) -> str:
    return os.path.basename(str(obs.source)) or "file"


def _half_interval(ds, single=np.inf) -> float:
    """Half the shortest output interval (s); ``single`` for a result of one output."""
    t = ds.time.values
    return 0.5 * float(np.min(np.diff(t))) if t.size > 1 else single


def _sigma(obs, m):
    s = obs.sigma[m]
    return None if not np.any(np.isfinite(s)) else np.nan_to_num(s)


def save(fig, path: Path) -> Path:
    """Write ``fig`` atomically (:func:`jaxsph.io.atomic_path`), its format from the suffix."""
    from .files import atomic_path

    path = Path(path)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format=path.suffix.lstrip("."), dpi=120)
    return path


def plot_files(paths, out_dir, *, times=None, fmt: str = "png", read_observations=None) -> dict:
    """Figures from result files (``*.nc``: runs or a fit) and observation CSVs (``*.csv``,
    read by ``read_observations``, e.g. :func:`calibration.observations.load_csv`, which
    the command line passes): {name: written path}."""
    if fmt not in ("png", "pdf"):
        raise PlotError(f"--format {fmt}: accepted png, pdf")
    results, fits, observations = [], [], []
    for p in map(Path, paths):
        if not p.exists():
            raise PlotError(f"{p}: no such file")
        if p.suffix == ".csv":
            if read_observations is None:
                raise PlotError(f"{p}: an observation file needs read_observations= (the calibration package's "
                                "calibration.observations.load_csv)")
            observations.append(read_observations(p))
        elif p.suffix == ".nc":
            from .files import ResultFileError, read_netcdf

            try:
                ds = read_netcdf(p)
            except ResultFileError as err:
                raise PlotError(str(err)) from None
            if is_fit(ds):
                fits.append(ds)
            elif "depth" in ds:
                results.append(ds)
            else:
                raise PlotError(f"{p}: neither a jaxsph result (no 'depth') nor a calibration result (no 'loss')")
        else:
            raise PlotError(f"{p}: accepted .nc (results) and .csv (observations)")
    if not results and not fits:
        raise PlotError("give at least one result file (.nc)")
    out = Path(out_dir)
    written = {}
    if results:
        times = default_times(results, observations) if times is None else check_times(times, results)
        ref = reference_of(results)
        written["profiles"] = save(profiles(results, observations, times, ref), out / f"profiles.{fmt}")
        try:
            written["hydrographs"] = save(hydrographs(results, observations, ref), out / f"hydrographs.{fmt}")
        except PlotError:
            pass  # no gauge and no observation point: nothing to draw
        written["front"] = save(front(results, observations, ref), out / f"front.{fmt}")
        if results[0].sizes.get("section", 0):
            written["sections"] = save(sections(results, times), out / f"sections.{fmt}")
        for name, draw in (("discharge", discharges), ("velocity", velocities), ("envelope", envelope)):
            try:
                fig = draw(results, observations) if name != "envelope" else draw(results)
                written[name] = save(fig, out / f"{name}.{fmt}")
            except PlotError:
                pass  # not recorded (no sections or gauges, an older result file)
    for k, fit in enumerate(fits):
        written[f"fit_history{k or ''}"] = save(fit_history(fit), out / f"fit_history{k or ''}.{fmt}")
        if "simulated" in fit:
            written[f"fit_series{k or ''}"] = save(fit_series(fit), out / f"fit_series{k or ''}.{fmt}")
    return written
