"""A fused adaptive Runge-Kutta integrator with exact terminal events.

Why not only `diffrax.diffeqsolve`: under `vmap` over 10^4 impacts its general machinery
(controllers, dense output, event bookkeeping, root finder) costs ~2 us per impact and step
on this 2-core CPU, ten times what the ODE itself needs. This loop does one thing: Prince-
Dormand 8(7) steps (diffrax's own `Dopri8` tableau) with an I-controller in a single
`lax.while_loop` that XLA fuses, then locates the event inside the step that fired.
`backend="diffrax"` in `impact` runs the same phases through `diffeqsolve` instead; the tests
check that the two agree.

Event location: with y(theta) the RK step of size theta h from the last accepted state, the
event time solves g(theta) = cond(y(theta)) = 0 on the bracket (0, 1]. The step map is as
accurate as any accepted step, so the event state is too. Illinois regula falsi on the
step's dense output (cheap: no force evaluations) finds theta to ~1e-7, and one Newton step
on the step map itself, with g' from the field at the located point, squares that error.
Why not regula falsi on the step map: each iteration is a full RK step, and under `vmap` the
loop runs until the slowest member converges (grazing events took up to 44 iterations, more
than the whole integration).
Derivatives: the step sizes are held fixed (stop_gradient), and the Newton step's tangent is
the implicit-function-theorem tangent -g_params / g_theta, so event-time derivatives are
exact for the discrete scheme.

Step-size control: an I-controller on the RMS error, with no growth on the step after a
rejection (Hairer, Norsett and Wanner, Solving ODEs I, II.4), which avoids the
accept-reject alternation that otherwise costs a few steps per phase.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int, PyTree

from .._core.results import RESULTS


class _Tableau:
    """diffrax's Dopri8 tableau as numpy arrays, read on first use: importing diffrax costs
    a new process ~1 s, which a process that loads its programs (`aot`) never needs."""

    def __init__(self):
        import diffrax

        tableau = diffrax.Dopri8.tableau
        self.A = [np.asarray(a, dtype=np.float64) for a in tableau.a_lower]
        self.B = np.asarray(tableau.b_sol, dtype=np.float64)
        self.B_ERR = np.asarray(tableau.b_error, dtype=np.float64)
        # Bogacki-Shampine dense output, as diffrax ships it: (14 stages, 6 coefficients)
        self.DENSE = np.asarray(diffrax.Dopri8.interpolation_cls.eval_coeffs, dtype=np.float64)
        # the stages as one matrix: row i combines k_0 .. k_13 into stage i + 1's argument
        self.STAGE_MATRIX = np.zeros((len(self.A), len(self.A) + 1))
        for i, row in enumerate(self.A):
            self.STAGE_MATRIX[i, : len(row)] = row


@functools.cache
def _tableau() -> _Tableau:
    return _Tableau()


_ORDER = 8
_SAFETY, _FACTOR_MIN, _FACTOR_MAX = 0.9, 0.2, 10.0
_LOCATE_ITERATIONS = 40  # Illinois iterations on the interpolant (cheap)
_LOCATE_TOL = 1e-14  # bracket width, as a fraction of the step
# A Newton correction above this (a fraction of the step) is followed by a second Newton
# step from a real step
_NEWTON_AGAIN = 1e-4
# Below this correction the move's second-order term is dropped: it is <= 0.5e-14 h^2 |f'f|.
# Events located on a smooth step's interpolant need corrections of <= 1e-8 (a benchmark
# batch of 2000: at most 4e-8); those past a kink 1e-6 and more.
_CURVED = 1e-7


def _combine(coefficients, ks):
    total = None
    for c, k in zip(coefficients, ks):
        if c != 0.0:
            total = c * k if total is None else total + c * k
    return total


def _stages_unrolled(rhs, y, h, k0, args):
    ks = [k0]
    for a_row in _tableau().A:
        ks.append(rhs(y + h * _combine(a_row, ks), args))
    return jnp.stack(ks)


def _stages_looped(rhs, y, h, k0, args):
    matrix = jnp.asarray(_tableau().STAGE_MATRIX, y.dtype)
    ks = jnp.zeros((matrix.shape[1],) + y.shape, y.dtype).at[0].set(k0)

    def stage(i, ks):
        combined = jnp.sum(matrix[i].reshape((-1,) + (1,) * y.ndim) * ks, axis=0)
        return ks.at[i + 1].set(rhs(y + h * combined, args))

    return jax.lax.fori_loop(0, matrix.shape[0], stage, ks)


def rk_stages(rhs, y, h, k0, args, looped=False):
    """The 14 stages of a Dopri8 step, stacked (14, n); FSAL: the last is rhs(y1).

    `looped`: the stages in a `fori_loop`, one copy of the field in the program instead
    of 13 (trace, lowering and XLA compile shrink), but several times slower per step
    under `vmap` (the loop blocks XLA's fusion). Even the two steps of event location,
    taken once per phase, cost an impact batch 20-50 % more run time looped (measured:
    benchmarks/README.md), so only scalar problems whose run time does not matter loop.
    """
    return (_stages_looped if looped else _stages_unrolled)(rhs, y, h, k0, args)


def rk_step(rhs, y, h, k0, args, looped=False):
    """One Dopri8 step of size h from y (k0 = rhs(y)): (y1, error estimate, rhs(y1))."""
    ks = rk_stages(rhs, y, h, k0, args, looped)
    # elementwise sums, not a matrix product: under vmap a small dot is several times slower
    y1 = y + h * _combine(_tableau().B, ks)
    err = h * _combine(_tableau().B_ERR, ks)
    return y1, err, ks[-1]


class Interpolant(eqx.Module):
    """diffrax's Dopri8 interpolant of one step, y(t + theta h), as a polynomial in theta.

    About h^6 accurate (rtol 1e-10 steps: ~1e-7), against h^9 for the step map, so it
    only finds the event time to start Newton. Its coefficients are formed once from the
    step's 14 stages; each evaluation is then a Horner sum (event location evaluates it
    tens of times). `components`: the state components to keep (all by default).
    """

    y: Float[Array, " n"]
    h: Float[Array, ""]
    coefficients: list[Float[Array, " n"]]  # highest power first, as `jnp.polyval`

    def __init__(self, y, h, ks, components=None):
        if components is not None:
            y, ks = y[jnp.asarray(components)], ks[:, jnp.asarray(components)]
        self.y, self.h = y, h
        stages = list(ks)
        self.coefficients = [_combine(column, stages) for column in _tableau().DENSE.T]

    def __call__(self, theta):
        total = self.coefficients[0]
        for c in self.coefficients[1:]:
            total = total * theta + c
        return self.y + self.h * theta * total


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
    looped: bool = False,
) -> tuple[Float[Array, ""], Float[Array, " n"], list[Bool[Array, ""]], Int[Array, ""], RESULTS]:
    """Integrate y' = rhs(y) from t = 0 until one of `conditions` crosses zero.

    **Arguments:**

    - `rhs`: autonomous vector field `rhs(y, args)`.
    - `y0`, `args`: initial state and the field's parameters.
    - `conditions`, `directions`: event functions `cond(y, args)` in priority order, and
      whether each fires on an up-crossing (True) or a down-crossing (False).
    - `skip`: end before the first step (a masked batch member).
    - `rtol`, `atol`: tolerances of the RMS error norm; `max_steps`: accepted plus
      rejected steps allowed; `h0`: first trial step; `t_max`: time budget.
    - `looped`: the stages of every step in a `fori_loop` (see `rk_stages`): a much smaller
      program, for integrations whose run time does not matter (one scalar problem).

    **Returns:**

    `(t, y, fired, num_steps, result)`: event time and state, one flag per condition, steps
    taken, and `RESULTS.successful` where an event (or `skip`) ended the integration,
    `max_steps_reached` or `time_budget_reached` where a budget did.
    """

    skip = jnp.asarray(skip, bool)

    def values(y):
        return jnp.stack([c(y, args) for c in conditions])

    def step(y, h, k):
        return rk_step(rhs, y, h, k, args, looped)

    t, y, k, h, g, g_end, steps, done, fired = step_to_event(
        step, values, rhs(y0, args), y0, directions, skip, rtol, atol, max_steps, h0, t_max
    )
    hit = done & ~skip

    # --- locate the event inside the step [t, t + h] ---------------------------------
    fraction, index, y_event = event_in_step(
        rhs, values, y, h, k, args, g, g_end, fired, directions, hit, looped=looped
    )
    return finish_at_event(t, y, h, fraction, index, y_event, hit, done, steps, max_steps, fired)


def step_to_event(step, values, k0, y0, directions, skip, rtol, atol, max_steps, h0, t_max):
    """The adaptive loop of an integration to an event, for any one-step method.

    `step(y, h, k)`: `(y1, error estimate, f(y1))` for a step of size h from y, k = f(y);
    `values(y)`: the event conditions. Steps until an accepted step's end crosses an event
    surface (that step is not taken: its start, size and condition values are returned for
    locating the event), or a budget is spent.

    Returns `(t, y, k, h, g, g_end, steps, done, fired)`: the state before the firing step,
    the condition values at both of its ends, one flag per condition (the one that crossed).
    """

    def cond_fn(carry):
        t, y, k, h, g, g_end, steps, done, fired, rejected = carry
        return ~done & (steps < max_steps) & (t < t_max)

    def body_fn(carry):
        t, y, k, h, g, g_end, steps, done, fired, rejected = carry
        h = jax.lax.stop_gradient(h)
        y1, err, k1 = step(y, h, k)
        accept, h_next = control_step(y, y1, err, h, rejected, rtol, atol)
        g1 = values(y1)
        crossings = [crossed(g[i], g1[i], d) & accept for i, d in enumerate(directions)]
        hit, any_hit = first_true(crossings)
        move = accept & ~any_hit
        # on an event, keep the state before the step and its size: located below
        return (
            jnp.where(move, t + h, t),
            jnp.where(move, y1, y),
            jnp.where(move, k1, k),
            jnp.where(any_hit, h, h_next),
            jnp.where(move, g1, g),
            g1,  # on an event: the condition values at the end of the firing step
            steps + 1,
            any_hit,
            jnp.stack(hit),
            ~accept,
        )

    g0 = values(y0)
    init = (
        jnp.zeros((), y0.dtype),
        y0,
        k0,
        jnp.asarray(h0, y0.dtype),
        g0,
        g0,
        jnp.zeros((), jnp.int32),
        skip,
        jnp.zeros((len(directions),), bool),
        jnp.zeros((), bool),
    )
    return jax.lax.while_loop(cond_fn, body_fn, init)[:-1]


def finish_at_event(t, y, h, fraction, index, y_event, hit, done, steps, max_steps, fired):
    """`(t, y, fired, num_steps, result)` of an integration whose event (where `hit`) was
    located at `fraction` of the last step, in `y_event`, condition `index` firing (`fired`:
    the loop's flags, for their number)."""
    y_final = jnp.where(hit, y_event, y)
    t_final = t + jnp.where(hit, fraction * h, 0.0)
    fired_flags = [hit & (index == i) for i in range(fired.shape[-1])]
    result = RESULTS.where(
        done,
        RESULTS.successful,
        RESULTS.where(steps >= max_steps, RESULTS.max_steps_reached, RESULTS.time_budget_reached),
    )
    return t_final, y_final, fired_flags, steps, result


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
    state components the conditions read (the interpolant keeps only those). The step's
    stages are formed again (held constant), the event located on their interpolant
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
            return h * h * jax.jvp(lambda z: rhs(z, args), (y_theta,), (k_theta,))[1]

        y_event, correction = newton_to_event(
            lambda z: values(z)[index], y_theta, h * k_theta, theta, active, curvature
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


def control_step(y, y1, err, h, rejected, rtol, atol):
    """The I-controller: `(accept, next step size)` for a trial step y -> y1 of size h."""
    scale = atol + rtol * jnp.maximum(jnp.abs(y), jnp.abs(y1))
    error = jnp.sqrt(jnp.mean((err / scale) ** 2))
    error = jnp.where(jnp.isfinite(error), error, jnp.inf)
    factor = _SAFETY * jnp.where(error > 0, error, 1e-10) ** (-1.0 / _ORDER)
    factor_max = jnp.where(rejected, 1.0, _FACTOR_MAX)
    h_next = h * jnp.clip(jax.lax.stop_gradient(factor), _FACTOR_MIN, factor_max)
    return error <= 1.0, h_next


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
    y_event = y_theta + correction * dy_dtheta
    if curvature is not None:
        # computed only where it matters: under `vmap`, a batch whose members all located
        # their events to <= _CURVED skips the JVP. The value only: the tangent stays the
        # linear move's, the implicit function theorem's to first order (the curvature in
        # it too put d eps / d alpha 1e-8 off)
        curved = usable & (jnp.abs(correction) > _CURVED)
        second = if_any(curved, lambda _: curvature(), jnp.zeros_like(y_theta))
        y_event = y_event + jax.lax.stop_gradient(0.5 * correction**2 * second)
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
