"""Closed forms against quadrature and against the numbers of the paper."""

import math

import numpy as np
import pytest
from scipy.integrate import quad

import impactsim as im
from impactsim._model import closed_forms as cf
from impactsim._model import forces


@pytest.mark.parametrize("Vt", [1e-4, 0.01, 0.1, 0.25, 0.5])
@pytest.mark.parametrize("theta", [0.0, 0.6])
@pytest.mark.parametrize("geometry", ["sphere-plate", "sphere-sphere"])
def test_capillary_loss_matches_quadrature(Vt, theta, geometry):
    p = im.Params(Vt=Vt, theta=theta, geometry=geometry)
    F0, Rb, Vw, s_c = (float(x) for x in (p.F0, p.Rb, p.Vw, p.s_c))
    integral, _ = quad(
        lambda s: -float(forces.capillary_force(s, F0, Rb, Vw)),
        0.0,
        s_c,
        epsabs=0,
        epsrel=1e-13,
    )
    assert float(cf.capillary_loss(p)) == pytest.approx(integral, rel=1e-11)


def test_paper_capillary_numbers_sphere_plate():
    # the paper: exact 0.2035, printed form 0.2760, F0 Rb sqrt(Vw) 0.3199 uJ
    p = im.Params()
    assert float(cf.capillary_loss(p)) * 1e6 == pytest.approx(0.2035, abs=5e-5)
    assert float(cf.capillary_loss_paper(p)) * 1e6 == pytest.approx(0.2760, abs=5e-5)
    assert float(cf.capillary_loss_paper_rounded(p)) * 1e6 == pytest.approx(0.3199, abs=5e-5)


def test_paper_capillary_numbers_two_spheres():
    # two equal spheres of R = 1 mm: Rb = 2 Rs = R and Vw = Vt, the paper's own arithmetic
    p = im.Params(geometry="sphere-sphere")
    assert float(p.Rb) == 1e-3 and float(p.Vw) == pytest.approx(0.25)
    assert float(cf.capillary_loss(p)) * 1e6 == pytest.approx(0.1312, abs=5e-5)
    assert float(cf.capillary_loss_paper(p)) * 1e6 == pytest.approx(0.1824, abs=5e-5)
    assert float(cf.capillary_loss_paper_rounded(p)) * 1e6 == pytest.approx(0.2262, abs=5e-5)


def test_vt_uncertainty_band_of_exact_integral():
    # Vt = 0.25 +- 0.06 gives 0.179-0.225 uJ with the exact integral
    lo = float(cf.capillary_loss(im.Params(Vt=0.19))) * 1e6
    hi = float(cf.capillary_loss(im.Params(Vt=0.31))) * 1e6
    assert lo == pytest.approx(0.179, abs=1.5e-3) and hi == pytest.approx(0.225, abs=1.5e-3)


def test_viscous_closed_form_matches_quadrature_of_the_ode():
    # ms dv/ds = -6 pi eta Rs^2 / (s + delta): integrate by quadrature
    p = im.Params()
    c = 6 * math.pi * float(p.eta) * float(p.Rs) ** 2 / float(p.ms)
    dv, _ = quad(lambda s: c / (s + float(p.delta)), 0, float(p.s_c), epsrel=1e-13, limit=200)
    assert float(cf.viscous_withdrawal_speed(p, 0.5)) == pytest.approx(0.5 - dv, rel=1e-12)
    # v0 = 1.8e-3 m/s on a plate; ln(1 + s_c/delta) ~ 6.5
    assert float(p.v0_visc) == pytest.approx(1.8e-3, rel=0.01)
    assert float(cf.viscous_log(p)) == pytest.approx(6.5, abs=0.05)
    # the paper's m v0 v at the impact speed from 2 cm, sqrt(2 g H) = 0.63 m/s: 2.95 nJ
    v = math.sqrt(2 * 9.81 * 0.02)
    assert float(p.m * cf.paper_v0(p) * v) * 1e9 == pytest.approx(2.95, abs=0.01)


def test_air_loss_of_a_flight_is_the_first_order_stokes_integral():
    # up-and-down flight of apex energy E, first order in drag: 2 * int_0^H b v(s) ds
    p = im.Params()
    m, g, b = float(p.m), float(p.g), 6 * math.pi * float(p.eta_air) * float(p.R)
    E = m * g * 0.02
    H = E / (m * g)
    half, _ = quad(lambda s: b * math.sqrt(2 * g * (H - s)), 0, H, epsrel=1e-12)
    assert float(cf.air_loss_flight(p, E)) == pytest.approx(2 * half, rel=1e-10)


def test_restitution_forms():
    assert float(cf.eps_cap(1.0, 4.0)) == pytest.approx(math.sqrt(0.75))
    assert float(cf.eps_cap(1.0, 1.0)) == 0.0 and float(cf.eps_cap(2.0, 1.0)) == 0.0
    assert float(cf.eps_visc(1.0, 4.0)) == pytest.approx(0.5)
    assert float(cf.eps_visc(4.0, 1.0)) == 0.0
    p = im.Params()
    E0 = float(cf.viscous_sticking_energy(p))
    assert E0 == pytest.approx(0.5 * float(p.ms) * float(cf.viscous_critical_speed(p)) ** 2)
    assert np.isfinite(E0)
