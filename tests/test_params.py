"""Params: defaults, derived quantities, validation with clear messages."""

import math
import os

import jax.numpy as jnp
import numpy as np
import pytest

import impactsim as im
from impactsim._model.params import FIELD_RANGES

from helpers import run_python

BAD_VALUES = {
    "R": [0.0, -1e-3],
    "rho": [0.0],
    "g": [-9.81],
    "E_star": [0.0],
    "eps": [0.0, 5e-5, 1.2, -0.5],
    "gamma": [-0.1],
    "theta": [-0.1, math.pi / 2, 2.0],
    "Vt": [-0.01],
    "eta": [-1e-3],
    "delta": [0.0, -1e-6],
    "h_film": [-1e-6],
    "eta_air": [-1e-5],
    "rho_air": [-1.0],
    "tau_b": [-1e-4],
    "rho_liq": [0.0, -1000.0],
}


def test_every_field_has_bad_values_listed():
    assert set(BAD_VALUES) == set(FIELD_RANGES)


@pytest.mark.parametrize(
    "name,value", [(n, v) for n, vs in BAD_VALUES.items() for v in vs + [float("nan")]]
)
def test_invalid_field_raises_naming_field_value_and_range(name, value):
    with pytest.raises(ValueError) as info:
        im.Params(**{name: value})
    message = str(info.value)
    assert f"Params.{name}" in message
    assert "allowed range" in message
    assert (repr(value) in message) or ("nan" in message)


@pytest.mark.parametrize(
    "name,value", [("geometry", "sphere-cube"), ("drag", "newton"), ("bridge", "wet")]
)
def test_invalid_option_raises(name, value):
    with pytest.raises(ValueError, match=name):
        im.Params(**{name: value})


def test_batched_field_is_checked_elementwise():
    im.Params(eps=np.array([0.3, 0.9]))
    with pytest.raises(ValueError, match="Params.eps"):
        im.Params(eps=np.array([0.3, 1.5]))


def test_defaults_and_derived_quantities():
    p = im.Params()
    assert p.eps.dtype == jnp.float64
    assert float(p.m) == pytest.approx(4 / 3 * math.pi * 1e-9 * 2500, rel=1e-12)
    assert float(p.m) == pytest.approx(1.0472e-5, rel=1e-4)  # the paper's numbers
    assert float(p.Rb) == 2e-3 and float(p.Vw) == pytest.approx(0.25 / 8)
    assert float(p.F0) == pytest.approx(4 * math.pi * 1e-3 * 0.072, rel=1e-12)
    vw = 0.25 / 8
    assert float(p.s_c) == pytest.approx(2e-3 * (vw ** (1 / 3) + 0.1 * vw ** (2 / 3)))
    assert float(p.k) == pytest.approx(4 / 3 * 36.8e9 * math.sqrt(1e-3))
    two = im.Params(geometry="sphere-sphere")
    assert float(two.Rs) == 5e-4 and float(two.ms) == pytest.approx(float(p.m) / 2)
    assert float(two.Rb) == 1e-3 and float(two.g_eff) == 0.0


def test_replace_validates_and_rejects_unknown_fields():
    p = im.Params().replace(eps=0.5)
    assert float(p.eps) == 0.5
    with pytest.raises(ValueError, match="Params.eps"):
        im.Params().replace(eps=2.0)
    with pytest.raises(ValueError, match="no field"):
        im.Params().replace(epsilon=0.5)


@pytest.mark.parametrize("v_in", [-0.1, 0.0, float("nan"), float("inf")])
def test_bad_impact_speed_raises(v_in):
    with pytest.raises(ValueError, match="v_in"):
        im.impact(im.Params(), v_in)


def test_bad_solver_options_raise():
    with pytest.raises(ValueError, match="rtol"):
        im.impact(im.Params(), 0.5, rtol=0.0)
    with pytest.raises(ValueError, match="backend"):
        im.impact(im.Params(), 0.5, backend="euler")


def test_float32_is_refused_with_a_clear_error():
    # in a process of its own: switching x64 off here would change every later test's dtypes
    code = (
        "import jax, impactsim as im\n"
        "assert jax.config.jax_enable_x64  # the import turns float64 on\n"
        "assert im.Params().R.dtype == 'float64'\n"
        "jax.config.update('jax_enable_x64', False)\n"
        "try:\n"
        "    im.Params()\n"
        "except RuntimeError as e:\n"
        "    print('refused:', e)\n"
    )
    stdout = run_python(["-c", code], {**os.environ, "IMPACTSIM_CACHE_DIR": "off"})
    assert "refused: impactsim needs float64" in stdout


def test_solver_options_are_one_validated_hashable_value():
    from impactsim._solver.options import solver_options

    default = im.SolverOptions()
    assert (default.rtol, default.atol, default.max_steps, default.backend) == (
        1e-10,
        1e-10,
        16384,
        "rk",
    )
    assert hash(im.SolverOptions(rtol=1e-9)) == hash(im.SolverOptions(rtol=1e-9))
    assert im.SolverOptions(rtol=1e-9) != default
    # keywords replace the fields they name; None leaves them
    given = solver_options(im.SolverOptions(rtol=1e-9), max_steps=100, atol=None)
    assert given == im.SolverOptions(rtol=1e-9, max_steps=100)
    assert solver_options(None) == default
    for bad, match in [
        (dict(rtol=0.0), "rtol"),
        (dict(atol=float("nan")), "atol"),
        (dict(max_steps=0), "max_steps"),
        (dict(backend="euler"), "backend"),
    ]:
        with pytest.raises(ValueError, match=match):
            im.SolverOptions(**bad)
    # wrong types (under the suite's runtime type checker, its TypeError comes first)
    for bad, match in [(dict(rtol=True), "rtol"), (dict(max_steps=10.0), "max_steps")]:
        with pytest.raises(TypeError, match=match):
            im.SolverOptions(**bad)
    with pytest.raises(TypeError, match="SolverOptions"):
        im.impact(im.Params(), 0.5, solver={"rtol": 1e-9})
    # what runs the fused integrator only says so, before anything is compiled
    with pytest.raises(ValueError, match="runs backend 'rk' only"):
        im.drop(im.Params(), 0.01, 2, solver=im.SolverOptions(backend="diffrax"))
    with pytest.raises(ValueError, match="runs backend 'rk' only"):
        im.sweep(im.Params(), {"v_in": [0.5]}, solver=im.SolverOptions(backend="rk-phases"))


def test_solver_options_reach_the_integrator():
    params = im.Params()
    starved = im.impact(params, 0.5, solver=im.SolverOptions(max_steps=3), throw=False)
    assert starved.result == im.RESULTS.max_steps_reached
    # a keyword replaces that field of `solver`; the defaults are SolverOptions()'s
    full = im.impact(params, 0.5, solver=im.SolverOptions(max_steps=3), max_steps=16384)
    assert float(full.v_out) == float(im.impact(params, 0.5).v_out)
