"""One wet impact, phase by phase, with its energy ledger.

approach (film, no bridge) -> contact (Hertz + dashpot, bridge pull F0) -> coast (after the
clamp releases, still in overlap) -> withdrawal (Willett bridge + lubrication) -> rupture.
Each phase may end in capture (`stuck`); later phases are then skipped before their first
step, so a captured batch member costs no more than a bouncing one.
"""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Bool, Float, Int

from .._compile import aot
from .._core.results import (
    RESULTS,
    array_module,
    check_result,
    code_of,
    fail_where,
    first_failure,
    from_code,
    is_concrete,
    range_result,
)
from .._solver.autodiff import jacobian_jvp
from .._solver.event_integrators import DiffraxDopri8, FusedDopri8
from .._solver.options import SolverOptions, rk_only, solver_options
from . import forces
from .conditions import REST_FLOOR
from .dynamic_bridge import dynamic_impact
from .laws import Coefficients
from .machine import ledger, may_creep, run_machine
from .params import Params
from .phases import (
    APPROACH,
    COAST,
    CONTACT_CLAMPED,
    CONTACT_UNCLAMPED,
    WITHDRAWAL,
    booked,
    run_phase,
)

# The phases in the order of `impact_with_segments` (the coast is inactive without the clamp).
SEGMENT_PHASES = (APPROACH, CONTACT_CLAMPED, COAST, WITHDRAWAL)
V_FLOOR = 1e-6  # capture speed, relative to v_in
DEFAULT_SOLVER = SolverOptions()
CHANNELS = ("dry", "cap", "visc", "air")


class ImpactResult(eqx.Module):
    """The outcome of one impact, with every joule booked to its channel (its properties
    also work on a result taken to the host, `jax.tree.map(np.asarray, result)`).

    **Fields:**

    - `v_in`, `v_out`: speed where liquid is first felt (downwards) and at rupture
      (upwards; 0 when stuck) [m/s].
    - `E_in`, `E_out`: mechanical energy at the start and at rupture or capture [J].
    - `loss_dry`, `loss_cap`, `loss_visc`, `loss_air`: work dissipated by the contact
      dashpot (including elastic energy left at clamp release), against the bridge, by
      lubrication, and by air [J].
    - `t_contact`: first touch to the end of solid contact (or to capture on the plate) [s].
    - `t_end`: start of the approach to rupture or capture [s].
    - `s_end`: gap at rupture (s_c; 0 when dry) or where the grain was caught [m].
    - `stuck`: captured (by the film, on the plate or by the bridge).
    - `num_steps`: solver steps taken, all phases together.
    - `result`: a `RESULTS` item, `RESULTS.successful` unless the impact failed (then the
      other fields are meaningless); one per batch member.
    """

    v_in: Float[Array, "*batch"]
    v_out: Float[Array, "*batch"]
    E_in: Float[Array, "*batch"]
    E_out: Float[Array, "*batch"]
    loss_dry: Float[Array, "*batch"]
    loss_cap: Float[Array, "*batch"]
    loss_visc: Float[Array, "*batch"]
    loss_air: Float[Array, "*batch"]
    t_contact: Float[Array, "*batch"]
    t_end: Float[Array, "*batch"]
    s_end: Float[Array, "*batch"]
    stuck: Bool[Array, "*batch"]
    num_steps: Int[Array, "*batch"]
    result: RESULTS

    @property
    def loss_total(self) -> Float[ArrayLike, "*batch"]:
        return self.loss_dry + self.loss_cap + self.loss_visc + self.loss_air

    @property
    def ledger_residual(self) -> Float[ArrayLike, "*batch"]:
        """(E_in - E_out - sum of losses) / E_in: zero up to solver tolerance."""
        xp = array_module(self.E_in)
        E_in = xp.where(self.E_in > 0, self.E_in, 1.0)  # 0 for masked drop entries
        return (self.E_in - self.E_out - self.loss_total) / E_in

    @property
    def eps_eff(self) -> Float[ArrayLike, "*batch"]:
        """Effective restitution v_out / v_in."""
        xp = array_module(self.v_in)
        return self.v_out / xp.where(self.v_in > 0, self.v_in, 1.0)

    def losses(self) -> dict[str, Float[ArrayLike, "*batch"]]:
        return {name: getattr(self, f"loss_{name}") for name in CHANNELS}


