"""Case definitions: TOML files validated against a schema, built-in cases by name.

A case fixes geometry (domain, walls, fluid blocks), physics, time and outputs,
in SI units, independent of the particle size d (which ``--d`` may override).
Every error names the offending field and what is accepted. See docs/guide.md
for the full reference; ``data/cases/*.toml`` are the built-in cases.
"""
from __future__ import annotations

import contextlib
import copy
import dataclasses
import functools
import json
import math
import os
import tomllib
from pathlib import Path

import numpy as np

from ..physics.coefficients import COEFFICIENTS
from . import channels

REQUIRED = object()


class CaseError(ValueError):
    """A case file or value that does not fit the schema."""


def _number(lo=None, hi=None, lo_open=False):
    def check(field, value):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise CaseError(f"{field}: expected a number, got {type(value).__name__} {value!r}")
        value = float(value)
        if not math.isfinite(value):
            raise CaseError(f"{field}: expected a finite number, got {value}")
        if lo is not None and (value < lo or (lo_open and value == lo)):
            raise CaseError(f"{field} = {value} is out of range: accepted {_range(lo, hi, lo_open)}")
        if hi is not None and value > hi:
            raise CaseError(f"{field} = {value} is out of range: accepted {_range(lo, hi, lo_open)}")
        return value
    check.doc = f"number {_range(lo, hi, lo_open)}"
    return check


def _range(lo, hi, lo_open):
    left = "(" if lo_open else "["
    return f"{left}{'-inf' if lo is None else lo}, {'inf' if hi is None else hi}]"


def _integer(lo, hi):
    def check(field, value):
        if isinstance(value, bool) or not isinstance(value, int):
            raise CaseError(f"{field}: expected an integer, got {type(value).__name__} {value!r}")
        if not lo <= value <= hi:
            raise CaseError(f"{field} = {value} is out of range: accepted [{lo}, {hi}]")
        return value
    check.doc = f"integer [{lo}, {hi}]"
    return check


def _boolean(field, value):
    if not isinstance(value, bool):
        raise CaseError(f"{field}: expected true or false, got {value!r}")
    return value


def _string(field, value):
    if not isinstance(value, str):
        raise CaseError(f"{field}: expected a string, got {type(value).__name__} {value!r}")
    return value


def _choice(*options):
    def check(field, value):
        if value not in options:
            raise CaseError(f"{field} = {value!r} is not accepted: choose one of {', '.join(map(repr, options))}")
        return value
    check.doc = " | ".join(f'"{o}"' for o in options)
    return check


def _vector(min_len=2, max_len=3, item=None):
    item = item or _number()

    def check(field, value):
        if not isinstance(value, list) or not (min_len <= len(value) <= max_len):
            raise CaseError(f"{field}: expected a list of {min_len}-{max_len} numbers, got {value!r}")
        return [item(f"{field}[{k}]", x) for k, x in enumerate(value)]
    check.doc = f"list of {min_len}-{max_len} numbers"
    return check


def _points(field, value):
    """A list of [x, value] pairs (a table such as a channel's width)."""
    if not isinstance(value, list) or not value:
        raise CaseError(f"{field}: expected a list of [x, value] pairs, got {value!r}")
    return [_vector(2, 2)(f"{field}[{k}]", p) for k, p in enumerate(value)]


_points.doc = "list of [x, value] pairs"


def _interval(field, value):
    v = _vector(2, 2)(field, value)
    if not v[1] > v[0]:
        raise CaseError(f"{field} = {value}: expected [lower, upper] with upper > lower")
    return v


_interval.doc = "[lower, upper], upper > lower"
_boolean.doc = "true | false"


def _names(allowed):
    def check(field, value):
        if not isinstance(value, list):
            raise CaseError(f"{field}: expected a list of names, got {value!r}")
        for k, x in enumerate(value):
            if x not in allowed:
                raise CaseError(f"{field}[{k}] = {x!r} is not accepted: choose from {', '.join(allowed)}")
        return list(value)
    check.doc = "list of " + " | ".join(f'"{a}"' for a in allowed)
    return check


def _side_walls(field, value):
    """physics.side_walls: "width" | "slab" | "off" | "auto"; true/false as slab/off."""
    if isinstance(value, bool):
        return "slab" if value else "off"
    if value not in ("auto", "width", "slab", "off"):
        raise CaseError(f"{field} = {value!r}: accepted \"width\", \"slab\", \"off\", \"auto\" "
                        "(width where the width is known, else off) or true/false (slab/off)")
    return value


_side_walls.doc = '"width" | "slab" | "off" | "auto" | true | false'


def _observable_names(field, value):
    """output.observables: names of :mod:`jaxsph.observables` records and derived ones."""
    from ..models import observables  # only when a case names them: the schema stays free of JAX

    return _names(tuple(observables.RECORDS) + tuple(observables.DERIVED))(field, value)


_observable_names.doc = "list of record names (`jaxsph.observables.RECORDS`, `DERIVED`)"


def _table(field, value):
    if not isinstance(value, dict):
        raise CaseError(f"{field}: expected a table of name = value, got {value!r}")
    return value


_table.doc = "table of name = value"


FACES = ["x_lower", "x_upper", "y_lower", "y_upper", "z_lower", "z_upper"]

