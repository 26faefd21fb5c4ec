"""Channels: a sloping bed, a width b(x) symmetric about the axis, an upstream end wall,
a dam gate, and a downstream end that is a wall or an open outflow (paper section 2).

Coordinates: x along the channel (m), z up (m), y across (3-D, m, axis at y = 0).
The bed is the plane z_bed(x) = -slope (x - x_gate) (the bed is at z = 0 under the
gate, and falls downstream for slope > 0), or a piecewise-linear profile ``bed`` of
(x, z) points (a sill, a hump, reaches of different slope). In the SPH models a profiled bed is
the horizontal plane through its lowest point (the *cap*) and, above it, one solid block per
segment between the segment's plane and the cap (:mod:`jaxsph.wall_blocks`, the blocks of a
width step turned into the x-z plane; :meth:`Channel.bed_blocks`): the kernel volume behind
the bed, its convex and concave kinks included, is then exact, and friction and the tangential
support act on each segment's face weighted by the part of the block the particle sees. The
width table is a list of (x, b) points, piecewise linear in
between; a repeated x is a sudden step (an expansion or a contraction at that x). A
channel given by its bed alone has no width: it is per unit width, without side walls
(the 1-D and 2-D models).

Initial water: the reservoir from the upstream end to the gate with a level surface at
``reservoir_depth`` above the bed at the gate (the depth "just above the dam" of the
paper's Table 1), and a tailwater below the gate (from ``tailwater_x``, default the gate)
with a level surface at ``tailwater_depth`` above the bed just below the gate (0: dry bed);
over a profiled bed each column holds the water between its bed and the level. ``fill = "level"``
(default): a column of local depth D holds round(D/d) particles, their centres at
(k + 1/2) d above the bed, so its top lies within d/2 of the level surface and the volume
is right to within half a layer. ``fill = "cells"``: every lattice cell the water reaches
into is filled, ceil(D/d) particles, the layout Table 2's particle counts imply (case 1:
10 layers at d = 0.039 m for H = 0.389 m, ~20 at d = 0.02 m; the nearest whole layer
gives 19 there and 8 % too few particles); its volume is up to one cell per column too
large and its surface up to d above the level (documented in data/rajar/README.md).

The 2-D model is the width-averaged x-z plane: b(x) enters its side-wall friction and
its dynamics (:mod:`jaxsph.width`; a coupled model's 2-D set: the friction only) and the
coupling. In 3-D the side
walls follow b(x) where it steps: plane walls at the widest reach's +-b_max/2 and solid
blocks beside the narrower reaches (:mod:`jaxsph.wall_blocks`); where the width tapers
linearly, the blocks' side faces are vertical planes at an angle to x (a taper lies between
reaches of constant width).
"""
from __future__ import annotations

import dataclasses

import numpy as np

from ..physics import eos


class ChannelError(ValueError):
    """A channel definition that cannot be used; the message names the field."""


