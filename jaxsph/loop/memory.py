"""The memory a run needs, estimated from its case before anything is allocated, against the
memory there is: a case too large is refused with the estimate and the particle size that
would fit, not ended by the operating system or a ``MemoryError`` minutes into its set-up.

The estimate is a measured line, ``BASE_BYTES + PER_PARTICLE[dim] * particles``, scaled by
the neighbour count's growth with h/d and by the precision: the peak resident memory of a
run's set-up and first compiled chunk (the float64 lattice of the set-up, the state, the
neighbour list and the step's per-pair arrays) for the hydrostatic cases at h/d = 1, 5,120 to
327,680 particles in 3-D and 20,000 to 320,000 in 2-D, float32, on XLA:CPU
(benchmarks/RESULTS.md, "The memory a run needs"). It is an estimate: a flow that gathers
its particles (a splash into a corner) lists more pairs than the lattice it starts from, and
the run then grows its lists (:mod:`jaxsph.neighbors`); :data:`HEADROOM` leaves room for that.

The memory there is: the smallest of what the operating system reports available
(``MemAvailable``), the process's address-space limit (``ulimit -v``), its control group's
limit, and, on an accelerator, the device's own memory.
"""
from __future__ import annotations

import dataclasses
import os
import resource

from ..io.cases import CaseError

BASE_BYTES = 600 * 2**20
"""JAX's runtime and a run's compiled programs (measured 520-560 MiB)."""
PER_PARTICLE = {2: 1.4e3, 3: 3.8e3}
"""Bytes per particle at h/d = 1, float32 (measured 1.27 kB in 2-D, 3.6 kB in 3-D)."""
COUPLED_BASE_BYTES = 850 * 2**20
"""The coupled model's runtime and programs: two sets' compiled steps and the interfaces (measured
~810 MiB, against BASE_BYTES for one set)."""
HEADROOM = 1.25
"""The estimate is refused above available / HEADROOM (lists that grow with the flow)."""


class MemoryBudgetError(CaseError):
    """A case needs more memory than there is; the message gives the estimate, what is
    available and the particle size d that would fit (a :class:`jaxsph.cases.CaseError`)."""


@dataclasses.dataclass(frozen=True)
class Estimate:
    """particles: the initial particles; bytes: the estimated peak memory; available: the
    memory there is (None: not known); dim, d: the model's dimensions and particle size (m);
    base: the bytes that do not scale with the particles."""

    particles: int
    bytes: float
    available: float | None
    dim: int
    d: float
    base: float = BASE_BYTES  # the part that does not scale with the particles

    @property
    def fits(self) -> bool:
        return self.available is None or self.bytes * HEADROOM <= self.available

    def d_that_fits(self) -> float | None:
        """The smallest particle size whose run fits (particles scale as d^-dim)."""
        if self.available is None or self.particles == 0:
            return None
        room = self.available / HEADROOM - self.base
        per = (self.bytes - self.base) / self.particles
        if room <= per:
            return None
        return self.d * (self.particles * per / room) ** (1.0 / self.dim)

    def describe(self) -> str:
        have = "" if self.available is None else f" of {gib(self.available)} available"
        return f"{self.particles:,} particles, about {gib(self.bytes)} of memory{have}"


def gib(n: float) -> str:
    return f"{n / 2**30:.3g} GiB" if n >= 2**30 else f"{n / 2**20:.3g} MiB"


def particles_of(case, dim: int | None = None, channel=None) -> int:
    """The initial particles of ``case`` in ``dim`` dimensions (default: the case's), or of a
    part of its channel, counted from the geometry without building the lattice."""
    from ..particles import lattice

    dim = dim or case.dimensions
    chan = channel or case.channel_geometry
    if chan is not None:
        return int(chan.count(dim, case.d))
    return lattice.fluid_count(case.fluid, dim, case.d)


