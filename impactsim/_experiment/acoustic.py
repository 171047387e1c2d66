"""Bounce energies from the sounds of the impacts: the acoustic method, from the instants of
successive impacts (`tracking` measures them from a camera record instead)."""

from __future__ import annotations

import math

import numpy as np

from .._model.forces import drag_factor
from .._model.params import Params
from .checks import _check_params, _check_times
from .flight import phi1, phi2, stokes_apex_height


def from_bounce_times(times, params: Params, *, drag: bool = True) -> np.ndarray:
    """Apex energies from the instants of successive impacts (the acoustic method).

    Each interval T_n = times[n + 1] - times[n] is taken as one free flight from the plate
    up to an apex and back down to the plate. Without drag the launch speed is v_n = g T_n / 2
    and E_n = m g h_n = m g^2 T_n^2 / 8. With Stokes drag the flight that leaves s = 0 at
    speed v and returns at time T has v T phi1(k T) = g T^2 phi2(k T), so
    v = g T phi2(k T) / phi1(k T) in closed form (the same as solving
    t_rise(v) + t_fall(h(v)) = T), and h = `flight.rise(params, v).height`.
    With another drag law (`drag="schiller-naumann"` or `"morrison"`) the rate is
    linearised as in `fit_flights`: k_eff = k times the law's factor at the flight's RMS
    speed v / sqrt(3), iterated to a fixed point (first order).

    Drag enters only at second order: it shortens the rise by as much as it lengthens the
    fall, to first order, and a flight of apex h lasts 2 t0 (1 + (k t0)^2 / 36),
    t0 = sqrt(2 h / g). So for the same interval the apex with drag is lower than the
    drag-free one, by k^2 T^2 / 72 relative (2e-7 for a 1 mm bead's 0.12 s flight).

    This books the impact as flight. A dry impact lasts microseconds, and the interval
    comes out long by that much: E high by 2 t_impact / T. A wet grain leaves the contact
    faster than the free flight of the same apex would pass s = 0 (the bridge and the liquid
    slow it down to v_out by s_c), so it crosses the bridge range sooner, the interval is
    short and E comes out low: -0.07%, -0.4% and -8% for the paper drop's three bounces
    (apexes of 11, 5 and 1 mm; `tests/test_trajectory.py`). The error grows as the bounces
    get lower. The fall ends at s = 0 and is free all the way (no bridge on the approach); a
    film (`h_film` > 0) would add a lubricated approach, neglected as well.

    **Arguments:**

    - `times`: impact instants [s], 1-D, at least 2, finite, strictly increasing.
    - `params`: a scalar `Params`, geometry `"sphere-plate"`, g > 0 (its m, g and drag).
    - `drag`: include air drag (`True`) or use the drag-free formula (`False`).

    **Returns:** `E`, the apex energies of the `len(times) - 1` flights [J], float64 numpy.
    """
    m, g, _, k = _check_params(params, "from_bounce_times")
    times = np.asarray(times, dtype=np.float64)
    if times.ndim != 1:
        raise ValueError(f"times must be 1-D, got shape {times.shape}")
    if len(times) < 2:
        raise ValueError(f"times needs at least 2 impacts (one flight), got {len(times)}")
    _check_times(times, "times")
    T = np.diff(times)
    if not drag or k == 0.0:
        return m * g**2 * T**2 / 8.0

    def launch_speed(k_eff):
        x = k_eff * T
        return g * T * phi2(x, np) / phi1(x, np)

    if params.drag == "stokes":
        return m * g * stokes_apex_height(k, g, launch_speed(k), np)

    k_eff = np.full_like(T, k)
    for _ in range(50):
        v = launch_speed(k_eff)
        factor = np.asarray(
            drag_factor(v / math.sqrt(3.0), params.eta_air, params.R, params.rho_air, params.drag)
        )
        k_new = k * factor
        done = np.max(np.abs(k_new - k_eff) / k_new) <= 1e-13
        k_eff = k_new
        if done:
            break
    return m * g * stokes_apex_height(k_eff, g, launch_speed(k_eff), np)


def read_impact_times(path) -> dict[str, np.ndarray]:
    """Impact instants from a CSV file: one column per drop, its header naming the drop
    (any names, e.g. `t` for one drop), seconds; a shorter drop leaves its last cells
    empty. `#` comment lines and blank lines are skipped.

    Errors are `DataFileError`s naming the file and the 1-based line: no header, repeated
    names, a wrong number of fields, a value that is not a finite number, a cell after an
    empty one, a time not after the one before, a drop with fewer than 2 impacts.

    **Returns:** `{name: times}`, float64 numpy arrays, in the file's order.
    """
    from .._core.files import DataFileError, csv_rows

    def fail(lineno, message):
        raise DataFileError(f"{path}, line {lineno}: {message}")

    header, columns, ended, first_line = None, [], [], {}
    lineno = 0
    for lineno, fields in csv_rows(path):
        row = fields
        if header is None:
            if any(not f for f in fields) or len(set(fields)) != len(fields):
                fail(lineno, f"the header must name each drop once, got {','.join(row)!r}")
            if any(_is_number(f) for f in fields):  # times without a header: the first lost
                fail(
                    lineno,
                    f"the header must name each drop (e.g. t), got numbers {','.join(row)!r}",
                )
            header, columns, ended = fields, [[] for _ in fields], [False] * len(fields)
            continue
        if len(fields) != len(header):
            fail(lineno, f"expected {len(header)} fields, got {len(fields)}")
        for k, field in enumerate(fields):
            if not field:
                ended[k] = True
                continue
            if ended[k]:
                fail(lineno, f"drop {header[k]!r} goes on after an empty cell")
            try:
                value = float(field)
            except ValueError:
                fail(lineno, f"{field!r} in drop {header[k]!r} is not a number")
            if not math.isfinite(value):
                fail(lineno, f"{field!r} in drop {header[k]!r} is not finite")
            if columns[k] and not value > columns[k][-1]:
                fail(lineno, f"drop {header[k]!r}: {value!r} s is not after {columns[k][-1]!r} s")
            first_line.setdefault(k, lineno)
            columns[k].append(value)
    if header is None:
        raise DataFileError(f"{path}: no header (one name per drop) and no times")
    for k, name in enumerate(header):
        if len(columns[k]) < 2:
            fail(
                first_line.get(k, lineno), f"drop {name!r} has {len(columns[k])} impact(s), needs 2"
            )
    return {name: np.asarray(col, dtype=np.float64) for name, col in zip(header, columns)}


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True