# Every field: (validator, default, units, meaning). `jaxsph schema` prints them
# (describe_schema), and docs/guide.md's case reference is that output (tests/test_cases_io.py).
SCHEMA: dict[str, dict[str, tuple]] = {
    "": {
        "name": (_string, REQUIRED, "", "the case's name, stored in every result"),
        "description": (_string, "", "", "what the case is, stored in every result"),
        "source": (_string, "", "", "where its geometry and data come from (provenance, stored in every result)"),
        "measurements": (_string, "", "", "a file under data/ with the measured reference `jaxsph plot` and "
                         "`validate` compare with (lobovsky2014/..., martin_moyce1952/...)"),
        "reference": (_choice("", "ritter", "stoker"), "", "", "the analytic dam-break solution set up by the first "
                      "(and second: the tailwater) [[fluid]] block, compared with by `plot` and `validate`; \"\": none"),
        "dimensions": (_integer(2, 3), REQUIRED, "", "2 (the x-z plane, width-averaged) or 3 (x-y-z)"),
    },
    "particles": {
        "d": (_number(1e-4, 10.0), REQUIRED, "m", "particle size: the lattice spacing; mass rho0 d^D"),
        "jitter": (_number(0.0, 0.5), 0.0, "d", "a seeded random displacement of the initial lattice: ensemble members"),
        "seed": (_integer(0, 2**31 - 1), 0, "", "the jitter's random seed"),
    },
    "physics": {
        "rho0": (_number(1.0, 1e5), 1000.0, "kg m-3", "reference density (Tait equation of state)"),
        "gamma": (_number(1.0, 10.0), 7.0, "", "Tait exponent"),
        "gravity": (_number(0.0, 100.0), 9.81, "m s-2", "gravity, along -z"),
        "body_force": (_vector(2, 3), None, "m s-2", "an extra body force per unit mass (x, [y,] z)"),
        "sound_speed": (_number(0.0, 1e4), 0.0, "m s-1", "numerical sound speed; 0: 10 sqrt(g H_max)"),
        # the coefficients (jaxsph.coefficients: defined there once)
        **{name: (_number(c.lower, c.upper), c.default, c.units, c.meaning) for name, c in COEFFICIENTS.items()},
        # jaxsph.width; auto: "width" where the width is known
        "side_walls": (_side_walls, "auto", "", "the 2-D model's side-wall friction (Eq. 9): \"width\" the 3-D side "
                       "walls width-averaged over b(x) (independent of d), \"slab\" walls at +-d/2 (the paper's; "
                       "grows like 1/d), \"off\"; \"auto\": width where the width is known (a channel, "
                       "domain.width), else off (no side-wall friction: it converges in d); true/false: "
                       "slab/off"),
    },
    "time": {
        "t_end": (_number(0.0, 1e6, lo_open=True), REQUIRED, "s", "end time: the last output is at t_end"),
        "cfl": (_number(0.01, 0.5), 0.25, "", "acoustic CFL number: dt <= cfl h / c_s (and the viscous and "
                "body-force limits)"),
        "output_interval": (_number(0.0, 1e6, lo_open=True), REQUIRED, "s", "output interval; the one used is "
                            "t_end / ceil(t_end / output_interval), and dt the largest stable step dividing it"),
        "precision": (_choice("float32", "float64"), "float32", "", "floating-point precision of the run"),
    },
    "domain": {
        "x": (_interval, REQUIRED, "m", "the box along x [lower, upper] (a channel case derives it)"),
        "y": (_interval, None, "m", "the box across (3-D)"),
        "z": (_interval, REQUIRED, "m", "the box's vertical extent"),
        "periodic_x": (_boolean, False, "", "periodic in x (no walls at the x faces)"),
        "width": (_number(0.0, 1e3, lo_open=True), None, "m", "2-D box cases: the tank's width across the plane, "
                  "for side_walls = \"width\" and the 1-D model"),
        "walls": (_names(FACES), [], "", "which faces of the box are walls"),
    },
    "output": {
        "profile_x": (_interval, None, "m", "the axis profile's x range of depth(time, x) (default: the domain)"),
        "profile_points": (_integer(2, 100000), 200, "", "points of the axis profile"),
        "gauges": (_table, {}, "m", "{name = x} (2-D) or {name = [x, y]} (3-D): gauge_depth(time, gauge)"),
        "sections": (_vector(0, 1000), [], "m", "x of cross-sections: depth_section(time, section, y), discharge and upstream_volume(time, section)"),
        "section_points": (_integer(2, 10000), 41, "", "points across each cross-section"),
        "arrival_depth": (_number(0.0, 1e3, lo_open=True), 0.005, "m",
                          "arrival_time(gauge): the first time the gauge's depth exceeds this (above what a lone SPH "
                          "particle reads: d^2/(1.5 h) in 2-D, d^3/(0.7 pi h^2) in 3-D)"),
        "observables": (_observable_names, None, "", "the records a result holds (default: all; depth, the masses "
                        "and the particle count always)"),
        "snapshots": (_boolean, False, "", "store particle positions, velocities, densities at every output "
                      "(for `jaxsph vtk`)"),
    },
    "channel": {  # optional: a channel instead of [[fluid]] blocks (jaxsph.channels)
        "width": (_points, None, "m", "[[x, b], ...]: width b(x), piecewise linear, a repeated x is a sudden step "
                  "(none, with channel.bed: a channel per unit width, no side walls, the 1-D and 2-D models)"),
        "bed": (_points, None, "m", "[[x, z], ...]: the bed's elevation, piecewise linear in increasing x and constant "
                "beyond (instead of slope; the 2-D, 3-D and 1-D models, not the coupled one)"),
        "slope": (_number(-0.1, 0.1), 0.0, "1", "bed drop per metre: z_bed = -slope (x - x_gate)"),
        "x_gate": (_number(), None, "m", "the dam's x, the bed's datum (required with a reservoir; default: the "
                   "channel's start)"),
        "reservoir_depth": (_number(0.0, 1e3), 0.0, "m", "level reservoir behind the gate: its depth just above it"),
        "tailwater_depth": (_number(0.0, 1e3), 0.0, "m", "level tailwater below the gate (0: dry bed)"),
        "tailwater_x": (_number(), None, "m", "where the tailwater begins (default: the gate; the bed between starts "
                        "dry)"),
        "downstream": (_choice("wall", "outflow"), "wall", "", "the downstream end: a wall, or open "
                       "(particles past outflow_x leave and are counted as outflow_mass)"),
        "outflow_x": (_number(), None, "m", "where particles leave an open end (default: the channel's end)"),
        # layers per column: round(D/d) | ceil(D/d) (Table 2)
        "fill": (_choice("level", "cells"), "level", "", "\"level\": round(D/d) layers per column, the top within "
                 "d/2 of the level surface; \"cells\": every cell the water reaches into (ceil(D/d), the Rajar "
                 "cases: Table 2's counts)"),
    },
    "coupling": {  # optional: the 2-D/3-D coupled model of a channel case (jaxsph.coupling)
        "x_interface": (_number(), None, "m", "the 2-D -> 3-D interface x_c: 2-D upstream, 3-D downstream; a case "
                        "with one runs the coupled model by default"),
        "x_return": (_number(), None, "m", "the 3-D -> 2-D return x_r (the chain 2-D -> 3-D -> 2-D)"),
        # one-way: the paper's (2-D -> 3-D at x_c, 3-D -> 2-D at x_r); two-way: water crosses both back
        "direction": (_choice("one-way", "two-way"), "one-way", "", "\"one-way\" (the paper's: water crosses the "
                      "interfaces downstream only) or \"two-way\" (either way; x_c moved to the nearest lattice "
                      "column boundary)"),
    },
    "oned": {  # the 1-D Saint-Venant model (jaxsph.saint_venant, `--model 1d`)
        "dx": (_number(1e-5, 100.0), None, "m", "the 1-D model's cell size (default d / 2)"),
        "friction": (_choice("manning", "sph-2d", "sph-3d"), "manning", "", "its friction law: Manning's "
                     "(n = manning) or the SPH model's Eq. 9 wall friction with the case's bvis, h/d, d"),
        "manning": (_number(0.0, 0.2), 0.0, "s m-1/3", "Manning's n (0: frictionless)"),
        "cfl": (_number(0.01, 0.9), 0.4, "", "Courant number: dt <= cfl dx / (2 sqrt(g H)), dividing the output "
                "interval"),
    },
    "neighbors": {
        "skin": (_number(0.0, 2.0), None, "h", "Verlet skin (default by dimension, DEFAULT_SKIN)"),
        "capacity_multiplier": (_number(1.0, 10.0), 1.25, "", "neighbour-buffer head-room"),
        "builder": (_choice("cells", "jax-md"), "cells", "", "the list builder: \"cells\" (jax-md's NeighborList "
                    "type, this package's cell search) or \"jax-md\" (jax-md's own)"),
        "layout": (_choice("auto", "rows", "pairs"), "auto", "", "the cell builder's pair layout: \"rows\" (one "
                   "row per particle, a spill list for the excess), \"pairs\" (one packed list), \"auto\": rows "
                   "where a particle has >= 8 pairs in its half shell; the same physics"),
        "trigger": (_choice("local", "global"), "local", "", "when the cell builder rebuilds: \"local\" (when "
                    "relative displacements within the flow's cells may have used up the skin) or \"global\" "
                    "(the mean displacement's bound alone: more rebuilds)"),
    },
}
# Verlet skin in units of h, by dimension: the fastest measured (benchmarks/RESULTS.md, "Skin"):
# a rebuild costs ~1 force evaluation in 2-D, so a thin skin (fewer pair slots, more rebuilds)
# pays there; in 3-D a rebuild still costs ~2.
DEFAULT_SKIN = {2: 0.1, 3: 0.2}
LIST_SCHEMA = {
    "walls": {
        "name": (_string, "", "", "a name for messages"),
        "point": (_vector(2, 3), REQUIRED, "m", "a point on the plane wall"),
        "normal": (_vector(2, 3), REQUIRED, "", "its normal, into the fluid"),
        "friction": (_boolean, True, "", "Eq. 9 friction on it"),
    },
    "fluid": {
        "x": (_interval, REQUIRED, "m", "the block of water along x"),
        "y": (_interval, None, "m", "across (3-D)"),
        "z": (_interval, REQUIRED, "m", "vertical extent (hydrostatic density)"),
        "velocity": (_vector(2, 3), None, "m s-1", "initial velocity"),
    },
    "obstacles": {  # solid boxes in the flow (jaxsph.obstacles); 2-D: rectangles in the x-z plane
        "name": (_string, "", "", "a name for messages"),
        "x": (_interval, REQUIRED, "m", "the box along x: a solid with non-discrete faces, inside the domain (a "
              "channel's: within its width), at least d thick, apart from the fluid blocks and the other "
              "obstacles (touching is allowed); a channel's level fill leaves it dry; not in the 1-D or "
              "coupled model (docs/physics.md, \"Obstacles\")"),
        "y": (_interval, None, "m", "across (3-D)"),
        "z": (_interval, REQUIRED, "m", "vertical extent; the depth over it is measured from its top"),
        "friction": (_boolean, True, "", "Eq. 9 friction on its faces"),
    },
}


