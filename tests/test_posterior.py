"""Posteriors by NUTS (`sample_posterior`).

Held to: the host-driven sampler (`nuts.run_chains`, the one compiled transition, Stan's
warmup done between transitions) on densities whose moments are known in closed form (a
correlated Gaussian, a banana); the fit's log density against finite differences of
itself and against chi^2 of the fit's own residual program; ln |dp/dz| against the map's
numerical derivative; and on the SYNTHETIC water data under fits/, the posterior of eps
and Vt (near Gaussian) against the least-squares intervals, with R-hat below 1.01.
"""

import math
import warnings
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import impactsim as im
from impactsim import plots
from impactsim._inference.coordinates import _natural
from impactsim._inference.fitfile import load_fit_file
from impactsim._inference.nuts import run_chains, shrunk_covariance, transition_program
from impactsim._inference.posterior import (
    Coordinates,
    _coordinates,
    _log_density,
    log_density_values,
    log_jacobian,
)
from impactsim._inference.problem import _build_problem, _residuals

FITS = Path(__file__).parents[1] / "fits"


def _chains(value_and_grad, start, warmup=300, draws=800, seed=0):
    step = jax.jit(transition_program(value_and_grad, 8))
    vg = jax.vmap(value_and_grad)
    logdensity, grad = (np.asarray(a) for a in vg(jnp.asarray(start)))
    dim = start.shape[1]
    return run_chains(
        step,
        start,
        logdensity,
        grad,
        np.eye(dim),
        warmup=warmup,
        draws=draws,
        target_accept=0.8,
        seed=seed,
    )


def test_sampler_recovers_a_correlated_gaussian():
    """Mean and covariance of a 3-D Gaussian with correlation 0.99 and scales 0.3 to 2,
    from a unit mass matrix: the warmup must find the dense mass matrix."""
    sd = np.array([1.0, 0.3, 2.0])
    corr = np.array([[1, 0.99, 0], [0.99, 1, 0.1], [0, 0.1, 1]])  # positive definite
    cov = corr * np.outer(sd, sd)
    mean = np.array([1.0, -2.0, 0.5])
    precision = jnp.asarray(np.linalg.inv(cov))

    def value_and_grad(x):
        d = x - mean
        return -0.5 * d @ precision @ d, -(precision @ d)

    start = mean + np.random.default_rng(1).standard_normal((4, 3))
    out = _chains(value_and_grad, start)
    flat = out["position"].reshape(-1, 3)
    n_eff = 1000.0  # a floor on the effective draws (4 chains x 800, ESS ~ 3000 seen)
    assert np.all(np.abs(flat.mean(0) - mean) < 4 * sd / math.sqrt(n_eff))
    assert np.allclose(np.cov(flat.T), cov, rtol=0.15, atol=0.02 * np.outer(sd, sd).max())
    # the adapted mass matrix holds the correlation 0.99 (a window's estimate: noisy, but
    # dense), which a diagonal one would miss
    m = out["inverse_mass"]
    assert m[0, 1] / math.sqrt(m[0, 0] * m[1, 1]) > 0.95
    assert out["divergent"].sum() == 0


def test_sampler_on_a_banana():
    """x ~ N(0, 1), y | x ~ N(b x^2, s^2): E[y] = b, E[x^2] = 1, and y - b x^2 ~ N(0, s^2)
    independent of x. A curved, non-Gaussian density, as Vt and delta in oil. Each mean is
    held to 4 of its Monte Carlo standard errors, sd / sqrt(ESS), the ESS estimated from
    the chains (rank-normalized bulk ESS); Var(y) is not tested, its estimate's error is
    large (y is heavy-tailed: ~17 % of itself at 500 effective draws). A thinner banana,
    s = 0.3, is biased at this length, and says so: ~2 % of its transitions diverge."""
    from blackjax.diagnostics import ess_bulk

    b, s = 1.0, 1.0

    def value_and_grad(p):
        x, y = p[0], p[1]
        u = y - b * x**2
        value = -0.5 * x**2 - 0.5 * (u / s) ** 2
        return value, jnp.array([-x + 2 * b * x * u / s**2, -u / s**2])

    start = np.random.default_rng(2).standard_normal((4, 2)) * 0.5
    out = _chains(value_and_grad, start, warmup=400, draws=1500)
    x, y = out["position"][..., 0], out["position"][..., 1]
    ess_y, ess_x2 = float(ess_bulk(y)), float(ess_bulk(x**2))
    assert min(ess_y, ess_x2) > 100
    assert abs(y.mean() - b) < 4 * math.sqrt(2 * b**2 + s**2) / math.sqrt(ess_y)
    assert abs(np.mean(x**2) - 1) < 4 * math.sqrt(2) / math.sqrt(ess_x2)
    assert abs(np.std(y - b * x**2) / s - 1) < 0.1
    assert out["divergent"].mean() < 0.05


