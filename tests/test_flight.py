"""Flights between impacts: the Stokes closed forms against two integrators and first order."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp

import impactsim as im
from impactsim._experiment import flight
from impactsim._model import closed_forms

import reference

# strong drag (a 50 um grain) through weak (the 1 mm bead) to none
CASES = [im.Params(R=5e-5), im.Params(R=3e-4), im.Params(), im.Params(eta_air=0.0)]


def _scipy_flight(p, s0, v0, t_max, event_index):
    """Time and state where y[event_index] crosses zero downwards, for a Stokes-drag flight
    by scipy DOP853 (an independent reference)."""
    k, g = float(flight.drag_rate(p)), float(p.g)
    event = lambda t, y: y[event_index]  # noqa: E731
    event.terminal, event.direction = True, -1
    sol = solve_ivp(
        lambda t, y: [y[1], -g - k * y[1]],
        (0, t_max),
        [s0, v0],
        method="DOP853",
        rtol=1e-13,
        atol=1e-16,
        events=event,
    )
    return sol.t_events[0][0], sol.y_events[0][0]


def _scipy_rise(p, v0):
    """Apex height and time."""
    t, y = _scipy_flight(p, 0.0, v0, 10 * v0 / float(p.g), event_index=1)
    return y[0], t


def _scipy_fall(p, H):
    """Arrival speed and time."""
    t, y = _scipy_flight(p, H, 0.0, 1e3, event_index=0)
    return -y[1], t


@pytest.mark.parametrize("p", CASES)
@pytest.mark.parametrize("v0", [0.01, 0.6, 3.0])
def test_rise_closed_form_against_integrators(p, v0):
    closed = flight.rise(p, jnp.float64(v0))
    ours = flight.rise(p, jnp.float64(v0), method="integrated")
    h_ref, t_ref = _scipy_rise(p, v0)
    for end in (closed, ours):
        assert float(end.height) == pytest.approx(h_ref, rel=1e-9)
        assert float(end.duration) == pytest.approx(t_ref, rel=1e-9)
    # energy: the closed-form loss is 1/2 m v0^2 - m g h, computed without cancellation
    lost = 0.5 * float(p.m) * v0**2 - float(p.m * p.g) * h_ref
    assert float(closed.loss_air) == pytest.approx(lost, rel=1e-6, abs=1e-14 * v0**2)
    assert float(ours.loss_air) == pytest.approx(float(closed.loss_air), rel=1e-8, abs=1e-20)


@pytest.mark.parametrize("p", CASES)
@pytest.mark.parametrize("H", [1e-4, 0.02, 0.3])
def test_fall_closed_form_against_integrators(p, H):
    closed = flight.fall(p, jnp.float64(H))
    v_ref, t_ref = _scipy_fall(p, H)
    assert float(closed.speed) == pytest.approx(v_ref, rel=1e-9)
    assert float(closed.duration) == pytest.approx(t_ref, rel=1e-9)
    ours = flight.fall(p, jnp.float64(H), method="integrated")
    assert float(ours.speed) == pytest.approx(v_ref, rel=1e-9)
    assert float(ours.duration) == pytest.approx(t_ref, rel=1e-9)


def test_phi_functions_against_extended_precision():
    """phi1 = (1 - e^-x) / x and phi2 = (x - 1 + e^-x) / x^2 across the series threshold,
    against the direct formulas in numpy's extended precision (80-bit on x86)."""
    x = np.concatenate([-np.logspace(-3, 0.5, 40), np.logspace(-3, 1, 40)])
    xl = x.astype(np.longdouble)
    if np.finfo(np.longdouble).eps > 1e-18:
        pytest.skip("no extended precision on this platform")
    ref1 = (1 - np.exp(-xl)) / xl
    ref2 = (xl - 1 + np.exp(-xl)) / xl**2
    np.testing.assert_allclose(
        np.asarray(flight.phi1(jnp.asarray(x))), ref1.astype(float), rtol=3e-15
    )
    np.testing.assert_allclose(
        np.asarray(flight.phi2(jnp.asarray(x))), ref2.astype(float), rtol=1e-13
    )
    assert float(flight.phi1(0.0)) == 1.0 and float(flight.phi2(0.0)) == 0.5


