"""Drops and return maps (the paper): closed forms, the ledger, jit/vmap/grad.

All drops here use 12 bounces (the CLI default) so that they share one compilation.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import impactsim as im
from impactsim._experiment import flight
from impactsim._model import closed_forms

BOUNCES = 12


def _completed(d):
    return np.asarray(d.happened & ~d.stuck)


@pytest.mark.parametrize("eps", [0.5, 0.82, 0.97])
def test_dry_drop_without_air_has_eps_squared_return_map(eps):
    """E_{n+1} = eps^2 E_n. With gravity on during the ~10 us contact the restitution is
    eps (1 + O(g t_c / v)), t_c ~ v^(-1/5), so this oracle holds as g t_c / v -> 0, a term
    that scales as g^(2/5) H0^(-3/5) eps^(-6n/5): with g = 1e-15 m/s^2 from 10 km it stays
    below ~1e-9 over 12 bounces even at eps = 0.5 (the next test measures it at g = 9.81)."""
    p = im.Params(Vt=0.0, eta_air=0.0, eps=eps, g=1e-15)
    d = im.drop(p, 1e4, BOUNCES)
    E = np.asarray(d.E)
    assert _completed(d).all()
    np.testing.assert_allclose(E[1:] / E[:-1], eps**2, rtol=2e-9, atol=0)
    assert float(jnp.max(jnp.abs(d.ledger_residual))) < 1e-9


def test_gravity_during_contact_lowers_restitution_like_v_to_minus_six_fifths():
    """At g = 9.81 the dry return map falls short of eps^2 by a term ~ g t_c / v ~ v^(-6/5)
    (t_c ~ v^(-1/5) for Hertz): check the sign and the scaling over the bounces."""
    p = im.Params(Vt=0.0, eta_air=0.0)
    d = im.drop(p, 0.02, BOUNCES)
    E = np.asarray(d.E)
    deficit = 1.0 - E[1:] / (0.82**2 * E[:-1])
    v = np.sqrt(2 * E[:-1] / float(p.m))
    assert np.all(deficit > 1e-6) and np.all(deficit < 1e-3)
    scaled = deficit * v**1.2
    np.testing.assert_allclose(scaled, scaled[0], rtol=0.05)
    # the flights conserve energy exactly: each apex is the rebound speed's height
    v_out = np.asarray(d.impacts.v_out)
    np.testing.assert_allclose(E[1:], 0.5 * float(p.m) * v_out**2, rtol=1e-13)


def test_air_loss_per_flight_matches_first_order_stokes():
    """From apex n to apex n+1 the air takes half a flight at each energy (docs/model.md,
    section 8)."""
    p = im.Params(Vt=0.0)
    d = im.drop(p, 0.02, BOUNCES)
    E = np.asarray(d.E)
    flights = np.asarray(d.loss_air_fall + d.loss_air_rise)
    half = 0.5 * np.asarray(closed_forms.air_loss_flight(p, E))
    first_order = half[:-1] + half[1:]
    u = float(flight.drag_rate(p)) * np.sqrt(2 * E[:-1] / float(p.m)) / float(p.g)
    assert np.all(np.abs(flights / first_order - 1) < 1.5 * u)
    assert float(jnp.max(jnp.abs(d.ledger_residual))) < 1e-9


def test_paper_drop_is_captured_after_a_few_bounces():
    p = im.Params()  # the paper's experiment: 1 mm glass bead, Vt = 0.25, from 2 cm
    d = im.drop(p, 0.02, BOUNCES)
    E, stuck, happened = (np.asarray(x) for x in (d.E, d.stuck, d.happened))
    n = int(d.num_impacts)
    assert bool(d.captured) and 2 <= n <= 6
    assert stuck[n - 1] and not stuck[: n - 1].any() and not happened[n:].any()
    assert np.all(np.diff(E[:n]) < 0) and np.all(E[n:] == 0) and E[n - 1] > 0
    assert E[0] == pytest.approx(float(p.m * p.g) * 0.02, rel=1e-15)
    assert float(jnp.max(jnp.abs(d.ledger_residual))) < 1e-9
    # the capillary loss of every full bounce is the exact quasi-static integral
    cap = np.asarray(d.impacts.loss_cap)[: n - 1]
    np.testing.assert_allclose(cap, float(closed_forms.capillary_loss(p)), rtol=1e-7)
    t_apex, t_impact = np.asarray(d.t_apex), np.asarray(d.t_impact)
    assert np.all(np.diff(t_apex[: n + 1]) > 0) and np.all(t_impact[:n] > t_apex[:n])
    # first fall: the Stokes closed form
    assert t_impact[0] == pytest.approx(float(flight.fall(p, 0.02).duration), rel=1e-12)
    # after the capture nothing is integrated: the masked impacts take no step, report zeros
    for name in ("v_in", "E_in", "loss_dry", "t_end", "num_steps"):
        assert np.all(np.asarray(getattr(d.impacts, name))[n:] == 0), name
    assert np.all(np.isfinite(np.asarray(d.impacts.ledger_residual)))
    assert np.all(np.isfinite(np.asarray(d.impacts.eps_eff)))


def test_return_map_agrees_with_consecutive_apexes():
    p = im.Params()
    d = im.drop(p, 0.02, BOUNCES)
    n = int(d.num_impacts)
    E = np.asarray(d.E)
    E_next = np.asarray(im.return_map(p, E[:n]))
    np.testing.assert_allclose(E_next, E[1 : n + 1], rtol=1e-10, atol=0)
    assert E_next[-1] == 0.0  # the capture


def test_drop_vmaps_over_height_and_params_in_a_sweep():
    """A drop sweep is jit(vmap(drop)) over a grid: each point equals its own drop."""
    pytest.importorskip("xarray")
    from impactsim._sweep.sweeps import sweep

    p = im.Params()
    H0, eps = np.array([0.01, 0.02, 0.04]), np.array([0.7, 0.9])
    outputs = ("E", "t_apex", "num_impacts", "captured", "loss_cap", "dominant")
    ds = sweep(p, {"H0": H0, "eps": eps}, outputs, bounces=BOUNCES, chunk=4, progress=False)
    assert ds.E.dims == ("H0", "eps", "apex") and ds.sizes["apex"] == BOUNCES + 1
    assert ds.attrs["computed_blocks"] == 2  # blocks of 2 x 2, the second padded
    for i, j in np.ndindex(3, 2):
        one = im.drop(p.replace(eps=eps[j]), H0[i], BOUNCES)
        np.testing.assert_allclose(ds.E.values[i, j], np.asarray(one.E), rtol=1e-12)
        np.testing.assert_allclose(ds.t_apex.values[i, j], np.asarray(one.t_apex), rtol=1e-12)
        assert ds.num_impacts.values[i, j] == int(one.num_impacts)
        assert bool(ds.captured.values[i, j]) == bool(one.captured)
        losses = {c: float(np.sum(x)) for c, x in one.loss_per_bounce.items()}
        np.testing.assert_allclose(ds.loss_cap.values[i, j], losses["cap"], rtol=1e-12)
        assert ds.dominant.values[i, j] == list(losses).index(max(losses, key=losses.get))


def test_drop_gradients_against_central_differences():
    """d E_2 / d (eps, Vt, delta, H0) by reverse mode through the scan of impacts."""
    p, H0 = im.Params(), 0.02

    def E2(q, h):
        return im.drop(q, h, BOUNCES).E[2]

    grad_p, grad_h = jax.grad(E2, argnums=(0, 1))(p, jnp.float64(H0))
    assert np.isfinite(float(grad_h))
    assert all(np.isfinite(float(x)) for x in grad_p.float_fields().values())
    for name, ad in (("eps", grad_p.eps), ("Vt", grad_p.Vt), ("delta", grad_p.delta)):
        x0 = float(getattr(p, name))
        h = 1e-4 * x0
        up = float(E2(p.replace(**{name: x0 + h}), H0))
        down = float(E2(p.replace(**{name: x0 - h}), H0))
        assert float(ad) == pytest.approx((up - down) / (2 * h), rel=1e-5), name
    fd_h = (float(E2(p, H0 + 1e-6)) - float(E2(p, H0 - 1e-6))) / 2e-6
    assert float(grad_h) == pytest.approx(fd_h, rel=1e-5)


def test_integrated_flights_agree_with_the_closed_form():
    """the paper: the Stokes flight in closed form or integrated must agree."""
    p = im.Params()
    closed = im.drop(p, 0.02, BOUNCES)
    integrated = im.drop(p, 0.02, BOUNCES, flight="integrated")
    np.testing.assert_allclose(np.asarray(integrated.E), np.asarray(closed.E), rtol=1e-9)
    np.testing.assert_allclose(np.asarray(integrated.t_apex), np.asarray(closed.t_apex), rtol=1e-9)
    for name in ("loss_air_fall", "loss_air_rise"):
        a, b = np.asarray(getattr(integrated, name)), np.asarray(getattr(closed, name))
        np.testing.assert_allclose(a, b, rtol=1e-7, atol=1e-20)
    assert float(jnp.max(jnp.abs(integrated.ledger_residual))) < 1e-9


def test_an_apex_below_the_film_is_captured_in_the_film(capsys):
    """A 2 mm film: the bounces decay until an apex falls short of it (a known
    limits); the drop stops there, and the report says so."""
    from impactsim.report import drop_table

    p = im.Params(Vt=0.0, h_film=2e-3)
    d = im.drop(p, 0.02, BOUNCES)
    E, stuck, happened = (np.asarray(x) for x in (d.E, d.stuck, d.happened))
    n = int(d.num_impacts)
    assert 2 < n < BOUNCES and bool(d.captured)
    assert stuck[n] and not happened[n] and not stuck[:n].any()
    m_g_film = float(p.m * p.g * p.h_film)
    assert 0 < E[n] < m_g_film and np.all(E[:n] > m_g_film) and np.all(E[n + 1 :] == 0)
    assert float(jnp.max(jnp.abs(d.ledger_residual))) < 1e-9
    assert np.all(np.asarray(d.impacts.loss_visc)[:n] > 0)  # the film's lubrication
    assert "captured in the film" in drop_table(d)


def test_drop_rejects_bad_input():
    p = im.Params()
    with pytest.raises(ValueError, match="bounces"):
        im.drop(p, 0.02, 0)
    with pytest.raises(ValueError, match="H0"):
        im.drop(p, float("nan"), BOUNCES)
    with pytest.raises(ValueError, match="above the film"):
        im.drop(p.replace(h_film=1e-4), 5e-5, BOUNCES)
    with pytest.raises(ValueError, match="sphere-plate"):
        im.drop(im.Params(geometry="sphere-sphere"), 0.02, BOUNCES)
    with pytest.raises(ValueError, match="gravity"):
        im.drop(p.replace(g=0.0), 0.02, BOUNCES)
    with pytest.raises(ValueError, match="E_n"):
        im.return_map(p, jnp.array([1e-6, -1e-7]))
    with pytest.raises(ValueError, match="flight"):
        im.drop(p, 0.02, BOUNCES, flight="verlet")


def test_drop_sensitivity_against_central_differences():
    """`sensitivity(..., H0=...)`: apex energies and times by jacfwd through the drop,
    against central differences of `drop` itself."""
    p, H0 = im.Params(), 0.02
    wrt = ("eps", "Vt", "delta", "gamma")
    outputs = ("E_1", "E_2", "t_apex_2", "loss_cap")
    sens = im.sensitivity(p, H0=H0, bounces=BOUNCES, outputs=outputs, wrt=wrt)
    assert sens.jacobian.shape == (4, 4) and "drop from H0 = 0.02" in sens.report()

    def measured(q):
        d = im.drop(q, H0, BOUNCES)
        return np.array([d.E[1], d.E[2], d.t_apex[2], np.sum(d.impacts.loss_cap)])

    np.testing.assert_allclose(sens.values, measured(p), rtol=1e-12)
    for j, name in enumerate(wrt):
        x = float(getattr(p, name))
        h = 1e-5 * x
        fd = (measured(p.replace(**{name: x + h})) - measured(p.replace(**{name: x - h}))) / (2 * h)
        np.testing.assert_allclose(sens.jacobian[:, j], fd, rtol=1e-5, atol=1e-9 * np.abs(fd).max())
    with pytest.raises(ValueError, match="unknown output"):
        im.sensitivity(p, H0=H0, bounces=2, outputs=("E_3",))
    with pytest.raises(ValueError, match="not both"):
        im.sensitivity(p, 0.6, H0=H0)
