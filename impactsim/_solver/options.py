"""How the impact's equations of motion are integrated: one options object for every entry
point (`impact`, `drop`, `return_map`, the fits, the sweeps), so that the defaults live in
one place and a program's options travel as one hashable static value."""

from __future__ import annotations

import math

import equinox as eqx

# "rk": the fused Dopri8 integrator, all phases in one loop (the impact's phase machine);
# "rk-phases": the same integrator phase by phase; "diffrax": phase by phase through
# `diffrax.diffeqsolve` (a second integrator to check against).
BACKENDS = ("rk", "rk-phases", "diffrax")


class SolverOptions(eqx.Module):
    """The solver's tolerances, step budget and integrator.

    **Fields:**

    - `rtol`, `atol`: tolerances of the RMS error norm on the scaled state (lengths in
      units of the phase's natural length, speeds in units of the impact speed); the
      defaults give ~1e-9 relative accuracy of the outputs.
    - `max_steps`: step budget per phase (and per integrated flight). Overdamped creep
      through a viscous film takes the stiff integrator, a few hundred steps at most.
    - `backend`: `"rk"` (the fused integrator, all phases in one loop: fast under `vmap`),
      `"rk-phases"` (the same integrator phase after phase) or `"diffrax"` (the phases
      through `diffrax.diffeqsolve`). `drop`, `return_map`, the fits and the sweeps run
      `"rk"` only.

    Every field is static: a new value means a new compiled program.
    """

    rtol: float = eqx.field(static=True, default=1e-10)
    atol: float = eqx.field(static=True, default=1e-10)
    max_steps: int = eqx.field(static=True, default=16384)
    backend: str = eqx.field(static=True, default="rk")

    def __check_init__(self):
        for name in ("rtol", "atol"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise TypeError(f"{name} must be a float, got {value!r}")
            if not (0 < value < 1 and math.isfinite(value)):
                raise ValueError(f"{name} must be a float in (0, 1), got {value!r}")
        steps = self.max_steps
        if isinstance(steps, bool) or not isinstance(steps, int):
            raise TypeError(f"max_steps must be an int, got {steps!r}")
        if steps <= 0:
            raise ValueError(f"max_steps must be a positive int, got {steps!r}")
        if self.backend not in BACKENDS:
            raise ValueError(f"backend must be one of {BACKENDS}, got {self.backend!r}")


def solver_options(solver: SolverOptions | None = None, **given) -> SolverOptions:
    """`solver` (default `SolverOptions()`) with the fields given as keywords (those not
    None) replaced: the entry points take both a `solver` and the fields as keywords."""
    if solver is None:
        solver = SolverOptions()
    elif not isinstance(solver, SolverOptions):
        raise TypeError(f"solver must be impactsim.SolverOptions, got {type(solver).__name__}")
    given = {name: value for name, value in given.items() if value is not None}
    if not given:
        return solver
    fields = {name: getattr(solver, name) for name in ("rtol", "atol", "max_steps", "backend")}
    return SolverOptions(**{**fields, **given})


def rk_only(solver: SolverOptions, entry: str) -> SolverOptions:
    """`solver`, checked to name the fused integrator (what `entry` runs)."""
    if solver.backend != "rk":
        raise ValueError(f"{entry} runs backend 'rk' only, got {solver.backend!r}")
    return solver
