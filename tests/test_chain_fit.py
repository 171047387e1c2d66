"""The chain fit of whole drops (errors in both coordinates) and the design of experiments.

Held to: the return map iterated (`return_map`, another compiled program); finite
differences of `drop` for the chain's Jacobian; the rule without sigma; the pairwise fit on
the same SYNTHETIC drops, over noise seeds, where the chain's +-1 sigma intervals cover the
truth ~68 % of the time and the pairwise fit's errors are optimistic (for the paper's bead;
for long chains they are pessimistic, which the printed study shows); the design's predicted
errors against the scatter of those fits; the camera's apex error against `apex_energies`.

`python tests/test_chain_fit.py` prints the coverage study docs/model.md quotes, for the paper's
bead and for a livelier one with long chains (about 5 minutes); `--design` prints the
finite-time bridge's designs.
"""

import math

import numpy as np
import pytest

import impactsim as im
from impactsim._inference.chain_fit import chain_model, chain_problem
from impactsim._inference.coordinates import to_unconstrained

TRUTH = im.Params()  # the paper's bead in water: eps 0.82, Vt 0.25
HEIGHTS = (0.012, 0.016, 0.02, 0.024)  # 3-4 apexes each before capture
SIGMA = 5e-9  # J per apex energy, as the SYNTHETIC sets under fits/
START = TRUTH.replace(eps=0.8, Vt=0.22)
FREE = ("eps", "Vt")


# a second bead for the study only (`python tests/test_chain_fit.py`): a stiffer bounce
# (eps 0.95) with a small bridge, 9 apexes per drop, where the pairwise fit's missing
# variance factor 1 + eps^4 is larger
LIVELY = dict(truth=TRUTH.replace(eps=0.95, Vt=0.02), start=TRUTH.replace(eps=0.93, Vt=0.018))


def true_drops(truth=TRUTH) -> dict[str, np.ndarray]:
    out = {}
    for h in HEIGHTS:
        E = np.asarray(im.drop(truth, h, 8).E)
        out[f"H={h:g}"] = E[E > 0]
    return out


def noisy(drops: dict, seed: int) -> dict[str, im.ApexSequence]:
    rng = np.random.default_rng(seed)
    comment = f"SYNTHETIC: impactsim.drop at Params() plus {SIGMA:g} J noise, seed {seed}"
    return {
        k: im.ApexSequence(E + SIGMA * rng.standard_normal(E.size), SIGMA, comment=comment)
        for k, E in drops.items()
    }


def pairs(drops: dict[str, im.ApexSequence]) -> im.ReturnMap:
    """The pairwise return map of the same drops: (E_k, E_k+1), E_k taken as exact."""
    E_n = np.concatenate([d.E[:-1] for d in drops.values()])
    E_next = np.concatenate([d.E[1:] for d in drops.values()])
    comment = "SYNTHETIC: pairs of the chain study's drops"
    return im.ReturnMap(E_n, E_next, np.full(E_n.size, SIGMA), comment=comment)


def coverage_study(seeds: int, truth=TRUTH, start=START) -> dict:
    """Chain and pairwise fits of the same SYNTHETIC drops over `seeds` noise seeds: the
    estimates, their reported errors and z = (estimate - truth) / error, by fit."""
    drops = true_drops(truth)
    out = {fit: {"value": [], "stderr": []} for fit in ("chain", "pairwise")}
    for seed in range(seeds):
        data = noisy(drops, seed)
        chain = im.fit_apex_chain(data, start, FREE)
        pairwise = im.fit_return_map(pairs(data), start, FREE, profiles=())
        for fit, result in (("chain", chain), ("pairwise", pairwise)):
            out[fit]["value"].append([result.values[n] for n in FREE])
            out[fit]["stderr"].append([result.stderr[n] for n in FREE])
    true = np.array([float(getattr(truth, n)) for n in FREE])
    for fit in out.values():
        fit["value"], fit["stderr"] = np.array(fit["value"]), np.array(fit["stderr"])
        fit["z"] = (fit["value"] - true) / fit["stderr"]
        fit["coverage"] = np.mean(np.abs(fit["z"]) < 1, axis=0)
        fit["scatter"] = fit["value"].std(axis=0, ddof=1)
        fit["reported"] = fit["stderr"].mean(axis=0)
    return out


SEEDS = 200


@pytest.fixture(scope="module")
def study():
    return coverage_study(SEEDS)


def test_the_chain_is_the_return_map_iterated():
    """chain_model's apexes are the return map applied again and again (`return_map`, the
    pairwise fit's model, another compiled program) to 1e-10 of E_0."""
    problem, _ = chain_problem(true_drops(), TRUTH, FREE)
    E0 = np.array([2.0e-6, 1.3e-6])
    chain = np.asarray(chain_model(TRUTH, E0, 3, problem.opts))
    iterated = [E0]
    for _ in range(3):
        iterated.append(np.asarray(im.return_map(TRUTH, iterated[-1])))
    np.testing.assert_allclose(chain, np.stack(iterated, axis=1), rtol=0, atol=1e-10 * 2e-6)


