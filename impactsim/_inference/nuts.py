"""NUTS driven from the host: blackjax's kernel, one compiled transition, Stan's warmup.

Why this shape: the log-density's gradient runs the simulator's forward-mode Jacobian, the
costliest program the package compiles. One compiled transition (every chain, vmapped) is
all that holds it: the warmup's step size (dual averaging, Hoffman and Gelman 2014) and
dense mass matrix (the pooled covariance of windows of warmup draws, shrunk as Stan does)
are adapted here, on the host, between transitions, so warmup and sampling reuse the one
program and the adaptation costs no compilation. A transition is ~0.1 s of simulator work,
so the host loop's dispatch (~1 ms) is free.

The transition is generic: `transition_program` takes any `value_and_grad(position)`, so
the tests run the same driver on densities whose moments are known in closed form.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

DIVERGENCE = 1000.0  # an energy error beyond this ends a trajectory (Stan's threshold)
# Stan's warmup: a fast stretch (step size only) up to this fraction of it, slow windows
# (the mass matrix too) up to the second, a last fast stretch after
FAST_START, FAST_END = 0.15, 0.9


def _velocity_verlet(value_and_grad: Callable):
    """blackjax's integrator interface around `value_and_grad` (the leapfrog step): the
    gradient is the caller's (forward mode through the simulator), not `jax.grad` of a
    log-density, which reverse mode cannot take through the simulator's custom JVP."""
    from blackjax.mcmc.integrators import IntegratorState

    def build(logdensity_fn, kinetic_energy_fn):
        del logdensity_fn
        velocity = jax.grad(kinetic_energy_fn)

        def one_step(state, step_size):
            momentum = state.momentum + 0.5 * step_size * state.logdensity_grad
            position = state.position + step_size * velocity(momentum)
            logdensity, grad = value_and_grad(position)
            momentum = momentum + 0.5 * step_size * grad
            return IntegratorState(position, momentum, logdensity, grad)

        return one_step

    return build


def transition_program(value_and_grad: Callable, max_doublings: int) -> Callable:
    """One NUTS transition of every chain, as a function of arrays (for `jit` or `aot`).

    **Arguments:**

    - `value_and_grad`: `position -> (log density, its gradient)` of one chain, jax-traceable;
      a log density of -inf (outside the support, or a failed simulation) is a divergence
      and never accepted.
    - `max_doublings`: the trajectory's depth limit (at most 2^max_doublings leapfrog steps).

    **Returns:**

    `step(key, iteration, position, logdensity, grad, step_size, inverse_mass)`, `key` a raw
    uint32[2] key, `position` and `grad` of shape (chains, dim), `inverse_mass` (chains, dim,
    dim), returning the new `position`, `logdensity`, `grad` and the transitions' `accept`
    (mean Metropolis probability), `divergent` and `steps` (leapfrog steps).
    """
    from blackjax.mcmc import hmc, nuts

    kernel = nuts.build_kernel(_velocity_verlet(value_and_grad), DIVERGENCE)

    def step(key, iteration, position, logdensity, grad, step_size, inverse_mass):
        keys = jax.random.split(jax.random.fold_in(key, iteration), position.shape[0])

        def one(key, position, logdensity, grad, step_size, inverse_mass):
            state = hmc.HMCState(position, logdensity, grad)
            new, info = kernel(key, state, None, step_size, inverse_mass, max_doublings)
            return {
                "position": new.position,
                "logdensity": new.logdensity,
                "grad": new.logdensity_grad,
                "accept": info.acceptance_rate,
                "divergent": info.is_divergent,
                "steps": info.num_integration_steps,
            }

        return jax.vmap(one)(keys, position, logdensity, grad, step_size, inverse_mass)

    return step


class _DualAveraging:
    """The step size's dual averaging (Hoffman and Gelman 2014, section 3.2.1), on the host,
    one step size for all chains (their mean acceptance: a steadier signal than one chain's)."""

    def __init__(self, step_size: float, target: float, t0=10.0, gamma=0.05, kappa=0.75):
        self.target, self.t0, self.gamma, self.kappa = target, t0, gamma, kappa
        self.restart(step_size)

    def restart(self, step_size: float):
        self.mu = np.log(10.0 * step_size)
        self.m, self.h_bar, self.log_step, self.log_step_bar = 0, 0.0, np.log(step_size), 0.0

    def update(self, accept: float) -> float:
        self.m += 1
        w = 1.0 / (self.m + self.t0)
        self.h_bar = (1 - w) * self.h_bar + w * (self.target - accept)
        self.log_step = self.mu - np.sqrt(self.m) / self.gamma * self.h_bar
        eta = self.m**-self.kappa
        self.log_step_bar = eta * self.log_step + (1 - eta) * self.log_step_bar
        return float(np.exp(self.log_step))

    @property
    def final(self) -> float:
        return float(np.exp(self.log_step_bar))


