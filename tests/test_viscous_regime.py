"""The viscous regime: the wet restitution against the Stokes number through a film, the
literature's form eps_wet = e_dry (1 - St_c / St), and its fit (`fit_wet_restitution`)."""

import jax
import numpy as np
import pytest

import impactsim as im
from impactsim._model import closed_forms as cf

V_IN = 0.5
ST = np.logspace(-1, 4, 48)  # one batch from the overdamped creep to nearly dry


def _eps_wet(base: im.Params):
    """eps_wet at the Stokes numbers ST (eta set for each), one vmapped batch."""
    eta = float(base.m) * V_IN / (6 * np.pi * float(base.R) ** 2 * ST)
    p = base.replace(eta=eta)
    out = jax.jit(jax.vmap(im.impact, in_axes=(p.vmap_axes(), None)))(p, V_IN)
    assert np.all(np.asarray(out.result._value) == 0)
    assert np.all(np.abs(np.asarray(out.ledger_residual)) < 1e-8)
    np.testing.assert_allclose(np.asarray(cf.stokes_number(p, V_IN)), ST, rtol=1e-12)
    return np.asarray(out.v_out) / V_IN


@pytest.fixture(scope="module")
def lubrication_only():
    # no gravity, air or capillary force: the bridge (Vt > 0, gamma = 0) is viscous only
    base = im.Params(h_film=50e-6, Vt=0.05, g=0.0, gamma=0.0, eta_air=0.0)
    return base, _eps_wet(base)


def test_lubrication_alone_is_the_literatures_form_exactly(lubrication_only):
    """v_out = eps (v_in - v0 ln(1 + h/delta)) - v0 ln(1 + s_c/delta): eps_wet =
    eps (1 - St_c / St) at every St, zero below St_c (captured in the film or the bridge)."""
    base, eps_wet = lubrication_only
    St_c = float(cf.critical_stokes(base))
    expected = np.maximum(float(base.eps) * (1 - St_c / ST), 0.0)
    np.testing.assert_allclose(eps_wet, expected, rtol=0, atol=1e-9)
    fit = im.fit_wet_restitution(ST, eps_wet)
    assert fit.St_c == pytest.approx(St_c, rel=1e-8)
    assert fit.e_dry == pytest.approx(float(base.eps), rel=1e-9)
    held = im.fit_wet_restitution(ST, eps_wet, e_dry=float(base.eps))
    assert held.St_c == pytest.approx(St_c, rel=1e-8) and held.stderr["e_dry"] == 0.0


def test_wet_restitution_with_gravity_and_the_bridge(lubrication_only):
    """The paper's bead in water-like liquids through a 50 um film: eps_wet rises from 0
    (captured below St ~ 14) towards its dry value; the capillary pull and the weight move
    St_c above lubrication's 11.2 and the high-St limit below eps (the bridge's loss)."""
    base = im.Params(h_film=50e-6, Vt=0.05)
    eps_wet = _eps_wet(base)
    assert np.all(np.diff(eps_wet) >= -1e-9)
    assert np.all(eps_wet[ST < 5] == 0) and np.all(eps_wet[ST > 50] > 0)
    fit = im.fit_wet_restitution(ST, eps_wet)
    lubrication = float(cf.critical_stokes(base))
    assert lubrication < fit.St_c < 2 * lubrication
    assert 0 < fit.stderr["St_c"] < 0.05 * fit.St_c  # the misfit of the form, stated
    # Joseph et al. (2001), Gondret et al. (2002): no rebound below St ~ 10
    assert 5 < fit.St_c < 30
    assert 0.6 < fit.e_dry < float(base.eps)
    assert "St_c = " in str(fit) and fit(fit.St_c / 2) == 0.0


def test_critical_stokes_grows_with_the_film_as_its_log():
    thin, thick = (im.Params(h_film=h, Vt=0.05) for h in (1e-6, 100e-6))
    grow = float(cf.critical_stokes(thick) - cf.critical_stokes(thin))
    assert grow == pytest.approx(np.log1p(100.0) - np.log1p(1.0), rel=1e-12)


