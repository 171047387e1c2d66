"""Fits of eps, Vt, delta through the simulator: coverage, convergence, identification, errors,
and the trajectory fit against the return-map route.

All data here are SYNTHETIC: the model's own return map plus Gaussian noise, or the simulated
paper drop (1 mm glass bead, water, 2 cm) seen at 491.3 frames/s with 5 um of tracking noise.
Every return-map fit in this file has at most 16 points and 4 free entries, so one compiled
solver serves them all (one file: one process under pytest-xdist, one compilation).
"""

import json
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import impactsim as im
from impactsim._experiment.tracking import noise_estimate
from impactsim._inference.coordinates import (
    Z_LIMIT,
    _dnatural_np,
    _natural,
    _natural_np,
    to_unconstrained,
)
from impactsim._inference.fit_result import FitError
from impactsim._inference.fitfile import load_fit_file
from impactsim._inference.fitting import fit_return_map
from impactsim._inference.least_squares import (
    LOSSES,
    _gauss_newton_gain,
    _settled,
    _solve,
    plain_residuals,
    robust_residuals,
)
from impactsim._inference.problem import _Problem
from impactsim._inference.trajectory_fit import fit_trajectory
from impactsim.cli import main

SIGMA = 5e-9  # J per apex energy
WATER = im.Params()
OIL = im.Params(eta=0.01, gamma=0.021)  # a 10 mPa s silicone oil
WATER_E = np.linspace(0.5e-6, 2.4e-6, 15)
OIL_E = np.linspace(0.6e-6, 4e-6, 15)
N_SEEDS = 50
# 68.3% coverage over 50 seeds: binomial sd 0.066, accepted within 3 sd
COVERAGE = (0.683 - 3 * 0.066, 0.683 + 3 * 0.066)


@pytest.fixture(scope="module")
def clean_maps():
    return {
        "water": np.asarray(im.return_map(WATER, WATER_E)),
        "oil": np.asarray(im.return_map(OIL, OIL_E)),
    }


def noisy(E_n, E_next, seed, sigma=SIGMA):
    rng = np.random.default_rng(seed)
    n = len(E_n)
    return im.ReturnMap(E_n, E_next + sigma * rng.standard_normal(n), np.full(n, sigma))


def _coverage(truth, fits, names):
    for name in names:
        z = np.array(
            [(f.values[name] - float(getattr(truth, name))) / f.stderr[name] for f in fits]
        )
        inside = np.mean(np.abs(z) < 1)
        assert COVERAGE[0] <= inside <= COVERAGE[1], (name, inside)
        assert abs(np.mean(z)) < 0.5, (name, np.mean(z))  # no bias beyond a half error bar


@pytest.mark.slow
def test_water_coverage_of_eps_and_vt(clean_maps):
    """delta fixed (water does not identify it): eps and Vt within 1 sigma ~68% of seeds."""
    start = WATER.replace(eps=0.75, Vt=0.15)
    fits = [
        fit_return_map(noisy(WATER_E, clean_maps["water"], seed), start, ("eps", "Vt"))
        for seed in range(N_SEEDS)
    ]
    _coverage(WATER, fits, ("eps", "Vt"))
    assert all(f.converged for f in fits)


@pytest.mark.slow
def test_oil_coverage_of_all_three(clean_maps):
    """All three free in the oil, with the bridge volume measured independently (a prior
    whose mean scatters like a measurement): each within 1 sigma ~68% of seeds."""
    start = OIL.replace(eps=0.75, Vt=0.15, delta=3e-6)
    fits = []
    for seed in range(N_SEEDS):
        rng = np.random.default_rng(10_000 + seed)
        prior = (0.25 + 0.06 * rng.standard_normal(), 0.06)
        data = noisy(OIL_E, clean_maps["oil"], seed)
        fits.append(fit_return_map(data, start, priors={"Vt": prior}, profiles=()))
    _coverage(OIL, fits, ("eps", "Vt", "delta"))


