"""Bounce energies from a tracked trajectory or from the sounds of the impacts.

Two ways to measure the apex energies E_n = m g s_apex of a bouncing grain:

- `apex_energies` (and the richer `fit_flights`): from a camera record of the gap s(t). The
  record is cut into flights (the frames above the bridge's rupture gap s_c, with a noise
  margin, cut again at impacts no frame saw: `segmentation`); each flight is fitted with
  the drag-aware ballistic model about its apex, s(t) = h - g tau^2 phi2(k tau),
  tau = t - t_a (exact for Stokes drag); the apex energy is m g h, with a standard error
  from the pooled residual noise of the whole record.
- `from_bounce_times` (`acoustic`): the acoustic method, from the instants of successive
  impacts.

This is host code (numpy): records have a different number of frames per flight, so the
fits run eagerly, flight by flight, in float64.
"""

from __future__ import annotations

import dataclasses
import math
import warnings

import numpy as np

from .._core.files import DataFileError, csv_rows
from .._model.params import Params
from .apex_fit import _fit_one, _model
from .checks import _check_finite, _check_params, _check_times, _scalar
from .segmentation import MAX_GAP, Segmenter, runs

MIN_FRAMES = 3  # two parameters per flight, and at least one degree of freedom left
MARGIN_FLOOR = 1e-6  # [m], the smallest default margin above s_c
MARGIN_NOISE_FACTOR = 3.0  # default margin: this many noise standard deviations
RELEASE_CHI2 = 9.0  # the held model is kept unless the apex model beats it by 3 sigma
_MAD_TO_SIGMA = 1.482602218505602  # 1 / Phi^-1(3/4): MAD -> sigma for a Gaussian
_THIRD_DIFFERENCE_GAIN = math.sqrt(20.0)  # std of (1, -3, 3, -1) applied to white noise


# --- input checks ----------------------------------------------------------------------


def check_record(t, s, min_frames) -> tuple[np.ndarray, np.ndarray]:
    if isinstance(min_frames, bool) or not isinstance(min_frames, int | np.integer):
        raise TypeError(f"min_frames must be an int, got {min_frames!r}")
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
    pieces = [np.diff(s[a:b], 3) for a, b in runs(s > s_c) if b - a >= 4]
    if not pieces:
        return 0.0
    d3 = np.concatenate(pieces)
    return float(_MAD_TO_SIGMA * np.median(np.abs(d3)) / _THIRD_DIFFERENCE_GAIN)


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
    - `outliers`: indices of frames in `[start, stop)` left out of the fit (a lost track, or
      a frame beyond 5 sigma of the robust noise from the fit).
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
    outliers: tuple[int, ...] = ()


