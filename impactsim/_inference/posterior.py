"""Posteriors of a return-map fit: NUTS through the differentiable simulator.

`sample_posterior` states the fit as `fit_return_map` does (the same data, free entries,
shared parameters and Gaussian priors), finds the Levenberg-Marquardt optimum, and from
there samples the posterior of the free parameters with the No-U-Turn sampler, every chain
vmapped in one compiled transition (`nuts`). The density is sampled in the fit's
unconstrained coordinates z; its gradient is the simulator's forward-mode Jacobian of the
residuals, -J^T r (reverse mode cannot pass the simulator's custom JVP).

The prior must be proper, or a parameter the data cannot see has no posterior: each free
parameter has the Gaussian prior given for it (`priors`), or a log-uniform prior between
bounds (`bounds`, for positive parameters: a scale known to within decades, delta in water),
or else, for a parameter with a bounded range (eps in (0, 1)), a flat prior on that range.
A positive parameter with neither is refused: a flat prior on (0, inf) or on ln p would put
infinite mass where the data are silent (delta -> inf in water, no viscous loss at all).
The sampler moves in the fit's z, except that a parameter between bounds moves in
w = logit((ln p - ln low) / (ln high - ln low)), so that no chain meets a wall, and the
others are sheared along it by their regression at the optimum (`Coordinates`), so that a
ridge straight in ln p stays straight.

blackjax, not numpyro: blackjax is a library of kernels over plain log-density functions,
so the package hands it its own compiled density and gradient; numpyro would want the
model restated in its own primitives and take its gradient by reverse mode.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import equinox as eqx
import jax
import jax.custom_batching
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float

from .._compile import aot
from .._model.params import Params
from .._solver.options import SolverOptions, solver_options
from .coordinates import Z_LIMIT, Prior, _natural_np, _unconstrained_np, _upper
from .fit_result import _finish
from .fitting import DEFAULT_FREE
from .nuts import run_chains, transition_program
from .posterior_result import Posterior
from .problem import _build_problem, _point_fields, bounce_batch, residual_rows

Z_SPREAD = 2.0  # the largest standard deviation in z of the chains' starting spread


def log_jacobian(z, hi):
    """ln |dp/dz| of the map from z to natural values (`coordinates._natural`): z for the
    log map, ln(hi s (1 - s)) for the scaled logistic, 0 for the identity."""
    finite = jnp.isfinite(hi)
    logistic = -jax.nn.softplus(-z) - jax.nn.softplus(z) + jnp.log(jnp.where(finite, hi, 1.0))
    return jnp.where(jnp.isnan(hi), 0.0, jnp.where(finite, logistic, z))


class Coordinates(eqx.Module):
    """The sampler's coordinates w of the k free entries. Between bounds,
    z = low + (high - low) sigmoid(w) (z = ln p, the prior flat in z: log-uniform in p); the
    other entries are sheared along the bounded ones, z = w + shear (z_bounded - centre).

    Why the shear: where the data leave a bounded parameter open (delta in water), the
    others trade off against it linearly in z along a ridge that runs into the bounds; in
    w the logistic map bends that straight ridge into an S that no mass matrix follows
    (R-hat ~1.05 and divergences at both ends). Sheared by the ridge's slope, the others
    move across it and the bounded one along it. The map is unit-triangular past the
    logistic, so the prior's density gains nothing from it."""

    bounded: Bool[Array, " free"]
    low: Float[Array, " free"]  # ln of the lower bound (where bounded)
    high: Float[Array, " free"]
    upper: Float[Array, " free"]  # each entry's upper bound (`coordinates._upper`)
    shear: Float[Array, "free free"]  # d z_other / d z_bounded along the ridge; 0 elsewhere
    centre: Float[Array, " free"]  # z of the bounded entries where the shear is 0

    def _along(self, w):
        """z of the bounded entries, the centre elsewhere."""
        return jnp.where(
            self.bounded, self.low + (self.high - self.low) * jax.nn.sigmoid(w), self.centre
        )

    def z(self, w):
        along = self._along(w)
        return jnp.where(self.bounded, along, w + self.shear @ (along - self.centre))

    def w(self, z: np.ndarray) -> np.ndarray:
        """The inverse map (host; z of shape (..., k)), clipped just inside the bounds."""
        bounded, low = np.asarray(self.bounded), np.asarray(self.low)
        span = np.asarray(self.high) - low
        u = np.clip((z - low) / np.where(bounded, span, 1.0), 1e-6, 1 - 1e-6)
        along = np.where(bounded, low + span * u, np.asarray(self.centre))
        other = z - (along - np.asarray(self.centre)) @ np.asarray(self.shear).T
        return np.where(bounded, np.log(u / (1 - u)), other)

    def sheared(self, covariance: np.ndarray, z_best: np.ndarray) -> Coordinates:
        """These coordinates sheared by the regression of the other entries on the bounded
        ones in `covariance` (of z, the optimum's Laplace covariance), centred at
        `z_best`: the ridge's slope where the data leave the bounded ones open."""
        b = np.asarray(self.bounded)
        shear = np.zeros_like(covariance)
        if b.any() and not b.all():
            cov_bb = covariance[np.ix_(b, b)]
            # cov_ub cov_bb^-1, by a solve: several bounded entries may be near collinear
            shear[np.ix_(~b, b)] = np.linalg.solve(cov_bb, covariance[np.ix_(b, ~b)]).T
        centre = np.where(b, z_best, 0.0)
        return eqx.tree_at(
            lambda c: (c.shear, c.centre), self, (jnp.asarray(shear), jnp.asarray(centre))
        )

    def at_optimum(self, z_best: np.ndarray, J_z: np.ndarray) -> Coordinates:
        """Sheared for a fit with its optimum z_best and the Jacobian J_z of its residuals
        there, by the Laplace covariance (`_starting_covariance`)."""
        return self.sheared(_starting_covariance(J_z), z_best)

    def from_natural(self, p: np.ndarray) -> np.ndarray:
        """w (host) at natural values p (..., k): the inverse of `_natural`, then of z."""
        return self.w(_unconstrained_np(p, np.asarray(self.upper)))

    def log_prior(self, w):
        """The prior's ln density in w, beyond the Gaussian priors' rows of chi^2: flat in
        z between bounds (times dz/dw), else flat in p (times |dp/dz|)."""
        between = -jax.nn.softplus(-w) - jax.nn.softplus(w)
        return jnp.sum(jnp.where(self.bounded, between, log_jacobian(self.z(w), self.upper)))


