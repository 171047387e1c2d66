"""Fitting the apex sequences of whole drops as chains of the model's return map.

A return-map fit (`fit_return_map`) regresses each measured E_{n+1} on a measured E_n taken
as exact. But E_n is measured as noisily as E_{n+1}, and consecutive pairs share an energy:
the pairwise fit ignores half of the noise and the correlation of its residuals, so its
errors are optimistic (and its slope attenuated, the errors-in-variables bias).

`fit_apex_chain` fits the measured apex energies E_0, E_1, ... of each drop as a chain:
the true energies are latent, linked by the model, E_{k+1} = R(E_k) (a bounce of `drop`:
fall, impact, rise), from each drop's true first apex E_0, a nuisance parameter fitted with
the physics (labelled `"E0[name]"`). Every measured energy is then one residual,
(R^k(E_0) - E_k) / sigma_k, counted once. The model is deterministic between apexes (no
process noise): a drop is the model's drop released from rest at E_0 / (m g).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int

from .._core.results import RESULTS
from .._experiment.drop import DropOptions, check_drop_params, check_options, drop_program
from .._model.machine import may_creep
from .._model.params import FIELD_RANGES, Params
from .._solver.options import SolverOptions, solver_options
from .coordinates import FIELDS, _natural, _upper, field_values, free_fields, pick, priors_on
from .fit_problem import AbstractOneSetProblem
from .fit_result import FitResult, _finish
from .fitting import DEFAULT_FREE
from .least_squares import _solve, residual_noise
from .problem import driven_fields

BOUNCE_BUCKET = 4  # simulated bounces per drop are padded to a multiple of this
DROP_BUCKET = 2  # drops are padded to a multiple of this (one compilation per bucket)
FIRST_APEX = "E0"  # the nuisance entry of each drop: its true first apex energy


def first_apex_label(name: str) -> str:
    """The label of drop `name`'s first-apex entry in a chain fit (`"E0[name]"`)."""
    return f"{FIRST_APEX}[{name}]"


class ApexSequence(eqx.Module):
    """The measured apex energies of one drop, in order, with their standard errors.

    **Arguments:**

    - `E`: apex energies E_0, E_1, ... of consecutive bounces [J], 1-D, > 0, finite, at
      least 2 (the capture, if seen, is not an apex: leave it out).
    - `sigma`: `None` (one unknown noise for all the data), or the standard error of each
      energy [J]: a scalar for all of them or one per energy, > 0.
    - `comment`: provenance, e.g. `"SYNTHETIC: ..."`.
    """

    E: np.ndarray = eqx.field(converter=lambda x: np.asarray(x, np.float64))
    sigma: np.ndarray | None = eqx.field(
        default=None, converter=lambda x: None if x is None else np.asarray(x, np.float64)
    )
    comment: str = eqx.field(static=True, default="")

    def __check_init__(self):
        E = self.E
        if E.ndim != 1 or E.size < 2:
            raise ValueError(f"ApexSequence.E must be 1-D with at least 2 apexes, got {E.shape}")
        bad = np.flatnonzero(~(np.isfinite(E) & (E > 0)))
        if bad.size:
            i = int(bad[0])
            raise ValueError(f"ApexSequence.E[{i}] = {float(E[i])!r} J must be finite and > 0")
        if self.sigma is not None:
            sigma = self.sigma
            if sigma.shape not in ((), E.shape):
                raise ValueError(
                    f"ApexSequence.sigma has shape {sigma.shape}; give one value or one per "
                    f"energy ({E.shape})"
                )
            if not np.all(np.isfinite(sigma) & (sigma > 0)):
                raise ValueError(f"ApexSequence.sigma must be finite and > 0, got {sigma}")

    def __len__(self) -> int:
        return int(self.E.size)

    @property
    def errors(self) -> np.ndarray | None:
        """`sigma` as one value per energy (None without sigma)."""
        return None if self.sigma is None else np.broadcast_to(self.sigma, self.E.shape) * 1.0


class _ChainArrays(eqx.Module):
    E: Float[Array, "drops apexes"]
    weight: Float[Array, "drops apexes"]  # 1 / sigma; 0 on padding
    order: Int[Array, " rows"]  # the measured cells first, in drop order, then the padding
    base: Float[Array, " fields"]
    entry_of: Int[Array, " fields"]  # free entry of each field (-1: fixed)
    first_base: Float[Array, " drops"]  # E_0 where fixed (and of padding drops)
    first_entry: Int[Array, " drops"]  # free entry of each drop's E_0 (-1: fixed)
    upper: Float[Array, " entries"]
    prior_mean: Float[Array, " entries"]
    prior_inv_sd: Float[Array, " entries"]


def chain_model(params: Params, E0, bounces: int, opts: DropOptions):
    """The apex energies E_0, R(E_0), ..., R^bounces(E_0) of drops from first apexes `E0`
    (1-D), NaN where a simulation failed: `drop_program` released from rest at E_0 / (m g)
    (an apex is a state of rest in the vertical), vmapped over the drops."""

    def one(first):
        result = drop_program(params, first / params.weight, bounces, opts)
        return jnp.where(result.result == RESULTS.successful, result.E, jnp.nan)

    return jax.vmap(one)(E0)


