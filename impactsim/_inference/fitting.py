"""Fitting model parameters to measured return maps, by least squares through the simulator.

`fit_return_map` recovers eps, Vt, delta (or any other `Params` fields) from one return map
or several at once (shared and per-set parameters, Gaussian priors), with Levenberg-Marquardt
(optimistix) on forward-mode Jacobians of the differentiable `return_map`. Standard errors and
correlations come from the Jacobian at the optimum; `FitResult.profile` gives chi^2 profiles
and likelihood-ratio intervals for parameters that the curvature describes badly (delta with
water).

The parts live in their own modules: `coordinates` (bounds, unconstrained z, priors),
`least_squares` (the Levenberg-Marquardt solve, robust losses), `problem` (the return-map
fit problem and its residuals), `fit_result` (`FitResult`, `FitError`) and `profiles`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

from .._experiment.returnmap import ReturnMap
from .._model.params import Params
from .._solver.options import SolverOptions, solver_options
from .coordinates import Prior
from .fit_result import FitResult, _finish
from .least_squares import LOSSES
from .problem import _build_problem

DEFAULT_FREE = ("eps", "Vt", "delta")


def fit_return_map(
    data: ReturnMap | Mapping[str, ReturnMap],
    params: Params | Mapping[str, Params] | None = None,
    free: Sequence[str] = DEFAULT_FREE,
    *,
    shared: Sequence[str] | None = None,
    priors: Mapping[str, tuple[float, float] | Prior] | None = None,
    start: Mapping[str, float] | None = None,
    profiles: Sequence[str] | str = "auto",
    solver: SolverOptions | None = None,
    rtol: float | None = None,
    atol: float | None = None,
    max_steps: int | None = None,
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
      weights the residuals; without it every point of every set weighs alike (one unknown
      noise for all the data) and the errors are scaled by the reduced chi^2. Either every
      set has sigma or none has.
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
    - `solver`, `rtol`, `atol`, `max_steps`: the simulator's options (as for
      `return_map`).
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
    solver = solver_options(solver, rtol=rtol, atol=atol, max_steps=max_steps)
    problem = _build_problem(data, params, free, shared, priors, solver, tol, fit_steps)
    problem.loss, problem.f_scale = loss, float(f_scale)
    z0 = problem.z_start(problem.base_values(), start)
    result = _finish(problem, problem.solve(z0), z0)
    if profiles == "auto":
        profiles = tuple(n for n, f in zip(problem.names, problem.entry_field) if f == "delta")
    elif isinstance(profiles, str):
        profiles = (profiles,)
    for name in profiles:
        result.profile(name)
    return result