def chain_rows(W, arrays, coordinates: Coordinates, structure, k_pad: int):
    """The residual rows (data, then Gaussian priors) of every chain, (chains, rows), at
    sampler coordinates W (chains, k): the chains' bounces simulated as one flat batch.
    `structure` = (statics, opts, driven), the fit's static part."""
    statics, opts, driven = structure
    c, k = W.shape
    Z = jnp.zeros((c, k_pad)).at[:, :k].set(jax.vmap(coordinates.z)(W))
    fields = jax.vmap(_point_fields, (0, None, None))(Z, arrays, driven)
    shape = (c, *arrays.E_n.shape)
    flat = {name: jnp.broadcast_to(v, shape).ravel() for name, v in fields.items()}
    E_n = jnp.broadcast_to(arrays.E_n, shape).ravel()
    model = bounce_batch(flat, E_n, statics, opts).reshape(c, -1)
    return jax.vmap(residual_rows, (0, 0, None))(model, Z, arrays)


def _value(W, r, coordinates: Coordinates):
    """Each chain's ln posterior from its residual rows r, -chi^2 / 2 plus the other
    priors' ln density, and whether it counts: inside the coordinates' clip and finite."""
    value = -0.5 * jnp.sum(r**2, axis=1) + jax.vmap(coordinates.log_prior)(W)
    inside = jnp.all(jnp.abs(jax.vmap(coordinates.z)(W)) < Z_LIMIT, axis=1)
    return value, inside & jnp.isfinite(value)


