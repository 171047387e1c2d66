"""`jacobian_jvp` and `batch_jvp`: every autodiff mode through a function that only supports
forward mode, differentiating only the inputs whose tangents are not known to be zero."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from impactsim._solver.autodiff import batch_jvp, jacobian_jvp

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


def _members(x):
    """A batch of the while-loop function above (member i reads member i only); `x["k"]`
    is an integer constant (no tangent)."""
    plain = {"a": x["a"], "b": x["b"], "c": x["c"] + 0.0 * x["k"]}
    return jax.vmap(lambda a, b, c: _loop({"a": a, "b": b, "c": c}))(
        plain["a"], plain["b"], plain["c"]
    )


def test_batch_jvp_equals_plain_forward_and_reverse_mode():
    n = 5
    x = {
        "a": jnp.linspace(0.3, 1.1, n),
        "b": jnp.linspace(-0.2, 0.4, n),
        "c": jnp.linspace(-1.5, 0.5, n),
        "k": jnp.arange(n),
    }
    wrapped = batch_jvp(_members)
    # the chain rule through a map of shared parameters into the members, as a fit's
    # free entries reach the data points: d/dz of the batch's outputs
    z = jnp.asarray([0.7, 0.2])

    def through(fn):
        return lambda z: fn({**x, "a": z[0] * x["a"], "b": z[1] + x["b"]})["z"]

    jac = jax.jacfwd(through(wrapped))(z)
    expected = jax.jacfwd(through(_members))(z)  # JAX's own JVP of the loop
    np.testing.assert_allclose(jac, expected, rtol=1e-12, atol=1e-14)
    # reverse mode works on the wrapped batch (its tangent rule is linear)
    grad = jax.grad(lambda z: jnp.sum(through(wrapped)(z) ** 2))(z)
    np.testing.assert_allclose(grad, 2 * through(_members)(z) @ expected, rtol=1e-12)
    # central differences, an independent check of both
    h = 1e-6
    fd = np.stack(
        [
            (through(_members)(z + h * e) - through(_members)(z - h * e)) / (2 * h)
            for e in np.eye(2)
        ],
        axis=1,
    )
    np.testing.assert_allclose(jac, fd, rtol=1e-6, atol=1e-9)
