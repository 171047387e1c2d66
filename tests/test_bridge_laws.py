"""The alternative bridge laws (Willett's full fit, Lian's rupture, the DEM codes' radius at
a wall): each against its published formula, the loss against quadrature, the impact against
the scipy reference model, the ledger, and the presets' worked values."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import quad

import impactsim as im
from impactsim._model import closed_forms as cf
from impactsim._model import forces

from reference import impact_reference, willett_full_force

VOLUMES, ANGLES = [1e-3, 0.05, 0.25, 0.8], [0.0, 0.3, 0.8]


@pytest.mark.parametrize("Vt", VOLUMES)
@pytest.mark.parametrize("theta", ANGLES)
@pytest.mark.parametrize("wall_radius", ["2R", "R"])
def test_full_fit_force_is_the_published_formula_at_sampled_gaps(Vt, theta, wall_radius):
    p = im.Params(Vt=Vt, theta=theta, capillary="willett-full", wall_radius=wall_radius)
    Rb, gamma, V = float(p.Rb), float(p.gamma), Vt * float(p.R) ** 3
    gaps = float(p.s_c) * np.array([0.0, 1e-6, 1e-3, 0.02, 0.1, 0.4, 0.7, 1.0])
    got = np.asarray(forces.capillary_force_full(gaps, p.Rb, p.gamma, p.Vw, p.theta))
    expected = [-willett_full_force(s, Rb, gamma, V, theta) for s in gaps]
    np.testing.assert_allclose(got, expected, rtol=1e-12)
    assert float(p.F0) == pytest.approx(-expected[0], rel=1e-12)  # the pull in contact
    # the force law the impact integrates is the same function
    c = im.Params(Vt=Vt, theta=theta, capillary="willett-full", wall_radius=wall_radius)
    from impactsim._model import laws

    coef = laws.Coefficients.from_params(c)
    f_cap = [laws.withdrawal_law(s, 0.0, coef)[0] + coef.weight for s in gaps]
    np.testing.assert_allclose(np.asarray(f_cap), expected, rtol=1e-12)


def test_closed_form_is_the_small_bridge_limit_of_the_full_fit():
    """Willett's closed form (eq. 12) is his full fit's limit for small bridges (at V* =
    1e-5 within 3 % to S = 1); at V* ~ 0.03 (the paper's bead) the fit pulls 17 % less at
    contact and more far out."""
    for Vt, tol in [(8e-5, 0.03)]:
        full, simple = im.Params(Vt=Vt, capillary="willett-full"), im.Params(Vt=Vt)
        gaps = float(simple.Rb * jnp.sqrt(simple.Vw)) * np.linspace(0.0, 1.0, 21)
        ratio = np.asarray(
            forces.capillary_force_full(gaps, full.Rb, full.gamma, full.Vw, full.theta)
            / forces.capillary_force(gaps, simple.F0, simple.Rb, simple.Vw)
        )
        assert np.all(np.abs(ratio - 1) < tol), ratio
    paper = im.Params(capillary="willett-full")
    assert float(paper.F0 / im.Params().F0) == pytest.approx(0.834, abs=1e-3)


@pytest.mark.parametrize("Vt", VOLUMES)
@pytest.mark.parametrize("theta", ANGLES)
@pytest.mark.parametrize("geometry", ["sphere-plate", "sphere-sphere"])
def test_full_fit_capillary_loss_matches_quadrature(Vt, theta, geometry):
    p = im.Params(Vt=Vt, theta=theta, geometry=geometry, capillary="willett-full")
    Rb, gamma, V = float(p.Rb), float(p.gamma), Vt * float(p.R) ** 3
    integral, _ = quad(
        lambda s: willett_full_force(s, Rb, gamma, V, theta),
        0.0,
        float(p.s_c),
        epsabs=0,
        epsrel=1e-13,
        limit=200,
    )
    assert float(cf.capillary_loss(p)) == pytest.approx(integral, rel=1e-12)


def test_rupture_and_wall_radius_give_the_codes_worked_values():
    """R = 1 mm, gamma = 0.072 N/m, V = 0.25 R^3: the pull in contact and the rupture
    distance of impactsim (Willett at 2R), MercuryDPM (2R, Lian) and YADE (Willett at R)."""
    values = {
        name: (float(p.F0) * 1e3, float(p.s_c) * 1e3)
        for name, p in ((n, im.dem_preset(n)) for n in im.DEM_PRESETS)
    }
    assert values["impactsim"] == pytest.approx((0.9048, 0.6498), abs=1e-4)
    assert values["mercurydpm"] == pytest.approx((0.9048, 0.6300), abs=1e-4)
    assert values["yade"] == pytest.approx((0.4524, 0.6696), abs=1e-4)
    assert values["yade"][0] == pytest.approx(values["impactsim"][0] / 2, rel=1e-15)
    for theta in (0.0, 0.7):  # Lian: (1 + theta/2) V^(1/3), whatever the radius
        for wall in ("2R", "R"):
            p = im.Params(theta=theta, rupture="lian", wall_radius=wall)
            expected = (1 + theta / 2) * (0.25 * 1e-9) ** (1 / 3)
            assert float(p.s_c) == pytest.approx(expected, rel=1e-14)


# each law in a full impact with every channel on (gravity, air, a film for one): the
# fused machine against the scipy reference, which computes the law on its own
LAWS = [
    dict(capillary="willett-full"),
    dict(capillary="willett-full", theta=0.5, Vt=0.05, h_film=20e-6),
    dict(rupture="lian"),
    dict(wall_radius="R"),
    dict(wall_radius="R", rupture="lian", capillary="willett-full", eta=0.02),
]


@pytest.mark.parametrize("fields", LAWS)
@pytest.mark.parametrize("v_in", [0.08, 0.6])
def test_each_law_in_an_impact_matches_the_reference_and_closes_the_ledger(fields, v_in):
    p = im.Params(**fields)
    hit = im.impact(p, v_in)
    ref = impact_reference(p, v_in)
    assert bool(hit.stuck) == ref["stuck"]
    for key in ("v_out", "loss_dry", "loss_cap", "loss_visc", "loss_air", "t_end"):
        assert float(getattr(hit, key)) == pytest.approx(ref[key], rel=1e-6, abs=1e-14), key
    assert abs(float(hit.ledger_residual)) < 1e-9
    if not ref["stuck"]:
        assert float(hit.s_end) == pytest.approx(float(p.s_c), rel=1e-12)


@pytest.mark.parametrize("fields", [f for f in LAWS if "h_film" not in f])
def test_capillary_only_impact_loses_the_integral_of_each_law(fields):
    p = im.Params(**{**fields, "g": 0.0, "eta": 0.0, "eta_air": 0.0, "eps": 1.0})
    hit = im.impact(p, 0.4)
    assert float(hit.E_in - hit.E_out) == pytest.approx(float(cf.capillary_loss(p)), rel=1e-7)


def test_full_fit_loss_derivatives_match_finite_differences():
    def loss(Vt, theta):
        return cf.capillary_loss(im.Params(Vt=Vt, theta=theta, capillary="willett-full"))

    def impact_loss(Vt):
        p = im.Params(Vt=Vt, g=0.0, eta=0.0, eta_air=0.0, eps=1.0, capillary="willett-full")
        return im.impact(p, 0.4).loss_cap

    Vt, theta, h = 0.2, 0.4, 1e-5
    grad = jax.grad(loss, argnums=(0, 1))(Vt, theta)
    fd_Vt = (loss(Vt + h, theta) - loss(Vt - h, theta)) / (2 * h)
    fd_theta = (loss(Vt, theta + h) - loss(Vt, theta - h)) / (2 * h)
    assert float(grad[0]) == pytest.approx(float(fd_Vt), rel=1e-7)
    assert float(grad[1]) == pytest.approx(float(fd_theta), rel=1e-7)
    # through the integrator: its derivative is the closed form's (at theta = 0)
    d_impact = jax.jacfwd(impact_loss)(Vt)
    assert float(d_impact) == pytest.approx(float(jax.grad(loss)(Vt, 0.0)), rel=1e-6)


def test_presets_side_by_side_in_one_batch():
    """One vmapped batch of speeds per preset: the losses differ by the conventions alone,
    and each capillary loss is its law's integral (the dry and air channels barely move)."""
    speeds = jnp.array([0.4, 0.8, 1.6])
    losses = {}
    for name in im.DEM_PRESETS:
        p = im.dem_preset(name, eta=0.0)
        batch = jax.vmap(lambda v, p=p: im.impact(p, v))(speeds)
        assert np.all(np.abs(np.asarray(batch.ledger_residual)) < 1e-9)
        assert not np.any(np.asarray(batch.stuck))
        losses[name] = np.asarray(batch.loss_cap)
        # no lubrication: the withdrawal's loss is the quasi-static integral at each speed
        np.testing.assert_allclose(losses[name], float(cf.capillary_loss(p)), rtol=1e-6)
    ratio = losses["yade"] / losses["impactsim"]
    assert np.all((ratio > 0.6) & (ratio < 0.7))  # half the pull over a longer reach
    assert math.isclose(
        float(cf.capillary_loss(im.dem_preset("mercurydpm"))),
        float(cf.capillary_loss(im.Params(rupture="lian"))),
    )