def log_density_values(problem, coordinates: Coordinates):
    """The jitted ln posterior `W (chains, k) -> (chains,)`, no gradient, -inf where it
    does not count: the sampler's density for a gradient-free sampler of the same
    posterior (`benchmarks/bench_posterior.py`)."""
    arrays = problem.arrays()[0]
    structure = (problem.statics, problem.opts, problem.driven)
    k_pad = problem.padded_entries()

    @jax.jit
    def values(W):
        value, ok = _value(W, chain_rows(W, arrays, coordinates, structure, k_pad), coordinates)
        return jnp.where(ok, value, -jnp.inf)

    return values


def _log_density(args, coordinates: Coordinates, k_pad: int):
    """`w -> (ln posterior, gradient)` in the sampler's coordinates of the k free entries
    (the padded ones held at z = 0): -chi^2 / 2 of data and Gaussian priors, plus the other
    priors' ln density. -inf (gradient 0) past the coordinates' clip or where the
    simulation failed: a divergence, never accepted.

    Why a custom vmap: under the sampler's vmap over chains, the chains' bounces are
    simulated as one flat batch (chains x points, `bounce_batch`) with one tangent per
    free entry, as the fit evaluates its points; a vmap of the one-chain density over
    chains traced and compiled a nested batch ~3x and ~5x slower (30 s and 59 s for
    4 chains against the fit's ~10 s and ~12 s). Jitted, so that blackjax's three calls
    of the gradient in a transition trace it once."""
    arrays, statics, opts, driven = args

    def rows(W, arrays, coordinates):
        return chain_rows(W, arrays, coordinates, (statics, opts, driven), k_pad)

    @jax.jit
    def chains(W, arrays, coordinates):
        k = W.shape[1]
        basis = jnp.broadcast_to(jnp.eye(k)[:, None, :], (k, *W.shape))

        def jvp(t):
            return jax.jvp(lambda W: rows(W, arrays, coordinates), (W,), (t,))

        r, dr = jax.vmap(jvp, out_axes=(None, 0))(basis)
        value, ok = _value(W, r, coordinates)
        grad = -jnp.einsum("jcr,cr->cj", dr, r) + jax.vmap(jax.grad(coordinates.log_prior))(W)
        ok = ok & jnp.all(jnp.isfinite(grad), axis=1)
        return jnp.where(ok, value, -jnp.inf), jnp.where(ok[:, None], grad, 0.0)

    # the arrays are arguments, not closed over: a custom vmap takes no tracers by closure
    @jax.custom_batching.custom_vmap
    def batched(w, arrays, coordinates):
        value, grad = chains(w[None], arrays, coordinates)
        return value[0], grad[0]

    @batched.def_vmap
    def _(axis_size, in_batched, w, arrays, coordinates):
        if any(jax.tree.leaves(in_batched[1:])):
            raise NotImplementedError("the fit's arrays are shared by every chain")
        W = w if in_batched[0] else jnp.broadcast_to(w, (axis_size, *w.shape))
        return chains(W, arrays, coordinates), (True, True)

    def value_and_grad(w):
        return batched(w, arrays, coordinates)

    return value_and_grad