def test_the_chains_jacobian_is_the_drops_finite_difference():
    """The eps and E_0 columns of the chain's Jacobian (forward mode through the simulator,
    what the fit and the design use) against central differences of `drop`."""
    drops = true_drops()
    problem, z = chain_problem(
        {k: im.ApexSequence(E, SIGMA) for k, E in drops.items()}, TRUTH, FREE
    )
    J = problem.jacobian(z)
    first = next(iter(drops.values()))
    n = first.size
    weight = float(TRUTH.weight)

    def apexes(p, E0):
        return np.asarray(im.drop(p, E0 / weight, n - 1).E)

    h = 1e-5
    eps = float(TRUTH.eps)
    d_eps = (
        apexes(TRUTH.replace(eps=eps + h), first[0]) - apexes(TRUTH.replace(eps=eps - h), first[0])
    ) / (2 * h)
    # z = logit(eps): d eps / dz = eps (1 - eps); residuals are (model - E) / sigma
    np.testing.assert_allclose(J[:n, 0], d_eps * eps * (1 - eps) / SIGMA, rtol=1e-4, atol=1e-3)
    e0 = float(first[0])
    d_E0 = (apexes(TRUTH, e0 * (1 + h)) - apexes(TRUTH, e0 * (1 - h))) / (2 * h)  # d/d ln E0
    column = problem.names.index(next(nm for nm in problem.names if nm.startswith("E0[")))
    np.testing.assert_allclose(J[:n, column], d_E0 / SIGMA, rtol=1e-4, atol=1e-3)
    assert np.all(J[n:, column] == 0)  # a drop's first apex moves its own drop only
    assert math.isclose(z[0], to_unconstrained("eps", eps))


def test_the_chain_covers_the_truth_where_the_pairwise_fit_does_not(study):
    """SYNTHETIC drops, 200 noise seeds: the chain fit's +-1 sigma intervals cover the
    truth ~68 % of the time (binomial band of 3 sd), its errors are its scatter, its bias
    is below 0.25 sd; the pairwise fit of the same drops reports errors smaller than the
    chain's although it scatters as much or more (optimistic by >= 10 %)."""
    band = 3 * math.sqrt(0.68 * 0.32 / SEEDS)
    chain, pairwise = study["chain"], study["pairwise"]
    assert np.all(np.abs(chain["coverage"] - 0.6827) < band), chain["coverage"]
    np.testing.assert_allclose(chain["scatter"] / chain["reported"], 1.0, atol=0.15)
    assert np.all(np.abs(chain["z"].mean(axis=0)) < 0.25)
    assert np.all(pairwise["reported"] < chain["reported"])
    optimism = pairwise["scatter"] / pairwise["reported"]
    assert np.all(optimism > 1.08), optimism
    assert np.all(optimism > chain["scatter"] / chain["reported"] + 0.1)


def test_the_design_predicts_the_scatter_of_repeated_fits(study):
    """The design of the study's experiment (four drops, 5 nJ per apex) predicts the
    standard errors of eps and Vt to within 20 % of the scatter of its 200 chain fits."""
    (result,) = im.design(im.Experiment(TRUTH, HEIGHTS, sigma_E=SIGMA), FREE)
    predicted = np.array([result.stderr[n] for n in FREE])
    np.testing.assert_allclose(predicted / study["chain"]["scatter"], 1.0, atol=0.2)
    assert result.num_apexes == sum(E.size for E in true_drops().values())
    assert abs(result.correlation[0, 1]) < 1


def test_without_sigma_the_errors_scale_by_the_reduced_chi_square():
    """The same drops with sigma and without (every energy weighs alike): the same values,
    and the errors of the second are the first's times sqrt(reduced chi^2)."""
    data = noisy(true_drops(), 7)
    known = im.fit_apex_chain(data, START, FREE)
    unknown = im.fit_apex_chain({k: im.ApexSequence(d.E) for k, d in data.items()}, START, FREE)
    assert known.absolute_sigma and not unknown.absolute_sigma
    for name in FREE:
        assert math.isclose(unknown.values[name], known.values[name], rel_tol=1e-6)
        expected = known.stderr[name] * math.sqrt(known.redchi)
        assert math.isclose(unknown.stderr[name], expected, rel_tol=1e-4)
    assert "E0[H=0.012]" in unknown.names
    assert set(unknown.model["drops"]) == set(data)


def test_the_camera_error_is_what_tracking_reports():
    """camera_apex_error against the sigma `apex_energies` reports for a SYNTHETIC record at
    491.3 frames/s with 10 um of noise (whose coverage `test_tracking` holds), to 10 %."""
    fps, noise = 491.3, 10e-6
    cam = im.trajectory(TRUTH, 0.02, 6, fps=fps)
    t, s = np.asarray(cam.t), np.asarray(cam.s)
    E_true = np.asarray(im.drop(TRUTH, 0.02, 6).E)[:4]
    reported = []
    for seed in range(10):
        rng = np.random.default_rng(seed)
        _, sigma = im.apex_energies(t, s + noise * rng.standard_normal(s.size), TRUTH)
        reported.append(np.asarray(sigma)[:4])
    weight = float(TRUTH.weight)
    predicted = [
        im.camera_apex_error(TRUTH, e / weight, fps, noise, release=k == 0)
        for k, e in enumerate(E_true)
    ]
    np.testing.assert_allclose(predicted, np.mean(reported, axis=0), rtol=0.1)


