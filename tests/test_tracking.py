"""Bounce energies from tracked heights and from impact times (impactsim.tracking).

Every record here is SYNTHETIC: free flights made from the closed form
`stokes_path` (or, for Schiller-Naumann drag, scipy's solve_ivp), sampled at
the paper's 491.3 frames/s, with the frames near the plate (s <= s_c: impact and bridge)
replaced by a non-ballistic filler, and, where stated, Gaussian tracking noise of 5-10 um.
"""

import math
import warnings

import jax.numpy as jnp
import numpy as np
import pytest

from impactsim._experiment.acoustic import from_bounce_times
from impactsim._experiment.flight import drag_rate, fall, phi1, phi2, rise, stokes_path
from impactsim._experiment.tracking import (
    FlightFit,
    apex_energies,
    fit_flights,
    noise_estimate,
)
from impactsim._model.params import Params

FPS = 491.3  # the paper's camera
DT = 1.0 / FPS
PARAMS = Params()  # a 1 mm glass bead, Vt = 0.25: s_c = 0.65 mm
# ten times the air viscosity: the drag visibly bends the flights (k tau ~ 0.2), so a
# drag-free parabola would miss the synthetic apexes by far more than the tolerances
DRAGGY = Params(eta_air=1.8e-3)
H0 = 0.02  # release gap [m]
BOUNCES = (0.012, 0.0075, 0.0045, 0.0028)  # later apex gaps [m], decreasing
GAP = 4e-3  # time spent below s_c between flights [s] (impact and bridge, not ballistic)


def _layout(params, H0=H0, bounces=BOUNCES, gap=GAP):
    """Apex gaps, apex times (the release at t = 0) and half-widths of each flight's window.

    The window of a flight of apex h spans its fall time from h to the plate on either side
    of the apex: it holds every frame of the flight above s_c (the rise side is faster).
    """
    apex = np.array([H0, *bounces], dtype=np.float64)
    half = np.asarray(fall(params, jnp.asarray(apex)).duration)
    t_a = np.zeros_like(apex)
    for n in range(1, len(apex)):
        t_a[n] = t_a[n - 1] + half[n - 1] + gap + half[n]
    return apex, t_a, half, t_a[-1] + half[-1] + gap


def _record(params, t, apex, t_a, half, filler="ramp"):
    """SYNTHETIC clean gaps at frame times `t` (any shape): the grain held at apex[0] until
    its release at t_a[0], then the flights through (t_a[n], apex[n]) from `stokes_path`;
    frames at or below s_c (or outside every window) get the filler: a sawtooth ramp below
    s_c, or zeros."""
    s_c = float(params.s_c)
    n = np.minimum(np.searchsorted(t_a + half, t), len(apex) - 1)
    inside = (t <= t_a[n] + half[n]) & ((t >= t_a[n] - half[n]) | (n == 0))
    tau = np.where(n == 0, np.maximum(t - t_a[n], 0.0), t - t_a[n])
    curve = np.asarray(stokes_path(params, jnp.asarray(apex[n]), 0.0, jnp.asarray(tau))[0])
    if filler == "zeros":
        below = np.zeros_like(t)
    else:
        below = s_c * (0.2 + 0.6 * np.mod(t / 7e-3, 1.0))
    return np.where(inside & (curve > s_c), curve, below)


def _frames(t_start, t_end, shape=()):
    """Frame times from `t_start` (array of record starts) at FPS until `t_end`."""
    t_start = np.asarray(t_start, dtype=np.float64)
    count = int(math.ceil((t_end - np.min(t_start)) * FPS))
    return t_start[..., None] + DT * np.arange(count)


# --- helpers --------------------------------------------------------------------------------