@dataclasses.dataclass(frozen=True)
class Channel:
    """A validated channel (lengths in m, slope dimensionless).

    width: ((x, b), ...) with x non-decreasing, each x at most twice (a step), b > 0.
    downstream: "wall" or "outflow". outflow_x: particles beyond it leave (outflow).
    """

    width: tuple
    slope: float = 0.0
    x_gate: float | None = None
    reservoir_depth: float = 0.0
    tailwater_depth: float = 0.0
    downstream: str = "wall"
    outflow_x: float | None = None
    fill_layers: str = "level"
    bed_points: tuple | None = None  # ((x, z), ...): a piecewise-linear bed (None: the plane of slope)
    per_unit_width: bool = False  # no width given: per metre of width, no side walls
    tailwater_x: float | None = None  # where the tailwater begins (None: the gate)
    # A coupled model's part of the channel (jaxsph.coupling): it owns the water in
    # [reach_lo, reach_hi) and sees the channel margin m beyond either cut end; a cut
    # end has no end wall. None: the whole channel.
    reach_lo: float | None = None
    reach_hi: float | None = None
    reach_margin: float = 0.0

    # --- geometry ---------------------------------------------------------------
    @property
    def x_start(self) -> float:
        return float(self.width[0][0])

    @property
    def x_end(self) -> float:
        return float(self.width[-1][0])

    @property
    def gate(self) -> float:
        return self.x_start if self.x_gate is None else float(self.x_gate)

    @property
    def max_width(self) -> float:
        return max(float(b) for _, b in self.width)

    def part(self, lo: float | None, hi: float | None, margin: float) -> "Channel":
        """The part of the channel a coupled model simulates: water in [lo, hi) (None:
        to the channel's end), the box ``margin`` (m) beyond a cut end, no wall there."""
        for v in (lo, hi):
            if v is not None and not self.x_start < v < self.x_end:
                raise ChannelError(f"coupling: the interface x = {v} m lies outside the channel "
                                   f"({self.x_start}, {self.x_end}) m")
        return dataclasses.replace(self, reach_lo=lo, reach_hi=hi, reach_margin=float(margin))

    @property
    def box_x(self) -> tuple:
        """x range (m) of this (part of the) channel's domain."""
        lo = self.x_start if self.reach_lo is None else max(self.x_start, self.reach_lo - self.reach_margin)
        hi = self.x_end if self.reach_hi is None else min(self.x_end, self.reach_hi + self.reach_margin)
        return lo, hi

    def bed(self, x):
        """Bed elevation z_bed(x) (m): the profile's, linear between its points and constant
        beyond them, or the plane of ``slope``."""
        if self.bed_points is not None:
            xs, zs = zip(*self.bed_points)
            return np.interp(np.asarray(x, float), np.asarray(xs, float), np.asarray(zs, float))
        return -self.slope * (np.asarray(x, float) - self.gate)

    @property
    def planar(self) -> bool:
        """Whether the bed is one plane (no blocks on the bed in the SPH models)."""
        return self.bed_points is None

    def bed_blocks(self, dim: int) -> list:
        """The SPH models' solid blocks of a profiled bed (:mod:`jaxsph.wall_blocks`; empty for a
        plane bed): for each segment of the profile that stands above the cap (the horizontal
        plane z = the lowest bed, the bed plane :meth:`walls` makes), the block between the
        segment's plane (its face, normal up into the water) and the cap over the segment's x
        range. Beyond the profile's first and last points the bed is level at their heights. A
        block that reaches an end wall ends at the wall's plane, so that no region is behind
        both (the wall's half-space and the block are disjoint: no corner between them is
        counted, :func:`jaxsph.walls.wall_geometry`); where the box ends at a coupled model's cut
        the block runs on along its face. Consecutive segments meet without end faces (the bed is
        continuous), so a kink's convex or concave corner is the two blocks' exact volumes."""
        from ..physics.wall_blocks import Block

        if self.bed_points is None:
            return []
        z_cap = self.bed_range()[0]
        lo, hi = self.box_x
        wall_lo = self.reach_lo is None  # the upstream end wall
        wall_hi = self.reach_hi is None and self.downstream == "wall"
        pts = [(-np.inf, self.bed_points[0][1])] + list(self.bed_points) + [(np.inf, self.bed_points[-1][1])]
        along = lambda v: tuple([v] + [0.0] * (dim - 1))
        out = []
        for (x0, z0), (x1, z1) in zip(pts[:-1], pts[1:]):
            if x1 <= lo or x0 >= hi or max(z0, z1) <= z_cap + 1e-12:
                continue  # outside the box, or the cap itself
            if np.isinf(x0) or np.isinf(x1):  # a level extension: the face is z = z0 (z1)
                slope, z_ref, x_ref = 0.0, (z1 if np.isinf(x0) else z0), 0.0
            else:
                slope, z_ref, x_ref = (z1 - z0) / (x1 - x0), z0, x0
            norm = float(np.hypot(1.0, slope))
            normal = [-slope / norm] + [0.0] * (dim - 2) + [1.0 / norm]  # up, into the water
            face = (tuple(normal), float((z_ref - slope * x_ref) / norm))  # n . r = c on the segment's line
            cap = (tuple([0.0] * (dim - 1) + [1.0]), float(z_cap))
            start = lo if (x0 <= lo and wall_lo) else (None if x0 <= lo else x0)
            end = hi if (x1 >= hi and wall_hi) else (None if x1 >= hi else x1)
            out.append(Block(face=face, lo=None if start is None else (along(1.0), float(start)),
                             hi=None if end is None else (along(1.0), float(end)), cap=cap,
                             lo_face=False, hi_face=False))
        return out

    def bed_range(self) -> tuple:
        """(lowest, highest) bed elevation over the channel (m)."""
        xs = [self.x_start, self.x_end] + ([p[0] for p in self.bed_points] if self.bed_points else [])
        z = self.bed(np.asarray(xs, float))
        return float(np.min(z)), float(np.max(z))

    def width_at(self, x, side: str = "downstream"):
        """b(x) (m); at a step, the width on the given side ("downstream" or "upstream")."""
        xs = np.array([p[0] for p in self.width], float)
        bs = np.array([p[1] for p in self.width], float)
        return _interp_side(x, xs, bs, "right" if side == "downstream" else "left")

    @property
    def constant_width(self) -> bool:
        return len({float(b) for _, b in self.width}) == 1

    def surface(self):
        """Level-surface elevations (reservoir, tailwater) (m); None where dry."""
        res = float(self.bed(self.gate)) + self.reservoir_depth if self.reservoir_depth > 0 else None
        tail = float(self.bed(self.gate)) + self.tailwater_depth if self.tailwater_depth > 0 else None
        return res, tail

    def initial_surface(self, x):
        """(..) the initial level surface above ``x`` (m; NaN where the channel starts dry:
        the reservoir upstream of the gate, the tailwater from ``tailwater_x``)."""
        x = np.asarray(x, float)
        res, tail = self.surface()
        start = self.gate if self.tailwater_x is None else self.tailwater_x
        up = np.full(x.shape, np.nan if res is None else res)
        down = np.where(x >= start, np.nan if tail is None else tail, np.nan)
        return np.where(x < self.gate, up, down)

    @property
    def top(self) -> float:
        """Highest initial water surface (m)."""
        res, tail = self.surface()
        return max(v for v in (res, tail, self.bed_range()[1]) if v is not None)

    # --- the bounding box and the walls ------------------------------------------
    def domain(self, dim: int, headroom: float = 2.0) -> dict:
        """Domain intervals: x over the channel, z from the lowest bed to 1 + ``headroom``
        times the highest surface above it, y over the widest section.

        Why 2: a dam-break front moves at up to 2 sqrt(g H), whose kinetic energy lifts
        water 2 H; splashes of that height (side-wall reflections meeting on the axis
        below an expansion) were measured to leave a box of 1 + 1 times H."""
        z_lo = self.bed_range()[0]
        z_hi = float(z_lo + (1.0 + headroom) * (self.top - z_lo))
        out = {"x": [float(v) for v in self.box_x], "z": [z_lo, z_hi]}  # plain floats: written to TOML
        if dim == 3:
            out["y"] = [float(-0.5 * self.max_width), float(0.5 * self.max_width)]
        return out

    def walls(self, dim: int) -> list:
        """(name, point, normal) of the bed, the end walls and (3-D) the side walls (all with friction)."""
        if dim == 3 and self.per_unit_width:
            raise ChannelError("channel.width: the 3-D model needs the channel's width; without it the channel "
                               "runs per unit width in the 2-D and 1-D models")
        if not self.planar and dim == 3 and len({b for r in self.reaches() for b in r[2:]}) > 1:
            raise ChannelError("channel.bed with a width that changes (channel.width): in 3-D the bed's blocks and "
                               "the width's would meet in corners the model does not count; give a constant width "
                               "(in a coupled case: over its 3-D part), or use the 2-D model (--model 2d) or the "
                               "1-D model (--model 1d)")
        planes = []
        zero = [0.0] * dim
        bed_n, bed_p = list(zero), list(zero)
        if self.planar:
            bed_n[0], bed_n[-1] = self.slope, 1.0
            bed_p[0] = self.gate
        else:  # a profiled bed: the cap through its lowest point, its segments blocks (bed_blocks)
            bed_n[-1], bed_p[-1] = 1.0, self.bed_range()[0]
        planes.append(("bed", bed_p, bed_n))
        if self.reach_lo is None:
            up_p, up_n = list(zero), list(zero)
            up_p[0], up_n[0] = self.x_start, 1.0
            planes.append(("upstream end", up_p, up_n))
        if self.downstream == "wall" and self.reach_hi is None:
            dn_p, dn_n = list(zero), list(zero)
            dn_p[0], dn_n[0] = self.x_end, -1.0
            planes.append(("downstream end", dn_p, dn_n))
        if dim == 3:
            half = 0.5 * max(max(b0, b1) for _, _, b0, b1 in self.reaches())
            planes.append(("side y-", [0.0, -half, 0.0], [0.0, 1.0, 0.0]))
            planes.append(("side y+", [0.0, half, 0.0], [0.0, -1.0, 0.0]))
        return planes

    def reaches(self) -> list:
        """(x0, x1, b0, b1) of the reaches inside this part's box, the width going linearly
        from b0 to b1 (3-D: a tapered reach may not reach the box's ends, where its side
        walls would meet an end wall or a cut at an angle)."""
        lo, hi = self.box_x
        out = []
        for (x0, b0), (x1, b1) in zip(self.width[:-1], self.width[1:]):
            if x1 <= lo or x0 >= hi or x1 == x0:
                continue
            if b1 != b0 and (x0 < lo + 1e-12 or x1 > hi - 1e-12):
                where = "start" if x0 < lo + 1e-12 else "end"
                raise ChannelError(
                    f"channel.width: the width tapers from {b0} m at x = {x0} m to {b1} m at x = {x1} m, up to the "
                    f"{where} of the {'channel' if self.reach_lo is None and self.reach_hi is None else 'coupled part'}"
                    f" ({lo} to {hi} m); in 3-D a taper lies between reaches of constant width: add a point of "
                    "constant width at that end, or use the 2-D model (--model 2d)")
            out.append((max(x0, lo), min(x1, hi), float(b0), float(b1)))
        return out

    def blocks(self) -> list:
        """The solid blocks beside the narrower and the tapered reaches (3-D;
        :mod:`jaxsph.wall_blocks`): a tapered reach's side faces are vertical planes at an
        angle to x; where two blocks meet at the same width (a change of taper) their end
        planes are not faces."""
        from ..physics.wall_blocks import Block

        reach = self.reaches()
        b_max = max(max(b0, b1) for _, _, b0, b1 in reach)
        lo, hi = self.box_x
        out = []
        kept = [r for r in reach if min(r[2], r[3]) < b_max]
        for x0, x1, b0, b1 in kept:
            slope = 0.5 * (b1 - b0) / (x1 - x0)  # of the y+ wall, y = b(x) / 2
            norm = float(np.hypot(1.0, slope))
            # no end face where the next block (or the one before) continues at the same width,
            # nor where the block ends at the widest width (a taper reaching it)
            up = any(abs(r[1] - x0) < 1e-12 and abs(r[3] - b0) < 1e-12 for r in kept)
            down = any(abs(r[0] - x1) < 1e-12 and abs(r[2] - b1) < 1e-12 for r in kept)
            for side in (-1.0, 1.0):
                face = ((slope / norm, -side / norm, 0.0), (slope * x0 - 0.5 * b0) / norm)
                cap = ((0.0, -side, 0.0), -0.5 * b_max)
                out.append(Block(face=face, lo=((1.0, 0.0, 0.0), x0) if x0 > lo else None,
                                 hi=((1.0, 0.0, 0.0), x1) if x1 < hi else None, cap=cap,
                                 lo_face=not up and b0 < b_max, hi_face=not down and b1 < b_max))
        return out

    def tapered(self, x) -> np.ndarray:
        """Whether the width tapers (changes linearly) at ``x`` (bool array)."""
        x = np.atleast_1d(np.asarray(x, float))
        out = np.zeros(x.shape, bool)
        for (x0, b0), (x1, b1) in zip(self.width[:-1], self.width[1:]):
            if x1 > x0 and b1 != b0:
                out |= (x > x0) & (x < x1)
        return out

    def across(self, x: float, d: float) -> tuple:
        """(ny, dy): the 3-D fill's particles across the width at column ``x`` and their
        spacing (m). Where the width is constant the lattice's, floor(b/d) at d (the water
        d/2 or more from the walls); where it tapers, round(b/d) spread over b (dy within
        d (1 +- 1/(2 ny))), so that the outer particles stand dy/2 from the oblique walls as
        they stand d/2 from a wall along x: the lattice does not fit a wall at an angle, and
        a gap up to d (the floor rule's) pulls the particles beside it towards the wall
        (measured 10 m/s^2 in a 0.2 -> 0.12 m taper at d = 0.01 m, 1.8 m/s^2 with d/2)."""
        b = float(self.width_at(x))
        if self.tapered(x)[0]:
            ny = max(1, int(round(b / d)))
            return ny, b / ny
        return int(np.floor(b / d + 1e-9)), d

    # --- the initial water ----------------------------------------------------------
    def _columns(self, d: float):
        """The lattice's wet columns: (x, bed z, layers) each (m, m, whole layers)."""
        res, tail = self.surface()
        # columns counted from the gate both ways, so the water's faces lie on the gate
        up = self.gate - (np.arange(int(np.floor((self.gate - self.x_start) / d + 1e-9))) + 0.5) * d
        down = self.gate + (np.arange(int(np.floor((self.x_end - self.gate) / d + 1e-9))) + 0.5) * d
        cols = np.concatenate([up[::-1], down])
        if self.downstream == "outflow" and self.outflow_x is not None:
            cols = cols[cols < self.outflow_x]
        if self.reach_lo is not None:
            cols = cols[cols >= self.reach_lo]
        if self.reach_hi is not None:
            cols = cols[cols < self.reach_hi]
        for x in cols:
            surf = float(self.initial_surface(x))
            if not np.isfinite(surf):
                continue
            zb = float(self.bed(x))
            if self.fill_layers == "cells":  # every cell the water reaches into (the paper's Table 2 counts)
                layers = int(np.ceil((surf - zb) / d - 1e-9))
            else:  # the nearest whole layer: the top within d/2 of the level surface
                layers = int(np.floor((surf - zb) / d + 0.5))
            if layers > 0:
                yield float(x), zb, layers

    def count(self, dim: int, d: float) -> int:
        """How many particles :meth:`fill` makes, without making them (before a case too large
        for memory is allocated)."""
        return sum(layers * (1 if dim == 2 else self.across(x, d)[0]) for x, _, layers in self._columns(d))

    def fill(self, dim: int, d: float, *, rho0: float, c_s: float, gamma: float, g: float):
        """Positions (n, D), densities (n,) at rest and hydrostatic, and the volume each
        2-D particle stands for across the width (n,) (m: b(x) per unit d of width)."""
        res, tail = self.surface()
        pos = []
        for x, zb, layers in self._columns(d):
            z = zb + (np.arange(layers) + 0.5) * d
            if dim == 2:
                pos.append(np.stack([np.full(layers, x), z], -1))
            else:
                ny, dy = self.across(x, d)
                y = (np.arange(ny) - 0.5 * (ny - 1)) * dy  # centred on the axis
                yy, zz = np.meshgrid(y, z, indexing="ij")
                pos.append(np.stack([np.full(yy.size, x), yy.ravel(), zz.ravel()], -1))
        if not pos:
            if self.reach_lo is not None or self.reach_hi is not None:  # a dry part of a coupled run
                return np.zeros((0, dim)), np.zeros(0)
            raise ChannelError("channel: no water (reservoir_depth and tailwater_depth are both 0)")
        pos = np.concatenate(pos)
        surf = np.where(pos[:, 0] < self.gate, res if res is not None else 0.0, tail if tail is not None else 0.0)
        rho = np.asarray(eos.hydrostatic_density(surf - pos[:, -1], rho0, c_s, gamma, g, xp=np))
        return pos, rho


