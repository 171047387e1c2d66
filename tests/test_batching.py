"""`batching.run_on_active`: under vmap, the work of the active members alone, in blocks."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from impactsim._solver.batching import BLOCKS_PER_BATCH, run_on_active


def _work(active, inputs):
    """A loop whose length depends on the member (Newton for x^3 = a from x = a), and an
    integer and a vector output: what the creep's integrator returns, in miniature."""
    a, scale = inputs

    def body(carry):
        x, it = carry
        return x - (x**3 - a) / (3 * x**2), it + 1

    def going(carry):
        x, it = carry
        return active & (jnp.abs(x**3 - a) > 1e-12 * a) & (it < 100)

    x, it = jax.lax.while_loop(going, body, (a, jnp.zeros((), jnp.int32)))
    return {"root": x * scale, "iterations": it, "pair": jnp.stack([x, -x])}


def _alone(active, a, scale):
    return [
        _work(jnp.asarray(active[i]), (jnp.asarray(a[i]), jnp.asarray(scale)))
        for i in range(len(a))
    ]


@pytest.mark.parametrize("n, fraction", [(37, 0.1), (37, 0.0), (37, 1.0), (3, 0.5), (200, 0.3)])
def test_batch_equals_members_alone(n, fraction):
    rng = np.random.default_rng(n)
    a = rng.uniform(0.5, 20.0, n)
    active = rng.uniform(size=n) < fraction
    run = jax.jit(jax.vmap(lambda m, x: run_on_active(_work, m, (x, 2.0))))
    out = run(jnp.asarray(active), jnp.asarray(a))
    for i, one in enumerate(_alone(active, a, 2.0)):
        if active[i]:
            # the same iterations; values to rounding (vector and scalar code differ by an ulp)
            assert int(out["iterations"][i]) == int(one["iterations"])
            for key in ("root", "pair"):
                np.testing.assert_allclose(out[key][i], one[key], rtol=1e-14)
            assert float(out["root"][i]) == pytest.approx(2.0 * a[i] ** (1 / 3), rel=1e-12)
        else:  # not run: finite placeholders
            assert all(bool(jnp.all(jnp.isfinite(out[key][i]))) for key in one)


def test_nested_vmap_and_unbatched_operands():
    a = jnp.asarray([[1.0, 8.0, 27.0], [64.0, 125.0, 2.0]])
    active = jnp.asarray([[True, False, True], [False, True, True]])
    inner = jax.vmap(lambda m, x, s: run_on_active(_work, m, (x, s)), in_axes=(0, 0, None))
    out = jax.jit(jax.vmap(inner, in_axes=(0, 0, None)))(active, a, 3.0)
    expected = np.where(active, 3.0 * np.cbrt(a), 0.0)
    np.testing.assert_allclose(np.where(active, out["root"], 0.0), expected, rtol=1e-12)


def test_forward_derivatives_under_vmap_match_finite_differences():
    def root(x, m):
        return run_on_active(_work, m, (x, 1.0))["root"]

    a = jnp.asarray([2.0, 5.0, 11.0, 0.7])
    active = jnp.asarray([True, True, False, True])
    d = jax.jit(jax.vmap(jax.jacfwd(root)))(a, active)
    d_jvp = jax.jit(jax.vmap(lambda x, m: jax.jvp(lambda y: root(y, m), (x,), (1.0,))[1]))(
        a, active
    )
    exact = np.asarray(a) ** (-2 / 3) / 3  # d cbrt(a) / da
    for i in np.where(np.asarray(active))[0]:
        assert float(d[i]) == pytest.approx(exact[i], rel=1e-9)
        assert float(d_jvp[i]) == pytest.approx(exact[i], rel=1e-9)


def test_blocks_cover_the_batch():
    # every member active, batch sizes around a multiple of the block count
    for n in (BLOCKS_PER_BATCH - 1, BLOCKS_PER_BATCH, BLOCKS_PER_BATCH + 1, 5 * BLOCKS_PER_BATCH):
        a = jnp.linspace(1.0, 30.0, n)
        out = jax.jit(jax.vmap(lambda x: run_on_active(_work, jnp.asarray(True), (x, 1.0))))(a)
        np.testing.assert_allclose(out["root"], np.cbrt(np.asarray(a)), rtol=1e-12)


def test_under_vmap_the_loop_runs_on_gathered_blocks():
    # the rule, not the lockstep loop over the whole batch: the batch is sorted (active
    # members first) and the work's loop is batched over one block of ceil(n / 16)
    n = 64
    jaxpr = jax.make_jaxpr(jax.vmap(lambda m, x: run_on_active(_work, m, (x, 1.0))))(
        jnp.ones(n, bool), jnp.ones(n)
    )
    text = str(jaxpr)
    assert "sort" in text and "scatter" in text
    assert f"f64[{n // BLOCKS_PER_BATCH}]" in text and f"f64[{n}]" in text
