"""The section width b(x) of the 2-D width-averaged model, and its side-wall friction.

The 2-D model is the vertical x-z plane of a channel of width b(x). Each of its
particles stands for the whole width of its section (docs/physics.md, "The 2-D
width-averaged model"), and b(x) enters it twice:

- the side walls' Eq. (9) friction as the width average of the 3-D model's own side-wall
  term over a section of width b (:func:`side_wall_friction`), so that at equal bvis a
  flow decelerates the same in the 2-D and the 3-D model, independent of d;
- the dynamics (``Section.dynamic``): particle masses per unit *reference* width, the
  mass per unit *local* width m / beta(x) in every fluid sum, and the width's stretching
  term in continuity (:func:`ratio`, :func:`ratio_slope`; jaxsph.forces).

A sudden width step is a ramp over ``ramp`` (m) in the 2-D model: a width-averaged
plane cannot carry the lateral spreading of a sudden expansion, which the 3-D and the
coupled models resolve.
"""
from __future__ import annotations

import enum
import math
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from . import plane_integrals, walls as walls_mod


class SideWalls(enum.StrEnum):
    """The 2-D model's side-wall friction (Eq. 9): the width average of the 3-D side walls over
    b(x), the paper's slab of width d, or none. A str: it compares equal to its value and is
    written as it in result files."""

    WIDTH = "width"
    SLAB = "slab"
    OFF = "off"


SIDE_WALLS = tuple(m.value for m in SideWalls)


def side_walls_mode(value) -> SideWalls:
    """A side-wall option as a :class:`SideWalls`, validated once (the former flag true/false
    reads as slab/off)."""
    mode = ("slab" if value else "off") if isinstance(value, bool) else value
    if mode not in SIDE_WALLS:
        raise ValueError(f"side_walls = {value!r}: accepted {', '.join(repr(m) for m in SIDE_WALLS)} (or true/false)")
    return SideWalls(mode)


class Section(NamedTuple):
    """b(x) as a piecewise-linear table (steps already ramped), hashable and static.

    x: (P,) breakpoints (m), strictly increasing.  b: (P,) widths (m), > 0.
    reference: b_ref (m): masses are per metre of this width.  dynamic: whether b(x)
    enters continuity and momentum (else only the side-wall friction uses it).
    """

    x: tuple
    b: tuple
    reference: float
    dynamic: bool = True

    @property
    def constant(self) -> bool:
        return len(set(self.b)) == 1


def constant(b: float, dynamic: bool = True) -> Section:
    """The section of a tank or channel of constant width ``b`` (m)."""
    b = float(b)
    if not b > 0:
        raise ValueError(f"width = {b} m: accepted > 0")
    return Section((0.0, 1.0), (b, b), b, dynamic)


def from_table(points, *, ramp: float, reference: float, dynamic: bool = True) -> Section:
    """A section from (x, b) points, a repeated x a sudden step, each step made a linear
    ramp of length ``ramp`` (m) centred on it (shortened to half the reach on either side
    where a reach is shorter)."""
    xs = [float(p[0]) for p in points]
    bs = [float(p[1]) for p in points]
    out_x, out_b = [], []
    k = 0
    while k < len(xs):
        if k + 1 < len(xs) and xs[k + 1] == xs[k]:  # a step: b jumps from bs[k] to bs[k + 1]
            before = xs[k] - (out_x[-1] if out_x else xs[k] - ramp)
            after = (xs[k + 2] if k + 2 < len(xs) else xs[k] + ramp) - xs[k]
            half = min(0.5 * ramp, 0.5 * before, 0.5 * after)
            out_x += [xs[k] - half, xs[k] + half]
            out_b += [bs[k], bs[k + 1]]
            k += 2
        else:
            out_x.append(xs[k])
            out_b.append(bs[k])
            k += 1
    keep = [0] + [i for i in range(1, len(out_x)) if out_x[i] > out_x[i - 1]]
    return Section(tuple(out_x[i] for i in keep), tuple(out_b[i] for i in keep), float(reference), dynamic)