@pytest.mark.parametrize("case", ["water", "oil"])
def test_converges_from_poor_starting_points(clean_maps, case):
    """eps = 0.5, Vt ten times small, delta a hundred times large: back to the truth."""
    truth, E_n = (WATER, WATER_E) if case == "water" else (OIL, OIL_E)
    data = noisy(E_n, clean_maps[case], seed=7)
    start = truth.replace(eps=0.5, Vt=0.025, delta=1e-4)
    fit = fit_return_map(data, start, priors={"Vt": (0.25, 0.06)}, profiles=())
    assert fit.converged and fit.chi2 < fit.dof + 4 * math.sqrt(2 * fit.dof)
    for name in ("eps", "Vt"):
        assert abs(fit.values[name] - float(getattr(truth, name))) < 3 * fit.stderr[name]
    if case == "oil":  # noise-free data identify all three: the truth to solver accuracy
        exact = im.ReturnMap(E_n, clean_maps[case], np.full(len(E_n), SIGMA))
        fit = fit_return_map(exact, truth.replace(eps=0.5, Vt=0.025, delta=1e-4), profiles=())
        for name in ("eps", "Vt", "delta"):
            assert fit.values[name] == pytest.approx(float(getattr(truth, name)), rel=1e-4)


def test_water_flags_delta_and_oil_does_not():
    """The shipped SYNTHETIC data sets (fits/): with water delta is flagged and its profile
    stays open; the oil pins it, with a closed likelihood-ratio interval around the truth."""
    # the water half: test_cli_fits_the_paper_like_file_and_writes_result_and_plot
    oil = load_fit_file("fits/silicone-oil/fit.toml").run()
    assert oil.warnings() == []
    lo, hi = oil.profiles["delta"].interval
    assert lo < 1e-6 < hi and hi / lo < 3
    # the profile interval and the curvature error agree where delta is identified
    se_log = float(oil.stderr_log[oil.names.index("delta")])
    assert math.log(hi / lo) / 2 == pytest.approx(se_log, rel=0.25)


def test_jacobian_and_loss_gradient_match_central_differences(clean_maps):
    """The Jacobian behind the fit (forward mode through the simulator) and the loss
    gradient 2 J^T r against central differences of the public return_map, in the fit's
    own coordinates, at a point off the optimum (a fit stopped early by a loose tol)."""
    data = noisy(OIL_E, clean_maps["oil"], seed=3)
    rough = fit_return_map(data, OIL.replace(eps=0.7, Vt=0.12, delta=4e-6), tol=0.5, profiles=())
    z = np.array([to_unconstrained(n, v) for n, v in rough.values.items()])

    def residuals(z):
        p = OIL.replace(eps=1 / (1 + math.exp(-z[0])), Vt=math.exp(z[1]), delta=math.exp(z[2]))
        return (np.asarray(im.return_map(p, OIL_E)) - np.asarray(data.E_next)) / SIGMA

    h = 1e-5
    steps = [h * e for e in np.eye(3)]
    fd = np.stack([(residuals(z + d) - residuals(z - d)) / (2 * h) for d in steps], 1)
    J, r = np.asarray(rough.jacobian), np.asarray(rough.residuals)
    np.testing.assert_allclose(J, fd, rtol=0, atol=1e-5 * np.abs(fd).max())
    np.testing.assert_allclose(r, residuals(z), rtol=1e-9, atol=1e-6)
    loss = [np.sum(residuals(z + d) ** 2) - np.sum(residuals(z - d) ** 2) for d in steps]
    grad_fd = np.array(loss) / (2 * h)
    grad = 2 * J.T @ r
    assert np.linalg.norm(grad) > 10  # off the optimum: a gradient worth checking
    np.testing.assert_allclose(grad, grad_fd, rtol=1e-5, atol=1e-5 * np.abs(grad_fd).max())


def test_prior_combines_like_an_independent_measurement(clean_maps):
    """With a Gaussian prior mu +- s on Vt, the fitted Vt is the inverse-variance mean of
    the data's own estimate and mu (exact for a linear model; here to 5% of an error)."""
    data = noisy(WATER_E, clean_maps["water"], seed=11)
    free = ("eps", "Vt")
    alone = fit_return_map(data, WATER, free)
    v_d, s_d = alone.values["Vt"], alone.stderr["Vt"]
    mu, s_p = v_d + s_d, s_d  # a measurement one error bar away: the linear regime
    both = fit_return_map(data, WATER, free, priors={"Vt": (mu, s_p)})
    w_d, w_p = 1 / s_d**2, 1 / s_p**2
    expected = (w_d * v_d + w_p * mu) / (w_d + w_p)
    expected_se = 1 / math.sqrt(w_d + w_p)
    assert both.values["Vt"] == pytest.approx(expected, abs=0.05 * expected_se)
    assert both.stderr["Vt"] == pytest.approx(expected_se, rel=0.05)
    assert both.chi2_prior > 0 and f"prior {mu:g} +/- {s_p:g}" in both.report()