def test_host_and_jax_phi_agree():
    # the same formulas; numpy's and XLA's expm1 differ in the last bits, which the
    # cancellation in phi2 just above the series threshold lifts to ~1e-13
    x = np.concatenate([-np.logspace(-6, 1, 50), [0.0], np.logspace(-6, 1, 50), [9.9e-3, 1e-2]])
    np.testing.assert_allclose(phi1(x, np), np.asarray(phi1(jnp.asarray(x))), rtol=1e-15, atol=0)
    np.testing.assert_allclose(phi2(x, np), np.asarray(phi2(jnp.asarray(x))), rtol=1e-12, atol=0)


def test_noise_estimate_is_robust():
    """SYNTHETIC: the MAD of third differences within flights gives the noise back, and
    neither the impacts nor a filler of zeros near the plate fool it."""
    apex, t_a, half, t_end = _layout(PARAMS)
    t = _frames(np.full(40, -0.05), t_end)  # 40 records of ~200 frames
    rng = np.random.default_rng(0)
    for filler in ("ramp", "zeros"):
        clean = _record(PARAMS, t, apex, t_a, half, filler)
        noisy = clean + 7e-6 * rng.standard_normal(t.shape)
        est = np.array([noise_estimate(row, PARAMS) for row in noisy])
        assert np.mean(est) == pytest.approx(7e-6, rel=0.05)  # unbiased (MAD: ~11% each)
        assert np.all(np.abs(est / 7e-6 - 1) < 0.4)
        assert noise_estimate(clean[0], PARAMS) < 1e-8


# --- noise-free records -----------------------------------------------------------------------


@pytest.mark.parametrize("params", [PARAMS, DRAGGY], ids=["stokes", "stokes-10x"])
@pytest.mark.parametrize("filler", ["ramp", "zeros"])
@pytest.mark.parametrize("rest_frames", [0, 10])
def test_noise_free_record_is_recovered(params, filler, rest_frames):
    """SYNTHETIC, noise-free: every apex (the release first) to 1e-9 relative."""
    apex, t_a, half, t_end = _layout(params)
    t0 = -rest_frames * DT - (0.37 * DT if rest_frames else 0.0)  # 0: start at the release
    t = _frames(t0, t_end)
    s = _record(params, t, apex, t_a, half, filler)
    fits = fit_flights(t, s, params)
    assert len(fits) == len(apex)
    assert all(isinstance(f, FlightFit) and f.converged for f in fits)
    assert fits[0].released and not any(f.released for f in fits[1:])
    h = np.array([f.h for f in fits])
    np.testing.assert_allclose(h, apex, rtol=1e-9, atol=0)
    np.testing.assert_allclose([f.t_a for f in fits], t_a, rtol=0, atol=1e-9)
    assert [f.start for f in fits] == sorted(f.start for f in fits)
    assert all(f.stop - f.start == f.n_frames >= 5 for f in fits)
    assert all(f.rms < 1e-12 for f in fits)
    E, sigma = apex_energies(t, s, params)
    assert E.dtype == np.float64 and sigma.dtype == np.float64
    m_g = float(params.m * params.g)
    np.testing.assert_allclose(E, m_g * apex, rtol=1e-9, atol=0)
    assert np.all((sigma >= 0) & (sigma < 1e-9 * E))


def test_drag_matters_in_the_draggy_record():
    """The drag-aware model is what recovers DRAGGY's apexes: fitted as drag-free
    parabolas (k = 0), the same SYNTHETIC flights miss by far more than a camera's noise,
    and are refused as not one free flight instead of returned wrong."""
    apex, t_a, half, t_end = _layout(DRAGGY)
    t = _frames(0.0, t_end)
    s = _record(DRAGGY, t, apex, t_a, half)
    no_air = DRAGGY.replace(eta_air=0.0)
    with pytest.raises(ValueError, match=r"do not fit one free flight: rms 0.000\d+ m"):
        fit_flights(t, s, no_air)
    # with a tenth of the drag missing, the misfit is inside the camera's resolution:
    # the flights are returned, and visibly biased
    weaker = DRAGGY.replace(eta_air=0.95 * float(DRAGGY.eta_air))
    h = np.array([f.h for f in fit_flights(t, s, weaker)])
    assert np.max(np.abs(h / apex - 1)) > 1e-5


