"""The XLA options of impactsim's own programs (`impactsim.compiler`)."""

import jax
import jax.numpy as jnp
import jaxlib
import numpy as np
import pytest

import impactsim as im
from impactsim._compile import compiler

NEW_JAXLIB = tuple(int(p) for p in jaxlib.__version__.split(".")[:2]) >= (0, 11)


@pytest.fixture
def fresh(monkeypatch):
    compiler._options.cache_clear()
    yield monkeypatch
    compiler._options.cache_clear()


def test_the_older_emitters_where_this_xla_has_them(fresh):
    fresh.delenv("XLA_FLAGS", raising=False)
    expected = {} if NEW_JAXLIB else {"xla_cpu_use_fusion_emitters": False}
    assert im.compiler_options() == expected
    # the user's own XLA_FLAGS setting wins
    fresh.setenv("XLA_FLAGS", "--xla_cpu_use_fusion_emitters=true")
    compiler._options.cache_clear()
    assert im.compiler_options() == {}


def test_an_option_this_xla_refuses_is_left_out(fresh):
    # what a newer jaxlib answers for the emitter option: the probe fails, nothing is set
    fresh.delenv("XLA_FLAGS", raising=False)
    fresh.setattr(compiler, "_OPTION", "xla_cpu_no_such_option")
    assert im.compiler_options() == {}
    program = compiler.jit(lambda x: jnp.sin(x) * 2)
    np.testing.assert_allclose(program(0.5), 2 * np.sin(0.5), rtol=1e-15)


def test_programs_with_and_without_the_option_agree(fresh):
    fresh.delenv("XLA_FLAGS", raising=False)
    if not im.compiler_options():
        pytest.skip("this jaxlib has one CPU code generator")
    # an impact batch compiled by each generator (they differ in the last bits of exp,
    # pow, ...): every output within 1e-11, far below the solver's tolerance (1e-10)
    speeds = jnp.geomspace(0.05, 3.0, 8)
    batch = jax.jit(jax.vmap(lambda v: im.impact(im.Params(), v, throw=False)))
    lowered = batch.lower(speeds)
    fusion = lowered.compile({"xla_cpu_use_fusion_emitters": True})(speeds)
    older = lowered.compile(im.compiler_options())(speeds)
    for name in ("v_out", "loss_dry", "loss_cap", "loss_visc", "loss_air", "t_contact"):
        a, b = np.asarray(getattr(older, name)), np.asarray(getattr(fusion, name))
        np.testing.assert_allclose(a, b, rtol=1e-11, atol=1e-11 * np.max(np.abs(b)), err_msg=name)


def test_impactsims_programs_are_compiled_with_the_options(fresh, tmp_path):
    from impactsim._compile import aot

    fresh.delenv("XLA_FLAGS", raising=False)
    calls = []
    real_jit = compiler.jit
    fresh.setattr(compiler, "jit", lambda fn, **kw: calls.append(fn) or real_jit(fn, **kw))
    fresh.setattr(aot, "_LOADED", {})

    def run(inputs):
        return {"twice": 2.0 * inputs[0], "sum": inputs[0] + inputs[1]}

    inputs = (np.arange(3.0), np.ones(3))
    for folder in (None, tmp_path / "exported"):  # the cache off, then on
        fresh.setattr(aot, "_folder", lambda folder=folder: folder)
        out = aot.call("options-test", run, inputs, static=str(folder))
        np.testing.assert_allclose(out["twice"], [0.0, 2.0, 4.0])
        np.testing.assert_allclose(out["sum"], [1.0, 2.0, 3.0])
    assert len(calls) == 2  # one program per key, each through compiler.jit
    assert len(list((tmp_path / "exported").iterdir())) == 1


def test_export_lets_lapack_calls_through_in_one_trace(monkeypatch):
    from impactsim._compile import aot

    traces = []
    real_export = jax.export.export

    def counting(fn, **kw):
        traces.append(kw.get("disabled_checks"))
        return real_export(fn, **kw)

    monkeypatch.setattr(jax.export, "export", counting)
    import lineax as lx

    def q_times_ones(a):  # a QR solve, as the fits' Levenberg-Marquardt makes them
        return lx.linear_solve(lx.MatrixLinearOperator(a), jnp.ones(3), lx.QR(), throw=False).value

    spec = [jax.ShapeDtypeStruct((3, 3), jnp.float64)]
    program = jax.jit(q_times_ones)  # LAPACK calls (ormqr) that export refuses by default
    aot._export(program, spec)
    assert len(traces) == 1
    # a target missing from the list is found from the refusal, at the cost of a second trace
    monkeypatch.setattr(aot, "_LAPACK_TARGETS", ())
    traces.clear()
    exported = aot._export(program, spec)
    assert len(traces) == 2 and traces[0] == []
    a = np.array([[2.0, 1.0, 0.0], [1.0, 3.0, 1.0], [0.0, 1.0, 4.0]])
    np.testing.assert_allclose(exported.call(a), np.linalg.solve(a, np.ones(3)), rtol=1e-13)
