"""The dynamic bridge (`Params.bridge="dynamic"`): a bridge that needs time to gather.

The paper's capillary loss rises at low impact energy, which its authors explain by the
time the liquid needs to gather into a bridge (its capillary-wave time). Here the volume V
(in units of R^3) is zero when the grain comes within the bridge's reach `h_b` and relaxes
towards Vt while the surfaces stay within it, dV/dt = (Vt - V) / tau_b: so it is a function
of the time T spent within reach, V = Vt (1 - exp(-T / tau_b)), and needs no state of its
own. The force still acts only from first touch (the hysteresis); in contact Willett's pull
F0 does not depend on V; in the withdrawal the force law and the rupture distance take the
current V. The impact starts at max(h_film, h_b).

The phases, each an integration to its event on the fused integrator:

1. the approach from max(h_film, h_b) to min(h_film, h_b) (lubricated where it lies in the
   film, within reach where it lies below h_b), and on from there to touch (both);
2. contact and coast, as in the static model;
3. the withdrawal within reach, its volume growing with time (ends on rupture at the current
   s_c, capture, or leaving the reach at h_b); then beyond reach, its volume frozen, to
   rupture or capture.

As tau_b -> 0 the volume is Vt from touch and this is the static model (tested to 1e-10).
The film's approach runs on the explicit integrator: a creeping film (St of order one) may
spend its step budget (`RESULTS.max_steps_reached`, never a silent result).
"""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax.numpy as jnp

from .._core.results import RESULTS, first_failure
from .._core.types import Scalar
from .._solver.event_integrators import DiffraxDopri8, FusedDopri8
from . import forces
from .clocks import GapClock, Scales
from .conditions import REST_FLOOR
from .laws import Coefficients, approach_law, withdrawal_law
from .machine import ledger
from .params import Params
from .phases import (
    APPROACH,
    COAST,
    CONTACT_CLAMPED,
    CONTACT_UNCLAMPED,
    WITHDRAWAL,
    PhaseEnd,
    booked,
    run_phase,
    scaled_field,
)

_GAP = GapClock()
_VOLUME_FLOOR = 1e-30  # V / Vt: keeps Willett's S finite before any liquid has gathered


class Growth(eqx.Module):
    """How the bridge's volume grows: V / Vt = 1 - exp(-(T0 + t) / tau) within reach."""

    T0: Scalar  # time within reach before the phase began [s]
    tau: Scalar  # `Params.bridge_time` [s]
    Vw: Scalar  # Willett's volume of the full bridge, Vt R^3 / Rb^3
    Rb: Scalar
    theta: Scalar
    rupture: str = eqx.field(static=True)

    def fraction(self, t):
        """V / Vt after a time t [s] within reach in this phase."""
        return jnp.maximum(-jnp.expm1(-(self.T0 + t) / self.tau), _VOLUME_FLOOR)

    def coefficients(self, coef: Coefficients, fraction) -> Coefficients:
        """`coef` with the bridge's volume at `fraction` of Vt (its force law, its s_c)."""
        Vw = self.Vw * fraction
        s_c = forces.rupture_distance(self.Rb, Vw, self.theta, self.rupture)
        return dataclasses.replace(coef, Vw=Vw, s_c=s_c)


_WITHDRAWAL_FIELD = scaled_field(withdrawal_law, _GAP)
# the approach's field reads (coef, scales) of its longer args, as the gap clock does
_approach_field = scaled_field(approach_law, _GAP)


def _growing_field(y, args):
    """The withdrawal within reach (GapClock): Willett's force at the current volume."""
    coef, scales, _, growth, _ = args
    c = growth.coefficients(coef, growth.fraction(y[-1] * scales.L / scales.V))
    return _WITHDRAWAL_FIELD(y, (c, scales))


def _growing_conditions():
    def rupture(y, args):
        coef, scales, _, growth, _ = args
        c = growth.coefficients(coef, growth.fraction(y[-1] * scales.L / scales.V))
        return y[0] * scales.L - c.s_c

    def captured(y, args):
        _, scales, floor, _, _ = args
        return y[1] * scales.V - floor

    def leaves_reach(y, args):
        _, scales, _, _, h_b = args
        return y[0] * scales.L - h_b

    return [rupture, captured, leaves_reach], (True, False, True)


def _approach_to(target):
    """The approach's events with touch moved to the gap `target` (in args[3])."""

    def arrives(y, args):
        _, scales, _, target = args
        return y[0] * scales.L - target

    def caught(y, args):
        _, scales, floor, _ = args
        return -y[1] * scales.V - floor

    return [arrives, caught], (False, False)


