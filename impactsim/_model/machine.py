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
import importlib

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float

from .._core.results import RESULTS
from .._solver.autodiff import anchored
from .._solver.batching import run_on_active
from .._solver.integrator import control_step, crossed, event_in_step, first_true, rk_step
from . import forces
from .params import Params
from .phases import (
    APPROACH,
    APPROACH_CREEP,
    COAST,
    CONTACT_CLAMPED,
    REST_FLOOR,
    WITHDRAWAL,
    Coefficients,
    QuarticClock,
    Scales,
    clamp_release,
    creeps,
    rest_scales,
    run_phase,
    slowness,
)

Scalar = Float[Array, ""]

# Phase numbers, in the order of `impact.SEGMENT_PHASES`; DONE ends the machine.
IN_APPROACH, IN_CONTACT, IN_COAST, IN_WITHDRAWAL, DONE = 0, 1, 2, 3, 4
_H0 = (APPROACH.h0, CONTACT_CLAMPED.h0, COAST.h0, WITHDRAWAL.h0)  # first trial steps
_QUARTIC = QuarticClock()


class _Switches(eqx.Module):
    """The force law's and the events' coefficients in one phase of one member."""

    k: Scalar  # Hertz stiffness (0 out of contact)
    c_damp: Scalar  # dashpot (0 out of contact)
    F0: Scalar  # the bridge's pull at contact (0 in the approach: no bridge yet)
    willett: Bool[Array, ""]  # Willett's law over the gap (withdrawal), else -F0
    lubrication: Scalar  # 6 pi eta Rs^2 (approach and withdrawal only)
    inverse_bridge_length: Scalar  # 1 / (Rb sqrt(Vw)): Willett's S per metre of gap
    inverse_L: Scalar
    quartic: Bool[Array, ""]  # clock: QuarticClock (contact)
    gap_clock: Bool[Array, ""]  # clock: GapClock (approach, withdrawal); else time
    clamp_event: Bool[Array, ""]  # first event: the clamp's release, else the gap
    s_offset: Scalar  # the first event's gap (s_c for rupture, else 0)
    up: Bool[Array, ""]  # the first event fires upwards
    speed_sign: Scalar  # second event: speed_sign v - floor_weight v_floor = 0
    floor_weight: Scalar
    at_rest: Bool[Array, ""]  # third event: `phases.at_rest` (contact, with a pull)
    rest_pull: Scalar  # `phases.rest_scales`, once per round
    rest_inverse_force: Scalar
    rest_floor: Scalar
    scales: Scales


def _switches(phase, L, V, coef: Coefficients, clamp: bool) -> _Switches:
    in_contact = phase == IN_CONTACT
    in_gap = (phase == IN_APPROACH) | (phase == IN_WITHDRAWAL)
    zero = jnp.zeros_like(coef.k)
    # in contact the speed unit is the touch speed: `at_rest`'s floor is REST_FLOOR of it
    held, pull, inverse_force, rest_floor = rest_scales(coef, REST_FLOOR * V)
    return _Switches(
        k=jnp.where(in_contact, coef.k, zero),
        c_damp=jnp.where(in_contact, coef.c_damp, zero),
        F0=jnp.where(phase == IN_APPROACH, zero, coef.F0),
        willett=phase == IN_WITHDRAWAL,
        lubrication=jnp.where(in_gap, 6.0 * jnp.pi * coef.eta * coef.Rs**2, zero),
        inverse_bridge_length=1.0 / (coef.Rb * jnp.sqrt(coef.Vw)),
        inverse_L=1.0 / L,
        quartic=in_contact,
        gap_clock=in_gap,
        clamp_event=in_contact & clamp,
        s_offset=jnp.where(phase == IN_WITHDRAWAL, coef.s_c, zero),
        up=(phase != IN_APPROACH) & ~(in_contact & clamp),
        speed_sign=jnp.where(phase == IN_APPROACH, -1.0, 1.0) + zero,
        floor_weight=jnp.where(in_gap, 1.0, 0.0) + zero,
        at_rest=in_contact & held,
        rest_pull=pull,
        rest_inverse_force=inverse_force,
        rest_floor=rest_floor,
        scales=Scales.of(L, V, coef.ms),
    )


