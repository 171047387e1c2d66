"""A sphere in a liquid (`buoyancy=True`): buoyancy and added mass in the flights and drops,
against scipy with the equation of motion written out, closed form against integrated, the
ledger, and the acoustic method."""

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

import impactsim as im
from impactsim._experiment import flight

# a 1 mm glass bead in water: eta_air and rho_air are the surrounding liquid's
WATER = im.Params(Vt=0.0, eta_air=1.0e-3, rho_air=1000.0, buoyancy=True)
R, RHO, RHO_F, ETA, G = 1e-3, 2500.0, 1000.0, 1.0e-3, 9.81
M = 4 / 3 * math.pi * R**3 * RHO
M_F = 4 / 3 * math.pi * R**3 * RHO_F


def _motion(t, y):
    """(m + m_f/2) dv/dt = -(m - m_f) g - 6 pi eta R v (Maxey & Riley's buoyancy and added
    mass, Stokes drag), written apart from the package."""
    return [y[1], (-(M - M_F) * G - 6 * math.pi * ETA * R * y[1]) / (M + 0.5 * M_F)]


def test_a_fall_and_a_rise_in_water_match_the_equation_of_motion():
    H = 5e-3
    landed = lambda t, y: y[0]  # noqa: E731
    landed.terminal, landed.direction = True, -1
    ref = solve_ivp(_motion, (0, 10), [H, 0.0], rtol=1e-12, atol=1e-15, events=landed)
    end = flight.fall(WATER, H)
    assert float(end.duration) == pytest.approx(ref.t_events[0][0], rel=1e-9)
    assert float(end.speed) == pytest.approx(-ref.y_events[0][0][1], rel=1e-9)
    apex = lambda t, y: y[1]  # noqa: E731
    apex.terminal, apex.direction = True, -1
    ref = solve_ivp(_motion, (0, 10), [0.0, 0.2], rtol=1e-12, atol=1e-15, events=apex)
    up = flight.rise(WATER, 0.2)
    assert float(up.height) == pytest.approx(ref.y_events[0][0][0], rel=1e-9)
    assert float(up.duration) == pytest.approx(ref.t_events[0][0], rel=1e-9)
    # the drag's loss: the weight's work less the kinetic energy with the added mass
    v = float(end.speed)
    assert float(end.loss_air) == pytest.approx((M - M_F) * G * H - 0.5 * (M + M_F / 2) * v**2)


def test_a_drop_in_water_closed_form_against_integrated_and_its_ledger():
    p = WATER.replace(eps=0.9)
    closed = im.drop(p, 0.01, 4)
    integrated = im.drop(p, 0.01, 4, flight="integrated")
    np.testing.assert_allclose(np.asarray(integrated.E), np.asarray(closed.E), rtol=1e-9)
    assert float(np.max(np.abs(np.asarray(closed.ledger_residual)))) < 1e-9
    # energies are the buoyant weight times the apex gap
    assert float(closed.E[0]) == pytest.approx((M - M_F) * G * 0.01, rel=1e-14)
    # the liquid's drag takes far more than air's: its return map lies 6-9 % lower
    in_air = im.drop(im.Params(Vt=0.0, eps=0.9), 0.01, 4)
    ratio = np.asarray(closed.E[1:]) / np.asarray(closed.E[:-1])
    ratio_air = np.asarray(in_air.E[1:]) / np.asarray(in_air.E[:-1])
    assert np.all(ratio < ratio_air - 0.05) and np.all(ratio_air > 0.8)


def test_the_acoustic_method_in_water_reads_the_drops_apex_energies():
    """A dry bead in water: the apex energies from its impact instants (`from_bounce_times`,
    the buoyant flights) are the drop's, up to the impact's duration booked as flight."""
    p = WATER.replace(eps=0.9)
    d = im.drop(p, 0.01, 4)
    E = im.from_bounce_times(np.asarray(d.t_impact), p)
    np.testing.assert_allclose(E, np.asarray(d.E[1:-1]), rtol=2e-3)
