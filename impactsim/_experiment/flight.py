"""Free flights between impacts: gravity and air drag, no liquid.

With Stokes drag, m dv/dt = -m g - b v, the flight has a closed form in the drag rate
k = b / m (`stokes_path`, `rise`, `fall`; in a liquid, `buoyancy=True`, m is the inertia
m + m_f/2 and g the apparent gravity (m - m_f) g / (m + m_f/2)); with Schiller-Naumann
drag it is integrated by the same fused Dopri8 integrator as the impact phases
(`method="integrated"` does that for Stokes too, so the two can be checked against each
other).

The closed forms are written through functions that stay accurate as k -> 0 (series below a
threshold), so k = 0 (no air) is the ballistic flight and derivatives stay finite.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float, Int

from .._core.results import RESULTS, check_result, fail_where
from .._core.types import Batched
from .._model.clocks import Scales
from .._model.laws import Coefficients, flight_law
from .._model.params import Params
from .._model.phases import FALL, RISE, run_phase, scaled_field
from .._solver.autodiff import jacobian_jvp

METHODS = ("auto", "closed-form", "integrated")
_SERIES_BELOW = 1e-2  # |x| below which the series replace the cancelling closed forms
_FALL_NEWTON_ITERATIONS = 20


def _series(x, coefficients):
    total = 0.0 * x
    for c in reversed(coefficients):
        total = total * x + c
    return total


def _small(x, xp=jnp):
    small = xp.abs(x) < _SERIES_BELOW
    return small, xp.where(small, 1.0, x)  # a safe argument for the direct branch


def phi1(x: ArrayLike, xp=jnp) -> Float[ArrayLike, "*batch"]:
    """(1 - exp(-x)) / x, 1 at x = 0. `xp=numpy` evaluates it on the host."""
    small, xs = _small(x, xp)
    series = _series(x, [1.0, -1 / 2, 1 / 6, -1 / 24, 1 / 120, -1 / 720])
    return xp.where(small, series, -xp.expm1(-xs) / xs)


def phi2(x: ArrayLike, xp=jnp) -> Float[ArrayLike, "*batch"]:
    """(x - 1 + exp(-x)) / x^2, 1/2 at x = 0. `xp=numpy` evaluates it on the host."""
    small, xs = _small(x, xp)
    series = _series(x, [1 / 2, -1 / 6, 1 / 24, -1 / 120, 1 / 720, -1 / 5040, 1 / 40320])
    return xp.where(small, series, (xs + xp.expm1(-xs)) / xs**2)


def _log1p_over(u):
    """ln(1 + u) / u, 1 at u = 0."""
    small, us = _small(u)
    series = _series(u, [1.0, -1 / 2, 1 / 3, -1 / 4, 1 / 5, -1 / 6, 1 / 7])
    return jnp.where(small, series, jnp.log1p(us) / us)


def _log1p_remainder(u, xp=jnp):
    """(u - ln(1 + u)) / u^2, 1/2 at u = 0."""
    small, us = _small(u, xp)
    series = _series(u, [1 / 2, -1 / 3, 1 / 4, -1 / 5, 1 / 6, -1 / 7, 1 / 8, -1 / 9])
    return xp.where(small, series, (us - xp.log1p(us)) / us**2)


def stokes_apex_height(
    k: ArrayLike, g: ArrayLike, v0: ArrayLike, xp=jnp
) -> Float[ArrayLike, "*batch"]:
    """Height gained rising from speed v0 under gravity g and Stokes drag rate k:
    (v0^2 / g) (u - ln(1 + u)) / u^2, u = k v0 / g. `xp=numpy` evaluates it on the host."""
    return v0**2 / g * _log1p_remainder(k * v0 / g, xp)


def drag_rate(params: Params) -> Batched:
    """Stokes drag per unit mass, k = 6 pi eta_air R / m [1/s] (the flight's 1 / tau; with
    `buoyancy` over the inertia m + m_fluid / 2)."""
    return 6.0 * jnp.pi * params.eta_air_eff * params.R / params.inertia


def stokes_path(params: Params, s0: ArrayLike, v0: ArrayLike, t: ArrayLike, xp=jnp):
    """Gap and speed at time `t` of a flight from gap `s0` and speed `v0` (Stokes drag).

    s(t) = s0 + v0 t phi1(k t) - g t^2 phi2(k t), v(t) = v0 exp(-k t) - g t phi1(k t),
    exact for linear drag, for either sign of t. `xp=numpy` evaluates it on the host (a
    camera record: eager jax would compile each operation anew for each frame count).

    **Returns:**

    `(s, v)` [m, m/s].
    """
    rate, g = drag_rate(params), params.g_apparent
    if xp is not jnp:
        rate, g = float(rate), float(g)
    x = rate * t
    s = s0 + v0 * t * phi1(x, xp) - g * t**2 * phi2(x, xp)
    v = v0 * xp.exp(-x) - g * t * phi1(x, xp)
    return s, v


def integrated_path(
    params: Params,
    s0: ArrayLike,
    v0: ArrayLike,
    t: ArrayLike,
    *,
    rtol: float = 1e-10,
    atol: float = 1e-10,
    max_steps: int = 4096,
):
    """Gap and speed at time `t` >= 0 of a flight from gap `s0` and speed `v0`, its drag
    law (`params.drag`, any) integrated: what `stokes_path` gives in closed form for Stokes
    drag. Each (s0, v0, t) is its own solve (diffrax's Dopri8 in the flight's units, its
    adjoint forward-mode, as the fits differentiate), so it vmaps over frames.

    **Returns:**

    `(s, v, ok)` [m, m/s]: `ok` is False where the solve spent `max_steps`.
    """
    import diffrax  # at trace time only (importing it costs a new process ~0.6 s)

    coef = Coefficients.for_flight(params)
    # units: the flight's height scale (start gap plus the rise its speed allows)
    L = jnp.abs(s0) + v0**2 / (2.0 * params.g) + 1e-6
    V = jnp.sqrt(2.0 * params.g * L)
    scales = Scales.of(L, V, coef.ms)
    field = scaled_field(flight_law)
    zero = 0.0 * L
    y0 = jnp.stack([s0 / L, v0 / V, zero, zero, zero, zero])
    # a frame at the start itself: a vanishing interval (diffrax's first step needs t1 > t0)
    duration = jnp.maximum(t / (L / V), 1e-12)
    solution = diffrax.diffeqsolve(
        diffrax.ODETerm(lambda tau, y, args: field(y, args)),
        diffrax.Dopri8(),
        t0=0.0,
        t1=duration,
        dt0=None,
        y0=y0,
        args=(coef, scales, 0.0),
        saveat=diffrax.SaveAt(t1=True),
        stepsize_controller=diffrax.PIDController(rtol=rtol, atol=atol),
        max_steps=max_steps,
        adjoint=diffrax.ForwardMode(),
        throw=False,
    )
    ok = solution.result == diffrax.RESULTS.successful
    return solution.ys[-1, 0] * L, solution.ys[-1, 1] * V, ok


class FlightEnd(eqx.Module):
    """One half-flight: a rise from rupture to the apex, or a fall from the apex.

    **Fields:**

    - `height`: the height gained (rise) or fallen (fall) [m].
    - `speed`: the speed at the end: 0 at the apex, the arrival speed of a fall [m/s].
    - `duration` [s].
    - `loss_air`: the work done by air drag [J].
    - `num_steps`: solver steps (0 for the closed form).
    - `result`: a `RESULTS` item (`successful` unless the flight failed).
    """

    height: Batched
    speed: Batched
    duration: Batched
    loss_air: Batched
    num_steps: Int[Array, "*batch"]
    result: RESULTS


def _check_method(params: Params, method: str, name: str = "method") -> str:
    if params.geometry != "sphere-plate":
        raise ValueError("a flight needs geometry='sphere-plate' (two grains do not fly apart)")
    if method not in METHODS:
        raise ValueError(f"{name} must be one of {METHODS}, got {method!r}")
    if method == "auto":
        return "closed-form" if params.drag == "stokes" else "integrated"
    if method == "closed-form" and params.drag != "stokes":
        raise ValueError(
            f"the closed-form flight needs drag='stokes' (got {params.drag!r}); "
            "use method='integrated'"
        )
    return method


def _integrated(integrate, params: Params, x, skip):
    """`integrate(params, x, skip)` (a `PhaseEnd`) under a custom JVP that reverse mode can
    transpose (see `autodiff`): the while loop of the solve is only forward-differentiable."""
    dynamic, static = eqx.partition(params, eqx.is_array)
    skip = jnp.asarray(skip, bool)

    def floats(inputs):
        # everything traced is an input (a custom JVP must not close over tracers)
        dynamic, x, skipped = inputs
        end = integrate(eqx.combine(dynamic, static), x, skipped > 0.5)
        return dict(
            s=end.s,
            v=end.v,
            loss_air=end.losses[3],
            duration=end.duration,
            num_steps=end.num_steps.astype(jnp.float64),  # (their derivatives are zero)
            ok=(end.result == RESULTS.successful).astype(jnp.float64),
        )

    out = jacobian_jvp(floats)((dynamic, jnp.asarray(x, jnp.float64), skip.astype(jnp.float64)))
    steps = jnp.round(out.pop("num_steps")).astype(jnp.int32)
    return out, steps, (out.pop("ok") > 0.5) | skip


# A fine grain at terminal speed is stiff for Dopri8 (724 steps for a 5 um grain's fall,
# ~13 for 50 um): `max_steps` bounds it, and the flight raises past it.


def _check_gravity(params: Params, what: str) -> RESULTS:
    """A flight without gravity never turns: raise for a concrete g <= 0; for a traced one,
    `RESULTS.no_gravity` (checked inside the program)."""
    g = params.g
    if not isinstance(g, jax.core.Tracer):
        if np.any(np.asarray(g) <= 0):
            raise ValueError(f"{what}: gravity g = {np.asarray(g)!r} must be > 0")
        return RESULTS.successful
    return RESULTS.where(jnp.all(g > 0), RESULTS.successful, RESULTS.no_gravity)


def _flight(name: str, solve, params: Params, x, method, skip, solver, throw) -> FlightEnd:
    """A flight with its options checked on the host, raised from its result if `throw`."""
    method = _check_method(params, method)
    _check_gravity(params, name)
    for key in ("rtol", "atol"):
        if not solver[key] > 0:
            raise ValueError(f"{name}: {key} = {solver[key]!r} must be > 0")
    end = solve(params, x, method=method, skip=skip, **solver)
    if throw:
        check_result(end.result, name)
    return end


def rise(
    params: Params,
    v0: ArrayLike,
    *,
    method: str = "auto",
    skip: ArrayLike = False,
    max_steps: int = 4096,
    rtol: float = 1e-10,
    atol: float = 1e-10,
    throw: bool = True,
) -> FlightEnd:
    """Rise from speed `v0` > 0 (upwards) to the apex, under gravity and air drag.

    Closed form (Stokes): t = (v0 / g) ln(1 + u) / u and h = (v0^2 / g) (u - ln(1 + u)) / u^2,
    with u = k v0 / g.

    **Arguments:**

    - `params`: a `Params` (sphere on a plate, g > 0).
    - `v0`: launch speed [m/s].
    - `method`: `"auto"` (closed form for Stokes drag, integrated otherwise),
      `"closed-form"` or `"integrated"`.
    - `skip`: integrated only: end before the first step (a masked batch member).
    - `max_steps`, `rtol`, `atol`: integrated only: the step budget and the tolerances.
    - `throw`: raise `SimulationError` if the flight failed (else see `FlightEnd.result`).
    """
    solver = dict(max_steps=max_steps, rtol=rtol, atol=atol)
    return _flight("rise", _rise, params, v0, method, skip, solver, throw)


@eqx.filter_jit
def _rise(
    params: Params,
    v0: ArrayLike,
    *,
    method: str = "auto",
    skip: ArrayLike = False,
    max_steps: int = 4096,
    rtol: float = 1e-10,
    atol: float = 1e-10,
) -> FlightEnd:
    """`rise` inside the program: the failure, if any, in `FlightEnd.result`."""
    method = _check_method(params, method)
    gravity = _check_gravity(params, "rise")
    g, m = params.g_apparent, params.inertia  # weight / inertia, and the inertia
    if method == "closed-form":
        u = drag_rate(params) * v0 / g
        duration = v0 / g * _log1p_over(u)
        height = stokes_apex_height(drag_rate(params), g, v0)
        # 1/2 - (u - ln(1 + u)) / u^2, without the cancellation at small u
        lost_fraction = u * _series(u, [1 / 3, -1 / 4, 1 / 5, -1 / 6, 1 / 7, -1 / 8, 1 / 9])
        lost_fraction = jnp.where(
            jnp.abs(u) < _SERIES_BELOW, lost_fraction, 0.5 - _log1p_remainder(u)
        )
        loss = m * v0**2 * lost_fraction
        steps = jnp.zeros(jnp.shape(height), jnp.int32)  # one per member, like the others
        return FlightEnd(height, jnp.zeros_like(height), duration, loss, steps, gravity)

    def integrate(params, v0, skip):
        coef, L = Coefficients.for_flight(params), v0**2 / (2 * params.g)
        solver = dict(max_steps=max_steps, rtol=rtol, atol=atol)
        return run_phase(RISE, 0.0 * v0, v0, coef, L, v0, 0.0 * v0, skip, **solver)

    end, steps, ok = _integrated(integrate, params, v0, skip)
    result = fail_where(~ok, RESULTS.flight_max_steps, gravity)
    height = end["s"]
    return FlightEnd(height, 0.0 * height, end["duration"], end["loss_air"], steps, result)


def _fall_time(k, g, H):
    """t with g t^2 phi2(k t) = H: Newton, held fixed, then one step that carries the
    implicit-function-theorem tangent. The distance is convex in t, so Newton from the
    drag-free time converges monotonically after its first step, in every drag regime."""

    def residual(t):
        return g * t**2 * phi2(k * t) - H, g * t * phi1(k * t)

    def newton(t, _):
        r, slope = residual(t)
        return t - r / slope, None

    t0 = jnp.sqrt(2.0 * H / g)
    t, _ = jax.lax.scan(newton, jax.lax.stop_gradient(t0), None, _FALL_NEWTON_ITERATIONS)
    t = jax.lax.stop_gradient(t)
    r, slope = residual(t)
    return t - r / jax.lax.stop_gradient(slope)


def fall(
    params: Params,
    H: ArrayLike,
    *,
    method: str = "auto",
    skip: ArrayLike = False,
    max_steps: int = 4096,
    rtol: float = 1e-10,
    atol: float = 1e-10,
    throw: bool = True,
) -> FlightEnd:
    """Fall from rest through a height `H` > 0, under gravity and air drag.

    Closed form (Stokes): the time solves g t^2 phi2(k t) = H (Newton), the arrival speed
    is g t phi1(k t).

    **Arguments:**

    - `params`: a `Params` (sphere on a plate, g > 0).
    - `H`: the height to fall [m] (the closed form also takes 0: no fall).
    - `method`, `skip`, `max_steps`, `rtol`, `atol`, `throw`: as for `rise`.
    """
    solver = dict(max_steps=max_steps, rtol=rtol, atol=atol)
    return _flight("fall", _fall, params, H, method, skip, solver, throw)


@eqx.filter_jit
def _fall(
    params: Params,
    H: ArrayLike,
    *,
    method: str = "auto",
    skip: ArrayLike = False,
    max_steps: int = 4096,
    rtol: float = 1e-10,
    atol: float = 1e-10,
) -> FlightEnd:
    method = _check_method(params, method)
    gravity = _check_gravity(params, "fall")
    g, m = params.g_apparent, params.inertia  # weight / inertia, and the inertia
    if method == "closed-form":
        k = drag_rate(params)
        falls = H > 0
        H_safe = jnp.where(falls, H, 1.0)  # no fall at all: t = 0, no NaN (nor NaN gradient)
        duration = jnp.where(falls, _fall_time(k, g, H_safe), 0.0)
        speed = g * duration * phi1(k * duration)
        loss = m * g * H - 0.5 * m * speed**2
        steps = jnp.zeros(jnp.shape(speed), jnp.int32)  # one per member, like the others
        return FlightEnd(H + 0.0 * speed, speed, duration, loss, steps, gravity)

    def integrate(params, H, skip):
        coef, V = Coefficients.for_flight(params), jnp.sqrt(2 * params.g * H)
        solver = dict(max_steps=max_steps, rtol=rtol, atol=atol)
        return run_phase(FALL, H, 0.0 * H, coef, H, V, 0.0 * H, skip, **solver)

    no_height = ~(H > 0) & ~jnp.asarray(skip, bool)
    result = fail_where(no_height, RESULTS.invalid_height, gravity)
    end, steps, ok = _integrated(integrate, params, H, skip | no_height)
    result = fail_where(~ok, RESULTS.flight_max_steps, result)
    speed = -end["v"]
    return FlightEnd(H + 0.0 * speed, speed, end["duration"], end["loss_air"], steps, result)