def test_shrunk_covariance_is_stans():
    """Stan's regularised window estimate: n/(n+5) cov + 1e-3 5/(n+5) I."""
    draws = np.random.default_rng(3).standard_normal((40, 2)) * [1.0, 3.0]
    expected = 40 / 45 * np.cov(draws.T) + 1e-3 * 5 / 45 * np.eye(2)
    assert np.allclose(shrunk_covariance(draws), expected, rtol=1e-14)


def test_log_jacobian_is_the_maps_derivative():
    """ln |dp/dz| of the log map, the scaled logistic (eps, theta) and the identity, against
    a central difference of the map itself (`coordinates._natural`)."""
    z = jnp.array([-3.0, 0.4, 2.5, -1.0, 0.7])
    hi = jnp.array([jnp.inf, 1.0, math.pi / 2, jnp.nan, jnp.inf])
    h = 1e-6
    numeric = (_natural(z + h, hi) - _natural(z - h, hi)) / (2 * h)
    assert np.allclose(np.exp(np.asarray(log_jacobian(z, hi))), np.asarray(numeric), rtol=1e-8)


@pytest.fixture(scope="module")
def water():
    return load_fit_file(FITS / "paper-like" / "fit.toml")


# eps and Vt in water, delta held at its value in the file: a near-Gaussian posterior
IDENTIFIED = ("eps", "Vt")


def test_log_density_against_chi2_and_finite_differences(water):
    """The density of every chain at once (the custom vmap: the chains' bounces as one
    batch) is -chi^2/2 of the fit's residual program, data and prior rows, plus ln |dp/dz|
    (eps flat on (0, 1), the Gaussian prior on Vt taken in Vt itself); its forward-mode
    gradient matches central differences of the value."""
    problem = _build_problem(
        water.data, water.params, IDENTIFIED, None, water.priors, im.SolverOptions(), 1e-8, 200
    )
    arrays = problem.arrays()[0]
    args = (arrays, problem.statics, problem.opts, problem.driven)
    density = _log_density(args, _coordinates(problem, {}), 4)
    w = jnp.array([1.5, math.log(0.25)])  # eps 0.82, Vt 0.25
    h = 1e-4
    points = jnp.concatenate([w[None], w + h * jnp.eye(2), w - h * jnp.eye(2)])
    values, grads = jax.jit(jax.vmap(density))(points)
    r = jax.jit(lambda z: _residuals(z, args))(jnp.zeros(4).at[:2].set(w))
    log_jac = float(jnp.sum(log_jacobian(w, arrays.upper[:2])))
    assert float(values[0]) == pytest.approx(-0.5 * float(jnp.sum(r**2)) + log_jac, rel=1e-9)
    numeric = (np.asarray(values[1:3]) - np.asarray(values[3:5])) / (2 * h)
    scale = np.abs(numeric).max()
    assert np.allclose(np.asarray(grads[0]), numeric, rtol=1e-4, atol=1e-4 * scale)
    # past the coordinates' clip: no density, and no NaN
    far_value, far_grad = jax.jit(jax.vmap(density))(jnp.array([[1.5, -40.0]]))
    assert float(far_value[0]) == -np.inf and np.all(np.asarray(far_grad) == 0)
    # the gradient-free density (the benchmark's baseline) is the same density
    values_only = log_density_values(problem, _coordinates(problem, {}))
    assert np.allclose(np.asarray(values_only(points)), np.asarray(values), rtol=1e-12)
    assert float(values_only(jnp.array([[1.5, -40.0]]))[0]) == -np.inf


