"""jit, vmap and derivatives of `impact`; a second integrator (diffrax) and scipy agree."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import impactsim as im

from reference import impact_reference

OUTPUTS = ("v_out", "loss_dry", "loss_cap", "loss_visc", "loss_air")
FIELDS = ("eps", "Vt", "delta", "eta", "gamma", "R")


def test_jit_vmap_over_params_equals_python_loop():
    """A batch of whole `Params` (eps and Vt batched) and speeds, against one by one."""
    rng = np.random.default_rng(3)
    v = jnp.asarray(rng.uniform(0.05, 2.0, 24))
    ps = im.Params(
        eps=jnp.asarray(rng.uniform(0.5, 0.95, 24)), Vt=jnp.asarray(rng.uniform(0, 0.5, 24))
    )
    batch = jax.jit(jax.vmap(im.impact, in_axes=(ps.vmap_axes(), 0)))(ps, v)
    assert 0 < int(batch.stuck.sum()) < 24  # the batch mixes captures and rebounds
    for i in range(24):
        one = im.impact(im.Params(eps=float(ps.eps[i]), Vt=float(ps.Vt[i])), v[i])
        for name in OUTPUTS + ("E_out", "t_end", "t_contact"):
            assert float(getattr(one, name)) == pytest.approx(
                float(getattr(batch, name)[i]), rel=1e-12, abs=1e-12 * float(one.E_in)
            ), name
        assert bool(one.stuck) == bool(batch.stuck[i])


def _jacobian(p, v):
    """Forward-mode Jacobian of OUTPUTS w.r.t. every float field, through the public
    `sensitivity` (one compilation, shared by the two tests below)."""
    sens = im.sensitivity(p, v, outputs=OUTPUTS, wrt=tuple(p.float_fields()))
    return {
        out: {name: sens.jacobian[i, j] for j, name in enumerate(sens.wrt)}
        for i, out in enumerate(sens.outputs)
    }


def test_forward_gradients_match_central_differences():
    p, v = im.Params(), 0.6
    jac = _jacobian(p, v)
    for field in FIELDS:
        x0 = float(getattr(p, field))
        h = 1e-4 * x0
        up = im.impact(p.replace(**{field: x0 + h}), v)
        down = im.impact(p.replace(**{field: x0 - h}), v)
        for out in OUTPUTS:
            fd = (float(getattr(up, out)) - float(getattr(down, out))) / (2 * h)
            ad = float(jac[out][field])
            scale = max(abs(fd), 1e-3 * abs(float(getattr(im.impact(p, v), out))) / x0)
            assert abs(ad - fd) <= 1e-5 * scale, (field, out, ad, fd)


def _zero_cotangent(x):
    if jnp.issubdtype(x.dtype, jnp.inexact):
        return jnp.zeros_like(x)
    return np.zeros(x.shape, jax.dtypes.float0)  # integer and bool outputs (stuck, steps)


def test_reverse_mode_equals_forward_mode_and_is_finite_for_every_field():
    """One reverse-mode program (`jax.vjp` of the whole result with respect to every field
    and v_in) serves a rebound and a captured grain, and any output's cotangent."""

    def pullback(q, v, output):
        result, vjp = jax.vjp(im.impact, q, jnp.float64(v))
        cotangent = jax.tree.map(_zero_cotangent, result)
        cotangent = eqx.tree_at(lambda r: getattr(r, output), cotangent, jnp.float64(1.0))
        return vjp(cotangent)

    p, v = im.Params(), 0.6
    grad, dv = pullback(p, v, "v_out")
    jac = _jacobian(p, v)["v_out"]
    for name in p.float_fields():
        g, j = float(getattr(grad, name)), float(jac[name])
        assert np.isfinite(g)
        assert g == pytest.approx(j, rel=1e-10, abs=1e-300)
    assert np.isfinite(float(dv)) and float(dv) > 0
    # a grain captured by the bridge: finite gradients of the energy left
    caught, _ = pullback(p, 0.05, "E_out")
    assert all(np.isfinite(float(x)) for x in caught.float_fields().values())


CASES = [
    (im.Params(), 0.6),
    (im.Params(Vt=0.03228934215007262), 0.18937203498819147),  # only just ruptures
    (im.Params(Vt=0.5), 0.05),  # captured by the bridge
    (im.Params(h_film=2e-5, drag="schiller-naumann"), 0.9),
    (im.Params(clamp=False, Vt=0.1), 0.4),
]


@pytest.mark.parametrize("params,v", CASES)
def test_diffrax_backend_and_scipy_reference_agree(params, v):
    ours = im.impact(params, v)
    second = im.impact(params, v, backend="diffrax")
    ref = impact_reference(params, v)
    assert bool(ours.stuck) == bool(second.stuck) == ref["stuck"]
    for name in OUTPUTS + ("E_out",):
        a, b, c = float(getattr(ours, name)), float(getattr(second, name)), ref[name]
        tol = 2e-7 * float(ours.E_in) if name != "v_out" else 2e-7 * v
        if name == "v_out":
            tol = max(tol, 1e-9)
        assert abs(a - b) <= tol and abs(a - c) <= tol, (name, a, b, c)


@pytest.mark.xfail(
    strict=True,
    reason="known: the unclamped contact ends at zero overlap, where the dashpot's "
    "xi^(1/4) makes the field's Jacobian singular; the discrete tangent is then wrong "
    "(~1000x for eps) although the solution is right",
)
def test_unclamped_contact_gradient_matches_central_difference():
    p, v = im.Params(clamp=False), 0.5
    x0 = float(p.eps)
    ad = float(jax.jacfwd(lambda e: im.impact(p.replace(eps=e), v).v_out)(jnp.asarray(x0)))
    h = 1e-5 * x0
    up, down = im.impact(p.replace(eps=x0 + h), v), im.impact(p.replace(eps=x0 - h), v)
    fd = (float(up.v_out) - float(down.v_out)) / (2 * h)
    assert ad == pytest.approx(fd, rel=1e-4)
