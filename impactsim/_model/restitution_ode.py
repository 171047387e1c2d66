"""eps(alpha) of the Hertz dashpot by the impact's own contact phase, and the Newton
inverse that makes `restitution`'s table of alpha(eps) (`clamped_table`).

Apart from `restitution`, which `params` needs before any phase exists: this module runs
the contact phase (`phases`), which itself needs `params`.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

from .._core.ranges import EPS_MIN
from .._core.results import RESULTS
from .._solver.event_integrators import FusedDopri8
from .laws import Coefficients
from .phases import CONTACT_CLAMPED, CONTACT_UNCLAMPED, run_phase
from .restitution import _DEGREE, _PIECES, alpha_closed_form

EPS_TOL = 1e-12  # Newton stops once |eps(alpha) - eps| falls below this
_MAX_NEWTON = 40


def restitution_of_alpha(
    alpha: Float[ArrayLike, ""], clamp: bool = True, rtol: float = 1e-13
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
    alpha = jnp.asarray(alpha, jnp.float64)
    one, zero = jnp.ones_like(alpha), jnp.zeros_like(alpha)
    unit = Coefficients(
        ms=one, weight=zero, k=one, c_damp=alpha, F0=zero, Rb=one, Vw=one, s_c=zero,
        eta=zero, Rs=one, delta=one, R=one, eta_air=zero, rho_air=zero,
        fit=(zero, zero, zero), drag="stokes",
    )  # fmt: skip
    phase = CONTACT_CLAMPED if clamp else CONTACT_UNCLAMPED
    end = run_phase(
        phase, zero, -one, unit, one, one, zero, jnp.zeros((), bool),
        rtol=rtol, atol=rtol, max_steps=4096, t1=200.0, integrator=FusedDopri8(looped=True),
    )  # fmt: skip
    # Without the clamp an overdamped contact (alpha >= sqrt 5) never lets go: no event.
    let_go = (end.result == RESULTS.successful) & end.fired[0]
    return jnp.where(let_go, end.v, jnp.nan)


def _eps_and_slope(alpha, clamp):
    return jax.jvp(lambda a: restitution_of_alpha(a, clamp), (alpha,), (jnp.ones_like(alpha),))


def _newton_alpha(eps, clamp, tol=EPS_TOL):
    # Start at the unclamped closed form: exact without the clamp, and a lower bound with
    # it (the clamp only raises restitution); eps(alpha) is convex and decreasing, so Newton
    # from the left moves monotonically onto the root without overshooting.
    alpha0 = alpha_closed_form(eps)

    def cond(carry):
        _, residual, it = carry
        return (jnp.abs(residual) > tol) & (it < _MAX_NEWTON)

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


def clamped_table(pieces: int = _PIECES, degree: int = _DEGREE) -> np.ndarray:
    """The Chebyshev coefficients of the clamped law's q(t) (see `_CLAMPED_TABLE`), made by
    Newton's method on the contact ODE at the Chebyshev nodes of each piece, to
    |eps(alpha) - eps| < 1e-15. Shape (pieces, degree + 1)."""
    edges = np.linspace(np.log(EPS_MIN), 0.0, pieces + 1)
    nodes = np.cos(np.pi * (np.arange(degree + 1) + 0.5) / (degree + 1))
    solve = jax.jit(jax.vmap(lambda e: _newton_alpha(e, True, tol=1e-15)[0]))
    rows = []
    for lo, hi in zip(edges[:-1], edges[1:]):
        eps = np.exp(0.5 * (lo + hi) + 0.5 * (hi - lo) * nodes)
        alpha = np.asarray(solve(jnp.asarray(eps)))
        rows.append(
            np.polynomial.chebyshev.chebfit(nodes, alpha * np.sqrt(eps) / (1 - eps), degree)
        )
    return np.array(rows)
