"""The phase integrator: each phase of an impact is its own smooth ODE, ended by events.

A phase integrates the gap `s`, the speed `v` and the four loss
channels (dry, cap, visc, air) in scaled variables (s / L, v / V, losses / (ms V^2), time in
L / V), so that one relative tolerance means the same thing in a 1 um contact and in a 1 mm
withdrawal. Events are located by root finding (bisection) on the solver's dense output, so the
phase ends exactly on its event surface.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Bool, Float, Int

from .._core.results import RESULTS
from .._core.types import Scalar, ScalarLike
from .._solver.event_integrators import AbstractEventIntegrator, FusedDopri8
from .clocks import AbstractClock, GapClock, QuarticClock, Scales, TimeClock
from .conditions import (
    EventCondition,
    at_rest,
    clamp_release,
    downward_speed_above_floor,
    gap,
    gap_to_rupture,
    speed,
    speed_above_floor,
)
from .laws import (
    Coefficients,
    ForceLaw,
    approach_law,
    coast_law,
    contact_law,
    creep_law,
    flight_law,
    withdrawal_law,
)


class PhaseEnd(eqx.Module):
    """Where a phase ended (physical units)."""

    s: Scalar
    v: Scalar
    losses: Float[Array, " 4"]  # dry, cap, visc, air [J]
    duration: Scalar
    fired: tuple[Bool[Array, ""], ...]  # which event ended it, in the order given
    num_steps: Int[Array, ""]
    result: RESULTS  # successful: an event (or the skip flag) ended it, not t1 or max_steps


def booked(phases) -> tuple:
    """The summed losses, durations and step counts of `phases`, pairs (PhaseEnd, ran):
    each counts where it ran, zero where it was skipped."""
    parts = [
        (
            jnp.where(ran, end.losses, 0.0),
            jnp.where(ran, end.duration, 0.0),
            jnp.where(ran, end.num_steps, 0),
        )
        for end, ran in phases
    ]
    return tuple(sum(x) for x in zip(*parts))


_TIME, _FUSED = TimeClock(), FusedDopri8()  # the defaults: time itself, the fused Dopri8

# A creeping grain caught in its film stops where its speed, decaying exponentially, meets
# the floor (1e-6 v_in): with the speed's absolute tolerance atol (1e-10 v_in), the speed
# there was known to 1e-4 of itself and t_end to a few 1e-6 (32 of 2000 film cases of
# `benchmarks/bench_random_params.py --reference 2000` over 1e-6, up to 5e-6). At atol
# times 1e4 floors (1e-12 v_in) none is over 1e-6 (the largest 2.8e-7), for 16 % more
# steps in the creep (mean 75 -> 87, max 183 -> 195); at 1 floor, 106 and 1888 steps.
_FLOOR_RESOLUTION = 1e4


class Phase(eqx.Module):
    """One phase: its force law and its events (condition, direction) in priority order.

    `direction`: True fires on an up-crossing through zero, False on a down-crossing.
    `clock`: the independent variable the phase is integrated in (an `AbstractClock`).
    `h0`: the first trial step, in that variable.
    `speed_tolerance_at_floor`: the speed's absolute tolerance is `atol` times
    `_FLOOR_RESOLUTION` floors (over V), not `atol` itself: for a phase that can end where
    the speed decays exponentially to its floor, whose time is only as exact as the speed
    relative to the floor.
    """

    name: str = eqx.field(static=True)
    law: ForceLaw = eqx.field(static=True)
    conditions: tuple[EventCondition, ...] = eqx.field(static=True)
    directions: tuple[bool, ...] = eqx.field(static=True)
    clock: AbstractClock = eqx.field(static=True, default=_TIME)
    h0: float = eqx.field(static=True, default=1e-3)
    speed_tolerance_at_floor: bool = eqx.field(static=True, default=False)


def scaled_field(law, clock: AbstractClock = _TIME):
    """The phase's ODE in scaled variables: y = (s/L, v/V, losses / (ms V^2)[, extra]).

    The independent variable is the `clock`'s; a clock other than time carries one extra
    component (sigma or t) so that the field stays autonomous.
    """

    def field(y, args):
        coef, scales = args[0], args[1]
        s, v = y[0] * scales.L, y[1] * scales.V
        force, power = law(s, v, coef)
        rates = jnp.concatenate([jnp.stack([y[1], force * scales.accel]), power * scales.power])
        if not clock.extra:
            return rates
        dt_dsigma, d_extra = clock.rates(y, args)
        return jnp.concatenate([dt_dsigma * rates, jnp.reshape(d_extra, (1,)).astype(y.dtype)])

    return field


def _scaled_condition(condition):
    def fn(y, args):
        coef, scales, floor = args
        return condition(y[0] * scales.L, y[1] * scales.V, coef, floor)

    return fn


def run_phase(
    phase: Phase,
    s0: ScalarLike,
    v0: ScalarLike,
    coef: Coefficients,
    L: ScalarLike,
    V: ScalarLike,
    v_floor: ScalarLike,
    skip: Bool[ArrayLike, ""],
    *,
    rtol: float,
    atol: float,
    max_steps: int,
    integrator: AbstractEventIntegrator = _FUSED,
    t1: float = 1e6,
) -> PhaseEnd:
    """Integrate `phase` from gap `s0` and speed `v0` until one of its events fires.

    **Arguments:**

    - `phase`: the force law and events.
    - `s0`, `v0`: initial gap [m] and speed [m/s].
    - `coef`: force-law coefficients of this impact.
    - `L`, `V`: length and speed units of this phase.
    - `v_floor`: the capture speed handed to the event conditions.
    - `skip`: if True the phase ends before its first step (a masked batch member).
    - `rtol`, `atol`: solver tolerances on the scaled state.
    - `max_steps`: step budget; `t1`: time budget in units of L / V.
    - `integrator`: an `AbstractEventIntegrator`: `FusedDopri8` (the fused integrator),
      `DiffraxDopri8` (`diffeqsolve`) or `ExtrapolatedEuler` (the stiff integrator, for a
      phase in time whose field depends on the gap and the speed only, as
      `APPROACH_CREEP`).
    """
    scales = Scales.of(L, V, coef.ms)
    zero = jnp.zeros_like(s0)
    if integrator.in_time_only and phase.clock.extra:
        raise ValueError(f"{type(integrator).__name__} integrates in time (TimeClock)")
    y0 = jnp.stack([s0 / L, v0 / V, zero, zero, zero, zero] + [zero] * phase.clock.extra)
    field = scaled_field(phase.law, phase.clock)
    conditions = [_scaled_condition(c) for c in phase.conditions]
    args = (coef, scales, v_floor)
    if phase.speed_tolerance_at_floor:
        atol = atol * jnp.ones_like(y0).at[1].set(jnp.minimum(1.0, _FLOOR_RESOLUTION * v_floor / V))
    t, y, fired, steps, result = integrator.integrate(
        field,
        y0,
        args,
        conditions,
        phase.directions,
        skip,
        rtol=rtol,
        atol=atol,
        max_steps=max_steps,
        h0=phase.h0,
        t_max=t1,  # sigma >= t: a budget in t is one in sigma
    )
    return PhaseEnd(
        s=y[0] * L,
        v=y[1] * V,
        losses=y[2:6] * scales.E,
        duration=phase.clock.time(t, y[-1]) * L / V,
        fired=tuple(fired),
        num_steps=steps,
        result=result,
    )


# --- which approaches creep ---------------------------------------------------------------

# Above this stiffness ratio the approach goes to the stiff integrator (an explicit one needs
# about a fifth of it in steps).
CREEP_STIFFNESS = 1e3


def creep_stiffness(coef: Coefficients, v_floor: ScalarLike) -> Scalar:
    """How stiff the approach through the film is: (6 pi eta Rs^2)^2 / (ms m g u_end).

    Why this number: a grain that creeps (inertia negligible) drains the film at the speed
    m g (s + delta) / (6 pi eta Rs^2), so its gap closes over the drainage time
    6 pi eta Rs^2 / (m g); its speed relaxes towards that in the inertial time
    ms (s + delta) / (6 pi eta Rs^2), shortest where the creep ends, at u_end = s + delta =
    delta (touch) or where the drainage speed falls to the capture speed v_floor. Their
    ratio is the stiffness; an explicit integrator takes about a fifth of it in steps. Zero
    without weight (two spheres): nothing drives a creep, the grain is caught in the film.
    """
    visc = 6.0 * jnp.pi * coef.eta * coef.Rs**2
    weight = jnp.where(coef.weight > 0, coef.weight, 1.0)
    u_end = jnp.maximum(coef.delta, visc * v_floor / weight)
    return jnp.where(coef.weight > 0, visc**2 / (coef.ms * weight * u_end), 0.0)


def creeps(coef: Coefficients, h_film, v_floor: ScalarLike) -> Bool[Array, ""]:
    """Does the approach go to the stiff integrator (a film, `creep_stiffness` above
    `CREEP_STIFFNESS`)?"""
    return (h_film > 0) & (creep_stiffness(coef, v_floor) > CREEP_STIFFNESS)


# First trial steps, in each clock's scaled variable. A contact lasts ~3 units of the
# quartic clock and a withdrawal ~5 of the gap clock, whatever the parameters; their
# accepted steps are ~0.1-0.3 and ~0.5. A first trial far below that costs steps: with
# 1e-3 the controller (growth at most 10x a step) took two steps to reach 0.1 in every
# contact, and one in every withdrawal from 0.05.
_CONTACT_H0, _WITHDRAWAL_H0 = 0.1, 0.3

APPROACH = Phase(
    "approach",
    approach_law,
    (gap, downward_speed_above_floor),  # touch; caught in the film
    (False, False),
    clock=GapClock(),
    h0=0.05,
)
# The approach of a grain that creeps through its film (`creeps`), for the stiff integrator:
# in time, where the film drains smoothly (exponentially in s + delta).
APPROACH_CREEP = Phase(
    "approach",
    creep_law,
    (gap, downward_speed_above_floor),
    (False, False),
    h0=1e-3,
    speed_tolerance_at_floor=True,
)
CONTACT_CLAMPED = Phase(
    "contact",
    contact_law,
    (clamp_release, speed, at_rest),  # force reaches zero; pulled back before letting go
    (False, False, False),
    clock=QuarticClock(),
    h0=_CONTACT_H0,
)
CONTACT_UNCLAMPED = Phase(
    "contact",
    contact_law,
    (gap, speed, at_rest),  # overlap closes; pulled back before letting go
    (True, False, False),
    clock=QuarticClock(),
    h0=_CONTACT_H0,
)
COAST = Phase(
    "coast",
    coast_law,
    (gap, speed),  # leaves the overlap; pulled back before leaving
    (True, False),
    h0=0.3,
)
WITHDRAWAL = Phase(
    "withdrawal",
    withdrawal_law,
    (gap_to_rupture, speed_above_floor),  # rupture; captured by the bridge
    (True, False),
    clock=GapClock(),
    h0=_WITHDRAWAL_H0,
)
# Flights between impacts (drops): gravity and air only, translation invariant in s, so
# each starts at s = 0 (rise, from rupture) or s = H (fall, to the next approach).
RISE = Phase("rise", flight_law, (speed,), (False,), h0=0.5)  # apex
FALL = Phase("fall", flight_law, (gap,), (False,), h0=0.5)  # arrival
