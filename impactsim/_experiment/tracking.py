"""Bounce energies from a tracked trajectory or from the sounds of the impacts.

Two ways to measure the apex energies E_n = m g s_apex of a bouncing grain:

- `apex_energies` (and the richer `fit_flights`): from a camera record of the gap s(t). The
  record is cut into flights (the frames above the bridge's rupture gap s_c, with a noise
  margin); each flight is fitted with the drag-aware ballistic model about its apex,
  s(t) = h - g tau^2 phi2(k tau), tau = t - t_a (exact for Stokes drag); the apex energy is
  m g h, with a standard error from the pooled residual noise of the whole record.
- `from_bounce_times`: the acoustic method, from the instants of successive impacts.

This is host code (numpy): records have a different number of frames per flight, so the
fits run eagerly, flight by flight, in float64.
"""

from __future__ import annotations

import dataclasses
import math
import warnings

import numpy as np

from .._model.forces import schiller_naumann_factor
from .._model.params import Params
from .flight import drag_rate, phi1, phi2, stokes_apex_height

MIN_FRAMES = 3  # two parameters per flight, and at least one degree of freedom left
MARGIN_FLOOR = 1e-6  # [m], the smallest default margin above s_c
MARGIN_NOISE_FACTOR = 3.0  # default margin: this many noise standard deviations
RELEASE_CHI2 = 9.0  # the held model is kept unless the apex model beats it by 3 sigma
_MAD_TO_SIGMA = 1.482602218505602  # 1 / Phi^-1(3/4): MAD -> sigma for a Gaussian
_THIRD_DIFFERENCE_GAIN = math.sqrt(20.0)  # std of (1, -3, 3, -1) applied to white noise
_RTOL = 1e-12
_LOCAL = 1e-6  # Gauss-Newton steps below this (relative) are taken in full
_MAX_ITERATIONS = 100
_MAX_DRAG_ROUNDS = 10


# --- input checks ----------------------------------------------------------------------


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
    return float(params.m), g, near_plate, float(drag_rate(params))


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


def check_record(t, s, min_frames) -> tuple[np.ndarray, np.ndarray]:
    if isinstance(min_frames, bool) or not isinstance(min_frames, int | np.integer):
        raise ValueError(f"min_frames must be an int, got {min_frames!r}")
    if min_frames < MIN_FRAMES:
        raise ValueError(
            f"min_frames = {min_frames} must be at least {MIN_FRAMES} "
            "(two parameters per flight and one degree of freedom for the noise)"
        )
    t = np.asarray(t, dtype=np.float64)
    s = np.asarray(s, dtype=np.float64)
    for name, a in (("t", t), ("s", s)):
        if a.ndim != 1:
            raise ValueError(f"{name} must be 1-D, got shape {a.shape}")
    if len(t) != len(s):
        raise ValueError(
            f"t has {len(t)} frames but s has {len(s)}; they must have the same length"
        )
    if len(t) < min_frames:
        raise ValueError(f"the record has {len(t)} frames, fewer than min_frames = {min_frames}")
    _check_finite(s, "s")
    _check_times(t, "t")
    return t, s


# --- segmentation ------------------------------------------------------------------------


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """The maximal runs [start, stop) of True in a 1-D boolean array."""
    padded = np.concatenate([[False], mask, [False]])
    edges = np.flatnonzero(np.diff(padded.astype(np.int8)))
    return [(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2])]


def noise_estimate(s, params: Params) -> float:
    """A robust estimate of the tracking noise (standard deviation) in a record `s` [m].

    Within each run of frames above the rupture gap s_c (free flight, or the grain held at
    rest before its release) the third difference s[i+3] - 3 s[i+2] + 3 s[i+1] - s[i] removes
    a parabola exactly; what is left is the noise times sqrt(20) (plus g k dt^3 from Stokes
    drag, nanometres). Its median absolute value, scaled to a Gaussian sigma, ignores the
    few windows that an impact or an outlier spoils. Frames near the plate are left out: a
    grain at rest there, or a filler of zeros, would pull the median to zero. Assumes roughly
    uniform frames (a camera) and Gaussian noise.

    **Arguments:**

    - `s`: tracked gaps [m], 1-D.
    - `params`: a `Params` (only its `s_c` is used).

    **Returns:** the noise estimate [m], 0.0 when no run above s_c has 4 frames.
    """
    if not isinstance(params, Params):
        raise TypeError(f"params must be impactsim.Params, got {type(params).__name__}")
    s = np.asarray(s, dtype=np.float64)
    if s.ndim != 1:
        raise ValueError(f"s must be 1-D, got shape {s.shape}")
    return _noise(s, _scalar(params, "s_c"))


