"""The Levenberg-Marquardt solve (optimistix, compiled once per shape bucket and exported),
the robust losses written as least squares for it, and the tests of where it stopped."""

from __future__ import annotations

import dataclasses
import functools
import typing

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int

from .._compile import aot
from .._core.results import is_concrete

LOSSES = ("linear", "soft_l1", "huber", "cauchy")  # as in scipy.optimize.least_squares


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

    # not type-checked: optimistix annotates rtol and atol as float, and the fits pass traced
    # scalars, so that one compiled solve serves every tolerance
    @typing.no_type_check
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