def _interp_side(x, xs, bs, side):
    """Piecewise-linear b(x) where a repeated x is a step: ``side`` "right" takes the
    downstream value there, "left" the upstream one (constant beyond the table)."""
    x = np.asarray(x, float)
    i = np.clip(np.searchsorted(xs, x, side=side) - 1, 0, len(xs) - 2)
    x0, x1 = xs[i], xs[i + 1]
    frac = np.clip(np.where(x1 > x0, (x - x0) / np.where(x1 > x0, x1 - x0, 1.0), 0.0), 0.0, 1.0)
    return bs[i] + (bs[i + 1] - bs[i]) * frac


def _bed_points(raw: dict) -> tuple | None:
    """The ``channel.bed`` table checked: at least two points, x increasing, z finite."""
    bed = raw.get("bed")
    if bed is None:
        return None
    if len(bed) < 2:
        raise ChannelError("channel.bed: at least two (x, z) points are needed, e.g. [[0.0, 0.0], [38.0, 0.0]]")
    for k in range(1, len(bed)):
        if not float(bed[k][0]) > float(bed[k - 1][0]):
            raise ChannelError(f"channel.bed[{k}]: x = {bed[k][0]} m does not increase from the point before it "
                               f"({bed[k - 1][0]} m); the bed's x must increase strictly")
    if raw.get("slope", 0.0):
        raise ChannelError("channel.slope and channel.bed: give one (a profiled bed carries its own slope)")
    return tuple((float(x), float(z)) for x, z in bed)


