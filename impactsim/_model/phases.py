"""The phase integrator: each phase of an impact is its own smooth ODE, ended by events.

A phase integrates the gap `s`, the speed `v` and the four loss
channels (dry, cap, visc, air) in scaled variables (s / L, v / V, losses / (ms V^2), time in
L / V), so that one relative tolerance means the same thing in a 1 um contact and in a 1 mm
withdrawal. Events are located by root finding (bisection) on the solver's dense output, so the
phase ends exactly on its event surface.
"""

from __future__ import annotations

from collections.abc import Callable

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float, Int

from .._core.results import RESULTS
from .._solver.integrator import integrate_to_event
from .._solver.stiff import integrate_to_event_stiff
from . import forces
from .params import Params

Scalar = Float[Array, ""]


class Coefficients(eqx.Module):
    """Everything the force laws of one impact need, computed once per impact."""

    ms: Scalar
    weight: Scalar  # m g acting on the gap (0 for two spheres)
    k: Scalar
    c_damp: Scalar  # alpha sqrt(ms k)
    F0: Scalar  # bridge force at contact (0 when dry)
    Rb: Scalar
    Vw: Scalar
    s_c: Scalar
    eta: Scalar
    Rs: Scalar
    delta: Scalar
    R: Scalar
    eta_air: Scalar
    rho_air: Scalar
    drag: str = eqx.field(static=True)

    @classmethod
    def from_params(cls, params: Params) -> Coefficients:
        bridge = params.Vt > 0
        return cls(
            ms=params.ms,
            weight=params.m * params.g_eff,
            k=params.k,
            c_damp=params.alpha * jnp.sqrt(params.ms * params.k),
            F0=jnp.where(bridge, params.F0, 0.0),
            Rb=params.Rb,
            Vw=jnp.where(bridge, params.Vw, 1.0),  # dummy volume keeps S finite when dry
            s_c=params.s_c,
            eta=params.eta,
            Rs=params.Rs,
            delta=params.delta,
            R=params.R,
            eta_air=params.eta_air_eff,
            rho_air=params.rho_air,
            drag=params.drag,
        )

    @classmethod
    def for_flight(cls, params: Params) -> Coefficients:
        """Gravity and air only (a free flight): the contact and liquid terms are zero."""
        zero = jnp.zeros_like(params.R)
        return cls(
            ms=params.ms,
            weight=params.m * params.g_eff,
            k=zero,
            c_damp=zero,
            F0=zero,
            Rb=params.Rb,
            Vw=zero + 1.0,
            s_c=zero,
            eta=zero,
            Rs=params.Rs,
            delta=zero + 1.0,
            R=params.R,
            eta_air=params.eta_air_eff,
            rho_air=params.rho_air,
            drag=params.drag,
        )

    def air(self, v):
        return forces.air_drag(v, self.eta_air, self.R, self.rho_air, self.drag)

    def lubrication(self, s, v):
        return forces.lubrication_force(s, v, self.eta, self.Rs, self.delta)


# A force law maps (s, v, coefficients) to (total force, dissipated power per channel).
ForceLaw = Callable[[Scalar, Scalar, Coefficients], tuple[Scalar, Float[Array, "4"]]]


def approach_law(s, v, c: Coefficients):
    """No bridge yet: lubrication in the film, gravity, air."""
    f_visc, f_air = c.lubrication(s, v), c.air(v)
    power = jnp.stack([0.0 * v, 0.0 * v, -f_visc * v, -f_air * v])
    return f_visc + f_air - c.weight, power


def creep_law(s, v, c: Coefficients):
    """`approach_law` continued smoothly a little past touch (to s = -delta / 2).

    For the stiff integrator, whose steps are long: the step that crosses touch samples
    the field beyond it, and the kink of `lubrication` at s = 0 would spoil that step (an
    extrapolation assumes a smooth field). Identical for s >= 0.
    """
    film = jnp.maximum(s + c.delta, 0.5 * c.delta)
    f_visc, f_air = -6.0 * jnp.pi * c.eta * c.Rs**2 * v / film, c.air(v)
    power = jnp.stack([0.0 * v, 0.0 * v, -f_visc * v, -f_air * v])
    return f_visc + f_air - c.weight, power


def contact_law(s, v, c: Coefficients):
    """Solid contact: Hertz + dashpot, the bridge's constant pull -F0, gravity, air."""
    xi = jnp.maximum(-s, 0.0)
    f_el = forces.hertz_force(xi, c.k)
    f_damp = forces.contact_damping_force(xi, -v, c.c_damp)
    f_cap, f_air = -c.F0, c.air(v)
    power = jnp.stack([-f_damp * v, -f_cap * v, 0.0 * v, -f_air * v])
    return f_el + f_damp + f_cap + f_air - c.weight, power