def _chain_residuals(z, args):
    arrays, statics, opts, bounces, driven = args
    natural = _natural(z, arrays.upper)
    params = Params(**field_values(natural, arrays.entry_of, arrays.base, driven), **statics)
    first = pick(arrays.first_entry, natural, arrays.first_base)
    model = chain_model(params, first, bounces, opts)
    cells = jnp.where(arrays.weight > 0, arrays.weight * (model - arrays.E), 0.0)
    prior = (natural - arrays.prior_mean) * arrays.prior_inv_sd
    return jnp.concatenate([jnp.reshape(cells, -1)[arrays.order], prior])


@eqx.filter_jit
def _jacobian_jit(z, args):
    return jax.jacfwd(_chain_residuals)(z, args)


@dataclasses.dataclass(eq=False)  # hashable by identity: a FitResult holds it as static
class _ChainProblem(AbstractOneSetProblem):
    """A chain fit in host terms (the interface `FitResult` and `_finish` use)."""

    drops: dict[str, ApexSequence]
    params: dict[str, Params]  # {"drops": the base Params}
    names: tuple[str, ...]
    entry_field: tuple[str, ...]
    priors: dict
    opts: DropOptions
    scale: float  # the common scale of the residuals without sigma [J]
    tol: float
    max_steps: int
    absolute_sigma: bool = True
    no_gradient_message = (
        "the model does not respond to the free parameters at the point reached (it may "
        "capture every drop before its measured apexes): start nearer the data"
    )
    set_name = "drops"

    @property
    def data(self) -> dict:
        return {"drops": dict(self.drops)}

    @property
    def bounces(self) -> int:
        longest = max(len(d) for d in self.drops.values())
        return -(-(longest - 1) // BOUNCE_BUCKET) * BOUNCE_BUCKET

    def _shape(self) -> tuple[int, int]:
        return -(-len(self.drops) // DROP_BUCKET) * DROP_BUCKET, self.bounces + 1

    def num_points(self) -> int:
        return sum(len(d) for d in self.drops.values())

    def padded_points(self) -> int:
        rows, cols = self._shape()
        return rows * cols

    def _sigmas(self) -> list[np.ndarray]:
        return [
            np.full(len(d), self.scale) if d.sigma is None else d.errors
            for d in self.drops.values()
        ]

    def arrays(self, held: Mapping[str, float] | None = None):
        held = dict(held or {})
        rows, cols = self._shape()
        E, weight = np.zeros((rows, cols)), np.zeros((rows, cols))
        drops = list(self.drops.values())
        for i, (d, sigma) in enumerate(zip(drops, self._sigmas())):
            E[i, : len(d)], weight[i, : len(d)] = d.E, 1.0 / sigma
        measured = weight.reshape(-1) > 0
        order = np.r_[np.flatnonzero(measured), np.flatnonzero(~measured)]
        p = self.params["drops"]
        base = np.array([float(getattr(p, f)) for f in FIELDS])
        entry_of = np.full(len(FIELDS), -1, np.int64)
        first_base = np.full(rows, drops[0].E[0])
        first_base[: len(drops)] = [d.E[0] for d in drops]
        first_entry = np.full(rows, -1, np.int64)
        k_pad = self.padded_entries()
        free = np.zeros(k_pad, bool)
        upper = np.full(k_pad, np.inf)
        prior_mean, prior_inv_sd = np.zeros(k_pad), np.zeros(k_pad)
        labels = [first_apex_label(name) for name in self.drops]
        for e, name in enumerate(self.names):
            upper[e] = _upper(self.entry_field[e])
            drop = labels.index(name) if name in labels else None
            if name in held:
                if drop is None:
                    base[FIELDS.index(name)] = held[name]
                else:
                    first_base[drop] = held[name]
                continue
            free[e] = True
            if drop is None:
                entry_of[FIELDS.index(name)] = e
            else:
                first_entry[drop] = e
            if name in self.priors:
                prior_mean[e] = self.priors[name].mean
                prior_inv_sd[e] = 1.0 / self.priors[name].sd
        arrays = _ChainArrays(
            *(jnp.asarray(a) for a in (E, weight, order, base, entry_of)),
            *(jnp.asarray(a) for a in (first_base, first_entry, upper, prior_mean)),
            jnp.asarray(prior_inv_sd),
        )
        return arrays, free

    def _residual_args(self, held=None) -> tuple:
        """`_chain_residuals`' arguments: the arrays, then what the program is compiled for."""
        arrays, _ = self.arrays(held)
        return arrays, self.statics, self.opts, self.bounces, driven_fields(self.entry_field)

    def solve(self, z0, held=None):
        args = self._residual_args(held)
        arrays = args[0]
        floor = residual_noise(self.opts.solver.rtol, arrays.E, arrays.weight)
        tol = jnp.asarray(max(self.tol, floor), jnp.float64)
        return _solve(_chain_residuals, jnp.asarray(z0), args, tol, self.max_steps)

    def jacobian(self, z) -> np.ndarray:
        """d residuals / dz of the measured energies at `z` (a row per energy, a column per
        free entry): the Fisher information of the chain, without a solve (`design`)."""
        J = np.asarray(_jacobian_jit(jnp.asarray(z), self._residual_args()))
        return J[: self.num_points(), : len(self.names)]

    def model_values(self, data_residuals):
        data = np.concatenate([d.E for d in self.drops.values()])
        return data_residuals * np.concatenate(self._sigmas()) + data

    def fitted(self, best, model):
        changes = {n: float(v) for n, v in zip(self.names, best) if n in FIELD_RANGES}
        cuts = np.cumsum([len(d) for d in self.drops.values()])[:-1]
        by_drop = dict(zip(self.drops, (jnp.asarray(m) for m in np.split(model, cuts))))
        return {"drops": self.params["drops"].replace(**changes)}, {"drops": by_drop}


def _as_drops(drops) -> dict[str, ApexSequence]:
    if isinstance(drops, ApexSequence) or (
        not isinstance(drops, Mapping)
        and np.ndim(drops) == 1
        and len(drops) > 0
        and np.isscalar(drops[0])
    ):
        drops = [drops]
    if not isinstance(drops, Mapping):
        drops = {f"drop{i}": d for i, d in enumerate(drops)}
    out = {str(k): d if isinstance(d, ApexSequence) else ApexSequence(d) for k, d in drops.items()}
    if not out:
        raise ValueError("fit_apex_chain needs at least one drop")
    with_sigma = {d.sigma is not None for d in out.values()}
    if len(with_sigma) > 1:
        raise ValueError("give sigma for every drop or for none")
    return out


def fit_apex_chain(
    drops,
    params: Params | None = None,
    free: Sequence[str] = DEFAULT_FREE,
    *,
    priors: Mapping | None = None,
    start: Mapping[str, float] | None = None,
    profiles: Sequence[str] = (),
    tol: float = 1e-8,
    fit_steps: int = 200,
    solver: SolverOptions | None = None,
) -> FitResult:
    """Fit `Params` fields to the measured apex sequences of drops, each as a chain of the
    model's bounces from its own (fitted) first apex: errors in both coordinates of the
    return map, each measured energy counted once.

    **Arguments:**

    - `drops`: one drop's apex energies [J] (an `ApexSequence`, or a 1-D array), or several:
      a sequence or a mapping `{name: ApexSequence | array}`. A drop's first apex E_0 is
      fitted as a nuisance parameter, labelled `"E0[name]"` (`"E0[drop0]"`, ...).
    - `params`: starting and fixed values (default `Params()`).
    - `free`: the fields to fit.
    - `priors`, `start`, `profiles`, `tol`, `fit_steps`, `solver`: as for
      `fit_return_map` (`start` and `priors` may name the `E0[...]` entries too).

    Without sigma every energy weighs alike (one unknown noise) and the errors are scaled by
    the reduced chi^2. Each drop is simulated for as many bounces as the longest has (padded to
    a multiple of 4): a drop the model captures before its last measured apex misfits there.

    **Returns:**

    A `FitResult`; its `model["drops"]` holds the fitted chain of each drop.
    """
    problem, z0 = chain_problem(drops, params, free, priors, start, tol, fit_steps, solver)
    result = _finish(problem, problem.solve(z0), z0)
    for name in profiles:
        result.profile(name)
    return result


def chain_problem(
    drops, params, free, priors=None, start=None, tol=1e-8, fit_steps=200, solver=None
) -> tuple[_ChainProblem, np.ndarray]:
    """The chain fit's problem and its start z0, checked (`fit_apex_chain`, `design`)."""
    params = Params() if params is None else params
    if not isinstance(params, Params):
        raise TypeError(f"params must be impactsim.Params, got {type(params).__name__}")
    check_drop_params(params)
    free = free_fields(free)
    drops = _as_drops(drops)
    firsts = tuple(first_apex_label(name) for name in drops)
    names = free + firsts
    n = sum(len(d) for d in drops.values())
    if n <= len(names):
        raise ValueError(
            f"{n} apex energies cannot fix {len(names)} free parameters ({len(free)} fields "
            f"and one first apex per drop)"
        )
    prior_by_name = priors_on(priors, names)
    absolute = next(iter(drops.values())).sigma is not None
    scale = float(np.mean(np.concatenate([d.E for d in drops.values()])))
    creep = "h_film" in free or may_creep(params)
    problem = _ChainProblem(
        drops=drops,
        params={"drops": params},
        names=names,
        entry_field=free + (FIRST_APEX,) * len(drops),
        priors=prior_by_name,
        opts=check_options(params, solver_options(solver), "auto", creep=creep),
        scale=scale,
        tol=tol,
        max_steps=fit_steps,
        absolute_sigma=absolute,
    )
    start_values = {n: float(getattr(params, n)) for n in free}
    start_values.update({label: float(d.E[0]) for label, d in zip(firsts, drops.values())})
    return problem, problem.z_start(start_values, start)
