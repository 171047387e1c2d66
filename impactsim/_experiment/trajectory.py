"""A drop seen by a camera: the gap s(t) at the frames, impacts included (Fig. 2 of the paper).

Host-level code around the jitted `drop`: the drop gives the time and start state of every
flight and impact phase; each frame is then evaluated in the segment it falls in, by the
Stokes closed form (flights) or by integrating that segment's own force law from its start
(impact phases, Schiller-Naumann flights) with `diffrax` and `SaveAt(ts=frames)`.
"""

from __future__ import annotations

import contextlib
import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int

from .._compile import aot
from .._core.results import SimulationError, check_result
from .._model.clocks import Scales
from .._model.impact import SEGMENT_PHASES
from .._model.laws import Coefficients, flight_law
from .._model.params import Params
from .._model.phases import scaled_field
from .._solver.options import SolverOptions, solver_options
from .drop import DropResult, _drop_as_dict, _drop_from_dict, drop_program, prepare_drop
from .flight import _check_method, fall, stokes_path

# Segment kinds, as stored per frame in `Trajectory.segment`.
SEGMENTS = ("rest", "flight", "approach", "contact", "coast", "withdrawal", "captured")


class Trajectory(eqx.Module):
    """Camera frames of a drop.

    **Fields:**

    - `t`: frame times [s] (release at t = 0).
    - `s`, `v`: the gap [m] and its rate [m/s] at each frame (no noise).
    - `E`: mechanical energy 1/2 m v^2 + m g s at each frame [J].
    - `segment`: index into `SEGMENTS` of the part of the drop each frame falls in.
    - `drop`: the `DropResult` the frames were taken from.
    - `fps`: frame rate [1/s].
    """

    t: Float[Array, " frames"]
    s: Float[Array, " frames"]
    v: Float[Array, " frames"]
    E: Float[Array, " frames"]
    segment: Int[Array, " frames"]
    drop: DropResult
    fps: float = eqx.field(static=True)


# Every law a frame can fall in; one compiled sampler serves them all (`lax.switch`).
_LAWS = tuple(phase.law for phase in SEGMENT_PHASES) + (flight_law,)
_CHUNK = 64  # frames per sampler call (a fixed shape: one compilation)


@eqx.filter_jit
def _integrate_law(law_index, coef: Coefficients, s0, v0, L, V, ts, rtol, atol):
    """(s, v) of law `_LAWS[law_index]` at times `ts` >= 0 (sorted) from (s0, v0), at the
    drop's tolerances (Python floats: static)."""
    import diffrax  # at trace time only (importing it costs a new process ~0.6 s)

    scales = Scales.of(L, V, coef.ms)
    fields = [scaled_field(law) for law in _LAWS]
    scaled_ts = ts / (L / V)
    y0 = jnp.stack([s0 / L, v0 / V, 0.0, 0.0, 0.0, 0.0])

    def rhs(t, y, args):
        return jax.lax.switch(law_index, fields, y, args)

    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(rhs),
        diffrax.Dopri8(),
        t0=0.0,
        t1=scaled_ts[-1],
        dt0=None,
        y0=y0,
        args=(coef, scales, 0.0),
        saveat=diffrax.SaveAt(ts=scaled_ts),
        stepsize_controller=diffrax.PIDController(rtol=rtol, atol=atol),
        max_steps=1_000_000,
        throw=False,  # no host callback in the program (so it can be exported): NaN instead
    )
    failed = sol.result != diffrax.RESULTS.successful
    return tuple(jnp.where(failed, jnp.nan, sol.ys[:, i] * unit) for i, unit in enumerate((L, V)))


