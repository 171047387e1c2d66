"""Where a cold fit's time goes: trace, lower, compile and run its residuals and Jacobian.

The program every Levenberg-Marquardt step of `impactsim fit fits/paper-like/fit.toml`
evaluates (16 padded points, eps, Vt and delta free): the residuals and their Jacobian by
`jax.linearize`, as optimistix computes them, in a fresh process with the compilation cache
off, and beside it the residuals alone; each compiled with impactsim's own options
(`impactsim.compiler_options()`) and, where this jaxlib has a second code generator, with
its default one:

    python benchmarks/bench_fit_program.py [--repeats 7] [--generator both|package|default]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

os.environ["IMPACTSIM_CACHE_DIR"] = "off"

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from impactsim import SolverOptions, compiler_options  # noqa: E402
from impactsim._inference.fitfile import load_fit_file  # noqa: E402
from impactsim._inference.problem import _build_problem, _residuals

FIT_FILE = Path(__file__).resolve().parent.parent / "fits" / "paper-like" / "fit.toml"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument(
        "--generator",
        choices=("both", "package", "default"),
        default="both",
        help="compile with impactsim's options, jaxlib's default code generator, or both",
    )
    args = parser.parse_args()
    package = compiler_options()
    generators = {"package": package or None}
    if package:  # this jaxlib has a second generator: its default, for comparison
        generators["default"] = {option: True for option in package}
    if args.generator != "both":
        generators = {args.generator: generators.get(args.generator, package or None)}
    spec = load_fit_file(FIT_FILE)
    problem = _build_problem(
        spec.data, spec.params, spec.free, spec.shared, spec.priors, SolverOptions(),
        1e-8, 200,
    )  # fmt: skip
    arrays, _ = problem.arrays()
    rest = (problem.statics, problem.opts, problem.driven)
    z0 = jnp.asarray(problem.z_start(dict(zip(problem.names, (0.7, 0.1, 1e-5)))))

    def residuals(z, arrays):
        return _residuals(z, (arrays, *rest))

    def with_jacobian(z, arrays):
        r, linear = jax.linearize(lambda x: residuals(x, arrays), z)
        return r, jax.vmap(linear, out_axes=1)(jnp.eye(z.size))

    print(
        f"{FIT_FILE.parent.name}: {arrays.E_n.shape[0]} points, {z0.size} entries", file=sys.stderr
    )
    for name, fn in (("residuals", residuals), ("residuals + Jacobian", with_jacobian)):
        start = time.perf_counter()
        lowered = jax.jit(fn).lower(z0, arrays)
        traced = time.perf_counter() - start
        for generator, options in generators.items():
            start = time.perf_counter()
            compiled = lowered.compile(options)
            compile_s = time.perf_counter() - start
            jax.block_until_ready(compiled(z0, arrays))
            runs = []
            for _ in range(args.repeats):
                start = time.perf_counter()
                jax.block_until_ready(compiled(z0, arrays))
                runs.append(time.perf_counter() - start)
            print(
                f"{name:<22} trace+lower {traced:5.1f} s  {generator:<8} compile "
                f"{compile_s:5.1f} s  run {np.median(runs) * 1e3:6.2f} ms "
                f"(median of {args.repeats})"
            )


if __name__ == "__main__":
    main()