def test_fit_errors_cover_the_truth_on_synthetic_data():
    """SYNTHETIC rebounds, eps_wet = 0.8 (1 - 10 / St) + 0.01 noise at 25 St from 20 to 2000,
    400 seeds: the +-1 sigma intervals of St_c and e_dry (given sigma, or estimated from the
    residuals) cover the truth ~68 % of the time (binomial 3 sigma: 0.61-0.75), no bias
    beyond 3 standard errors of the mean."""
    rng = np.random.default_rng(7)
    St = np.geomspace(20, 2000, 25)
    truth = {"e_dry": 0.8, "St_c": 10.0}
    hits = {(k, s): 0 for k in truth for s in ("given", "estimated")}
    offsets = []
    for _ in range(400):
        y = truth["e_dry"] * (1 - truth["St_c"] / St) + rng.normal(0, 0.01, St.size)
        for how, sigma in (("given", 0.01), ("estimated", None)):
            fit = im.fit_wet_restitution(St, y, sigma=sigma)
            for k in truth:
                hits[(k, how)] += abs(getattr(fit, k) - truth[k]) < fit.stderr[k]
            if how == "given":
                offsets.append(fit.St_c - truth["St_c"])
    for key, n in hits.items():
        assert 0.61 < n / 400 < 0.75, (key, n / 400)
    assert abs(np.mean(offsets)) < 3 * np.std(offsets) / np.sqrt(400)


def test_in_a_liquid_the_added_mass_enters_the_stokes_number():
    """A glass sphere immersed in a liquid of 1000 kg/m^3 (buoyancy=True, no gravity, no
    drag, a tensionless bridge): the form holds exactly with St = (m + m_f/2) v /
    (6 pi eta R^2), the inertia carrying half the displaced fluid (Maxey & Riley 1983), the
    Stokes number of immersed collisions; without the added mass it would be 20 % off."""
    base = im.Params(h_film=50e-6, Vt=0.05, g=0.0, gamma=0.0, eta_air=0.0, rho_air=1000.0)
    immersed = base.replace(buoyancy=True)
    R, v = float(base.R), V_IN
    m = 4 / 3 * np.pi * R**3 * 2500.0
    inertia = m + 0.5 * 4 / 3 * np.pi * R**3 * 1000.0
    eta = np.array([2e-4, 1e-3, 5e-3])
    St = inertia * v / (6 * np.pi * eta * R**2)
    p = immersed.replace(eta=eta)
    out = jax.vmap(im.impact, in_axes=(p.vmap_axes(), None))(p, v)
    St_c = float(cf.critical_stokes(immersed))
    np.testing.assert_allclose(np.asarray(out.v_out) / v, 0.82 * (1 - St_c / St), atol=1e-9)
    np.testing.assert_allclose(np.asarray(cf.stokes_number(p, v)), St, rtol=1e-13)
    assert float(immersed.ms) / float(base.ms) == pytest.approx(inertia / m, rel=1e-14)


@pytest.mark.parametrize("v_in", [0.05, 0.3])
def test_a_sphere_falling_in_a_liquid_matches_the_reference(v_in):
    """Gravity, buoyancy, added mass and the liquid's Stokes drag (eta_air, rho_air: the
    surrounding liquid's), through a film of the same liquid, fully immersed (no bridge):
    against the scipy model, the energy in counted with the buoyant weight."""
    p = im.Params(Vt=0.0, h_film=100e-6, eta=1e-3, eta_air=1e-3, rho_air=1000.0, buoyancy=True)
    hit = im.impact(p, v_in)
    from reference import impact_reference

    ref = impact_reference(p, v_in)
    assert bool(hit.stuck) == ref["stuck"]
    for key in ("v_out", "E_in", "loss_dry", "loss_visc", "loss_air", "t_end"):
        assert float(getattr(hit, key)) == pytest.approx(ref[key], rel=1e-6, abs=1e-15), key
    R, m = 1e-3, 4 / 3 * np.pi * 1e-9 * 2500.0
    m_f = 4 / 3 * np.pi * R**3 * 1000.0
    E_in = 0.5 * (m + m_f / 2) * v_in**2 + (m - m_f) * 9.81 * 100e-6
    assert float(hit.E_in) == pytest.approx(E_in, rel=1e-13)
    assert abs(float(hit.ledger_residual)) < 1e-9
