"""The return-map fit problem: the data sets, the base parameters and the free entries, as
host values (`_Problem`, built and checked by `_build_problem`) and as the bucketed arrays of
the compiled residuals (`_Arrays`, `_model`, `_residuals`).

One compilation serves many fits: the data are padded to a multiple of 16 points and the
free vector to a multiple of 4 entries (padding carries zero weight), and which field each
free entry drives is data, not structure. Single fits, global fits, profiles and the CLI
therefore share one compiled solver per (points, entries) bucket.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int

from .._experiment.drop import DropOptions, bounce_from_energy, check_drop_params, check_options
from .._experiment.returnmap import ReturnMap
from .._model.machine import may_creep
from .._model.params import STATIC_OPTIONS, Params
from .._solver.autodiff import batch_jvp
from .coordinates import FIELDS, Prior, _as_prior, _natural, _upper, free_fields
from .fit_problem import AbstractFitProblem
from .least_squares import LOSSES, _Solution, _solve, residual_noise, robust_residuals

POINT_BUCKET = 16  # data points are padded to a multiple of this (one compilation)
_STATIC_OPTIONS = STATIC_OPTIONS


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


def bounce_batch(fields: dict, E_n, statics: dict, opts: DropOptions):
    """E_{n+1} of a batch of bounces, one per entry of `fields` (every Params field, each
    of the batch's shape) and `E_n` (0 where the model captures, NaN where the simulation
    failed: a spent step budget), under one custom JVP around the batch, none inside it
    (`impact_forward`)."""
    forward = dataclasses.replace(opts, custom_jvp=False)

    def one(fields, E_n):
        E_next, code = bounce_from_energy(Params(**fields, **statics), E_n, forward)
        return jnp.where(code == 0, E_next, jnp.nan)

    def batch(inputs):
        fields, E_n = inputs
        return jax.vmap(one)(fields, E_n)

    return batch_jvp(batch)((fields, E_n))


def _model(z, arrays: _Arrays, statics: dict, opts: DropOptions, driven: tuple[str, ...]):
    """E_{n+1} of every data point at free values z (0 where the model captures).

    NaN where the simulation failed at this trial point (a spent step budget): the
    Levenberg-Marquardt step is then rejected and shortened, as for any bad trial point.
    """
    return bounce_batch(_point_fields(z, arrays, driven), arrays.E_n, statics, opts)


def residual_rows(model, z, arrays: _Arrays):
    """The residuals from the model's E_{n+1} at the data: robust-transformed data rows,
    then the priors' rows."""
    data = arrays.weight * (model - arrays.E_next)
    natural = _natural(z, arrays.upper)
    prior = (natural - arrays.prior_mean) * arrays.prior_inv_sd
    robust = robust_residuals(data, arrays.loss, arrays.f_scale)
    return jnp.concatenate([robust, prior])


def _residuals(z, args):
    """The residuals the solver minimises: robust-transformed data rows, then priors."""
    arrays, statics, opts, driven = args
    return residual_rows(_model(z, arrays, statics, opts, driven), z, arrays)


@dataclasses.dataclass(eq=False)  # hashable by identity: a FitResult holds it as static
class _Problem(AbstractFitProblem):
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
        k_pad = self.padded_entries()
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

    def base_values(self) -> dict[str, float]:
        """Each free entry's value in the base `Params` (of the first set it acts on): the
        start of a fit where none is given."""
        return {
            name: float(getattr(self.params[self.entry_sets[e][0]], self.entry_field[e]))
            for e, name in enumerate(self.names)
        }

    def weights(self, s: str) -> np.ndarray:
        rm = self.data[s]
        if rm.sigma is not None:
            return 1.0 / np.asarray(rm.sigma)
        # no sigma: every point of every set weighed alike (ordinary least squares, one
        # unknown noise for all, the covariance scaled by the reduced chi^2), by one common
        # scale, the mean |E_next| over all sets. A scale per set, its own mean, would
        # assume each set's noise grows with its energies, and weigh a set of low drops up
        everything = np.concatenate([np.abs(np.asarray(self.data[t].E_next)) for t in self.sets])
        return np.full(len(rm), 1.0 / (np.mean(everything) + 1e-30))

    def solve(self, z0: np.ndarray, held: Mapping[str, float] | None = None) -> _Solution:
        arrays, _ = self.arrays(held)
        floor = residual_noise(self.opts.solver.rtol, arrays.E_next, arrays.weight)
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


def _build_problem(data, params, free, shared, priors, solver, tol, fit_steps) -> _Problem:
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
        mg = float(p.weight)
        low = np.asarray(data[s].E_n) <= mg * float(p.s_start)
        if low.any():
            i = int(np.flatnonzero(low)[0])
            raise ValueError(
                f"data set {s!r}: E_n[{i}] lies at or below where impacts start "
                "(m g h_film, or m g h_b with the dynamic bridge)"
            )
    free = free_fields(free)
    if not free:
        raise ValueError("nothing to fit: free is empty")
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
    opts = check_options(per_set[sets[0]], solver, "auto", creep=creep)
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