def coast_law(s, v, c: Coefficients):
    """After the clamp released: still in overlap, no contact force, the bridge pulls -F0."""
    f_cap, f_air = -c.F0, c.air(v)
    power = jnp.stack([0.0 * v, -f_cap * v, 0.0 * v, -f_air * v])
    return f_cap + f_air - c.weight, power


def withdrawal_law(s, v, c: Coefficients):
    """Bridge stretched over the gap: Willett's capillary force, lubrication, gravity, air."""
    f_cap = forces.capillary_force(s, c.F0, c.Rb, c.Vw)
    f_visc, f_air = c.lubrication(s, v), c.air(v)
    power = jnp.stack([0.0 * v, -f_cap * v, -f_visc * v, -f_air * v])
    return f_cap + f_visc + f_air - c.weight, power


def flight_law(s, v, c: Coefficients):
    """Free flight between impacts: gravity and air (the bridge has ruptured)."""
    f_air = c.air(v)
    return f_air - c.weight, jnp.stack([0.0 * v, 0.0 * v, 0.0 * v, -f_air * v])


class Scales(eqx.Module):
    """Units of one phase: length L, speed V (time L / V, energy ms V^2).

    `accel` and `power` turn a force and a power into scaled rates (multiplications only:
    these run 13 times a step).
    """

    L: Scalar
    V: Scalar
    E: Scalar
    accel: Scalar
    power: Scalar

    @classmethod
    def of(cls, L, V, ms):
        E = ms * V**2
        time_unit = L / V
        return cls(L=L, V=V, E=E, accel=time_unit / (V * ms), power=time_unit / E)


class PhaseEnd(eqx.Module):
    """Where a phase ended (physical units)."""

    s: Scalar
    v: Scalar
    losses: Float[Array, 4]  # dry, cap, visc, air [J]
    duration: Scalar
    fired: tuple[Bool[Array, ""], ...]  # which event ended it, in the order given
    num_steps: Int[Array, ""]
    result: RESULTS  # successful: an event (or the skip flag) ended it, not t1 or max_steps


# An event condition maps (s, v, coefficients, scales) to a float whose zero is the event.
EventCondition = Callable[[Scalar, Scalar, Coefficients, Scalar], Scalar]


class QuarticClock(eqx.Module):
    """Integrate in sigma with t = sigma^4 / (c + sigma^3) (scaled time).

    Why: the contact damping grows like xi^(1/4) ~ t^(1/4) from touch, so the contact
    solution is a series in t^(1/4). In t it is singular (the controller starts with tiny
    steps and needs ~20 extra); in sigma it is smooth, since t ~ sigma^4 / c near touch.
    Later t ~ sigma, so the rest of the contact is not compressed into a short sigma range
    (t = sigma^4 took ~15% more steps, and more near eps = 1; of c = 0.1, 0.3 and 1, c = 1
    took the fewest on the benchmark batch).

    The extra state component is sigma itself.
    """

    c: float = eqx.field(static=True, default=1.0)

    def time(self, sigma, extra):
        return sigma**4 / (self.c + sigma**3)

    def rates(self, y, args):
        """(dt / d sigma, d extra / d sigma)."""
        cube = y[-1] ** 3
        return cube * (4 * self.c + cube) / (self.c + cube) ** 2, 1.0


class GapClock(eqx.Module):
    """Integrate in tau with dt / d tau = (s + delta) / L (a Sundman transformation).

    Why: lubrication, -6 pi eta Rs^2 v / (s + delta), has no scale but the distance to
    the plate, so in t the solution is self-similar in s + delta and the controller can
    only grow the step by a constant factor (~25 steps from s ~ delta to s_c). In tau one
    step covers a fixed fraction of s + delta. Unlike the gap itself as independent
    variable, this stays regular where the grain turns (v = 0).

    The extra state component is the scaled time t.
    """

    def time(self, tau, extra):
        return extra

    def rates(self, y, args):
        coef, scales = args[0], args[1]
        rate = jnp.maximum(y[0], 0.0) + coef.delta / scales.L
        return rate, rate


class Phase(eqx.Module):
    """One phase: its force law and its events (condition, direction) in priority order.

    `direction`: True fires on an up-crossing through zero, False on a down-crossing.
    `clock`: the independent variable the phase is integrated in (None: time itself).
    `h0`: the first trial step, in that variable.
    """

    name: str = eqx.field(static=True)
    law: ForceLaw = eqx.field(static=True)
    conditions: tuple[EventCondition, ...] = eqx.field(static=True)
    directions: tuple[bool, ...] = eqx.field(static=True)
    clock: QuarticClock | GapClock | None = eqx.field(static=True, default=None)
    h0: float = eqx.field(static=True, default=1e-3)