def estimate(case, *, dim: int | None = None, particles: int | None = None, h_over_d: float | None = None,
             available: float | None = -1.0) -> Estimate:
    """The memory a run of ``case`` needs (``particles``: given instead of counted; h_over_d:
    the neighbour cutoff's ratio, default the case's; available: the memory there is, default
    :func:`available_bytes`)."""
    dim = dim or case.dimensions
    n = particles_of(case, dim) if particles is None else int(particles)
    ratio = float(h_over_d if h_over_d is not None else case.physics["h_over_d"])
    per = PER_PARTICLE[dim] * max(1.0, ratio) ** dim * (2.0 if case.time["precision"] == "float64" else 1.0)
    have = available_bytes() if available == -1.0 else available
    return Estimate(n, BASE_BYTES + per * n, have, dim, case.d)


def combined(*parts: Estimate, base: float = COUPLED_BASE_BYTES) -> Estimate:
    """The memory of one run that holds several particle sets (the coupled model's 2-D and 3-D
    sets): its runtime and programs once (``base``), each set's particles at its own rate. Its
    particle size that fits scales the sets together as the largest dimension does (the 3-D set's
    d^-3: on the safe side)."""
    total = base + sum(p.bytes - BASE_BYTES for p in parts)
    return Estimate(sum(p.particles for p in parts), total, parts[0].available, max(p.dim for p in parts), parts[0].d,
                    base)


def particles_that_fit(dim: int, available: float, *, h_over_d: float = 1.0, precision: str = "float32") -> int:
    """How many particles a run in ``dim`` dimensions may have within ``available`` bytes: the
    largest count the check accepts (the estimate with :data:`HEADROOM` within them). The
    sizing table of docs/guide.md ("On a GPU")."""
    per = PER_PARTICLE[dim] * max(1.0, float(h_over_d)) ** dim * (2.0 if precision == "float64" else 1.0)
    return max(0, int((available / HEADROOM - BASE_BYTES) // per))


def check(est: Estimate, field: str = "particles.d") -> Estimate:
    """``est`` if it fits; else :class:`MemoryBudgetError` with the estimate, what there is and
    the ``field``'s value that would fit."""
    if est.fits:
        return est
    d_fit = est.d_that_fits()
    hint = (f"accepted {field} >= {d_fit:.3g} m on this machine" if d_fit is not None
            else "even the coarsest case does not fit")
    raise MemoryBudgetError(
        f"{field} = {est.d:g} m: {est.describe()} (the estimate with {HEADROOM:g}x head-room must stay within "
        f"what is available); {hint}, or go on anyway (jaxsph run --no-memory-check, setup(..., "
        "check_memory=False))")


def available_bytes() -> float | None:
    """The memory a run may use: the smallest of the operating system's available memory, the
    address-space limit, the control group's limit, and an accelerator's memory (None: none
    of them known)."""
    limits = [_meminfo_available(), _rlimit_as(), _cgroup_room(), _device_memory()]
    known = [v for v in limits if v is not None]
    return float(min(known)) if known else None


def _meminfo_available():
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return None


def _rlimit_as():
    soft, _ = resource.getrlimit(resource.RLIMIT_AS)
    return None if soft in (resource.RLIM_INFINITY, -1) else soft


def _cgroup_room():
    for limit, used in (("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory.current"),
                        ("/sys/fs/cgroup/memory/memory.limit_in_bytes", "/sys/fs/cgroup/memory/memory.usage_in_bytes")):
        try:
            with open(limit) as f:
                text = f.read().strip()
            if text == "max" or int(text) >= 2**60:
                return None
            with open(used) as f:
                return int(text) - int(f.read().strip())
        except (OSError, ValueError):
            continue
    return None


def _device_memory():
    """An accelerator's memory, where JAX runs on one (its CPU backend has no limit of its own)."""
    import sys

    if "jax" not in sys.modules:
        return None
    import jax

    try:
        dev = jax.devices()[0]
        if dev.platform == "cpu":
            return None
        stats = dev.memory_stats() or {}
        limit, used = stats.get("bytes_limit"), stats.get("bytes_in_use", 0)
        return None if limit is None else limit - used
    except Exception:  # a backend without memory statistics
        return None


def env_skips_check() -> bool:
    """``JAXSPH_MEMORY_CHECK=off`` turns the check off for every run of the process."""
    return os.environ.get("JAXSPH_MEMORY_CHECK", "").strip().lower() in ("off", "0", "false", "no")
