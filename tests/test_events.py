"""Events at the edge: a grain that only just climbs past the rupture gap.

Near the capture threshold the grain turns within a hair of s_c, and a step can carry it
past s_c and back without a sign change at either end: only the capture (speed) event is
seen, beyond the rupture surface. Both integrators must then book a rupture. The threshold
speed is found by bisection on the JAX model (fast); every check is against the scipy
reference at 1e-12 on both sides of it.
"""

import numpy as np
import pytest

import impactsim as im

from reference import impact_reference

PARAMS = im.Params(Vt=0.085)


@pytest.fixture(scope="module")
def threshold():
    """The impact speed below which the bridge captures the grain."""
    lo, hi = 0.1, 0.4
    assert bool(im.impact(PARAMS, lo).stuck) and not bool(im.impact(PARAMS, hi).stuck)
    while hi - lo > 1e-9 * hi:
        mid = 0.5 * (lo + hi)
        if bool(im.impact(PARAMS, mid).stuck):
            lo = mid
        else:
            hi = mid
    return hi


@pytest.mark.parametrize("offset", [3e-7, 1e-6, 1e-5, 1e-4, -1e-6, -1e-4])
def test_capture_threshold_matches_reference(threshold, offset):
    v_in = threshold * (1 + offset)
    ref = impact_reference(PARAMS, v_in, rtol=1e-12, atol=1e-12)
    out = im.impact(PARAMS, v_in)
    assert bool(out.stuck) == ref["stuck"] == (offset < 0)
    # the kinetic energy left at rupture vanishes like (v_in - threshold): compare energies
    kinetic = 0.5 * PARAMS.ms * np.array([float(out.v_out), ref["v_out"]]) ** 2
    assert abs(kinetic[0] - kinetic[1]) < 1e-9 * float(out.E_in)
    assert abs(float(out.ledger_residual)) < 1e-9
    if not ref["stuck"]:
        assert float(out.s_end) == pytest.approx(float(PARAMS.s_c), rel=1e-12)
    else:
        assert float(out.s_end) < float(PARAMS.s_c)  # caught below the rupture gap


def test_reference_finds_the_hidden_rupture(threshold):
    """At its usual 1e-10 the reference's steps are long enough to hide the crossing."""
    v_in = threshold * (1 + 1e-6)
    for tol in (1e-10, 1e-12):
        assert not impact_reference(PARAMS, v_in, rtol=tol, atol=tol)["stuck"]
