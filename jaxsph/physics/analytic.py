"""Analytic shallow-water dam-break solutions used for verification (1-D, frictionless,
horizontal bed; x measured from the gate, t > 0 after its removal)."""
from __future__ import annotations

import math

import numpy as np


def ritter_depth(x, t, h0, g=9.81):
    """Ritter (1892), dry bed: depth (m) at x (m) from the gate at time t (s)."""
    c0 = math.sqrt(g * h0)
    x = np.asarray(x, float)
    h = (4.0 / (9.0 * g)) * (c0 - x / (2.0 * t)) ** 2
    return np.where(x <= -c0 * t, h0, np.where(x >= 2.0 * c0 * t, 0.0, h))


def stoker_state(h_l, h_r, g=9.81):
    """Stoker (1957), wet bed: (h_m, u_m, S): middle depth (m), velocity (m/s) and
    bore speed (m/s), from the rarefaction invariant u_m = 2(c_l - c_m) and the bore
    relations h_m/h_r = (sqrt(1 + 8 F^2) - 1)/2, F = S/sqrt(g h_r), u_m = S (1 - h_r/h_m)."""
    if not 0 < h_r < h_l:
        raise ValueError(f"Stoker needs 0 < h_r < h_l, got h_r = {h_r}, h_l = {h_l}")
    c_l, c_r = math.sqrt(g * h_l), math.sqrt(g * h_r)

    def residual(s):
        f = s / c_r
        h_m = h_r * (math.sqrt(1.0 + 8.0 * f * f) - 1.0) / 2.0
        u_m = s * (1.0 - h_r / h_m)
        return u_m - 2.0 * (c_l - math.sqrt(g * h_m)), h_m, u_m

    lo, hi = c_r * (1 + 1e-12), 2.0 * c_l + c_r
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if residual(mid)[0] > 0:
            hi = mid
        else:
            lo = mid
    _, h_m, u_m = residual(0.5 * (lo + hi))
    return h_m, u_m, 0.5 * (lo + hi)


def stoker_depth(x, t, h_l, h_r, g=9.81):
    """Depth (m) of the Stoker solution at x (m) from the gate at time t (s)."""
    h_m, u_m, s = stoker_state(h_l, h_r, g)
    c_l, c_m = math.sqrt(g * h_l), math.sqrt(g * h_m)
    x = np.asarray(x, float)
    fan = (2.0 * c_l - x / t) ** 2 / (9.0 * g)
    return np.where(x <= -c_l * t, h_l,
                    np.where(x <= (u_m - c_m) * t, fan, np.where(x <= s * t, h_m, h_r)))