def _check_section(prefix, schema, raw):
    out = {}
    for key in raw:
        if key not in schema:
            raise CaseError(f"unknown key '{prefix}{key}': accepted keys are {', '.join(sorted(schema))}")
    for key, (check, default, *_) in schema.items():
        field = f"{prefix}{key}"
        if key in raw:
            out[key] = check(field, raw[key])
        elif default is REQUIRED:
            raise CaseError(f"missing required field '{field}'")
        else:
            out[key] = copy.deepcopy(default)
    return out


IMMUTABLE = ("a Case is immutable (validated once): make a changed copy with case.with_overrides(...), "
             "case.with_lattice(...) or cases.case_from_dict(edited case.raw)")


def _refuse(self, *args, **kwargs):
    raise TypeError(IMMUTABLE)


class FrozenDict(dict):
    """A case's table: a dict that refuses changes (reading, copying and pickling work as a dict's)."""

    __setitem__ = __delitem__ = __ior__ = clear = pop = popitem = setdefault = update = _refuse

    def __reduce__(self):
        return FrozenDict, (dict(self),)


class FrozenList(list):
    """A case's array: a list that refuses changes."""

    __setitem__ = __delitem__ = __iadd__ = __imul__ = _refuse
    append = extend = insert = pop = remove = clear = sort = reverse = _refuse

    def __reduce__(self):
        return FrozenList, (list(self),)


def freeze(value):
    """``value`` with every dict and list in it made read-only (FrozenDict, FrozenList)."""
    if isinstance(value, dict):
        return FrozenDict({k: freeze(v) for k, v in value.items()})
    if isinstance(value, (list, tuple)) and not isinstance(value, FrozenList):
        return FrozenList(freeze(v) for v in value) if isinstance(value, list) else tuple(freeze(v) for v in value)
    return value