def test_ballistic_without_air():
    p = im.Params(eta_air=0.0)
    up, down = flight.rise(p, jnp.float64(0.7)), flight.fall(p, jnp.float64(0.05))
    assert float(up.height) == pytest.approx(0.7**2 / (2 * 9.81), rel=1e-15)
    assert float(up.duration) == pytest.approx(0.7 / 9.81, rel=1e-15)
    assert float(down.speed) == pytest.approx(np.sqrt(2 * 9.81 * 0.05), rel=1e-14)
    assert float(up.loss_air) == 0.0


@pytest.mark.parametrize("R", [1e-3, 3e-4])
@pytest.mark.parametrize("H", [1e-3, 0.02, 0.2])
def test_air_loss_of_a_flight_to_first_order(R, H):
    """Down from apex H and back up to the same apex height takes the air
    4 pi R eta_air / g (2E/m)^(3/2) to first order in u = k v / g; the next order is -u."""
    p = im.Params(R=R)
    E = float(p.m * p.g) * H
    down = flight.fall(p, jnp.float64(H))
    up = flight.rise(p, down.speed)
    u = float(flight.drag_rate(p) * down.speed / p.g)
    ratio = (float(down.loss_air) + float(up.loss_air)) / float(closed_forms.air_loss_flight(p, E))
    assert abs(ratio - 1 + u) < u**2


def test_schiller_naumann_reduces_to_stokes_at_low_reynolds():
    slow_air = dict(rho_air=1e-12)
    sn = im.Params(drag="schiller-naumann", **slow_air)
    stokes = im.Params(**slow_air)
    a, b = flight.rise(sn, jnp.float64(0.6)), flight.rise(stokes, jnp.float64(0.6))
    assert float(a.height) == pytest.approx(float(b.height), rel=1e-10)
    assert float(a.loss_air) == pytest.approx(float(b.loss_air), rel=1e-6)
    with pytest.raises(ValueError, match="closed-form"):
        flight.rise(sn, 0.6, method="closed-form")
    with pytest.raises(ValueError, match="method"):
        flight.rise(stokes, 0.6, method="euler")


def test_schiller_naumann_drags_more_at_2cm():
    v = jnp.float64(0.63)  # Re ~ 84 (the paper)
    sn = flight.rise(im.Params(drag="schiller-naumann"), v)
    stokes = flight.rise(im.Params(), v)
    assert 3.0 < float(sn.loss_air / stokes.loss_air) < 5.0


def _central(fn, x, h):
    return (fn(x + h) - fn(x - h)) / (2 * h)


def test_flight_gradients_against_finite_differences():
    p = im.Params(R=3e-4)

    def apex(v0, eta_air):
        return flight.rise(p.replace(eta_air=eta_air), v0).height

    def fall_time(H, eta_air):
        return flight.fall(p.replace(eta_air=eta_air), H).duration

    for fn, x in ((apex, 0.6), (fall_time, 0.02)):
        grads = jax.grad(fn, argnums=(0, 1))(jnp.float64(x), jnp.float64(1.8e-5))
        fd_x = _central(lambda y, fn=fn: float(fn(jnp.float64(y), 1.8e-5)), x, 1e-6 * x)
        fd_eta = _central(
            lambda e, fn=fn, x=x: float(fn(jnp.float64(x), jnp.float64(e))), 1.8e-5, 1e-9
        )
        assert float(grads[0]) == pytest.approx(fd_x, rel=1e-6)
        assert float(grads[1]) == pytest.approx(fd_eta, rel=1e-5)


