"""What the phase machine carries for one member, how it enters a phase, and how it books
the phase that ended (its losses and time, the next phase and its units)."""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float

from .._core.results import RESULTS
from .._core.types import Scalar
from . import forces
from .clocks import QuarticClock, Scales
from .laws import Coefficients
from .machine_field import (
    DONE,
    IN_APPROACH,
    IN_COAST,
    IN_CONTACT,
    IN_WITHDRAWAL,
    _conditions,
    _switches,
)
from .phases import APPROACH, COAST, CONTACT_CLAMPED, WITHDRAWAL

_H0 = (APPROACH.h0, CONTACT_CLAMPED.h0, COAST.h0, WITHDRAWAL.h0)  # first trial steps
_QUARTIC = QuarticClock()


class _Stepper(eqx.Module):
    """What the step loop of one member changes: its integration of the current phase."""

    phase: Array  # int32, IN_* or DONE
    # (motion, losses): (s/L, v/V, the clock's extra) and the losses / (ms V^2)
    y: tuple[Float[Array, " 3"], Float[Array, " 4"]]
    # the field at y (first-same-as-last), within a round (`machine._round` forms it first)
    k: tuple[Float[Array, " 3"], Float[Array, " 4"]]
    t: Scalar  # the clock variable since the phase began
    h: Scalar
    g: Float[Array, " 3"]  # the event conditions at y
    g_end: Float[Array, " 3"]  # ... and at the end of the last trial step
    rejected: Bool[Array, ""]
    located: Bool[Array, ""]  # the last step crossed an event: locate it, end the phase
    index: Array  # which event fires (0: the phase's end; 1, 2: captures)
    steps: Array  # steps in this phase
    steps_total: Array
    result: RESULTS


class _State(eqx.Module):
    """One member's machine: the phase being integrated and the impact booked so far.

    The step loop carries only the `stepper`: under `vmap` a while loop selects every
    carried value of every member in each iteration, so the booking stays outside it."""

    stepper: _Stepper
    L: Scalar
    V: Scalar
    speed_touch: Scalar  # the speed at touch (the contact's and coast's speed unit)
    losses: Float[Array, " 4"]  # booked [J]
    time: Scalar  # physical time at the start of the phase [s]
    t_contact: Scalar
    stuck: Bool[Array, ""]
    s_end: Scalar
    v_end: Scalar
    elastic_out: Scalar  # energy left in the Hertz spring of a grain caught on the plate
    segments: Float[Array, "7 4"]  # start, s0, v0, L, V, duration, active per phase


def _overlap_unit(coef, speed):
    """The Hertz overlap scale (ms v^2 / k)^(2/5) [m]."""
    return (coef.ms * speed**2 / coef.k) ** 0.4


def _enter(state: _State, phase, s0, v0, L, V, coef, clamp: bool, v_floor) -> _State:
    """Start `phase` (where it is not DONE) at gap s0 and speed v0, in units L and V."""
    done = phase == DONE
    L = jnp.where(done, 1.0, L)  # finite dummies: a finished member is never stepped
    V = jnp.where(done, 1.0, V)
    zero = jnp.zeros_like(s0)
    y = (jnp.stack([s0 / L, v0 / V, zero]), jnp.zeros(4) + zero)
    args = (_switches(phase, L, V, coef, clamp), coef)
    row = jnp.stack([state.time, s0, v0, L, V, zero, 1.0 + zero])
    here = (jnp.arange(4) == phase) & ~done
    g = jax.lax.stop_gradient(_conditions(y[0], args, v_floor))  # as in `machine._step`
    stepper = dataclasses.replace(
        state.stepper,
        phase=phase,
        y=y,  # its field, k, is formed where the round starts (`machine._round`)
        t=zero,
        h=jnp.asarray(_H0)[jnp.minimum(phase, 3)] + zero,
        g=g,
        g_end=g,
        rejected=jnp.zeros((), bool),
        located=jnp.zeros((), bool),
        steps=jnp.zeros((), jnp.int32),
    )
    segments = jnp.where(here[None, :], row[:, None], state.segments)
    return dataclasses.replace(state, stepper=stepper, L=L, V=V, segments=segments)


class _Problem(eqx.Module):
    """What stays fixed through one impact's machine."""

    coef: Coefficients
    v_in: Scalar
    v_floor: Scalar
    bridge: Bool[Array, ""]
    clamp: bool = eqx.field(static=True)
    rtol: float = eqx.field(static=True)
    atol: float = eqx.field(static=True)
    max_steps: int = eqx.field(static=True)
    t_max: float = eqx.field(static=True)

    def enter(self, state, phase, s0, v0, L, V):
        return _enter(state, phase, s0, v0, L, V, self.coef, self.clamp, self.v_floor)


def _end_phase(state: _State, y, t, scales: Scales, problem: _Problem) -> _State:
    """Book the phase (units `scales`) that ended at (y, t) on its event, start the next."""
    coef, clamp, bridge = problem.coef, problem.clamp, problem.bridge
    phase = state.stepper.phase
    (motion, losses) = y
    s, v = motion[0] * state.L, motion[1] * state.V
    clock_time = jnp.where(phase == IN_CONTACT, _QUARTIC.time(t, None), motion[2])
    duration = clock_time * state.L / state.V
    capture = state.stepper.index >= 1  # every phase's later events are captures
    ended_contact = (phase == IN_CONTACT) & ~capture
    xi_end = jnp.maximum(-s, 0.0)
    stored = forces.hertz_energy(xi_end, coef.k)
    # The clamped law lets go with elastic energy still stored, which can no longer push
    # the grain: it is dissipated, and the grain coasts out of the overlap.
    to_coast = ended_contact & (xi_end > 0) & clamp
    release_loss = jnp.where(ended_contact & clamp, stored, 0.0)
    leaves = (ended_contact & ~to_coast) | ((phase == IN_COAST) & ~capture)
    slow_exit = leaves & bridge & (v <= problem.v_floor)  # nothing left to climb with
    to_withdrawal = leaves & bridge & ~slow_exit
    to_contact = (phase == IN_APPROACH) & ~capture
    stuck = capture | slow_exit
    speed_touch = jnp.where(to_contact, jnp.abs(v), state.speed_touch)
    one = jnp.ones_like(s)
    moves = [to_contact, to_coast, to_withdrawal]
    next_phase = jnp.select(moves, [IN_CONTACT, IN_COAST, IN_WITHDRAWAL], DONE).astype(jnp.int32)
    L = jnp.select(moves, [_overlap_unit(coef, speed_touch), xi_end, coef.s_c], one)
    V = jnp.select(moves, [speed_touch, jnp.where(v > 0, v, speed_touch), problem.v_in], one)
    here = jnp.arange(4) == phase
    booked = dataclasses.replace(
        state,
        losses=state.losses + losses * scales.E + jnp.stack([release_loss, 0.0, 0.0, 0.0]),
        time=state.time + duration,
        t_contact=state.t_contact
        + jnp.where((phase == IN_CONTACT) | (phase == IN_COAST), duration, 0.0),
        stuck=stuck,
        # leaving the overlap (dry) or at rupture: on the event surface, to solver accuracy
        s_end=jnp.where(stuck, s, jnp.where(bridge, coef.s_c, 0.0)),
        v_end=v,
        elastic_out=jnp.where((phase == IN_CONTACT) & capture, stored, 0.0),
        speed_touch=speed_touch,
        segments=state.segments.at[5].set(jnp.where(here, duration, state.segments[5])),
    )
    s0 = jnp.where(to_coast, jnp.minimum(s, 0.0), 0.0)
    return problem.enter(booked, next_phase, s0, v, L, V)