def _noise(s, s_c):
    pieces = [np.diff(s[a:b], 3) for a, b in _runs(s > s_c) if b - a >= 4]
    if not pieces:
        return 0.0
    d3 = np.concatenate(pieces)
    return float(_MAD_TO_SIGMA * np.median(np.abs(d3)) / _THIRD_DIFFERENCE_GAIN)


# --- the flight models -------------------------------------------------------------------


def _model(t, h, t_a, g, k, held):
    """Gap and d(gap)/d(t_a) of the flight with apex (or release) (h, t_a)."""
    tau = t - t_a
    x = k * tau
    drop = g * tau**2 * phi2(x, np)
    slope = g * tau * phi1(x, np)  # the fall speed; d model / d t_a = +slope
    if held:
        free = tau > 0
        drop = np.where(free, drop, 0.0)
        slope = np.where(free, slope, 0.0)
    return h - drop, slope


def _rss(t, s, p, g, k, held):
    model, _ = _model(t, p[0], p[1], g, k, held)
    return float(np.sum((s - model) ** 2))


def _gauss_newton(t, s, p0, g, k, held):
    """Least-squares (h, t_a) by Gauss-Newton. Returns (p, converged).

    Far from the optimum a step that does not lower the residual sum is halved; close to it
    (steps below 1e-6 relative) full steps are taken, since there the residual sum changes
    by less than its rounding. Converged: a step below 1e-12 relative (h; t_a relative to
    the flight's time span).
    """
    p = np.array(p0, dtype=np.float64)
    scale = np.array([max(abs(p[0]), 1e-300), max(t[-1] - t[0], 1e-300)])
    rss = _rss(t, s, p, g, k, held)
    for _ in range(_MAX_ITERATIONS):
        model, slope = _model(t, p[0], p[1], g, k, held)
        J = np.stack([np.ones_like(t), slope], axis=1)
        step = np.linalg.lstsq(J, s - model, rcond=None)[0]
        size = float(np.max(np.abs(step) / scale))
        if size <= _RTOL:
            return p + step, True
        lam = 1.0
        trial = p + step
        trial_rss = _rss(t, s, trial, g, k, held)
        while size > _LOCAL and trial_rss > rss and lam > 1e-6:
            lam *= 0.5
            trial = p + lam * step
            trial_rss = _rss(t, s, trial, g, k, held)
        if size > _LOCAL and trial_rss > rss:
            return p, False  # no descent along the Gauss-Newton direction
        p, rss = trial, trial_rss
    return p, False


def _parabola_start(t, s):
    """(h, t_a) from the vertex of a least-squares parabola (the apex model's start)."""
    centre = 0.5 * (t[0] + t[-1])
    a, b, c = np.polyfit(t - centre, s, 2)
    if a < 0:
        return c - b * b / (4 * a), centre - b / (2 * a)
    i = int(np.argmax(s))
    return s[i], t[i]


def _release_start(t, s, g, k):
    """(h, t_a) for the held-then-released model: the best release time on a grid.

    For a fixed release time the model is linear in h, so h and the residual follow in
    closed form; the grid spans releases from a record's length before its first frame to
    its last frame.
    """
    span = t[-1] - t[0]
    t_a = np.linspace(t[0] - span, t[-1], 129)
    tau = np.maximum(t[:, None] - t_a[None, :], 0.0)
    drop = g * tau**2 * phi2(k * tau, np)
    lifted = s[:, None] + drop
    h = lifted.mean(axis=0)
    rss = np.sum((lifted - h) ** 2, axis=0)
    i = int(np.argmin(rss))
    return h[i], t_a[i]


def _k_eff(params, k, t, p, g, held):
    """Effective linear drag rate: Stokes, or Stokes times Schiller-Naumann at the RMS speed."""
    if params.drag == "stokes":
        return k
    _, slope = _model(t, p[0], p[1], g, k, held)
    if held:
        slope = slope[t > p[1]]
    v_rms = float(np.sqrt(np.mean(slope**2))) if slope.size else 0.0
    factor = schiller_naumann_factor(v_rms, params.eta_air, params.R, params.rho_air)
    return k * float(factor)