def test_global_fit_shares_eps_between_liquids(clean_maps):
    """Water and oil, eps shared, Vt per liquid: the shared eps is the inverse-variance
    mean of the two single-liquid fits (exact for a linear model; here to 10% of an error)."""
    water = noisy(WATER_E[::2], clean_maps["water"][::2], seed=21)
    oil = noisy(OIL_E[::2], clean_maps["oil"][::2], seed=22)
    free = ("eps", "Vt")
    singles = {
        "water": fit_return_map(water, WATER, free),
        "oil": fit_return_map(oil, OIL, free),
    }
    both = fit_return_map(
        {"water": water, "oil": oil}, {"water": WATER, "oil": OIL}, free, shared=("eps",)
    )
    assert both.names == ("eps", "Vt[water]", "Vt[oil]")
    w = {k: 1 / f.stderr["eps"] ** 2 for k, f in singles.items()}
    expected = sum(w[k] * singles[k].values["eps"] for k in w) / sum(w.values())
    assert both.values["eps"] == pytest.approx(expected, abs=0.1 / math.sqrt(sum(w.values())))
    assert both.stderr["eps"] == pytest.approx(1 / math.sqrt(sum(w.values())), rel=0.1)
    assert set(both.params) == {"water", "oil"}
    assert float(both.params["oil"].eta) == 0.01


def test_reported_values_and_derivatives_use_the_models_clipped_transform():
    """The host's p(z) and dp/dz (values and covariances of a fit) are the model's own,
    `_natural` with z clipped to +-Z_LIMIT, checked against it and its JAX derivative; past
    the clip a log-mapped Vt was reported exp(z) (150x the model's value at z = 35)."""
    z = np.array([-45.0, -31.0, -29.5, -3.0, 0.0, 2.0, 29.5, 31.0, 35.0, 45.0])
    for hi in (math.inf, 1.0, math.pi / 2, math.nan):
        his = np.full(z.shape, hi)
        model = np.asarray(_natural(jnp.asarray(z), jnp.asarray(his)))
        np.testing.assert_allclose(_natural_np(z, his), model, rtol=1e-14)
        slope = jax.vmap(jax.grad(lambda x, h=hi: _natural(x, jnp.asarray(h))))(jnp.asarray(z))
        np.testing.assert_allclose(_dnatural_np(z, his), np.asarray(slope), rtol=1e-12, atol=0)
    assert _natural_np(np.array([35.0]), np.array([math.inf]))[0] == math.exp(Z_LIMIT)


def test_a_global_fit_without_sigma_weighs_every_point_alike(clean_maps):
    """The stated rule: without sigma, one unknown noise for every point of every set, so
    the fit is the one with any common sigma, its errors scaled by sqrt(reduced chi^2).
    (A scale per set, each set's own mean energy, weighed the water's lower energies up.)"""
    high = 3.0 * OIL_E[::2]  # oil dropped from higher: the sets' mean energies differ 4x
    weighted = {
        "water": noisy(WATER_E[::2], clean_maps["water"][::2], seed=31),
        "oil": noisy(high, np.asarray(im.return_map(OIL, high)), seed=32),
    }
    bare = {k: im.ReturnMap(d.E_n, d.E_next) for k, d in weighted.items()}
    args = ({"water": WATER, "oil": OIL}, ("eps", "Vt"))
    known = fit_return_map(weighted, *args, shared=("eps",), profiles=())
    unknown = fit_return_map(bare, *args, shared=("eps",), profiles=())
    assert not unknown.absolute_sigma and known.absolute_sigma
    for name in known.names:
        # the same optimum, to what the stopping rule can tell apart: both fits stop at the
        # simulator's own noise floor (residual_noise), where on one CPU the two weightings
        # stopped 3e-6 of a standard error apart (rel 3e-7); a scale per set, each set's mean
        # energy, moves them by 0.9-1.5 standard errors
        shift = abs(unknown.values[name] - known.values[name])
        assert shift <= 1e-4 * known.stderr[name]
        scaled = known.stderr[name] * math.sqrt(known.redchi)
        assert unknown.stderr[name] == pytest.approx(scaled, rel=1e-5)
    with pytest.raises(ValueError, match="every data set has sigma or none"):
        fit_return_map({"water": weighted["water"], "oil": bare["oil"]}, *args)


