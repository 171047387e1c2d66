"""The damping constant alpha(eps) of the Hertz dashpot.

In units where the overlap at touch moves at unit speed, a dry impact obeys the scale-free
equation x'' = -x^(3/2) - alpha x^(1/4) x', x(0) = 0, x'(0) = 1 (x: overlap). Its restitution
eps(alpha) therefore does not depend on the impact speed. With the clamp (the contact can
only push) the impact ends when the total force x^(1/4) (x^(5/4) + alpha x') reaches zero;
without it, when the overlap closes. `alpha_from_eps` inverts eps(alpha) by Newton's method
and is differentiated by the implicit function theorem, not through the iterations.
eps(alpha) is computed by the impact's own contact phase (`phases.run_phase`).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

EPS_TOL = 1e-12  # Newton stops once |eps(alpha) - eps| falls below this
_MAX_NEWTON = 40


def alpha_closed_form(eps: Float[Array, "*batch"]) -> Float[Array, "*batch"]:
    """sqrt(5) |ln eps| / sqrt(ln^2 eps + pi^2): the unclamped inverse (LAMMPS, LIGGGHTS)."""
    log_eps = -jnp.log(eps)
    return jnp.sqrt(5.0) * log_eps / jnp.sqrt(log_eps**2 + jnp.pi**2)


def restitution_of_alpha(
    alpha: Float[Array, ""], clamp: bool = True, rtol: float = 1e-13
) -> Float[Array, ""]:
    """Restitution of the scale-free Hertz dashpot with damping constant `alpha`.

    The impact's own contact phase, in units where mass, stiffness and the speed at touch
    are 1 (the same fused integrator, clock and event location), so the program holds no
    general-purpose solver (and no host callback) beside the impact's.

    **Arguments:**

    - `alpha`: damping constant (>= 0, and below sqrt(5) without the clamp).
    - `clamp`: end the contact when the total force reaches zero (True) or when the
      overlap closes (False).
    - `rtol`: solver tolerance (the problem is O(1) in every variable).
    """
    # phases -> params -> restitution: imported here, where the contact phase is needed
    from .phases import CONTACT_CLAMPED, CONTACT_UNCLAMPED, Coefficients, run_phase
    from .results import RESULTS

    alpha = jnp.asarray(alpha, jnp.float64)
    one, zero = jnp.ones_like(alpha), jnp.zeros_like(alpha)
    unit = Coefficients(
        ms=one, weight=zero, k=one, c_damp=alpha, F0=zero, Rb=one, Vw=one, s_c=zero,
        eta=zero, Rs=one, delta=one, R=one, eta_air=zero, rho_air=zero, drag="stokes",
    )  # fmt: skip
    phase = CONTACT_CLAMPED if clamp else CONTACT_UNCLAMPED
    end = run_phase(
        phase, zero, -one, unit, one, one, zero, jnp.zeros((), bool),
        rtol=rtol, atol=rtol, max_steps=4096, t1=200.0, looped=True,
    )  # fmt: skip
    # Without the clamp an overdamped contact (alpha >= sqrt 5) never lets go: no event.
    let_go = (end.result == RESULTS.successful) & end.fired[0]
    return jnp.where(let_go, end.v, jnp.nan)


def _eps_and_slope(alpha, clamp):
    return jax.jvp(lambda a: restitution_of_alpha(a, clamp), (alpha,), (jnp.ones_like(alpha),))


def _newton_alpha(eps, clamp):
    # Start at the unclamped closed form: exact without the clamp, and a lower bound with
    # it (the clamp only raises restitution); eps(alpha) is convex and decreasing, so Newton
    # from the left moves monotonically onto the root without overshooting.
    alpha0 = alpha_closed_form(eps)

    def cond(carry):
        _, residual, it = carry
        return (jnp.abs(residual) > EPS_TOL) & (it < _MAX_NEWTON)

    def body(carry):
        alpha, _, it = carry
        value, slope = _eps_and_slope(alpha, clamp)
        residual = value - eps
        alpha_new = jnp.maximum(alpha - residual / slope, 0.0)
        return alpha_new, residual, it + 1

    alpha, residual, it = jax.lax.while_loop(cond, body, (alpha0, jnp.inf, 0))
    # eps = 1 is the undamped contact, exactly (the integrator's ~1e-14 energy error would
    # otherwise leave alpha at ~1e-14)
    return jnp.where(eps == 1.0, 0.0, alpha), residual


@jax.custom_jvp
def _alpha_clamped(eps):
    alpha, _ = _newton_alpha(eps, True)
    return alpha


@_alpha_clamped.defjvp
def _alpha_clamped_jvp(primals, tangents):
    (eps,), (eps_dot,) = primals, tangents
    alpha = _alpha_clamped(eps)
    _, slope = _eps_and_slope(alpha, True)
    # implicit function theorem on eps(alpha) = eps: d alpha = d eps / eps'(alpha)
    return alpha, eps_dot / slope


def alpha_from_eps(eps: Float[Array, "*batch"], clamp: bool = True) -> Float[Array, "*batch"]:
    """Damping constant alpha that gives dry restitution `eps`.

    With the clamp, eps(alpha) is inverted by Newton's method to |eps(alpha) - eps| < 1e-12;
    without it the closed form is exact. Differentiable in `eps` by the implicit function
    theorem; vectorised over `eps`.

    **Arguments:**

    - `eps`: target restitution coefficient(s), in (0, 1].
    - `clamp`: the contact law's clamp option (see `Params.clamp`).
    """
    eps = jnp.asarray(eps, jnp.float64)
    if not clamp:
        # Exact for the unclamped law (tests check it against the scale-free ODE, solved
        # here and by scipy). Newton on the ODE would also converge, but its implicit
        # derivative needs d eps / d alpha at the closing of the overlap, where the x^(1/4)
        # damping makes the forward sensitivity singular and only ~1e-4 accurate.
        return alpha_closed_form(eps)
    fn = _alpha_clamped
    for _ in range(eps.ndim):
        fn = jax.vmap(fn)
    return fn(eps)
