"""A fused adaptive Runge-Kutta integrator with exact terminal events.

Why not only `diffrax.diffeqsolve`: under `vmap` over 10^4 impacts its general machinery
(controllers, dense output, event bookkeeping, root finder) costs ~2 us per impact and step
on this 2-core CPU, ten times what the ODE itself needs. This loop does one thing: Dormand-
Prince 8(5,3) steps (diffrax's own `Dopri8` tableau) with an I-controller in a single
`lax.while_loop` that XLA fuses, then locates the event inside the step that fired.
`backend="diffrax"` in `impact` runs the same phases through `diffeqsolve` instead; the tests
check that the two agree.

Event location: with y(theta) the RK step of size theta h from the last accepted state, the
event time solves g(theta) = cond(y(theta)) = 0 on the bracket (0, 1], found by Illinois
regula falsi. The step map is as accurate as any accepted step, so the event state is too.
Derivatives: the step sizes are held fixed (stop_gradient), and theta is differentiated by
the implicit function theorem (one Newton correction theta - g / g' whose primal change is
zero), so event-time derivatives are exact for the discrete scheme.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int, PyTree

_TABLEAU = diffrax.Dopri8.tableau
_A = [np.asarray(a, dtype=np.float64) for a in _TABLEAU.a_lower]
_B = np.asarray(_TABLEAU.b_sol, dtype=np.float64)
_B_ERR = np.asarray(_TABLEAU.b_error, dtype=np.float64)
_ORDER = 8
_SAFETY, _FACTOR_MIN, _FACTOR_MAX = 0.9, 0.2, 10.0
_LOCATE_ITERATIONS = 60
_LOCATE_TOL = 1e-14  # bracket width, as a fraction of the step


def _combine(coefficients, ks):
    total = None
    for c, k in zip(coefficients, ks):
        if c != 0.0:
            total = c * k if total is None else total + c * k
    return total


def rk_step(rhs, y, h, k0, args):
    """One Dopri8 step of size h from y (k0 = rhs(y)): (y1, error estimate, rhs(y1))."""
    ks = [k0]
    for a_row in _A:
        ks.append(rhs(y + h * _combine(a_row, ks), args))
    # FSAL: the last stage is evaluated at y1 itself
    y1 = y + h * _combine(_B, ks)
    err = h * _combine(_B_ERR, ks)
    return y1, err, ks[-1]


def _crossed(old, new, up: bool):
    return ((old <= 0) & (new > 0)) if up else ((old > 0) & (new <= 0))


def _first(flags):
    """One-hot of the first True in `flags` (priority order)."""
    out, seen = [], jnp.zeros((), bool)
    for f in flags:
        out.append(f & ~seen)
        seen = seen | f
    return out, seen


def integrate_to_event(
    rhs: Callable[[Float[Array, " n"], PyTree], Float[Array, " n"]],
    y0: Float[Array, " n"],
    args: PyTree,
    conditions: Sequence[Callable[[Float[Array, " n"], PyTree], Float[Array, ""]]],
    directions: Sequence[bool],
    skip: Bool[Array, ""],
    *,
    rtol: float,
    atol: float,
    max_steps: int,
    h0: float = 1e-3,
    t_max: float = 1e6,
) -> tuple[Float[Array, ""], Float[Array, " n"], list[Bool[Array, ""]], Int[Array, ""], Bool]:
    """Integrate y' = rhs(y) from t = 0 until one of `conditions` crosses zero.

    **Arguments:**

    - `rhs`: autonomous vector field `rhs(y, args)`.
    - `y0`, `args`: initial state and the field's parameters.
    - `conditions`, `directions`: event functions `cond(y, args)` in priority order, and
      whether each fires on an up-crossing (True) or a down-crossing (False).
    - `skip`: end before the first step (a masked batch member).
    - `rtol`, `atol`: tolerances of the RMS error norm; `max_steps`: accepted plus
      rejected steps allowed; `h0`: first trial step; `t_max`: time budget.

    **Returns:**

    `(t, y, fired, num_steps, ok)`: event time and state, one flag per condition, steps
    taken, and whether an event (or `skip`) ended the integration.
    """

    skip = jnp.asarray(skip, bool)

    def values(y):
        return jnp.stack([c(y, args) for c in conditions])

    def cond_fn(carry):
        t, y, k, h, g, steps, done, fired = carry
        return ~done & (steps < max_steps) & (t < t_max)

    def body_fn(carry):
        t, y, k, h, g, steps, done, fired = carry
        h = jax.lax.stop_gradient(h)
        y1, err, k1 = rk_step(rhs, y, h, k, args)
        scale = atol + rtol * jnp.maximum(jnp.abs(y), jnp.abs(y1))
        error = jnp.sqrt(jnp.mean((err / scale) ** 2))
        error = jnp.where(jnp.isfinite(error), error, jnp.inf)
        accept = error <= 1.0
        factor = _SAFETY * jnp.where(error > 0, error, 1e-10) ** (-1.0 / _ORDER)
        h_next = h * jnp.clip(jax.lax.stop_gradient(factor), _FACTOR_MIN, _FACTOR_MAX)
        g1 = values(y1)
        crossed = [_crossed(g[i], g1[i], d) & accept for i, d in enumerate(directions)]
        hit, any_hit = _first(crossed)
        move = accept & ~any_hit
        # on an event, keep the state before the step and its size: located below
        return (
            jnp.where(move, t + h, t),
            jnp.where(move, y1, y),
            jnp.where(move, k1, k),
            jnp.where(any_hit, h, h_next),
            jnp.where(move, g1, g),
            steps + 1,
            any_hit,
            jnp.stack(hit),
        )

    n_events = len(conditions)
    k0 = rhs(y0, args)
    init = (
        jnp.zeros((), y0.dtype),
        y0,
        k0,
        jnp.asarray(h0, y0.dtype),
        values(y0),
        jnp.zeros((), jnp.int32),
        skip,
        jnp.zeros((n_events,), bool),
    )
    t, y, k, h, g, steps, done, fired = jax.lax.while_loop(cond_fn, body_fn, init)
    hit = done & ~skip

    # --- locate the event inside the step [t, t + h] ---------------------------------
    index = jnp.argmax(fired)
    g_start = g[index]

    def event_value(theta):
        y_theta, _, _ = rk_step(rhs, y, theta * h, k, args)
        return values(y_theta)[index]

    def locate(carry):
        lo, hi, g_lo, g_hi, side, it = carry
        theta = (lo * g_hi - hi * g_lo) / (g_hi - g_lo)
        theta = jnp.where(jnp.isfinite(theta) & (theta > lo) & (theta < hi), theta, 0.5 * (lo + hi))
        g_theta = event_value(theta)
        same_as_lo = (g_theta > 0) == (g_lo > 0)
        # Illinois: halve the stale end's value when the same end is kept twice
        g_hi = jnp.where(same_as_lo & (side == 1), 0.5 * g_hi, g_hi)
        g_lo = jnp.where(~same_as_lo & (side == -1), 0.5 * g_lo, g_lo)
        lo, g_lo, hi, g_hi = (
            jnp.where(same_as_lo, theta, lo),
            jnp.where(same_as_lo, g_theta, g_lo),
            jnp.where(same_as_lo, hi, theta),
            jnp.where(same_as_lo, g_hi, g_theta),
        )
        side = jnp.where(same_as_lo, 1, -1)
        return lo, hi, g_lo, g_hi, side, it + 1

    def not_located(carry):
        lo, hi, g_lo, g_hi, side, it = carry
        return hit & (hi - lo > _LOCATE_TOL) & (g_lo != 0) & (it < _LOCATE_ITERATIONS)

    one = jnp.ones((), y0.dtype)
    lo, hi, g_lo, g_hi, _, n_locate = jax.lax.while_loop(
        not_located,
        lambda c: jax.lax.stop_gradient(locate(c)),
        jax.lax.stop_gradient((0.0 * one, one, g_start, event_value(one), 0, 0)),
    )
    theta = jnp.where(jnp.abs(g_lo) < jnp.abs(g_hi), lo, hi)
    theta = jnp.where(hit, theta, 0.0)
    # implicit function theorem: zero primal change, exact tangent -g_params / g_theta
    g_theta, slope = jax.jvp(event_value, (theta,), (jnp.ones_like(theta),))
    safe_slope = jnp.where(hit & (slope != 0), slope, 1.0)
    theta = theta - jnp.where(hit, g_theta - jax.lax.stop_gradient(g_theta), 0.0) / safe_slope
    y_event, _, _ = rk_step(rhs, y, theta * h, k, args)
    y_final = jnp.where(hit, y_event, y)
    t_final = t + jnp.where(hit, theta * h, 0.0)
    fired_flags = [fired[i] & hit for i in range(n_events)]
    return t_final, y_final, fired_flags, steps, done