def thaw(value):
    """An editable deep copy of ``value`` (plain dicts and lists)."""
    if isinstance(value, dict):
        return {k: thaw(v) for k, v in value.items()}
    if isinstance(value, list):
        return [thaw(v) for v in value]
    if isinstance(value, tuple):
        return tuple(thaw(v) for v in value)
    return value


@dataclasses.dataclass(frozen=True, eq=True)
class Case:
    """A validated case, immutable: its sections are read-only tables (``case.time["t_end"]``),
    and every change (``with_overrides``, ``with_lattice``, ``case_from_dict``) makes a new,
    validated case. ``table`` is the TOML content it was made from (for provenance);
    ``raw`` an editable copy of it."""

    name: str
    dimensions: int
    particles: dict
    physics: dict
    time: dict
    domain: dict
    output: dict
    neighbors: dict
    channel: dict
    coupling: dict
    oned: dict
    walls: list
    fluid: list
    obstacles: list = dataclasses.field(default_factory=lambda: FrozenList())
    description: str = ""
    source: str = ""
    measurements: str = ""
    reference: str = ""
    path: str | None = None
    table: dict = dataclasses.field(default_factory=FrozenDict)

    __hash__ = None  # its tables are dicts

    @property
    def raw(self) -> dict:
        """The TOML content as a new, editable dict (changing it leaves the case as it is)."""
        return thaw(self.table)

    @property
    def model(self) -> str:
        """The model the case runs by default (``jaxsph run`` without ``--model``): ``"coupled"`` where
        it has a coupling interface (``[coupling] x_interface``), else ``"2d"`` or ``"3d"`` by its
        dimensions."""
        if self.coupling.get("x_interface") is not None:
            return "coupled"
        return f"{self.dimensions}d"

    @property
    def d(self) -> float:
        return self.particles["d"]

    def with_overrides(self, *, d: float | None = None, t_end: float | None = None, dimensions: int | None = None,
                       **physics) -> "Case":
        """A copy with particle size, end time, dimensions (a channel case only: its
        domain follows) or physics values replaced (validated)."""
        raw = self.raw
        if dimensions is not None and dimensions != self.dimensions:
            if self.channel_geometry is None:
                raise CaseError(f"dimensions = {dimensions}: only a channel case can change its dimensions "
                                "(its domain and walls follow from [channel])")
            raw["dimensions"] = dimensions
            raw["domain"] = {k: v for k, v in raw.get("domain", {}).items() if k not in ("x", "y", "z")}
        if d is not None:
            raw.setdefault("particles", {})["d"] = d
        if t_end is not None:
            if isinstance(t_end, bool) or not isinstance(t_end, (int, float)):
                raise CaseError(f"time.t_end: expected a number of seconds, got {type(t_end).__name__} {t_end!r}")
            tm = raw.setdefault("time", {})
            tm["t_end"] = t_end
            # a shorter run keeps at least one output interval
            if tm.get("output_interval", t_end) > t_end:
                tm["output_interval"] = t_end
        for k, v in physics.items():
            if v is not None:
                raw.setdefault("physics", {})[k] = v
        return case_from_dict(raw, path=self.path)

    def with_settings(self, settings) -> "Case":
        """A copy with ``TABLE.KEY=VALUE`` settings applied to its TOML and validated as a case
        file is (an unknown field or a value out of range is a CaseError naming it): VALUE in
        TOML (``coupling.direction="two-way"``, ``channel.downstream=wall`` -- a bare word is a
        string --, ``channel.width=[[0, 0.4], [20, 0.4]]``, ``time.output_interval=0.25``). A
        channel case's domain, where it came from the channel, comes from the new channel again
        (but for the axes a setting names, ``domain.x=[...]``); one set by hand stays."""
        raw = self.raw
        settings = list(settings)
        keys = [_setting(item) for item in settings]
        named = {field for table, field, _ in keys if table == "domain"}
        derived = self.channel_geometry is not None and _domain_is_the_channels(raw)
        for (table, field, value), item in zip(keys, settings):
            section = raw.setdefault(table, {})
            if table in LIST_SCHEMA or isinstance(section, list):
                raise CaseError(f"setting {item!r}: '{table}' is an array of tables ([[{table}]], one per "
                                f"{table.rstrip('s')} entry): --set changes the fields of tables; edit the "
                                "entries in the case file")
            if not isinstance(section, dict):
                raise CaseError(f"setting {item!r}: '{table}' is a value, not a table")
            section[field] = value
        if derived:  # the axes no setting names come from the channel again
            raw["domain"] = {k: v for k, v in raw.get("domain", {}).items()
                             if k not in ("x", "y", "z") or k in named}
        return case_from_dict(raw, path=self.path)

    def with_lattice(self, *, jitter: float | None = None, seed: int | None = None) -> "Case":
        """A copy whose initial lattice has another ``jitter`` (fraction of d) or ``seed``
        (validated): another realisation of the same case."""
        raw = self.raw
        part = raw.setdefault("particles", {})
        if jitter is not None:
            part["jitter"] = jitter
        if seed is not None:
            part["seed"] = seed
        return case_from_dict(raw, path=self.path)

    @functools.cached_property
    def channel_geometry(self):
        """The :class:`jaxsph.channels.Channel` of a channel case, else None."""
        if self.channel.get("width") is None and self.channel.get("bed") is None:
            return None
        return _channel(self.channel, self.d)

    @property
    def max_fluid_height(self) -> float:
        """Largest initial water depth (m): sets the default sound speed."""
        chan = self.channel_geometry
        if chan is not None:
            if not chan.planar:  # the highest level above the lowest bed
                return chan.top - chan.bed_range()[0]
            return max(chan.reservoir_depth, chan.tailwater_depth) + abs(chan.slope) * (chan.x_end - chan.x_start)
        return max(b["z"][1] - self.domain["z"][0] for b in self.fluid)

    @property
    def section_width(self):
        """The 2-D model's section width: a channel's b(x) as its (x, b) points, a box
        case's ``domain.width`` (m), or None where the case does not know it."""
        chan = self.channel_geometry
        if chan is not None:
            return None if chan.per_unit_width else chan.width
        return self.domain.get("width")

    @property
    def side_walls(self) -> str:
        """The 2-D model's side-wall friction ("width", "slab" or "off"), ``auto`` resolved:
        "width" where the width is known, else "off" (see :attr:`side_walls_note`); "off" in 3-D
        (walls are planes there)."""
        mode = self.physics["side_walls"]
        if self.dimensions == 3:
            return "off"
        if mode == "auto":
            return "width" if self.section_width is not None else "off"
        return mode

    @property
    def side_walls_note(self) -> str:
        """Why a 2-D case has no side-wall friction where ``auto`` chose it for lack of a width
        (empty otherwise): recorded in its results, and a warning where it has friction to lose."""
        if self.dimensions == 2 and self.physics["side_walls"] == "auto" and self.section_width is None:
            return ("physics.side_walls = \"auto\" without a width (domain.width): no side-wall friction, which "
                    "converges in d; the paper's walls at +-d/2 (side_walls = \"slab\") rub like 1/d, so their "
                    "result changes with d; give domain.width (m) for the tank's own walls")
        return ""

    def to_toml(self) -> str:
        return dump_toml(self.table)


