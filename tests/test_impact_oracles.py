"""One impact against the closed forms of the paper (each to 1e-7 relative)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import impactsim as im
from impactsim._model import closed_forms as cf

SPEEDS = jnp.array([0.05, 0.2, 0.6, 1.5, 5.0])
EPS = jnp.array([0.3, 0.6, 0.82, 0.99])


@pytest.mark.parametrize("clamp", [True, False])
def test_dry_restitution_is_eps_at_every_speed(clamp):
    dry = im.Params(Vt=0.0, g=0.0, eta_air=0.0, clamp=clamp)

    def ratio(eps, v):
        return im.impact(dry.replace(eps=eps), v).eps_eff

    grid = jax.jit(jax.vmap(jax.vmap(ratio, (None, 0)), (0, None)))(EPS, SPEEDS)
    np.testing.assert_allclose(grid, jnp.broadcast_to(EPS[:, None], grid.shape), rtol=1e-7)


def test_capillary_only_loses_the_closed_form_integral():
    p = im.Params(g=0.0, eta_air=0.0, eps=1.0, eta=0.0)
    for Vt in [0.01, 0.25]:
        q = p.replace(Vt=Vt)
        r = im.impact(q, 0.6)
        assert not r.stuck
        assert float(r.E_in - r.E_out) == pytest.approx(float(cf.capillary_loss(q)), rel=1e-7)
        assert float(r.loss_cap) == pytest.approx(float(cf.capillary_loss(q)), rel=1e-7)
        assert float(r.s_end) == pytest.approx(float(q.s_c), rel=1e-12)


def test_viscous_only_withdrawal_speed_and_capture_threshold():
    p = im.Params(g=0.0, eta_air=0.0, eps=1.0, gamma=0.0)
    v_crit = float(cf.viscous_critical_speed(p))
    for v in [0.6, 0.05, 1.01 * v_crit]:
        r = im.impact(p, v)
        expected = float(cf.viscous_withdrawal_speed(p, v))
        assert not r.stuck
        assert float(r.v_out) == pytest.approx(expected, rel=1e-7, abs=1e-7 * v)
        assert float(r.loss_visc) == pytest.approx(float(cf.viscous_loss(p, v)), rel=1e-7)
    for v in [0.99 * v_crit, 0.5 * v_crit]:
        r = im.impact(p, v)
        assert bool(r.stuck) and float(r.v_out) == 0.0
        # it creeps towards s* = delta (exp(v/v0) - 1) and is stopped by the speed floor
        s_star = float(p.delta) * np.expm1(v / float(p.v0_visc))
        assert float(r.s_end) == pytest.approx(s_star, rel=1e-4)
        assert float(r.s_end) < float(p.s_c)


def test_air_only_linear_drag_through_film_and_bridge():
    # Stokes drag alone: ms dv/ds = -6 pi eta_air R, exact over the film and the bridge
    # range. A stiff contact (E* = 1e15 Pa, 0.14 us) keeps the drag felt in contact < 1e-8.
    p = im.Params(g=0.0, eps=1.0, eta=0.0, gamma=0.0, E_star=1e15, h_film=1e-4)
    r = im.impact(p, 0.6)
    distance = float(p.h_film + p.s_c)
    assert float(r.v_out) == pytest.approx(
        float(cf.stokes_linear_speed(p, 0.6, distance)), rel=1e-7
    )
    b = 6 * np.pi * float(p.eta_air * p.R)
    assert float(r.t_contact) * b / float(p.m) < 1e-8


def test_paper_impact_numbers():
    # the paper: at 0.6 m/s the viscous loss is 58 nJ (withdrawal from 0.49 m/s)
    r = im.impact(im.Params(), 0.6)
    assert float(r.loss_visc) * 1e9 == pytest.approx(58, abs=0.5)
    assert float(r.loss_cap) == pytest.approx(float(cf.capillary_loss(im.Params())), rel=1e-6)
    assert 5e-6 < float(r.t_contact) < 1.2e-5  # ~8 us contact


@pytest.mark.parametrize("eps, v_in", [(0.086, 1e-6), (0.05, 1e-4)])
def test_overdamped_contact_is_caught_at_rest_where_the_pull_holds_it(eps, v_in):
    """A 12 um grain whose bridge pulls 2e5 times its weight, touching slowly, with
    eps < 0.12 (alpha > 2 sqrt(3/2): overdamped about its resting overlap): the pull draws
    it into the overlap where k xi^(3/2) = F0, and it settles there along the slow mode
    without its speed ever changing sign. It is caught at rest, where its speed falls to
    the floor (1e-4 of the speed the pull gives), short of rest by floor / lambda,
    lambda = omega (zeta - sqrt(zeta^2 - 1)) the slow rate of the linearised contact."""
    from reference import impact_reference

    p = im.Params(
        R=12e-6, rho=2164.0, E_star=1.2e9, eps=eps, gamma=0.36, theta=0.94, Vt=3.2e-4,
        delta=12e-9, g=0.0, eta_air=0.0,
    )  # fmt: skip
    hit = im.impact(p, v_in)
    F0, k, ms = float(p.F0), float(p.k), float(p.ms)
    xi_rest = (F0 / k) ** (2 / 3)
    omega = np.sqrt(1.5 * k * np.sqrt(xi_rest) / ms)
    zeta = float(p.alpha) / (2 * np.sqrt(1.5))
    assert zeta > 1
    slow_rate = omega * (zeta - np.sqrt(zeta**2 - 1))
    floor = 1e-4 * max(v_in, np.sqrt(F0 * xi_rest / ms))
    short = floor / slow_rate
    assert bool(hit.stuck) and int(hit.num_steps) < 500
    # the slow mode is linearised: its error is second order in short / xi_rest (~2e-4)
    assert -float(hit.s_end) == pytest.approx(xi_rest - short, abs=short * short / xi_rest)
    # the ledger, over its largest term (the pull's work, 1e11 E_in)
    residual = float(hit.E_in - hit.E_out - hit.loss_total)
    assert abs(residual) < 1e-9 * abs(float(hit.loss_cap))
    ref = impact_reference(p, v_in)
    for key in ("E_out", "loss_dry", "loss_cap", "t_end"):
        assert float(getattr(hit, key)) == pytest.approx(ref[key], rel=1e-6), key


@pytest.mark.parametrize("v_in", [0.5, 17.0])
def test_a_dry_grain_is_not_caught_where_the_clamp_lets_go(v_in):
    """A small dry grain under gravity: its weight is a pull, so the contact can catch it
    at rest, but where the clamp lets go the force passes zero at full speed, and that is
    no rest (a 23 um grain at 17 m/s was caught there, for a moment, by a condition on
    the force and the inward speed). The restitution is eps, up to gravity's impulse over
    the contact (g t_contact, < 1e-5 of v_in)."""
    dry = im.Params(R=23e-6, rho=9800.0, E_star=1.3e11, eps=0.614, Vt=0.0, eta_air=0.0)
    hit = im.impact(dry, v_in)
    assert not bool(hit.stuck)
    gravity = 2 * float(dry.g * hit.t_contact) / v_in
    assert abs(float(hit.eps_eff) - 0.614) < gravity


@pytest.mark.parametrize("clamp", [True, False])
def test_the_reference_without_a_pull_restitutes_eps(clamp):
    """Nothing holds a dry grain without gravity: the scipy reference's rest event stays
    off (the contact's natural frequency at rest is 0; it divided by it) and its
    restitution is eps."""
    from reference import impact_reference

    dry = im.Params(Vt=0.0, g=0.0, eta_air=0.0, eps=0.6, clamp=clamp)
    assert impact_reference(dry, 0.6)["v_out"] == pytest.approx(0.36, rel=1e-7)
