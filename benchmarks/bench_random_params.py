"""How many valid parameter sets an impact finishes: a seeded draw over wide physical ranges.

Each set goes through `jax.jit(impact)` (one program, the parameters as inputs) with
`throw=False`; the table counts the result codes, with and without a liquid film, and the
impacts whose energy ledger is open by more than 1e-8 of E_in. The ranges (log-uniform
unless stated): R 10 um-10 mm, rho 500-20000 kg/m^3, E_star 1e7-4e11 Pa, eps 0.05-1, gamma
0.005-0.5 N/m, theta 0-1.5 rad (uniform), Vt 0 (a fifth) or 1e-4-2, eta 1e-4-1 Pa s, delta
1 nm-100 um, h_film 0 (half) or 0.1-100 um, v_in 1 mm/s-20 m/s.

    python benchmarks/bench_random_params.py [--n 400] [--seed 0]
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def draw(n: int, seed: int) -> tuple[dict, np.ndarray]:
    rng = np.random.default_rng(seed)

    def log_uniform(lo, hi):
        return np.exp(rng.uniform(np.log(lo), np.log(hi), n))

    fields = dict(
        R=log_uniform(1e-5, 1e-2),
        rho=log_uniform(500, 2e4),
        E_star=log_uniform(1e7, 4e11),
        eps=log_uniform(0.05, 1),
        gamma=log_uniform(5e-3, 0.5),
        theta=rng.uniform(0, 1.5, n),
        Vt=np.where(rng.uniform(size=n) < 0.2, 0.0, log_uniform(1e-4, 2)),
        eta=log_uniform(1e-4, 1),
        delta=log_uniform(1e-9, 1e-4),
        h_film=np.where(rng.uniform(size=n) < 0.5, 0.0, log_uniform(1e-7, 1e-4)),
    )
    return fields, log_uniform(1e-3, 20)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=400)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    import jax
    import jax.numpy as jnp

    import impactsim as im
    from impactsim.results import RESULTS, code_of, message_of

    fields, speeds = draw(args.n, args.seed)
    run = jax.jit(lambda f, v: im.impact(im.Params(**f), v, throw=False))
    codes, ledger = np.zeros(args.n, int), np.full(args.n, np.nan)
    start = time.perf_counter()
    for i in range(args.n):
        out = run({k: jnp.asarray(x[i]) for k, x in fields.items()}, jnp.asarray(speeds[i]))
        codes[i] = int(code_of(out.result))
        if codes[i] == int(code_of(RESULTS.successful)):
            ledger[i] = abs(float(out.ledger_residual))
    elapsed = time.perf_counter() - start
    film = fields["h_film"] > 0
    print(f"{args.n} parameter sets (seed {args.seed}), {film.sum()} with a film: {elapsed:.1f} s")
    print(f"  {'result':<64}{'all':>6}{'film':>6}")
    for code in np.unique(codes):
        name = message_of(code) or "successful"
        print(f"  {name[:62]:<64}{np.sum(codes == code):>6}{np.sum((codes == code) & film):>6}")
    open_ledger = np.nan_to_num(ledger) > 1e-8
    print(f"  finished with the ledger open by > 1e-8 of E_in: {open_ledger.sum()}", end="")
    print(f" (max {np.nanmax(ledger):.1e})" if np.any(np.isfinite(ledger)) else "")


if __name__ == "__main__":
    main()
