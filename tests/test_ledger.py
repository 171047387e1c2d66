"""The energy ledger E_in - E_out = sum of losses, on hypothesis-drawn physical parameters."""

import numpy as np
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
SETTINGS = settings(max_examples=110, deadline=None, suppress_health_check=[HealthCheck.too_slow])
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
