"""The impact as one phase machine: every phase in a single adaptive integration loop.

Why: integrating each phase in its own loop (`phases.run_phase`) puts four copies of the
Dopri8 step, each holding 13 copies of its force law, into the program, and XLA's compile
time grows with them (most of an impact batch's compile is LLVM on those loops). Here the
force law is one function of the state and of coefficients that switch its terms on and off
by phase (Hertz and the dashpot only in contact, the bridge's constant pull in overlap,
Willett's law and lubrication only out of it), the clock of each phase is chosen by data,
and so are the events and their directions. A batch member whose phase ends moves on to
its next phase inside the same loop. Under `vmap` the loop runs until the slowest member has
finished all of its phases (the max over members of their summed steps), where phase after
phase runs each until its slowest member is done (the sum over phases of the max).

Each iteration takes one Dopri8 step. A step whose accepted end crosses an event surface is
not taken: the event is located on that step's dense output (its stages are at hand, no more
force evaluations), and the next iteration steps exactly to it, with the Newton correction
of `integrator.integrate_to_event`. The physics is that of `phases` (the same force laws,
scaled variables, clocks and events); `impact(..., backend="rk-phases")` runs the phases one
by one, and the tests hold the two to each other.
"""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import ArrayLike, Bool

from .._core.results import RESULTS
from .._core.types import ScalarLike
from .._solver.autodiff import anchored
from .._solver.dopri8 import control_step, rk_step
from .._solver.events import crossed, event_in_step, first_true
from .laws import Coefficients
from .machine_creep import _creep_through_film
from .machine_creep import may_creep as may_creep  # the machine's: impact, drop, fits import it
from .machine_field import (
    DONE,
    IN_APPROACH,
    IN_CONTACT,
    _conditions,
    _full,
    _machine_field,
    _switches,
)
from .machine_state import _end_phase, _overlap_unit, _Problem, _State, _Stepper
from .params import Params
from .phases import creeps


def _args(state: _State, problem: _Problem):
    phase = state.stepper.phase
    return (_switches(phase, state.L, state.V, problem.coef, problem.clamp), problem.coef)


def _step(st: _Stepper, args, problem: _Problem) -> _Stepper:
    """One trial step: accepted, rejected, or (accepted but crossing an event surface) kept
    for location, which ends the member's integration in this round."""
    h = jax.lax.stop_gradient(st.h)
    y1, err, k1 = rk_step(_machine_field, st.y, h, st.k, args)
    accept, h_next = control_step(
        _full(st.y), _full(y1), _full(err), h, st.rejected, problem.rtol, problem.atol
    )
    # Formed once, behind a barrier: XLA otherwise copies the conditions (`at_rest`'s above
    # all) into every fusion that reads them, 8 % of the step's instructions (bench_ab.py)
    # Without a tangent: the conditions only place an event (the located state's tangent
    # comes from Newton on the step map), and a Jacobian carried all 3 per tangent per step
    g1 = jax.lax.stop_gradient(
        jax.lax.optimization_barrier(_conditions(y1[0], args, problem.v_floor))
    )
    directions = (args[0].up, False, False)
    crossings = [crossed(st.g[i], g1[i], d) & accept for i, d in enumerate(directions)]
    fired, any_hit = first_true(crossings)
    move = accept & ~any_hit
    steps = st.steps + 1
    t = jnp.where(move, st.t + h, st.t)
    out_of_steps = ~any_hit & (steps >= problem.max_steps)
    out_of_time = ~any_hit & ~out_of_steps & (t >= problem.t_max)
    result = RESULTS.where(
        out_of_steps,
        RESULTS.max_steps_reached,
        RESULTS.where(out_of_time, RESULTS.time_budget_reached, st.result),
    )

    def chosen(new, old):
        return jax.tree.map(lambda a, b: jnp.where(move, a, b), new, old)

    return _Stepper(
        phase=jnp.where(out_of_steps | out_of_time, DONE, st.phase),
        y=chosen(y1, st.y),
        k=chosen(k1, st.k),
        t=t,
        h=jnp.where(any_hit, h, h_next),  # on an event: the firing step, located below
        g=jnp.where(move, g1, st.g),
        g_end=g1,
        rejected=~accept,
        located=any_hit,
        index=jnp.argmax(jnp.stack(fired)).astype(jnp.int32),
        steps=steps,
        steps_total=st.steps_total + 1,
        result=result,
    )


