"""A drop, bounce after bounce, and the return map E_{n+1}(E_n).

One bounce: fall from the apex to where liquid is first felt (s = h_film), impact, rise from
rupture (s = s_c) to the next apex. The bounce energy is the mechanical energy at the apex,
E = m g s_apex (potential zero at contact). A drop is a `lax.scan` of bounces with a mask
after capture; `return_map` is the same bounce from a given apex energy, so the two agree.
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
from .._model.impact import ImpactResult, impact_forward, impact_masked, impact_with_segments
from .._model.impact import result_as_dict as _impact_as_dict
from .._model.impact import result_from_dict as _impact_from_dict
from .._model.machine import may_creep
from .._model.params import Params
from .._solver.options import SolverOptions, rk_only, solver_options
from .flight import _check_method, _fall, _rise


class DropResult(eqx.Module):
    """A drop from rest at gap `H0`, `bounces` impacts at most.

    **Fields:**

    - `E`: apex energies m g s_apex, shape `(bounces + 1,)`; `E[0] = m g H0`, entries
      after a capture are 0 [J].
    - `t_apex`: times of the apexes (`t_apex[0] = 0`, the release) [s].
    - `t_impact`: times at which impact n starts (liquid first felt) [s].
    - `impacts`: the `ImpactResult` of every impact, stacked (zeros where no impact happened).
    - `happened`: impact n took place (the grain was still free before it).
    - `stuck`: impact n captured the grain (also True when an apex fell short of the film).
    - `loss_air_fall`, `loss_air_rise`: air drag work of the fall before impact n and of
      the rise after it [J].
    - `result`: a `RESULTS` item, the first failure of any impact or flight of the drop
      (`RESULTS.successful` if none).
    - `num_impacts`: how many impacts took place; `captured`: the drop ended in capture.

    After a capture, times stay at the capture.
    """

    E: Float[Array, "*batch bounces_plus_1"]
    t_apex: Float[Array, "*batch bounces_plus_1"]
    t_impact: Float[Array, "*batch bounces"]
    impacts: ImpactResult
    happened: Bool[Array, "*batch bounces"]
    stuck: Bool[Array, "*batch bounces"]
    loss_air_fall: Float[Array, "*batch bounces"]
    loss_air_rise: Float[Array, "*batch bounces"]
    result: RESULTS

    @property
    def num_impacts(self) -> Int[ArrayLike, "*batch"]:
        return array_module(self.happened).sum(self.happened, axis=-1)

    @property
    def captured(self) -> Bool[ArrayLike, "*batch"]:
        return array_module(self.stuck).any(self.stuck, axis=-1)

    @property
    def loss_per_bounce(self) -> dict[str, Float[ArrayLike, "*batch bounces"]]:
        """Energy lost from apex n to apex n + 1, by channel (the flights' air included)."""
        losses = self.impacts.losses()
        losses["air"] = losses["air"] + self.loss_air_fall + self.loss_air_rise
        return losses

    @property
    def ledger_residual(self) -> Float[ArrayLike, "*batch bounces"]:
        """(E_n - E_{n+1} - losses) / E_n for each completed bounce (0 elsewhere)."""
        lost = sum(self.loss_per_bounce.values())
        E_n, E_next = self.E[..., :-1], self.E[..., 1:]
        complete = self.happened & ~self.stuck
        xp = array_module(E_n)
        return xp.where(complete, (E_n - E_next - lost) / xp.where(E_n > 0, E_n, 1.0), 0.0)


class DropOptions(eqx.Module):
    solver: SolverOptions = eqx.field(static=True)  # the impacts' and the integrated flights'
    flight: str = eqx.field(static=True)
    segments: bool = eqx.field(static=True, default=False)  # also return impact phases
    # False: impacts without their custom JVP (forward mode only), for a caller that puts
    # one custom JVP around a whole batch of bounces (the fits: `autodiff.batch_jvp`)
    custom_jvp: bool = eqx.field(static=True, default=True)
    # False: no film is possible (`machine.may_creep`), the impacts leave out the creep
    creep: bool = eqx.field(static=True, default=True)


def _bounce(params: Params, apex, alive, v_spare, opts: DropOptions):
    """From an apex at gap `apex` (if `alive`): fall, impact, rise to the next apex.

    Where the bounce does not happen its phases are skipped; `v_spare`, a valid impact
    speed, stands in for their input speeds (a skipped integrated fall reports speed 0,
    which the impact would reject).
    """
    height = apex - params.s_start
    falls = alive & (height > 0)
    budget = dict(max_steps=opts.solver.max_steps, rtol=opts.solver.rtol, atol=opts.solver.atol)
    flight = dict(method=opts.flight, **budget)
    down = _fall(params, jnp.where(falls, height, 1.0), skip=~falls, **flight)
    v_in = jnp.where(falls, down.speed, v_spare)
    solver = dict(solver=opts.solver, creep=opts.creep)
    if opts.segments:
        hit, segments = impact_with_segments(params, v_in, masked=~falls, **solver)
    elif opts.custom_jvp:
        hit, segments = impact_masked(params, v_in, ~falls, **solver), None
    else:
        hit, segments = impact_forward(params, v_in, ~falls, **solver), None
    bounced = falls & ~hit.stuck
    up = _rise(params, jnp.where(bounced, hit.v_out, v_spare), skip=~bounced, **flight)
    next_apex = jnp.where(bounced, hit.s_end + up.height, 0.0)
    zero = jnp.zeros_like(apex)
    hit = jax.tree.map(lambda x: jnp.where(falls, x, jnp.zeros_like(x)), hit)
    flights = RESULTS.where(bounced, up.result, RESULTS.successful)
    result = first_failure(
        RESULTS.where(falls, down.result, RESULTS.successful), hit.result, flights
    )
    return dict(
        E_next=params.weight * next_apex,
        apex=next_apex,
        alive=bounced,
        impact=hit,
        happened=falls,
        stuck=alive & ~bounced,
        t_fall=jnp.where(falls, down.duration, zero),
        t_rise=jnp.where(bounced, up.duration, zero),
        loss_air_fall=jnp.where(falls, down.loss_air, zero),
        loss_air_rise=jnp.where(bounced, up.loss_air, zero),
        result=code_of(result),
        segments=segments,
    )


def check_drop_params(params: Params):
    if params.geometry != "sphere-plate":
        raise ValueError("a drop needs geometry='sphere-plate' (two grains do not bounce apart)")
    if params.buoyancy and not any(
        isinstance(x, jax.core.Tracer) for x in (params.rho, params.rho_air)
    ):
        if np.any(np.asarray(params.rho) <= np.asarray(params.rho_air)):
            raise ValueError(
                "a drop with buoyancy=True needs a sphere denser than its fluid "
                f"(rho = {np.asarray(params.rho)!r}, rho_air = {np.asarray(params.rho_air)!r}): "
                "a lighter one rises"
            )
    g = params.g
    if not isinstance(g, jax.core.Tracer) and np.any(np.asarray(g) <= 0):
        raise ValueError(f"a drop needs gravity: Params.g = {np.asarray(g)!r} must be > 0")


def _shown(arr: np.ndarray) -> str:
    """A height for a message: a number, or a list of numbers."""
    return f"{float(arr)!r}" if arr.ndim == 0 else f"{arr.tolist()!r}"


def _check_height(params: Params, H0, name="H0"):
    if isinstance(H0, jax.core.Tracer):
        return
    arr = np.asarray(H0, dtype=float)
    shown = _shown(arr)
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} = {shown} m must be finite")
    if any(isinstance(x, jax.core.Tracer) for x in (params.h_film, params.Vt, params.R)):
        return
    start = np.asarray(params.s_start)
    if np.any(arr <= start):
        where = (
            f"h_film = {float(np.max(params.h_film))!r} m"
            if params.bridge == "static"
            else f"max(h_film, h_b) = {float(np.max(start)):.4g} m"
        )
        raise ValueError(f"{name} = {shown} m must be above the film ({where})")