def case_from_dict(raw: dict, path: str | None = None) -> Case:
    """Validate a parsed TOML table into a :class:`Case`."""
    if not isinstance(raw, dict):
        raise CaseError("a case must be a TOML table")
    top = {k: v for k, v in raw.items() if k not in SCHEMA and k not in LIST_SCHEMA}
    sections = {}
    for key in raw:
        if key in SCHEMA and key != "" and not isinstance(raw[key], dict):
            raise CaseError(f"'{key}' must be a table ([{key}]), got {raw[key]!r}")
    raw = _with_channel_domain(raw)
    for key, value in top.items():  # an unknown table is named with the tables there are
        if isinstance(value, (dict, list)) and not (isinstance(value, list) and not all(isinstance(v, dict)
                                                                                        for v in value)):
            tables = [f"[{k}]" for k in SCHEMA if k] + [f"[[{k}]]" for k in LIST_SCHEMA]
            raise CaseError(f"unknown table '{key}': accepted tables are {', '.join(tables)} (top-level keys: "
                            f"{', '.join(sorted(SCHEMA['']))})")
    base = _check_section("", SCHEMA[""], top)
    for name, schema in SCHEMA.items():
        if name:
            sections[name] = _check_section(f"{name}.", schema, raw.get(name, {}))
    lists = {}
    for name, schema in LIST_SCHEMA.items():
        items = raw.get(name, [])
        if not isinstance(items, list):
            raise CaseError(f"'{name}' must be an array of tables ([[{name}]])")
        lists[name] = [_check_section(f"{name}[{k}].", schema, it if isinstance(it, dict) else
                                      _raise(CaseError(f"{name}[{k}] must be a table")))
                       for k, it in enumerate(items)]
    if sections["neighbors"]["skin"] is None:
        sections["neighbors"]["skin"] = DEFAULT_SKIN[base["dimensions"]]
    case = Case(name=base["name"], dimensions=base["dimensions"], description=base["description"],
                source=base["source"], measurements=base["measurements"],
                reference=base["reference"], walls=freeze(lists["walls"]), fluid=freeze(lists["fluid"]),
                obstacles=freeze(lists["obstacles"]), path=path,
                table=freeze(raw), **{k: freeze(v) for k, v in sections.items()})
    _check_consistency(case)
    return case


def _setting(item: str) -> tuple:
    """(table, field, value) of a ``TABLE.KEY=VALUE`` setting (:meth:`Case.with_settings`)."""
    key, sep, value = str(item).partition("=")
    table, dot, field = key.strip().partition(".")
    if not (sep and dot and table and field) or "." in field:
        raise CaseError(f"setting {item!r}: expected TABLE.KEY=VALUE, e.g. coupling.direction=two-way or "
                        "channel.width=[[0, 0.4], [20, 0.4]]")
    value = value.strip()
    try:
        return table, field, tomllib.loads(f"v = {value}")["v"]
    except tomllib.TOMLDecodeError:
        if value and all(c.isalnum() or c in "_-+." for c in value):
            return table, field, value  # a bare word: a string
        raise CaseError(f"setting {item!r}: {value!r} is not a TOML value (a number, \"text\", true/false or "
                        "an array)") from None


def _domain_is_the_channels(raw: dict) -> bool:
    """Whether a channel case's [domain] x, y, z are those its channel gives (not set by hand)."""
    dom = raw.get("domain", {})
    base = {**raw, "domain": {k: v for k, v in dom.items() if k not in ("x", "y", "z")}}
    again = _with_channel_domain(base)["domain"]
    return all(np.allclose(np.asarray(dom[a], float), np.asarray(again.get(a, np.nan), float))
               for a in ("x", "y", "z") if a in dom)


def _with_channel_domain(raw: dict) -> dict:
    """A channel case may leave [domain] out: x, z (and y in 3-D) then come from the channel."""
    ch = raw.get("channel")
    if (not isinstance(ch, dict) or not isinstance(raw.get("particles"), dict) or "d" not in raw["particles"]
            or raw.get("dimensions") not in (2, 3) or isinstance(raw.get("dimensions"), bool)):
        return raw  # without d or valid dimensions the schema check names what is wrong
    section = _check_section("channel.", SCHEMA["channel"], ch)
    chan = _channel(section, _number(1e-4, 10.0)("particles.d", raw["particles"]["d"]))
    dom = dict(raw.get("domain", {}))
    for axis, interval in chan.domain(raw["dimensions"]).items():
        dom.setdefault(axis, interval)
    return {**raw, "domain": dom}


def _channel(section: dict, d: float):
    """The Channel of a schema-checked [channel] section (its errors as CaseError)."""
    with channel_errors():
        return channels.channel_from_dict(section, d)


@contextlib.contextmanager
def channel_errors():
    """A block in which a channel geometry's error (:class:`jaxsph.channels.ChannelError`)
    becomes a :class:`CaseError` (what a user of a case file sees)."""
    try:
        yield
    except channels.ChannelError as err:
        raise CaseError(str(err)) from None


