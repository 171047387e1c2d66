"""The outcome of a fit (`FitResult`: values, errors, correlations, report), and `_finish`,
which makes it from the solver's answer or says why there is none (`FitError`)."""

from __future__ import annotations

import math

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .._experiment.returnmap import ReturnMap
from .._model.params import Params
from .coordinates import FIELDS, _dnatural_np, _natural_np, _upper
from .fit_problem import AbstractFitProblem
from .least_squares import STATIONARY_CHI2, _settled, _Solution, plain_residuals
from .profiles import Profile, _profile

POOR_RELATIVE_ERROR = 0.5
POOR_CORRELATION = 0.95


class FitError(RuntimeError):
    """A fit that cannot give a meaningful answer; the message says why."""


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
    # static: hashable by identity (the problems are `eq=False` dataclasses)
    _problem: AbstractFitProblem = eqx.field(static=True, repr=False)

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
        return _profile(self, name, n, values, span)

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
            scale = p.f_scale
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


def _fixed_fields(problem: AbstractFitProblem) -> list[str]:
    free = set(problem.entry_field)
    out = []
    for name in FIELDS:
        if name in free:
            continue
        vals = {float(getattr(problem.params[s], name)) for s in problem.sets}
        out.append(f"{name} = {'/'.join(f'{v:g}' for v in sorted(vals))}")
    return out


def covariances(Jz: np.ndarray, z: np.ndarray, hi: np.ndarray, scale: float = 1.0):
    """The covariance (J^T J)^-1 of the unconstrained z (times `scale`, the reduced chi^2
    where sigma is not known) and of the natural values, from the Jacobian `Jz` of the
    weighted residuals at `z`; `hi` the entries' upper bounds (`coordinates._upper`)."""
    k = Jz.shape[1]
    # by SVD: a direction the data do not see gets infinite variance
    U, sv, Vt = np.linalg.svd(Jz, full_matrices=False)
    with np.errstate(divide="ignore"):
        inv_s2 = np.where(sv > sv[0] * 1e-12, 1.0 / sv**2, np.inf)
    cov_z = (Vt.T * inv_s2) @ Vt if np.all(np.isfinite(inv_s2)) else np.full((k, k), np.inf)
    cov_z = cov_z * scale
    d = _dnatural_np(z, hi)
    # dp/dz as the model has it (zero past the clip, where cov_z is infinite): nothing is
    # known there of the parameter, so its variance is infinite, not inf * 0
    outer = np.outer(d, d)
    with np.errstate(invalid="ignore"):
        covariance = np.where(np.isinf(cov_z) & (outer == 0), np.inf, cov_z * outer)
    return cov_z, covariance


def _finish(problem: AbstractFitProblem, sol: _Solution, z0: np.ndarray) -> FitResult:
    k = len(problem.names)
    n = problem.num_points()
    z = np.asarray(sol.z)
    r_min = np.asarray(sol.residuals)  # as minimised (differs for a robust loss)
    r = r_min.copy()  # plain weighted residuals
    loss = problem.loss
    r[:n] = plain_residuals(r_min[:n], loss, problem.f_scale)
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
    hi = np.array([_upper(f) for f in problem.entry_field])
    scale = 1.0 if problem.absolute_sigma else (cost / dof if dof > 0 else np.nan)
    cov_z, covariance = covariances(Jz, z[:k], hi, scale)
    best = _natural_np(z[:k], hi)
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
        loss=problem.loss,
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