def test_integrated_flight_reverse_mode():
    """The integrated (Schiller-Naumann) flight differentiates in reverse mode too."""
    p = im.Params(drag="schiller-naumann")

    def apex(v0, rho_air):
        return flight.rise(p.replace(rho_air=rho_air), v0).height

    grads = jax.grad(apex, argnums=(0, 1))(jnp.float64(0.6), jnp.float64(1.2))
    fd_v = _central(lambda y: float(apex(jnp.float64(y), 1.2)), 0.6, 1e-6)
    fd_rho = _central(lambda r: float(apex(jnp.float64(0.6), jnp.float64(r))), 1.2, 1e-5)
    assert float(grads[0]) == pytest.approx(fd_v, rel=1e-6)
    assert float(grads[1]) == pytest.approx(fd_rho, rel=1e-5)


def test_degenerate_flights_are_not_nan():
    p = im.Params()
    still = flight.fall(p, 0.0)
    assert float(still.duration) == 0.0 and float(still.speed) == 0.0
    assert np.isfinite(float(jax.grad(lambda H: flight.fall(p, H).duration)(1e-12)))
    with pytest.raises(ValueError, match="sphere-plate"):
        flight.rise(im.Params(geometry="sphere-sphere"), 0.5)
    with pytest.raises(Exception, match="gravity"):
        flight.rise(p.replace(g=0.0), 0.5)


def _scipy_path(p, s0, v0, t):
    """(s, v) at time t of a flight from (s0, v0) under gravity and the drag law of `p`, by
    scipy DOP853 with the reference model's own drag law (an independent reference)."""
    c = reference._constants(p, alpha=0.0)
    m, g = 4.0 / 3.0 * np.pi * float(p.R) ** 3 * float(p.rho), float(p.g)

    def rhs(_, y):
        return [y[1], -g + reference._air(c, y[1]) / m]

    sol = solve_ivp(rhs, (0, t), [s0, v0], method="DOP853", rtol=1e-13, atol=1e-16)
    return sol.y[0, -1], sol.y[1, -1]


@pytest.mark.parametrize("drag", ["stokes", "schiller-naumann", "morrison"])
def test_integrated_path_against_scipy_and_the_closed_form(drag):
    p = im.Params(drag=drag)
    starts = [(0.02, 0.0, 0.0), (0.02, 0.0, 0.05), (1e-4, 0.55, 0.03), (1e-4, 0.55, 0.11)]
    s0, v0, t = (jnp.asarray(x) for x in zip(*starts))
    s, v, ok = jax.vmap(lambda *x: flight.integrated_path(p, *x))(s0, v0, t)
    assert bool(jnp.all(ok))
    for i, (s_start, v_start, t_end) in enumerate(starts):
        s_ref, v_ref = _scipy_path(p, s_start, v_start, t_end)
        # the solver holds the error to its tolerance of the flight's scales (its units)
        height = s_start + v_start**2 / (2 * float(p.g))
        assert float(s[i]) == pytest.approx(s_ref, abs=1e-9 * height)
        assert float(v[i]) == pytest.approx(v_ref, abs=1e-9 * np.sqrt(2 * float(p.g) * height))
    if drag == "stokes":
        closed_s, _ = flight.stokes_path(p, s0, v0, t)
        np.testing.assert_allclose(s, closed_s, rtol=1e-10, atol=1e-14)

        # forward-mode derivatives (what the fits take) against the closed form's
        def gap(eta_air, v0, path):
            return path(p.replace(eta_air=eta_air), 1e-4, v0, 0.03)[0]

        integrated = jax.jacfwd(gap, argnums=(0, 1))(p.eta_air, 0.55, flight.integrated_path)
        closed = jax.jacfwd(gap, argnums=(0, 1))(p.eta_air, 0.55, flight.stokes_path)
        np.testing.assert_allclose(integrated, closed, rtol=1e-8)