def scaled_field(law, clock: QuarticClock | GapClock | None = None):
    """The phase's ODE in scaled variables: y = (s/L, v/V, losses / (ms V^2)[, extra]).

    With a `clock` the independent variable is the clock's, and the clock carries one extra
    component (sigma or t) so that the field stays autonomous.
    """

    def field(y, args):
        coef, scales = args[0], args[1]
        s, v = y[0] * scales.L, y[1] * scales.V
        force, power = law(s, v, coef)
        rates = jnp.concatenate([jnp.stack([y[1], force * scales.accel]), power * scales.power])
        if clock is None:
            return rates
        dt_dsigma, d_extra = clock.rates(y, args)
        return jnp.concatenate([dt_dsigma * rates, jnp.reshape(d_extra, (1,)).astype(y.dtype)])

    return field


def _scaled_condition(condition):
    def fn(y, args):
        coef, scales, floor = args
        return condition(y[0] * scales.L, y[1] * scales.V, coef, floor)

    return fn


# the integrators of one phase (`run_phase`): the fused Dopri8, diffrax's, and the stiff one
PHASE_BACKENDS = ("rk", "diffrax", "stiff")


def _solve_diffrax(field, y0, args, conditions, directions, skip, rtol, atol, max_steps, t1):
    """The same phase through `diffrax.diffeqsolve` (Dopri8, events by bisection)."""
    import diffrax  # only this backend needs it (importing it costs a new process ~1 s)

    from .._solver.root_finding import EventBisection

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
        t1=t1,
        dt0=None,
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


