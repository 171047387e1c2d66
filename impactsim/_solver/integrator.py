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

The step, its dense output and the controller are in `dopri8`, the event location in
`events`; this module joins them into the loop that integrates one phase to its event.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import jax
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Bool, Float, Int, PyTree

from .._core.results import RESULTS
from .dopri8 import control_step, rk_step
from .events import crossed, event_in_step, first_true


def integrate_to_event(
    rhs: Callable[[Float[Array, " n"], PyTree], Float[Array, " n"]],
    y0: Float[ArrayLike, " n"],
    args: PyTree,
    conditions: Sequence[Callable[[Float[Array, " n"], PyTree], Float[Array, ""]]],
    directions: Sequence[bool],
    skip: Bool[ArrayLike, ""],
    *,
    rtol: float,
    atol: float | Float[Array, " n"],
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
    - `rtol`, `atol`: tolerances of the RMS error norm (`atol` one for every component,
      or one per component); `max_steps`: accepted plus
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
