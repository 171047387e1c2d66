"""Work that only a few members of a batch need, run on those members alone.

Why: under `vmap` a while loop runs in lockstep, as long as its slowest member and for every
member, selecting the results of the ones that are done. A loop that only a few members run
(the stiff creep through a film: ~40 steps of ~40 field evaluations each, for 1 % of a sweep)
then costs the whole batch as if every member ran it. `run_on_active` gives such a loop a
batching rule of its own (`jax.custom_batching.custom_vmap`): the active members are gathered
into blocks of a fixed size, the loop runs on one block at a time (as many blocks as there
are active members, none if there are none), and the results are scattered back.

Forward-mode derivatives go through it (JAX differentiates the rule); reverse mode only
where the caller puts a custom JVP around it, as `impact` does (`autodiff.jacobian_jvp`).
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Bool, PyTree

# A batch of N runs the work in blocks of ceil(N / BLOCKS_PER_BATCH) members: 1 % of active
# members costs a 32nd of the batch's loop; a batch where every member is active runs 32
# blocks, the same work in total, each block long enough that the per-operation overhead
# of a small loop stays small (N = 10^4: 313 members a block). At 16 blocks, 1 % creeping
# cost a batch of 10^4 2.08x one without a film (benchmarks/README.md).
BLOCKS_PER_BATCH = 32


def run_on_active(
    fn: Callable[[Bool[Array, ""], PyTree], PyTree], active: Bool[ArrayLike, ""], operands: PyTree
) -> PyTree:
    """`fn(active, operands)`, which must do nothing costly where `active` is False (and
    still return finite values there, which are not used); under `vmap`, run only on the
    active members, in blocks.

    `fn` must not close over traced values: pass them in `operands`.
    """

    @jax.custom_batching.custom_vmap
    def call(active, operands):
        return fn(active, operands)

    @call.def_vmap
    def rule(axis_size, in_batched, active, operands):
        if not any(jax.tree.leaves(in_batched)):
            # nothing batched at this level (jacfwd's map over its tangents, which JAX
            # differentiates the rule under): one member's work, not batched
            out = fn(active, operands)
            return out, jax.tree.map(lambda _: False, out)
        active_batched, operands_batched = in_batched

        def at_front(x, batched):
            return x if batched else jnp.broadcast_to(x, (axis_size,) + jnp.shape(x))

        active = at_front(active, active_batched)
        operands = jax.tree.map(at_front, operands, operands_batched)
        out = _in_blocks(fn, axis_size, active, operands)
        return out, jax.tree.map(lambda _: True, out)

    return call(active, operands)


def _in_blocks(fn, n: int, active, operands):
    block = -(-n // BLOCKS_PER_BATCH)
    n_blocks_max = -(-n // block)
    # the active members first, in their order; the index n past the end pads the last
    # block (gathers clamp it, scatters drop it)
    order = jnp.argsort(~active, stable=True)
    order = jnp.concatenate([order, jnp.full(n_blocks_max * block - n, n, order.dtype)])
    count = jnp.sum(active)
    blocks = (count + block - 1) // block

    def one_block(carry):
        i, out = carry
        index = jax.lax.dynamic_slice(order, (i * block,), (block,))
        used = i * block + jnp.arange(block) < count
        taken = jax.tree.map(lambda x: jnp.take(x, index, axis=0, mode="clip"), operands)
        result = jax.vmap(fn)(used, taken)

        def put(o, r):
            keep = jnp.reshape(used, (block,) + (1,) * (r.ndim - 1))
            old = jnp.take(o, index, axis=0, mode="clip")
            return o.at[index].set(jnp.where(keep, r, old), mode="drop")

        return i + 1, jax.tree.map(put, out, result)

    # one member's output shapes (not a trace of the work batched over all n members)
    shapes = jax.eval_shape(fn, active[0], jax.tree.map(lambda x: x[0], operands))
    zeros = jax.tree.map(lambda s: jnp.zeros((n,) + s.shape, s.dtype), shapes)
    return jax.lax.while_loop(lambda c: c[0] < blocks, one_block, (0, zeros))[1]