def test_log_density_through_the_shear(water):
    """eps, Vt and delta free, delta between bounds and the other two sheared along it:
    the density is -chi^2/2 of the residuals at z(w), plus ln |dp/dz| of eps and Vt at
    their sheared z and ln of the logistic's slope for delta (the shear's determinant is
    1); its gradient, through the shear, matches central differences of the value."""
    free = ("eps", "Vt", "delta")
    problem = _build_problem(
        water.data, water.params, free, None, water.priors, im.SolverOptions(), 1e-8, 200
    )
    arrays = problem.arrays()[0]
    args = (arrays, problem.statics, problem.opts, problem.driven)
    covariance = np.array([[0.02, -0.01, -0.2], [-0.01, 0.05, 0.3], [-0.2, 0.3, 4.0]])
    z_best = np.array([1.5, math.log(0.25), math.log(1e-6)])
    coordinates = _coordinates(problem, {"delta": (1e-9, 1e-3)}).sheared(covariance, z_best)
    assert np.all(np.asarray(coordinates.shear)[:2, 2] != 0)
    density = _log_density(args, coordinates, 4)
    w = jnp.array([1.4, math.log(0.27), -0.8])
    h = 1e-4
    points = jnp.concatenate([w[None], w + h * jnp.eye(3), w - h * jnp.eye(3)])
    values, grads = jax.jit(jax.vmap(density))(points)
    z = coordinates.z(w)
    r = jax.jit(lambda z: _residuals(z, args))(jnp.zeros(4).at[:3].set(z))
    s = float(jax.nn.sigmoid(w[2]))
    expected = (
        -0.5 * float(jnp.sum(r**2))
        + float(jnp.sum(log_jacobian(z[:2], arrays.upper[:2])))
        + math.log(s * (1 - s))
    )
    assert float(values[0]) == pytest.approx(expected, rel=1e-9)
    numeric = (np.asarray(values[1:4]) - np.asarray(values[4:7])) / (2 * h)
    scale = np.abs(numeric).max()
    assert np.allclose(np.asarray(grads[0]), numeric, rtol=1e-4, atol=1e-4 * scale)


def test_coordinates_from_natural_inverts_the_map():
    """Natural values back to the sampler's w, for a bounded entry (delta, log-uniform
    between bounds), one in (0, 1) (eps) and one on (0, inf) (Vt), the two sheared along
    the first; the shear is the regression of a covariance, and leaves the prior's
    density alone (dz/dw triangular: its determinant is the logistic's alone)."""
    plain = Coordinates(
        bounded=jnp.array([True, False, False]),
        low=jnp.array([math.log(1e-9), 0.0, 0.0]),
        high=jnp.array([math.log(1e-3), 0.0, 0.0]),
        upper=jnp.array([jnp.inf, 1.0, jnp.inf]),
        shear=jnp.zeros((3, 3)),
        centre=jnp.zeros(3),
    )
    covariance = np.array([[4.0, -0.2, 0.3], [-0.2, 0.02, -0.01], [0.3, -0.01, 0.05]])
    coordinates = plain.sheared(covariance, np.array([math.log(1e-6), 1.5, -1.4]))
    assert np.allclose(np.asarray(coordinates.shear)[1:, 0], [-0.05, 0.075], rtol=1e-14)
    w = np.array([[-2.0, 1.5, math.log(0.25)], [3.0, -0.5, 2.0]])
    z = jax.vmap(coordinates.z)(jnp.asarray(w))
    natural = np.asarray(_natural(z, coordinates.upper))
    assert np.allclose(coordinates.from_natural(natural), w, rtol=1e-9, atol=1e-9)
    dz_dw = np.asarray(jax.jacfwd(coordinates.z)(jnp.asarray(w[0])))
    logistic = np.asarray(jax.jacfwd(plain.z)(jnp.asarray(w[0])))[0, 0]
    assert np.linalg.det(dz_dw) == pytest.approx(logistic, rel=1e-12)
    # the same point's prior density in either coordinates
    w_plain = plain.w(np.asarray(z))
    assert np.allclose(
        np.asarray(jax.vmap(coordinates.log_prior)(jnp.asarray(w))),
        np.asarray(jax.vmap(plain.log_prior)(jnp.asarray(w_plain))),
        rtol=1e-12,
    )


@pytest.fixture(scope="module")
def water_posterior(water):
    with warnings.catch_warnings():  # a transition that could not be exported runs eagerly
        warnings.filterwarnings("error", message="impactsim: running posterior")
        return water.posterior(
            free=IDENTIFIED, bounds={}, chains=4, warmup=200, draws=300, seed=1, progress=False
        )


def test_water_posterior_agrees_with_least_squares(water_posterior):
    """Water, SYNTHETIC data (truth eps 0.82, Vt 0.25): eps and Vt are near Gaussian, so
    their 68 % credible intervals match the fit's value +- stderr, to the sampling error
    of some hundred effective draws (~10 %); the chains agree (R-hat); no divergence."""
    post = water_posterior
    assert post.names == IDENTIFIED
    assert np.all(np.asarray(post.rhat) < 1.01), post.report()
    assert post.divergences == 0, post.report()
    assert np.all(np.asarray(post.ess_bulk) > 200), post.report()
    for name in IDENTIFIED:
        value, err = post.fit.values[name], post.fit.stderr[name]
        lo, hi = post.interval(name)
        assert (hi - lo) / (2 * err) == pytest.approx(1.0, abs=0.15), post.report()
        assert abs(post.median(name) - value) < 0.25 * err, post.report()