def _locate_and_end(state: _State, args, problem: _Problem) -> _State:
    """For the members whose last step crossed an event: the event located in that step
    (as `integrator.integrate_to_event` does), the phase booked, the next one started."""
    st = state.stepper
    directions = (args[0].up, False, False)
    hit = st.located

    def values(y):  # the motion, or (in the interpolant) its gap and speed
        return _conditions(y[0], args, problem.v_floor)

    h = jax.lax.stop_gradient(st.h)
    fired = jnp.arange(3) == st.index
    # the conditions read the gap and the speed only: the interpolant keeps those two
    firing_step = (_machine_field, values, st.y, h, st.k, args, st.g, st.g_end, fired)
    fraction, index, y_event = event_in_step(
        *firing_step, directions, hit, components=lambda y: (y[0][:2],)
    )
    t_event = st.t + fraction * h
    located = dataclasses.replace(
        state, stepper=dataclasses.replace(st, index=index.astype(jnp.int32))
    )
    ended = _end_phase(located, y_event, t_event, args[0].scales, problem)
    return jax.tree.map(lambda a, b: jnp.where(hit, a, b), ended, state)


def _round(state: _State, problem: _Problem) -> _State:
    """Every member integrates its phase until a step crosses its event (or it fails);
    then all locate their events together and move on to their next phase. Location costs
    as much as two steps, so it is done once per round for the whole batch, not in the
    step loop, where under `vmap` some member would need it in almost every iteration."""
    args = _args(state, problem)  # fixed through the round: not carried by the step loop
    # A member starts each round where it entered its phase: no losses yet (they are
    # booked), and the field there is formed here. Why not carried from the last round: a
    # carry that the step loop takes from the round loop's and gives back to it, XLA keeps
    # even where nothing reads it, and a Jacobian of v_out never reads the losses.
    motion = state.stepper.y[0]
    y = (motion, anchored(jnp.zeros(4), [motion[0]]))
    start = dataclasses.replace(state.stepper, y=y, k=_machine_field(y, args))
    stepper = jax.lax.while_loop(
        lambda st: (st.phase != DONE) & ~st.located,
        lambda st: _step(st, args, problem),
        start,
    )
    return _locate_and_end(dataclasses.replace(state, stepper=stepper), args, problem)


def ledger(
    params, coef, v_in, v_end, s_end, stuck, elastic_out, losses, t_contact, t_end, steps
) -> dict:
    """The impact's outputs as float scalars, its energy in and out booked against the
    losses per channel (the keys of `impact._impact_floats`, less `result`)."""
    # the impact starts at h_film (or the dynamic bridge's reach): the weight's work from there
    E_in = 0.5 * coef.ms * v_in**2 + coef.weight * params.s_start
    return dict(
        v_out=jnp.where(stuck, 0.0, v_end),
        E_in=E_in,
        E_out=0.5 * coef.ms * v_end**2 + coef.weight * s_end + elastic_out,
        loss_dry=losses[0],
        loss_cap=losses[1],
        loss_visc=losses[2],
        loss_air=losses[3],
        t_contact=t_contact,
        t_end=t_end,
        s_end=s_end,
        stuck=stuck.astype(jnp.float64),
        num_steps=jnp.asarray(steps).astype(jnp.float64),
    )


