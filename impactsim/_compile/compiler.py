"""XLA options for the programs impactsim compiles itself.

On CPU, the XLA of jaxlib 0.10 (the newest for Python 3.11) has two code generators for
fused kernels: the MLIR "fusion emitters" (its default) and the older elemental LLVM
emitters (`xla_cpu_use_fusion_emitters = False`). impactsim's programs are long while loops
that XLA splits into hundreds of small kernels, and for them the older emitters compile in
60-80 % of the time (the fit's Levenberg-Marquardt program 18.5 -> 13.3 s, `jit(vmap(impact))`
5.0 -> 3.8 s) at the same or lower run time of the whole program (the bare force law alone
evaluates slower: 11.3 -> 16.5 ns per member), with results equal to ~1e-13 (last-bit
differences of `exp`, `pow`: `benchmarks/README.md` has the measurements). For a program
of your own that is no long loop, measure before you pass it. Newer jaxlib has only one
generator and refuses the option, so it is set only where this XLA accepts it.

The option applies to impactsim's own top-level programs (`impact`, `drop`, `return_map`,
the fits and the sweeps). A program you jit yourself over impactsim's functions gets it by
`jax.jit(fn, compiler_options=impactsim.compiler_options())`. An `xla_cpu_use_fusion_emitters`
in `XLA_FLAGS` is the user's choice and is left alone, and so is any other backend.
"""

from __future__ import annotations

import functools
import os

import jax

_OPTION = "xla_cpu_use_fusion_emitters"


def compiler_options() -> dict[str, bool]:
    """The XLA compile options impactsim uses for its own programs on this installation.

    **Returns:**

    `{"xla_cpu_use_fusion_emitters": False}` on the CPU backend of a jaxlib that knows the
    option (unless `XLA_FLAGS` sets it), else `{}`: a new dict each call. Pass it to
    `jax.jit(..., compiler_options=...)`.
    """
    return dict(_options())


@functools.cache
def _options() -> tuple[tuple[str, bool], ...]:
    if jax.default_backend() != "cpu" or _OPTION in os.environ.get("XLA_FLAGS", ""):
        return ()
    options = {_OPTION: False}
    try:  # ~30 ms, once per process: a jaxlib without the option refuses it here
        jax.jit(lambda x: x + 1, compiler_options=options).lower(1.0).compile()
    except Exception:  # noqa: BLE001 - jaxlib raises its own runtime error type
        return ()
    return tuple(options.items())


def jit(fn, **kwargs):
    """`jax.jit(fn, **kwargs)` with impactsim's compile options."""
    return jax.jit(fn, compiler_options=compiler_options() or None, **kwargs)
