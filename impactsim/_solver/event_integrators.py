"""The integrators of one phase, as strategies: each integrates an autonomous field from
t = 0 until one of its event conditions crosses zero, and returns the same
`(t, y, fired, num_steps, result)`.

- `FusedDopri8`: the fused Prince-Dormand 8(7) loop with exact events (`integrator`);
- `DiffraxDopri8`: the same tableau through `diffrax.diffeqsolve` (a second integrator);
- `ExtrapolatedEuler`: the stiff integrator (`stiff`), for a field in time whose state
  dependence is through two components (the creep through a film).
"""

from __future__ import annotations

import abc
from typing import ClassVar

import equinox as eqx
import jax.numpy as jnp

from .._core.results import RESULTS
from .integrator import integrate_to_event
from .stiff import integrate_to_event_stiff


class AbstractEventIntegrator(eqx.Module):
    """Integrates `field(y, args)` from `y0` at t = 0 until one of `conditions` crosses
    zero in its `direction` (True: upwards), or `skip` is set, or a budget is spent.

    `in_time_only`: the integrator needs the field in time itself (no clock variable).
    """

    in_time_only: ClassVar[bool] = False

    @abc.abstractmethod
    def integrate(
        self, field, y0, args, conditions, directions, skip, *, rtol, atol, max_steps, h0, t_max
    ):
        """Returns `(t, y, fired, num_steps, result)`: the event's time and state, one flag
        per condition, the steps taken, and a `RESULTS` item."""


class FusedDopri8(AbstractEventIntegrator):
    """`integrator.integrate_to_event`. `looped`: the stages of every step in a loop (a
    much smaller program, slower under `vmap`: for scalar problems)."""

    looped: bool = eqx.field(static=True, default=False)

    def integrate(self, field, y0, args, conditions, directions, skip, **budget):
        # budget: rtol, atol, max_steps, h0, t_max
        problem = (field, y0, args, conditions, directions, skip)
        return integrate_to_event(*problem, **budget, looped=self.looped)


class DiffraxDopri8(AbstractEventIntegrator):
    """`diffrax.diffeqsolve` with Dopri8, a PID controller and events by bisection."""

    def integrate(
        self, field, y0, args, conditions, directions, skip, *, rtol, atol, max_steps, h0, t_max
    ):
        import diffrax  # only this integrator needs it (importing it costs a process ~1 s)

        from .root_finding import EventBisection

        event = diffrax.Event(
            tuple(lambda t, y, args, c=c, **kw: c(y, args[0]) for c in conditions)
            + (lambda t, y, args, **kw: args[1],),
            root_finder=EventBisection(rtol=1e-13, atol=1e-13),
            direction=tuple(directions) + (None,),
        )
        sol = diffrax.diffeqsolve(
            diffrax.ODETerm(lambda t, y, a: field(y, a[0])),
            diffrax.Dopri8(),
            t0=0.0,
            t1=t_max,
            dt0=None,  # diffrax chooses the first step itself
            y0=y0,
            args=(args, skip),
            event=event,
            stepsize_controller=diffrax.PIDController(rtol=rtol, atol=atol),
            adjoint=diffrax.ForwardMode(),
            max_steps=max_steps,
            throw=False,
        )
        fired = list(sol.event_mask[: len(conditions)])
        ok = (sol.result == diffrax.RESULTS.event_occurred) & jnp.any(jnp.stack(sol.event_mask))
        budget = RESULTS.where(
            sol.result == diffrax.RESULTS.max_steps_reached,
            RESULTS.max_steps_reached,
            RESULTS.time_budget_reached,
        )
        result = RESULTS.where(ok, RESULTS.successful, budget)
        return sol.ts[-1], sol.ys[-1], fired, sol.stats["num_steps"], result


class ExtrapolatedEuler(AbstractEventIntegrator):
    """`stiff.integrate_to_event_stiff`: linearly implicit Euler extrapolated to order 8,
    stable at any step; the field in time, depending on the state's first two components."""

    in_time_only: ClassVar[bool] = True

    def integrate(self, field, y0, args, conditions, directions, skip, **budget):
        return integrate_to_event_stiff(field, y0, args, conditions, directions, skip, **budget)