def run_machine(
    params: Params,
    v_in: ScalarLike,
    masked: Bool[ArrayLike, ""],
    inputs: RESULTS,
    *,
    rtol: float,
    atol: float,
    max_steps: int,
    t_max: float = 1e6,
    v_floor_ratio: float,
    creep: bool = True,
):
    """One impact through the machine.

    **Arguments:**

    - `params`, `v_in`: as for `impact`.
    - `masked`: run nothing (a batch member that is not used, or bad inputs).
    - `inputs`: the result of checking the inputs (the machine's result starts from it).
    - `rtol`, `atol`, `max_steps`: as for `impact` (`max_steps` per phase); `t_max`: the
      time budget of a phase in its units; `v_floor_ratio`: the capture speed over v_in.
    - `creep`: hold the stiff creep through a film (`may_creep`; a static Python bool).

    **Returns:**

    `(out, segments, result)`: the impact's outputs as float scalars (the keys of
    `impact._impact_floats`, less `result`), the phases as segments (start, s0, v0, L, V,
    duration, active; arrays over the four phases), and the `RESULTS` item.
    """
    coef = Coefficients.from_params(params)
    v_in = jnp.asarray(v_in, jnp.float64)
    problem = _Problem(
        coef=coef,
        v_in=v_in,
        v_floor=v_floor_ratio * v_in,
        bridge=params.Vt > 0,
        clamp=bool(params.clamp),
        rtol=rtol,
        atol=atol,
        max_steps=max_steps,
        t_max=t_max,
    )
    zero = jnp.zeros_like(v_in)
    has_film = params.h_film > 0
    film = jnp.where(has_film, params.h_film, params.R)
    stepper = _Stepper(
        phase=jnp.asarray(DONE, jnp.int32),
        y=(jnp.zeros(3), jnp.zeros(4)),
        k=(jnp.zeros(3), jnp.zeros(4)),
        t=zero,
        h=zero,
        g=jnp.zeros(3),
        g_end=jnp.zeros(3),
        rejected=jnp.zeros((), bool),
        located=jnp.zeros((), bool),
        index=jnp.zeros((), jnp.int32),
        steps=jnp.zeros((), jnp.int32),
        steps_total=jnp.zeros((), jnp.int32),
        result=inputs,
    )
    empty = _State(
        stepper=stepper,
        L=zero + 1.0,
        V=zero + 1.0,
        speed_touch=v_in,
        losses=jnp.zeros(4),
        time=zero,
        t_contact=zero,
        stuck=jnp.zeros((), bool),
        s_end=zero,
        v_end=zero,
        elastic_out=zero,
        segments=jnp.zeros((7, 4)),
    )
    first = jnp.where(masked, DONE, jnp.where(has_film, IN_APPROACH, IN_CONTACT))
    state = problem.enter(
        empty,
        first.astype(jnp.int32),
        jnp.where(has_film, film, 0.0),
        -v_in,
        jnp.where(has_film, film, _overlap_unit(coef, v_in)),
        v_in,
    )
    if creep:
        creeping = ~masked & creeps(coef, params.h_film, problem.v_floor)
        state = _creep_through_film(state, creeping, film, v_in, problem)
    # every carry batched and with a tangent from the start (see `autodiff.anchored`)
    state = anchored(state, [v_in] + [x for x in jax.tree.leaves(coef) if eqx.is_array(x)])
    stepper = state.stepper  # the conditions batched, but without a tangent (`_step`)
    state = dataclasses.replace(
        state,
        stepper=dataclasses.replace(
            stepper, g=jax.lax.stop_gradient(stepper.g), g_end=jax.lax.stop_gradient(stepper.g_end)
        ),
    )
    state = jax.lax.while_loop(
        lambda s: s.stepper.phase != DONE, lambda s: _round(s, problem), state
    )
    out = ledger(
        params,
        coef,
        v_in,
        state.v_end,
        state.s_end,
        state.stuck,
        state.elastic_out,
        state.losses,
        state.t_contact,
        state.time,
        state.stepper.steps_total,
    )
    keys = ("start", "s0", "v0", "L", "V", "duration", "active")
    segments = {key: state.segments[i] for i, key in enumerate(keys)}
    return out, segments, state.stepper.result