def _raise(err):
    raise err


def _check_consistency(case: Case) -> None:
    """What the schema cannot check field by field: how the fields fit together (each step
    raises CaseError naming the field)."""
    for check in (_check_fluid_overlaps, _check_domain, _check_coupling, _check_channel, _check_fluid_blocks,
                  _check_obstacles, _check_walls_and_forces, _check_outputs, _check_time_and_physics):
        check(case)


def _check_fluid_overlaps(case: Case) -> None:
    """Fluid blocks may touch but not overlap; a reference solution's blocks exist."""
    for i, a in enumerate(case.fluid):
        for j in range(i + 1, len(case.fluid)):
            b = case.fluid[j]
            axes = [ax for ax in ("x", "y", "z") if a.get(ax) is not None and b.get(ax) is not None]
            if all(min(a[ax][1], b[ax][1]) - max(a[ax][0], b[ax][0]) > 1e-9 for ax in axes):
                raise CaseError(f"fluid[{i}] and fluid[{j}] overlap ({', '.join(f'{ax} {a[ax]} and {b[ax]}' for ax in axes)}): "
                                "their particles would lie on top of each other; blocks may touch but not overlap")
    need = {"ritter": 1, "stoker": 2}.get(case.reference, 0)
    if len(case.fluid) < need:
        raise CaseError(f"reference = {case.reference!r} reads the dam break from {need} [[fluid]] block(s) "
                        f"(the reservoir{' and the tailwater' if need == 2 else ''}); the case has {len(case.fluid)}")


def _check_domain(case: Case) -> None:
    """Domain: its axes, faces, width and side walls as the dimensions allow."""
    dim, dom = case.dimensions, case.domain
    if dim == 3 and dom["y"] is None:
        raise CaseError("domain.y is required for a 3-D case (dimensions = 3)")
    if dim == 2 and dom["y"] is not None:
        raise CaseError("domain.y must not be given for a 2-D case (the 2-D model is the x-z plane)")
    if dim == 2 and any(f.startswith("y_") for f in dom["walls"]):
        raise CaseError("domain.walls: y_lower/y_upper exist only in 3-D; the 2-D side walls are physics.side_walls")
    if dom.get("width") is not None:
        if dim == 3:
            raise CaseError("domain.width: only a 2-D case takes a width (a 3-D case's side walls are domain.y's faces)")
        if case.channel.get("width") is not None:
            raise CaseError("domain.width: a channel case's width is channel.width; remove domain.width")
    if dim == 2 and case.physics["side_walls"] == "width" and case.section_width is None:
        raise CaseError("physics.side_walls = \"width\" needs the width: give domain.width (m, the tank's width "
                        "across the plane) or use a [channel] case; or choose \"slab\" or \"off\"")
    if dom["periodic_x"] and any(f.startswith("x_") for f in dom["walls"]):
        raise CaseError("domain.walls: x_lower/x_upper cannot be walls when domain.periodic_x = true")


def _check_coupling(case: Case) -> None:
    """The coupled model's interfaces inside the channel."""
    chan = case.channel_geometry
    xi = case.coupling["x_interface"]
    if xi is not None:
        if chan is None:
            raise CaseError("coupling.x_interface: the coupled model needs a [channel] case")
        lo = chan.gate if chan.x_gate is not None else chan.x_start
        if not lo < xi < chan.x_end:
            raise CaseError(f"coupling.x_interface = {xi} m: accepted ({lo:.6g}, {chan.x_end:.6g}) m "
                            "(downstream of the gate, inside the channel)")
    xr = case.coupling["x_return"]
    if xr is not None:
        if xi is None:
            raise CaseError("coupling.x_return needs coupling.x_interface (the chain is 2-D -> 3-D -> 2-D)")
        from ..models.coupling import box_margin

        gap = 2.0 * box_margin(case.d, case.physics["h_over_d"], max(case.neighbors["skin"] or 0.0, DEFAULT_SKIN[3]))
        if not xi + gap <= xr < chan.x_end - gap:
            raise CaseError(f"coupling.x_return = {xr} m: accepted [{xi + gap:.6g}, {chan.x_end - gap:.6g}) m "
                            f"(two interface bands, {gap:.3g} m, from x_interface and from the channel's end)")


def _check_channel(case: Case) -> None:
    """A channel case: its water from [channel], its part in 3-D possible, inside the domain."""
    dim, dom, chan = case.dimensions, case.domain, case.channel_geometry
    xi, xr = case.coupling["x_interface"], case.coupling["x_return"]
    if chan is not None:
        if case.fluid:
            raise CaseError("a channel case fills its water from [channel] (reservoir_depth, tailwater_depth); "
                            "remove the [[fluid]] blocks")
        if dim == 3:
            with channel_errors():
                if xi is None:
                    chan.walls(3)  # refuses what 3-D cannot do yet, with the reason
                else:  # only the coupled model's 3-D part must be possible in 3-D
                    from ..models.coupling import box_margin

                    skin = case.neighbors["skin"]
                    chan.part(xi, xr, box_margin(case.d, case.physics["h_over_d"], skin)).walls(3)
        for a, (lo, hi) in chan.domain(dim).items():
            if lo < dom[a][0] - 1e-9 or hi > dom[a][1] + 1e-9:
                raise CaseError(f"domain.{a} = {dom[a]} does not hold the channel's {a} range [{lo:.6g}, {hi:.6g}]")
        if any(f.startswith("x_") or f == "z_lower" for f in dom["walls"]):
            raise CaseError("domain.walls: a channel makes its own bed and end walls; list only other faces here")
    elif not case.fluid:
        raise CaseError("at least one [[fluid]] block is required")


def _check_fluid_blocks(case: Case) -> None:
    """Each fluid block inside the domain, thicker than a particle, its velocity of the dimensions."""
    dim = case.dimensions
    for k, block in enumerate(case.fluid):
        _check_box(f"fluid[{k}]", block, case)
        if block["velocity"] is not None and len(block["velocity"]) != dim:
            raise CaseError(f"fluid[{k}].velocity must have {dim} components")


