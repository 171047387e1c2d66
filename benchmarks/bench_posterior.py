"""Effective samples per second: NUTS through the simulator against an emcee baseline.

The same posterior on both sides: a shipped fit (default `fits/paper-like`, SYNTHETIC water
data), its free parameters, Gaussian priors and log-uniform bounds, in the same sampler
coordinates. impactsim: `sample_posterior` (NUTS, blackjax, forward-mode gradients, the
chains vmapped in one compiled transition). Baseline: emcee's affine-invariant ensemble
(Goodman and Weare 2010), gradient-free, the usual tool of an experimentalist who samples a
model, with the package's own compiled log density (no gradient) evaluated for all walkers
at once (`vectorize=True`): the same model at its fastest, so the ratio is the samplers'.

    python benchmarks/bench_posterior.py [--fit paper-like] [--free eps,Vt]
        [--warmup 200] [--draws 300] [--walkers 16] [--emcee-steps 2000]

ESS: bulk effective sample size (rank-normalized, Vehtari et al. 2021) for NUTS; for emcee,
walkers x kept steps / its integrated autocorrelation time (emcee's estimator), the
smaller over the parameters on both sides. Time: sampling wall time, compilation excluded
(reported apart), CPU time beside it.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--fit", default="paper-like")
    parser.add_argument("--free", default="eps,Vt")
    parser.add_argument("--warmup", type=int, default=200)
    parser.add_argument("--draws", type=int, default=300)
    parser.add_argument("--chains", type=int, default=4)
    parser.add_argument("--walkers", type=int, default=16)
    parser.add_argument("--emcee-steps", type=int, default=2000)
    args = parser.parse_args(argv)

    import emcee
    import jax.numpy as jnp

    import impactsim  # noqa: F401  (float64)
    from impactsim._inference.fitfile import load_fit_file
    from impactsim._inference.posterior import _coordinates, log_density_values

    spec = load_fit_file(ROOT / "fits" / args.fit / "fit.toml")
    free = tuple(args.free.split(","))
    bounds = {k: v for k, v in spec.bounds.items() if k.split("[")[0] in free}  # or a label
    print(f"posterior of {', '.join(free)} from fits/{args.fit} (SYNTHETIC data)")

    cpu, wall = time.process_time(), time.perf_counter()
    post = spec.posterior(
        free=free, bounds=bounds, chains=args.chains, warmup=args.warmup, draws=args.draws,
        progress=False,
    )  # fmt: skip
    total_wall, total_cpu = time.perf_counter() - wall, time.process_time() - cpu
    ess_nuts = float(np.min(np.asarray(post.ess_bulk)))
    transitions = args.chains * (args.warmup + args.draws)
    print(post.report())
    print(
        f"NUTS: {ess_nuts:.0f} bulk ESS (smallest) in {post.seconds:.1f} s of sampling "
        f"({args.chains} chains x {args.warmup} + {args.draws}; first transition "
        f"{post.first_seconds:.1f} s with its compilation; CPU {post.cpu_seconds:.1f} s; "
        f"whole call {total_wall:.1f} s, "
        f"CPU {total_cpu:.1f} s, the fit included): {ess_nuts / post.seconds:.2f} ESS/s"
    )

    # the density of the posterior just sampled, no gradient, in the sampler's coordinates
    # (sheared as NUTS's were: emcee's affine invariance does not reach past the logistic)
    problem, k = post.fit._problem, len(post.names)  # entries: a global fit has more
    z_best = problem.z_start(post.fit.values)[:k]
    coordinates = _coordinates(problem, bounds).at_optimum(z_best, np.asarray(post.fit.jacobian))
    log_prob = log_density_values(problem, coordinates)
    w = coordinates.from_natural(np.asarray(post.draws).reshape(-1, k))
    rng = np.random.default_rng(0)
    # in the bulk: NUTS's draws, jittered by 1 % of their spread (a short run repeats draws,
    # and emcee refuses walkers that are not linearly independent)
    start = w[rng.choice(len(w), args.walkers, replace=len(w) < args.walkers)]
    start = start + 0.01 * (w.std(axis=0) + 1e-6) * rng.standard_normal(start.shape)
    t0 = time.perf_counter()  # compiled for the whole ensemble and for the half that each
    np.asarray(log_prob(jnp.asarray(start)))  # of emcee's stretch moves updates, before timing
    np.asarray(log_prob(jnp.asarray(start[: args.walkers // 2])))
    compile_s = time.perf_counter() - t0

    sampler = emcee.EnsembleSampler(
        args.walkers, k, lambda W: np.asarray(log_prob(jnp.asarray(W))), vectorize=True
    )
    cpu, wall = time.process_time(), time.perf_counter()
    sampler.run_mcmc(start, args.emcee_steps, progress=False)
    emcee_s, emcee_cpu = time.perf_counter() - wall, time.process_time() - cpu
    burn = args.emcee_steps // 5
    tau = sampler.get_autocorr_time(discard=burn, quiet=True)
    ess_emcee = float(np.min(args.walkers * (args.emcee_steps - burn) / tau))
    reliable = args.emcee_steps - burn > 50 * float(np.max(tau))
    print(
        f"emcee: {ess_emcee:.0f} ESS (smallest; tau {', '.join(f'{t:.1f}' for t in tau)} "
        f"steps{'' if reliable else ', fewer than 50 tau: an estimate'}) in {emcee_s:.1f} s "
        f"({args.walkers} walkers x {args.emcee_steps} steps, CPU {emcee_cpu:.1f} s; "
        f"its density compiled in {compile_s:.1f} s): {ess_emcee / emcee_s:.2f} ESS/s"
    )
    nuts_rate, emcee_rate = ess_nuts / post.seconds, ess_emcee / emcee_s
    print(
        f"ESS/s, NUTS / emcee: {nuts_rate / emcee_rate:.2f} by wall clock, "
        f"{(ess_nuts / post.cpu_seconds) / (ess_emcee / emcee_cpu):.2f} by CPU time (sampling "
        f"only, both sides); density evaluations: "
        f"NUTS {int(np.sum(np.asarray(post.steps)))} + warmup of {transitions} transitions, "
        f"emcee {args.walkers * args.emcee_steps}"
    )
    if not math.isfinite(nuts_rate / emcee_rate):
        sys.exit(1)


if __name__ == "__main__":
    main()