def _impact_floats(
    params: Params, v_in, solver: SolverOptions, segments=False, masked=False, creep=True
):
    """The impact as a dict of float scalars (the differentiable core).

    `masked`: skip every phase before its first step (a batch member that is not used; the
    result is then meaningless but finite and cheap). With `segments`, also the start
    (time, s, v), units and duration of every phase, in the order of `SEGMENT_PHASES` (what
    `trajectory` needs to sample positions inside it). `creep`: as for `run_machine`.
    """
    v_in = jnp.asarray(v_in, jnp.float64)
    inputs = _input_result(params, v_in)
    masked = jnp.asarray(masked, bool) | (inputs != RESULTS.successful)  # bad inputs: run nothing
    if params.bridge == "dynamic":
        out, seg, result = dynamic_impact(params, v_in, masked, inputs, solver, V_FLOOR)
    elif solver.backend == "rk":
        options = dict(
            rtol=solver.rtol,
            atol=solver.atol,
            max_steps=solver.max_steps,
            v_floor_ratio=V_FLOOR,
            creep=creep,
        )
        out, seg, result = run_machine(params, v_in, masked, inputs, **options)
    else:
        out, seg, result = _phase_by_phase(params, v_in, masked, inputs, solver)
    finite = jnp.all(jnp.stack([jnp.isfinite(x) for x in out.values()]))
    result = fail_where(~finite & ~masked, RESULTS.nonfinite, result)
    out["result"] = code_of(result).astype(jnp.float64)  # a float output, like `stuck`
    return (out, seg) if segments else out


def _phase_by_phase(params: Params, v_in, masked, inputs, solver: SolverOptions):
    """The impact phase after phase, each in its own integration (`run_phase`): the same
    model as the machine (`machine.run_machine`), for the second integrator (diffrax) and
    as the reference the machine is tested against."""
    coef = Coefficients.from_params(params)
    v_floor = V_FLOOR * v_in
    bridge = params.Vt > 0
    integrator = {"rk-phases": FusedDopri8(), "diffrax": DiffraxDopri8()}[solver.backend]
    opts = dict(
        rtol=solver.rtol, atol=solver.atol, max_steps=solver.max_steps, integrator=integrator
    )
    false = jnp.zeros((), bool)

    # 1. Approach through the film (skipped when there is none: the impact starts at s = 0).
    has_film = params.h_film > 0
    film = jnp.where(has_film, params.h_film, params.R)
    skip = ~has_film | masked
    approach = run_phase(APPROACH, film, -v_in, coef, film, v_in, v_floor, skip, **opts)
    caught_in_film = has_film & approach.fired[1]
    v_touch = jnp.where(has_film & ~caught_in_film, approach.v, -v_in)

    # 2. Solid contact, in units of the Hertz overlap scale X = (ms v^2 / k)^(2/5).
    speed_touch = jnp.abs(v_touch)
    overlap_unit = (coef.ms * speed_touch**2 / coef.k) ** 0.4
    contact_phase = CONTACT_CLAMPED if params.clamp else CONTACT_UNCLAMPED
    in_contact = ~caught_in_film
    contact = run_phase(
        contact_phase,
        jnp.zeros_like(v_in),
        v_touch,
        coef,
        overlap_unit,
        speed_touch,
        REST_FLOOR * speed_touch,  # the contact's only floor is `conditions.at_rest`'s
        caught_in_film | masked,
        **opts,
    )
    caught_on_plate = in_contact & (contact.fired[1] | contact.fired[2])  # turned or at rest
    xi_end = jnp.maximum(-contact.s, 0.0)
    stored = forces.hertz_energy(xi_end, coef.k)

    # 3. Coast out of the overlap once the clamp has let go (clamped law only). The elastic
    #    energy still stored at release cannot push the grain any more: it is dissipated.
    released = in_contact & ~caught_on_plate
    coast_L = jnp.where(xi_end > 0, xi_end, overlap_unit)
    coast_V = jnp.where(contact.v > 0, contact.v, speed_touch)
    if params.clamp:
        in_coast = released & (xi_end > 0)
        coast = run_phase(
            COAST,
            jnp.minimum(contact.s, 0.0),
            contact.v,
            coef,
            coast_L,
            coast_V,
            v_floor,
            ~in_coast | masked,
            **opts,
        )
        caught_in_coast = in_coast & coast.fired[1]
        release_loss = jnp.where(released, stored, 0.0)
        s_left, v_left = (
            jnp.where(in_coast, coast.s, contact.s),
            jnp.where(in_coast, coast.v, contact.v),
        )
    else:
        in_coast, caught_in_coast, release_loss = false, false, 0.0
        coast = None
        s_left, v_left = contact.s, contact.v

    # 4. Withdrawal through the bridge to rupture (dry contacts end on leaving contact).
    left_contact = released & ~caught_in_coast
    in_withdrawal = left_contact & bridge
    slow_exit = in_withdrawal & (v_left <= v_floor)  # nothing left to climb with
    in_withdrawal = in_withdrawal & ~slow_exit
    withdrawal_L = jnp.where(bridge, coef.s_c, params.R)
    withdrawal = run_phase(
        WITHDRAWAL,
        jnp.zeros_like(v_in),
        jnp.where(in_withdrawal, v_left, v_in),
        coef,
        withdrawal_L,
        v_in,
        v_floor,
        ~in_withdrawal | masked,
        **opts,
    )
    caught_by_bridge = (in_withdrawal & withdrawal.fired[1]) | slow_exit

    # --- ledger ------------------------------------------------------------------------
    stuck = caught_in_film | caught_on_plate | caught_in_coast | caught_by_bridge
    phases = [(approach, has_film), (contact, in_contact), (withdrawal, in_withdrawal)]
    if coast is not None:
        phases.append((coast, in_coast))
    losses, time, steps = booked(phases)
    losses = losses.at[0].add(release_loss)

    s_end = jnp.select(
        [caught_in_film, caught_on_plate, caught_in_coast | slow_exit, in_withdrawal],
        [approach.s, contact.s, s_left, withdrawal.s],
        default=s_left,
    )
    v_end = jnp.select(
        [caught_in_film, caught_on_plate, caught_in_coast | slow_exit, in_withdrawal],
        [approach.v, contact.v, v_left, withdrawal.v],
        default=v_left,
    )
    # Leaving contact: the gap is 0 (or the event surface to solver accuracy).
    s_end = jnp.where(~stuck & ~bridge, 0.0, s_end)
    s_end = jnp.where(~stuck & bridge, coef.s_c, s_end)
    elastic_out = jnp.where(caught_on_plate, stored, 0.0)
    t_contact = jnp.where(in_contact, contact.duration, 0.0)
    if coast is not None:
        t_contact = t_contact + jnp.where(in_coast, coast.duration, 0.0)
    out = ledger(
        params, coef, v_in, v_end, s_end, stuck, elastic_out, losses, t_contact, time, steps
    )
    # Every phase that ran must have ended on an event, not on a step or time budget.
    result = first_failure(
        inputs, *(RESULTS.where(active, p.result, RESULTS.successful) for p, active in phases)
    )
    t_touch = jnp.where(has_film, approach.duration, 0.0)
    t_release = t_touch + contact.duration
    coast_time = jnp.where(in_coast, coast.duration, 0.0) if coast is not None else 0.0
    zero = jnp.zeros_like(v_in)
    rows = [  # (start, s0, v0, L, V, duration, active)
        (zero, film, -v_in, film, v_in, approach.duration, has_film),
        (t_touch, zero, v_touch, overlap_unit, speed_touch, contact.duration, in_contact),
        (t_release, jnp.minimum(contact.s, 0.0), contact.v, coast_L, coast_V, coast_time, in_coast),
        (
            t_release + coast_time,
            zero,
            v_left,
            withdrawal_L,
            v_in,
            withdrawal.duration,
            in_withdrawal,
        ),
    ]
    keys = ("start", "s0", "v0", "L", "V", "duration", "active")
    seg = {k: jnp.stack([jnp.asarray(r[i], jnp.float64) for r in rows]) for i, k in enumerate(keys)}
    return out, seg, result


