"""Fitting model parameters to measured return maps, by least squares through the simulator.

`fit_return_map` recovers eps, Vt, delta (or any other `Params` fields) from one return map
or several at once (shared and per-set parameters, Gaussian priors), with Levenberg-Marquardt
(optimistix) on forward-mode Jacobians of the differentiable `return_map`. Standard errors and
correlations come from the Jacobian at the optimum; `FitResult.profile` gives chi^2 profiles
and likelihood-ratio intervals for parameters that the curvature describes badly (delta with
water).

Free parameters are fitted in unconstrained coordinates z: p = exp(z) for fields bounded
below by 0 (Vt, delta, eta, ...), p = hi sigmoid(z) for fields in (0, hi) (eps in (0, 1),
theta in (0, pi/2)), so every trial point is physical.

One compilation serves many fits: the data are padded to a multiple of 16 points and the
free vector to a multiple of 4 entries (padding carries zero weight), and which field each
free entry drives is data, not structure. Single fits, global fits, profiles and the CLI
therefore share one compiled solver per (points, entries) bucket.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Mapping, Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int

from .._compile import aot
from .._core.results import is_concrete
from .._experiment.drop import DropOptions, bounce_from_energy, check_drop_params, check_options
from .._experiment.returnmap import ReturnMap
from .._model.machine import may_creep
from .._model.params import FIELD_RANGES, Params
from .._solver.autodiff import batch_jvp

FIELDS = tuple(FIELD_RANGES)  # every float field of Params, in declaration order
DEFAULT_FREE = ("eps", "Vt", "delta")
LOSSES = ("linear", "soft_l1", "huber", "cauchy")  # as in scipy.optimize.least_squares
POINT_BUCKET = 16  # data points are padded to a multiple of this (one compilation)
ENTRY_BUCKET = 4  # free entries are padded to a multiple of this
Z_LIMIT = 30.0  # |z| bound: exp(+-30) and sigmoid(+-30) stay finite and in range
POOR_RELATIVE_ERROR = 0.5
POOR_CORRELATION = 0.95
_STATIC_OPTIONS = ("geometry", "clamp", "drag", "bridge")


class FitError(RuntimeError):
    """A fit that cannot give a meaningful answer; the message says why."""


# --- coordinates ------------------------------------------------------------------------


# Fit entries that are not Params fields: a trajectory's release height (positive: log map)
# and release time (any sign: the identity map, marked by an upper bound of nan).
NUISANCE_UPPER = {"H0": math.inf, "t0": math.nan}


def _upper(name: str) -> float:
    """Upper bound of an entry: inf (log map), finite (scaled logistic), nan (identity)."""
    if name in NUISANCE_UPPER:
        return NUISANCE_UPPER[name]
    hi = FIELD_RANGES[name][2]
    return math.inf if hi is None else float(hi)


def to_unconstrained(name: str, value: float) -> float:
    """z for the value of field `name`: ln p, or logit(p / hi) for fields in (0, hi)."""
    hi = _upper(name)
    if math.isnan(hi):
        if not math.isfinite(value):
            raise ValueError(f"cannot fit {name} from {value!r}: the start must be finite")
        return float(value)
    if not (value > 0 and value < hi) and not (hi == 1.0 and value == 1.0):
        raise ValueError(
            f"cannot fit {name} from {value!r}: a free parameter needs a start inside "
            f"(0, {hi:g}) (a field at 0, such as a dry Vt, cannot be freed from 0)"
        )
    if math.isinf(hi):
        return math.log(value)
    u = min(value / hi, 1 - 1e-12)
    return math.log(u / (1 - u))


def _natural(z, hi):
    """p(z) for entries with upper bounds `hi` (inf: exp; finite: hi sigmoid; nan: z)."""
    finite = jnp.isfinite(hi)
    clipped = jnp.clip(z, -Z_LIMIT, Z_LIMIT)  # keeps exp finite and sigmoid short of hi
    bounded = jnp.where(finite, hi, 1.0) * jax.nn.sigmoid(clipped)
    mapped = jnp.where(finite, bounded, jnp.exp(clipped))
    return jnp.where(jnp.isnan(hi), z, mapped)


def _natural_np(z: np.ndarray, hi: np.ndarray) -> np.ndarray:
    with np.errstate(over="ignore"):
        sig = 1.0 / (1.0 + np.exp(-z))
        finite = np.isfinite(hi)
        mapped = np.where(finite, np.where(finite, hi, 1.0) * sig, np.exp(z))
        return np.where(np.isnan(hi), z, mapped)


def _dnatural_np(z: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """dp/dz of `_natural`."""
    with np.errstate(over="ignore"):
        sig = 1.0 / (1.0 + np.exp(-z))
        finite = np.isfinite(hi)
        mapped = np.where(finite, np.where(finite, hi, 1.0) * sig * (1 - sig), np.exp(z))
        return np.where(np.isnan(hi), 1.0, mapped)


# --- the compiled problem ---------------------------------------------------------------


class _Arrays(eqx.Module):
    """Everything the residuals need, as arrays of bucketed shapes (no recompilation)."""

    E_n: Float[Array, " points"]
    E_next: Float[Array, " points"]
    weight: Float[Array, " points"]  # 1 / sigma; 0 on padding
    base: Float[Array, "fields points"]  # each point's fixed field values
    entry_of: Int[Array, "points fields"]  # which free entry drives the field (-1: fixed)
    upper: Float[Array, " entries"]  # each entry's upper bound (inf: log map)
    prior_mean: Float[Array, " entries"]
    prior_inv_sd: Float[Array, " entries"]  # 0: no prior
    loss: Int[Array, ""]  # index into LOSSES
    f_scale: Float[Array, ""]  # where a robust loss turns over, in units of sigma


def robust_residuals(r, loss, f_scale):
    """Residuals r~ with sum r~^2 = sum f^2 rho((r / f)^2): the robust losses of
    `scipy.optimize.least_squares` as a least-squares problem (so the same Levenberg-Marquardt
    minimises them). Written r~ = r sqrt(rho(u) / u), u = (r / f)^2, with rho(u) / u in a
    form that is smooth (and 1) at u = 0.

    **Arguments:**

    - `r`: the weighted residuals (model - data) / sigma.
    - `loss`: index into `LOSSES` (traced: a change of loss does not recompile).
    - `f_scale`: the residual size where the loss turns from quadratic to robust.
    """
    u = (r / f_scale) ** 2
    big = jnp.where(u > 1, u, 1.0)
    small = jnp.where(u > 1e-6, u, 1e-6)
    ratio = jnp.select(
        [loss == 1, loss == 2, loss == 3],
        [
            2.0 / (jnp.sqrt(1.0 + u) + 1.0),  # soft_l1: 2 (sqrt(1 + u) - 1) / u
            jnp.where(u > 1, (2.0 * jnp.sqrt(big) - 1.0) / big, 1.0),  # huber
            jnp.where(u > 1e-6, jnp.log1p(small) / small, 1.0 - u / 2),  # cauchy
        ],
        jnp.ones_like(u),  # linear
    )
    return r * jnp.sqrt(ratio)


def plain_residuals(robust, loss: str, f_scale: float) -> np.ndarray:
    """The inverse of `robust_residuals` (numpy): rho is increasing, so r follows from
    r~^2 = f^2 rho(u), u = (r / f)^2, with the sign of r~."""
    c = (np.asarray(robust) / f_scale) ** 2
    if loss == "linear":
        u = c
    elif loss == "soft_l1":
        u = (c / 2 + 1) ** 2 - 1
    elif loss == "huber":
        u = np.where(c <= 1, c, ((c + 1) / 2) ** 2)
    elif loss == "cauchy":
        u = np.expm1(c)
    else:
        raise ValueError(f"loss must be one of {LOSSES}, got {loss!r}")
    return np.sign(robust) * f_scale * np.sqrt(u)


def driven_fields(entry_field: Sequence[str]) -> tuple[str, ...]:
    """The Params fields some free entry drives, in the order of FIELDS (entries that are
    no Params field, e.g. a trajectory's H0 and t0, left out)."""
    return tuple(f for f in FIELDS if f in entry_field)


def _point_fields(z, arrays: _Arrays, driven: tuple[str, ...]) -> dict:
    """Every Params field of every point at free values z.

    Why the static `driven` (the fields some free entry drives): a field outside it is
    then a constant, not a function of z, so its tangent is a symbolic zero and the
    simulator's Jacobian is taken with respect to the driven fields only
    (`autodiff.batch_jvp`): three tangents for a fit of eps, Vt and delta, not one per
    Params field or per free entry."""
    natural = _natural(z, arrays.upper)
    fields = {}
    for f, name in enumerate(FIELDS):
        if name not in driven:
            fields[name] = arrays.base[f]
            continue
        entry = arrays.entry_of[:, f]
        fields[name] = jnp.where(entry >= 0, natural[jnp.maximum(entry, 0)], arrays.base[f])
    return fields


def _model(z, arrays: _Arrays, statics: dict, opts: DropOptions, driven: tuple[str, ...]):
    """E_{n+1} of every data point at free values z (0 where the model captures).

    NaN where the simulation failed at this trial point (a spent step budget): the
    Levenberg-Marquardt step is then rejected and shortened, as for any bad trial point.
    """

    forward = dataclasses.replace(opts, custom_jvp=False)

    def one(fields, E_n):
        E_next, code = bounce_from_energy(Params(**fields, **statics), E_n, forward)
        return jnp.where(code == 0, E_next, jnp.nan)

    def batch(inputs):  # one custom JVP around the batch, none inside it (`impact_forward`)
        fields, E_n = inputs
        return jax.vmap(one)(fields, E_n)

    return batch_jvp(batch)((_point_fields(z, arrays, driven), arrays.E_n))


def _residuals(z, args):
    """The residuals the solver minimises: robust-transformed data rows, then priors."""
    arrays, statics, opts, driven = args
    data = arrays.weight * (_model(z, arrays, statics, opts, driven) - arrays.E_next)
    natural = _natural(z, arrays.upper)
    prior = (natural - arrays.prior_mean) * arrays.prior_inv_sd
    robust = robust_residuals(data, arrays.loss, arrays.f_scale)
    return jnp.concatenate([robust, prior])


def residual_noise(rtol: float, values, weight) -> float:
    """The smallest change of the residuals a fit can resolve: the simulator reproduces a
    value to ~rtol of itself, so a residual (value - data) * weight jitters by ~rtol |value|
    weight from one trial point to the next (its adaptive steps change). The solver's
    tolerance is held above ten times this: a convergence test on residual changes below
    it passes or fails by chance (seen: a fit of apex energies at sigma = 5 nJ, jitter
    ~1e-7, ran out of steps at the optimum with tol = 1e-8)."""
    return float(10.0 * rtol * np.max(np.abs(np.asarray(values) * np.asarray(weight))))


class _Solution(eqx.Module):
    z: Float[Array, " entries"]
    residuals: Float[Array, " rows"]  # as minimised (robust)
    jacobian: Float[Array, "rows entries"]
    steps: Int[Array, ""]
    # 0 converged, 1 step budget spent, 2 non-finite, 3 other, 4 stopped by the trust-region
    # test (no step the tolerance resolves lowers the cost: converged if stationary)
    code: Int[Array, ""]


def _solve(residuals, z0, args, tol, max_steps: int) -> _Solution:
    """Levenberg-Marquardt on `residuals(z, args)` from z0; `tol` is traced (changing it
    does not recompile), the residual function and `max_steps` are static.

    `args` = (arrays, statics, options...): the arrays are inputs of the compiled solver,
    the rest is static. Called with concrete values, the solver is an exported program
    (`aot`), so a later process loads it instead of tracing the simulator's Jacobian.
    """
    packed = isinstance(args, tuple) and len(args) > 0
    arrays, rest = (args[0], args[1:]) if packed else (args, None)
    inputs = (jnp.asarray(z0), arrays, jnp.asarray(tol, jnp.float64))
    if not is_concrete(inputs):
        return _solve_jit(residuals, z0, args, tol, max_steps)

    def run(inputs):
        z0, arrays, tol = inputs
        sol = _solve_jit(residuals, z0, (arrays, *rest) if packed else arrays, tol, max_steps)
        return {f.name: getattr(sol, f.name) for f in dataclasses.fields(sol)}

    name = f"{residuals.__module__}.{residuals.__qualname__}"
    return _Solution(**aot.call("fit", run, inputs, static=(name, rest, max_steps)))


@functools.cache
def _levenberg_marquardt():
    """optimistix's Levenberg-Marquardt, which also ends when its trust region has shrunk
    below the tolerance (MINPACK's xtol test; built at trace time only: a process that
    loads the fit never imports optimistix).

    Why: at an optimum the simulator's residuals jitter by ~rtol from one trial point to
    the next. optimistix only ends on an accepted step; when the last accepted point was a
    lucky low of that jitter, every later trial is rejected, the trust region shrinks to
    nothing and the solve runs to its step budget (seen: a profile refit started at the
    optimum, 200 steps instead of 6). A trial step below the tolerance after a rejection
    means no step the tolerance can resolve lowers the cost: the point is converged.
    """
    import optimistix as optx

    class LevenbergMarquardt(optx.LevenbergMarquardt):
        def terminate(self, fn, y, args, options, state, tags):
            done, result = super().terminate(fn, y, args, options, state, tags)
            step = jax.tree.map(lambda trial, at: jnp.abs(trial - at), state.y_eval, y)
            scale = jax.tree.map(lambda at: self.atol + self.rtol * jnp.abs(at), y)
            tiny = self.norm(jax.tree.map(lambda d, s: d / s, step, scale)) < 1
            stalled = ~state.first_step & (state.num_steps_since_acceptance > 0) & tiny
            return done | stalled, result

    return LevenbergMarquardt


@eqx.filter_jit
def _solve_jit(residuals, z0, args, tol, max_steps: int):
    import optimistix as optx  # at trace time only: a process that loads the fit skips it

    solver = _levenberg_marquardt()(rtol=tol, atol=tol)
    sol = optx.least_squares(
        residuals,
        solver,
        z0,
        args,
        options={"jac": "fwd"},
        max_steps=max_steps,
        throw=False,
    )
    info = sol.state.f_info  # residuals and Jacobian at the last accepted point, sol.value
    successful = sol.result == optx.RESULTS.successful
    code = jnp.select(
        [
            successful & ~sol.state.terminate,  # ended by the trust-region test alone
            successful,
            sol.result == optx.RESULTS.nonlinear_max_steps_reached,
            sol.result == optx.RESULTS.nonfinite,
        ],
        [4, 0, 1, 2],
        3,
    )
    jac = info.jac.as_matrix()
    return _Solution(sol.value, info.residual, jac, sol.stats["num_steps"], code)


# --- the problem as the user states it ----------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Prior:
    """A Gaussian prior on a parameter, from an independent measurement: `mean +- sd`."""

    mean: float
    sd: float

    def __post_init__(self):
        if not (math.isfinite(self.mean) and math.isfinite(self.sd) and self.sd > 0):
            raise ValueError(
                f"a prior needs a finite mean and sd > 0, got {self.mean!r} +- {self.sd!r}"
            )


def _as_prior(value) -> Prior:
    if isinstance(value, Prior):
        return value
    try:
        mean, sd = value
    except (TypeError, ValueError):
        raise ValueError(f"a prior is (mean, sd), got {value!r}") from None
    return Prior(float(mean), float(sd))


@dataclasses.dataclass
class _Problem:
    """A fit stated in host terms: data sets, base parameters, which entries are free."""

    sets: tuple[str, ...]
    data: dict[str, ReturnMap]
    params: dict[str, Params]
    names: tuple[str, ...]  # label of each free entry, e.g. "eps" or "Vt[water]"
    entry_field: tuple[str, ...]  # the Params field each entry drives
    entry_sets: tuple[tuple[str, ...], ...]  # the data sets each entry acts on
    priors: dict[str, Prior]  # keyed by entry label
    absolute_sigma: bool
    opts: DropOptions
    tol: float
    max_steps: int
    loss: str = "linear"
    f_scale: float = 1.0

    @property
    def driven(self) -> tuple[str, ...]:
        return driven_fields(self.entry_field)

    @property
    def statics(self) -> dict:
        first = self.params[self.sets[0]]
        return {name: getattr(first, name) for name in _STATIC_OPTIONS}

    def num_points(self) -> int:
        return sum(len(self.data[s]) for s in self.sets)

    def arrays(self, held: Mapping[str, float] | None = None) -> tuple[_Arrays, np.ndarray]:
        """Bucketed arrays; entries in `held` are fixed at the given natural values.

        Returns the arrays and the mask of entries that are free (not held, not padding).
        """
        held = dict(held or {})
        n = self.num_points()
        n_pad = -(-n // POINT_BUCKET) * POINT_BUCKET
        k = len(self.names)
        k_pad = -(-k // ENTRY_BUCKET) * ENTRY_BUCKET
        E_n = np.empty(n_pad)
        E_next = np.zeros(n_pad)
        weight = np.zeros(n_pad)
        base = np.empty((len(FIELDS), n_pad))
        entry_of = np.full((n_pad, len(FIELDS)), -1, dtype=np.int64)
        start = 0
        for s in self.sets:
            rm, p = self.data[s], self.params[s]
            m = len(rm)
            sl = slice(start, start + m)
            E_n[sl] = np.asarray(rm.E_n)
            E_next[sl] = np.asarray(rm.E_next)
            weight[sl] = self.weights(s)
            for f, name in enumerate(FIELDS):
                base[f, sl] = float(getattr(p, name))
            for e, (field, on_sets) in enumerate(zip(self.entry_field, self.entry_sets)):
                if s not in on_sets:
                    continue
                f = FIELDS.index(field)
                if self.names[e] in held:
                    base[f, sl] = held[self.names[e]]
                else:
                    entry_of[sl, f] = e
            start += m
        # padding: copies of the first point with zero weight (a valid bounce, no influence)
        E_n[n:] = E_n[0]
        base[:, n:] = base[:, :1]
        entry_of[n:] = entry_of[0]
        upper = np.full(k_pad, np.inf)
        upper[:k] = [_upper(f) for f in self.entry_field]
        prior_mean = np.zeros(k_pad)
        prior_inv_sd = np.zeros(k_pad)
        free = np.zeros(k_pad, bool)
        for e, name in enumerate(self.names):
            free[e] = name not in held
            if name in self.priors and name not in held:
                prior_mean[e] = self.priors[name].mean
                prior_inv_sd[e] = 1.0 / self.priors[name].sd
        arrays = _Arrays(
            *(jnp.asarray(a) for a in (E_n, E_next, weight, base, entry_of)),
            *(jnp.asarray(a) for a in (upper, prior_mean, prior_inv_sd)),
            loss=jnp.asarray(LOSSES.index(self.loss)),
            f_scale=jnp.asarray(self.f_scale, jnp.float64),
        )
        return arrays, free

    def padded_points(self) -> int:
        return -(-self.num_points() // POINT_BUCKET) * POINT_BUCKET

    def model_values(self, data_residuals: np.ndarray) -> np.ndarray:
        """The model at the data points, from the weighted residuals."""
        arrays, _ = self.arrays()
        n = self.num_points()
        return data_residuals / np.asarray(arrays.weight)[:n] + np.asarray(arrays.E_next)[:n]

    no_gradient_message = (
        "the model captures every bounce at the parameters reached (no gradient to "
        "follow): start nearer the data, e.g. a smaller Vt or a larger eps"
    )

    def model_note(self, model: np.ndarray) -> str:
        captured = int(np.sum(model == 0.0))
        return f"; the model captures {captured} of {len(model)} bounces" if captured else ""

    def fitted(self, best: np.ndarray, model: np.ndarray) -> tuple[dict, dict]:
        """Fitted `Params` and model values, by data set."""
        fitted, model_by_set, start = {}, {}, 0
        for s in self.sets:
            m = len(self.data[s])
            model_by_set[s] = jnp.asarray(model[start : start + m])
            start += m
            changes = {
                self.entry_field[e]: float(best[e])
                for e in range(len(self.names))
                if s in self.entry_sets[e]
            }
            fitted[s] = self.params[s].replace(**changes)
        return fitted, model_by_set

    def weights(self, s: str) -> np.ndarray:
        rm = self.data[s]
        if rm.sigma is not None:
            return 1.0 / np.asarray(rm.sigma)
        # no sigma: one common scale (the covariance is then scaled by the reduced chi^2)
        return np.full(len(rm), 1.0 / np.mean(np.abs(np.asarray(self.data[s].E_next)) + 1e-30))

    def z_start(self, start: Mapping[str, float]) -> np.ndarray:
        k_pad = -(-len(self.names) // ENTRY_BUCKET) * ENTRY_BUCKET
        z = np.zeros(k_pad)
        for e, name in enumerate(self.names):
            z[e] = to_unconstrained(self.entry_field[e], start[name])
        return z

    def solve(self, z0: np.ndarray, held: Mapping[str, float] | None = None) -> _Solution:
        arrays, _ = self.arrays(held)
        floor = residual_noise(self.opts.rtol, arrays.E_next, arrays.weight)
        tol = jnp.asarray(max(self.tol, floor), jnp.float64)
        args = (arrays, self.statics, self.opts, self.driven)
        return _solve(_residuals, jnp.asarray(z0), args, tol, self.max_steps)


def _as_sets(data, params) -> tuple[tuple[str, ...], dict, dict]:
    if isinstance(data, ReturnMap):
        if isinstance(params, Mapping):
            raise ValueError("one ReturnMap takes one Params, not a mapping")
        return ("data",), {"data": data}, {"data": params}
    if not isinstance(data, Mapping) or not data:
        raise TypeError(
            "data must be a ReturnMap or a non-empty mapping {name: ReturnMap}, "
            f"got {type(data).__name__}"
        )
    sets = tuple(data)
    for s in sets:
        if not isinstance(data[s], ReturnMap):
            raise TypeError(f"data[{s!r}] must be a ReturnMap, got {type(data[s]).__name__}")
    if isinstance(params, Mapping):
        missing = set(sets) - set(params)
        if missing:
            raise ValueError(f"params has no entry for data set(s) {sorted(missing)}")
        per_set = {s: params[s] for s in sets}
    else:
        per_set = {s: params for s in sets}
    return sets, dict(data), per_set


def _build_problem(
    data, params, free, shared, priors, rtol, atol, max_steps, tol, fit_steps
) -> _Problem:
    if not (isinstance(tol, float) and 0 < tol < 1):
        raise ValueError(f"tol must be a float in (0, 1), got {tol!r}")
    if not (isinstance(fit_steps, int) and fit_steps > 0):
        raise ValueError(f"fit_steps must be a positive int, got {fit_steps!r}")
    sets, data, per_set = _as_sets(data, params)
    for s, p in per_set.items():
        if not isinstance(p, Params):
            raise TypeError(f"params for {s!r} must be impactsim.Params, got {type(p).__name__}")
        check_drop_params(p)
        for name in _STATIC_OPTIONS:
            if getattr(p, name) != getattr(per_set[sets[0]], name):
                raise ValueError(
                    f"all data sets must share Params.{name} (one compiled model); "
                    f"{s!r} has {getattr(p, name)!r}"
                )
        if any(np.ndim(v) for v in p.float_fields().values()):
            raise ValueError(f"params for {s!r} must be scalar (no batched fields)")
        mg = float(p.m * p.g)
        low = np.asarray(data[s].E_n) <= mg * float(p.h_film)
        if low.any():
            i = int(np.flatnonzero(low)[0])
            raise ValueError(f"data set {s!r}: E_n[{i}] lies at or below the film (m g h_film)")
    free = (free,) if isinstance(free, str) else tuple(free)
    if not free:
        raise ValueError("nothing to fit: free is empty")
    for name in free:
        if name not in FIELD_RANGES:
            raise ValueError(f"unknown parameter {name!r} in free; known: {list(FIELDS)}")
    if len(set(free)) != len(free):
        raise ValueError(f"free lists a parameter twice: {free}")
    shared = tuple(free) if shared is None else tuple(shared)
    unknown = set(shared) - set(free)
    if unknown:
        raise ValueError(f"shared names parameters that are not free: {sorted(unknown)}")
    names, fields, on_sets = [], [], []
    for name in free:
        if name in shared or len(sets) == 1:
            names.append(name)
            fields.append(name)
            on_sets.append(sets)
        else:
            for s in sets:
                names.append(f"{name}[{s}]")
                fields.append(name)
                on_sets.append((s,))
    prior_by_entry = {}
    for key, value in (priors or {}).items():
        prior = _as_prior(value)
        targets = [n for n, f in zip(names, fields) if key in (n, f)]
        if not targets:
            raise ValueError(f"prior on {key!r}, which is not a free parameter ({names})")
        for t in targets:
            prior_by_entry[t] = prior
    sigmas = [data[s].sigma is not None for s in sets]
    if any(sigmas) and not all(sigmas):
        raise ValueError("either every data set has sigma or none has (one weighting)")
    n_data = sum(len(data[s]) for s in sets)
    if n_data + len(prior_by_entry) <= len(names):
        raise ValueError(
            f"{n_data} data points and {len(prior_by_entry)} priors cannot determine "
            f"{len(names)} free parameters"
        )
    # the creep's integrator only if some set has a film, or its thickness is fitted
    creep = "h_film" in fields or any(may_creep(per_set[s]) for s in sets)
    opts = check_options(per_set[sets[0]], rtol, atol, max_steps, "auto", creep=creep)
    return _Problem(
        sets=sets,
        data=data,
        params=per_set,
        names=tuple(names),
        entry_field=tuple(fields),
        entry_sets=tuple(on_sets),
        priors=prior_by_entry,
        absolute_sigma=all(sigmas),
        opts=opts,
        tol=tol,
        max_steps=fit_steps,
    )


# --- results ------------------------------------------------------------------------------


class Profile(eqx.Module):
    """A chi^2 profile of one parameter: the others refitted at each grid value.

    **Fields:**

    - `name`: the parameter.
    - `values`: the grid (natural units), `chi2`: the minimised chi^2 at each value.
    - `chi2_min`: chi^2 of the full fit; `best`: its value of the parameter.
    - `interval`: the likelihood-ratio interval where chi2 - chi2_min <= `level`
      (1.0: 68.3%); an end is `nan` where the profile stays below the level up to
      the edge of the grid (the interval is open on that side).
    - `converged`: whether each refit converged.
    """

    name: str = eqx.field(static=True)
    values: Float[Array, " n"]
    chi2: Float[Array, " n"]
    chi2_min: float
    best: float
    interval: tuple[float, float]
    level: float = 1.0
    converged: np.ndarray | None = None

    def describe(self) -> str:
        lo, hi = self.interval
        pct = {1.0: "68.3%", 3.84: "95%"}.get(self.level, f"dchi2 <= {self.level:g}")
        grid = f"grid {float(self.values[0]):.3g} .. {float(self.values[-1]):.3g}"
        if math.isnan(lo) and math.isnan(hi):
            return (
                f"{self.name}: chi^2 rises by less than {self.level:g} over the whole {grid}: "
                f"not identified by these data"
            )
        left = f"< {float(self.values[0]):.3g} (open)" if math.isnan(lo) else f"{lo:.4g}"
        right = f"> {float(self.values[-1]):.3g} (open)" if math.isnan(hi) else f"{hi:.4g}"
        return f"{self.name}: {pct} likelihood-ratio interval [{left}, {right}] ({grid})"


def _crossing(x, y, level, best_i, step):
    """Where y first rises above `level`, walking from best_i by `step` (nan: never)."""
    i = best_i
    while 0 <= i + step < len(x):
        j = i + step
        if y[j] > level:
            t = (level - y[i]) / (y[j] - y[i]) if y[j] != y[i] else 0.0
            return float(x[i] + t * (x[j] - x[i]))
        i = j
    return math.nan


class FitResult(eqx.Module):
    """The outcome of a least-squares fit through the simulator.

    **Fields:**

    - `names`: labels of the free parameters (`"Vt[water]"` for a per-set parameter).
    - `fields`: the `Params` field of each free parameter.
    - `best`, `init`: fitted and starting values (natural units).
    - `covariance`: covariance of the fitted values (natural units), from the Jacobian at
      the optimum; `correlation`: the same normalised.
    - `stderr_log`: standard errors of ln p for the positive (log-mapped) parameters (nan
      for the others): the honest scale for a parameter known to within factors.
    - `chi2`: weighted sum of squares of the data (priors excluded); `chi2_prior`: the
      priors' share; `dof`: data points + priors - free parameters.
    - `loss`, `cost`: the loss minimised and its value at the optimum, priors included
      (`cost = chi2 + chi2_prior` for the `"linear"` loss).
    - `iterations`, `converged`, `message`: the solver's account.
    - `absolute_sigma`: the data's sigma taken as known (else the covariance is scaled by
      the reduced chi^2, as when no sigma is given).
    - `profiles`: `Profile`s computed so far, by name.
    - `data`, `fitted`: the data sets and their fitted `Params`, by set name.
    - `model`: the fitted E_next at each data set's points, by set name (0: captured).
    - `residuals`: (model - E_next) / sigma of every point, sets in order, then
      (p - mean) / sd of every prior; `jacobian`: d residuals / dz at the optimum,
      in the fit's unconstrained coordinates z (`to_unconstrained`).
    """

    names: tuple[str, ...] = eqx.field(static=True)
    fields: tuple[str, ...] = eqx.field(static=True)
    best: Float[Array, " free"]
    init: Float[Array, " free"]
    covariance: Float[Array, "free free"]
    stderr_log: Float[Array, " free"]
    chi2: float
    chi2_prior: float
    cost: float
    loss: str = eqx.field(static=True)
    dof: int
    num_data: int
    iterations: int
    converged: bool
    message: str = eqx.field(static=True)
    absolute_sigma: bool = eqx.field(static=True)
    fitted: dict
    model: dict
    residuals: Float[Array, " rows"]
    jacobian: Float[Array, "rows free"]
    profiles: dict
    _problem: _Problem = eqx.field(static=True, repr=False)

    @property
    def values(self) -> dict[str, float]:
        return {n: float(v) for n, v in zip(self.names, self.best)}

    @property
    def stderr(self) -> dict[str, float]:
        return {n: float(np.sqrt(c)) for n, c in zip(self.names, np.diag(self.covariance))}

    @property
    def correlation(self) -> Float[Array, "free free"]:
        sd = np.sqrt(np.diag(np.asarray(self.covariance)))
        with np.errstate(invalid="ignore", divide="ignore"):
            return jnp.asarray(np.asarray(self.covariance) / np.outer(sd, sd))

    @property
    def params(self) -> Params | dict[str, Params]:
        """The fitted `Params` (one data set), or a dict of them by set name."""
        if len(self.fitted) == 1:
            return next(iter(self.fitted.values()))
        return dict(self.fitted)

    @property
    def data(self) -> dict[str, ReturnMap]:
        return dict(self._problem.data)

    @property
    def redchi(self) -> float:
        return self.cost / self.dof if self.dof > 0 else math.nan

    @property
    def aic(self) -> float:
        n = self.num_data
        return n * math.log(max(self.chi2, 1e-300) / n) + 2 * len(self.names)

    @property
    def bic(self) -> float:
        n = self.num_data
        return n * math.log(max(self.chi2, 1e-300) / n) + math.log(n) * len(self.names)

    def warnings(self) -> list[str]:
        """One line per poorly identified parameter (relative stderr > 50%, or |correlation|
        > 0.95 with another), and one per profile that is open or flat."""
        out = []
        corr = np.asarray(self.correlation)
        for i, name in enumerate(self.names):
            value, se = float(self.best[i]), self.stderr[name]
            if not np.isfinite(se):
                out.append(f"{name} is not identified: its standard error is undefined")
            elif (
                not math.isnan(_upper(self.fields[i]))  # an offset (t0): no relative scale
                and value != 0
                and se / abs(value) > POOR_RELATIVE_ERROR
            ):
                out.append(
                    f"{name} is poorly identified: relative standard error "
                    f"{se / abs(value):.0%} > {POOR_RELATIVE_ERROR:.0%}"
                )
            for j in range(i + 1, len(self.names)):
                if abs(corr[i, j]) > POOR_CORRELATION:
                    out.append(
                        f"{name} and {self.names[j]} are poorly identified separately: "
                        f"correlation {corr[i, j]:+.3f} (|C| > {POOR_CORRELATION})"
                    )
        for prof in self.profiles.values():
            if any(math.isnan(x) for x in prof.interval):
                out.append(f"profile of {prof.name} is open: {prof.describe()}")
        return out

    def profile(self, name: str, n: int = 21, values=None, span: float = 3.0) -> Profile:
        """Refit the other parameters along a grid of `name`; chi^2 profile and the 68%
        likelihood-ratio interval (stored in `profiles`, used by `report`).

        **Arguments:**

        - `name`: a free parameter's label.
        - `n`: grid points (odd n puts the best value on the grid).
        - `values`: the grid itself (natural units), instead of the default: `span`
          standard errors of z either side of the best value (at most a factor of 100
          either side for log-mapped parameters).
        """
        problem = self._problem
        if name not in self.names:
            raise ValueError(f"{name!r} is not a free parameter of this fit ({self.names})")
        e = self.names.index(name)
        field = self.fields[e]
        hi = _upper(field)
        z_best = problem.z_start(self.values)
        if values is None:
            if not (isinstance(n, int) and n >= 3):
                raise ValueError(f"n must be an int >= 3, got {n!r}")
            cov_z = _covariance_z(self)
            se_z = float(np.sqrt(cov_z[e, e])) if np.isfinite(cov_z[e, e]) else math.inf
            half = min(span * se_z, math.log(100.0)) if math.isfinite(se_z) else math.log(100.0)
            half = max(half, 1e-3)
            zs = z_best[e] + np.linspace(-half, half, n)
            values = _natural_np(zs, np.full(n, hi))
        values = np.sort(np.asarray(values, dtype=float))
        if values.ndim != 1 or len(values) < 3:
            raise ValueError("profile values must be a 1-D grid of at least 3 points")
        for v in values:
            to_unconstrained(field, float(v))  # raises for values outside the range
        if problem.num_points() + len(problem.priors) <= len(self.names) - 1:
            raise ValueError("too few data to refit the others")
        chi2 = np.empty(len(values))
        ok = np.zeros(len(values), bool)
        centre = int(np.argmin(np.abs(values - float(self.best[e]))))
        # walk outwards from the best value, each refit starting from its neighbour
        for direction in (range(centre, len(values)), range(centre - 1, -1, -1)):
            z = z_best.copy()
            for i in direction:
                sol = problem.solve(z, held={name: float(values[i])})
                r = np.asarray(sol.residuals)  # the cost the fit minimises
                chi2[i] = float(np.sum(r**2))
                ok[i] = _settled(sol, len(self.names)) and np.all(np.isfinite(r))
                if ok[i]:
                    z = np.asarray(sol.z)
        total_min = self.cost
        delta = chi2 - min(total_min, float(np.min(chi2)))
        best_i = int(np.argmin(delta))
        level = 1.0
        lo = _crossing(values, delta, level, best_i, -1)
        hi_end = _crossing(values, delta, level, best_i, +1)
        prof = Profile(
            name=name,
            values=jnp.asarray(values),
            chi2=jnp.asarray(chi2),
            chi2_min=float(total_min),
            best=float(self.best[e]),
            interval=(lo, hi_end),
            level=level,
            converged=ok,
        )
        self.profiles[name] = prof  # a dict field: the result keeps what was computed
        return prof

    def report(self) -> str:
        """A text report in the manner of lmfit's `fit_report`, with warnings."""
        p = self._problem
        corr = np.asarray(self.correlation)
        lines = ["[[Fit Statistics]]"]
        lines.append(
            "    # method             = Levenberg-Marquardt (optimistix), forward-mode Jacobian"
        )
        lines.append(f"    # data sets          = {len(p.sets)} ({', '.join(p.sets)})")
        lines.append(f"    # data points        = {self.num_data}")
        lines.append(f"    # priors             = {len(p.priors)}")
        lines.append(f"    # variables          = {len(self.names)}")
        lines.append(f"    # iterations         = {self.iterations}")
        lines.append(f"    status               = {self.message}")
        lines.append(f"    chi-square           = {self.chi2:.6g}")
        if p.priors:
            lines.append(f"    chi-square (priors)  = {self.chi2_prior:.6g}")
        if self.loss != "linear":
            scale = getattr(p, "f_scale", 1.0)
            lines.append(f"    robust loss          = {self.loss} (f_scale = {scale:g} sigma)")
            lines.append(f"    robust cost          = {self.cost:.6g}")
        lines.append(f"    degrees of freedom   = {self.dof}")
        lines.append(f"    reduced chi-square   = {self.redchi:.6g}")
        lines.append(f"    Akaike info crit     = {self.aic:.4f}")
        lines.append(f"    Bayesian info crit   = {self.bic:.4f}")
        sigma_note = (
            "data sigma taken as known (absolute)"
            if self.absolute_sigma
            else "no sigma: errors scaled by sqrt(reduced chi-square)"
        )
        lines.append(f"    errors               : {sigma_note}")
        lines.append("[[Variables]]")
        width = max(len(n) for n in self.names)
        for i, name in enumerate(self.names):
            value, se = float(self.best[i]), self.stderr[name]
            rel = f"({se / abs(value):.2%})" if value and np.isfinite(se) else ""
            line = f"    {name + ':':<{width + 1}} {value:<12.6g} +/- {se:<10.4g} {rel:<10}"
            line += f" (init = {float(self.init[i]):.6g})"
            if np.isfinite(self.stderr_log[i]):
                line += f"  [ln {name} = {math.log(value):.4f} +/- {float(self.stderr_log[i]):.4f}]"
            if name in p.priors:
                pr = p.priors[name]
                line += f"  prior {pr.mean:g} +/- {pr.sd:g}"
            lines.append(line)
        fixed = _fixed_fields(p)
        if fixed:
            lines.append("    fixed: " + ", ".join(fixed))
        lines.append("[[Correlations]] (unreported correlations are < 0.100)")
        pairs = [
            (abs(corr[i, j]), self.names[i], self.names[j], corr[i, j])
            for i in range(len(self.names))
            for j in range(i + 1, len(self.names))
            if np.isfinite(corr[i, j]) and abs(corr[i, j]) >= 0.1
        ]
        for _, a, b, c in sorted(pairs, reverse=True):
            lines.append(f"    C({a}, {b}) = {c:+.4f}")
        if self.profiles:
            lines.append("[[Profiles]]")
            for prof in self.profiles.values():
                lines.append("    " + prof.describe())
        warnings = self.warnings()
        if warnings:
            lines.append("[[Warnings]]")
            lines.extend(f"    WARNING: {w}" for w in warnings)
        return "\n".join(lines)

    def to_dict(self) -> dict:
        """A JSON-ready summary (values, errors, correlations, statistics, profiles)."""
        return {
            "names": list(self.names),
            "values": self.values,
            "stderr": self.stderr,
            "stderr_log": {
                n: float(s)
                for n, s in zip(self.names, np.asarray(self.stderr_log))
                if np.isfinite(s)
            },
            "init": {n: float(v) for n, v in zip(self.names, self.init)},
            "correlation": np.asarray(self.correlation).tolist(),
            "chi2": self.chi2,
            "chi2_prior": self.chi2_prior,
            "loss": self.loss,
            "cost": self.cost,
            "dof": self.dof,
            "redchi": self.redchi,
            "num_data": self.num_data,
            "iterations": self.iterations,
            "converged": self.converged,
            "message": self.message,
            "absolute_sigma": self.absolute_sigma,
            "priors": {n: [pr.mean, pr.sd] for n, pr in self._problem.priors.items()},
            "warnings": self.warnings(),
            "profiles": {
                n: {
                    "values": np.asarray(pr.values).tolist(),
                    "chi2": np.asarray(pr.chi2).tolist(),
                    "interval": [None if math.isnan(x) else x for x in pr.interval],
                }
                for n, pr in self.profiles.items()
            },
        }


def _fixed_fields(problem: _Problem) -> list[str]:
    free = set(problem.entry_field)
    out = []
    for name in FIELDS:
        if name in free:
            continue
        vals = {float(getattr(problem.params[s], name)) for s in problem.sets}
        out.append(f"{name} = {'/'.join(f'{v:g}' for v in sorted(vals))}")
    return out


def _covariance_z(result: FitResult) -> np.ndarray:
    """Covariance in z coordinates, from the natural one (dp/dz is diagonal)."""
    z = result._problem.z_start(result.values)[: len(result.names)]
    hi = np.array([_upper(f) for f in result.fields])
    d = _dnatural_np(z, hi)
    return np.asarray(result.covariance) / np.outer(d, d)


# A fit whose step budget ran out is still converged if no step could lower chi^2 by more
# than this: near the optimum the residuals jitter at the simulator's resolution (its
# adaptive steps change from one trial point to the next), and the solver's test on the
# change of every residual can then pass or fail by chance.
STATIONARY_CHI2 = 1e-6


def _gauss_newton_gain(J: np.ndarray, r: np.ndarray) -> float:
    """How much a full Gauss-Newton step would lower sum(r^2): the squared norm of the
    residuals' projection onto the Jacobian's column space, |U^T r|^2."""
    U, sv, _ = np.linalg.svd(J, full_matrices=False)
    U = U[:, sv > (sv[0] if sv.size else 0.0) * 1e-12]
    return float(np.sum((U.T @ r) ** 2))


def _settled(sol: _Solution, k: int) -> bool:
    """Converged, or stopped (step budget, trust-region test) where chi^2 is stationary."""
    code = int(sol.code)
    if code == 0:
        return True
    J, r = np.asarray(sol.jacobian)[:, :k], np.asarray(sol.residuals)
    finite = np.all(np.isfinite(J)) and np.all(np.isfinite(r))
    return code in (1, 4) and bool(finite) and _gauss_newton_gain(J, r) < STATIONARY_CHI2


def _finish(problem: _Problem, sol: _Solution, z0: np.ndarray) -> FitResult:
    k = len(problem.names)
    n = problem.num_points()
    z = np.asarray(sol.z)
    r_min = np.asarray(sol.residuals)  # as minimised (differs for a robust loss)
    r = r_min.copy()  # plain weighted residuals
    loss = getattr(problem, "loss", "linear")
    r[:n] = plain_residuals(r_min[:n], loss, getattr(problem, "f_scale", 1.0))
    J = np.asarray(sol.jacobian)
    code = int(sol.code)
    if not (np.all(np.isfinite(z)) and np.all(np.isfinite(r_min)) and np.all(np.isfinite(J))):
        raise FitError(
            "the fit produced non-finite values (the model failed at some trial point); "
            "check the data units (joules) and the starting values"
        )
    n_pad = problem.padded_points()
    model = problem.model_values(r[:n])
    if not np.any(J[:n, :k]):
        raise FitError(problem.no_gradient_message)
    stationary = code != 0 and _settled(sol, k)  # stopped, but where chi^2 is stationary
    if code == 1 and not stationary:
        raise FitError(
            f"no convergence within {problem.max_steps} Levenberg-Marquardt steps; "
            "raise fit_steps or start nearer the optimum"
        )
    if code == 4 and not stationary:
        raise FitError(
            "the fit stopped where no step the solver's tolerance resolves lowers chi^2, "
            "although a Gauss-Newton step would (the model may fail just beyond this "
            "point); start elsewhere or check the data"
        )
    if code == 2:
        raise FitError("the model gave non-finite values during the fit")
    if code == 3:
        raise FitError("the solver stopped without converging (a linear solve failed)")
    prior_rows = n_pad + np.array(
        [e for e, nm in enumerate(problem.names) if nm in problem.priors], int
    )
    rows = np.r_[np.arange(n), prior_rows].astype(int)
    Jz = J[rows][:, :k]
    chi2 = float(np.sum(r[:n] ** 2))
    chi2_prior = float(np.sum(r[prior_rows] ** 2))
    cost = float(np.sum(r_min[rows] ** 2))
    dof = n + len(problem.priors) - k
    # covariance (J^T J)^-1 by SVD: a direction the data do not see gets infinite variance
    U, sv, Vt = np.linalg.svd(Jz, full_matrices=False)
    with np.errstate(divide="ignore"):
        inv_s2 = np.where(sv > sv[0] * 1e-12, 1.0 / sv**2, np.inf)
    cov_z = (Vt.T * inv_s2) @ Vt if np.all(np.isfinite(inv_s2)) else np.full((k, k), np.inf)
    if not problem.absolute_sigma:
        cov_z = cov_z * (cost / dof if dof > 0 else np.nan)
    hi = np.array([_upper(f) for f in problem.entry_field])
    best = _natural_np(z[:k], hi)
    d = _dnatural_np(z[:k], hi)
    covariance = cov_z * np.outer(d, d)
    stderr_log = np.where(np.isinf(hi), np.sqrt(np.diag(cov_z)), np.nan)
    fitted, model_by_set = problem.fitted(best, model)
    return FitResult(
        names=problem.names,
        fields=problem.entry_field,
        best=jnp.asarray(best),
        init=jnp.asarray(_natural_np(z0[:k], hi)),
        covariance=jnp.asarray(covariance),
        stderr_log=jnp.asarray(stderr_log),
        chi2=chi2,
        chi2_prior=chi2_prior,
        cost=cost,
        loss=getattr(problem, "loss", "linear"),
        dof=dof,
        num_data=n,
        iterations=int(sol.steps),
        converged=True,
        message=(
            f"chi^2 stationary after {int(sol.steps)} steps (a Gauss-Newton step would lower "
            f"it by < {STATIONARY_CHI2:g}; the step test is below the simulator's resolution)"
            if stationary
            else f"converged in {int(sol.steps)} steps"
        )
        + problem.model_note(model),
        absolute_sigma=problem.absolute_sigma,
        fitted=fitted,
        model=model_by_set,
        residuals=jnp.asarray(r[rows]),
        jacobian=jnp.asarray(Jz),
        profiles={},
        _problem=problem,
    )


def fit_return_map(
    data: ReturnMap | Mapping[str, ReturnMap],
    params: Params | Mapping[str, Params] | None = None,
    free: Sequence[str] = DEFAULT_FREE,
    *,
    shared: Sequence[str] | None = None,
    priors: Mapping[str, tuple[float, float] | Prior] | None = None,
    start: Mapping[str, float] | None = None,
    profiles: Sequence[str] | str = "auto",
    rtol: float = 1e-10,
    atol: float = 1e-10,
    max_steps: int = 16384,
    tol: float = 1e-8,
    fit_steps: int = 200,
    loss: str = "linear",
    f_scale: float = 1.0,
) -> FitResult:
    """Fit `Params` fields to one measured return map, or several at once.

    Least squares of (E_next - model) / sigma through the differentiable simulator, by
    Levenberg-Marquardt with forward-mode Jacobians. Fails with `FitError` (never NaN) when
    the model cannot follow the data.

    **Arguments:**

    - `data`: a `ReturnMap`, or a mapping `{name: ReturnMap}` for a global fit. `sigma`
      weights the residuals; without it the errors are scaled by the reduced chi^2.
    - `params`: the starting and fixed values: a `Params` (default `Params()`), or a
      mapping `{name: Params}` (one per data set, e.g. one per liquid).
    - `free`: the fields to fit; every other field stays fixed at `params`.
    - `shared`: in a global fit, the free fields common to all sets (default: all of
      them); the others are fitted per set and labelled `"Vt[water]"`.
    - `priors`: Gaussian priors from independent measurements, `{"Vt": (0.25, 0.06)}`,
      keyed by field (every instance) or by label (`"Vt[water]"`).
    - `start`: starting values by label, overriding `params`.
    - `profiles`: parameters to profile after the fit (`FitResult.profile`); `"auto"`
      profiles delta when it is free, `()` none.
    - `rtol`, `atol`, `max_steps`: the simulator's options (as for `return_map`).
    - `tol`, `fit_steps`: the solver's tolerance (on z and on the residuals; raised to the
      simulator's resolution where that is coarser, see `residual_noise`) and step budget.
    - `loss`, `f_scale`: `"linear"` (least squares), or a robust loss against outliers,
      `"soft_l1"`, `"huber"` or `"cauchy"` (as in `scipy.optimize.least_squares`), turning
      over at `f_scale` standard errors. Robust losses run through the same compiled
      Levenberg-Marquardt (`robust_residuals`); errors then come from the Gauss-Newton
      curvature of the robust cost.

    **Returns:**

    A `FitResult`: `values`, `stderr`, `correlation`, `chi2`, `redchi`, `dof`, `report()`.
    """
    params = Params() if params is None else params
    if loss not in LOSSES:
        raise ValueError(f"loss must be one of {LOSSES}, got {loss!r}")
    if not (isinstance(f_scale, int | float) and math.isfinite(f_scale) and f_scale > 0):
        raise ValueError(f"f_scale must be a number > 0 (in sigma), got {f_scale!r}")
    problem = _build_problem(
        data, params, free, shared, priors, rtol, atol, max_steps, tol, fit_steps
    )
    problem.loss, problem.f_scale = loss, float(f_scale)
    start_values = {}
    for e, name in enumerate(problem.names):
        set_name = problem.entry_sets[e][0]
        start_values[name] = float(getattr(problem.params[set_name], problem.entry_field[e]))
    for name, value in (start or {}).items():
        if name not in problem.names:
            raise ValueError(f"start names {name!r}, which is not free ({problem.names})")
        start_values[name] = float(value)
    z0 = problem.z_start(start_values)
    result = _finish(problem, problem.solve(z0), z0)
    if profiles == "auto":
        profiles = tuple(n for n, f in zip(problem.names, problem.entry_field) if f == "delta")
    elif isinstance(profiles, str):
        profiles = (profiles,)
    for name in profiles:
        result.profile(name)
    return result