def _field(y, args):
    """y = (s/L, v/V, losses / (ms V^2), clock's extra) in the phase's clock variable.

    Every phase's force law (`phases.approach_law`, ...) and clock at once, with `sw`
    switching the terms. Written out rather than composed from `forces`: with the terms
    switched by data, XLA evaluates all of them in every stage, and the divisions dominate
    (Willett's denominator, the lubrication film and the quartic clock each need one);
    here one reciprocal serves all three. The tests hold it to the laws of `phases`.
    """
    sw, coef = args
    scales = sw.scales
    s, v = y[0] * scales.L, y[1] * scales.V
    xi = jnp.maximum(-s, 0.0)
    touching = xi > 0
    root = jnp.sqrt(jnp.where(touching, xi, 1.0))
    f_el = jnp.where(touching, sw.k * xi * root, 0.0)  # Hertz, k xi^(3/2)
    f_damp = jnp.where(touching, sw.c_damp * jnp.sqrt(root) * -v, 0.0)  # c xi^(1/4) dxi/dt
    gap = jnp.maximum(s, 0.0)
    S = gap * sw.inverse_bridge_length
    willett = jnp.where(sw.willett, 1.0 + S * (1.05 + 2.5 * S), 1.0)
    film = gap + coef.delta
    cube = y[6] ** 3
    quartic = jnp.where(sw.quartic, (1.0 + cube) ** 2, 1.0)
    inverse = 1.0 / (willett * film * quartic)
    f_cap = -sw.F0 * film * quartic * inverse  # -F0 / willett
    f_visc = -sw.lubrication * v * willett * quartic * inverse  # -6 pi eta Rs^2 v / film
    f_air = coef.air(v)
    force = f_el + f_damp + f_cap + f_visc + f_air - coef.weight
    power = jnp.stack([-f_damp * v, -f_cap * v, -f_visc * v, -f_air * v])
    rates = jnp.concatenate([jnp.stack([y[1], force * scales.accel]), power * scales.power])
    # dt / d(clock): QuarticClock's cube (4 + cube) / (1 + cube)^2, GapClock's film / L, 1
    dt_quartic = cube * (4.0 + cube) * willett * film * inverse
    dt = jnp.where(sw.quartic, dt_quartic, jnp.where(sw.gap_clock, film * sw.inverse_L, 1.0))
    d_extra = jnp.where(sw.quartic, 1.0, dt)  # sigma itself, or the time
    return jnp.concatenate([dt * rates, jnp.reshape(d_extra, (1,))])


def _conditions(y, args, v_floor):
    sw, coef = args
    s, v = y[0] * sw.scales.L, y[1] * sw.scales.V
    first = jnp.where(sw.clamp_event, clamp_release(s, v, coef, v_floor), s - sw.s_offset)
    slow = slowness(s, v, coef, sw.rest_pull, sw.rest_inverse_force, sw.rest_floor)
    rest = jnp.where(sw.at_rest, slow, 1.0)  # `phases.at_rest`
    return jnp.stack([first, sw.speed_sign * v - sw.floor_weight * v_floor, rest])