def channel_from_dict(raw: dict, d: float) -> Channel:
    """Validate the ``[channel]`` table (already type-checked by the case schema)."""
    bed = _bed_points(raw)
    width = raw["width"]
    per_unit_width = width is None
    if per_unit_width:  # a channel known by its bed alone: per metre of width, over the bed's extent
        if bed is None:
            raise ChannelError("missing required field 'channel.width' (or channel.bed: a channel per unit width)")
        width = [[bed[0][0], 1.0], [bed[-1][0], 1.0]]
    if len(width) < 2:
        raise ChannelError("channel.width: at least two (x, b) points are needed, e.g. [[0.0, 0.4], [60.0, 0.4]]")
    xs = [float(p[0]) for p in width]
    for k, (x, b) in enumerate(width):
        if not b > 0:
            raise ChannelError(f"channel.width[{k}] = [{x}, {b}]: the width must be > 0 m")
        if k and x < xs[k - 1]:
            raise ChannelError(f"channel.width[{k}]: x = {x} m is upstream of the point before it ({xs[k - 1]} m); "
                               "points must be in increasing x (a repeated x is a sudden step)")
        if k >= 2 and x == xs[k - 1] == xs[k - 2]:
            raise ChannelError(f"channel.width[{k}]: x = {x} m appears three times; a step has two points")
    if xs[-1] - xs[0] < 4 * d:
        raise ChannelError(f"channel.width: the channel ({xs[0]} to {xs[-1]} m) is shorter than 4 d = {4 * d} m")
    gate = raw.get("x_gate")
    if gate is not None and not xs[0] < gate < xs[-1]:
        raise ChannelError(f"channel.x_gate = {gate} m lies outside the channel: accepted ({xs[0]}, {xs[-1]}) m")
    if raw["reservoir_depth"] > 0 and gate is None:
        raise ChannelError("channel.x_gate is required when channel.reservoir_depth > 0")
    for key in ("reservoir_depth", "tailwater_depth"):
        if 0 < raw[key] < d:
            raise ChannelError(f"channel.{key} = {raw[key]} m is below one particle (d = {d} m): accepted 0 or >= d")
    out_x = raw.get("outflow_x")
    if out_x is not None:
        if raw["downstream"] != "outflow":
            raise ChannelError("channel.outflow_x is given but channel.downstream is not \"outflow\"")
        lower = xs[0] if gate is None else gate  # x_gate = 0.0 is a gate like any other
        if not lower < out_x <= xs[-1]:
            raise ChannelError(f"channel.outflow_x = {out_x} m: accepted ({lower}, {xs[-1]}] m "
                               f"(downstream of {'channel.x_gate' if gate is not None else 'the channel start'})")
    if raw["downstream"] == "outflow" and out_x is None:
        out_x = xs[-1]
    tail_x = raw.get("tailwater_x")
    if tail_x is not None and not (xs[0] if gate is None else gate) <= tail_x < xs[-1]:
        raise ChannelError(f"channel.tailwater_x = {tail_x} m: accepted [{xs[0] if gate is None else gate}, "
                           f"{xs[-1]}) m (from the gate to the channel's end)")
    chan = Channel(width=tuple((float(x), float(b)) for x, b in width), slope=float(raw["slope"]),
                   x_gate=None if gate is None else float(gate), reservoir_depth=float(raw["reservoir_depth"]),
                   tailwater_depth=float(raw["tailwater_depth"]), downstream=raw["downstream"],
                   outflow_x=None if out_x is None else float(out_x), fill_layers=raw.get("fill", "level"),
                   bed_points=bed, per_unit_width=per_unit_width,
                   tailwater_x=None if tail_x is None else float(tail_x))
    if bed is not None and chan.reservoir_depth > 0:  # the reservoir's level must stand above its whole bed
        res = chan.surface()[0]
        inside = [(x, z) for x, z in bed if x < chan.gate] + [(chan.x_start, float(chan.bed(chan.x_start)))]
        above = [(x, z) for x, z in inside if z >= res]
        if above:
            raise ChannelError(f"channel.bed rises to z = {above[0][1]} m at x = {above[0][0]} m, at or above the "
                               f"reservoir's surface ({res} m = the bed at the gate + channel.reservoir_depth): "
                               "the reservoir would not be one level body of water")
    return chan