def _check_release(params: Params, H0):
    """A drop starts above the bridge's reach: released within it, the first apex lies where
    no bounce can rise to (a bounce's apex is above the rupture gap)."""
    s_c = params.s_c
    if isinstance(H0, jax.core.Tracer) or isinstance(s_c, jax.core.Tracer):
        return
    arr, s_c = np.asarray(H0, dtype=float), np.asarray(s_c)
    if np.any(arr <= s_c):
        raise ValueError(
            f"H0 = {_shown(arr)} m is below the rupture distance s_c = {float(np.max(s_c)):.4g} m "
            "of the liquid bridge: a drop starts above it"
        )


def check_options(params, solver, flight_method, segments=False, creep=None):
    """The options of a drop's program (`solver`: a `SolverOptions`, backend "rk"); `creep`:
    whether its impacts can creep through a film (default: as `params` allow,
    `machine.may_creep`)."""
    rk_only(solver, "a drop")
    _check_method(params, flight_method, "flight")  # an unknown or impossible flight method
    creep = may_creep(params) if creep is None else bool(creep)
    return DropOptions(solver, flight_method, segments, creep=creep)


def prepare_drop(params, H0, bounces, solver, flight, segments=False):
    """Validate a drop request; the arguments of `drop_program`."""
    if not isinstance(params, Params):
        raise TypeError(f"params must be impactsim.Params, got {type(params).__name__}")
    if not (isinstance(bounces, int | np.integer) and bounces > 0):
        raise ValueError(f"bounces must be a positive int, got {bounces!r}")
    check_drop_params(params)
    _check_height(params, H0)
    _check_release(params, H0)
    opts = check_options(params, solver, flight, segments)
    return params, jnp.asarray(H0, jnp.float64), int(bounces), opts


