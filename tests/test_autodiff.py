"""`jacobian_jvp`: every autodiff mode through a function that only supports forward mode,
differentiating only the inputs whose tangents are not known to be zero."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from impactsim.autodiff import jacobian_jvp

CALLS = []


def _loop(x):
    """A forward-only function (a while loop) of three inputs; it records which of them it
    was differentiated with respect to (a tracer of jacfwd's own JVP)."""
    a, b, c = x["a"], x["b"], x["c"]
    CALLS.append(tuple(isinstance(v, jax._src.interpreters.ad.JVPTracer) for v in (a, b, c)))

    def body(carry):
        i, y = carry
        return i + 1, y + 0.1 * jnp.sin(a * y) + b * c

    _, y = jax.lax.while_loop(lambda carry: carry[0] < 20, body, (0, jnp.asarray(1.0)))
    return {"y": y, "z": a * y}


F = jacobian_jvp(_loop)
X = {"a": jnp.asarray(0.7), "b": jnp.asarray(0.2), "c": jnp.asarray(-1.3)}


def _full_jacobian():
    h = 1e-6
    out = {}
    for k in X:
        up = _loop({**X, k: X[k] + h})
        down = _loop({**X, k: X[k] - h})
        out[k] = {o: (float(up[o]) - float(down[o])) / (2 * h) for o in ("y", "z")}
    return out


def test_derivatives_of_one_input_match_differences_and_skip_the_others():
    reference = _full_jacobian()
    CALLS.clear()
    d_y = jax.jacfwd(lambda a: F({**X, "a": a})["y"])(X["a"])
    assert float(d_y) == pytest.approx(reference["a"]["y"], rel=1e-7)
    # the Jacobian was taken with respect to `a` alone (b and c had symbolic zero tangents)
    assert (True, False, False) in CALLS and not any(call[1] or call[2] for call in CALLS)


def test_reverse_mode_and_vmap():
    reference = _full_jacobian()
    grad = jax.grad(lambda x: F(x)["z"])(X)
    for k in X:
        assert float(grad[k]) == pytest.approx(reference[k]["z"], rel=1e-6)
    batch = jax.vmap(lambda b: jax.grad(lambda b: F({**X, "b": b})["y"])(b))(
        jnp.asarray([0.2, 0.3])
    )
    one = jax.grad(lambda b: F({**X, "b": b})["y"])(jnp.asarray(0.3))
    np.testing.assert_allclose(batch[1], one, rtol=1e-12)


def test_no_live_tangent_gives_zero():
    """Inputs that are traced but carry symbolic zero tangents: no Jacobian at all."""
    CALLS.clear()
    _, tangent = jax.jvp(lambda a: F({**X, "a": jax.lax.stop_gradient(a)})["y"], (0.7,), (1.0,))
    assert float(tangent) == 0.0
    assert not any(any(call) for call in CALLS)