def test_designs_rank_which_liquid_pins_delta():
    """Ranked by delta: a 10 mPa s oil (the viscous loss large) pins delta where water at
    the same noise does not; the ranking and `identified` say so."""
    oil = im.Params(eta=0.01, gamma=0.021)
    experiments = {
        "water": im.Experiment(TRUTH, HEIGHTS, sigma_E=SIGMA),
        "oil, camera": im.Experiment(oil, HEIGHTS, fps=491.3, noise=10e-6),
    }
    ranked = im.design(experiments, ("eps", "Vt", "delta"), rank_by="delta")
    assert [r.name for r in ranked] == ["oil, camera", "water"]
    assert ranked[0].identified("delta", within=0.2)
    assert not ranked[1].identified("delta")
    assert "delta" in ranked[1].describe()


def bridge_time_designs() -> list:
    """Three designs for the finite-time bridge (tau_b = 3.3e-4 s), ranked by tau_b."""
    bead = TRUTH.replace(bridge="dynamic", tau_b=3.3e-4)
    experiments = {
        "5 nJ": im.Experiment(bead, HEIGHTS, sigma_E=SIGMA),
        "491 fps": im.Experiment(bead, HEIGHTS, fps=491.3, noise=10e-6),
        "2000 fps": im.Experiment(bead, HEIGHTS, fps=2000.0, noise=5e-6),
    }
    return im.design(experiments, ("eps", "Vt", "tau_b"), rank_by="tau_b")


def test_designs_say_which_camera_sees_the_bridges_time():
    """The finite-time bridge (bridge="dynamic", tau_b = 3.3e-4 s), eps, Vt and tau_b free:
    return maps at 5 nJ do not identify tau_b (its predicted error 5.7 times itself), the
    paper's camera (491.3 frames/s, 10 um) gives it to 26 %, a 2000 frames/s camera with 5 um
    to 6 %: the ranking puts the better camera first."""
    ranked = bridge_time_designs()
    assert [r.name for r in ranked] == ["2000 fps", "491 fps", "5 nJ"]
    error = {r.name: r.relative["tau_b"] for r in ranked}
    assert error["5 nJ"] > 2 and 0.15 < error["491 fps"] < 0.4 and error["2000 fps"] < 0.1


@pytest.mark.parametrize(
    "drops, message",
    [
        ({"a": [1e-6]}, "at least 2 apexes"),
        ({"a": [1e-6, -1e-7]}, "must be finite and > 0"),
        ({"a": [1e-6, float("nan")]}, "must be finite and > 0"),
        ({"a": [1e-6, 5e-7, 2e-7]}, "cannot fix"),  # 3 energies, 2 fields + 1 first apex
        ({"a": im.ApexSequence([1e-6, 5e-7], 1e-9), "b": [1e-6, 5e-7]}, "for every drop"),
        ({}, "at least one drop"),
    ],
)
def test_bad_drops_are_refused(drops, message):
    with pytest.raises(ValueError, match=message):
        im.fit_apex_chain(drops, START, FREE)


def test_bad_experiments_are_refused():
    with pytest.raises(ValueError, match="either sigma_E or both"):
        im.Experiment(TRUTH, HEIGHTS)
    with pytest.raises(ValueError, match="heights"):
        im.Experiment(TRUTH, (0.02, -0.01), sigma_E=SIGMA)
    with pytest.raises(ValueError, match="sigma_E"):
        im.Experiment(TRUTH, HEIGHTS, sigma_E=0.0)
    with pytest.raises(ValueError, match="rank_by"):
        im.design(im.Experiment(TRUTH, HEIGHTS, sigma_E=SIGMA), FREE, rank_by="delta")


def print_coverage_study():
    for label, bead in (("the paper's bead, Params()", {}), ("eps 0.95, Vt 0.02", LIVELY)):
        result = coverage_study(SEEDS, **bead)
        lengths = [E.size for E in true_drops(bead.get("truth", TRUTH)).values()]
        print(f"SYNTHETIC drops of {label} from {HEIGHTS} m ({lengths} apexes), {SIGMA:g} J")
        print(f"per apex, {SEEDS} noise seeds; free {FREE}")
        for fit, r in result.items():
            for i, name in enumerate(FREE):
                print(
                    f"  {fit:9s} {name:4s} coverage {r['coverage'][i]:.3f}  mean z "
                    f"{r['z'][:, i].mean():+.3f}  scatter {r['scatter'][i]:.3g}  reported "
                    f"{r['reported'][i]:.3g}  scatter/reported "
                    f"{r['scatter'][i] / r['reported'][i]:.3f}"
                )


if __name__ == "__main__":
    import sys

    if "--design" in sys.argv:  # the design figures docs/model.md quotes
        for result in bridge_time_designs():
            print(result.describe())
    else:
        print_coverage_study()