def test_record_starting_in_flight():
    """SYNTHETIC: a record that starts on a rising flight (not at rest) fits it as an apex,
    and one that starts mid-fall (the release before the first frame) recovers the release."""
    apex, t_a, half, t_end = _layout(PARAMS)
    # starts mid-rise of the second flight: the first run is rising, not a release
    t = _frames(t_a[1] - 0.5 * half[1], t_end)
    fits = fit_flights(t, _record(PARAMS, t, apex, t_a, half), PARAMS)
    assert not fits[0].released
    np.testing.assert_allclose([f.h for f in fits], apex[1:], rtol=1e-9)
    # starts 10.4 frames after the release: the release time is before the first frame
    t = _frames(10.4 * DT, t_end)
    fits = fit_flights(t, _record(PARAMS, t, apex, t_a, half), PARAMS)
    np.testing.assert_allclose([f.h for f in fits], apex, rtol=1e-9)
    np.testing.assert_allclose(fits[0].t_a, 0.0, atol=1e-9)


def test_short_flight_is_skipped_with_a_warning():
    """SYNTHETIC: a last bounce just above s_c (3-4 frames) is skipped, with a warning; the
    others are returned in time order."""
    s_c = float(PARAMS.s_c)
    bounces = (*BOUNCES, s_c + 1e-4)
    apex, t_a, half, t_end = _layout(PARAMS, bounces=bounces)
    t = _frames(0.0, t_end)
    s = _record(PARAMS, t, apex, t_a, half)
    with pytest.warns(UserWarning, match="skipped the flight"):
        E, sigma = apex_energies(t, s, PARAMS)
    np.testing.assert_allclose(E, float(PARAMS.m * PARAMS.g) * apex[:-1], rtol=1e-9)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        E3, _ = apex_energies(t, s, PARAMS, min_frames=3)  # now long enough: no warning
    assert len(E3) == len(apex)


@pytest.mark.parametrize("h", [0.005, 0.02, 0.05])
def test_schiller_naumann_first_order(h):
    """SYNTHETIC Schiller-Naumann flight (solve_ivp): the effective linear rate recovers the
    apex to 2e-6 relative, several times better than Stokes' rate alone (the error left is
    second order in the drag)."""
    from scipy.integrate import solve_ivp

    params = Params(drag="schiller-naumann")
    g, m, k = float(params.g), float(params.m), float(drag_rate(params))
    s_c = float(params.s_c)

    def rhs(_, y):
        v = y[1]
        Re = float(params.rho_air) * abs(v) * 2 * float(params.R) / float(params.eta_air)
        return [v, -g - k * (1 + 0.15 * Re**0.687) * v]

    # from the apex at t = 0, both ways in time, down to s_c; zeros below
    width = 1.05 * math.sqrt(2 * h / g)
    tt = np.arange(-width, width, DT) + 0.3 * DT
    back = solve_ivp(rhs, (0, tt[0]), [h, 0.0], t_eval=tt[tt < 0][::-1], rtol=1e-12, atol=1e-15)
    ahead = solve_ivp(rhs, (0, tt[-1]), [h, 0.0], t_eval=tt[tt >= 0], rtol=1e-12, atol=1e-15)
    s = np.concatenate([back.y[0][::-1], ahead.y[0]])
    s = np.where(s > s_c, s, 0.0)
    (fit,) = fit_flights(tt, s, params)
    assert fit.k > 2 * k  # Re ~ 30-100: the drag is several times Stokes'
    assert fit.h == pytest.approx(h, rel=2e-6)
    assert fit.E == pytest.approx(m * g * h, rel=2e-6)
    assert fit.t_a == pytest.approx(0.0, abs=5e-5)  # the odd part of the drag moves t_a
    try:
        (stokes_only,) = fit_flights(tt, s, params.replace(drag="stokes"))
    except ValueError as error:  # the highest flight: Stokes misses by more than a camera's
        assert "do not fit one free flight" in str(error) and h > 0.02  # noise: refused
    else:
        assert abs(fit.h / h - 1) < abs(stokes_only.h / h - 1) / 4