def sample_posterior(
    data,
    params: Params | Mapping[str, Params] | None = None,
    free: Sequence[str] = DEFAULT_FREE,
    *,
    shared: Sequence[str] | None = None,
    priors: Mapping[str, tuple[float, float] | Prior] | None = None,
    bounds: Mapping[str, tuple[float, float]] | None = None,
    start: Mapping[str, float] | None = None,
    chains: int = 4,
    warmup: int = 400,
    draws: int = 600,
    seed: int = 0,
    target_accept: float = 0.8,
    max_doublings: int = 8,
    progress: bool = True,
    solver: SolverOptions | None = None,
    rtol: float | None = None,
    atol: float | None = None,
    max_steps: int | None = None,
) -> Posterior:
    """The posterior of `Params` fields given measured return maps, by NUTS.

    The likelihood is the fit's: Gaussian errors `sigma` on each E_next at its E_n, as in
    `fit_return_map`. The chains start around the Levenberg-Marquardt optimum, spread by
    its covariance (at most `Z_SPREAD` in the sampler's coordinates), with that covariance
    as their first mass matrix, and adapt step size and a dense mass matrix in `warmup`.

    **Arguments:**

    - `data`, `params`, `free`, `shared`, `priors`, `start`: as for `fit_return_map`;
      every data set needs `sigma` (the likelihood's scale).
    - `bounds`: log-uniform priors `{"delta": (1e-9, 1e-3)}` for positive parameters
      without a Gaussian prior (keyed as `priors`). Every positive free parameter needs
      one or the other; eps and theta have a flat prior on their range.
    - `chains`: independent chains (at least 2, for R-hat), run side by side (vmapped).
    - `warmup`, `draws`: transitions per chain adapting, and kept.
    - `seed`: the random seed (the same seed, the same chains).
    - `target_accept`: the warmup's target acceptance (raise it, e.g. 0.9, if the
      sampler reports divergences).
    - `max_doublings`: the trajectory's depth limit (2^max_doublings leapfrog steps).
    - `progress`: a progress line on stderr.
    - `solver`, `rtol`, `atol`, `max_steps`: the simulator's options.

    **Returns:**

    A `Posterior`: the draws by parameter, R-hat and effective sample sizes, divergences,
    intervals, `report()`, `to_xarray()`, and the least-squares `fit`
    (`impactsim.plots.plot_corner` draws it).
    """
    _check_sampler(chains, warmup, draws, target_accept, max_doublings)
    try:
        import blackjax  # noqa: F401
    except ImportError:
        raise ImportError(
            "sample_posterior needs blackjax: pip install 'impactsim[posterior]'"
        ) from None
    params = Params() if params is None else params
    solver = solver_options(solver, rtol=rtol, atol=atol, max_steps=max_steps)
    problem = _build_problem(data, params, free, shared, priors, solver, 1e-8, 200)
    if not problem.absolute_sigma:
        raise ValueError(
            "a posterior needs every point's sigma (the likelihood's scale); these data "
            "have none: give ReturnMap(..., sigma=...)"
        )
    coordinates = _coordinates(problem, bounds)  # an improper prior refused before the fit
    z0 = problem.z_start(problem.base_values(), start)
    solution = problem.solve(z0)
    fit = _finish(problem, solution, z0)
    k, k_pad = len(problem.names), problem.padded_entries()
    z_best, J_z = np.asarray(solution.z)[:k], np.asarray(solution.jacobian)[:, :k]
    coordinates = coordinates.at_optimum(z_best, J_z)
    w_best = coordinates.w(z_best)
    J = J_z @ np.asarray(jax.jacfwd(coordinates.z)(jnp.asarray(w_best)))  # the Jacobian in w
    r = np.asarray(solution.residuals)
    cov_w = _starting_covariance(J)

    rng = np.random.default_rng(seed)
    position = w_best[None, :] + (np.linalg.cholesky(cov_w) @ rng.standard_normal((k, chains))).T
    # inside the clip in z, where the density is defined (sheared, z is not w)
    z_start = np.asarray(jax.vmap(coordinates.z)(jnp.asarray(position)))
    position = coordinates.w(np.clip(z_start, -Z_LIMIT + 1, Z_LIMIT - 1))
    # the chains' first density and gradient from the optimum's Jacobian (Gauss-Newton):
    # exact from their first move on, so no second compiled program holds the gradient
    r_start = r[None, :] + (position - w_best) @ J.T
    log_prior, d_log_prior = jax.vmap(jax.value_and_grad(coordinates.log_prior))(
        jnp.asarray(position)
    )
    logdensity = -0.5 * np.sum(r_start**2, axis=1) + np.asarray(log_prior)
    grad = -(r_start @ J) + np.asarray(d_log_prior)

    args = (problem.arrays()[0], problem.statics, problem.opts, problem.driven)
    step = _transition(args, coordinates, k_pad, max_doublings)
    run = run_chains(
        step,
        position,
        logdensity,
        grad,
        cov_w,
        warmup=warmup,
        draws=draws,
        target_accept=target_accept,
        seed=seed,
        progress=progress,
        label=f"NUTS, {chains} chains",
    )
    z = np.asarray(jax.vmap(coordinates.z)(jnp.asarray(run["position"].reshape(-1, k))))
    natural = _natural_np(z, np.asarray(coordinates.upper)).reshape(run["position"].shape)
    kept = ("logdensity", "divergent", "steps", "step_size", "inverse_mass")
    timings = ("seconds", "cpu_seconds", "first_seconds")
    return Posterior.from_draws(
        names=problem.names,
        fields=problem.entry_field,
        draws=natural,
        fit=fit,
        **{key: run[key] for key in kept + timings},
    )