def _fit_one(params, t, s, g, k, held):
    """Fit one flight. Returns (p, rss, k_eff, converged)."""
    p = np.array(_release_start(t, s, g, k) if held else _parabola_start(t, s))
    k_eff = _k_eff(params, k, t, p, g, held)
    for _ in range(_MAX_DRAG_ROUNDS):
        p, converged = _gauss_newton(t, s, p, g, k_eff, held)
        k_new = _k_eff(params, k, t, p, g, held)
        if abs(k_new - k_eff) <= 1e-10 * max(k_eff, 1e-300):
            break
        k_eff = k_new
    return p, _rss(t, s, p, g, k_eff, held), k_eff, converged


# --- the public fits ---------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class FlightFit:
    """One fitted free flight of a tracked record.

    **Fields:**

    - `h`: apex gap [m] (for a release: the gap at which the grain was held).
    - `t_a`: apex (or release) time [s]; may lie outside the flight's frames.
    - `sigma_h`, `sigma_t_a`: their standard errors [m, s], from the pooled noise.
    - `E`, `sigma_E`: apex energy m g h and its standard error m g sigma_h [J].
    - `n_frames`: frames fitted; `start`, `stop`: their index range `[start, stop)` in the
      record.
    - `rms`: root-mean-square residual of this flight [m].
    - `sigma_noise`: the pooled noise of the whole record [m] (the same in every flight).
    - `released`: fitted with the held-then-released model (the record's first flight).
    - `k`: the linear drag rate used [1/s] (Stokes, or the effective Schiller-Naumann rate).
    - `converged`: Gauss-Newton met its tolerance (~1e-12 relative).
    """

    h: float
    t_a: float
    sigma_h: float
    sigma_t_a: float
    E: float
    sigma_E: float
    n_frames: int
    start: int
    stop: int
    rms: float
    sigma_noise: float
    released: bool
    k: float
    converged: bool


def fit_flights(
    t, s, params: Params, *, margin: float | None = None, min_frames: int = 5
) -> list[FlightFit]:
    """Cut a tracked record into free flights and fit each about its apex.

    **Segmentation.** Frames with s <= s_c + `margin` (s_c, or the film thickness h_film
    where that is larger) are near the plate (in the impact or the
    bridge, not free flight) and are left out; each maximal run of frames above is one
    flight. Runs shorter than `min_frames` are skipped with a warning (`UserWarning`); the
    others are returned, in time order.

    **Model.** Each flight is fitted by least squares with s(t) = h - g tau^2 phi2(k tau),
    tau = t - t_a, the flight through an apex at (t_a, h) under gravity and Stokes drag
    (k = 6 pi eta_air R / m, `impactsim.flight.drag_rate`): exact for Stokes drag, for
    either sign of tau. Gauss-Newton from the vertex of a parabola fit, converged to ~1e-12
    relative. With `drag="schiller-naumann"` the drag is linearised: k_eff = k times the
    Schiller-Naumann factor at the flight's RMS speed (iterated with the fit). That is first
    order in the drag's nonlinearity; its error on h is small because, to first order, any
    drag law changes the flight by a part odd in tau, which moves t_a but hardly h.

    **Release.** If the record starts above the plate, its first flight may be the release
    from rest (the drop's first apex): it is also fitted with the held-then-released model
    s = h for t < t_a and the fall from rest after (continuous with zero slope at t_a; t_a
    may be before the first frame), and that model is kept unless the apex model fits better
    by more than 3 noise sigma (chi^2 difference > 9), i.e. unless the flight visibly rises.

    **Uncertainty.** One camera, one noise level: sigma_noise^2 = (total residual sum of
    squares) / (total degrees of freedom, frames - 2 per flight), pooled over the fitted
    flights; the covariance of (h, t_a) of a flight is sigma_noise^2 (J^T J)^-1. This
    assumes white Gaussian noise of one level and the model above (it knows g, m and the
    drag from `params`; nothing else moves the grain above s_c).

    **Arguments:**

    - `t`: frame times [s], 1-D, finite, strictly increasing.
    - `s`: tracked gaps above the plate [m], 1-D, finite, as long as `t`.
    - `params`: a scalar `Params`, geometry `"sphere-plate"`, g > 0 (its m, g, s_c, drag).
    - `margin`: the band above s_c left out [m], >= 0. `None`: 3 times the robust noise
      estimate (`noise_estimate`), at least 1e-6 m.
    - `min_frames`: the fewest frames a flight needs to be fitted (>= 3).

    **Returns:** a list of `FlightFit`, one per fitted flight, in time order.
    """
    return _fit_flights(t, s, params, margin, min_frames)[0]