# --- noisy records: coverage and bias -----------------------------------------------------------


def _noisy_records(params, seeds, start_at_release):
    """SYNTHETIC records, one per seed: random sampling phase, noise 5-10 um (one level per
    record). Returns (t, s, apex, m g)."""
    rng = np.random.default_rng(seeds)
    apex, t_a, half, t_end = _layout(params)
    if start_at_release:
        t0 = np.zeros(seeds)
    else:
        t0 = -DT * (3 + 5 * rng.random(seeds))  # 3-8 frames at rest, then the release
    t = _frames(t0, t_end)
    clean = _record(params, t, apex, t_a, half)
    sigma = rng.uniform(5e-6, 10e-6, size=(seeds, 1))
    return t, clean + sigma * rng.standard_normal(t.shape), apex, float(params.m * params.g)


@pytest.mark.slow
@pytest.mark.parametrize("start_at_release", [False, True], ids=["rest-first", "at-release"])
def test_noisy_coverage_and_bias(start_at_release):
    seeds = 250
    t, s, apex, m_g = _noisy_records(PARAMS, seeds, start_at_release)
    E = np.empty((seeds, len(apex)))
    sigma = np.empty_like(E)
    for i in range(seeds):
        E[i], sigma[i] = apex_energies(t[i], s[i], PARAMS)
    z = (E - m_g * apex) / sigma
    covered = np.abs(z) <= 1.0
    p = math.erf(1 / math.sqrt(2))  # 0.6827
    n = covered.size
    tol = 3 * math.sqrt(p * (1 - p) / n)
    assert abs(covered.mean() - p) <= tol, (covered.mean(), p, tol)
    # each flight alone (the release included), over the seeds
    tol_one = 3 * math.sqrt(p * (1 - p) / seeds)
    assert np.all(np.abs(covered.mean(axis=0) - p) <= tol_one), covered.mean(axis=0)
    bias = E.mean(axis=0) / (m_g * apex) - 1
    assert np.all(np.abs(bias) < 5e-3), bias
    # the bias is also statistically zero: within 4 standard errors of the mean
    assert np.all(np.abs(z.mean(axis=0)) <= 4 / math.sqrt(seeds)), z.mean(axis=0)
    # and the reported sigma is the scatter's
    assert np.all(np.abs(z.std(axis=0) - 1) < 0.15), z.std(axis=0)


# --- the acoustic method ----------------------------------------------------------------------


def _impact_times(params, v):
    """SYNTHETIC impact times: flights launched from the plate at speeds `v`, rise and fall
    from the flight module (`_experiment.flight`), in closed form."""
    up = rise(params, jnp.asarray(v), method="closed-form")
    down = fall(params, up.height, method="closed-form")
    T = np.asarray(up.duration + down.duration)
    return np.concatenate([[0.1], 0.1 + np.cumsum(T)]), np.asarray(up.height)


@pytest.mark.parametrize("params", [PARAMS, DRAGGY], ids=["stokes", "stokes-10x"])
def test_bounce_times_round_trip(params):
    v = np.array([0.8, 0.6, 0.45, 0.3, 0.2, 0.1, 0.05])
    times, h = _impact_times(params, v)
    E = from_bounce_times(times, params)
    assert E.dtype == np.float64 and E.shape == v.shape
    np.testing.assert_allclose(E, float(params.m * params.g) * h, rtol=1e-10, atol=0)


