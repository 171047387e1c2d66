"""Errors as results: what went wrong inside a compiled program, raised at the API boundary.

The error model of diffrax and optimistix. A compiled impact, drop or sweep block contains no
host callback (so JAX's persistent compilation cache can keep it, and one failing member of a
batch cannot abort the others); instead each result carries a `RESULTS` item, merged through
the phases with `RESULTS.where`, first failure first. The public functions check concrete
inputs in Python before tracing and, with `throw=True` (the default), raise `SimulationError`
on the host from the returned `result`. Under a caller's own `jit` or `vmap` nothing can be
raised: the `result` field says, member by member, which ones failed and why
(`check_result` raises for a concrete one).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from equinox._enum import EnumerationItem  # building an item from a code passed as data
from jaxtyping import Array, ArrayLike

from .ranges import FIELD_RANGES, describe_range, in_range


class RESULTS(eqx.Enumeration):
    """Why a simulation ended; `successful` unless something went wrong."""

    successful = ""
    max_steps_reached = (
        "a phase did not end on an event within max_steps (raise max_steps, or check for a "
        "grain that never reaches the plate or the rupture distance)"
    )
    time_budget_reached = "a phase did not end on an event within its time budget"
    nonfinite = "non-finite result (please report this parameter set)"
    invalid_speed = "v_in must be finite and > 0 (downwards)"
    below_film = "the release height must lie above the film (H0 > h_film)"
    no_gravity = "gravity g must be > 0 for a flight"
    invalid_height = "a fall needs a height H > 0"
    flight_max_steps = "a flight did not reach its apex or the plate within the step budget"
    # one entry per float field of Params, with its allowed range
    for _name in FIELD_RANGES:
        locals()[f"{_name}_out_of_range"] = (
            f"Params.{_name} is outside its allowed range {describe_range(_name)}"
        )
    del _name


class SimulationError(RuntimeError):
    """A simulation whose `result` is not `RESULTS.successful`; the message says why.

    `result` holds the codes (one per batch member for a batch).
    """

    def __init__(self, message: str, result=None):
        super().__init__(message)
        self.result = result


def code_of(item) -> Array:
    """The integer code of a `RESULTS` item (an array, batched like the item)."""
    return jnp.asarray(item._value, jnp.int32)


def from_code(code: ArrayLike) -> RESULTS:
    """The `RESULTS` item of an integer code (e.g. one passed through a float output)."""
    return EnumerationItem(jnp.asarray(code, jnp.int32), RESULTS)


def first_failure(*items: RESULTS) -> RESULTS:
    """Merge results: the first item that is not `successful` (elementwise)."""
    out = RESULTS.successful
    for item in reversed(items):
        out = RESULTS.where(item == RESULTS.successful, out, item)
    return out


def fail_where(pred, item: RESULTS, result: RESULTS) -> RESULTS:
    """`item` where `pred` holds and `result` has not failed yet; `result` elsewhere."""
    return RESULTS.where(pred & (result == RESULTS.successful), item, result)


def message_of(code: int) -> str:
    """The message of an integer code."""
    return RESULTS._index_to_message[int(code)]


def array_module(*xs):
    """numpy for host arrays, jax.numpy otherwise: derived properties of results computed
    on the host (tables, reports) then dispatch no small XLA programs."""
    return np if all(isinstance(x, np.ndarray | np.generic) for x in xs) else jnp


def to_host(tree):
    """A result with every array copied to numpy (reports, tables, files)."""
    return jax.tree.map(np.asarray, tree)


def is_concrete(tree) -> bool:
    return not any(isinstance(x, jax.core.Tracer) for x in jax.tree.leaves(tree))


def check_result(result: RESULTS, what: str = "impactsim") -> None:
    """Raise `SimulationError` if a concrete `result` (any batch shape) holds a failure.

    The message names the first failing member and how many failed. Traced results
    (inside a caller's `jit`) are left alone: there is nothing to raise on the host.
    """
    value = result._value
    if isinstance(value, jax.core.Tracer):
        return
    codes = np.asarray(value)
    bad = np.flatnonzero(codes.reshape(-1) != 0)
    if bad.size == 0:
        return
    first = int(codes.reshape(-1)[bad[0]])
    where = ""
    if codes.ndim:
        index = np.unravel_index(bad[0], codes.shape)
        where = f" (batch member {tuple(int(i) for i in index)}; {bad.size} of {codes.size} failed)"
    raise SimulationError(f"{what}: {message_of(first)}{where}", result)


def range_result(params) -> RESULTS:
    """`RESULTS.<field>_out_of_range` for the first traced field of `params` outside its
    range (concrete fields are checked when the `Params` is built)."""
    result = RESULTS.successful
    for name, value in params.float_fields().items():
        if isinstance(value, jax.core.Tracer):
            bad = jnp.any(~in_range(name, value))
            result = fail_where(bad, getattr(RESULTS, f"{name}_out_of_range"), result)
    return result