@contextlib.contextmanager
def _checks_as_nan():
    """diffrax checks its inputs with equinox's `error_if`, a host callback that `jax.export`
    cannot serialize: while the sampler is traced, a failed check gives NaN instead (which
    `_sample` refuses), so the program can be kept for the next process."""
    import equinox._errors as errors  # the switch EQX_ON_ERROR sets at import

    before = getattr(errors, "EQX_ON_ERROR", None)
    if before is None:  # another equinox: trace with its callbacks (not exported)
        yield
        return
    errors.EQX_ON_ERROR = "nan"
    try:
        yield
    finally:
        errors.EQX_ON_ERROR = before


def _sampled(inputs, tolerances):
    s, v = _integrate_law(*inputs, *tolerances)
    return {"s": s, "v": v}


def _sample(law, coef, s0, v0, L, V, dt, solver: SolverOptions):
    """Evaluate a segment of force law `law` at the offsets `dt` (numpy, sorted, >= 0).

    Each chunk restarts from the segment's start, so chunks are independent solves of the
    same ODE (the sampler's accuracy does not depend on the chunking).
    """
    index = jnp.asarray(_LAWS.index(law))  # traced: one compilation for every law
    s_out, v_out = np.empty(len(dt)), np.empty(len(dt))
    for lo in range(0, len(dt), _CHUNK):
        part = dt[lo : lo + _CHUNK]
        padded = np.full(_CHUNK, part[-1])
        padded[: len(part)] = part
        inputs = (index, coef, *(np.float64(x) for x in (s0, v0, L, V)), padded)
        tolerances = (solver.rtol, solver.atol)
        with _checks_as_nan():
            out = aot.call(
                "trajectory.sample",
                functools.partial(_sampled, tolerances=tolerances),
                inputs,
                tolerances,
            )
        s, v = out["s"], out["v"]
        if not (np.all(np.isfinite(s)) and np.all(np.isfinite(v))):
            raise SimulationError(f"trajectory: sampling a {law.__name__} segment failed")
        s_out[lo : lo + len(part)] = np.asarray(s)[: len(part)]
        v_out[lo : lo + len(part)] = np.asarray(v)[: len(part)]
    return s_out, v_out


