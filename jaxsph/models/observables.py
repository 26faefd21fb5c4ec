"""What a run measures: each observable an object with its name, dimensions, units and meaning.

Every model (SPH 2-D and 3-D, coupled, 1-D, a batch of members) records the same names, from
this one table, and one writer (:func:`variables`) turns a run's records into the result's data
variables with CF units and long names. Two kinds:

- **records** (:data:`RECORDS`): a pure function of one state, evaluated at every output in
  the model's compiled observe (depth on the axis and at gauges, the front, the discharge
  through each section, the depth-averaged velocity at each gauge, masses, energies);
- **derived** (:data:`DERIVED`, their ``dims`` whole, ``time`` included where they have it):
  functions of the records after the run (:func:`derived`):
  the water-surface elevation, the maximum-depth envelope along the axis and the time of its
  maximum, the arrival time at each gauge.

A user adds a record of their own with :class:`Observable` and ``fn(state, params)``
(``simulate.run(..., observables=[...])``): it is evaluated in the compiled observe of the
model that runs, and written with its metadata like the built-in ones.

The hydraulic records are the kernel sums of Eqs. 10-11 written for a flux (docs/physics.md,
"What a run measures"): a particle of volume V_j = m_j / rho0 (width-integrated) at x_j
counts as C(x_s - x_j) of itself upstream of a section at x_s, C the 1-D kernel's integral
(:func:`jaxsph.kernels.cumulative`), so the volume upstream is U_s = sum_j V_j C(x_s - x_j) and
the discharge through the section is its rate of change from the particles' motion,

    Q_s = -dU_s/dt = sum_j V_j u_j W_1(x_j - x_s)        (m^3/s, W_1 the 1-D kernel)

The depth-averaged velocity at a gauge is the volume-weighted mean of u over the column the
depth's kernel sum (Eq. 10-11) reads: sum_j V_j u_j W / sum_j V_j W (NaN where no water is).
"""
from __future__ import annotations

import dataclasses
from typing import Callable

import jax.numpy as jnp
import numpy as np

from ..io import files as io
from ..physics import kernels

DEFAULT_ARRIVAL_DEPTH = 0.005  # m: the depth whose first crossing is a gauge's arrival time


@dataclasses.dataclass(frozen=True)
class Observable:
    """What a run records at every output.

    name: the data variable's name.  dims: its dimensions after ``time`` (e.g. ``("gauge",)``;
    ``()`` a scalar per output).  units: CF units of the width-integrated quantity;
    ``units_per_width``: those of a 2-D model without a width (per metre of width), where they
    differ.  long_name: what it holds.  fn: ``fn(state, params) -> array`` of shape ``dims``
    (for a user's observable; the built-in ones are evaluated by each model's observe).
    """

    name: str
    dims: tuple = ()
    units: str = "1"
    long_name: str = ""
    units_per_width: str | None = None
    fn: Callable | None = dataclasses.field(default=None, compare=False)
    integer: bool = False

    def __post_init__(self):
        if not self.name.isidentifier():
            raise ValueError(f"observable name {self.name!r}: accepted a Python identifier (letters, digits, _)")
        if not isinstance(self.dims, tuple):
            object.__setattr__(self, "dims", tuple(self.dims))

    def attrs(self, per_width: bool = False, note: str = "") -> dict:
        """The variable's CF attributes (``note`` appended to the long name in parentheses)."""
        units = self.units_per_width if per_width and self.units_per_width else self.units
        long_name = self.long_name + (f" ({note})" if note else "")
        return io.cf_attrs(units, long_name)


def _table(*items):
    return {o.name: o for o in items}


RECORDS = _table(
    Observable("depth", ("x",), "m", "water depth on the channel axis (Eqs. 10-11)"),
    Observable("gauge_depth", ("gauge",), "m", "water depth at gauges (Eqs. 10-11)"),
    Observable("front_x", (), "m", "wave-front position"),
    Observable("depth_section", ("section", "y"), "m",
               "water depth across cross-sections (Eqs. 10-11; NaN outside the local width)"),
    Observable("discharge", ("section",), "m3 s-1", "discharge through each cross-section, width-integrated",
               units_per_width="m2 s-1"),
    Observable("upstream_volume", ("section",), "m3",
               "water volume upstream of each cross-section, width-integrated", units_per_width="m2"),
    Observable("gauge_velocity", ("gauge",), "m s-1",
               "depth-averaged velocity along the channel at gauges (NaN: dry)"),
    Observable("total_mass", (), "kg", "total fluid mass", units_per_width="kg m-1"),
    Observable("outflow_mass", (), "kg", "mass that left through the open downstream end", units_per_width="kg m-1"),
    Observable("escaped_mass", (), "kg", "mass that left through a face of the domain that is not a wall",
               units_per_width="kg m-1"),
    Observable("escaped_particles", (), "1", "number of particles that left through a face that is not a wall",
               integer=True),
    Observable("kinetic_energy", (), "J", "kinetic energy", units_per_width="J m-1"),
    Observable("potential_energy", (), "J", "gravitational potential energy above z = 0", units_per_width="J m-1"),
    Observable("active_particles", (), "1", "number of active particles", integer=True),
    Observable("max_speed", (), "m s-1", "largest particle speed"),
)