class _Stepper(eqx.Module):
    """What the step loop of one member changes: its integration of the current phase."""

    phase: Array  # int32, IN_* or DONE
    y: Float[Array, " 7"]
    k: Float[Array, " 7"]  # field at y (first-same-as-last)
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
    y = jnp.stack([s0 / L, v0 / V, zero, zero, zero, zero, zero])
    args = (_switches(phase, L, V, coef, clamp), coef)
    row = jnp.stack([state.time, s0, v0, L, V, zero, 1.0 + zero])
    here = (jnp.arange(4) == phase) & ~done
    g = _conditions(y, args, v_floor)
    stepper = dataclasses.replace(
        state.stepper,
        phase=phase,
        y=y,
        k=_field(y, args),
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
    s, v = y[0] * state.L, y[1] * state.V
    clock_time = jnp.where(phase == IN_CONTACT, _QUARTIC.time(t, None), y[6])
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
        losses=state.losses + y[2:6] * scales.E + jnp.stack([release_loss, 0.0, 0.0, 0.0]),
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


def _args(state: _State, problem: _Problem):
    phase = state.stepper.phase
    return (_switches(phase, state.L, state.V, problem.coef, problem.clamp), problem.coef)


def _step(st: _Stepper, args, problem: _Problem) -> _Stepper:
    """One trial step: accepted, rejected, or (accepted but crossing an event surface) kept
    for location, which ends the member's integration in this round."""
    h = jax.lax.stop_gradient(st.h)
    y1, err, k1 = rk_step(_field, st.y, h, st.k, args)
    accept, h_next = control_step(st.y, y1, err, h, st.rejected, problem.rtol, problem.atol)
    g1 = _conditions(y1, args, problem.v_floor)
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
    return _Stepper(
        phase=jnp.where(out_of_steps | out_of_time, DONE, st.phase),
        y=jnp.where(move, y1, st.y),
        k=jnp.where(move, k1, st.k),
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

    def values(y):
        return _conditions(y, args, problem.v_floor)

    h = jax.lax.stop_gradient(st.h)
    fired = jnp.arange(3) == st.index
    # the conditions read the gap and the speed only: the interpolant keeps those two
    firing_step = (_field, values, st.y, h, st.k, args, st.g, st.g_end, fired, directions)
    on_event = st.h == 0  # `_creep_through_film` ended it on its event (no step has h = 0)
    fraction, index, y_event = event_in_step(*firing_step, hit & ~on_event, components=(0, 1))
    index = jnp.where(on_event, st.index, index)
    y_event = jnp.where(on_event, st.y, y_event)
    t_event = st.t + jnp.where(on_event, 0.0, fraction) * h
    located = dataclasses.replace(
        state, stepper=dataclasses.replace(st, index=index.astype(jnp.int32))
    )
    ended = _end_phase(located, y_event, t_event, args[0].scales, problem)
    return jax.tree.map(lambda a, b: jnp.where(hit, a, b), ended, state)


def may_creep(params: Params) -> bool:
    """Can any member creep through a film? False only when `h_film` is known to be 0 while
    tracing: a concrete value (parameters closed over, not traced), or the concrete value
    under a derivative or a batch taken outside `jit` (`jax.grad(...)(params)`). Then the
    program leaves out the creep's stiff integrator, a third of the compiled size of an
    impact program, which most programs never need; at that value, the program with the
    creep (inactive) has the same outputs and derivatives."""
    h_film = params.h_film
    while isinstance(h_film, jax.core.Tracer):
        if isinstance(h_film, _JVP_TRACERS):
            h_film = h_film.primal
        elif isinstance(h_film, _BATCH_TRACERS):
            h_film = h_film.val
        else:  # traced under jit: the value is not known
            return True
    return bool(np.any(np.asarray(h_film) > 0))


def _tracer_types(module: str, names: tuple[str, ...]) -> tuple[type, ...]:
    # JAX's own modules (not public): where a version lacks them, `may_creep` keeps the creep
    try:
        found = importlib.import_module(module)
    except ImportError:
        return ()
    return tuple(t for t in (getattr(found, n, None) for n in names) if isinstance(t, type))


# the tracers that carry their values (a derivative or a batch taken outside jit)
_JVP_TRACERS = _tracer_types("jax._src.interpreters.ad", ("JVPTracer", "LinearizeTracer"))
_BATCH_TRACERS = _tracer_types("jax._src.interpreters.batching", ("BatchTracer",))


def _creep_through_film(state: _State, creeping, film, v_in, problem: _Problem) -> _State:
    """The approach of the members that creep through their film (`phases.creeps`), by
    the stiff integrator in a loop of its own, before the
    machine's: booked as the machine books its approach, then on to contact (or caught).

    Its own loop, not a step type of the machine's: under `vmap` every member would pay for
    a step that one of them needs; and under `vmap` it runs on the creeping members only,
    gathered in blocks. A batch without a creeping member runs it zero times.
    """
    coef = problem.coef
    solver = dict(rtol=problem.rtol, atol=problem.atol, max_steps=problem.max_steps)

    def creep(active, inputs):
        film, v_in, coef, v_floor = inputs
        return run_phase(
            APPROACH_CREEP, film, -v_in, coef, film, v_in, v_floor, ~active,
            **solver, backend="stiff", t1=problem.t_max,
        )  # fmt: skip

    # under `vmap`, on the creeping members alone (`batching.run_on_active`)
    end = run_on_active(creep, creeping, (film, v_in, coef, problem.v_floor))
    elapsed = end.duration * v_in / film  # the machine's approach carries its time in y[6]
    y = jnp.concatenate(
        [
            jnp.stack([end.s / film, end.v / v_in]),
            end.losses / Scales.of(film, v_in, coef.ms).E,
            elapsed[None],
        ]
    )
    failed = end.result != RESULTS.successful
    # On its event: the machine's first round books it (`_locate_and_end`, h = 0 says the
    # state is on the event), so that the program holds the booking once, not twice.
    on_event = dataclasses.replace(
        state.stepper,
        y=y,
        t=elapsed,
        h=jnp.zeros_like(elapsed),
        located=~failed,
        index=jnp.where(end.fired[1], 1, 0).astype(jnp.int32),
        steps_total=state.stepper.steps_total + end.num_steps,
        phase=jnp.where(failed, DONE, state.stepper.phase),
        result=RESULTS.where(failed, end.result, state.stepper.result),
    )
    ended = dataclasses.replace(state, stepper=on_event)
    return jax.tree.map(lambda a, b: jnp.where(creeping, a, b), ended, state)


def _round(state: _State, problem: _Problem) -> _State:
    """Every member integrates its phase until a step crosses its event (or it fails);
    then all locate their events together and move on to their next phase. Location costs
    as much as two steps, so it is done once per round for the whole batch, not in the
    step loop, where under `vmap` some member would need it in almost every iteration."""
    args = _args(state, problem)  # fixed through the round: not carried by the step loop
    stepper = jax.lax.while_loop(
        lambda st: (st.phase != DONE) & ~st.located,
        lambda st: _step(st, args, problem),
        state.stepper,
    )
    return _locate_and_end(dataclasses.replace(state, stepper=stepper), args, problem)


def ledger(
    params, coef, v_in, v_end, s_end, stuck, elastic_out, losses, t_contact, t_end, steps
) -> dict:
    """The impact's outputs as float scalars, its energy in and out booked against the
    losses per channel (the keys of `impact._impact_floats`, less `result`)."""
    film = jnp.where(params.h_film > 0, params.h_film, 0.0)  # the fall through the film
    E_in = 0.5 * coef.ms * v_in**2 + coef.weight * film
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
    v_in: Scalar,
    masked: Bool[Array, ""],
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
        y=jnp.zeros(7),
        k=jnp.zeros(7),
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
