"""Exact terminal events inside the step that crossed them: which condition crossed
(`crossed`, `first_true`), where on the step's dense output (`locate_in_step`, Illinois regula
falsi), then Newton on the step map itself (`event_in_step`, `newton_to_event`); see
`integrator` for why."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from .dopri8 import Interpolant, rk_stages, rk_step

_LOCATE_ITERATIONS = 40  # Illinois iterations on the interpolant (cheap)
_LOCATE_TOL = 1e-14  # bracket width, as a fraction of the step
# A Newton correction above this (a fraction of the step) is followed by a second Newton
# step from a real step
_NEWTON_AGAIN = 1e-4
# Below this correction the move's second-order term is dropped: it is <= 0.5e-14 h^2 |f'f|.
# Events located on a smooth step's interpolant need corrections of <= 1e-8 (a benchmark
# batch of 2000: at most 4e-8); those past a kink 1e-6 and more.
_CURVED = 1e-7


def crossed(old, new, up):
    """Did an event condition cross zero from `old` to `new`? `up`: upwards (True) or
    downwards (False); a Python bool, or a boolean array (directions as data)."""
    if isinstance(up, bool):
        return ((old <= 0) & (new > 0)) if up else ((old > 0) & (new <= 0))
    return jnp.where(up, (old <= 0) & (new > 0), (old > 0) & (new <= 0))


def first_true(flags):
    """One-hot of the first True in `flags` (priority order)."""
    out, seen = [], jnp.zeros((), bool)
    for f in flags:
        out.append(f & ~seen)
        seen = seen | f
    return out, seen


def event_in_step(
    rhs,
    values,
    y,
    h,
    k,
    args,
    g,
    g_end,
    fired,
    directions,
    active,
    *,
    components=None,
    looped=False,
):
    """The event inside the step of size h from y that crossed it, exactly on its surface.

    `values(y)`: the event conditions; `g`, `g_end`: their values at the step's ends;
    `fired`: one flag per condition, the one that crossed at the end; `components`: the
    state components the conditions read (the interpolant keeps only those; for a state
    that is a pytree, a function that takes them, `dopri8.Interpolant`). The step's stages
    are formed again (held constant), the event located on their interpolant
    (`locate_in_step`), then one step to it and Newton on the surface (`newton_to_event`).

    Returns `(fraction, index, y_event)`: the event's fraction of the step, which condition
    fires, and the state there.
    """
    ks = jax.lax.stop_gradient(rk_stages(rhs, y, h, k, args, looped=looped))
    interpolant = Interpolant(y, h, ks, components)
    theta, index = locate_in_step(values, interpolant, g, g_end, fired, directions, active)

    # Newton from a real step to the located point. The interpolant is only ~h^6 accurate,
    # and far less where the step runs on past the event into a kink of the field (a grain
    # caught by the bridge, falling back through s = 0 within its last step: the root 1 %
    # off, the ledger open by 3e-5). The move to the root is quadratic (its error ~
    # correction^3; a linear one left 3.5e-8 of a ledger open at a correction of ~1e-6), and
    # where the correction exceeds _NEWTON_AGAIN, Newton once more from a real step to the
    # corrected point. One loop of one or two rounds, so that the program holds the step
    # once; a second round runs, under `vmap`, only if some member needs it.
    def newton_from_step(carry):
        rnd, theta, _, _ = carry
        theta = jax.lax.stop_gradient(theta)
        y_theta, _, k_theta = rk_step(rhs, y, theta * h, k, args, looped=looped)

        # the second derivative along the solution, f' f: one JVP of the field
        def curvature():
            second = jax.jvp(lambda z: rhs(z, args), (y_theta,), (k_theta,))[1]
            return jax.tree.map(lambda d: h * h * d, second)

        dy_dtheta = jax.tree.map(lambda k_i: h * k_i, k_theta)
        y_event, correction = newton_to_event(
            lambda z: values(z)[index], y_theta, dy_dtheta, theta, active, curvature
        )
        return rnd + 1, theta + correction, y_event, correction

    def again(carry):
        rnd, _, _, correction = carry
        return (rnd == 0) | ((rnd == 1) & active & (jnp.abs(correction) > _NEWTON_AGAIN))

    start = (0, theta, y, jnp.zeros_like(theta))
    _, fraction, y_event, _ = jax.lax.while_loop(again, newton_from_step, start)
    return fraction, index, y_event


def if_any(active, fn, operand):
    """fn(operand) where `active`, else operand, as a loop of at most one iteration: under
    `vmap` it runs only if some member is active (a `cond` would run for all of them)."""

    def body(carry):
        return jnp.ones((), bool), fn(carry[1])

    return jax.lax.while_loop(
        lambda carry: active & ~carry[0], body, (jnp.zeros((), bool), operand)
    )[1]


def locate_in_step(values, interpolant, g, g_end, fired, directions, active):
    """Where inside a step the first event fires.

    `interpolant(theta)`: the state at that fraction of the step, without tangents (the
    step's `Interpolant`, or the stiff integrator's step map itself).
    `values(y)`: the event conditions; `g`, `g_end`: their values at the step's ends;
    `fired`: one flag per condition, the one that crossed at the end. Returns `(theta,
    index)`: the fraction of the step (no tangent) and the condition that fires there.

    A condition can cross twice inside one step and show no sign change at its ends: a
    grain that rises just past the rupture gap and falls back turns (the speed event
    fires) above s_c. So every other condition is checked at the located point; one that
    has already crossed fired earlier, and is located on (0, theta) in a second round.
    Both rounds are one loop, so that the program holds the interpolant once: for the
    stiff integrator each evaluation is a whole step, and its three copies were a quarter
    of the compiled size of every impact program with traced parameters.
    """

    def search(carry):
        rnd, index, theta_max, g_hi, _, _ = carry
        theta, g_at = illinois(lambda f: values(interpolant(f * theta_max)), index, g, g_hi, active)
        theta, g_at = jax.lax.stop_gradient((theta * theta_max, g_at))
        earlier, any_earlier = first_true(
            [(index != i) & crossed(g[i], g_at[i], d) for i, d in enumerate(directions)]
        )
        again = active & any_earlier & (rnd == 0)  # the second round does not check again
        index = jnp.where(again, jnp.argmax(jnp.stack(earlier)), index)
        return rnd + 1, index, theta, g_at, theta, again

    one = jnp.ones_like(g_end[0])
    init = (0, jnp.argmax(fired), one, g_end, one, jnp.ones((), bool))
    _, index, _, _, theta, _ = jax.lax.while_loop(lambda c: c[5], search, init)
    return theta, index


def newton_to_event(value, y_theta, dy_dtheta, theta, active, curvature=None):
    """One Newton step on the step map from the interpolant's root `theta`.

    `value(y)`: the firing condition; `y_theta`: the step map's state at theta;
    `dy_dtheta`: h f(y_theta); `curvature()`, if given: h^2 f'(y_theta) f(y_theta), which
    makes the move to the root quadratic where the correction exceeds `_CURVED`. Returns
    `(y_event, correction)` (theta + correction is the event's fraction of the step).

    The correction -g / g' carries the implicit-function-theorem tangent (g' held fixed:
    second order at the root), and so does the state, moved along dy/dtheta = h f(y_theta).
    That is the ODE's own derivative, which the step map's matches to its local error
    (~rtol); it comes free (FSAL: the step's last stage is f at its end), where a JVP of
    the step would cost two more steps. The error of the linear move is ~ correction^2
    h^2 |f'f| / 2: negligible on a smooth step (corrections ~1e-8), not past a kink.
    """
    g_theta, dg_dtheta = jax.jvp(value, (y_theta,), (dy_dtheta,))
    dy_dtheta, dg_dtheta = jax.lax.stop_gradient((dy_dtheta, dg_dtheta))
    usable = active & (dg_dtheta != 0) & jnp.isfinite(dg_dtheta)
    correction = -g_theta / jnp.where(usable, dg_dtheta, 1.0)
    correction = jnp.where(usable, jnp.clip(correction, -theta, 1.0 - theta), 0.0)
    y_event = jax.tree.map(lambda y_i, d_i: y_i + correction * d_i, y_theta, dy_dtheta)
    if curvature is not None:
        # computed only where it matters: under `vmap`, a batch whose members all located
        # their events to <= _CURVED skips the JVP. The value only: the tangent stays the
        # linear move's, the implicit function theorem's to first order (the curvature in
        # it too put d eps / d alpha 1e-8 off)
        curved = usable & (jnp.abs(correction) > _CURVED)
        zero = jax.tree.map(jnp.zeros_like, y_theta)
        second = if_any(curved, lambda _: curvature(), zero)
        y_event = jax.tree.map(
            lambda y_i, s_i: y_i + jax.lax.stop_gradient(0.5 * correction**2 * s_i), y_event, second
        )
    return y_event, correction


def illinois(fn, index, g_lo, g_hi, active):
    """A root of fn(theta)[index] on (0, 1) by Illinois regula falsi, given fn's values
    g_lo at 0 and g_hi at 1 (fn returns every condition, so that the caller has them all
    at the root without evaluating fn there again).

    Returns `(theta, fn(theta))` at the best point evaluated (or the better end), to
    ~1e-12 of the bracket.
    """
    g_lo_all, g_hi_all = g_lo, g_hi
    g_lo, g_hi = g_lo[index], g_hi[index]
    g_tol = 1e-12 * (jnp.abs(g_lo) + jnp.abs(g_hi))
    zero = jnp.zeros_like(g_lo)
    start_at_hi = jnp.abs(g_hi) < jnp.abs(g_lo)

    def step(carry):
        lo, hi, g_lo, g_hi, side, it, best, g_best, at_best = carry
        theta = (lo * g_hi - hi * g_lo) / (g_hi - g_lo)
        theta = jnp.where(jnp.isfinite(theta) & (theta > lo) & (theta < hi), theta, 0.5 * (lo + hi))
        at_theta = fn(theta)
        g_theta = at_theta[index]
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
        better = jnp.abs(g_theta) < g_best
        best = jnp.where(better, theta, best)
        g_best = jnp.where(better, jnp.abs(g_theta), g_best)
        at_best = jnp.where(better, at_theta, at_best)
        side = jnp.where(same_as_lo, 1, -1)
        return lo, hi, g_lo, g_hi, side, it + 1, best, g_best, at_best

    def going(carry):
        lo, hi, _, _, _, it, _, g_best, _ = carry
        return active & (hi - lo > _LOCATE_TOL) & (g_best > g_tol) & (it < _LOCATE_ITERATIONS)

    init = (
        zero,
        zero + 1.0,
        g_lo,
        g_hi,
        0,
        0,
        jnp.where(start_at_hi, 1.0, 0.0) + zero,
        jnp.minimum(jnp.abs(g_lo), jnp.abs(g_hi)),
        jnp.where(start_at_hi, g_hi_all, g_lo_all),
    )
    out = jax.lax.while_loop(going, step, init)
    return out[6], out[8]