DERIVED = _table(
    Observable("surface_elevation", ("time", "x"), "m", "water-surface elevation on the channel axis (datum + depth; "
               "NaN: dry)"),
    Observable("gauge_surface_elevation", ("time", "gauge"), "m", "water-surface elevation at gauges (datum + depth; "
               "NaN: dry)"),
    Observable("max_depth", ("x",), "m", "largest depth on the channel axis over the outputs (envelope)"),
    Observable("max_depth_time", ("x",), "s", "time of the largest depth on the axis (NaN: never wet)"),
    Observable("arrival_time", ("gauge",), "s", "first time the gauge's depth exceeds the arrival depth, "
               "linear between outputs (NaN: never, or wet from the start)"),
)


# ----------------------------------------------------------------------------
# The hydraulic records' kernel sums (pure, jit-able)
# ----------------------------------------------------------------------------

def section_flux(sections, x, u, volume, h):
    """(discharge Q (S,) in m^3/s, volume upstream U (S,) in m^3) through sections at x =
    ``sections`` (S,) of particles at ``x`` (N,) moving at ``u`` (N,) along x, each standing
    for ``volume`` (N,) (m^3, zero for an inactive slot; per metre of width in a model without
    one), kernel smoothing length ``h`` (m)."""
    s = sections[:, None] - x[None, :]
    w = kernels.kernel(jnp.abs(s), h, 1)
    return w @ (volume * u), kernels.cumulative(s, h) @ volume


def depth_averaged_velocity(points, horizontal, u, volume, h, dry=jnp.nan):
    """The volume-weighted mean velocity u (P,) (m/s) of the water column at horizontal
    ``points`` (P, k) from particles at ``horizontal`` (N, k) (k = dim - 1), their velocity
    along x ``u`` (N,) and volumes (N,); ``dry`` (NaN) where no particle is within the kernel."""
    diff = points[:, None, :] - horizontal[None, :, :]
    w = kernels.kernel(kernels.safe_distance(jnp.sum(diff * diff, -1)), h, horizontal.shape[-1])
    den = w @ volume
    return jnp.where(den > 0, (w @ (volume * u)) / jnp.where(den > 0, den, 1.0), dry)


def user_records(observables, state, params) -> dict:
    """The records of a user's observables (``fn(state, params)``), checked not to shadow a
    built-in name."""
    return {o.name: o.fn(state, params) for o in observables}


def check_user(observables) -> tuple:
    """A user's observables as a tuple, each with a function and a name of its own."""
    observables = tuple(observables or ())
    names = set()
    for o in observables:
        if not isinstance(o, Observable) or o.fn is None:
            raise TypeError(f"observables: {o!r} is not an Observable with fn(state, params)")
        if o.name in RECORDS or o.name in DERIVED or o.name in names:
            raise ValueError(f"observable name {o.name!r}: taken (built-in or repeated); choose another")
        names.add(o.name)
    return observables


# ----------------------------------------------------------------------------
# The one writer
# ----------------------------------------------------------------------------

def variables(records, names, *, per_width=(), notes=None, shapes=None, extra=()) -> dict:
    """Data variables ``{name: (dims, values, attrs)}`` of the records (one dict per output) for
    the observables ``names`` (in :data:`RECORDS`) and the user's ``extra`` ones, each with
    ``("time", *dims)``. per_width: the names whose values are per metre of width (a 2-D
    model's masses; its discharge where it has no width); notes: {name: text} appended to a
    long name (what a model's value means); shapes: {name: shape} to reshape a record to."""
    notes, shapes = notes or {}, shapes or {}
    out = {}
    for o in [RECORDS[n] for n in names] + list(extra):
        values = np.stack([np.asarray(r[o.name]) for r in records])
        if o.name in shapes:
            values = values.reshape((len(records), *shapes[o.name]))
        if o.integer:
            values = values.astype(np.int32)
        out[o.name] = (("time", *o.dims), values, o.attrs(o.name in per_width, notes.get(o.name, "")))
    return out