@eqx.filter_jit
def drop_program(
    params: Params, H0, bounces: int, opts: DropOptions
) -> DropResult | tuple[DropResult, dict]:
    bad_height = ~(jnp.isfinite(H0) & (H0 > params.s_start))
    inputs = fail_where(bad_height, RESULTS.below_film, range_result(params))
    runs = inputs == RESULTS.successful  # bad inputs: every bounce is skipped
    v_spare = jnp.sqrt(2.0 * params.g * jnp.where(runs, H0 - params.s_start, 1.0))

    def step(carry, _):
        apex, alive, t = carry
        out = _bounce(params, apex, alive, v_spare, opts)
        t_impact = t + out["t_fall"]
        t_next = t_impact + out["impact"].t_end + out["t_rise"]
        out.update(t_impact=t_impact, t_apex=t_next)
        return (out["apex"], out["alive"], t_next), out

    init = (H0, runs, jnp.zeros_like(H0))
    _, seq = jax.lax.scan(step, init, None, length=bounces)
    # the first failure in bounce order
    codes = seq["result"]
    first = jnp.argmax(codes != 0)
    result = first_failure(inputs, from_code(codes[first]))
    m_g = params.weight
    drop_result = DropResult(
        E=jnp.concatenate([jnp.reshape(m_g * H0, (1,)), seq["E_next"]]),
        t_apex=jnp.concatenate([jnp.zeros((1,)), seq["t_apex"]]),
        t_impact=seq["t_impact"],
        impacts=seq["impact"],
        happened=seq["happened"],
        stuck=seq["stuck"],
        loss_air_fall=seq["loss_air_fall"],
        loss_air_rise=seq["loss_air_rise"],
        result=result,
    )
    return (drop_result, seq["segments"]) if opts.segments else drop_result


def drop(
    params: Params,
    H0: ArrayLike,
    bounces: int,
    *,
    solver: SolverOptions | None = None,
    rtol: float | None = None,
    atol: float | None = None,
    max_steps: int | None = None,
    flight: str = "auto",
    throw: bool = True,
) -> DropResult:
    """Release the grain from rest at gap `H0` and let it bounce `bounces` times at most.

    jit-able (with `bounces` fixed), vmap-able over `params` and `H0`, and differentiable
    (forward and reverse mode) with respect to every float field and `H0`.

    **Arguments:**

    - `params`: a `Params` with geometry `"sphere-plate"` and g > 0.
    - `H0`: release gap [m], above the film.
    - `bounces`: the number of impacts to simulate (a static int; entries after a capture
      are masked).
    - `solver`, `rtol`, `atol`, `max_steps`: the impact solver's options (see `impact`;
      backend "rk"); they are also the step budget and the tolerances of integrated flights.
    - `flight`: `"auto"` (closed-form flights for Stokes drag, integrated for
      Schiller-Naumann), `"closed-form"` or `"integrated"`.
    - `throw`: raise `SimulationError` if an impact or flight failed; with `False`, or
      under a caller's `jit`/`vmap`, the failure is reported in `DropResult.result` only.

    **Returns:**

    A `DropResult`.
    """
    solver = solver_options(solver, rtol=rtol, atol=atol, max_steps=max_steps)
    request = prepare_drop(params, H0, bounces, solver, flight)
    if is_concrete(request[:2]):  # at top level: a program a later process can load
        params, H0, bounces, opts = request

        def run(params, H0):
            return _drop_as_dict(drop_program(params, H0, bounces, opts))

        out = aot.call_with_params("drop", run, params, H0, static=(bounces, opts))
        result = _drop_from_dict(out)
    else:
        result = drop_program(*request)
    if throw:
        check_result(result.result, "drop")
    return result


def _drop_as_dict(result: DropResult) -> dict:
    """A `DropResult` as a flat dict of arrays (what an exported program returns), and back."""
    out = {f"impacts.{k}": v for k, v in _impact_as_dict(result.impacts).items()}
    for f in dataclasses.fields(result):
        if f.name not in ("impacts", "result"):
            out[f.name] = getattr(result, f.name)
    out["result"] = code_of(result.result)
    return out