def trajectory(
    params: Params,
    H0: float,
    bounces: int,
    fps: float = 491.3,
    t0: float = 0.0,
    *,
    flight: str = "auto",
    solver: SolverOptions | None = None,
) -> Trajectory:
    """The gap s(t) of a drop sampled like a camera, frames at t0 + k / fps.

    The grain is released from rest at gap `H0` at t = 0 (frames before that show it held
    at rest). The record ends at the capture, or, when the grain is still free after
    `bounces` impacts, where its next impact would start (s = h_film), so every flight is
    complete; at an apex that falls short of the film it ends at that apex.

    **Arguments:**

    - `params`: a `Params` (sphere on a plate, g > 0).
    - `H0`: release gap [m]; `bounces`: impacts to simulate (as for `drop`).
    - `fps`: frame rate [1/s]; `t0`: time of the first frame [s].
    - `flight`, `solver`: as for `drop`.

    **Returns:**

    A `Trajectory`.
    """
    if not (np.isfinite(fps) and fps > 0):
        raise ValueError(f"fps = {fps!r} must be finite and > 0")
    if not np.isfinite(t0):
        raise ValueError(f"t0 = {t0!r} must be finite")
    if getattr(params, "bridge", "static") == "dynamic":
        raise ValueError(
            "trajectory samples the static bridge's phases; bridge='dynamic' is not sampled "
            "yet (its drop, return map and fits are: impactsim.drop, return_map)"
        )
    request = prepare_drop(params, H0, bounces, solver_options(solver), flight, segments=True)
    params, H0, bounces, opts = request

    def run(params, H0):  # the drop and its segments, as one program a later process loads
        result, seg = drop_program(params, H0, bounces, opts)
        return _drop_as_dict(result) | {f"segment.{k}": x for k, x in seg.items()}

    out = aot.call_with_params("trajectory.drop", run, params, H0, static=(bounces, opts))
    seg = {k.split(".", 1)[1]: x for k, x in out.items() if k.startswith("segment.")}
    result = _drop_from_dict({k: x for k, x in out.items() if not k.startswith("segment.")})
    check_result(result.result, "trajectory")
    method = _check_method(params, flight)
    # energies: the (buoyant) weight times the gap, and the inertia's kinetic energy
    weight, inertia = float(params.weight), float(params.inertia)
    coef_flight = Coefficients.for_flight(params)
    coef_impact = Coefficients.from_params(params)

    happened = np.asarray(result.happened)
    stuck = np.asarray(result.stuck)
    E = np.asarray(result.E)
    t_apex, t_impact = np.asarray(result.t_apex), np.asarray(result.t_impact)
    impacts = result.impacts
    n_imp = int(happened.sum())
    seg = {k: np.asarray(x) for k, x in seg.items()}

    # (kind, t_start, t_end, evaluate(dt) -> (s, v))
    pieces = []

    def flight_piece(start, end, s0, v0):
        def evaluate(dt):
            if method == "closed-form":
                return stokes_path(params, s0, v0, np.asarray(dt), xp=np)
            L = max(abs(s0), 1e-6)
            return _sample(flight_law, coef_flight, s0, v0, L, 1.0, dt, request[3].solver)

        pieces.append((SEGMENTS.index("flight"), start, end, evaluate))

    t_stop = 0.0
    for n in range(n_imp):
        apex = E[n] / weight
        flight_piece(t_apex[n], t_impact[n], apex, 0.0)
        for i, phase in enumerate(SEGMENT_PHASES):
            if not bool(seg["active"][n, i]):
                continue
            start = t_impact[n] + float(seg["start"][n, i])
            args = tuple(float(seg[k][n, i]) for k in ("s0", "v0", "L", "V"))

            def evaluate(dt, law=phase.law, args=args):
                return _sample(law, coef_impact, *args, dt, request[3].solver)

            code = SEGMENTS.index(phase.name)
            pieces.append((code, start, start + float(seg["duration"][n, i]), evaluate))
        t_stop = t_impact[n] + float(impacts.t_end[n])
        if stuck[n]:
            break
        s_rupture, v_out = float(impacts.s_end[n]), float(impacts.v_out[n])
        flight_piece(t_stop, t_apex[n + 1], s_rupture, v_out)
        t_stop = t_apex[n + 1]
    free_at_end = n_imp == 0 or not stuck[n_imp - 1]
    if free_at_end:
        apex = E[n_imp] / weight
        height = apex - float(params.h_film)
        if height > 0:
            t_fall = float(fall(params, jnp.asarray(height), method=flight).duration)
            flight_piece(t_stop, t_stop + t_fall, apex, 0.0)
            t_stop += t_fall

    frames = t0 + np.arange(int(np.floor((t_stop - t0) * fps)) + 1) / fps
    # a free grain's record stops short of the next touch; a caught one's at the capture
    frames = frames[(frames < t_stop) if free_at_end else (frames <= t_stop)]
    s = np.full(frames.shape, float(H0))
    v = np.zeros(frames.shape)
    kind = np.zeros(frames.shape, dtype=np.int32)
    for code, start, end, evaluate in pieces:
        inside = (frames >= start) & (frames < end) & (kind == 0)
        if not inside.any():
            continue
        s[inside], v[inside] = evaluate(frames[inside] - start)
        kind[inside] = code
    last = (frames >= t_stop) & (kind == 0)  # the instant of capture itself
    if last.any():
        s[last], v[last] = float(impacts.s_end[n_imp - 1]), 0.0
        kind[last] = SEGMENTS.index("captured")
    energy = 0.5 * inertia * v**2 + weight * s
    return Trajectory(
        t=jnp.asarray(frames),
        s=jnp.asarray(s),
        v=jnp.asarray(v),
        E=jnp.asarray(energy),
        segment=jnp.asarray(kind),
        drop=result,
        fps=float(fps),
    )