def fit_flights(
    t, s, params: Params, *, margin: float | None = None, min_frames: int = 5
) -> list[FlightFit]:
    """Cut a tracked record into free flights and fit each about its apex.

    **Segmentation** (`segmentation`). Frames with s <= s_c + `margin` (s_c, or the film
    thickness h_film where that is larger) are near the plate (in the impact or the bridge,
    not free flight) and are left out; the runs of frames above are cut further where an
    impact left no frame near the plate (a kink: an interior local minimum where two flights
    fit the frames next to it better than one by 5 noise sigma, both reaching the plate
    within a frame interval), and runs that one flight fits across a gap of at most two
    frames (a lost track) are joined. Frames beyond 5 noise sigma of their flight's fit are
    rejected as outliers (`FlightFit.outliers`, with a `UserWarning`). Flights shorter than
    `min_frames` are skipped with a warning; the others are returned, in time order.

    **Model.** Each flight is fitted by least squares with s(t) = h - g tau^2 phi2(k tau),
    tau = t - t_a, the flight through an apex at (t_a, h) under gravity and Stokes drag
    (k = 6 pi eta_air R / m, `flight.drag_rate`): exact for Stokes drag, for
    either sign of tau. Gauss-Newton from the vertex of a parabola fit, converged to ~1e-12
    relative. With another drag law (`"schiller-naumann"`, `"morrison"`) the drag is
    linearised: k_eff = k times the law's factor at the flight's RMS speed (iterated with
    the fit). That is first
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

    threshold = s_c + margin

    # the record may start with the grain at rest before its release: a piece that starts
    # in the record's first run, or just after it (a lost track while held), is fitted both
    # ways, by the segmentation (judging cuts and joins) and for the result alike
    first_runs = runs(s > threshold)
    releasing = first_runs[0][1] + MAX_GAP if first_runs and first_runs[0][0] == 0 else -1

    fitted = {}  # the segmentation asks for the same frames again (cut, join, rejection)

    def fit(frames):
        """(p, rss, k_eff, held, converged) of one flight in `frames`."""
        key = np.asarray(frames, np.int64).tobytes()
        if key not in fitted:
            fitted[key] = _fit_both_ways(frames)
        return fitted[key]

    def _fit_both_ways(frames):
        tf, sf = t[frames], s[frames]
        p, rss, k_eff, converged = _fit_one(params, tf, sf, g, k, held=False)
        if frames[0] <= releasing:
            p_r, rss_r, k_r, conv_r = _fit_one(params, tf, sf, g, k, held=True)
            if rss_r <= rss + RELEASE_CHI2 * noise**2:
                return p_r, rss_r, k_r, True, conv_r
        return p, rss, k_eff, False, converged

    def one_flight(frames):
        """What `Segmenter` asks of a flight: rss, threshold crossings, residuals."""
        p, rss, k_eff, held, _ = fit(frames)
        model, _ = _model(t[frames], p[0], p[1], g, k_eff, held)
        above = p[0] - threshold
        half = math.sqrt(2.0 * above / g) if above > 0 else math.nan
        rise = math.nan if held else p[1] - half  # a release does not rise
        return rss, (rise, p[1] + half), s[frames] - model

    fits, skipped = [], []
    for frames, outliers in Segmenter(t, s, threshold, noise, one_flight).flights():
        start, stop, n = int(frames[0]), int(frames[-1]) + 1, len(frames)
        if n < min_frames:
            skipped.append((start, stop))
            warnings.warn(
                f"fit_flights: skipped the flight in frames [{start}, {stop}) "
                f"(t = {t[start]:.6g} s): {n} frame(s) above s_c + margin, fewer than "
                f"min_frames = {min_frames}",
                stacklevel=2,
            )
            continue
        if len(outliers):
            warnings.warn(
                f"fit_flights: {len(outliers)} frame(s) of the flight in frames [{start}, "
                f"{stop}) rejected as outliers: {outliers.tolist()}",
                stacklevel=2,
            )
        p, rss, k_eff, held, converged = fit(frames)
        if not converged:
            warnings.warn(
                f"fit_flights: Gauss-Newton did not converge for the flight in frames "
                f"[{start}, {stop})",
                RuntimeWarning,
                stacklevel=2,
            )
        fits.append((frames, outliers, p, rss, k_eff, held, converged))
    if not fits:
        raise ValueError(
            f"no flight with at least min_frames = {min_frames} frames above "
            f"s_c + margin = {s_c + margin:.6g} m in the record"
        )

    _check_one_flight_each(t, fits, noise)
    dof = sum(len(frames) - 2 for frames, *_ in fits)
    sigma_noise = math.sqrt(sum(rss for _, _, _, rss, *_ in fits) / dof)
    out = []
    for frames, outliers, p, rss, k_eff, held, converged in fits:
        tf = t[frames]
        _, slope = _model(tf, p[0], p[1], g, k_eff, held)
        J = np.stack([np.ones_like(tf), slope], axis=1)
        JtJ = J.T @ J
        if np.linalg.cond(JtJ) < 1e14:
            cov = sigma_noise**2 * np.linalg.inv(JtJ)
            sigma_h, sigma_t_a = math.sqrt(cov[0, 0]), math.sqrt(cov[1, 1])
        else:  # t_a not identified (e.g. held past the last frame): h alone
            sigma_h, sigma_t_a = sigma_noise / math.sqrt(len(frames)), math.inf
        h = float(p[0])
        out.append(
            FlightFit(
                h=h,
                t_a=float(p[1]),
                sigma_h=sigma_h,
                sigma_t_a=sigma_t_a,
                E=m * g * h,
                sigma_E=m * g * sigma_h,
                n_frames=len(frames),
                start=int(frames[0]),
                stop=int(frames[-1]) + 1,
                rms=math.sqrt(rss / len(frames)),
                sigma_noise=sigma_noise,
                released=held,
                k=k_eff,
                converged=converged,
                outliers=tuple(int(i) for i in outliers),
            )
        )
    return out, skipped


# [m]: the least noise `_check_one_flight_each` judges a misfit against: a camera's
# tracking noise is 5-20 um; a merged pair of flights misses by the bounce's height
MISFIT_FLOOR = 5e-6


def _check_one_flight_each(t, fits, noise) -> None:
    """Refuse a piece that one free flight does not describe: its residuals far beyond the
    record's robust noise, at least `MISFIT_FLOOR` (chi^2 past its mean by more than ~8
    standard deviations). Its apex energy would be wrong, and its residuals would inflate
    every reported sigma. Two flights merged leave residuals of the bounce's height (0.1 mm
    and more); the floor keeps a noise-free synthetic record from being refused for the
    flight model's own micrometres (a Stokes fit of a Schiller-Naumann flight)."""
    variance = max(noise, MISFIT_FLOOR) ** 2
    for frames, _, _, rss, *_ in fits:
        dof = len(frames) - 2
        chi2 = rss / variance
        if chi2 > dof + 8.0 * math.sqrt(2.0 * dof) + 50.0:
            start, stop = int(frames[0]), int(frames[-1]) + 1
            raise ValueError(
                f"fit_flights: frames [{start}, {stop}) (t = {t[start]:.6g} to "
                f"{t[stop - 1]:.6g} s) do not fit one free flight: rms "
                f"{math.sqrt(rss / len(frames)):.3g} m against a tracking noise of "
                f"{math.sqrt(variance):.3g} m (chi^2 = {chi2:.4g} for {dof} degrees of "
                "freedom). Two bounces merged where no frame saw the impact and no kink "
                "showed it, a grain the drag law of params does not describe, or a record "
                "of something else: check the record (and params.drag)."
            )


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


