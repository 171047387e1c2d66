"""The stiff integrator (extrapolated linearly implicit Euler) and the creep through a film.

Oracles: closed-form solutions (order, stability, event times and their derivatives), the
explicit integrator where both can run, and scipy's Radau (a stiff method of its own).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import impactsim as im
from impactsim._model import phases
from impactsim._model.impact import V_FLOOR, impact_with_segments
from impactsim._model.laws import Coefficients
from impactsim._model.machine import may_creep
from impactsim._model.phases import creep_stiffness
from impactsim._solver.stiff import extrapolated_step, integrate_to_event_stiff

from reference import impact_reference


def _riccati(y, a):  # y' = -a y^2, t' = 1: y = 1 / (1 + a t)
    return jnp.stack([-a * y[0] ** 2, jnp.ones_like(y[0])])


def _prothero_robinson(y, lam):  # y' = -lam (y - cos t) - sin t: y = cos t from y(0) = 1
    return jnp.stack([-lam * (y[0] - jnp.cos(y[1])) - jnp.sin(y[1]), jnp.ones_like(y[0])])


def _fixed_steps(rhs, y, h, n, args):
    for _ in range(n):
        y, _, _ = extrapolated_step(rhs, y, h, rhs(y, args), args)
    return y


def test_order_eight_on_a_smooth_problem():
    errors = []
    for n in (2, 4, 8):
        y = _fixed_steps(_riccati, jnp.array([1.0, 0.0]), 1.0 / n, n, 1.0)
        errors.append(abs(float(y[0]) - 0.5))
    slopes = np.log2(np.array(errors[:-1]) / np.array(errors[1:]))
    assert slopes[-1] > 7.0 and slopes[0] > 6.0, (errors, slopes)  # global order 8


def _to_event(rhs, args, condition, up):
    """From (1, 0) until `condition(y)` crosses zero (upwards if `up`), at rtol 1e-10."""
    return integrate_to_event_stiff(
        rhs,
        jnp.array([1.0, 0.0]),
        args,
        [lambda y, args: condition(y)],
        (up,),
        False,
        rtol=1e-10,
        atol=1e-10,
        max_steps=2000,
    )


@pytest.mark.parametrize("lam", [1e2, 1e6, 1e10])
def test_error_at_the_tolerance_however_stiff(lam):
    # an explicit method would need ~ lam / 5 steps per unit time
    t, y, fired, steps, result = _to_event(_prothero_robinson, lam, lambda y: y[1] - 2.0, True)
    assert bool(fired[0]) and int(steps) < 600
    assert abs(float(y[0]) - np.cos(float(y[1]))) < 5e-10  # measured: 0.2-2.1e-10


def test_the_error_estimate_tracks_the_error():
    y0 = jnp.array([1.0, 0.0])
    for h in (0.5, 0.25):
        y1, err, _ = extrapolated_step(_riccati, y0, h, _riccati(y0, 1.0), 1.0)
        true = abs(float(y1[0]) - 1.0 / (1.0 + h))
        # the estimate is the lower order's error: larger than the true one, not by 1e6
        assert true < abs(float(err[0])) < 1e6 * max(true, 1e-16)


def _half_life(a, lam):
    # y' = -lam (y - e^(-a t)) - a e^(-a t): y = e^(-a t); event y = 1/2 at t = ln 2 / a
    def rhs(y, args):
        a, lam = args
        target = jnp.exp(-a * y[1])
        return jnp.stack([-lam * (y[0] - target) - a * target, jnp.ones_like(y[0])])

    t, y, fired, steps, result = _to_event(rhs, (a, lam), lambda y: y[0] - 0.5, False)
    return t, y, steps


@pytest.mark.parametrize("lam, surface", [(1.0, 1e-12), (1e7, 5e-10)])
def test_event_time_and_its_derivative(lam, surface):
    run = jax.jit(lambda a: _half_life(a, lam))
    a = 3.0
    (t, y, steps), (dt, _, _) = jax.jvp(run, (a,), (1.0,))
    assert float(t) == pytest.approx(np.log(2) / a, rel=1e-9)
    # On the event surface to the tolerance. Not to 1e-14 as the Runge-Kutta events: at
    # lam h ~ 1e6 the extrapolated step map is a smooth function of its length only to
    # ~1e-10 (measured: 1e-13 at lam = 1, 0.8-1.5e-10 at lam = 1e7).
    assert abs(float(y[0]) - 0.5) < surface
    assert float(dt) == pytest.approx(-np.log(2) / a**2, rel=1e-7)
    assert int(steps) < 100


# --- the creep through a film --------------------------------------------------------

# The two examples of grains that failed with the explicit integrator (16384 steps were not
# enough), and a slow viscous approach that ends caught in the film.
CREEPS = [
    (
        dict(
            R=0.49e-3, rho=4790, E_star=2.9e11, eps=0.97, gamma=0.012, theta=0.32,
            Vt=0.0, eta=0.04, delta=1.6e-9, h_film=1.7e-6,
        ),
        0.0375,
    ),
    (
        dict(
            R=0.61e-3, rho=651, E_star=1.8e11, eps=0.89, gamma=0.029, theta=0.92,
            Vt=0.011, eta=0.27, delta=1.9e-6, h_film=84e-6,
        ),
        0.42,
    ),
    (
        dict(
            R=3.43e-5, rho=1140, E_star=6.4e9, eps=0.1, gamma=0.17, theta=0.29,
            Vt=1.06e-4, eta=0.047, delta=1.04e-9, h_film=1.44e-5,
        ),
        0.00243,
    ),
]  # fmt: skip


@pytest.fixture(scope="module")
def run_impact():
    return jax.jit(lambda params, v_in: impact_with_segments(params, v_in)[0])


@pytest.mark.parametrize("fields, v_in", CREEPS)
def test_creep_agrees_with_radau(fields, v_in, run_impact):
    params = im.Params(**fields)
    assert float(creep_stiffness(Coefficients.from_params(params), V_FLOOR * v_in)) > 1e3
    r = run_impact(params, v_in)
    ref = impact_reference(params, v_in, method="Radau")
    E_in = ref["E_in"]
    assert bool(r.stuck) == ref["stuck"]
    for key in ("E_out", "loss_dry", "loss_cap", "loss_visc", "loss_air"):
        assert abs(float(getattr(r, key)) - ref[key]) < 1e-6 * E_in, key
    assert float(r.t_end) == pytest.approx(ref["t_end"], rel=1e-6)
    assert abs(float(r.ledger_residual)) < 1e-9
    assert int(r.num_steps) < 300  # the explicit integrator needed > 16384


# Two grains caught in their creeping film, from the seeded draw of
# `benchmarks/bench_random_params.py` (sets 2114 and 855 of seed 0, rounded): the speed
# decays exponentially to its floor, so t_end is only as exact as the speed relative to the
# floor (with the speed's absolute tolerance atol, they ended 1.7e-6 and 3.8e-6 off).
_CAPTURED = dict(  # field: (set 2114, set 855)
    R=(1.7e-05, 1e-05), rho=(3750.0, 1340.0), E_star=(1.51e11, 2.15e9), eps=(0.147, 0.209),
    gamma=(0.252, 0.00947), theta=(0.134, 0.718), Vt=(0.000835, 0.122), eta=(0.509, 0.931),
    delta=(1.85e-07, 8.3e-08), h_film=(5.57e-05, 6.22e-06),
)  # fmt: skip
CAPTURED_CREEPS = [
    ({name: pair[i] for name, pair in _CAPTURED.items()}, v_in)
    for i, v_in in enumerate((18.8, 2.58))
]


@pytest.mark.parametrize("fields, v_in", CAPTURED_CREEPS)
def test_a_capture_in_a_creeping_film_ends_on_time(fields, v_in, run_impact):
    params = im.Params(**fields)
    assert float(creep_stiffness(Coefficients.from_params(params), V_FLOOR * v_in)) > 1e3
    r = run_impact(params, v_in)
    # the reference at 1e-12: at the model's tolerance its capture times are the less exact
    ref = impact_reference(params, v_in, rtol=1e-12, atol=1e-12, method="Radau")
    assert bool(r.stuck) and ref["stuck"]
    assert float(r.loss_dry) == 0.0 == ref["loss_dry"]  # caught in the film, never touching
    assert float(r.t_end) == pytest.approx(ref["t_end"], rel=1e-6)


def test_creep_derivative_matches_finite_differences():
    fields, v_in = CREEPS[1]

    def t_end(eta):
        return impact_with_segments(im.Params(**{**fields, "eta": eta}), v_in)[0].t_end

    eta = fields["eta"]
    run = jax.jit(lambda e: jax.jvp(t_end, (e,), (1.0,)))  # its primal for the differences
    _, tangent = run(eta)
    step = 1e-4 * eta
    central = (float(run(eta + step)[0]) - float(run(eta - step)[0])) / (2 * step)
    assert float(tangent) == pytest.approx(central, rel=1e-5)


def test_stiff_and_explicit_agree_where_both_run(monkeypatch):
    # stiffness ~ 2.4e4: the explicit integrator still finishes (in ~5000 steps)
    fields = dict(R=3.3546e-4, eps=1.0, Vt=0.0, eta=0.049787, delta=3.059e-7, h_film=4.54e-5)
    params, v_in = im.Params(**fields), 0.36788
    stiffness = float(creep_stiffness(Coefficients.from_params(params), V_FLOOR * v_in))
    assert 1e3 < stiffness < 1e5
    stiff, segments = jax.jit(impact_with_segments)(params, v_in)
    monkeypatch.setattr(phases, "CREEP_STIFFNESS", np.inf)
    explicit = jax.jit(lambda p, v: impact_with_segments(p, v)[0])(params, v_in)
    assert int(explicit.num_steps) > 10 * int(stiff.num_steps)
    E_in = float(stiff.E_in)
    for key in ("E_out", "loss_dry", "loss_visc", "loss_air", "v_out"):
        scale = v_in if key == "v_out" else E_in
        assert abs(float(getattr(stiff, key)) - float(getattr(explicit, key))) < 1e-9 * scale
    # The touch time is as exact as the gap (atol, in units of the film) over the creep
    # speed: here ~1e-8 of t_end (the explicit run, in its 5000 steps, is far more exact).
    v_touch = float(segments["V"][1])
    assert abs(float(stiff.t_end) - float(explicit.t_end)) < 10 * 1e-10 * fields["h_film"] / v_touch


def test_a_batch_with_creeping_members_matches_its_members_alone(run_impact):
    members = [CREEPS[0], CREEPS[2], (dict(R=1e-3, Vt=0.05, eta=1e-3), 0.5)]
    fields = [dict(dict(CREEPS[1][0]), **f) for f, _ in members]  # every field present
    batch = {k: jnp.asarray([f[k] for f in fields]) for k in fields[0]}
    speeds = jnp.asarray([v for _, v in members])
    out = jax.jit(jax.vmap(lambda f, v: impact_with_segments(im.Params(**f), v)[0]))(batch, speeds)
    for i, f in enumerate(fields):
        alone = run_impact(im.Params(**f), float(speeds[i]))
        E_in = float(alone.E_in)
        for key in ("E_out", "loss_dry", "loss_cap", "loss_visc"):
            assert abs(float(getattr(out, key)[i]) - float(getattr(alone, key))) < 1e-9 * E_in


def test_film_free_programs_leave_the_creep_out():
    """The creep's integrator is compiled only where a film is possible: not for a film-free
    `Params` closed over (its h_film known while tracing), with the same results."""
    p = im.Params(Vt=0.1)
    assert not may_creep(p) and may_creep(p.replace(h_film=1e-5))
    seen = []

    def record(q):
        seen.append(may_creep(q))
        return q.eps

    jax.jit(record)(p)  # traced under jit: not known, kept
    jax.grad(record)(p)  # a derivative outside jit: its value is known
    jax.vmap(lambda h: record(p.replace(h_film=h)))(jnp.asarray([0.0, 1e-5]))
    jax.vmap(lambda h: record(p.replace(h_film=h)))(jnp.zeros(2))
    assert seen == [True, False, True, False]
    closed = jax.jit(lambda v: im.impact(p, v).v_out).lower(0.6).as_text()
    traced = jax.jit(lambda q, v: im.impact(q, v).v_out).lower(p, 0.6).as_text()
    assert len(closed) < 0.8 * len(traced)  # measured: 0.70
    without, within = im.impact(p, 0.6), jax.jit(im.impact)(p, 0.6)
    for key in ("v_out", "E_out", "loss_dry", "loss_cap", "loss_visc", "t_end"):
        np.testing.assert_allclose(getattr(without, key), getattr(within, key), rtol=1e-14)
