"""The dynamic bridge (`bridge="dynamic"`): a volume that gathers with time within reach.

Held to the static model as tau_b -> 0, to an independent scipy model that carries the
volume as a state of the ODE, to the ledger, to the paper's trend (the capillary loss falls
as the impact energy rises), to finite differences, and to fits that recover a known tau_b
from SYNTHETIC return maps."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import impactsim as im
from impactsim import paper
from impactsim._inference.fitfile import load_fit_file

from reference import dynamic_impact_reference

DYNAMIC = im.Params(bridge="dynamic")


def test_the_bridges_reach_and_time():
    """h_b = R sqrt(Vt / pi) (the rim gap of a bridge of volume Vt on a plate) and its
    capillary-wave time sqrt(rho_liq h_b^3 / gamma): 0.282 mm and 5.6e-4 s; with the paper's
    two-sphere half-gap R sqrt(Vt / 2 pi) the same formula gives its 3.3e-4 s."""
    assert float(DYNAMIC.h_b) == pytest.approx(1e-3 * math.sqrt(0.25 / math.pi), rel=1e-14)
    wave = math.sqrt(1000.0 * float(DYNAMIC.h_b) ** 3 / 0.072)
    assert float(DYNAMIC.bridge_time) == pytest.approx(wave, rel=1e-14)
    assert float(DYNAMIC.bridge_time) == pytest.approx(5.6e-4, abs=0.05e-4)
    assert paper.capillary_wave_time(DYNAMIC) == pytest.approx(3.3e-4, abs=0.05e-4)
    assert float(DYNAMIC.replace(tau_b=1e-3).bridge_time) == 1e-3
    assert float(DYNAMIC.s_start) == float(DYNAMIC.h_b)  # the impact starts at its reach
    assert float(DYNAMIC.replace(h_film=1e-3).s_start) == 1e-3
    assert float(im.Params().s_start) == 0.0


@pytest.mark.parametrize("H0", [0.005, 0.02])
def test_a_fast_bridge_is_the_static_model(H0):
    """tau_b -> 0: the volume is Vt from touch, and a drop's apex energies are the static
    model's to 1e-10 (the fall is flown to h_b and integrated from there to touch)."""
    static = im.drop(im.Params(), H0, 4)
    fast = im.drop(DYNAMIC.replace(tau_b=1e-14), H0, 4)
    np.testing.assert_allclose(np.asarray(fast.E), np.asarray(static.E), rtol=1e-10, atol=0)
    hits = jax.tree.map(np.asarray, (fast.impacts, static.impacts))
    for key in ("loss_cap", "loss_visc", "loss_dry", "s_end"):
        np.testing.assert_allclose(getattr(hits[0], key), getattr(hits[1], key), rtol=1e-9)


CASES = [
    ({}, 0.6),
    ({}, 0.15),  # caught by the bridge
    ({"h_film": 50e-6}, 0.3),  # a film inside the reach
    ({"h_film": 500e-6, "eta": 0.01}, 0.5),  # the reach inside a viscous film
    ({"tau_b": 2e-4, "Vt": 0.05}, 1.0),  # ruptures within reach
    ({"rho_liq": 970.0, "gamma": 0.021, "eta": 0.01, "theta": 0.3}, 0.8),  # an oil
]


@pytest.mark.parametrize("fields, v_in", CASES)
def test_dynamic_impact_matches_the_volume_as_an_ode_state(fields, v_in):
    p = DYNAMIC.replace(**fields)
    hit = im.impact(p, v_in)
    ref = dynamic_impact_reference(p, v_in)
    assert bool(hit.stuck) == ref["stuck"]
    for key in ("v_out", "loss_dry", "loss_cap", "loss_visc", "loss_air", "t_end", "s_end"):
        assert float(getattr(hit, key)) == pytest.approx(ref[key], rel=1e-6, abs=1e-14), key
    assert float(hit.E_in) == pytest.approx(ref["E_in"], rel=1e-13)
    assert abs(float(hit.ledger_residual)) < 1e-9
    if not ref["stuck"]:  # ruptured at the rupture gap of the volume gathered by then
        Vw = ref["fraction"] * float(p.Vw)
        s_c = float(im.forces.rupture_distance(p.Rb, Vw, p.theta))
        assert float(hit.s_end) == pytest.approx(s_c, rel=1e-8)
        assert s_c < float(p.s_c)


