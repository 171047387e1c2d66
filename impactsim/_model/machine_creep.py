"""The creep through a film: whether a program needs it (`may_creep`), and the approach of
the members that creep, by the stiff integrator before the machine's loop."""

from __future__ import annotations

import dataclasses
import importlib

import jax
import jax.numpy as jnp
import numpy as np

from .._core.results import RESULTS
from .._solver.batching import run_on_active
from .._solver.event_integrators import ExtrapolatedEuler
from .clocks import Scales
from .machine_field import DONE
from .machine_state import _end_phase, _Problem, _State
from .params import Params
from .phases import APPROACH_CREEP, run_phase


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
    the stiff integrator in a loop of its own, before the machine's: booked as the machine
    books its approach (`machine_state._end_phase`), then on to contact (or caught).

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
            **solver, integrator=ExtrapolatedEuler(), t1=problem.t_max,
        )  # fmt: skip

    # under `vmap`, on the creeping members alone (`batching.run_on_active`)
    end = run_on_active(creep, creeping, (film, v_in, coef, problem.v_floor))
    elapsed = end.duration * v_in / film  # the machine's approach carries its time as well
    scales = Scales.of(film, v_in, coef.ms)
    y = (jnp.stack([end.s / film, end.v / v_in, elapsed]), end.losses / scales.E)
    failed = end.result != RESULTS.successful
    # Booked here, not in the machine's first round: a member booked there would sit that
    # round out and start its contact a round behind the others, which under `vmap` costs
    # the whole batch a round (1 % creeping members: ~2.0x a film-free batch).
    on_event = dataclasses.replace(
        state.stepper,
        y=y,
        t=elapsed,
        index=jnp.where(end.fired[1], 1, 0).astype(jnp.int32),  # caught in the film
        steps_total=state.stepper.steps_total + end.num_steps,
    )
    ended = _end_phase(dataclasses.replace(state, stepper=on_event), y, elapsed, scales, problem)
    stepper = dataclasses.replace(
        ended.stepper,
        phase=jnp.where(failed, DONE, ended.stepper.phase),
        result=RESULTS.where(failed, end.result, ended.stepper.result),
    )
    ended = dataclasses.replace(ended, stepper=stepper)
    return jax.tree.map(lambda a, b: jnp.where(creeping, a, b), ended, state)
