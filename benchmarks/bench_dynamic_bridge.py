"""The dynamic bridge's cost against the static bridge's, in one run (ratios: the machine is
shared). A batch of impacts of the paper's bead over a range of speeds, through
`jax.jit(jax.vmap(impact))`: the first call (trace + compile, or a load from the persistent
cache) and the best of alternating rounds per impact, for `bridge="static"` (the fused phase
machine) and `bridge="dynamic"` (its phases one integration each).

    python benchmarks/bench_dynamic_bridge.py [--n 2000] [--rounds 3]
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=2000, help="impacts per batch")
    parser.add_argument("--rounds", type=int, default=3, help="alternating timed rounds")
    args = parser.parse_args(argv)

    import impactsim as im

    speeds = jnp.linspace(0.3, 1.5, args.n)
    models = {"static": im.Params(), "dynamic": im.Params(bridge="dynamic")}
    run = jax.jit(jax.vmap(im.impact, in_axes=(None, 0)))
    first, best, steps = {}, {name: float("inf") for name in models}, {}
    for name, params in models.items():
        start = time.perf_counter()
        out = run(params, speeds)
        out.v_out.block_until_ready()
        first[name] = time.perf_counter() - start
        steps[name] = float(out.num_steps.mean())
    for _ in range(args.rounds):
        for name, params in models.items():
            start = time.perf_counter()
            run(params, speeds).v_out.block_until_ready()
            best[name] = min(best[name], time.perf_counter() - start)
    print(f"{args.n} impacts of the paper's bead, 0.3-1.5 m/s, best of {args.rounds} rounds")
    for name in models:
        print(
            f"  {name:8s} first call {first[name]:6.1f} s, "
            f"{best[name] / args.n * 1e6:7.1f} us per impact, {steps[name]:5.1f} steps"
        )
    print(f"dynamic / static: time per impact {best['dynamic'] / best['static']:.2f}x")


if __name__ == "__main__":
    main()
