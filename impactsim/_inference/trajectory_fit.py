"""Fitting a tracked record s(t) directly with the multi-bounce simulator.

The return-map route (`apex_energies`, then `fit_return_map`) condenses each flight into one
apex energy. `fit_trajectory` instead fits every tracked frame of the free flights with the
simulated drop: the drop (`drop`, differentiable) gives each flight's start, and the frame is
evaluated there by the Stokes closed form, or, for another drag law, by integrating that law
from the flight's start to the frame. The release height H0 and the release time t0
are fitted along with the physics (nuisance parameters). Frames near the plate (at or
below max(s_c, h_film) plus 3 noise sigma, where the impact and the bridge act) are left
out (by default below twice the starting s_c plus 3 sigma).

Results are `FitResult`s (report, stderr, correlations, profiles), with `H0` and `t0` among
the names.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int

from .._core.results import RESULTS
from .._experiment.drop import DropOptions, check_drop_params, check_options, drop_program
from .._experiment.flight import integrated_path, stokes_path
from .._experiment.tracking import check_record, fit_flights, noise_estimate
from .._model.machine import may_creep
from .._model.params import FIELD_RANGES, Params
from .._solver.options import SolverOptions, solver_options
from .coordinates import FIELDS, _natural, _upper, field_values, free_fields, pick, priors_on
from .fit_problem import AbstractOneSetProblem
from .fit_result import FitResult, _finish
from .fitting import DEFAULT_FREE
from .least_squares import _solve, residual_noise
from .problem import driven_fields

FRAME_BUCKET = 64  # fitted frames are padded to a multiple of this (one compilation)
NUISANCE = ("H0", "t0")


class Track(eqx.Module):
    """The tracked frames a trajectory fit uses: times [s], gaps [m], their noise [m]."""

    t: Float[Array, " frames"]
    s: Float[Array, " frames"]
    sigma: float

    def __len__(self) -> int:
        return int(jnp.shape(self.t)[0])


class _TrackArrays(eqx.Module):
    t: Float[Array, " frames"]
    s: Float[Array, " frames"]
    weight: Float[Array, " frames"]  # 1 / sigma; 0 on padding
    base: Float[Array, " fields"]
    entry_of: Int[Array, " fields"]  # free entry of each field (-1: fixed)
    nuisance_base: Float[Array, " 2"]  # H0, t0 where fixed
    nuisance_entry: Int[Array, " 2"]
    upper: Float[Array, " entries"]
    prior_mean: Float[Array, " entries"]
    prior_inv_sd: Float[Array, " entries"]


def _flight_frames(params: Params, result, H0, tau, opts: DropOptions):
    """The gap at times `tau` after the release, in the drop's flights.

    A frame before the release shows the grain held at H0; one inside an impact (left out
    of the fit) gets h_film. The flights are those of the drop (`opts.flight`): the Stokes
    closed form, or the drag law integrated from the flight's start to each frame at the
    solver's tolerances.
    """
    m_g = params.weight
    rupture = result.t_impact + result.impacts.t_end
    starts = jnp.stack([result.t_apex[:-1], result.t_impact, rupture], axis=1).reshape(-1)
    j = jnp.searchsorted(starts, tau, side="right") - 1
    bounce = jnp.clip(j // 3, 0, result.t_impact.shape[0] - 1)
    part = j % 3
    apex = result.E[bounce] / m_g
    # falling from the apex (part 0) or rising from the rupture (part 2): one flight each
    rises = part == 2
    s0 = jnp.where(rises, result.impacts.s_end[bounce], apex)
    v0 = jnp.where(rises, result.impacts.v_out[bounce], 0.0)
    since = jnp.maximum(tau - jnp.where(rises, rupture[bounce], result.t_apex[bounce]), 0.0)
    # the drop's flights (`opts.flight`, checked by `check_options`): closed form or not
    closed_form = opts.flight == "closed-form" or (
        opts.flight == "auto" and params.drag == "stokes"
    )
    if closed_form:
        flown, _ = stokes_path(params, s0, v0, since)
        ok = True
    else:
        solver = dict(rtol=opts.solver.rtol, atol=opts.solver.atol, max_steps=opts.solver.max_steps)
        flown, _, ok = jax.vmap(lambda *x: integrated_path(params, *x, **solver))(s0, v0, since)
        ok = jnp.all(ok | (part == 1) | (j < 0))
    s = jnp.where(part == 1, params.h_film, flown)
    return jnp.where(j < 0, H0, s), ok


def _track_residuals(z, args):
    arrays, statics, opts, bounces, driven = args
    natural = _natural(z, arrays.upper)
    params = Params(**field_values(natural, arrays.entry_of, arrays.base, driven), **statics)
    H0 = pick(arrays.nuisance_entry[0], natural, arrays.nuisance_base[0])
    t0 = pick(arrays.nuisance_entry[1], natural, arrays.nuisance_base[1])
    result = drop_program(params, H0, bounces, opts)
    model, flown = _flight_frames(params, result, H0, arrays.t - t0, opts)
    # a failed simulation at this trial point: NaN residuals, so the step is rejected
    model = jnp.where((result.result == RESULTS.successful) & flown, model, jnp.nan)
    prior = (natural - arrays.prior_mean) * arrays.prior_inv_sd
    return jnp.concatenate([arrays.weight * (model - arrays.s), prior])


@dataclasses.dataclass(eq=False)  # hashable by identity: a FitResult holds it as static
class _TrackProblem(AbstractOneSetProblem):
    """A trajectory fit in host terms (the interface `FitResult` and `_finish` use)."""

    track: Track
    params: dict[str, Params]
    names: tuple[str, ...]
    priors: dict
    opts: DropOptions
    bounces: int
    tol: float
    max_steps: int
    absolute_sigma: bool = True
    no_gradient_message = (
        "the model does not respond to the free parameters at the point reached (it may "
        "capture the grain before the record's flights): start nearer the data"
    )

    set_name = "trajectory"

    @property
    def data(self) -> dict:
        return {"trajectory": self.track}

    @property
    def entry_field(self) -> tuple[str, ...]:
        return self.names

    def num_points(self) -> int:
        return len(self.track)

    def padded_points(self) -> int:
        return -(-self.num_points() // FRAME_BUCKET) * FRAME_BUCKET

    def arrays(self, held: Mapping[str, float] | None = None):
        held = dict(held or {})
        n, n_pad = self.num_points(), self.padded_points()
        k_pad = self.padded_entries()
        t = np.full(n_pad, float(self.track.t[0]))
        s = np.zeros(n_pad)
        weight = np.zeros(n_pad)
        t[:n], s[:n] = np.asarray(self.track.t), np.asarray(self.track.s)
        weight[:n] = 1.0 / self.track.sigma
        p = self.params["trajectory"]
        base = np.array([float(getattr(p, f)) for f in FIELDS])
        entry_of = np.full(len(FIELDS), -1, np.int64)
        nuisance_base = np.array([self.H0, self.t0])
        nuisance_entry = np.full(2, -1, np.int64)
        free = np.zeros(k_pad, bool)
        upper = np.full(k_pad, np.inf)
        prior_mean, prior_inv_sd = np.zeros(k_pad), np.zeros(k_pad)
        for e, name in enumerate(self.names):
            upper[e] = _upper(name)
            if name in held:
                value = held[name]
                if name in NUISANCE:
                    nuisance_base[NUISANCE.index(name)] = value
                else:
                    base[FIELDS.index(name)] = value
                continue
            free[e] = True
            if name in NUISANCE:
                nuisance_entry[NUISANCE.index(name)] = e
            else:
                entry_of[FIELDS.index(name)] = e
            if name in self.priors:
                prior_mean[e] = self.priors[name].mean
                prior_inv_sd[e] = 1.0 / self.priors[name].sd
        arrays = _TrackArrays(
            *(jnp.asarray(a) for a in (t, s, weight, base, entry_of)),
            *(jnp.asarray(a) for a in (nuisance_base, nuisance_entry, upper)),
            jnp.asarray(prior_mean),
            jnp.asarray(prior_inv_sd),
        )
        return arrays, free

    # fixed nuisance values (set by fit_trajectory)
    H0: float = 0.0
    t0: float = 0.0

    def solve(self, z0, held=None):
        arrays, _ = self.arrays(held)
        args = (arrays, self.statics, self.opts, self.bounces, driven_fields(self.entry_field))
        floor = residual_noise(self.opts.solver.rtol, arrays.s, arrays.weight)
        tol = jnp.asarray(max(self.tol, floor), jnp.float64)
        return _solve(_track_residuals, jnp.asarray(z0), args, tol, self.max_steps)

    def model_values(self, data_residuals):
        return data_residuals * self.track.sigma + np.asarray(self.track.s)

    def fitted(self, best, model):
        changes = {n: float(v) for n, v in zip(self.names, best) if n in FIELD_RANGES}
        fitted = {"trajectory": self.params["trajectory"].replace(**changes)}
        return fitted, {"trajectory": jnp.asarray(model)}


def fit_trajectory(
    t,
    s,
    params: Params | None = None,
    free: Sequence[str] = DEFAULT_FREE,
    *,
    sigma: float | None = None,
    bounces: int = 12,
    H0: float | None = None,
    t0: float | None = None,
    fit_release: bool = True,
    cut: float | None = None,
    priors: Mapping | None = None,
    start: Mapping[str, float] | None = None,
    profiles: Sequence[str] = (),
    tol: float = 1e-8,
    fit_steps: int = 200,
    solver: SolverOptions | None = None,
) -> FitResult:
    """Fit `Params` fields to a tracked drop s(t), frame by frame, with the drop simulator.

    **Arguments:**

    - `t`, `s`: frame times [s] and tracked gaps above the plate [m] of one drop (1-D,
      finite, t increasing).
    - `params`: starting and fixed values (default `Params()`).
    - `free`: the fields to fit.
    - `sigma`: the tracking noise [m]; default the robust estimate `noise_estimate`.
    - `bounces`: impacts simulated (static; enough to cover the record).
    - `H0`, `t0`: release gap [m] and time [s]; default from the first flight
      (`fit_flights`). With `fit_release` they are fitted too (names `"H0"`, `"t0"`).
    - `cut`: frames at or below this gap [m] are left out (the impact and the bridge
      act there); default 2 s_c of `params` (or h_film) plus 3 sigma, so that the fit may
      grow the bridge without its range reaching fitted frames.
    - `priors`, `start`, `profiles`, `tol`, `fit_steps`, `solver`: as for
      `fit_return_map`.
    """
    params = Params() if params is None else params
    if not isinstance(params, Params):
        raise TypeError(f"params must be impactsim.Params, got {type(params).__name__}")
    check_drop_params(params)
    t, s = check_record(t, s, 8)
    free = free_fields(free)
    sigma = noise_estimate(s, params) if sigma is None else float(sigma)
    if not (math.isfinite(sigma) and sigma > 0):
        raise ValueError(f"the tracking noise sigma = {sigma!r} m must be > 0 (give sigma=)")
    flights = fit_flights(t, s, params)
    if not flights:
        raise ValueError("no free flight above the bridge range in the record")
    H0 = flights[0].h if H0 is None else float(H0)
    t0 = flights[0].t_a if t0 is None else float(t0)
    if cut is None:  # twice the start's s_c: room for the fit to grow the bridge ~8x
        cut = max(2.0 * float(params.s_c), float(params.h_film)) + 3 * sigma
    cut = float(cut)
    used = s > cut
    names = free + (NUISANCE if fit_release else ())
    prior_by_name = priors_on(priors, names)
    if int(used.sum()) <= len(names):
        raise ValueError(f"only {int(used.sum())} frames above the bridge range")
    creep = "h_film" in free or may_creep(params)
    opts = check_options(params, solver_options(solver), "auto", creep=creep)
    problem = _TrackProblem(
        track=Track(jnp.asarray(t[used]), jnp.asarray(s[used]), sigma),
        params={"trajectory": params},
        names=names,
        priors=prior_by_name,
        opts=opts,
        bounces=int(bounces),
        tol=tol,
        max_steps=fit_steps,
        H0=H0,
        t0=t0,
    )
    start_values = {n: float(getattr(params, n)) for n in free}
    start_values.update(H0=H0, t0=t0)
    z0 = problem.z_start(start_values, start)
    result = _finish(problem, problem.solve(z0), z0)
    for name in profiles:
        result.profile(name)
    return result
