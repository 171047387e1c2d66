"""The strategies (clocks, phase integrators, fit problems): abstract bases that cannot be
made, final classes that implement them, and each integrator held to a closed form."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import impactsim as im
from impactsim._experiment import flight
from impactsim._inference.fit_problem import AbstractFitProblem
from impactsim._inference.problem import _Problem
from impactsim._inference.trajectory_fit import _TrackProblem
from impactsim._model import clocks, laws, phases
from impactsim._solver.event_integrators import (
    AbstractEventIntegrator,
    DiffraxDopri8,
    ExtrapolatedEuler,
    FusedDopri8,
)

ABSTRACT = [clocks.AbstractClock, AbstractEventIntegrator, AbstractFitProblem]


@pytest.mark.parametrize("base", ABSTRACT)
def test_abstract_bases_cannot_be_made(base):
    with pytest.raises(TypeError):
        base()


def test_final_classes_implement_every_abstract_method():
    final = [clocks.TimeClock, clocks.QuarticClock, clocks.GapClock]
    final += [FusedDopri8, DiffraxDopri8, ExtrapolatedEuler, _Problem, _TrackProblem]
    for cls in final:
        assert not getattr(cls, "__abstractmethods__", frozenset()), cls


@pytest.mark.parametrize("sigma", [0.05, 0.4, 1.0, 3.0])
def test_quartic_clock_rate_is_the_derivative_of_its_time(sigma):
    clock = clocks.QuarticClock()
    y = jnp.zeros(7).at[-1].set(sigma)
    rate, d_extra = clock.rates(y, None)
    slope = jax.grad(lambda s: clock.time(s, None))(jnp.asarray(sigma))
    assert float(rate) == pytest.approx(float(slope), rel=1e-13)
    assert d_extra == 1.0
    assert clocks.TimeClock().time(sigma, None) == sigma
    assert not clocks.TimeClock.extra and clocks.QuarticClock.extra and clocks.GapClock.extra


@pytest.mark.parametrize("integrator", [FusedDopri8(), DiffraxDopri8(), ExtrapolatedEuler()])
def test_each_integrator_gives_the_closed_form_fall(integrator):
    """A Stokes fall from 5 mm by each integrator, against the closed form (`flight.fall`)."""
    params = im.Params(R=0.5e-3)
    H = jnp.asarray(5e-3)
    coef = laws.Coefficients.for_flight(params)
    V = jnp.sqrt(2 * params.g * H)
    zero = jnp.zeros_like(H)
    end = jax.jit(
        lambda H: phases.run_phase(
            phases.FALL,
            H,
            zero,
            coef,
            H,
            V,
            zero,
            jnp.zeros((), bool),
            rtol=1e-10,
            atol=1e-10,
            max_steps=4096,
            integrator=integrator,
        )  # fmt: skip
    )(H)
    exact = flight.fall(params, H, method="closed-form")
    assert end.result == im.RESULTS.successful
    np.testing.assert_allclose(float(end.duration), float(exact.duration), rtol=1e-8)
    np.testing.assert_allclose(float(-end.v), float(exact.speed), rtol=1e-8)
    np.testing.assert_allclose(float(end.losses[3]), float(exact.loss_air), rtol=1e-6)


def test_the_stiff_integrator_refuses_a_clock():
    coef = laws.Coefficients.from_params(im.Params())
    one, zero = jnp.ones(()), jnp.zeros(())
    with pytest.raises(ValueError, match="integrates in time"):
        phases.run_phase(
            phases.CONTACT_CLAMPED, zero, -one, coef, one, one, zero, jnp.zeros((), bool),
            rtol=1e-10, atol=1e-10, max_steps=16, integrator=ExtrapolatedEuler(),
        )  # fmt: skip
