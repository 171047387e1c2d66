"""Every valid parameter set finishes: seeded draws of 10^4 sets over wide physical ranges
(those of `benchmarks/bench_random_params.py`), films for half of them, both geometries.
The plate's draw runs through one program in batches of 600 (compiled once, the 10^4 sets
take ~10 s) and again through its derivative program in batches of 2000; the two spheres'
through the derivative program alone."""

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "benchmarks"))
from bench_random_params import OUTPUTS, draw, run_batch, stokes_line  # noqa: E402


@pytest.fixture(scope="module")
def drawn():
    fields, speeds = draw(10_000, seed=12)
    return fields, run_batch(fields, speeds, chunk=600)


def test_every_set_finishes_with_finite_outputs(drawn):
    fields, out = drawn
    assert np.all(out["code"] == 0), np.unique(out["code"], return_counts=True)
    assert np.all([np.isfinite(out[k]) for k in OUTPUTS])
    assert np.max(out["num_steps"]) < 2000  # the default budget is 16384 per phase
    # the draw covered what it is about: explicit films, creeping films, captures
    film = fields["h_film"] > 0
    assert out["creeps"].sum() > 50 and (film & ~out["creeps"]).sum() > 50
    assert 0 < out["stuck"].sum() < len(out["stuck"])


def test_two_spheres_finish_too():
    # through the derivative program (as below): outputs and derivatives in one run
    fields, speeds = draw(10_000, seed=13)
    out = run_batch(fields, speeds, chunk=2000, geometry="sphere-sphere", directional=True)
    assert np.all(out["code"] == 0), np.unique(out["code"], return_counts=True)
    assert np.all([np.isfinite(out[k]) for k in OUTPUTS])
    assert np.all([np.isfinite(out[f"d_{k}"]) for k in OUTPUTS])
    assert np.count_nonzero(out["d_v_out"]) > 1000
    assert np.max(out["ledger_largest"]) < 1e-8
    assert not out["creeps"].any()  # nothing pulls two spheres through the film


def test_the_ledger_closes_on_its_largest_term(drawn):
    # over E_in it is open by up to ~1e-6 where a fine grain's bridge pulls it into the
    # plate with far more work than E_in (then the largest term is that work)
    fields, out = drawn
    assert np.max(out["ledger_largest"]) < 1e-8


def test_wet_restitution_against_stokes_number_through_a_film():
    # one batch from the overdamped creep (St 0.1, stiff) to nearly dry (St 10^4); the
    # program of the draw above (same chunk): no compilation of its own
    fields, speeds, St = stokes_line()
    out = run_batch(fields, speeds, chunk=600)
    assert np.all(out["code"] == 0) and np.all([np.isfinite(out[k]) for k in OUTPUTS])
    assert np.max(out["ledger_largest"]) < 1e-8
    creeps = out["creeps"].astype(bool)
    assert creeps[St < 1].all() and not creeps[St > 100].any()  # both integrators
    eps_wet = out["v_out"] / speeds
    # more viscous (lower St), more loss: eps_wet rises with St, monotonically across the
    # switch of integrators, from capture (no rebound below St ~ 10, Joseph et al. 2001)
    # to below the dry eps
    assert np.all(np.diff(eps_wet) >= -1e-9 * eps_wet.max())
    assert np.all(out["stuck"][St < 5]) and not np.any(out["stuck"][St > 50])
    assert 0.5 < eps_wet[-1] < float(fields["eps"][0])


def test_derivatives_are_finite_over_the_draw(drawn):
    """The same 10^4 sets, each output with its derivative along a fixed direction in
    log-parameter space (every field and v_in at once, forward mode through the solver:
    `bench_random_params.DIRECTION`): every derivative finite, and the outputs the forward
    program's to the solvers' accuracy: another program rounds differently, and its steps
    follow. Energies are held to that of the impact's largest term (an energy far below it
    differs relatively, as the ledger does), speeds to that of v_in: 1e-9 on the explicit
    integrator (1.4e-10 measured), 1e-5 where the approach creeps (2.4e-7). t_end to 1e-5
    of itself everywhere: a capture's instant is resolved to ~1e-6 of its settling or of
    its creep (measured between the two programs: 1.7e-8 and 8.7e-7; against scipy at
    most 2.8e-7, `python benchmarks/bench_random_params.py --reference 2000`)."""
    fields, forward = drawn
    _, speeds = draw(10_000, seed=12)
    out = run_batch(fields, speeds, chunk=2000, directional=True)
    assert np.all(out["code"] == 0)
    energies = [k for k in OUTPUTS if k == "E_out" or k.startswith("loss_")]
    largest = np.max([np.abs(forward[k]) for k in ["E_in", *energies]], axis=0)
    for k in OUTPUTS:
        assert np.all(np.isfinite(out[f"d_{k}"])), k
        scale = largest if k in energies else speeds if k == "v_out" else np.abs(forward[k])
        tolerance = np.where(forward["creeps"] | (k == "t_end"), 1e-5, 1e-9)
        assert np.all(np.abs(out[k] - forward[k]) <= tolerance * scale), k
    assert np.count_nonzero(out["d_v_out"]) > 1000  # the direction moves the rebounds
