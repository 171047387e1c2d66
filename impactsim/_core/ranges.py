"""The allowed range of every float field of `Params`, in one table that the parameters'
validation, the error codes (`RESULTS.<field>_out_of_range`) and the CLI all read."""

import math

import jax.numpy as jnp
import numpy as np

# The tabulated range of the dry restitution (`restitution`): below 1e-4 an impact keeps less
# than 1e-8 of its energy, and alpha ~ 1.12 / sqrt(eps) runs away.
EPS_MIN = 1e-4

# Allowed range of every float field: (lower, lower_inclusive, upper, upper_inclusive, unit).
# `None` means unbounded on that side; NaN and infinities are always rejected.
FIELD_RANGES: dict[str, tuple[float | None, bool, float | None, bool, str]] = {
    "R": (0.0, False, None, False, "m"),
    "rho": (0.0, False, None, False, "kg/m^3"),
    "g": (0.0, True, None, False, "m/s^2"),
    "E_star": (0.0, False, None, False, "Pa"),
    "eps": (EPS_MIN, True, 1.0, True, ""),  # alpha(eps) is tabulated down to EPS_MIN
    "gamma": (0.0, True, None, False, "N/m"),
    "theta": (0.0, True, math.pi / 2, False, "rad"),
    "Vt": (0.0, True, None, False, "(V / R^3)"),
    "eta": (0.0, True, None, False, "Pa s"),
    "delta": (0.0, False, None, False, "m"),
    "h_film": (0.0, True, None, False, "m"),
    "eta_air": (0.0, True, None, False, "Pa s"),
    "rho_air": (0.0, True, None, False, "kg/m^3"),
    "tau_b": (0.0, True, None, False, "s"),  # 0: the capillary-wave time
    "rho_liq": (0.0, False, None, False, "kg/m^3"),
}


def describe_range(name: str) -> str:
    """The allowed range of field `name` as interval text, e.g. `(0, 1]`."""
    lo, lo_inc, hi, hi_inc, _ = FIELD_RANGES[name]
    left = ("[" if lo_inc else "(") + ("-inf" if lo is None else f"{lo:g}")
    right = ("inf" if hi is None else f"{hi:g}") + ("]" if hi_inc else ")")
    return f"{left}, {right}"


def in_range(name: str, value):
    """Elementwise: does `value` lie in the allowed range of field `name` (and is finite)?

    Works on concrete numpy values and on traced JAX arrays alike.
    """
    lo, lo_inc, hi, hi_inc, _ = FIELD_RANGES[name]
    xp = np if isinstance(value, np.ndarray | float | int) else jnp
    ok = xp.isfinite(value)
    if lo is not None:
        ok = ok & ((value >= lo) if lo_inc else (value > lo))
    if hi is not None:
        ok = ok & ((value <= hi) if hi_inc else (value < hi))
    return ok
