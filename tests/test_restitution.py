"""alpha(eps): the inversion, the unclamped closed form, the clamped numbers, derivatives."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp

import impactsim as im
from impactsim import EPS_MIN, restitution_clamped

EPS = jnp.array([0.3, 0.5, 0.82, 0.9, 0.99])


def scipy_restitution(alpha, clamp):
    """The scale-free contact x'' = -x^1.5 - alpha x^0.25 x' by scipy (independent)."""

    def rhs(t, y):
        x = max(y[0], 0.0)
        return [y[1], -(x**1.5) - alpha * x**0.25 * y[1]]

    def release(t, y):
        return y[0] * abs(y[0]) ** 0.25 + alpha * y[1]

    def closed(t, y):
        return y[0]

    event = release if clamp else closed
    event.terminal, event.direction = True, -1
    sol = solve_ivp(
        rhs, (0, 50), [0.0, 1.0], method="DOP853", rtol=1e-13, atol=1e-15, events=[event]
    )
    return -sol.y_events[0][0][1]


def test_unclamped_closed_form_is_the_inverse_of_the_ode():
    alpha = im.alpha_from_eps(EPS, clamp=False)
    np.testing.assert_allclose(alpha, im.alpha_closed_form(EPS), rtol=0, atol=0)
    back = jax.vmap(lambda a: im.restitution_of_alpha(a, clamp=False))(alpha)
    np.testing.assert_allclose(back, EPS, rtol=0, atol=1e-10)
    for a, e in zip(np.asarray(alpha), np.asarray(EPS)):
        assert scipy_restitution(a, clamp=False) == pytest.approx(float(e), abs=1e-10)


def test_clamped_inversion_reaches_1e_10_and_agrees_with_scipy():
    alpha = im.alpha_from_eps(EPS, clamp=True)
    back = jax.vmap(lambda a: im.restitution_of_alpha(a, clamp=True))(alpha)
    np.testing.assert_allclose(back, EPS, rtol=0, atol=1e-10)
    for a, e in zip(np.asarray(alpha), np.asarray(EPS)):
        assert scipy_restitution(a, clamp=True) == pytest.approx(float(e), abs=1e-10)
    # the clamp needs more damping for the same restitution
    assert np.all(np.asarray(alpha) > np.asarray(im.alpha_closed_form(EPS)))


def test_clamp_raises_restitution_by_the_known_amounts():
    # the unclamped alpha for 0.3 and 0.9 gives 0.397 and 0.902 with the clamp
    for target, clamped in [(0.3, 0.397), (0.9, 0.902)]:
        e = im.restitution_of_alpha(im.alpha_closed_form(target), clamp=True)
        assert float(e) == pytest.approx(clamped, abs=5e-4)


def test_elastic_limit():
    assert float(im.alpha_from_eps(1.0)) == 0.0
    assert float(im.restitution_of_alpha(0.0)) == pytest.approx(1.0, abs=1e-11)


@pytest.mark.parametrize("clamp", [True, False])
@pytest.mark.parametrize("eps", [0.4, 0.82, 0.97])
def test_derivative_by_implicit_function_theorem_matches_finite_difference(clamp, eps):
    grad = jax.grad(lambda e: im.alpha_from_eps(e, clamp=clamp))(eps)
    h = 1e-5
    fd = (im.alpha_from_eps(eps + h, clamp) - im.alpha_from_eps(eps - h, clamp)) / (2 * h)
    assert float(grad) == pytest.approx(float(fd), rel=1e-6)
    # and forward mode agrees with reverse mode
    fwd = jax.jacfwd(lambda e: im.alpha_from_eps(e, clamp=clamp))(eps)
    assert float(fwd) == pytest.approx(float(grad), rel=1e-12)


# eps over the whole tabulated range: log-uniform (the strongly damped end) and uniform
_RNG = np.random.default_rng(7)
WIDE_EPS = np.concatenate(
    [
        np.exp(_RNG.uniform(np.log(im.EPS_MIN), 0.0, 40)),
        _RNG.uniform(0.05, 1.0, 40),
        [im.EPS_MIN, 1.0 - 1e-9],
    ]
)


def test_tabulated_inverse_is_exact_to_the_ode_over_the_whole_range():
    # the contact ODE itself (not the Newton that made the table) is the reference
    alpha = im.alpha_from_eps(jnp.asarray(WIDE_EPS))
    back = jax.vmap(im.restitution_of_alpha)(alpha)
    np.testing.assert_allclose(back, WIDE_EPS, rtol=0, atol=2e-13)
    # and scipy's DOP853, at a few of them (independent integrator and event location)
    for a, e in list(zip(np.asarray(alpha), WIDE_EPS))[::10]:
        assert scipy_restitution(a, clamp=True) == pytest.approx(float(e), abs=1e-10)


def test_stored_table_is_the_one_the_ode_gives():
    from impactsim._model.restitution import _CLAMPED_TABLE
    from impactsim._model.restitution_ode import clamped_table

    np.testing.assert_allclose(clamped_table(), np.array(_CLAMPED_TABLE), rtol=0, atol=1e-11)


def test_tabulated_derivative_matches_the_implicit_function_theorem():
    # d alpha / d eps = 1 / eps'(alpha), with eps'(alpha) by forward mode through the ODE
    eps = jnp.asarray(WIDE_EPS[:-1])
    grad = jax.vmap(jax.grad(im.alpha_from_eps))(eps)
    alpha = im.alpha_from_eps(eps)
    slope = jax.vmap(jax.jacfwd(im.restitution_of_alpha))(alpha)
    np.testing.assert_allclose(grad, 1.0 / slope, rtol=1e-9)


def test_eps_outside_the_table_is_refused():
    for bad in (0.5 * im.EPS_MIN, 0.0, 1.0 + 1e-12):
        with pytest.raises(ValueError, match="eps must lie in"):
            im.alpha_from_eps(bad)
    # under tracing, NaN (a Params reports it as eps_out_of_range)
    assert np.isnan(jax.jit(im.alpha_from_eps)(0.5 * im.EPS_MIN))
    with pytest.raises(ValueError, match="eps"):
        im.Params(eps=0.5 * im.EPS_MIN)


@pytest.mark.parametrize("alpha", [0.01, 0.1471, 0.5, 1.0, 2.0, 2.2, 5**0.5, 2.3, 3.0, 10.0, 60.0])
def test_clamped_closed_form_is_the_contact_ode(alpha):
    """z = x^(5/4) in the time dtau = x^(1/4) dt is a linear oscillator (see
    `restitution_clamped`): its exact restitution against scipy's integration of the
    contact itself and against the package's own ODE, on both sides of alpha = sqrt(5)."""
    exact = float(restitution_clamped(alpha))
    assert exact == pytest.approx(scipy_restitution(alpha, clamp=True), rel=1e-9)
    assert exact == pytest.approx(float(im.restitution_of_alpha(alpha)), rel=1e-11)


def test_the_tabulated_inverse_against_the_clamped_closed_form():
    """The Chebyshev table of alpha(eps) is exact to ~1e-13 in eps by the closed form too
    (an oracle independent of the ODE the table was made from)."""
    eps = np.geomspace(EPS_MIN, 1.0, 400)[:-1]
    alpha = im.alpha_from_eps(jnp.asarray(eps))
    np.testing.assert_allclose(restitution_clamped(alpha), eps, rtol=2e-12, atol=2e-13)
    # alpha = 3: q = 1, tau = ln(3.6 - 1 + 2.4) = ln 5, so eps = 5^(-3/2) exactly
    assert float(restitution_clamped(3.0)) == pytest.approx(1 / 125**0.5, rel=1e-14)
