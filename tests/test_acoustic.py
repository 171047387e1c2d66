"""The acoustic method on a dry real ball: how much the drag law moves the restitution."""

import numpy as np
import pytest

import impactsim as im


def test_the_drag_law_moves_a_ping_pong_balls_restitution():
    """A SYNTHETIC ping-pong ball (R = 20 mm, 2.7 g, eps = 0.9, a soft shell) dropped from
    30 cm, its impacts simulated with Morrison's drag (Re ~ 3000-6000, where the drag is
    ~15 times Stokes'): eps from its impact instants (`from_bounce_times`) and a fit of the
    return map, with the true drag law, with Stokes's and with Schiller-Naumann's. Stokes's
    law books the air's loss to the contact: eps comes out 1.7 % low, twenty standard
    errors of its fit; Schiller-Naumann's (fitted below Re = 800) halves that bias;
    Morrison's recovers 0.9 to 1.4e-4 (its rate is linearised at each flight's RMS speed)."""
    R, m = 0.02, 2.7e-3
    truth = im.Params(R=R, rho=m / (4 / 3 * np.pi * R**3), E_star=2e8, eps=0.9, Vt=0.0)
    truth = truth.replace(drag="morrison")
    times = np.asarray(im.drop(truth, 0.3, 8).t_impact)
    eps = {}
    for law in ("stokes", "schiller-naumann", "morrison"):
        p = truth.replace(drag=law)
        E = im.from_bounce_times(times, p)
        rm = im.ReturnMap.from_apex_energies(E, comment="SYNTHETIC: impactsim.drop")
        fit = im.fit_return_map(rm, p, ["eps"])
        eps[law] = (fit.values["eps"], fit.stderr["eps"])
    assert eps["morrison"][0] == pytest.approx(0.9, abs=3e-4)
    assert eps["stokes"][0] < 0.9 - 0.01
    assert 0.9 - eps["stokes"][0] > 5 * eps["stokes"][1]  # a bias far beyond its error bar
    assert eps["stokes"][0] < eps["schiller-naumann"][0] < eps["morrison"][0] - 3e-3