def shrunk_covariance(draws: np.ndarray) -> np.ndarray:
    """The inverse mass matrix from warmup draws (n, dim): their covariance shrunk towards
    1e-3 I with weight 5 / (n + 5), as Stan regularises its windowed estimate."""
    n, dim = draws.shape
    cov = np.cov(draws, rowvar=False).reshape(dim, dim)
    return (n / (n + 5.0)) * cov + 1e-3 * (5.0 / (n + 5.0)) * np.eye(dim)


def warmup_windows(warmup: int) -> tuple[int, ...]:
    """The warmup iterations after which the mass matrix is re-estimated: Stan's schedule
    (a fast stretch of 15 %, slow windows doubling in length, a last fast 10 %), with the
    windows' ends as cumulative iteration counts."""
    start, end = int(FAST_START * warmup), int(FAST_END * warmup)
    ends, length, at = [], max(end - start, 1) // 7, start  # windows of 1, 2, 4 parts
    for parts in (1, 2):
        at += parts * length
        ends.append(at)
    ends.append(end)
    return tuple(e for e in ends if start < e <= end)


def run_chains(
    step: Callable,
    position: np.ndarray,
    logdensity: np.ndarray,
    grad: np.ndarray,
    inverse_mass: np.ndarray,
    *,
    warmup: int,
    draws: int,
    target_accept: float,
    step_size: float = 0.5,
    seed: int = 0,
    progress: bool = False,
    label: str = "posterior",
) -> dict:
    """Warmup, then `draws` transitions of every chain, through `step` (`transition_program`
    compiled), from `position` (chains, dim) with its log density and gradient.

    Returns a dict of numpy arrays: `position` (chains, draws, dim), `logdensity`,
    `divergent`, `steps` (chains, draws), `accept_warmup` (warmup,), and the adapted
    `step_size`, `inverse_mass`, with `seconds` and `cpu_seconds` (wall and process time
    of all transitions but the first),
    `first_seconds` (the first, compilation included).
    """
    chains, dim = position.shape
    state = (jnp.asarray(position), jnp.asarray(logdensity), jnp.asarray(grad))
    averaging = _DualAveraging(step_size, target_accept)
    windows = warmup_windows(warmup)
    window_start = int(FAST_START * warmup)
    key = jax.random.key_data(jax.random.key(seed))
    kept = {k: [] for k in ("position", "logdensity", "divergent", "steps")}
    warm_positions, warm_accept = [], []
    first_seconds, t_start, cpu_start = 0.0, time.perf_counter(), time.process_time()
    report_every = max((warmup + draws) // 10, 1)
    mass = jnp.broadcast_to(jnp.asarray(inverse_mass), (chains, dim, dim))
    for it in range(warmup + draws):
        t0 = time.perf_counter()
        out = step(
            key,
            jnp.asarray(it),
            *state,
            jnp.full(chains, step_size),
            mass,
        )
        state = (out["position"], out["logdensity"], out["grad"])
        accept = np.asarray(out["accept"])
        if it == 0:
            first_seconds = time.perf_counter() - t0
            t_start, cpu_start = time.perf_counter(), time.process_time()
        if it < warmup:
            warm_accept.append(float(np.mean(accept)))
            warm_positions.append(np.asarray(out["position"]))
            step_size = averaging.update(float(np.mean(accept)))
            if it + 1 in windows:  # a slow window ends: its draws give the mass matrix
                pooled = np.concatenate(warm_positions[window_start:])
                mass = jnp.broadcast_to(jnp.asarray(shrunk_covariance(pooled)), (chains, dim, dim))
                averaging.restart(step_size)
                window_start = it + 1
            if it + 1 == warmup:
                step_size = averaging.final
        else:
            for name in kept:
                kept[name].append(np.asarray(out[name]))
        if progress and ((it + 1) % report_every == 0 or it + 1 == warmup + draws):
            phase = "warmup" if it < warmup else "sampling"
            print(
                f"\r{label}: {it + 1}/{warmup + draws} transitions ({phase}), "
                f"step size {step_size:.3g}",
                end="" if it + 1 < warmup + draws else "\n",
                file=sys.stderr,
                flush=True,
            )
    result = {k: np.stack(v, axis=1) for k, v in kept.items()}
    result.update(
        accept_warmup=np.asarray(warm_accept),
        step_size=step_size,
        inverse_mass=np.asarray(mass[0]),
        seconds=time.perf_counter() - t_start,
        cpu_seconds=time.process_time() - cpu_start,
        first_seconds=first_seconds,
    )
    return result
