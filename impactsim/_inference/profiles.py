"""Chi^2 profiles of a fitted parameter: the others refitted along a grid of it, and the
likelihood-ratio interval, for parameters the curvature at the optimum describes badly
(delta with water)."""

from __future__ import annotations

import math

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .coordinates import _dnatural_np, _natural_np, _upper, to_unconstrained
from .least_squares import _settled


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


def _covariance_z(result) -> np.ndarray:
    """Covariance in z coordinates, from the natural one (dp/dz is diagonal)."""
    z = result._problem.z_start(result.values)[: len(result.names)]
    hi = np.array([_upper(f) for f in result.fields])
    d = _dnatural_np(z, hi)
    return np.asarray(result.covariance) / np.outer(d, d)


def _profile(result, name: str, n: int, values, span: float) -> Profile:
    """`FitResult.profile` of `result` (a `FitResult`; its arguments are documented there)."""
    problem = result._problem
    if name not in result.names:
        raise ValueError(f"{name!r} is not a free parameter of this fit ({result.names})")
    e = result.names.index(name)
    field = result.fields[e]
    hi = _upper(field)
    z_best = problem.z_start(result.values)
    if values is None:
        if not (isinstance(n, int) and n >= 3):
            raise ValueError(f"n must be an int >= 3, got {n!r}")
        cov_z = _covariance_z(result)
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
    if problem.num_points() + len(problem.priors) <= len(result.names) - 1:
        raise ValueError("too few data to refit the others")
    chi2 = np.empty(len(values))
    ok = np.zeros(len(values), bool)
    centre = int(np.argmin(np.abs(values - float(result.best[e]))))
    # walk outwards from the best value, each refit starting from its neighbour
    for direction in (range(centre, len(values)), range(centre - 1, -1, -1)):
        z = z_best.copy()
        for i in direction:
            sol = problem.solve(z, held={name: float(values[i])})
            r = np.asarray(sol.residuals)  # the cost the fit minimises
            chi2[i] = float(np.sum(r**2))
            ok[i] = _settled(sol, len(result.names)) and np.all(np.isfinite(r))
            if ok[i]:
                z = np.asarray(sol.z)
    total_min = result.cost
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
        best=float(result.best[e]),
        interval=(lo, hi_end),
        level=level,
        converged=ok,
    )
    result.profiles[name] = prof  # a dict field: the result keeps what was computed
    return prof