def _run(field, conditions, directions, s0, v0, coef, L, V, args, skip, opts) -> PhaseEnd:
    """`phases.run_phase` for a phase whose field and events see more than (s, v, coef):
    in the gap clock (its extra component the scaled time), from gap s0 and speed v0."""
    scales = Scales.of(L, V, coef.ms)
    zero = jnp.zeros_like(s0)
    y0 = jnp.stack([s0 / L, v0 / V, zero, zero, zero, zero, zero])
    integrator = opts["integrator"]
    t, y, fired, steps, result = integrator.integrate(
        field,
        y0,
        (coef, scales, *args),
        conditions,
        directions,
        skip,
        rtol=opts["rtol"],
        atol=opts["atol"],
        max_steps=opts["max_steps"],
        h0=APPROACH.h0,
        t_max=1e6,
    )
    return PhaseEnd(
        s=y[0] * L,
        v=y[1] * V,
        losses=y[2:6] * scales.E,
        duration=_GAP.time(t, y[-1]) * L / V,
        fired=tuple(fired),
        num_steps=steps,
        result=result,
    )


def dynamic_impact(params: Params, v_in, masked, inputs, solver, v_floor_ratio: float):
    """One impact with the dynamic bridge: `(outputs, segments, result)` as
    `impact._phase_by_phase` returns them."""
    coef = Coefficients.from_params(params)
    v_floor = v_floor_ratio * v_in
    bridge = params.Vt > 0
    integrator = DiffraxDopri8() if solver.backend == "diffrax" else FusedDopri8()
    opts = dict(
        rtol=solver.rtol, atol=solver.atol, max_steps=solver.max_steps, integrator=integrator
    )
    zero = jnp.zeros_like(v_in)
    h_b = jnp.where(bridge, params.h_b, 0.0)

    # 1. The approach: from s_start to s_mid (in the film if h_film >= h_b, else within
    #    reach and dry), then from s_mid to touch (in the film and within reach).
    s_start, s_mid = jnp.maximum(params.h_film, h_b), jnp.minimum(params.h_film, h_b)
    upper = s_start > s_mid
    in_film = params.h_film >= h_b
    dry = dataclasses.replace(coef, eta=jnp.where(in_film, coef.eta, 0.0))
    L_upper = jnp.where(upper, s_start, params.R)
    conditions, directions = _approach_to(s_mid)
    first = _run(
        _approach_field, conditions, directions, L_upper, -v_in, dry, L_upper, v_in,
        (v_floor, s_mid), ~upper | masked, opts,
    )  # fmt: skip
    caught_above = upper & first.fired[1]
    v_mid = jnp.where(upper, first.v, -v_in)
    lower = (s_mid > 0) & ~caught_above
    L_lower = jnp.where(s_mid > 0, s_mid, params.R)
    second = run_phase(
        APPROACH, L_lower, v_mid, coef, L_lower, v_in, v_floor, ~lower | masked, **opts
    )
    caught_below = lower & second.fired[1]
    caught_in_film = caught_above | caught_below
    v_touch = jnp.where(lower, second.v, v_mid)
    reach_time = jnp.where(lower, second.duration, 0.0) + jnp.where(
        upper & ~in_film, first.duration, 0.0
    )

    # 2. Contact and coast, as in the static model (Willett's pull F0 is the volume's own)
    speed_touch = jnp.abs(v_touch)
    overlap_unit = (coef.ms * speed_touch**2 / coef.k) ** 0.4
    in_contact = ~caught_in_film
    contact = run_phase(
        CONTACT_CLAMPED if params.clamp else CONTACT_UNCLAMPED, zero, v_touch, coef,
        overlap_unit, speed_touch, REST_FLOOR * speed_touch, caught_in_film | masked, **opts,
    )  # fmt: skip
    caught_on_plate = in_contact & (contact.fired[1] | contact.fired[2])
    xi_end = jnp.maximum(-contact.s, 0.0)
    stored = forces.hertz_energy(xi_end, coef.k)
    released = in_contact & ~caught_on_plate
    in_coast = released & (xi_end > 0) & params.clamp
    coast = run_phase(
        COAST, jnp.minimum(contact.s, 0.0), contact.v, coef,
        jnp.where(xi_end > 0, xi_end, overlap_unit),
        jnp.where(contact.v > 0, contact.v, speed_touch), v_floor, ~in_coast | masked, **opts,
    )  # fmt: skip
    caught_in_coast = in_coast & coast.fired[1]
    release_loss = jnp.where(released & params.clamp, stored, 0.0)
    s_left = jnp.where(in_coast, coast.s, contact.s)
    v_left = jnp.where(in_coast, coast.v, contact.v)
    reach_time = reach_time + jnp.where(in_contact, contact.duration, 0.0)
    reach_time = reach_time + jnp.where(in_coast, coast.duration, 0.0)

    # 3. The withdrawal: within reach, the volume growing, then beyond it, frozen
    left_contact = released & ~caught_in_coast
    slow_exit = left_contact & bridge & (v_left <= v_floor)
    in_growing = left_contact & bridge & ~slow_exit
    growth = Growth(
        T0=reach_time,
        tau=params.bridge_time,
        Vw=coef.Vw,
        Rb=coef.Rb,
        theta=params.theta,
        rupture=params.rupture,
    )
    L_w = jnp.where(bridge, coef.s_c, params.R)
    conditions, directions = _growing_conditions()
    growing = _run(
        _growing_field, conditions, directions, zero, jnp.where(in_growing, v_left, v_in),
        coef, L_w, v_in, (v_floor, growth, h_b), ~in_growing | masked, opts,
    )  # fmt: skip
    fraction = growth.fraction(growing.duration)
    at_growth_end = growth.coefficients(coef, fraction)
    ruptured_within = in_growing & growing.fired[0]
    caught_within = in_growing & growing.fired[1] & ~growing.fired[0]
    in_frozen = in_growing & ~growing.fired[0] & ~growing.fired[1]
    frozen = run_phase(
        WITHDRAWAL, jnp.where(in_frozen, h_b, zero), jnp.where(in_frozen, growing.v, v_in),
        at_growth_end, L_w, v_in, v_floor, ~in_frozen | masked, **opts,
    )  # fmt: skip
    caught_beyond = in_frozen & frozen.fired[1]
    caught_by_bridge = caught_within | caught_beyond | slow_exit

    # --- ledger ------------------------------------------------------------------------
    stuck = caught_in_film | caught_on_plate | caught_in_coast | caught_by_bridge
    phases = [
        (first, upper & ~masked),
        (second, lower & ~masked),
        (contact, in_contact),
        (coast, in_coast),
        (growing, in_growing),
        (frozen, in_frozen),
    ]
    losses, time, steps = booked(phases)
    losses = losses.at[0].add(release_loss)
    s_end, v_end = jnp.select(
        [caught_above, caught_below, caught_on_plate, caught_in_coast | slow_exit,
         ruptured_within | caught_within, in_frozen],
        [jnp.stack([p.s, p.v]) for p in (first, second, contact)]
        + [jnp.stack([s_left, v_left])]
        + [jnp.stack([p.s, p.v]) for p in (growing, frozen)],
        default=jnp.stack([s_left, v_left]),
    )  # fmt: skip
    # on the event surfaces, to solver accuracy: the overlap's end, or the rupture gap
    s_end = jnp.where(~stuck & ~bridge, 0.0, s_end)
    s_end = jnp.where(~stuck & bridge, at_growth_end.s_c, s_end)
    elastic_out = jnp.where(caught_on_plate, stored, 0.0)
    t_contact = jnp.where(in_contact, contact.duration, 0.0) + jnp.where(
        in_coast, coast.duration, 0.0
    )
    out = ledger(
        params, coef, v_in, v_end, s_end, stuck, elastic_out, losses, t_contact, time, steps
    )
    result = first_failure(
        inputs, *(RESULTS.where(active, p.result, RESULTS.successful) for p, active in phases)
    )
    # segments in the static model's rows (approach, contact, coast, withdrawal): the
    # trajectory sampler does not take the dynamic bridge, these only keep the shapes
    t_touch = jnp.where(upper, first.duration, 0.0) + jnp.where(lower, second.duration, 0.0)
    rows = [
        (zero, s_start, -v_in, L_upper, v_in, t_touch, upper | lower),
        (t_touch, zero, v_touch, overlap_unit, speed_touch, contact.duration, in_contact),
        (t_touch + contact.duration, jnp.minimum(contact.s, 0.0), contact.v, overlap_unit,
         speed_touch, jnp.where(in_coast, coast.duration, 0.0), in_coast),
        (time - growing.duration - frozen.duration, zero, v_left, L_w, v_in,
         growing.duration + frozen.duration, in_growing),
    ]  # fmt: skip
    keys = ("start", "s0", "v0", "L", "V", "duration", "active")
    seg = {k: jnp.stack([jnp.asarray(r[i], jnp.float64) for r in rows]) for i, k in enumerate(keys)}
    return out, seg, result