def test_bounce_times_drag_free_formula_and_sign():
    times = np.array([0.0, 0.12, 0.21, 0.28, 0.33])
    T = np.diff(times)
    m, g = float(PARAMS.m), float(PARAMS.g)
    assert np.array_equal(from_bounce_times(times, PARAMS, drag=False), m * g**2 * T**2 / 8)
    no_air = PARAMS.replace(eta_air=0.0)
    np.testing.assert_allclose(from_bounce_times(times, no_air), m * g**2 * T**2 / 8, rtol=1e-14)
    # To first order drag only shifts the apex in time (the rise is shorter by as much as the
    # fall is longer); to second order the flight of apex h lasts 2 t0 (1 + (k t0)^2 / 36),
    # t0 = sqrt(2 h / g): longer, so the same interval means a LOWER apex with drag, by
    # k^2 T^2 / 72 relative.
    for params, rtol in ((PARAMS, 1e-5), (DRAGGY, 2e-3)):
        k = float(drag_rate(params))
        with_drag = from_bounce_times(times, params)
        without = from_bounce_times(times, params, drag=False)
        assert np.all(with_drag < without)
        np.testing.assert_allclose(without / with_drag - 1, (k * T) ** 2 / 72, rtol=rtol)
    sn = Params(drag="schiller-naumann")
    assert np.all(from_bounce_times(times, sn) < from_bounce_times(times, sn, drag=False))


def test_bounce_times_schiller_naumann_below_stokes():
    """More drag (Schiller-Naumann), a lower apex for the same interval."""
    times = np.array([0.0, 0.12, 0.21, 0.28])
    stokes = from_bounce_times(times, PARAMS)
    sn = from_bounce_times(times, Params(drag="schiller-naumann"))
    assert np.all(sn < stokes)


# --- bad input ---------------------------------------------------------------------------------


def _good_record():
    apex, t_a, half, t_end = _layout(PARAMS)
    t = _frames(0.0, t_end)
    return t, _record(PARAMS, t, apex, t_a, half)


@pytest.mark.parametrize(
    "change, match",
    [
        (lambda t, s: (t, s[:-1]), "same length"),
        (lambda t, s: (t[None], s[None]), "1-D"),
        (lambda t, s: (t, np.where(np.arange(len(s)) == 7, np.nan, s)), r"s\[7\] = nan"),
        (lambda t, s: (np.where(np.arange(len(t)) == 3, np.inf, t), s), r"t\[3\] = inf"),
        (lambda t, s: (np.where(np.arange(len(t)) == 5, t[4], t), s), "strictly increasing"),
        (lambda t, s: (t[:4], s[:4]), "fewer than min_frames"),
        (lambda t, s: (t, np.zeros_like(s)), "no flight"),
    ],
)
def test_bad_records(change, match):
    t, s = change(*_good_record())
    with pytest.raises(ValueError, match=match):
        apex_energies(t, s, PARAMS)


def test_bad_options():
    t, s = _good_record()
    with pytest.raises(ValueError, match="margin"):
        apex_energies(t, s, PARAMS, margin=-1e-6)
    with pytest.raises(ValueError, match="margin"):
        apex_energies(t, s, PARAMS, margin=float("nan"))
    with pytest.raises(ValueError, match="min_frames"):
        apex_energies(t, s, PARAMS, min_frames=2)
    with pytest.raises(TypeError, match="min_frames"):  # a wrong type is a TypeError
        apex_energies(t, s, PARAMS, min_frames=4.0)
    with pytest.raises(ValueError, match="sphere-plate"):
        apex_energies(t, s, Params(geometry="sphere-sphere"))
    with pytest.raises(ValueError, match="gravity"):
        apex_energies(t, s, Params(g=0.0))
    with pytest.raises(ValueError, match="scalar"):
        apex_energies(t, s, Params(R=jnp.array([1e-3, 2e-3])))
    with pytest.raises(TypeError, match="Params"):
        apex_energies(t, s, None)


@pytest.mark.parametrize(
    "times, match",
    [
        ([0.1], "at least 2"),
        ([[0.0, 0.1]], "1-D"),
        ([0.0, 0.1, 0.1], "strictly increasing"),
        ([0.0, 0.2, 0.1], "strictly increasing"),
        ([0.0, float("nan")], "not finite"),
    ],
)
def test_bad_bounce_times(times, match):
    with pytest.raises(ValueError, match=match):
        from_bounce_times(times, PARAMS)
