"""A stiff integrator with terminal events: extrapolated linearly implicit Euler.

Why: a grain that creeps through a viscous film (Stokes number of order one or below) has a
speed that relaxes in m (s + delta) / (6 pi eta R^2), a time that shrinks towards the plate,
while the gap itself drains over 6 pi eta R^2 / (m g) ln(h / delta). An explicit step must
resolve the first, so the explicit integrator needs ~ (6 pi eta R^2)^2 / (5 m^2 g delta)
steps, 10^4-10^6 in the films that matter. This one is stable at any step and its steps are
set by accuracy alone.

The method: linearly implicit Euler, (I - h J) (z_{i+1} - z_i) = h f(z_i), with J the
Jacobian at the start of the step, taken with n_j = 1, 2, ..., 8 substeps, and the eight
results extrapolated (Aitken-Neville, error expansion in powers of h) to order 8; the error
estimate is the difference of the last two diagonal entries (Deuflhard 1985; Hairer and
Wanner, Solving ODEs II, IV.9, SEULEX). No coefficients to trust but the substep numbers,
and no Newton iterations: the step is an explicit (differentiable) map, so derivatives
through it are exact for the discrete scheme, as for the Runge-Kutta integrator.

J is needed only where the field depends on the state: `implicit` names those components
(the gap and the speed; the losses and the time are quadratures that nothing reads), so the
linear solves are 2 x 2 (Cramer's rule, elementwise under `vmap`).

Events: located on the step map itself (`_locate`).
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Bool, Float, Int, PyTree

from .._core.results import RESULTS
from .events import if_any, locate_in_step, newton_to_event
from .integrator import finish_at_event, step_to_event

SUBSTEPS = (1, 2, 3, 4, 5, 6, 7, 8)  # the harmonic sequence
# The substeps after each column's first (which starts at y, where the field is known):
# their column, whether each is its column's second (it starts from the first) and last.
_COLUMN = np.concatenate([[j] * (n - 1) for j, n in enumerate(SUBSTEPS)]).astype(int)
_SECOND = np.concatenate([[True] + [False] * (n - 2) for n in SUBSTEPS if n > 1])
_LAST = np.concatenate([[False] * (n - 2) + [True] for n in SUBSTEPS if n > 1])


def _jacobian_columns(rhs, y, args, implicit):
    """d rhs / d y_i for i in `implicit`, as an (n, len(implicit)) array (one JVP, batched
    over the columns: half the program of one JVP per column)."""
    tangents = jnp.asarray(np.eye(y.shape[0])[list(implicit)], y.dtype)

    def column(tangent):
        return jax.jvp(lambda z: rhs(z, args), (y,), (tangent,))[1]

    return jax.vmap(column, out_axes=-1)(tangents)


def _solve(jac, b, hj, implicit):
    """(I - hj J) x = b with J nonzero only in the two columns `implicit`."""
    i, j = implicit
    a11, a12 = 1.0 - hj * jac[i, 0], -hj * jac[i, 1]
    a21, a22 = -hj * jac[j, 0], 1.0 - hj * jac[j, 1]
    det = a11 * a22 - a12 * a21
    xi = (a22 * b[i] - a12 * b[j]) / det
    xj = (a11 * b[j] - a21 * b[i]) / det
    return b + hj * (jac[:, 0] * xi + jac[:, 1] * xj)


# jit: the step is traced once per field, not at each of its ~6 uses (the loop, event
# location, Newton's JVP); every impact program traces this loop whether or not a member
# creeps, and this took its trace + lowering from 3.3 to 2.0 s (bench_ab.py), identical results.
@functools.partial(jax.jit, static_argnames=("rhs", "implicit"))
def extrapolated_step(rhs, y, h, k0, args, implicit=(0, 1)):
    """One step of size h from y (k0 = rhs(y)): `(y1, error estimate, rhs(y1))`."""
    jac = _jacobian_columns(rhs, y, args, implicit)
    substeps = jnp.asarray(SUBSTEPS, y.dtype)
    columns, second, last = (jnp.asarray(a) for a in (_COLUMN, _SECOND, _LAST))
    firsts = jnp.stack([y + _solve(jac, h / n * k0, h / n, implicit) for n in SUBSTEPS])

    def substep(i, carry):
        z, ends = carry
        z = jnp.where(second[i], firsts[columns[i]], z)
        hj = h / substeps[columns[i]]
        z = z + _solve(jac, hj * rhs(z, args), hj, implicit)
        ends = jnp.where(last[i], ends.at[columns[i]].set(z), ends)
        return z, ends

    _, ends = jax.lax.fori_loop(0, len(_COLUMN), substep, (y, firsts))
    # Aitken-Neville: T[j][k] = T[j][k-1] + (T[j][k-1] - T[j-1][k-1]) / (n_j / n_(j-k) - 1)
    column = {j: ends[j] for j in range(len(SUBSTEPS))}
    for k in range(1, len(SUBSTEPS)):
        before = column
        ratio = {j: SUBSTEPS[j] / SUBSTEPS[j - k] - 1.0 for j in range(k, len(SUBSTEPS))}
        column = {j: before[j] + (before[j] - before[j - 1]) / ratio[j] for j in ratio}
    y1, previous = column[len(SUBSTEPS) - 1], before[len(SUBSTEPS) - 1]
    return y1, y1 - previous, rhs(y1, args)


def _locate(step, values, y, h, k, g, g_end, fired, directions, active):
    """The event inside the step of size h from y that crossed it, on the step map itself.

    Why not on an interpolant, as the Runge-Kutta integrator does: a cubic Hermite built
    from the field at the step's ends takes the speed's derivative from a field that is
    stiff (relaxing at a rate ~ 1 / step), and put the capture hundreds of step sizes
    off; the extrapolation has no dense output of its own. So `integrator.locate_in_step`
    runs on theta -> step(y, theta h) (each evaluation a step, ~40 field evaluations), and
    only if some member has an event (`integrator.if_any`). Last, `integrator.newton_to_event` from
    the step map's state at the root, with the map's exact theta-derivative, carries the
    implicit-function-theorem tangent (both from one JVP of the step in theta).

    Returns `(fraction, index, y_event)`, as `integrator.event_in_step`.
    """
    y_fixed, k_fixed = jax.lax.stop_gradient((y, k))  # for finding theta (no tangent)

    def on_step_map(theta):
        return step(y_fixed, theta * h, k_fixed)[0]

    def locate(carry):
        theta, index = locate_in_step(values, on_step_map, g, g_end, fired, directions, active)
        # dy/dtheta of the step map itself, not h f(y_theta): off the slow manifold by the
        # tolerance, f is wrong by lam * tol (4e-4 in the event time's derivative at
        # lam = 1e7). The state at theta and its theta-derivative come from one JVP.
        y_theta, dy_dtheta = jax.jvp(
            lambda th: step(y, th * h, k)[0], (theta,), (jnp.ones_like(theta),)
        )
        y_event, correction = newton_to_event(
            lambda z: values(z)[index], y_theta, dy_dtheta, theta, active
        )
        return theta + correction, index, y_event

    start = (jnp.zeros_like(h), jnp.argmax(fired), y)
    return if_any(active, locate, start)


def integrate_to_event_stiff(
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
    implicit: tuple[int, int] = (0, 1),
) -> tuple[Float[Array, ""], Float[Array, " n"], list[Bool[Array, ""]], Int[Array, ""], RESULTS]:
    """As `integrator.integrate_to_event`, with `extrapolated_step` for the steps.

    `implicit`: the two state components the field depends on (its other components are
    quadratures). Returns `(t, y, fired, num_steps, result)` as `integrate_to_event`.
    """
    skip = jnp.asarray(skip, bool)

    def values(y):
        return jnp.stack([c(y, args) for c in conditions])

    def step(y, h, k):
        return extrapolated_step(rhs, y, h, k, args, implicit)

    t, y, k, h, g, g_end, steps, done, fired = step_to_event(
        step, values, rhs(y0, args), y0, directions, skip, rtol, atol, max_steps, h0, t_max
    )
    hit = done & ~skip
    fraction, index, y_event = _locate(step, values, y, h, k, g, g_end, fired, directions, hit)
    return finish_at_event(t, y, h, fraction, index, y_event, hit, done, steps, max_steps, fired)
