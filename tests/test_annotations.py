"""The jaxtyping annotations of the model's functions, checked at run time (beartype): each
function, wrapped by `jaxtyping.jaxtyped`, accepts what the package and its users hand it
(Python floats, numpy and jax arrays, batches where "*batch" says so) and refuses the
wrong shapes."""

import beartype
import jax
import jax.numpy as jnp
import jaxtyping
import numpy as np
import pytest

import impactsim as im
from impactsim._model import closed_forms, restitution, restitution_ode


def checked(fn):
    return jaxtyping.jaxtyped(fn, typechecker=beartype.beartype)


@pytest.mark.parametrize(
    "fn", [restitution.alpha_from_eps, restitution.alpha_closed_form], ids=lambda f: f.__name__
)
def test_batched_functions_take_floats_and_arrays_of_any_shape(fn):
    fn = checked(fn)
    for eps in (0.8, np.float64(0.8), jnp.asarray(0.8), np.full(3, 0.8), jnp.full((2, 2), 0.8)):
        out = fn(eps)
        assert np.shape(out) == np.shape(eps)
    with pytest.raises(jaxtyping.TypeCheckError):
        fn(jnp.asarray([1, 2]))  # integers are not a restitution


def test_a_scalar_function_refuses_a_batch():
    fn = checked(restitution_ode.restitution_of_alpha)
    assert float(fn(0.5)) == pytest.approx(float(im.restitution_of_alpha(0.5)), rel=1e-14)
    assert np.isfinite(float(fn(jnp.asarray(0.5))))
    with pytest.raises(jaxtyping.TypeCheckError):
        fn(jnp.ones(3))  # annotated Float[ArrayLike, ""]: one alpha; a batch is vmapped
    assert jax.vmap(fn)(jnp.asarray([0.1, 0.5])).shape == (2,)


def test_closed_forms_return_what_they_say():
    params = im.Params()
    for name in ("capillary_loss", "viscous_log", "viscous_critical_speed"):
        out = checked(getattr(closed_forms, name))(params)
        assert jnp.shape(out) == ()
    batched = im.Params(Vt=jnp.asarray([0.1, 0.2, 0.3]))
    assert checked(closed_forms.capillary_loss)(batched).shape == (3,)