def bed_elevation(case, x):
    """z of the bed (m) under axis positions ``x``: the channel's bed, else the box's floor."""
    chan = case.channel_geometry
    if chan is not None:
        return np.asarray(chan.bed(np.asarray(x, float)), float)
    return np.full(np.shape(x), float(case.domain["z"][0]))


def arrival_times(times, depth, threshold: float, *, never=np.nan, initially=np.nan, xp=np):
    """(G,) the first time (s) each column of ``depth`` (T, G) exceeds ``threshold`` (m),
    linear between the outputs that bracket it; ``never`` where it never does, ``initially``
    where it is above from the first output. ``xp``: numpy, or jax.numpy inside a compiled
    function (calibration's 1-D first guess)."""
    t, h = xp.asarray(times), xp.asarray(depth)
    above = h > threshold
    k = xp.argmax(above, axis=0)  # the first output above (0: none, or the first)
    seen = xp.any(above, axis=0)
    before = xp.maximum(k - 1, 0)
    h0 = xp.take_along_axis(h, before[None, :], axis=0)[0]
    h1 = xp.take_along_axis(h, k[None, :], axis=0)[0]
    step = h1 != h0
    frac = xp.where(xp.isfinite(h0) & step, (threshold - h0) / xp.where(step, h1 - h0, 1.0), 1.0)
    crossing = t[before] + xp.clip(frac, 0.0, 1.0) * (t[k] - t[before])
    return xp.where(seen & (k > 0), crossing, xp.where(seen, initially, never))


ALWAYS = ("depth", "total_mass", "active_particles", "escaped_mass", "escaped_particles")
"""Records every result holds (where its model records them), whatever the case selects: what
plots, validation and the run's own rates read, and the water that left through an open face."""


def selected(ds, case):
    """``ds`` without the records and derived variables the case's ``output.observables`` does not
    name (all kept where it names none; :data:`ALWAYS` always)."""
    names = case.output.get("observables")
    if names is None:
        return ds
    keep = set(names) | set(ALWAYS)
    return ds.drop_vars([v for v in ds.data_vars if (v in RECORDS or v in DERIVED) and v not in keep])


def derived(ds, case, *, arrival_depth: float | None = None):
    """``ds`` with the derived observables (:data:`DERIVED`) added: the water-surface elevation
    (the depth's datum, ``datum_z`` where an obstacle is, else the bed, plus the depth), the
    maximum-depth envelope along the axis and its time, the arrival time at each gauge (the
    case's ``output.arrival_depth``, or ``arrival_depth``)."""
    threshold = float(case.output["arrival_depth"] if arrival_depth is None else arrival_depth)
    t = ds["time"].values
    wet = lambda h: np.where(np.asarray(h) > 0, 1.0, np.nan)
    z_axis = ds["datum_z"].values if "datum_z" in ds else bed_elevation(case, ds["x"].values)
    z_gauge = ds["gauge_datum_z"].values if "gauge_datum_z" in ds else bed_elevation(case, ds["gauge_x"].values)
    depth = ds["depth"].values
    d = DERIVED
    ds["surface_elevation"] = (d["surface_elevation"].dims, (z_axis[None, :] + depth) * wet(depth),
                               d["surface_elevation"].attrs())
    if "gauge_depth" in ds:  # (a result whose case left the gauges' depth out has no gauge records)
        gauge = ds["gauge_depth"].values
        ds["gauge_surface_elevation"] = (d["gauge_surface_elevation"].dims, (z_gauge[None, :] + gauge) * wet(gauge),
                                         d["gauge_surface_elevation"].attrs())
    finite = np.where(np.isfinite(depth), depth, -np.inf)
    k = np.argmax(finite, axis=0) if len(t) else np.zeros(depth.shape[1], int)
    top = np.max(finite, axis=0) if len(t) else np.full(depth.shape[1], np.nan)
    ds["max_depth"] = (("x",), np.where(np.isfinite(top), top, np.nan), d["max_depth"].attrs())
    ds["max_depth_time"] = (("x",), np.where(top > 0, t[k] if len(t) else np.nan, np.nan), d["max_depth_time"].attrs())
    if "gauge_depth" in ds:
        attrs = d["arrival_time"].attrs()
        attrs["arrival_depth_m"] = threshold
        ds["arrival_time"] = (("gauge",), arrival_times(t, ds["gauge_depth"].values, threshold), attrs)
    return ds