def _fit_flights(t, s, params, margin, min_frames):
    """`fit_flights`, and the frame ranges of the flights it skipped."""
    m, g, s_c, k = _check_params(params, "fit_flights")
    t, s = check_record(t, s, min_frames)
    noise = _noise(s, s_c)
    if margin is None:
        margin = max(MARGIN_NOISE_FACTOR * noise, MARGIN_FLOOR)
    else:
        margin = float(margin)
        if not (math.isfinite(margin) and margin >= 0):
            raise ValueError(f"margin = {margin!r} m must be finite and >= 0")

    fits, skipped = [], []
    for start, stop in _runs(s > s_c + margin):
        n = stop - start
        if n < min_frames:
            skipped.append((start, stop))
            warnings.warn(
                f"fit_flights: skipped the flight in frames [{start}, {stop}) "
                f"(t = {t[start]:.6g} s): {n} frame(s) above s_c + margin, fewer than "
                f"min_frames = {min_frames}",
                stacklevel=2,
            )
            continue
        tf, sf = t[start:stop], s[start:stop]
        p, rss, k_eff, converged = _fit_one(params, tf, sf, g, k, held=False)
        held = False
        if start == 0:
            p_r, rss_r, k_r, conv_r = _fit_one(params, tf, sf, g, k, held=True)
            if rss_r <= rss + RELEASE_CHI2 * noise**2:
                p, rss, k_eff, converged, held = p_r, rss_r, k_r, conv_r, True
        if not converged:
            warnings.warn(
                f"fit_flights: Gauss-Newton did not converge for the flight in frames "
                f"[{start}, {stop})",
                RuntimeWarning,
                stacklevel=2,
            )
        fits.append((start, stop, p, rss, k_eff, held, converged))
    if not fits:
        raise ValueError(
            f"no flight with at least min_frames = {min_frames} frames above "
            f"s_c + margin = {s_c + margin:.6g} m in the record"
        )

    dof = sum(stop - start - 2 for start, stop, *_ in fits)
    sigma_noise = math.sqrt(sum(rss for _, _, _, rss, *_ in fits) / dof)
    out = []
    for start, stop, p, rss, k_eff, held, converged in fits:
        tf = t[start:stop]
        _, slope = _model(tf, p[0], p[1], g, k_eff, held)
        J = np.stack([np.ones_like(tf), slope], axis=1)
        JtJ = J.T @ J
        if np.linalg.cond(JtJ) < 1e14:
            cov = sigma_noise**2 * np.linalg.inv(JtJ)
            sigma_h, sigma_t_a = math.sqrt(cov[0, 0]), math.sqrt(cov[1, 1])
        else:  # t_a not identified (e.g. held past the last frame): h alone
            sigma_h, sigma_t_a = sigma_noise / math.sqrt(stop - start), math.inf
        h = float(p[0])
        out.append(
            FlightFit(
                h=h,
                t_a=float(p[1]),
                sigma_h=sigma_h,
                sigma_t_a=sigma_t_a,
                E=m * g * h,
                sigma_E=m * g * sigma_h,
                n_frames=stop - start,
                start=start,
                stop=stop,
                rms=math.sqrt(rss / (stop - start)),
                sigma_noise=sigma_noise,
                released=held,
                k=k_eff,
                converged=converged,
            )
        )
    return out, skipped


