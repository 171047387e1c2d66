"""Forward- and reverse-mode derivatives through solves that only support forward mode, and
loop carries that meet JAX's transforms in one pass (`anchored`).

diffrax's `ForwardMode` adjoint differentiates through the solver's while loops in forward
mode, which is what a Jacobian with few inputs wants (an impact has 14). Reverse mode
(`jax.grad`) cannot transpose a while loop. `jacobian_jvp` gives a function a custom JVP
rule that computes the full Jacobian by forward mode and applies it as a plain matrix
product: that product is linear, so JAX can transpose it, and `grad`, `jacfwd`, `jacrev`
and `vmap` all work, with exact (discretise-then-differentiate) derivatives.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
from jax.custom_derivatives import SymbolicZero
from jaxtyping import PyTree


def _apply_jacobian(jac_leaf: PyTree, tangent: PyTree):
    # jac_leaf mirrors the input pytree; each leaf has shape out_shape + in_shape
    terms = jax.tree.map(lambda j, t: jnp.tensordot(j, t, axes=jnp.ndim(t)), jac_leaf, tangent)
    return sum(jax.tree.leaves(terms))


def jacobian_jvp(fn: Callable[[PyTree], PyTree]) -> Callable[[PyTree], PyTree]:
    """Wrap `fn(x)` (float pytrees in and out) so that every JAX autodiff mode works.

    **Arguments:**

    - `fn`: a function of one pytree of float arrays that is forward-mode differentiable.

    **Returns:**

    A function with the same values whose JVP is `J @ dx`, with `J = jax.jacfwd(fn)(x)`
    taken with respect to the leaves of `x` whose tangents are not known to be zero: a
    fit of three parameters or a sensitivity to one differentiates through three or one
    tangent, not through every input (JAX hands the rule symbolic zeros for the rest).
    """

    def rule(value, live_leaves, live_tangents):
        jac, y = jax.jacfwd(lambda v: (value(v),) * 2, has_aux=True)(live_leaves)
        y_def = jax.tree.structure(y)
        dy = [_apply_jacobian(j, live_tangents) for j in y_def.flatten_up_to(jac)]
        return y, jax.tree.unflatten(y_def, dy)

    return _with_rule(fn, rule)


def batch_jvp(fn: Callable[[PyTree], PyTree]) -> Callable[[PyTree], PyTree]:
    """Wrap a batch function `fn(x)` so that every JAX autodiff mode works, at one forward
    pass per differentiated input leaf, however large the batch.

    **Arguments:**

    - `fn`: a forward-mode differentiable function of a pytree `x` whose float leaves hold
      one value per batch member (shape `(n,)`; other leaves are constants), returning
      arrays with the same leading axis, member i depending on member i of `x` only (a
      vmapped function).

    **Returns:**

    A function with the same values whose JVP is `sum_k D_k dx_k`, with `D_k` the
    derivative of each member's output with respect to its own value of leaf k. The
    batch's Jacobian is diagonal in the members, so one JVP with the tangent 1 for every
    member of leaf k gives all of `D_k`: a fit of eps, Vt and delta over 16 points runs
    three tangents, not 48, and not one per padded free entry either. Leaves whose tangents
    are symbolic zeros are not differentiated. Why one custom JVP around the batch rather
    than one per member (`jacobian_jvp` inside `vmap`): JAX then batches the forward-mode
    program over the tangents only, where a custom JVP inside a `vmap` is batched over the
    tangents and again over the members (the fit's Jacobian traced 7.0 -> 5.4 s).
    """

    def rule(value, live_leaves, live_tangents):
        # basis k: ones for every member of live leaf k, zeros for the others
        basis = [
            jnp.eye(len(live_leaves), dtype=leaf.dtype)[:, k, None] * jnp.ones_like(leaf)
            for k, leaf in enumerate(live_leaves)
        ]
        y, per_leaf = jax.vmap(lambda b: jax.jvp(value, (live_leaves,), (b,)), out_axes=(None, 0))(
            basis
        )

        def apply(d):  # d: (live leaves, n, ...) -> sum_k d[k] dx_k
            ones = (1,) * (d.ndim - 2)
            return sum(d[k] * jnp.reshape(t, t.shape + ones) for k, t in enumerate(live_tangents))

        return y, jax.tree.map(apply, per_leaf)

    return _with_rule(fn, rule)


def _with_rule(fn, rule):
    """`fn` under a custom JVP `rule(value, live_leaves, live_tangents) -> (y, dy)`, where
    `value(live_leaves)` is `fn` of the input with its live leaves replaced (the leaves whose
    tangents are not symbolic zeros). With no live leaf the tangent is zero."""

    @jax.custom_jvp
    def wrapped(x):
        return fn(x)

    def _jvp(primals, tangents):
        (x,), (dx,) = primals, tangents
        leaves, treedef = jax.tree.flatten(x)
        d_leaves = treedef.flatten_up_to(dx)
        live = [i for i, d in enumerate(d_leaves) if not isinstance(d, SymbolicZero)]
        if not live:
            y = fn(x)
            return y, jax.tree.map(jnp.zeros_like, y)

        def value(live_leaves):
            full = list(leaves)
            for i, leaf in zip(live, live_leaves):
                full[i] = leaf
            return fn(jax.tree.unflatten(treedef, full))

        return rule(value, [leaves[i] for i in live], [d_leaves[i] for i in live])

    wrapped.defjvp(_jvp, symbolic_zeros=True)
    return wrapped


@jax.custom_jvp
def _zero_from(x):
    """0, batched and with a tangent wherever `x` is (see `anchored`)."""
    return jnp.where(jnp.isfinite(x), 0.0 * x, 0.0)


@_zero_from.defjvp
def _zero_from_jvp(primals, tangents):
    # 0 dx would be NaN where dx is infinite (d s_c / d Vt at a dry Vt = 0)
    (x,), (dx,) = primals, tangents
    return _zero_from(x), jnp.where(jnp.isfinite(dx), 0.0 * dx, 0.0)


def anchored(tree: PyTree, inputs: list) -> PyTree:
    """`tree` with every leaf made to depend on `inputs` (float arrays), its values unchanged.

    For the initial carry of a while loop. Under `vmap`, JAX batches a loop's body once per
    round of a fixpoint over which carries are batched, then once more with all of them
    batched; under `jvp`, the same over which carries have tangents. A carry that starts as
    a constant (a counter, a zero loss) costs an extra pass over the body, and with loops
    nested in loops the passes multiply. A carry that starts batched (and with a tangent)
    whenever any input is makes the first pass the last. The cost is a few operations
    before the loop, none inside it.
    """
    zero = sum(_zero_from(x) for x in inputs)
    same = zero == zero  # True

    def anchor(x):
        if jnp.issubdtype(x.dtype, jnp.floating):
            return x + zero.astype(x.dtype)
        return jnp.where(same, x, x)

    return jax.tree.map(anchor, tree)