def _check_box(field: str, box: dict, case: Case, note: str = "", note_2d: str = "") -> None:
    """A box (a fluid block, an obstacle): y given exactly in 3-D, inside the domain, at least
    one particle thick along every axis."""
    dim, dom = case.dimensions, case.domain
    if dim == 3 and box["y"] is None:
        raise CaseError(f"{field}.y is required in 3-D")
    if dim == 2 and box["y"] is not None:
        raise CaseError(f"{field}.y must not be given in 2-D{note_2d}")
    for a in (["x", "y", "z"] if dim == 3 else ["x", "z"]):
        lo, hi = box[a]
        if lo < dom[a][0] - 1e-12 or hi > dom[a][1] + 1e-12:
            raise CaseError(f"{field}.{a} = [{lo}, {hi}] lies outside domain.{a} = {dom[a]}{note}")
        if hi - lo < case.d * (1 - 1e-9):
            raise CaseError(f"{field}.{a} = [{lo}, {hi}] is thinner than one particle (d = {case.d} m)")


def _boxes_overlap(a, b, axes) -> bool:
    """Whether two boxes (dicts of [lower, upper] per axis) share a volume (touching is not overlap)."""
    return all(min(a[ax][1], b[ax][1]) - max(a[ax][0], b[ax][0]) > 1e-9 for ax in axes)


OBSTACLE_PERIODIC_MARGIN = 4.0  # in d: an obstacle's kernel support (2h, h <= 2d) stays off a periodic end


def _check_obstacles(case: Case) -> None:
    """Each obstacle inside the domain (in a channel, inside its width), at least one particle
    thick, apart from the fluid blocks, the other obstacles and a periodic end."""
    dim, dom, d = case.dimensions, case.domain, case.d
    axes = ["x", "y", "z"] if dim == 3 else ["x", "z"]
    chan = case.channel_geometry
    for k, ob in enumerate(case.obstacles):
        field = f"obstacles[{k}]" + (f" ('{ob['name']}')" if ob["name"] else "")
        _check_box(field, ob, case, note=": an obstacle stands inside the domain",
                   note_2d=" (a 2-D obstacle is a rectangle in the x-z plane)")
        if chan is not None and dim == 3:
            xs = np.linspace(ob["x"][0], ob["x"][1], 65)
            half = 0.5 * float(np.min(chan.width_at(xs)))
            if ob["y"][0] < -half - 1e-12 or ob["y"][1] > half + 1e-12:
                raise CaseError(f"{field}.y = {list(ob['y'])} lies outside the channel, whose width is "
                                f"{2 * half} m over x = {list(ob['x'])}: accepted within [{-half}, {half}]")
        if dom["periodic_x"]:
            margin = OBSTACLE_PERIODIC_MARGIN * d
            if ob["x"][0] < dom["x"][0] + margin or ob["x"][1] > dom["x"][1] - margin:
                raise CaseError(f"{field}.x = {list(ob['x'])}: with domain.periodic_x an obstacle keeps "
                                f"{margin} m (4 d) from the periodic ends, accepted within "
                                f"[{dom['x'][0] + margin}, {dom['x'][1] - margin}]")
        for j, block in enumerate(case.fluid):
            if _boxes_overlap(ob, block, axes):
                raise CaseError(f"{field} overlaps fluid[{j}]: the water cannot start inside a solid; "
                                "make the fluid block end at the obstacle's face")
        for j in range(k):
            if _boxes_overlap(ob, case.obstacles[j], axes):
                raise CaseError(f"{field} overlaps obstacles[{j}]: obstacles may touch but not overlap")


def _check_walls_and_forces(case: Case) -> None:
    """Extra walls and the body force: vectors of the dimensions."""
    dim = case.dimensions
    for k, wall in enumerate(case.walls):
        for key in ("point", "normal"):
            if len(wall[key]) != dim:
                raise CaseError(f"walls[{k}].{key} must have {dim} components")
        if all(c == 0 for c in wall["normal"]):
            raise CaseError(f"walls[{k}].normal must be a non-zero vector")
    bf = case.physics["body_force"]
    if bf is not None and len(bf) != dim:
        raise CaseError(f"physics.body_force must have {dim} components")


def _check_outputs(case: Case) -> None:
    """Profiles, sections and gauges inside the domain."""
    dim, dom = case.dimensions, case.domain
    out = case.output
    if out["profile_x"] is not None:
        lo, hi = out["profile_x"]
        if lo < dom["x"][0] or hi > dom["x"][1]:
            raise CaseError(f"output.profile_x = {out['profile_x']} lies outside domain.x = {dom['x']}")
    for k, xs in enumerate(out["sections"]):
        if not dom["x"][0] <= xs <= dom["x"][1]:
            raise CaseError(f"output.sections[{k}] = {xs} m lies outside domain.x = {dom['x']}")
    for gname, pos in out["gauges"].items():
        pos = [pos] if isinstance(pos, (int, float)) and not isinstance(pos, bool) else pos
        pos = _vector(1, 2)(f"output.gauges.{gname}", pos)
        if dim == 2 and len(pos) != 1:
            raise CaseError(f"output.gauges.{gname}: a 2-D gauge is one x coordinate")
        if not dom["x"][0] <= pos[0] <= dom["x"][1]:
            raise CaseError(f"output.gauges.{gname}: x = {pos[0]} lies outside domain.x = {dom['x']}")
        if dim == 3 and len(pos) == 2 and not dom["y"][0] <= pos[1] <= dom["y"][1]:
            raise CaseError(f"output.gauges.{gname}: y = {pos[1]} lies outside domain.y = {dom['y']}")


def _check_time_and_physics(case: Case) -> None:
    """At least one output interval; a sound speed where gravity cannot set it."""
    if case.time["output_interval"] > case.time["t_end"]:
        raise CaseError(f"time.output_interval = {case.time['output_interval']} exceeds time.t_end = {case.time['t_end']}")
    if case.physics["gravity"] == 0 and case.physics["sound_speed"] == 0:
        raise CaseError("physics.sound_speed must be given (> 0) when physics.gravity = 0")


