"""Fitting a tracked drop frame by frame, against the return-map route on the same record.

The record is SYNTHETIC: the simulated paper drop (1 mm glass bead, water, 2 cm) seen at
491.3 frames/s with 5 um of Gaussian tracking noise.
"""

import numpy as np
import pytest

import impactsim as im
from impactsim.fitting import fit_return_map
from impactsim.trajectory_fit import fit_trajectory

NOISE = 5e-6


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
    sigma_s = im.tracking.noise_estimate(s, truth)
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


def test_trajectory_fit_rejects_bad_records():
    with pytest.raises(ValueError):
        fit_trajectory([0.0, 0.1, 0.05], [0.02, 0.01, 0.0])
    with pytest.raises(ValueError, match="unknown parameter"):
        fit_trajectory(np.arange(20) / 491.3, np.full(20, 0.02), free=("colour",))