def _result(v_in, out: dict) -> ImpactResult:
    out = dict(out)
    return ImpactResult(
        v_in=v_in,
        stuck=out.pop("stuck") > 0.5,
        num_steps=jnp.round(out.pop("num_steps")).astype(jnp.int32),
        result=from_code(jnp.round(out.pop("result"))),
        **out,
    )


def result_as_dict(hit: ImpactResult) -> dict:
    """The fields of an `ImpactResult` as arrays (`result` as its code), and back."""
    out = {f.name: getattr(hit, f.name) for f in dataclasses.fields(hit)}
    out["result"] = code_of(hit.result)
    return out


def result_from_dict(out: dict) -> ImpactResult:
    return ImpactResult(**{**out, "result": from_code(out["result"])})


def _input_result(params: Params, v_in) -> RESULTS:
    """What is wrong with the inputs, checked inside the program (for traced inputs)."""
    bad_speed = ~(jnp.isfinite(v_in) & (v_in > 0))
    return fail_where(bad_speed, RESULTS.invalid_speed, range_result(params))


def impact_with_segments(
    params: Params, v_in, *, solver=DEFAULT_SOLVER, masked=False, creep=True
) -> tuple[ImpactResult, dict]:
    """An impact and its phases as segments (arrays over `SEGMENT_PHASES`): start time,
    initial gap and speed, length and speed units, duration, and whether the phase ran.

    For sampling positions inside an impact (`trajectory`): traceable, but without the
    custom JVP of `impact`, so use `impact` for derivatives.
    """
    v_in = jnp.asarray(v_in, jnp.float64)
    out, seg = _impact_floats(
        params, v_in, rk_only(solver, "impact_with_segments"), True, masked, creep
    )
    return _result(v_in, out), seg