def gauge_positions(case: Case) -> tuple[list[str], np.ndarray]:
    """Gauge names and horizontal positions (G, D-1); 3-D gauges default to y = 0."""
    names, pos = [], []
    for gname, p in case.output["gauges"].items():
        p = [float(p)] if isinstance(p, (int, float)) else [float(x) for x in p]
        if case.dimensions == 3 and len(p) == 1:
            p = p + [0.0]
        names.append(gname)
        pos.append(p)
    return names, np.asarray(pos, float).reshape(len(names), case.dimensions - 1)


def read_toml(path, *, what: str = "file", error: type = CaseError) -> dict:
    """The table of a TOML file; a missing file, a folder, text that is not UTF-8 or malformed
    TOML raise ``error`` with the path and what is wrong."""
    p = Path(path)
    if not p.exists():
        raise error(f"{what} not found: {p}")
    if p.is_dir():
        raise error(f"{p}: is a folder; give a {what} (.toml)")
    try:
        return tomllib.loads(p.read_text(encoding="utf-8-sig"))  # a byte-order mark (some editors write one) is no statement
    except tomllib.TOMLDecodeError as err:
        raise error(f"{p}: malformed TOML: {err}") from None
    except UnicodeDecodeError as err:
        raise error(f"{p}: not UTF-8 text (byte {err.start}); TOML files are UTF-8") from None
    except OSError as err:
        raise error(f"{p}: cannot be read: {err.strerror}") from None


def load_case(path_or_name: str | os.PathLike) -> Case:
    """Load a TOML case file, or a built-in case by name (see :func:`builtin_cases`)."""
    p = Path(path_or_name)
    if not p.suffix == ".toml" and not p.exists():
        builtins = builtin_cases()
        if str(path_or_name) not in builtins:
            raise CaseError(f"unknown case '{path_or_name}': give a .toml file or one of {', '.join(sorted(builtins))}")
        p = builtins[str(path_or_name)]
    raw = read_toml(p, what="case file")
    try:
        return case_from_dict(raw, path=str(p))
    except CaseError as err:
        raise CaseError(f"{p}: {err}") from None


def data_dir() -> Path:
    """The project's data/ folder (source checkout or editable install), or $JAXSPH_DATA."""
    env = os.environ.get("JAXSPH_DATA")
    if env:
        return Path(env)
    return Path(__file__).resolve().parents[2] / "data"


def builtin_cases() -> dict[str, Path]:
    """Built-in case names -> TOML paths (data/cases/NAME.toml, data/rajar/NAME.toml)."""
    found = sorted((data_dir() / "cases").glob("*.toml")) + sorted((data_dir() / "rajar").glob("*.toml"))
    return {p.stem: p for p in found}


def dump_toml(raw: dict) -> str:
    """Minimal TOML writer for case tables (provenance attribute of results)."""
    lines = []

    def val(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return '"' + v.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n") + '"'
        if isinstance(v, list):
            return "[" + ", ".join(val(x) for x in v) + "]"
        if isinstance(v, dict):
            return "{ " + ", ".join(f"{k} = {val(x)}" for k, x in v.items()) + " }"
        return repr(v)

    for k, v in raw.items():
        if not isinstance(v, (dict, list)) or (isinstance(v, list) and not (v and isinstance(v[0], dict))):
            lines.append(f"{k} = {val(v)}")
    for k, v in raw.items():
        if isinstance(v, dict):
            lines.append(f"\n[{k}]")
            lines += [f"{kk} = {val(vv)}" for kk, vv in v.items()]
        elif isinstance(v, list) and v and isinstance(v[0], dict):
            for item in v:
                lines.append(f"\n[[{k}]]")
                lines += [f"{kk} = {val(vv)}" for kk, vv in item.items()]
    return "\n".join(lines) + "\n"


def schema_rows() -> list[tuple[str, str, str, str, str]]:
    """Every case field as (field, accepted, default, units, meaning), from the validators
    themselves (:data:`SCHEMA`, :data:`LIST_SCHEMA`)."""
    rows = []
    for sec, schema in list(SCHEMA.items()) + [(f"[[{k}]]", v) for k, v in LIST_SCHEMA.items()]:
        for key, (check, default, units, meaning) in schema.items():
            doc = getattr(check, "doc", check.__name__.strip("_"))
            dflt = "required" if default is REQUIRED else "none" if default is None else json.dumps(default)
            if (sec, key) == ("neighbors", "skin"):
                dflt = ", ".join(f"{v} ({k}-D)" for k, v in DEFAULT_SKIN.items())
            elif sec == "channel" and key == "width":
                dflt = "required in a channel case without channel.bed"
            rows.append(((sec + "." if sec else "") + key, doc, dflt, units, meaning))
    return rows


def schema_table(rows, markdown: bool = False) -> str:
    """Rows of (field, accepted, default, units, meaning) as a Markdown table, or as aligned text
    with each meaning on the lines below its field (``jaxsph schema``)."""
    if markdown:
        cell = lambda v: str(v).replace("|", "\\|")
        out = ["| field | accepted | default | units | meaning |", "|---|---|---|---|---|"]
        return "\n".join(out + [f"| `{f}` | {cell(a)} | {cell(d)} | {cell(u)} | {cell(m)} |"
                                for f, a, d, u, m in rows])
    import textwrap

    wf = max(len(r[0]) for r in rows)
    wa = min(30, max(len(r[1]) for r in rows))
    out = [f"{'field':{wf}s}  {'accepted':{wa}s}  default  [units]"]
    for f, a, d, u, m in rows:
        out.append(f"{f:{wf}s}  {a:{wa}s}  {d}" + (f"  [{u}]" if u else ""))
        out += textwrap.wrap(m, 96, initial_indent="    ", subsequent_indent="    ")
    return "\n".join(out)


def describe_schema(markdown: bool = False) -> str:
    """Every case field with what it accepts, its default, its units and its meaning
    (``jaxsph schema``; ``markdown``: the table docs/guide.md shows)."""
    return schema_table(schema_rows(), markdown)
