"""The energy ledger E_in - E_out = sum of losses, on hypothesis-drawn physical parameters."""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import impactsim as im

log_uniform = lambda lo, hi: st.floats(np.log(lo), np.log(hi)).map(np.exp)  # noqa: E731

parameters = st.fixed_dictionaries(
    {
        "R": log_uniform(2e-4, 3e-3),
        "eps": st.floats(0.3, 1.0),
        "Vt": st.one_of(st.just(0.0), log_uniform(1e-3, 0.5)),
        "eta": st.one_of(st.just(0.0), log_uniform(1e-4, 5e-2)),
        "gamma": st.floats(0.0, 0.08),
        "theta": st.floats(0.0, 1.2),
        "delta": log_uniform(1e-7, 1e-5),
        "h_film": st.one_of(st.just(0.0), log_uniform(1e-6, 1e-4)),
        "eta_air": st.one_of(st.just(0.0), st.just(1.8e-5)),
        "g": st.one_of(st.just(0.0), st.just(9.81)),
    }
)
speeds = log_uniform(0.01, 3.0)
# Derandomized: CI must not turn red on a fresh draw. Random draws found the stiff creep
# through a film (now taken by the stiff integrator); it is kept as its own test below.
SETTINGS = settings(
    max_examples=110,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow],
)
seen = {"stuck": 0, "free": 0}


def check_ledger(geometry, fields, v_in):
    r = im.impact(im.Params(geometry=geometry, **fields), v_in)
    assert np.isfinite(float(r.ledger_residual))
    assert abs(float(r.ledger_residual)) < 1e-9, (fields, v_in, float(r.ledger_residual))
    assert float(r.loss_dry) >= -1e-12 * float(r.E_in)
    assert float(r.loss_visc) >= 0 and float(r.loss_air) >= 0
    seen["stuck" if bool(r.stuck) else "free"] += 1


@SETTINGS
@given(parameters, speeds)
def test_ledger_closes_sphere_plate(fields, v_in):
    check_ledger("sphere-plate", fields, v_in)


@SETTINGS
@given(parameters, speeds)
def test_ledger_closes_sphere_sphere(fields, v_in):
    check_ledger("sphere-sphere", fields, v_in)


def test_the_draws_covered_captures_and_rebounds():
    # runs after the two property tests (file order): both outcomes must have been drawn
    assert seen["stuck"] > 10 and seen["free"] > 10, seen


def test_stiff_creep_is_cheap_and_fails_loudly_past_its_budget():
    """A small grain creeping through a thick viscous film under gravity.

    The motion is overdamped and stiff (an explicit integrator took 4857 steps for this
    0.34 mm grain through 45 um of 50 mPa s; the scipy DOP853 reference needs 44k
    evaluations): the stiff integrator takes it in a few dozen. Past a step budget the
    impact must raise, never return garbage.
    """
    from reference import impact_reference

    fields = dict(
        R=3.3546e-4,
        eps=1.0,
        Vt=0.0,
        eta=0.049787,
        gamma=0.0,
        theta=0.0,
        delta=3.059e-7,
        h_film=4.54e-5,
        eta_air=0.0,
        g=9.81,
    )
    params, v_in = im.Params(**fields), 0.36788
    ref = impact_reference(params, v_in)
    r = im.impact(params, v_in)
    assert int(r.num_steps) < 200
    # the creep speed is ~3e-5 of v_in: compare on the scale of the impact
    assert float(r.v_out) == pytest.approx(ref["v_out"], abs=1e-9 * v_in)
    assert abs(float(r.ledger_residual)) < 1e-9
    with pytest.raises(Exception, match="did not end on an event within max_steps"):
        im.impact(params, v_in, max_steps=10)


CAUGHT_BY_THE_BRIDGE = [
    # climbs 10 nm of its 4.8 um bridge before the pull turns it: the first step runs on
    # past the capture and back through s = 0, where its interpolant is 1 % off
    ("sphere-plate", 0.0489, dict(
        R=3.82e-05, rho=1.44e4, E_star=6.83e10, eps=0.677, gamma=0.332, theta=0.704,
        Vt=7.71e-4, eta=1.76e-4, delta=2.3e-5, h_film=1.56e-6,
    )),
    # two spheres: a Newton correction of ~1e-6 of the step, where a linear move to the
    # root left the ledger open by 3.5e-8 of its largest term
    ("sphere-sphere", 5.046e-3, dict(
        R=7.61e-05, rho=5.38e3, E_star=1.57e10, eps=0.649, gamma=6.35e-3, theta=1.27,
        Vt=0.136, eta=3.07e-4, delta=6.53e-5, h_film=2.21e-5,
    )),
]  # fmt: skip


@pytest.mark.parametrize("geometry, v_in, fields", CAUGHT_BY_THE_BRIDGE)
def test_a_grain_caught_by_the_bridge_within_a_long_step_closes_the_ledger(geometry, v_in, fields):
    """Grains caught by the bridge in a step that, accepted, runs far past the capture:
    the event's state must still be the solution's, not the interpolant's or a linear move
    from it. The ledger closes to 1e-9 of its largest term and the scipy reference agrees
    (both were open by 3e-5 and 3.5e-8, whatever the tolerance)."""
    from reference import impact_reference

    params = im.Params(geometry=geometry, **fields)
    hit = im.impact(params, v_in)
    ref = impact_reference(params, v_in)
    assert bool(hit.stuck) and ref["stuck"]
    keys = ("E_in", "E_out", "loss_dry", "loss_cap", "loss_visc", "loss_air")
    largest = max(abs(float(getattr(hit, key))) for key in keys)
    assert abs(float(hit.E_in - hit.E_out - hit.loss_total)) < 1e-9 * largest
    for key in keys[1:]:
        assert float(getattr(hit, key)) == pytest.approx(ref[key], abs=1e-8 * largest), key