def _drop_from_dict(out: dict) -> DropResult:
    impacts = {k.split(".", 1)[1]: v for k, v in out.items() if k.startswith("impacts.")}
    rest = {k: v for k, v in out.items() if not k.startswith("impacts.") and k != "result"}
    return DropResult(**rest, impacts=_impact_from_dict(impacts), result=from_code(out["result"]))


_RETURN_MAP_CHUNK = 16  # concrete inputs go through in chunks of one shape: one compilation


def bounce_from_energy(params: Params, E_n, opts: DropOptions):
    """One bounce from an apex of energy `E_n` (a scalar): `(E_{n+1}, result code)`.

    The return map's model, shared by `return_map` and the fits.
    """
    apex = E_n / params.weight
    falls = apex > params.s_start
    v_spare = jnp.sqrt(2.0 * params.g * jnp.where(falls, apex - params.s_start, 1.0))
    inputs = fail_where(~(falls & jnp.isfinite(apex)), RESULTS.below_film, range_result(params))
    alive = inputs == RESULTS.successful
    out = _bounce(params, jnp.where(alive, apex, 1.0), alive, v_spare, opts)
    return out["E_next"], code_of(first_failure(inputs, from_code(out["result"])))


@eqx.filter_jit
def _return_map_jit(params: Params, E_n, opts: DropOptions):
    """E_{n+1} and result codes for a 1-D batch of apex energies (vmapped bounces)."""
    return jax.vmap(lambda e: bounce_from_energy(params, e, opts))(E_n)


def _return_map_chunked(params: Params, E_n, opts: DropOptions):
    """(E_next, codes) of the shape of E_n."""
    flat = jnp.ravel(E_n)
    shape = jnp.shape(E_n)
    if isinstance(E_n, jax.core.Tracer):  # inside the caller's jit: one vmap
        E_next, codes = _return_map_jit(params, flat, opts)
        return jnp.reshape(E_next, shape), jnp.reshape(codes, shape)
    n = flat.size
    padded = jnp.concatenate([flat, jnp.full((-n) % _RETURN_MAP_CHUNK, flat[-1])])

    def as_dict(params, E_n):
        E_next, codes = _return_map_jit(params, E_n, opts)
        return {"E_next": E_next, "codes": codes}

    def chunk(E_n):
        if not is_concrete(params):
            return _return_map_jit(params, E_n, opts)
        # at top level: a program a later process can load
        out = aot.call_with_params("return_map", as_dict, params, E_n, static=opts)
        return out["E_next"], out["codes"]

    chunks = [
        chunk(padded[i : i + _RETURN_MAP_CHUNK]) for i in range(0, padded.size, _RETURN_MAP_CHUNK)
    ]
    E_next = jnp.concatenate([c[0] for c in chunks])[:n]
    codes = jnp.concatenate([c[1] for c in chunks])[:n]
    return jnp.reshape(E_next, shape), jnp.reshape(codes, shape)


def return_map(
    params: Params,
    E_n: ArrayLike,
    *,
    solver: SolverOptions | None = None,
    rtol: float | None = None,
    atol: float | None = None,
    max_steps: int | None = None,
    flight: str = "auto",
    throw: bool = True,
) -> Float[Array, "*batch"]:
    """The next apex energy E_{n+1} from an apex of energy `E_n` (0 where captured).

    The same bounce as one step of `drop`: fall from s = E_n / (m g), impact, rise.
    Vectorised over `E_n` (any shape), jit-able and differentiable.

    **Arguments:**

    - `params`: a `Params` with geometry `"sphere-plate"` and g > 0.
    - `E_n`: apex energies [J], each above m g h_film.
    - `solver`, `rtol`, `atol`, `max_steps`, `flight`: as for `drop`.
    - `throw`: raise `SimulationError` where a bounce failed. With `False`, or under a
      caller's `jit` (where nothing can be raised), failed bounces are NaN, never a
      number that looks like an answer.
    """
    if not isinstance(params, Params):
        raise TypeError(f"params must be impactsim.Params, got {type(params).__name__}")
    check_drop_params(params)
    if not isinstance(E_n, jax.core.Tracer):
        arr = np.asarray(E_n, dtype=float)
        if not np.all(np.isfinite(arr) & (arr > 0)):
            raise ValueError(f"E_n must be finite and > 0 J, got {arr!r}")
        if not any(isinstance(x, jax.core.Tracer) for x in (params.m, params.g)):
            _check_height(params, arr / np.asarray(params.weight), "E_n / (m g)")
    solver = solver_options(solver, rtol=rtol, atol=atol, max_steps=max_steps)
    opts = check_options(params, solver, flight)
    E_next, codes = _return_map_chunked(params, jnp.asarray(E_n, jnp.float64), opts)
    if throw:
        check_result(from_code(codes), "return_map")
    return jnp.where(codes == 0, E_next, jnp.nan)