def _coordinates(problem, bounds) -> Coordinates:
    """The sampler's coordinates from `bounds` (by field or label, as priors are), checked:
    every positive parameter needs a proper prior, Gaussian or log-uniform."""
    names, fields = problem.names, problem.entry_field
    low, high = np.zeros(len(names)), np.zeros(len(names))
    bounded = np.zeros(len(names), bool)
    for key, value in (bounds or {}).items():
        targets = [e for e, (n, f) in enumerate(zip(names, fields)) if key in (n, f)]
        if not targets:
            raise ValueError(f"bounds on {key!r}, which is not a free parameter ({names})")
        try:
            lo, hi = (float(v) for v in value)
        except (TypeError, ValueError):
            raise ValueError(f"bounds are (low, high), got {value!r} for {key!r}") from None
        if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo < hi):
            raise ValueError(f"bounds on {key!r} need 0 < low < high, got {value!r}")
        for e in targets:
            if not math.isinf(_upper(fields[e])):
                raise ValueError(
                    f"bounds (a log-uniform prior) apply to positive parameters; {names[e]} "
                    "has a bounded range, on which its prior is flat"
                )
            if names[e] in problem.priors:
                raise ValueError(f"{names[e]} has both a Gaussian prior and bounds")
            bounded[e], low[e], high[e] = True, math.log(lo), math.log(hi)
    for e, name in enumerate(names):
        if math.isinf(_upper(fields[e])) and not bounded[e] and name not in problem.priors:
            raise ValueError(
                f"{name} has no proper prior: give priors={{{name!r}: (mean, sd)}} or "
                f"bounds={{{name!r}: (low, high)}} (log-uniform); a flat prior on (0, inf) "
                "puts infinite mass where the data are silent"
            )
    upper = np.array([_upper(f) for f in fields])
    k = len(names)
    shear, centre = np.zeros((k, k)), np.zeros(k)  # unsheared until `Coordinates.sheared`
    return Coordinates(*(jnp.asarray(a) for a in (bounded, low, high, upper, shear, centre)))


def _transition(args, coordinates: Coordinates, k_pad: int, max_doublings: int):
    """The compiled transition of the fit's density (an exported program, `aot`): one for
    every fit of the same shape bucket, chain count and depth limit."""
    arrays, rest = args[0], args[1:]

    def run(inputs):
        arrays, coordinates, *state = inputs
        density = _log_density((arrays, *rest), coordinates, k_pad)
        return transition_program(density, max_doublings)(*state)

    def step(*state):
        inputs = (arrays, coordinates, *state)
        return aot.call("posterior", run, inputs, static=(rest, k_pad, max_doublings))

    return step


def _starting_covariance(J: np.ndarray) -> np.ndarray:
    """The Laplace covariance (J^T J)^-1 at the optimum, each direction's spread capped at
    `Z_SPREAD` (a parameter the data do not see, delta in water, would have it infinite)."""
    values, vectors = np.linalg.eigh(J.T @ J)
    variances = np.clip(1.0 / np.maximum(values, 1e-300), 1e-12, Z_SPREAD**2)
    return (vectors * variances) @ vectors.T


def _check_sampler(chains, warmup, draws, target_accept, max_doublings):
    def whole(value, low, name):
        if not (isinstance(value, int) and not isinstance(value, bool) and value >= low):
            raise ValueError(f"{name} must be an int >= {low}, got {value!r}")

    whole(chains, 2, "chains")  # R-hat compares chains
    whole(warmup, 20, "warmup")
    whole(draws, 10, "draws")
    whole(max_doublings, 1, "max_doublings")
    if max_doublings > 12:
        raise ValueError(f"max_doublings must be <= 12 (4096 steps), got {max_doublings}")
    if not (isinstance(target_accept, float) and 0 < target_accept < 1):
        raise ValueError(f"target_accept must be a float in (0, 1), got {target_accept!r}")