def run_phase(
    phase: Phase,
    s0: Scalar,
    v0: Scalar,
    coef: Coefficients,
    L: Scalar,
    V: Scalar,
    v_floor: Scalar,
    skip: Bool[Array, ""],
    *,
    rtol: float,
    atol: float,
    max_steps: int,
    backend: str = "rk",
    t1: float = 1e6,
    looped: bool = False,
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
    - `backend`: `"rk"` (the fused integrator), `"diffrax"` (`diffeqsolve`) or `"stiff"`
      (`stiff.integrate_to_event_stiff`, for a phase in time whose field depends on the
      gap and the speed only, as `APPROACH_CREEP`).
    - `looped`: `"rk"` only: the Runge-Kutta stages in a loop (a small program, slower).
    """
    scales = Scales.of(L, V, coef.ms)
    zero = jnp.zeros_like(s0)
    y0 = jnp.stack([s0 / L, v0 / V, zero, zero, zero, zero] + [zero] * (phase.clock is not None))
    field = scaled_field(phase.law, phase.clock)
    conditions = [_scaled_condition(c) for c in phase.conditions]
    args = (coef, scales, v_floor)
    problem = (field, y0, args, conditions, phase.directions, skip)
    if backend == "rk":
        t, y, fired, steps, result = integrate_to_event(
            *problem,
            rtol=rtol,
            atol=atol,
            max_steps=max_steps,
            h0=phase.h0,
            t_max=t1,  # sigma >= t: a budget in t is one in sigma
            looped=looped,
        )
    elif backend == "diffrax":
        t, y, fired, steps, result = _solve_diffrax(*problem, rtol, atol, max_steps, t1)
    elif backend == "stiff":
        if phase.clock is not None:
            raise ValueError("the stiff integrator integrates in time (clock=None)")
        t, y, fired, steps, result = integrate_to_event_stiff(
            *problem, rtol=rtol, atol=atol, max_steps=max_steps, h0=phase.h0, t_max=t1
        )
    else:
        raise ValueError(f"backend must be one of {PHASE_BACKENDS}, got {backend!r}")
    return PhaseEnd(
        s=y[0] * L,
        v=y[1] * V,
        losses=y[2:6] * scales.E,
        duration=(t if phase.clock is None else phase.clock.time(t, y[-1])) * L / V,
        fired=tuple(fired),
        num_steps=steps,
        result=result,
    )


# --- which approaches creep ---------------------------------------------------------------

# Above this stiffness ratio the approach goes to the stiff integrator (an explicit one needs
# about a fifth of it in steps).
CREEP_STIFFNESS = 1e3


def creep_stiffness(coef: Coefficients, v_floor: Scalar) -> Scalar:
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


def creeps(coef: Coefficients, h_film, v_floor: Scalar) -> Bool[Array, ""]:
    """Does the approach go to the stiff integrator (a film, `creep_stiffness` above
    `CREEP_STIFFNESS`)?"""
    return (h_film > 0) & (creep_stiffness(coef, v_floor) > CREEP_STIFFNESS)


# --- event conditions (zero on the event surface) -----------------------------------------


def gap(s, v, c, floor):
    return s


def gap_to_rupture(s, v, c, floor):
    return s - c.s_c


def speed(s, v, c, floor):
    return v


def speed_above_floor(s, v, c, floor):
    return v - floor


def downward_speed_above_floor(s, v, c, floor):
    return -v - floor


# `at_rest`: its speed floor over the contact's speed (the touch speed, or the speed the pull
# gives, whichever is larger). The settling is exponential, so its end is as exact in time
# as the speed there is in relative terms, and the solver resolves that speed to rtol of
# the contact's largest: at 1e-6 the capture time was good to only 1e-4 of the settling
# time (t_end 1e-4 off scipy's in a random draw), at 1e-4 to 1e-6. What the grain has
# left at capture, ~1e-8 of the contact's kinetic energy, stays in E_out.
REST_FLOOR = 1e-4


def at_rest(s, v, c, floor):
    """Caught at rest in the overlap: slower than the floor, with an acceleration below
    the floor times the contact's natural frequency at its resting overlap (so within the
    floor of rest in speed and in force; either alone is not: the force passes zero at
    full speed where the clamp lets go, the speed at the turn of a rebound).

    `floor`: REST_FLOOR times the touch speed (the contact is handed this floor, not the
    capture speed of the other phases); the floor used is the larger of it and REST_FLOOR
    times the speed the pull gives (a strong pull speeds a slow grain far beyond its touch
    speed).

    Why: an overdamped contact (alpha > 2 sqrt(3/2), eps below about 0.12) that the bridge's
    pull or the weight holds settles into its resting overlap without the speed changing
    sign, so `speed` alone never fires. The force term keeps it from firing at the turn of
    a rebound (there the grain is slow, but the force is large); where it fires, the grain
    sits within (floor / omega) of its resting overlap. Never fires without a pull.
    """
    held, pull, inverse_force, rest_floor = rest_scales(c, floor)
    return jnp.where(held, slowness(s, v, c, pull, inverse_force, rest_floor), 1.0)


def rest_scales(c: Coefficients, floor):
    """`at_rest`'s constants in one contact: (held: is there a pull, the pull m g + F0,
    1 / (ms omega), the floor)."""
    pull = c.F0 + c.weight
    held = pull > 0
    # at rest k xi^(3/2) = pull: xi_rest = (pull / k)^(2/3), stiffness 3/2 k xi_rest^(1/2)
    xi_rest = (jnp.where(held, pull, 1.0) / c.k) ** (2.0 / 3.0)
    omega = jnp.sqrt(1.5 * c.k * jnp.sqrt(xi_rest) / c.ms)
    rest_floor = jnp.maximum(floor, REST_FLOOR * jnp.sqrt(pull * xi_rest / c.ms))
    return held, pull, 1.0 / (c.ms * omega), rest_floor


def slowness(s, v, c: Coefficients, pull, inverse_force, rest_floor):
    """The larger of the speed and the force over ms omega, less the floor (`at_rest`)."""
    # Hertz k xi^(3/2) and the dashpot c xi^(1/4) dxi/dt by square roots, not powers:
    # the machine evaluates this at every step
    xi = jnp.maximum(-s, 0.0)
    touching = xi > 0
    root = jnp.sqrt(jnp.where(touching, xi, 1.0))
    contact = jnp.where(touching, c.k * xi * root - c.c_damp * jnp.sqrt(root) * v, 0.0)
    force = contact - pull
    return jnp.maximum(jnp.abs(v), jnp.abs(force) * inverse_force) - rest_floor


def clamp_release(s, v, c, floor):
    # (F_el + F_d) / xi^(1/4) = k xi^(5/4) - c v, continued smoothly to xi < 0
    xi = -s
    return c.k * xi * forces.safe_power(jnp.abs(xi), 0.25) - c.c_damp * v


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
)
CONTACT_CLAMPED = Phase(
    "contact",
    contact_law,
    (clamp_release, speed, at_rest),  # force reaches zero; pulled back before letting go
    (False, False, False),
    clock=QuarticClock(),
)
CONTACT_UNCLAMPED = Phase(
    "contact",
    contact_law,
    (gap, speed, at_rest),  # overlap closes; pulled back before letting go
    (True, False, False),
    clock=QuarticClock(),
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
    h0=0.05,
)
# Flights between impacts (drops): gravity and air only, translation invariant in s, so
# each starts at s = 0 (rise, from rupture) or s = H (fall, to the next approach).
RISE = Phase("rise", flight_law, (speed,), (False,), h0=0.5)  # apex
FALL = Phase("fall", flight_law, (gap,), (False,), h0=0.5)  # arrival