def test_water_posterior_with_delta_open(water):
    """The shipped water fit as it stands (eps, Vt, delta free; delta log-uniform in
    [1e-9, 1e-3] m), SYNTHETIC data: the data leave delta open along a ridge straight in
    ln delta, which the sheared coordinates follow. The chains agree, few diverge, and the
    posterior shows what the data say: delta over some four decades of its prior's six,
    traded against eps (the viscous loss that a smaller delta adds, a larger eps removes)."""
    post = water.posterior(progress=False)  # as `impactsim posterior` runs it: 4 x (400 + 600)
    assert post.names == ("eps", "Vt", "delta")
    assert np.all(np.asarray(post.rhat) < 1.01), post.report()
    assert np.all(np.asarray(post.ess_bulk) > 300), post.report()
    assert post.divergences <= 24, post.report()  # 1 % of the draws
    lo, hi = post.interval("delta", 0.9)
    assert math.log10(hi / lo) > 3.5, post.report()
    ln_delta = np.log(post.samples["delta"]).ravel()
    assert np.corrcoef(post.samples["eps"].ravel(), ln_delta)[0, 1] < -0.9


def test_oil_posterior_of_delta_agrees_with_its_profile():
    """The shipped 10 mPa s oil (eps, Vt, delta free), SYNTHETIC data: delta is identified
    but not Gaussian (the Vt-delta banana), so its 68 % credible interval is set beside the
    likelihood-ratio profile's (chi^2 - chi^2_min <= 1, the other two refitted along it).
    Each end within 0.2 of the profile's half-width in ln delta: the quantiles' Monte Carlo
    error at ~1000 effective draws is ~0.04 of it, and the log-uniform prior's volume
    shifts the credible interval slightly from the likelihood's."""
    oil = load_fit_file(FITS / "silicone-oil" / "fit.toml")
    post = oil.posterior(progress=False)
    assert np.all(np.asarray(post.rhat) < 1.01), post.report()
    assert post.divergences <= 24, post.report()
    profile = post.fit.profile("delta")
    p_lo, p_hi = (math.log(v) for v in profile.interval)
    c_lo, c_hi = (math.log(v) for v in post.interval("delta"))
    half = (p_hi - p_lo) / 2
    assert abs(c_lo - p_lo) < 0.2 * half and abs(c_hi - p_hi) < 0.2 * half, (
        post.report(),
        profile.describe(),
    )


def test_posterior_outputs(water_posterior, tmp_path):
    """The report names every parameter; the xarray view has ArviZ's (chain, draw)
    dimensions; the corner plot is written."""
    post = water_posterior
    text = post.report()
    assert all(name in text for name in post.names) and "R-hat" in text
    ds = post.to_xarray()
    assert ds["eps"].dims == ("chain", "draw") and ds["eps"].shape == (4, 300)
    assert np.array_equal(np.asarray(ds["Vt"]), post.samples["Vt"])
    plots.plot_corner(post, path=tmp_path / "corner.png")
    assert (tmp_path / "corner.png").stat().st_size > 10_000


def test_refusals(water):
    """Bad sampler settings, an improper prior and data without sigma fail before anything
    compiles, each naming its cause."""
    with pytest.raises(ValueError, match="chains"):
        water.posterior(chains=1)
    with pytest.raises(ValueError, match="target_accept"):
        water.posterior(target_accept=1.2)
    with pytest.raises(ValueError, match="max_doublings"):
        water.posterior(max_doublings=20)
    with pytest.raises(ValueError, match="delta has no proper prior"):
        water.posterior(bounds={})
    with pytest.raises(ValueError, match="0 < low < high"):
        water.posterior(bounds={"delta": (1e-3, 1e-9)})
    with pytest.raises(ValueError, match="both a Gaussian prior and bounds"):
        water.posterior(bounds={"delta": (1e-9, 1e-3), "Vt": (0.1, 1.0)})
    with pytest.raises(ValueError, match="bounded range"):
        water.posterior(bounds={"delta": (1e-9, 1e-3), "eps": (0.5, 0.9)})
    no_sigma = im.ReturnMap(water.data.E_n, water.data.E_next)
    with pytest.raises(ValueError, match="sigma"):
        im.sample_posterior(no_sigma, water.params, priors=water.priors)


def test_fit_files_state_delta_bounds(water):
    """Every shipped fit frees delta and states its log-uniform range for the posterior."""
    for folder in ("paper-like", "silicone-oil", "water-and-oil"):
        spec = load_fit_file(FITS / folder / "fit.toml")
        assert spec.bounds == {"delta": (1e-9, 1e-3)}
