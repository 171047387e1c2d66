"""Errors as results: no host callback in the compiled programs, failures carried per batch
member, raised at the API boundary; the exported-program keys."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import impactsim as im
from impactsim._compile import aot
from impactsim._core.results import RESULTS, SimulationError, check_result, from_code, message_of
from impactsim._inference.least_squares import _solve_jit
from impactsim._inference.problem import _build_problem, _residuals
from impactsim._sweep import blocks, sweeps

P = im.Params()
# a 0.3 mm grain creeping through 45 um of a viscous film: 4857 steps (test_ledger)
# A grain creeping through a viscous film: the stiff integrator's approach takes ~45 steps,
# so a budget of 40 fails it where the other members (< 30 steps a phase) finish.
STIFF = dict(
    R=3.0e-4, rho=2500.0, E_star=36.8e9, eps=0.82, gamma=0.072, theta=0.0, Vt=0.25,
    eta=0.05, delta=3.059e-7, h_film=4.54e-5, eta_air=0.0, g=9.81,
)  # fmt: skip


def _no_callback(lowered) -> None:
    text = lowered.as_text()
    assert "callback" not in text, "a host callback in a compiled program"


def test_no_host_callback_in_impact_drop_fit_and_sweep_programs():
    _no_callback(jax.jit(lambda v: im.impact(P, v, throw=False)).lower(0.6))
    # traced parameters: their range checks are results too, not callbacks
    _no_callback(jax.jit(lambda eps: im.impact(P.replace(eps=eps), 0.6)).lower(0.8))
    _no_callback(jax.jit(lambda H: im.drop(P, H, 2)).lower(0.02))
    E = np.array([8e-7, 6e-7, 4e-7])
    data = im.ReturnMap(E_n=E, E_next=0.6 * E)
    problem = _build_problem(data, P, ("eps",), None, None, im.SolverOptions(), 1e-8, 200)
    arrays, _ = problem.arrays()
    args = (arrays, problem.statics, problem.opts, problem.driven)
    z0 = jnp.asarray(problem.z_start({"eps": 0.8}))
    _no_callback(_solve_jit.lower(_residuals, z0, args, 1e-8, 200))
    spec = sweeps.make_spec(P, {"v_in": [0.3, 0.6]}, outputs=("v_out",))
    key = (spec.mode, ("v_in",), spec.options, spec.outputs, 8, spec.solver)
    program = blocks._program(key)
    _no_callback(program.lower({k: np.float64(v) for k, v in spec.base}, {"v_in": np.ones(2)}))


def test_a_member_past_its_step_budget_fails_alone():
    normal = [dict(eta=1e-3, h_film=0.0, R=1e-3), dict(eta=1e-3, h_film=0.0, R=1e-3)]
    stiff = {k: STIFF[k] for k in ("eta", "h_film", "R")}
    rows = [normal[0], stiff, normal[1]]
    batch = P.replace(
        eps=STIFF["eps"],
        delta=STIFF["delta"],
        eta_air=0.0,
        **{k: jnp.array([r[k] for r in rows]) for k in ("eta", "h_film", "R")},
    )
    v_in = jnp.array([0.6, 0.36788, 0.3])

    def one(params, v):
        return im.impact(params, v, max_steps=40)

    out = jax.vmap(one, in_axes=(batch.vmap_axes(), 0))(batch, v_in)
    codes = np.asarray(out.result._value)
    assert codes.tolist() == [0, int(RESULTS.max_steps_reached._value), 0]
    for i in (0, 2):
        alone = im.impact(P.replace(eps=STIFF["eps"], delta=STIFF["delta"], eta_air=0.0,
                                    **rows[i]), float(v_in[i]), max_steps=40)  # fmt: skip
        assert float(out.v_out[i]) == pytest.approx(float(alone.v_out), rel=1e-12)
        assert float(out.loss_cap[i]) == pytest.approx(float(alone.loss_cap), rel=1e-12)
    with pytest.raises(SimulationError, match=r"batch member \(1,\); 1 of 3 failed"):
        check_result(out.result, "impact")


def test_throw_raises_the_message_of_the_enumeration():
    with pytest.raises(SimulationError) as info:
        im.impact(im.Params(**STIFF), 0.36788, max_steps=40)
    assert message_of(int(RESULTS.max_steps_reached._value)) in str(info.value)
    quiet = im.impact(im.Params(**STIFF), 0.36788, max_steps=40, throw=False)
    assert quiet.result == RESULTS.max_steps_reached
    assert im.impact(P, 0.6).result == RESULTS.successful


def test_traced_inputs_out_of_range_are_results():
    # one program each: the checks of traced inputs are data, not recompilations
    checked = jax.jit(lambda eps, v: im.impact(P.replace(eps=eps), v, throw=False).result)
    assert checked(1.5, 0.6) == RESULTS.eps_out_of_range
    assert checked(0.8, -1.0) == RESULTS.invalid_speed
    assert checked(1.5, -1.0) == RESULTS.eps_out_of_range  # the parameters come first
    assert checked(0.8, 0.6) == RESULTS.successful
    assert checked(5e-5, 0.6) == RESULTS.eps_out_of_range  # below the tabulated alpha(eps)
    with pytest.raises(
        SimulationError, match=r"Params.eps is outside its allowed range \[0.0001, 1\]"
    ):
        check_result(checked(1.5, 0.6))
    below = jax.jit(lambda H: im.drop(P.replace(h_film=1e-3), H, 2, throw=False).result)
    assert below(5e-4) == RESULTS.below_film
    assert below(2e-2) == RESULTS.successful


def test_return_map_marks_failed_bounces_nan_without_throw():
    stiff = im.Params(**STIFF)
    E = float(stiff.m * stiff.g) * np.array([1e-3, 2e-3])  # apexes 1 and 2 mm up
    with pytest.raises(SimulationError, match="max_steps"):
        im.return_map(stiff, E, max_steps=40)
    out = np.asarray(im.return_map(stiff, E, max_steps=40, throw=False))
    assert np.all(np.isnan(out))


def test_codes_round_trip_and_merge():
    item = from_code(jnp.array([0, int(RESULTS.nonfinite._value)]))
    assert np.asarray(item._value).tolist() == [0, int(RESULTS.nonfinite._value)]
    assert from_code(0) == RESULTS.successful
    with pytest.raises(SimulationError, match="non-finite"):
        check_result(item)


def test_exported_program_keys_change_with_statics_dtypes_and_source(monkeypatch):
    leaves, treedef = jax.tree.flatten((np.float64(0.6),))
    base = aot.key_of("impact", ("stokes",), leaves, treedef)
    assert aot.key_of("impact", ("stokes",), leaves, treedef) == base
    assert aot.key_of("impact", ("schiller-naumann",), leaves, treedef) != base
    assert aot.key_of("drop", ("stokes",), leaves, treedef) != base
    leaves32, treedef32 = jax.tree.flatten((np.float32(0.6),))
    assert aot.key_of("impact", ("stokes",), leaves32, treedef32) != base
    monkeypatch.setattr(aot, "_SOURCE_HASH", "another version of the package")
    assert aot.key_of("impact", ("stokes",), leaves, treedef) != base
