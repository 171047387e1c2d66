"""`Posterior`: a sampler's draws with their diagnostics, intervals and report."""

from __future__ import annotations

import math

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from .fit_result import FitResult

RHAT_GOOD = 1.01  # Vehtari et al. (2021): chains agree below this rank-normalized R-hat
ONE_SIGMA = math.erf(1 / math.sqrt(2))  # 0.6827: the level of a one-sigma interval


class Posterior(eqx.Module):
    """Draws from the posterior of a fit's free parameters, with their diagnostics.

    **Fields:**

    - `names`, `fields`: the free parameters' labels and `Params` fields (as in `FitResult`).
    - `draws`: natural values, shape (chains, draws, parameters).
    - `logdensity`: ln posterior (in the sampler's coordinates, up to a constant) per draw.
    - `divergent`: the transitions that ended in a divergence (their draws are suspect where
      they cluster); `steps`: leapfrog steps per transition.
    - `rhat`: rank-normalized split R-hat per parameter (Vehtari et al. 2021; < 1.01 when the
      chains agree); `ess_bulk`, `ess_tail`: effective sample sizes of the bulk and tails.
    - `step_size`, `inverse_mass`: the adapted sampler (in the unconstrained coordinates).
    - `seconds`, `cpu_seconds`: wall and process time of the transitions after the first;
      `first_seconds`: the first, its compilation included (ms when a previous process
      compiled it).
    - `fit`: the Levenberg-Marquardt `FitResult` the chains started from.

    `impactsim.plots.plot_corner` draws it.
    """

    names: tuple[str, ...] = eqx.field(static=True)
    fields: tuple[str, ...] = eqx.field(static=True)
    draws: Float[Array, "chains draws free"]
    logdensity: Float[Array, "chains draws"]
    divergent: Bool[Array, "chains draws"]
    steps: Int[Array, "chains draws"]
    rhat: Float[Array, " free"]
    ess_bulk: Float[Array, " free"]
    ess_tail: Float[Array, " free"]
    step_size: float
    inverse_mass: Float[Array, "free free"]
    seconds: float
    cpu_seconds: float
    first_seconds: float
    fit: FitResult

    @classmethod
    def from_draws(cls, *, draws, **fields) -> Posterior:
        """A `Posterior` with its diagnostics computed from `draws` (chains, draws, free)."""
        from blackjax import diagnostics

        d = jnp.asarray(draws)
        rhat = jnp.stack([diagnostics.rhat(d[..., i]) for i in range(d.shape[-1])])
        bulk = jnp.stack([diagnostics.ess_bulk(d[..., i]) for i in range(d.shape[-1])])
        tail = jnp.stack([diagnostics.ess_tail(d[..., i]) for i in range(d.shape[-1])])
        arrays = ("logdensity", "divergent", "steps", "inverse_mass")
        fields = {k: jnp.asarray(v) if k in arrays else v for k, v in fields.items()}
        return cls(draws=d, rhat=rhat, ess_bulk=bulk, ess_tail=tail, **fields)

    @property
    def num_chains(self) -> int:
        return int(self.draws.shape[0])

    @property
    def num_draws(self) -> int:
        return int(self.draws.shape[1])

    @property
    def samples(self) -> dict[str, np.ndarray]:
        """The draws by parameter label, each (chains, draws)."""
        d = np.asarray(self.draws)
        return {name: d[..., i] for i, name in enumerate(self.names)}

    @property
    def divergences(self) -> int:
        return int(np.sum(np.asarray(self.divergent)))

    @property
    def converged(self) -> bool:
        """Every R-hat below 1.01 and no divergence."""
        return bool(np.all(np.asarray(self.rhat) < RHAT_GOOD)) and self.divergences == 0

    @property
    def ess_per_second(self) -> np.ndarray:
        """Bulk effective samples per second of sampling (compilation excluded)."""
        return np.asarray(self.ess_bulk) / max(self.seconds, 1e-12)

    def _column(self, name: str) -> np.ndarray:
        if name not in self.names:
            raise KeyError(f"{name!r} is not a free parameter ({', '.join(self.names)})")
        return np.asarray(self.draws)[..., self.names.index(name)].ravel()

    def median(self, name: str) -> float:
        return float(np.median(self._column(name)))

    def interval(self, name: str, level: float = ONE_SIGMA) -> tuple[float, float]:
        """The central credible interval of `name` holding `level` of the draws (default
        0.6827, the one-sigma level, to set beside a fit's value +- stderr)."""
        if not (isinstance(level, float) and 0 < level < 1):
            raise ValueError(f"level must be a float in (0, 1), got {level!r}")
        lo, hi = np.quantile(self._column(name), [(1 - level) / 2, (1 + level) / 2])
        return float(lo), float(hi)

    def correlation(self) -> np.ndarray:
        """The posterior correlation of the parameters (of their natural values)."""
        flat = np.asarray(self.draws).reshape(-1, len(self.names))
        return np.atleast_2d(np.corrcoef(flat, rowvar=False))

    def report(self) -> str:
        """The sampler's account and, per parameter, the least-squares value beside the
        posterior median and one-sigma interval, with R-hat and effective sample sizes."""
        steps = np.asarray(self.steps)
        lines = ["[[Posterior]]"]
        lines.append("    # method             = NUTS (blackjax), forward-mode gradient")
        lines.append(f"    # chains x draws     = {self.num_chains} x {self.num_draws}")
        lines.append(f"    step size            = {self.step_size:.4g}")
        lines.append(f"    leapfrog steps       = {steps.mean():.1f} mean, {steps.max()} max")
        lines.append(f"    divergences          = {self.divergences}")
        lines.append(
            f"    sampling time        = {self.seconds:.1f} s "
            f"(first transition {self.first_seconds:.1f} s, compilation included)"
        )
        lines.append("[[Variables]]")
        width = max(len(n) for n in self.names)
        best, err = self.fit.values, self.fit.stderr
        for i, name in enumerate(self.names):
            lo, hi = self.interval(name)
            lines.append(
                f"    {name:<{width}}  LM {best[name]:.5g} +- {err[name]:.3g};  posterior "
                f"{self.median(name):.5g} [{lo:.5g}, {hi:.5g}] (68 %);  R-hat "
                f"{float(self.rhat[i]):.4f}, ESS {float(self.ess_bulk[i]):.0f} bulk, "
                f"{float(self.ess_tail[i]):.0f} tail ({self.ess_per_second[i]:.1f}/s)"
            )
        warnings = []
        bad = [n for n, r in zip(self.names, np.asarray(self.rhat)) if not r < RHAT_GOOD]
        if bad:
            warnings.append(f"R-hat >= {RHAT_GOOD} for {', '.join(bad)}: run longer chains")
        if self.divergences:
            warnings.append(
                f"{self.divergences} divergent transitions: raise target_accept (e.g. 0.9)"
            )
        if warnings:
            lines.append("[[Warnings]]")
            lines.extend(f"    {w}" for w in warnings)
        return "\n".join(lines)

    def to_xarray(self):
        """The draws as an `xarray.Dataset` with dimensions (chain, draw), one variable per
        parameter, the sampler's statistics beside them: what ArviZ reads as a posterior
        (`arviz.convert_to_inference_data(posterior.to_xarray())`)."""
        import xarray as xr

        coords = {"chain": np.arange(self.num_chains), "draw": np.arange(self.num_draws)}
        dims = ("chain", "draw")
        variables = {name: (dims, values) for name, values in self.samples.items()}
        variables["lp"] = (dims, np.asarray(self.logdensity))
        variables["diverging"] = (dims, np.asarray(self.divergent))
        variables["n_steps"] = (dims, np.asarray(self.steps))
        attrs = {
            "sampler": "NUTS (blackjax), impactsim.sample_posterior",
            **{f"rhat[{n}]": float(r) for n, r in zip(self.names, np.asarray(self.rhat))},
            **{f"ess_bulk[{n}]": float(e) for n, e in zip(self.names, np.asarray(self.ess_bulk))},
        }
        return xr.Dataset(variables, coords=coords, attrs=attrs)
