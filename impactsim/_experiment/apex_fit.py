"""The flight models of a tracked record, and the least-squares fit of one flight.

A flight through its apex (or, held-then-released, from rest) under gravity and linear
drag, s(t) = h - g tau^2 phi2(k tau), fitted for (h, t_a) by Gauss-Newton; `tracking` cuts
the record into flights and pools their noise.
"""

from __future__ import annotations

import numpy as np

from .._model.forces import drag_factor
from .flight import phi1, phi2

_RTOL = 1e-12
_LOCAL = 1e-6  # Gauss-Newton steps below this (relative) are taken in full
_MAX_ITERATIONS = 100
_MAX_DRAG_ROUNDS = 10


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
    """Effective linear drag rate: Stokes, or Stokes times the drag law's factor at the RMS
    speed."""
    if params.drag == "stokes":
        return k
    _, slope = _model(t, p[0], p[1], g, k, held)
    if held:
        slope = slope[t > p[1]]
    v_rms = float(np.sqrt(np.mean(slope**2))) if slope.size else 0.0
    factor = drag_factor(v_rms, params.eta_air, params.R, params.rho_air, params.drag)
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