def apex_energies(
    t, s, params: Params, *, margin: float | None = None, min_frames: int = 5
) -> tuple[np.ndarray, np.ndarray]:
    """Bounce energies E_n = m g s_apex and their standard errors from a tracked record.

    The record is cut into free flights above s_c + `margin`, each fitted with the
    drag-aware ballistic model about its apex, and a record that starts with the grain at
    rest counts its release as the first apex; see `fit_flights` for the model, the release
    and the pooled uncertainty. Flights shorter than `min_frames` are skipped with a warning,
    so the energies returned are those of the fitted flights only, in time order: use
    `fit_flights` to see which frames (and apex times) each one came from.

    **Arguments:**

    - `t`: frame times [s], 1-D, finite, strictly increasing.
    - `s`: tracked gaps above the plate [m], 1-D, finite, as long as `t`.
    - `params`: a scalar `Params`, geometry `"sphere-plate"`, g > 0.
    - `margin`: the band above s_c left out [m]; `None`: 3 times the robust noise estimate,
      at least 1e-6 m.
    - `min_frames`: the fewest frames a flight needs to be fitted (>= 3).

    **Returns:** `(E, sigma)`, float64 numpy arrays [J], one entry per fitted flight.
    """
    fits = fit_flights(t, s, params, margin=margin, min_frames=min_frames)
    E = np.array([f.E for f in fits], dtype=np.float64)
    sigma = np.array([f.sigma_E for f in fits], dtype=np.float64)
    return E, sigma


def from_bounce_times(times, params: Params, *, drag: bool = True) -> np.ndarray:
    """Apex energies from the instants of successive impacts (the acoustic method).

    Each interval T_n = times[n + 1] - times[n] is taken as one free flight from the plate
    up to an apex and back down to the plate. Without drag the launch speed is v_n = g T_n / 2
    and E_n = m g h_n = m g^2 T_n^2 / 8. With Stokes drag the flight that leaves s = 0 at
    speed v and returns at time T has v T phi1(k T) = g T^2 phi2(k T), so
    v = g T phi2(k T) / phi1(k T) in closed form (the same as solving
    t_rise(v) + t_fall(h(v)) = T), and h = `impactsim.flight.rise(params, v).height`.
    With `drag="schiller-naumann"` params the rate is linearised as in `fit_flights`:
    k_eff = k times the Schiller-Naumann factor at the flight's RMS speed v / sqrt(3),
    iterated to a fixed point (first order).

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
            schiller_naumann_factor(v / math.sqrt(3.0), params.eta_air, params.R, params.rho_air)
        )
        k_new = k * factor
        done = np.max(np.abs(k_new - k_eff) / k_new) <= 1e-13
        k_eff = k_new
        if done:
            break
    return m * g * stokes_apex_height(k_eff, g, launch_speed(k_eff), np)


def read_track_csv(path) -> tuple[np.ndarray, np.ndarray]:
    """A tracked record from a CSV file with the header `t,s` (seconds, metres).

    `#` comment lines and blank lines are skipped, wherever they are. Errors are
    `ValueError`s naming the file and the 1-based line number.

    **Returns:** `(t, s)`, float64 numpy arrays.
    """
    import csv

    t, s, header = [], [], None
    with open(path, newline="", encoding="utf-8-sig") as handle:
        for lineno, row in enumerate(csv.reader(handle), start=1):
            fields = [field.strip() for field in row]
            if not fields or all(not f for f in fields) or fields[0].startswith("#"):
                continue
            if header is None:
                if sorted(fields) != ["s", "t"]:
                    raise ValueError(f"{path}, line {lineno}: the header must be t,s, got {row}")
                header = fields
                continue
            if len(fields) != 2:
                raise ValueError(f"{path}, line {lineno}: expected 2 fields, got {len(fields)}")
            try:
                values = dict(zip(header, (float(f) for f in fields)))
            except ValueError:
                raise ValueError(f"{path}, line {lineno}: non-numeric value in {row}") from None
            t.append(values["t"])
            s.append(values["s"])
    if header is None:
        raise ValueError(f"{path}: no header line t,s")
    return np.asarray(t, dtype=np.float64), np.asarray(s, dtype=np.float64)


def consecutive_apex_energies(
    t, s, params: Params, *, margin: float | None = None, min_frames: int = 5
) -> tuple[np.ndarray, np.ndarray]:
    """Apex energies of consecutive bounces only: like `apex_energies`, but the sequence
    stops at the first flight too short to fit (a return map pairs neighbours, and a skipped
    flight would pair two bounces that are not)."""
    fits, skipped = _fit_flights(t, s, params, margin, min_frames)
    if skipped:
        fits = [f for f in fits if f.start < skipped[0][0]]
    E = np.array([f.E for f in fits], dtype=np.float64)
    return E, np.array([f.sigma_E for f in fits], dtype=np.float64)