def test_the_capillary_loss_falls_as_the_impact_energy_rises():
    """The paper's inset: a faster impact leaves the liquid less time to gather, so its
    bridge is smaller and loses less; the static bridge loses the same at every energy. A
    slower bridge (larger tau_b) loses less at every energy."""
    v = jnp.sqrt(2 * jnp.geomspace(0.8e-6, 20e-6, 10) / DYNAMIC.m)
    for tau_b in (3.3e-4, 1e-3):
        p = DYNAMIC.replace(tau_b=tau_b)
        hits = jax.vmap(im.impact, in_axes=(None, 0))(p, v)
        assert not np.any(np.asarray(hits.stuck))
        loss = np.asarray(hits.loss_cap)
        assert np.all(np.diff(loss) < 0), loss
        if tau_b == 3.3e-4:
            faster = loss
    assert np.all(loss < faster)
    static = jax.vmap(lambda v: im.impact(im.Params(), v))(v)
    np.testing.assert_allclose(np.asarray(static.loss_cap), 0.2035e-6, rtol=2e-4)
    assert np.all(faster < np.asarray(static.loss_cap))


def test_derivatives_in_tau_b_match_finite_differences():
    def loss(tau_b, v):
        return im.impact(DYNAMIC.replace(tau_b=tau_b), v).loss_cap

    for v in (0.4, 1.2):
        d = float(jax.jacfwd(loss)(4e-4, v))
        h = 1e-7
        fd = (float(loss(4e-4 + h, v)) - float(loss(4e-4 - h, v))) / (2 * h)
        assert d < 0 and d == pytest.approx(fd, rel=1e-5)


def test_a_batch_over_tau_b_equals_single_impacts():
    taus = jnp.array([1e-4, 5e-4, 2e-3])
    batch = DYNAMIC.replace(tau_b=taus)
    hits = jax.vmap(im.impact, in_axes=(batch.vmap_axes(), None))(batch, 0.5)
    for i, tau in enumerate(np.asarray(taus)):
        one = im.impact(DYNAMIC.replace(tau_b=float(tau)), 0.5)
        assert float(hits.loss_cap[i]) == pytest.approx(float(one.loss_cap), rel=1e-12)


E_FIT = np.geomspace(0.8e-6, 3e-6, 12)


def test_fits_recover_a_known_tau_b_with_honest_errors():
    """SYNTHETIC return maps made with tau_b = 3.3e-4 s, 3 nJ of noise, 120 seeds, eps known
    (from dry impacts): the +-1 sigma interval of the fitted tau_b covers the truth ~68 % of
    the time (binomial 3 sigma: 0.54-0.81), and the errors' scale is right (z spread within
    20 % of 1)."""
    truth = DYNAMIC.replace(tau_b=3.3e-4)
    E_next = np.asarray(im.return_map(truth, E_FIT))
    rng = np.random.default_rng(3)
    z = []
    for _ in range(120):
        noisy = E_next + rng.normal(0, 3e-9, E_FIT.size)
        data = im.ReturnMap(E_FIT, noisy, sigma=np.full(E_FIT.size, 3e-9), comment="SYNTHETIC")
        fit = im.fit_return_map(data, truth.replace(tau_b=5e-4), ["tau_b"], profiles=())
        z.append((fit.values["tau_b"] - 3.3e-4) / fit.stderr["tau_b"])
    z = np.array(z)
    assert 0.54 < np.mean(np.abs(z) < 1) < 0.81
    assert 0.8 < np.std(z) < 1.2 and abs(np.mean(z)) < 3 / np.sqrt(len(z))


def test_the_paper_like_set_reports_tau_b_as_not_identified():
    """The SYNTHETIC paper-like return map (made quasi-static) fitted with the dynamic
    bridge, eps, Vt and tau_b free with the imaged Vt as a prior: tau_b comes out of the order
    of the capillary-wave time (3.3e-4 s, the paper's estimate) but is not identified by
    fifteen points at 5 nJ (its error ~80 %, correlated with eps at -0.98), and the report
    says so."""
    spec = load_fit_file("fits/paper-like/fit.toml")
    start = spec.params.replace(bridge="dynamic", tau_b=3.3e-4, delta=1e-6)
    fit = im.fit_return_map(spec.data, start, ["eps", "Vt", "tau_b"], priors=spec.priors)
    tau, error = fit.values["tau_b"], fit.stderr["tau_b"]
    assert 1e-5 < tau < 1e-2 and error > 0.5 * tau
    assert abs(np.log(tau / 3.3e-4)) < 3 * error / tau  # consistent with the estimate
    assert "tau_b is poorly identified" in fit.report()
