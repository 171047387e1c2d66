"""The cost of one vmapped Dopri8 step: the machine's switched field against one phase's law.

The machine (`impactsim/machine.py`) evaluates one force law whose terms each member's phase
switches on and off; XLA then evaluates every term of every phase. This times 50 steps of
10^4 members in a `fori_loop`, each member with its own phase number (so nothing is folded
at compile time), against the contact law alone, alternating rounds:

    python benchmarks/bench_field.py [--n 10000] [--rounds 7]
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np

import impactsim as im
from impactsim._model import clocks, laws, machine_field, phases
from impactsim._solver.dopri8 import rk_step

STEPS = 50


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=10_000)
    parser.add_argument("--rounds", type=int, default=7)
    args = parser.parse_args()
    coef = laws.Coefficients.from_params(im.Params())
    L, V = 1e-5, 0.5

    def steps(field, args_of):
        def one(y, phase):
            field_args = args_of(phase, L * (1.0 + 0.0 * y[0]))  # L per member: not folded

            def body(_, y):
                return rk_step(field, y, 1e-6, field(y, field_args), field_args)[0]

            return jax.lax.fori_loop(0, STEPS, body, y)

        return jax.jit(jax.vmap(one))

    contact = phases.scaled_field(laws.contact_law, clocks.QuarticClock())
    runs = {
        "machine field (per-member phase)": steps(
            machine_field._field,
            lambda ph, L: (machine_field._switches(ph, L, V, coef, True), coef),
        ),
        "contact law alone": steps(
            contact, lambda ph, L: (coef, clocks.Scales.of(L, V, coef.ms), 0.0)
        ),
    }
    n = args.n
    y0 = jnp.tile(jnp.asarray([-0.1, -1.0, 0, 0, 0, 0, 0.1]), (n, 1))
    y0 = y0 * jnp.linspace(0.5, 1.5, n)[:, None]
    phase = jnp.full(n, machine_field.IN_CONTACT, jnp.int32)
    for f in runs.values():
        jax.block_until_ready(f(y0, phase))
    times = {k: [] for k in runs}
    for _ in range(args.rounds):
        for k, f in runs.items():
            t = time.perf_counter()
            jax.block_until_ready(f(y0, phase))
            times[k].append((time.perf_counter() - t) / (n * STEPS))
    names = list(runs)
    ratios = np.array(times[names[0]]) / np.array(times[names[1]])
    for k in names:
        print(f"{k:<34} {np.median(times[k]) * 1e9:6.0f} ns per member and step")
    print(
        f"ratio: median {np.median(ratios):.3f} (range {ratios.min():.3f}-{ratios.max():.3f}, "
        f"{args.rounds} alternating rounds)"
    )


if __name__ == "__main__":
    main()
