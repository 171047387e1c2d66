"""Event location: bisection on the step in which an event fired.

diffrax hands the root finder the dense output on [tprev, tnext] and one value per event
condition (the triggered one; the others are zero, a boolean one is replaced by the distance
to tnext). Newton from tnext can walk away from the root when the event is grazing (a grain
that only just reaches s_c crosses it with almost zero slope and is falling again by the end
of the step); optimistix's bisection needs a scalar and rejects the boolean case. This
bisection sums the values, orients itself by the sign at tprev, and always converges inside
the step. Its derivative comes from the implicit function theorem (optimistix), as for any
root finder.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
import optimistix as optx
from jaxtyping import Array, Bool, PyTree, Scalar


class _State(eqx.Module):
    lower: Scalar
    upper: Scalar
    lower_positive: Bool[Array, ""]


def _summed(fn):
    def scalar_fn(y, args):
        value, aux = fn(y, args)
        return sum(jax.tree.leaves(value)), aux

    return scalar_fn


class EventBisection(optx.AbstractRootFinder):
    """Bisection of [options["lower"], options["upper"]] to width atol + rtol |t|."""

    rtol: float
    atol: float
    norm: ClassVar[Callable[[PyTree], Scalar]] = jnp.abs

    def init(self, fn, y, args, options, f_struct, aux_struct, tags) -> _State:
        lower = jnp.asarray(options["lower"], jnp.result_type(y))
        upper = jnp.asarray(options["upper"], jnp.result_type(y))
        lower_value, _ = _summed(fn)(lower, args)
        return _State(lower=lower, upper=upper, lower_positive=lower_value > 0)

    def step(self, fn, y, args, options, state: _State, tags):
        value, aux = _summed(fn)(y, args)
        same_side = (value > 0) == state.lower_positive
        lower = jnp.where(same_side, y, state.lower)
        upper = jnp.where(same_side, state.upper, y)
        return (
            lower + 0.5 * (upper - lower),
            _State(lower, upper, state.lower_positive),
            aux,
        )

    def terminate(self, fn, y, args, options, state: _State, tags):
        width = jnp.abs(state.upper - state.lower)
        return width < self.atol + self.rtol * jnp.abs(y), optx.RESULTS.successful

    def postprocess(self, fn, y, aux, args, options, state, tags, result) -> tuple[Any, ...]:
        return y, aux, {}