@eqx.filter_jit
def _impact_jit(
    params: Params,
    v_in,
    solver: SolverOptions,
    masked=False,
    creep: bool = True,
):
    dynamic, static = eqx.partition(params, eqx.is_array)

    def floats(x):
        # `masked` is an input, not a closure: a custom JVP must not close over tracers
        dynamic, v, masked = x
        p = eqx.combine(dynamic, static)
        return _impact_floats(p, v, solver, masked=masked > 0.5, creep=creep)

    masked = jnp.asarray(masked, jnp.float64)
    return _result(v_in, jacobian_jvp(floats)((dynamic, v_in, masked)))


def impact_masked(params: Params, v_in, masked, *, solver, creep=True) -> ImpactResult:
    """`impact` for a batch or scan member that may be unused (`masked`): its phases are
    all skipped, so it costs nothing and cannot fail. For `drop` and `return_map`.
    `creep`: as for `machine.run_machine`."""
    return _impact_jit(params, v_in, rk_only(solver, "a drop"), masked, creep)


def impact_forward(params: Params, v_in, masked, *, solver, creep=True) -> ImpactResult:
    """`impact_masked` without the custom JVP: derivatives in forward mode only, through
    the solver's loop itself. For a caller that puts one custom JVP around a whole batch
    (the fits, `autodiff.batch_jvp`): JAX then batches the derivative program once, over
    the tangents, where a custom JVP inside the batch is batched over the tangents and
    again over the batch (the fit's Jacobian traced in 7.0 s, now 5.4 s:
    `benchmarks/README.md`)."""
    out = _impact_floats(params, v_in, rk_only(solver, "a fit"), masked=masked, creep=creep)
    return _result(v_in, out)


def impact(
    params: Params,
    v_in: ArrayLike,
    *,
    solver: SolverOptions | None = None,
    rtol: float | None = None,
    atol: float | None = None,
    max_steps: int | None = None,
    backend: str | None = None,
    throw: bool = True,
) -> ImpactResult:
    """Simulate one impact of speed `v_in` onto the wetted plate (or a second grain).

    The impact starts where liquid is first felt (s = h_film, or s = 0 without a film)
    moving down at `v_in`, and ends at bridge rupture (s = s_c) or in capture.
    jit-able, vmap-able over `params` and `v_in`, and differentiable (forward and reverse
    mode) with respect to every float field of `params` and `v_in`.

    **Arguments:**

    - `params`: a `Params`.
    - `v_in`: impact speed [m/s], > 0 (downwards).
    - `solver`: a `SolverOptions` (tolerances, step budget per phase, integrator); its
      defaults give ~1e-9 relative accuracy. Under `vmap` a batch runs as long as its
      slowest member needs.
    - `rtol`, `atol`, `max_steps`, `backend`: the fields of `solver`, given one by one
      (each replaces that field of `solver`, or of `SolverOptions()`).
    - `throw`: raise `SimulationError` if the impact failed (a step budget spent, a
      non-finite result). With `False`, or under a caller's `jit`/`vmap` (where nothing
      can be raised), the failure is reported in `ImpactResult.result` only.

    **Returns:**

    An `ImpactResult`.
    """
    if not isinstance(params, Params):
        raise TypeError(f"params must be impactsim.Params, got {type(params).__name__}")
    if not isinstance(v_in, jax.core.Tracer):
        arr = np.asarray(v_in, dtype=float)
        if arr.ndim:
            raise ValueError("v_in must be a scalar; use jax.vmap(impact, ...) for a batch")
        if not np.all(np.isfinite(arr) & (arr > 0)):
            raise ValueError(
                f"v_in = {float(arr)!r} m/s: the impact speed must be finite and > 0 (downwards)"
            )
    solver = solver_options(solver, rtol=rtol, atol=atol, max_steps=max_steps, backend=backend)
    v_in = jnp.asarray(v_in, jnp.float64)
    # static, as `_impact_jit` takes them after (params, v_in): nothing masked, and the
    # creep's integrator only where a film is possible (`machine.may_creep`)
    masked, creep = False, may_creep(params)
    options = (solver, masked, creep)
    if is_concrete((params, v_in)):  # at top level: a program a later process can load
        out = aot.call_with_params(
            "impact", lambda p, v: result_as_dict(_impact_jit(p, v, *options)), params, v_in,
            static=options,
        )  # fmt: skip
        result = result_from_dict(out)
    else:
        result = _impact_jit(params, v_in, *options)
    if throw:
        check_result(result.result, "impact")
    return result
