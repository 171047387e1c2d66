"""The input checks of the bounce energies (`tracking`, `acoustic`): a scalar
sphere-on-plate `Params` with gravity, finite values, strictly increasing times."""

from __future__ import annotations

import numpy as np

from .._model.params import Params
from .flight import drag_rate


def _scalar(params: Params, name: str) -> float:
    value = np.asarray(getattr(params, name), dtype=np.float64)
    if value.ndim != 0:
        raise ValueError(
            f"tracking needs scalar Params (one grain), but Params.{name} has shape {value.shape}"
        )
    return float(value)


def _check_params(params: Params, who: str) -> tuple[float, float, float, float]:
    """(m, g, s_c, k) of a scalar sphere-on-plate `Params` with gravity."""
    if not isinstance(params, Params):
        raise TypeError(f"{who}: params must be impactsim.Params, got {type(params).__name__}")
    if params.geometry != "sphere-plate":
        raise ValueError(
            f"{who}: needs geometry='sphere-plate' (a grain bouncing on a plate under gravity), "
            f"got {params.geometry!r}"
        )
    for name in ("R", "rho", "g", "eta_air", "rho_air", "Vt", "theta"):
        _scalar(params, name)
    g = float(params.g)
    if g <= 0:
        raise ValueError(f"{who}: needs gravity, Params.g = {g!r} m/s^2 must be > 0")
    # above the rupture gap and above the film, nothing but gravity and air moves the grain
    near_plate = max(float(params.s_c), float(params.h_film))
    # (inertia, weight / inertia): m and g, or with buoyancy m + m_f/2 and the buoyant
    # acceleration, whose product is the weight that turns heights into energies
    return float(params.inertia), float(params.g_apparent), near_plate, float(drag_rate(params))


def _check_finite(a, name: str) -> None:
    bad = np.flatnonzero(~np.isfinite(a))
    if bad.size:
        i = int(bad[0])
        raise ValueError(f"{name}[{i}] = {float(a[i])!r} is not finite")


def _check_times(t, name: str) -> None:
    """Finite and strictly increasing, or a ValueError naming the first bad index."""
    _check_finite(t, name)
    bad = np.flatnonzero(np.diff(t) <= 0)
    if bad.size:
        i = int(bad[0])
        raise ValueError(
            f"{name} must be strictly increasing, but {name}[{i + 1}] = {t[i + 1]!r} s "
            f"<= {name}[{i}] = {t[i]!r} s"
        )