def read_track_csv(path) -> tuple[np.ndarray, np.ndarray]:
    """A tracked record from a CSV file with the header `t,s` (seconds, metres).

    `#` comment lines and blank lines are skipped, wherever they are. Errors are
    `DataFileError`s (`ValueError`s) naming the file and the 1-based line number: not UTF-8
    text, no header, a wrong number of fields, a value that is not a finite number, a time
    not after the one before (a repeated or reordered frame).

    **Returns:** `(t, s)`, float64 numpy arrays.
    """
    t, s, header = [], [], None

    def fail(lineno, message):
        raise DataFileError(f"{path}, line {lineno}: {message}")

    last = None
    for lineno, fields in csv_rows(path):
        row = fields
        if header is None:
            if sorted(fields) != ["s", "t"]:
                fail(lineno, f"the header must be t,s, got {','.join(row)!r}")
            header = fields
            continue
        if len(fields) != 2:
            fail(lineno, f"expected 2 fields, got {len(fields)}")
        try:
            values = dict(zip(header, (float(f) for f in fields)))
        except ValueError:
            fail(lineno, f"non-numeric value in {','.join(row)!r}")
        if not all(map(math.isfinite, values.values())):
            fail(lineno, f"a value that is not finite: {','.join(row)!r}")
        if last is not None and not values["t"] > last[1]:
            fail(
                lineno,
                f"t = {values['t']!r} s is not after t = {last[1]!r} s on line {last[0]} "
                "(times must increase: a repeated or reordered frame?)",
            )
        last = (lineno, values["t"])
        t.append(values["t"])
        s.append(values["s"])
    if header is None:
        raise DataFileError(f"{path}: no header line t,s")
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