def width(section: Section, x):
    """b(x) (m), constant beyond the table."""
    xs = jnp.asarray(section.x, x.dtype)
    return jnp.interp(x, xs, jnp.asarray(section.b, x.dtype))


def ratio(section: Section, x):
    """beta(x) = b(x) / b_ref (-)."""
    return width(section, x) / section.reference


def ratio_slope(section: Section, x):
    """d beta / dx (1/m), piecewise constant, zero beyond the table."""
    xs = np.asarray(section.x, float)
    bs = np.asarray(section.b, float)
    slopes = np.diff(bs) / np.diff(xs) / section.reference
    k = jnp.searchsorted(jnp.asarray(xs, x.dtype), x, side="right") - 1
    inside = (k >= 0) & (k < slopes.size)
    return jnp.where(inside, jnp.asarray(slopes, x.dtype)[jnp.clip(k, 0, slopes.size - 1)], 0.0)


def is_dynamic(section: Section | None) -> bool:
    """Whether b(x) changes the dynamics (a varying width with ``dynamic`` set)."""
    return section is not None and section.dynamic and not section.constant


def local_mass(mass, position, section: Section | None):
    """(N,) each particle's mass per metre of its local width, m / beta(x) (kg/m), the
    mass of the fluid sums and of the depth (Eqs. 10-11); ``mass`` itself where b(x)
    does not enter the dynamics."""
    if not is_dynamic(section):
        return mass
    return mass / ratio(section, position[:, 0])


def _layers(h_over_d_max: float) -> np.ndarray:
    """Lattice layers l_k / d = k + 1/2 within the largest kernel support 2h."""
    n = int(math.ceil(2.0 * h_over_d_max)) + 1
    lk = np.arange(n) + 0.5
    return lk[lk < 2.0 * h_over_d_max]


def side_wall_friction(velocity, b, *, mode: str, h, d, h_over_d_max, bvis, nu_laminar, kappa3, velocity_eps):
    """Side-wall friction on every particle of the 2-D model (N, 2) (m/s^2).

    mode "width": the mean over a section of width ``b`` (N,) (m) of the 3-D model's
    Eq. (9) term of both side walls, for a velocity parallel to them, uniform across
    the section, on the lattice of a resolved flow (layers l_k = (k + 1/2) d from each
    wall, those with l_k < b):

        a = -(2 d / b) sum_k kappa nu_b(l_k) F(l_k) / l_k  v,   nu_b = nu_lam + bvis d^2 |v| / l_k

    i.e. -(2 / b) (C bvis |v| + C_lam nu_lam / d) v with C the 3-D friction factor of
    jaxsph.friction. At b = d it is the slab's term exactly.
    mode "slab": the paper's slab of width d between walls at +-d/2 (a property of d).
    """
    mode = side_walls_mode(mode)
    if mode is SideWalls.SLAB:
        return walls_mod.side_wall_friction(velocity, h=h, d=d, bvis=bvis, nu_laminar=nu_laminar,
                                            kappa3=kappa3, velocity_eps=velocity_eps)
    if mode is not SideWalls.WIDTH:
        raise ValueError(f"side walls mode {mode!r}: accepted 'width' or 'slab'")
    speed = walls_mod.safe_norm(velocity, velocity_eps)
    total = 0.0
    for lk in _layers(h_over_d_max):
        l_b = float(lk) * d
        wi = plane_integrals.wall_integrals(jnp.asarray(l_b, velocity.dtype), h, 3)
        f = walls_mod.tangential_factor(wi.beta1, wi.gamma1, 3)
        rate = walls_mod.friction_rate(jnp.asarray(l_b, velocity.dtype), speed, d=d, bvis=bvis,
                                       nu_laminar=nu_laminar)
        total = total + jnp.where(b > l_b, rate * f, 0.0)
    return (-2.0 * kappa3 * d / b * total)[:, None] * velocity
