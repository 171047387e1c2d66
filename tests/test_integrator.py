"""The fused Dopri8 integrator on problems with known solutions: order, events, derivatives.

The impact tests check the integrator through the physics; these check it alone, on the
harmonic oscillator y'' = -omega^2 y (y(0) = 1, y'(0) = 0), whose solution, first zero
(t = pi / (2 omega)) and energy integrals are closed forms.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from impactsim._solver import dopri8
from impactsim._solver.dopri8 import rk_step
from impactsim._solver.integrator import integrate_to_event


def _oscillator(y, omega):
    # (position, velocity, q = int position^2 dt, time)
    return jnp.stack([y[1], -(omega**2) * y[0], y[0] ** 2, jnp.ones_like(y[0])])


def test_step_has_order_eight():
    """Global error at t = 6 over N fixed steps falls like N^-8 (Dopri8's order)."""
    omega, T = 1.3, 6.0
    step = jax.jit(lambda y, k, h: rk_step(_oscillator, y, h, k, omega))

    def error(n):
        y = jnp.array([1.0, 0.0, 0.0, 0.0])
        k = _oscillator(y, omega)
        for _ in range(n):
            y, _, k = step(y, k, T / n)
        return abs(float(y[0]) - np.cos(omega * T))

    errors = np.array([error(n) for n in (6, 12, 24)])  # 2e-6 .. 7e-12: above rounding
    orders = np.log2(errors[:-1] / errors[1:])
    # 8 in general; measured ~9.2 on this linear problem at these step counts
    assert np.all((orders > 7.5) & (orders < 10.0)), orders


def _first_zero(omega, rtol=1e-12):
    y0 = jnp.array([1.0, 0.0, 0.0, 0.0])
    t, y, fired, steps, ok = integrate_to_event(
        _oscillator,
        y0,
        omega,
        [lambda y, omega: y[0]],
        [False],
        jnp.zeros((), bool),
        rtol=rtol,
        atol=rtol,
        max_steps=1000,
        h0=0.1,
    )
    return t, y, fired[0], ok


def test_event_time_and_state_are_exact():
    omega = 1.3
    t, y, fired, ok = _first_zero(jnp.float64(omega))
    assert bool(fired) and bool(ok)
    np.testing.assert_allclose(float(t), np.pi / (2 * omega), rtol=1e-12)
    np.testing.assert_allclose(float(y[0]), 0.0, atol=1e-12)
    np.testing.assert_allclose(float(y[1]), -omega, rtol=1e-11)
    # the quadrature q = int cos^2(omega t) dt = pi / (4 omega) and the clock t itself
    np.testing.assert_allclose(float(y[2]), np.pi / (4 * omega), rtol=1e-11)
    np.testing.assert_allclose(float(y[3]), float(t), rtol=1e-13)


def _event_time_and_speed(omega):
    t, y, _, _ = _first_zero(omega)
    return t, y[1]


@pytest.mark.parametrize("omega", [0.7, 2.0])
def test_event_time_derivative_is_the_implicit_one(omega):
    """d t* / d omega = -pi / (2 omega^2), through the steps and the located event."""
    dt, dv = jax.jacfwd(_event_time_and_speed)(jnp.float64(omega))
    np.testing.assert_allclose(float(dt), -np.pi / (2 * omega**2), rtol=1e-9)
    np.testing.assert_allclose(float(dv), -1.0, rtol=1e-9)  # v(t*) = -omega


def test_the_error_norm_sum_written_out_is_the_mean():
    """`dopri8._mean_of` (the controller's mean square, its sum written out as additions)
    against numpy's mean, for states of 1 to 17 components and a scalar, alone and under
    `vmap`, in both forms: the sum written out (no reduction in the program) and the
    reduction that jax >= 0.11 keeps. The tolerance is the rounding of a sum of 17 terms
    (17 eps)."""
    rng = np.random.default_rng(3)
    for written_out in (16, 0):
        with pytest.MonkeyPatch.context() as patch:
            patch.setattr(dopri8, "_SUM_WRITTEN_OUT", written_out)
            for n in (1, 2, 7, 16, 17):
                squares = rng.uniform(0.0, 2.0, size=(5, n))
                expected = np.mean(squares, axis=1)
                got = jax.vmap(dopri8._mean_of)(jnp.asarray(squares))
                np.testing.assert_allclose(got, expected, rtol=17 * 2.3e-16)
                single = float(dopri8._mean_of(jnp.asarray(squares[0])))
                assert single == pytest.approx(expected[0], rel=17 * 2.3e-16)
                # a fresh function each time: make_jaxpr caches on the function's identity
                program = str(jax.make_jaxpr(lambda q: dopri8._mean_of(q))(squares[0]))
                assert ("reduce_sum" in program) == (n > written_out)
            scalar = jnp.asarray(2.5)  # a one-component state passed as a scalar
            assert float(dopri8._mean_of(scalar)) == 2.5


# A state of 4 components held as a pytree: (its leaves from the array, the leaves' keys in
# the array's order, from which the array is put back)
_GROUPINGS = {
    "motion and quadratures": (lambda y: (y[:2], y[2:]), (0, 1)),
    "a dict of three": (lambda y: {"x": y[:1], "v": y[1:2], "q": y[2:]}, ("x", "v", "q")),
    "quadratures first": (lambda y: [y[2:], y[:2]], (1, 0)),
    "one leaf": (lambda y: (y,), (0,)),
}


@pytest.mark.parametrize("grouping", sorted(_GROUPINGS))
def test_a_step_of_a_pytree_state_is_the_step_of_its_array(grouping):
    """`rk_step` of a state held as a pytree of arrays (the machine holds its motion and its
    losses apart) is the step of the same components in one array: step, error estimate and
    last stage, leaf by leaf, alone and under `vmap`, to the rounding of a 14-term sum; and
    so are their derivatives by `jacfwd` in y and h. Groupings: two leaves, a dict of
    three, the quadratures first, a single leaf in a tuple."""
    omega, (split, order) = 1.3, _GROUPINGS[grouping]

    def tree_field(tree, omega):
        return split(_oscillator(jnp.concatenate([tree[key] for key in order], axis=-1), omega))

    rng = np.random.default_rng(len(grouping))
    ys = jnp.asarray(rng.uniform(-1.0, 1.0, (6, 4)))
    hs = jnp.asarray(rng.uniform(0.01, 0.8, 6))

    def both(y, h):
        array = rk_step(_oscillator, y, h, _oscillator(y, omega), omega)
        tree = rk_step(tree_field, split(y), h, tree_field(split(y), omega), omega)
        return [split(a) for a in array], list(tree)

    for array, tree in (jax.vmap(both)(ys, hs), both(ys[0], hs[0])):
        assert jax.tree.structure(tree) == jax.tree.structure(array)
        for a, b in zip(jax.tree.leaves(array), jax.tree.leaves(tree)):
            np.testing.assert_allclose(b, a, rtol=14 * 2.3e-16, atol=1e-17)
    array, tree = jax.jacfwd(both, argnums=(0, 1))(ys[1], hs[1])
    for a, b in zip(jax.tree.leaves(array), jax.tree.leaves(tree)):
        np.testing.assert_allclose(b, a, rtol=1e-14, atol=1e-15)


def test_the_interpolant_of_a_pytree_state_and_its_edges():
    """`Interpolant` of a pytree state, keeping a part of it by a function, is the array
    interpolant keeping the same components by index (at theta in [0, 1]); a looped step
    takes one array only (refused, not summed wrongly)."""
    omega, y, h = 1.3, jnp.asarray([0.9, -0.3, 0.2, 0.0]), 0.45
    ks = dopri8.rk_stages(_oscillator, y, h, _oscillator(y, omega), omega)
    by_index = dopri8.Interpolant(y, h, ks, components=(0, 1))
    tree_ks = [(k[:2], k[2:]) for k in ks]
    by_part = dopri8.Interpolant((y[:2], y[2:]), h, tree_ks, components=lambda t: (t[0],))
    for theta in (0.0, 0.3, 0.77, 1.0):
        (part,) = by_part(theta)
        np.testing.assert_allclose(part, by_index(theta), rtol=1e-15, atol=1e-16)
    with pytest.raises(NotImplementedError):
        rk_step(_oscillator, (y[:2], y[2:]), h, tree_ks[0], omega, looped=True)


def test_the_controller_factor_is_the_eighth_root():
    """The step-size factor, 0.9 error^(-1/8) taken as three square roots, against numpy's
    power over errors from 1e-14 to 1e4, to 4 ulp; clipped to [0.2, 10] (1 after a
    rejection), and an error of 0 or not finite handled as before."""
    errors = np.geomspace(1e-14, 1e4, 200)
    h = 0.37
    # one-component states whose error norm is `errors`: err / (atol + rtol |y|) with y = 0
    accept, h_next = jax.vmap(
        lambda e: dopri8.control_step(jnp.zeros(1), jnp.zeros(1), e[None], h, False, 1.0, 1.0)
    )(jnp.asarray(errors))
    expected = h * np.clip(0.9 * np.power(errors, -1.0 / 8.0), 0.2, 10.0)
    np.testing.assert_allclose(h_next, expected, rtol=4 * 2.3e-16)
    np.testing.assert_array_equal(accept, errors <= 1.0)
    rejected = dopri8.control_step(jnp.zeros(1), jnp.zeros(1), jnp.full(1, 1e-6), h, True, 1, 1)
    assert float(rejected[1]) == pytest.approx(h)  # no growth right after a rejection
    for odd, factor in ((0.0, 10.0), (np.inf, 0.2), (np.nan, 0.2)):
        _, h_odd = dopri8.control_step(jnp.zeros(1), jnp.zeros(1), jnp.full(1, odd), h, False, 1, 1)
        assert float(h_odd) == pytest.approx(h * factor)
