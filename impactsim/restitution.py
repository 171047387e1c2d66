"""The damping constant alpha(eps) of the Hertz dashpot.

In units where the overlap at touch moves at unit speed, a dry impact obeys the scale-free
equation x'' = -x^(3/2) - alpha x^(1/4) x', x(0) = 0, x'(0) = 1 (x: overlap). Its restitution
eps(alpha) therefore does not depend on the impact speed. With the clamp (the contact can
only push) the impact ends when the total force x^(1/4) (x^(5/4) + alpha x') reaches zero;
without it, when the overlap closes. eps(alpha) is computed by the impact's own contact phase
(`phases.run_phase`, `restitution_of_alpha`).

Without the clamp the inverse has a closed form. With it, `alpha_from_eps` evaluates a
Chebyshev table of the inverse, made once by Newton's method on the contact ODE
(`clamped_table`; the tests remake it and check the stored one against the ODE and scipy).
Why not Newton at run time: every program that takes eps as an input (an impact, a fit, a
sweep over eps) then holds a second integrator inside a Newton loop, and runs it per member:
a few milliseconds per alpha against microseconds per impact, and seconds of compilation.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

EPS_TOL = 1e-12  # Newton stops once |eps(alpha) - eps| falls below this
_MAX_NEWTON = 40

# The tabulated range of the dry restitution: below 1e-4 an impact keeps less than 1e-8 of
# its energy, and alpha ~ 1.12 / sqrt(eps) runs away.
EPS_MIN = 1e-4
_PIECES, _DEGREE = 3, 20
# alpha(eps) of the clamped law as q(t) = alpha sqrt(eps) / (1 - eps), t = ln eps: q is
# smooth and bounded on [ln EPS_MIN, 0] (alpha ~ 1.12 / sqrt(eps) for small eps, alpha ~
# 0.74 (1 - eps) near 1, exactly 0 at eps = 1). Chebyshev series of degree _DEGREE on
# _PIECES equal pieces of t, as `clamped_table()` makes them; the last coefficients are at
# the ODE's noise (~1e-13), i.e. the series has converged.
_CLAMPED_TABLE = (
    (
        1.1138223515348704,
        -0.004472846566494517,
        -0.0012777345958286212,
        -0.00023705199569025608,
        -3.0517433203619216e-05,
        -2.6805913351418363e-06,
        -1.2833346445669778e-07,
        3.788463235077543e-09,
        1.4028862024949779e-09,
        1.4002954705329427e-10,
        6.909768267428137e-12,
        4.571391659372948e-13,
        -3.9397727422333506e-13,
        -1.3815863117425835e-13,
        5.701340099103881e-13,
        -3.0022211839996625e-13,
        -4.2673867449110954e-13,
        2.5437217031242073e-13,
        2.1815318360533523e-13,
        -7.156677011591341e-14,
        -1.0823948262120912e-13,
    ),
    (
        1.0768870048239159,
        -0.0387451510446358,
        -0.008894157852828408,
        -0.001125542318654612,
        -5.775769496104758e-05,
        5.609390895678899e-06,
        1.3178524369916157e-06,
        9.17464192228742e-08,
        -3.127177623362715e-09,
        -1.2335663548874996e-09,
        -1.0451957767724407e-10,
        2.4084325901687387e-14,
        9.367240702609668e-13,
        1.0923049274333721e-13,
        1.2377624785177473e-15,
        -3.448431291060242e-14,
        6.032249315735691e-16,
        -2.896690884030594e-14,
        -1.4938968419158888e-14,
        -8.144383808816559e-15,
        -8.963283247474305e-15,
    ),
    (
        0.8878386163340254,
        -0.1587438273286475,
        -0.01822595822580656,
        0.0005798793329815486,
        0.00030818954788474175,
        9.857284629062475e-06,
        -3.9066347767542625e-06,
        -3.4943301209143836e-07,
        3.604981303218294e-08,
        6.735034217715912e-09,
        -1.368450596969269e-10,
        -9.92466740771069e-11,
        -3.111270140511014e-12,
        1.4347382358836705e-12,
        4.213582042060293e-13,
        1.6417011151101186e-13,
        2.3582507029241527e-13,
        1.0307619927691947e-13,
        1.493028911182126e-13,
        4.794755963262169e-14,
        5.068594933096391e-14,
    ),
)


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


def _alpha_tabulated(eps):
    """alpha(eps) of the clamped law from `_CLAMPED_TABLE` (Clenshaw's recurrence)."""
    table = jnp.asarray(_CLAMPED_TABLE)
    pieces, terms = table.shape
    log_min = np.log(EPS_MIN)
    width = -log_min / pieces
    u = (jnp.log(eps) - log_min) / width  # piece i covers u in [i, i + 1]
    i = jnp.clip(jnp.floor(u), 0, pieces - 1).astype(jnp.int32)
    x = 2.0 * (u - i) - 1.0
    coefs = table[i]
    b1, b2 = jnp.zeros_like(x), jnp.zeros_like(x)
    for k in range(terms - 1, 0, -1):
        b1, b2 = 2.0 * x * b1 - b2 + coefs[..., k], b1
    q = x * b1 - b2 + coefs[..., 0]
    return q * (1.0 - eps) / jnp.sqrt(eps)


def alpha_from_eps(eps: Float[Array, "*batch"], clamp: bool = True) -> Float[Array, "*batch"]:
    """Damping constant alpha that gives dry restitution `eps`, for `EPS_MIN <= eps <= 1`.

    With the clamp, from the tabulated inverse of eps(alpha) (`_CLAMPED_TABLE`: exact to
    |eps(alpha) - eps| ~ 1e-13, the contact ODE's own resolution); without it, the closed
    form, which is exact. Differentiable in `eps`; vectorised over `eps`. Outside the range
    it raises for concrete input and gives NaN under tracing (a `Params` flags that as
    `RESULTS.eps_out_of_range`).

    **Arguments:**

    - `eps`: target restitution coefficient(s), in [EPS_MIN, 1].
    - `clamp`: the contact law's clamp option (see `Params.clamp`).
    """
    given = eps
    eps = jnp.asarray(eps, jnp.float64)
    inside = (eps >= EPS_MIN) & (eps <= 1.0)
    if not isinstance(inside, jax.core.Tracer) and not bool(jnp.all(inside)):
        raise ValueError(f"eps must lie in [{EPS_MIN:g}, 1], got {given!r}")
    # Without the clamp the closed form is exact (tests check it against the scale-free
    # ODE, solved here and by scipy).
    alpha = _alpha_tabulated(eps) if clamp else alpha_closed_form(eps)
    return jnp.where(inside, alpha, jnp.nan)