@pytest.mark.parametrize("loss", ["linear", "soft_l1", "huber", "cauchy"])
def test_robust_residuals_carry_scipys_losses(loss):
    """sum r~^2 = sum f^2 rho((r/f)^2) with rho as scipy.optimize.least_squares defines it,
    and plain_residuals inverts the map."""
    f = 2.0
    r = np.linspace(-9.0, 9.0, 37)
    u = (r / f) ** 2
    rho = {
        "linear": u,
        "soft_l1": 2 * (np.sqrt(1 + u) - 1),
        "huber": np.where(u <= 1, u, 2 * np.sqrt(u) - 1),
        "cauchy": np.log1p(u),
    }[loss]
    robust = np.asarray(robust_residuals(r, LOSSES.index(loss), f))
    np.testing.assert_allclose(robust**2, f**2 * rho, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(plain_residuals(robust, loss, f), r, rtol=1e-10, atol=1e-12)


def test_robust_loss_resists_outliers(clean_maps):
    """Two points knocked 40 sigma off (a mis-tracked apex): least squares is pulled away
    from the truth, soft_l1 (the same compiled solver) is not."""
    data = noisy(WATER_E, clean_maps["water"], seed=5)
    E_next = np.asarray(data.E_next).copy()
    E_next[[4, 10]] += 40 * SIGMA
    spoiled = im.ReturnMap(WATER_E, E_next, data.sigma)
    free = ("eps", "Vt")
    plain = fit_return_map(spoiled, WATER, free)
    robust = fit_return_map(spoiled, WATER, free, loss="soft_l1", f_scale=2.0)
    assert plain.redchi > 20 and robust.loss == "soft_l1"
    assert "robust loss          = soft_l1" in robust.report()
    truth_z = lambda f, n: abs(f.values[n] - float(getattr(WATER, n))) / f.stderr[n]  # noqa: E731
    assert truth_z(robust, "Vt") < 3 and truth_z(robust, "eps") < 3
    assert abs(plain.values["Vt"] - 0.25) > 3 * abs(robust.values["Vt"] - 0.25)
    with pytest.raises(ValueError, match="loss must be one of"):
        fit_return_map(spoiled, WATER, free, loss="l1")


def _resolved_to_a_micron(z, args):
    """A model that resolves its value to 1e-6 (as a simulator does to its tolerance): a
    staircase in value with slope 1; the best plateau is [0.9999995, 1.0000005)."""
    value = z + jax.lax.stop_gradient(jnp.round(z * 1e6) / 1e6 - z)
    return value - 1.0000004


def _rosenbrock(z, args):
    return jnp.stack([10 * (z[1] - z[0] ** 2), 1 - z[0]])


@pytest.mark.parametrize("z0", [3.0, 0.5, -1.0])
def test_a_solve_at_the_models_resolution_ends_converged(z0):
    import optimistix as optx

    # On the best plateau every trial step is rejected (no decrease), so optimistix's own
    # test, which only runs on accepted steps, spends ~30 steps of a 20-step budget here
    budget = 20
    stock = optx.LevenbergMarquardt(rtol=1e-8, atol=1e-8)
    spent = optx.least_squares(
        _resolved_to_a_micron, stock, jnp.array([z0]), None, max_steps=budget, throw=False
    )
    assert spent.result == optx.RESULTS.nonlinear_max_steps_reached
    # the fits' solver ends once its trust region is below the tolerance, on that plateau,
    # and says so (code 4): the fit then stands if chi^2 is stationary there, as it is
    sol = _solve(_resolved_to_a_micron, jnp.array([z0]), None, 1e-8, budget)
    assert int(sol.code) == 4 and int(sol.steps) < budget
    assert abs(float(sol.z[0]) - 1.0) < 0.5e-6
    assert _settled(sol, 1)
    # ... not where a Gauss-Newton step would still lower it (a failure boundary, say)
    away = eqx.tree_at(lambda s: s.residuals, sol, sol.residuals + 10.0 * sol.jacobian[:, 0])
    assert not _settled(away, 1)
    # ... and does not stop early where a descent goes on: Rosenbrock's curved valley
    valley = _solve(_rosenbrock, jnp.array([-1.2, 1.0]), None, 1e-10, 200)
    assert int(valley.code) in (0, 4) and _settled(valley, 2)
    np.testing.assert_allclose(np.asarray(valley.z), [1.0, 1.0], atol=1e-8)


def test_failures_say_why(clean_maps, monkeypatch):
    data = noisy(WATER_E, clean_maps["water"], seed=1)
    with pytest.raises(FitError, match="captures every bounce"):
        fit_return_map(data, WATER.replace(eps=0.05), ("eps", "Vt"))
    # A spent step budget. The solver's own report of it, on a cheap problem (Rosenbrock's
    # valley, 2 steps from far away), then its translation into FitError on a real fit
    # (a different fit_steps would compile the simulator's solver again: ~1 min).
    spent = _solve(_rosenbrock, jnp.array([-1.2, 1.0]), None, 1e-8, 2)
    assert int(spent.code) == 1 and int(spent.steps) == 2
    real_solve = _Problem.solve

    def solve_spending_the_budget(self, z0, held=None, away=True):
        sol = real_solve(self, z0, held)
        # away from the optimum: residuals a Gauss-Newton step could still lower
        residuals = sol.residuals + 10.0 * sol.jacobian[:, 0] if away else sol.residuals
        return eqx.tree_at(lambda s: (s.code, s.residuals), sol, (jnp.asarray(1), residuals))

    with monkeypatch.context() as patch:
        patch.setattr(_Problem, "solve", solve_spending_the_budget)
        with pytest.raises(FitError, match="no convergence within 200 .* raise fit_steps"):
            fit_return_map(data, WATER, ("eps", "Vt"), profiles=())
    # ... but at the optimum, where only the step test failed (it cannot pass below the
    # simulator's resolution), the fit stands, and says so
    with monkeypatch.context() as patch:
        patch.setattr(_Problem, "solve", lambda *a, **k: solve_spending_the_budget(*a, away=False))
        fit = fit_return_map(data, WATER, ("eps", "Vt"), profiles=())
        assert fit.converged and "chi^2 stationary after" in fit.message
    with pytest.raises(ValueError, match="not finite"):
        im.ReturnMap(WATER_E, np.r_[clean_maps["water"][:-1], np.nan], np.full(15, SIGMA))
    with pytest.raises(ValueError, match="unknown parameter 'colour'"):
        fit_return_map(data, WATER, ("eps", "colour"))
    with pytest.raises(ValueError, match="not a free parameter"):
        fit_return_map(data, WATER, ("eps",), priors={"Vt": (0.25, 0.06)})
    with pytest.raises(ValueError, match="cannot be freed from 0"):
        fit_return_map(data, WATER.replace(Vt=0.0), ("eps", "Vt"))
    with pytest.raises(ValueError, match="sd > 0"):
        fit_return_map(data, WATER, ("eps", "Vt"), priors={"Vt": (0.25, 0.0)})


def test_cli_fits_the_paper_like_file_and_writes_result_and_plot(capsys, tmp_path):
    main(["fit", "fits/paper-like/fit.toml", "--out", str(tmp_path)])
    out = capsys.readouterr().out
    assert "[[Variables]]" in out and "[[Correlations]]" in out and "WARNING: delta" in out
    result = json.loads((tmp_path / "result.json").read_text())
    assert set(result["values"]) == {"eps", "Vt", "delta"}
    assert result["values"]["eps"] == pytest.approx(0.82, abs=3 * result["stderr"]["eps"])
    assert "SYNTHETIC" in result["comment"]["data"]
    assert any(w.startswith("delta is poorly identified") for w in result["warnings"])
    assert result["profiles"]["delta"]["interval"] == [None, None]  # open both ways
    assert (tmp_path / "fit.png").stat().st_size > 10_000


def test_cli_fits_a_csv_with_options(capsys, tmp_path):
    main(
        [
            "fit",
            "fits/silicone-oil/return_map.csv",
            "--free",
            "eps,Vt",
            "--set",
            "eta=0.01",
            "--set",
            "gamma=0.021",
            "--prior",
            "Vt=0.25,0.06",
            "--out",
            str(tmp_path),
            "--no-plot",
        ]
    )
    result = json.loads((tmp_path / "result.json").read_text())
    assert result["priors"] == {"Vt": [0.25, 0.06]} and result["converged"]
    with pytest.raises(SystemExit, match="NAME=NUMBER"):
        main(["fit", "fits/silicone-oil/return_map.csv", "--prior", "Vt"])


# --- the trajectory fit -----------------------------------------------------------------

NOISE = 5e-6  # m, tracking noise of the SYNTHETIC record


@pytest.fixture(scope="module")
def record():
    traj = im.trajectory(im.Params(), 0.02, 12)
    rng = np.random.default_rng(42)
    return np.asarray(traj.t), np.asarray(traj.s) + NOISE * rng.standard_normal(traj.s.shape)


def test_trajectory_fit_agrees_with_the_return_map_route(record):
    t, s = record
    truth = im.Params()
    start = truth.replace(eps=0.75, Vt=0.15)
    # route 1: apex energies from the flights, then the return map
    E, sigma = im.apex_energies(t, s, truth)
    data = im.ReturnMap.from_apex_energies(E, sigma)
    via_map = fit_return_map(data, start, ("eps", "Vt"), profiles=())
    # route 2: every frame of every flight, release height and time fitted too
    # (cut where apex_energies cuts, s_c + 3 sigma, so that both see the same frames)
    sigma_s = noise_estimate(s, truth)
    direct = fit_trajectory(t, s, start, ("eps", "Vt"), cut=float(truth.s_c) + 3 * sigma_s)
    assert direct.names == ("eps", "Vt", "H0", "t0")
    assert direct.converged and direct.redchi < 1.5
    for fit in (via_map, direct):
        for name in ("eps", "Vt"):
            assert abs(fit.values[name] - float(getattr(truth, name))) < 3 * fit.stderr[name]
    for name in ("eps", "Vt"):
        both = np.hypot(via_map.stderr[name], direct.stderr[name])
        assert abs(via_map.values[name] - direct.values[name]) < 2 * both
        # the frames hold at least the information of the apexes they are condensed into
        assert direct.stderr[name] < 1.5 * via_map.stderr[name]
    assert direct.values["H0"] == pytest.approx(0.02, abs=3 * direct.stderr["H0"])
    assert abs(direct.values["t0"]) < 3 * direct.stderr["t0"]
    assert "H0" in direct.report() and "t0" in direct.report()
    assert not any(w.startswith("t0") for w in direct.warnings())  # an offset: no rel. error


def test_trajectory_fit_flies_the_drag_law_the_params_ask_for():
    # a SYNTHETIC record of a bead under Schiller-Naumann drag (Re ~ 80 at 0.6 m/s, where it
    # drags ~4x Stokes): its flights are ~8 um off Stokes's, more than the noise. Fitted with
    # the closed form whatever `drag` said, eps came out 25 sigma low (0.8171 against 0.82)
    truth = im.Params(drag="schiller-naumann")
    traj = im.trajectory(truth, 0.02, 4)
    rng = np.random.default_rng(7)
    t, s = np.asarray(traj.t), np.asarray(traj.s) + NOISE * rng.standard_normal(traj.s.shape)
    start = truth.replace(eps=0.75, Vt=0.15)
    fit = fit_trajectory(t, s, start, ("eps", "Vt"), sigma=NOISE, profiles=())
    assert fit.converged and fit.redchi < 1.5
    for name in ("eps", "Vt"):
        assert abs(fit.values[name] - float(getattr(truth, name))) < 3 * fit.stderr[name]
    assert fit.values["H0"] == pytest.approx(0.02, abs=3 * fit.stderr["H0"])


def test_trajectory_fit_rejects_bad_records():
    with pytest.raises(ValueError):
        fit_trajectory([0.0, 0.1, 0.05], [0.02, 0.01, 0.0])
    with pytest.raises(ValueError, match="unknown parameter"):
        fit_trajectory(np.arange(20) / 491.3, np.full(20, 0.02), free=("colour",))


def test_gauss_newton_gain_is_the_decrease_of_a_full_step():
    """The stationarity test's figure against the step itself (least squares by lstsq)."""
    rng = np.random.default_rng(5)
    J = rng.normal(size=(12, 3)) @ np.diag([1.0, 1e-3, 1e3])  # badly scaled columns
    r = rng.normal(size=12)
    step = np.linalg.lstsq(J, r, rcond=None)[0]
    decrease = np.sum(r**2) - np.sum((r - J @ step) ** 2)
    assert _gauss_newton_gain(J, r) == pytest.approx(decrease, rel=1e-10)
    J_rank_2 = np.column_stack([J[:, 0], J[:, 0], J[:, 2]])  # a direction the data miss
    step = np.linalg.lstsq(J_rank_2, r, rcond=None)[0]
    decrease = np.sum(r**2) - np.sum((r - J_rank_2 @ step) ** 2)
    assert _gauss_newton_gain(J_rank_2, r) == pytest.approx(decrease, rel=1e-10)
