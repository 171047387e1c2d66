"""Forward- and reverse-mode derivatives through solves that only support forward mode.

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

    A function with the same values whose JVP is `J @ dx`, with `J = jax.jacfwd(fn)(x)`.
    """

    @jax.custom_jvp
    def wrapped(x):
        return fn(x)

    @wrapped.defjvp
    def _jvp(primals, tangents):
        (x,), (dx,) = primals, tangents

        def value_twice(x):
            y = fn(x)
            return y, y

        jac, y = jax.jacfwd(value_twice, has_aux=True)(x)
        y_def = jax.tree.structure(y)
        jac_leaves = y_def.flatten_up_to(jac)
        dy = [_apply_jacobian(j, dx) for j in jac_leaves]
        return y, jax.tree.unflatten(y_def, dy)

    return wrapped
