"""What a case's result is compared with: an analytic solution or a shipped measurement.

A case names its reference: ``reference = "ritter" | "stoker"`` (the analytic shallow-water
solutions of :mod:`jaxsph.analytic`, their depths and gate position read from the case's
``[[fluid]]`` blocks) or ``measurements = "<folder>/<file>"`` naming a measurement under
``data/`` that :mod:`jaxsph.observations` reads (Lobovsky's gauges, Martin & Moyce's front).
:func:`for_case` turns that into a :class:`Reference`; :func:`for_result` does the same from a
result's recorded case (its ``case_toml`` attribute), so ``jaxsph plot`` and ``jaxsph validate``
draw and score the same thing.

The comparison measures live here too, one definition for figures and validation:
:func:`series_rmse` (a model series against measured samples), :func:`front_error`
(relative front error) and :func:`profile_rmse`.
"""
from __future__ import annotations

import dataclasses
import math
import tomllib
from typing import Callable

import numpy as np

from ..physics import analytic
from . import cases as cases_mod, observations


@dataclasses.dataclass(frozen=True)
class Measured:
    """One measured series: ``time`` (s) and ``value`` (m), NaN-free, and its label."""

    time: np.ndarray
    value: np.ndarray
    label: str


@dataclasses.dataclass(frozen=True)
class Reference:
    """A case's reference.

    name: how the legend names it, e.g. "Ritter (1892), analytic".
    depth: the analytic axis depth, ``depth(x, t)`` with x (m, the result's axis) and t (s)
        -> depth (m); None for a measured reference.
    front: the analytic front position ``front(t)`` (m), or None.
    gauges: {gauge name: measured water-level series at that gauge} (m against s).
    measured_front: measured front positions (m against s), or None.
    scale: the length the errors are quoted in (m): H of the case.
    """

    name: str
    depth: Callable | None = None
    front: Callable | None = None
    gauges: dict = dataclasses.field(default_factory=dict)
    measured_front: Measured | None = None
    scale: float = 1.0


ANALYTIC = ("ritter", "stoker")


def for_case(case: cases_mod.Case) -> Reference | None:
    """The :class:`Reference` of ``case``, or None where it names none."""
    kind = case.reference
    if kind == "ritter":
        H, x_gate = _column(case)
        c0 = math.sqrt(case.physics["gravity"] * H)
        g = case.physics["gravity"]
        return Reference("Ritter (1892), analytic", depth=lambda x, t: analytic.ritter_depth(np.asarray(x) - x_gate, t, H, g),
                         front=lambda t: x_gate + 2.0 * c0 * np.asarray(t), scale=H)
    if kind == "stoker":
        H, x_gate = _column(case)
        h_r = case.fluid[1]["z"][1] - case.fluid[1]["z"][0]
        g = case.physics["gravity"]
        return Reference("Stoker (1957), analytic",
                         depth=lambda x, t: analytic.stoker_depth(np.asarray(x) - x_gate, t, H, h_r, g), scale=H)
    folder = case.measurements.split("/")[0] if case.measurements else ""
    if folder == "lobovsky2014":
        obs = observations.lobovsky2014(H=_column(case)[0])
        gauges: dict[str, list] = {}
        for k in range(obs.sizes["series"]):
            t, h = obs.time.values[k], obs.water_level.values[k]
            ok = np.isfinite(t) & np.isfinite(h)
            gauges.setdefault(str(obs.gauge.values[k]), []).append(
                Measured(t[ok], h[ok], f"Lobovsky et al. (2014), {obs.series.values[k]}"))
        return Reference("Lobovsky et al. (2014), measured", gauges=gauges, scale=float(obs.attrs["H_m"]))
    if folder == "bellos1992":
        return Reference("Bellos et al. (1992), measured",
                         gauges=_digitised(observations.bellos1992(), "Bellos et al. (1992), digitised"),
                         scale=case.channel["reservoir_depth"])
    if folder == "cadam_triangular_hump":
        return Reference("EU-CADAM triangular hump, measured",
                         gauges=_digitised(observations.cadam_hump(), "EU-CADAM hump, digitised"),
                         scale=case.channel["reservoir_depth"])
    if folder == "martin_moyce1952":
        col = case.fluid[0]
        a = col["x"][1] - col["x"][0]
        obs = observations.martin_moyce1952(a=a)
        return Reference("Martin & Moyce (1952), measured",
                         measured_front=Measured(obs.time.values, obs.front_x.values + col["x"][0],
                                                 "Martin & Moyce (1952)"), scale=a)
    return None


def _digitised(obs, label: str) -> dict:
    """{gauge: [Measured]} of a loader's one digitised depth series per gauge (its NaN padding dropped)."""
    gauges = {}
    for k in range(obs.sizes["series"]):
        t, h = obs.time.values[k], obs.depth.values[k]
        ok = np.isfinite(t) & np.isfinite(h)
        gauges[str(obs.gauge.values[k])] = [Measured(t[ok], h[ok], label)]
    return gauges


def for_result(ds) -> Reference | None:
    """The :class:`Reference` of the case recorded in a result (``ds.attrs["case_toml"]``),
    or None where the result records no case or its case names no reference."""
    text = ds.attrs.get("case_toml")
    if not text:
        return None
    try:
        case = cases_mod.case_from_dict(tomllib.loads(text))
    except (cases_mod.CaseError, tomllib.TOMLDecodeError):
        return None  # a result of an older schema: plotted without its reference
    return for_case(case)


def _column(case) -> tuple[float, float]:
    """(H, x_gate) of a case's first fluid block: the dam-break column's depth and its
    downstream face."""
    if not case.fluid:
        raise cases_mod.CaseError(f"reference = {case.reference!r} needs a [[fluid]] column (its depth and gate)")
    col = case.fluid[0]
    return col["z"][1] - col["z"][0], col["x"][1]


# --- comparison measures --------------------------------------------------------------

def series_rmse(t_model, model, measured: Measured) -> float:
    """RMSE (m) of a model series (``model`` against ``t_model``, s) interpolated onto the
    measured samples up to the model's last time; NaN where no sample is in that span."""
    t_model, model = np.asarray(t_model, float), np.asarray(model, float)
    ok = measured.time <= t_model[-1]
    if not ok.any():
        return float("nan")
    m = np.interp(measured.time[ok], t_model, model)
    return math.sqrt(float(np.mean((m - measured.value[ok]) ** 2)))


def front_error(t_model, front_model, measured: Measured) -> np.ndarray:
    """Relative error (1) of the model front at each measured time up to the model's end."""
    t_model = np.asarray(t_model, float)
    ok = measured.time <= t_model[-1]
    return np.interp(measured.time[ok], t_model, np.asarray(front_model, float)) / measured.value[ok] - 1.0


def profile_rmse(x, depth, t, ref: Reference) -> float:
    """RMSE (m) of a depth profile (``depth`` at ``x``, m, time ``t``, s) against ``ref.depth``."""
    return math.sqrt(float(np.mean((np.asarray(depth) - ref.depth(np.asarray(x), t)) ** 2)))