def test_the_users_tolerances_reach_integrated_flights():
    p = im.Params(drag="schiller-naumann")
    tight = flight.rise(p, jnp.float64(0.6), rtol=1e-12, atol=1e-12)
    loose = flight.rise(p, jnp.float64(0.6), rtol=1e-6, atol=1e-6)
    assert int(loose.num_steps) < int(tight.num_steps)
    assert float(loose.height) == pytest.approx(float(tight.height), rel=1e-5)
    assert float(loose.height) != float(tight.height)
    # a drop hands its solver's tolerances to its flights: the first fall (no impact
    # before it) differs between them, each within its tolerance of scipy's
    H = 0.02
    falls = [im.drop(p, H, 1, rtol=r, atol=r) for r in (1e-6, 1e-12)]
    durations = [float(d.t_impact[0]) for d in falls]
    assert durations[0] != durations[1]
    c = reference._constants(p, alpha=0.0)
    m, g = 4.0 / 3.0 * np.pi * float(p.R) ** 3 * float(p.rho), float(p.g)
    event = lambda t, y: y[0]  # noqa: E731
    event.terminal, event.direction = True, -1
    sol = solve_ivp(
        lambda _, y: [y[1], -g + reference._air(c, y[1]) / m],
        (0, 10),
        [H - float(p.h_film), 0.0],
        method="DOP853",
        rtol=1e-13,
        atol=1e-16,
        events=event,
    )
    for duration, r in zip(durations, (1e-6, 1e-12)):
        assert duration == pytest.approx(sol.t_events[0][0], rel=max(100 * r, 1e-9))
    with pytest.raises(ValueError, match="rtol"):
        flight.rise(p, 0.6, rtol=0.0)


def test_morrison_is_the_printed_drag_curve():
    """`drag="morrison"`: C_D = 24 factor / Re against Morrison's (2013) curve as printed
    (tests/reference.py), over Re 1e-3 to 1e6; near Schiller-Naumann where both hold
    (two different fits of the same curve: they differ by up to 12.5 % near Re = 2, by 10 %
    at Re = 1000); the drag crisis."""
    from impactsim._model.forces import drag_factor

    from reference import morrison_cd

    p = im.Params()
    Re = np.geomspace(1e-3, 1e6, 61)
    v = Re * float(p.eta_air) / (float(p.rho_air) * 2 * float(p.R))
    factor = np.asarray(drag_factor(jnp.asarray(v), p.eta_air, p.R, p.rho_air, "morrison"))
    np.testing.assert_allclose(24 * factor / Re, [morrison_cd(x) for x in Re], rtol=1e-12)
    sn = np.asarray(drag_factor(jnp.asarray(v), p.eta_air, p.R, p.rho_air, "schiller-naumann"))
    low = Re <= 800
    assert np.all(np.abs(factor[low] / sn[low] - 1) < 0.13)
    assert float(drag_factor(0.0, p.eta_air, p.R, p.rho_air, "morrison")) == 1.0
    grad = jax.grad(lambda u: drag_factor(u, p.eta_air, p.R, p.rho_air, "morrison"))(0.0)
    assert np.isfinite(float(grad))  # at the apex (v = 0) too
    cd = dict(zip(Re, 24 * factor / Re))
    crisis = [c for r, c in cd.items() if 3e5 <= r <= 6e5]
    assert max(crisis) < 0.5 * cd[Re[Re >= 1e5][0]]


@pytest.mark.parametrize("v_in", [0.6, 5.0])
def test_an_impact_with_morrison_drag_closes_its_ledger(v_in):
    p = im.Params(drag="morrison")
    hit = im.impact(p, v_in)
    assert abs(float(hit.ledger_residual)) < 1e-9
    sn = im.impact(p.replace(drag="schiller-naumann"), v_in)
    # the same impact, a little less air at Re ~ 80, more at Re ~ 700 (factor 0.95-1.07)
    assert 0.9 < float(hit.loss_air / sn.loss_air) < 1.1
