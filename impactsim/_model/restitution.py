"""The damping constant alpha(eps) of the Hertz dashpot.

In units where the overlap at touch moves at unit speed, a dry impact obeys the scale-free
equation x'' = -x^(3/2) - alpha x^(1/4) x', x(0) = 0, x'(0) = 1 (x: overlap). Its restitution
eps(alpha) therefore does not depend on the impact speed. With the clamp (the contact can
only push) the impact ends when the total force x^(1/4) (x^(5/4) + alpha x') reaches zero;
without it, when the overlap closes. eps(alpha) is computed by the impact's own contact phase
(`restitution_ode.restitution_of_alpha`).

Without the clamp the inverse has a closed form. With it, `alpha_from_eps` evaluates a
Chebyshev table of the inverse, made once by Newton's method on the contact ODE
(`restitution_ode.clamped_table`; the tests remake it and check the stored one against the
ODE and scipy).
Why not Newton at run time: every program that takes eps as an input (an impact, a fit, a
sweep over eps) then holds a second integrator inside a Newton loop, and runs it per member:
a few milliseconds per alpha against microseconds per impact, and seconds of compilation.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

from .._core.ranges import EPS_MIN

# The tabulated range of the dry restitution is [EPS_MIN, 1] (`ranges`)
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


def alpha_closed_form(eps: Float[ArrayLike, "*batch"]) -> Float[Array, "*batch"]:
    """sqrt(5) |ln eps| / sqrt(ln^2 eps + pi^2): the unclamped inverse (LAMMPS, LIGGGHTS)."""
    log_eps = -jnp.log(eps)
    return jnp.sqrt(5.0) * log_eps / jnp.sqrt(log_eps**2 + jnp.pi**2)


def restitution_clamped(alpha: Float[ArrayLike, "*batch"]) -> Float[Array, "*batch"]:
    """The restitution of the clamped contact x'' = -x^(3/2) - alpha x^(1/4) x', exactly.

    In the time tau with dtau = x^(1/4) dt, z = x^(5/4) obeys the linear oscillator
    z'' + alpha z' + 5/4 z = 0, and the velocity is 4/5 z'. The clamped force
    z^(1/5) (z + 4/5 alpha z') vanishes where tan(w tau) = -1.6 a w / (1 - 1.6 a^2)
    (a = alpha / 2, w = sqrt(5/4 - a^2)), and there |z'| has fallen by exactly exp(-a tau):
    eps = exp(-a tau), tau = (pi - atan2(1.6 a w, 1 - 1.6 a^2)) / w for alpha < sqrt(5);
    above it (q = sqrt(a^2 - 5/4)) tau = ln(1.6 a^2 - 1 + 1.6 a q) / q. The grain then
    coasts, force-free, out of the overlap. A test oracle for the tabulated `alpha(eps)`,
    which the model inverts numerically (`restitution_of_alpha`).
    """
    a = 0.5 * jnp.asarray(alpha, jnp.float64)
    disc = 1.25 - a**2
    under = disc > 0
    w = jnp.sqrt(jnp.where(under, disc, 1.0))
    q = jnp.sqrt(jnp.where(under, 1.0, -disc))
    tau_under = (jnp.pi - jnp.arctan2(1.6 * a * w, 1.0 - 1.6 * a**2)) / w
    over = jnp.where(under, 2.0, a)  # a safe a above the critical damping
    # atanh(1.6 a q / (1.6 a^2 - 1)) = ln(1.6 a^2 - 1 + 1.6 a q), as (1.6 a^2 - 1)^2 -
    # (1.6 a q)^2 = 1: no cancellation at strong damping
    tau_over = jnp.log(1.6 * over**2 - 1.0 + 1.6 * over * q) / q
    critical = 1.6 * a / (1.6 * a**2 - 1.0)  # both forms' limit at alpha = sqrt(5)
    tau = jnp.where(jnp.abs(disc) < 1e-12, critical, jnp.where(under, tau_under, tau_over))
    return jnp.exp(-a * tau)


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


def alpha_from_eps(eps: Float[ArrayLike, "*batch"], clamp: bool = True) -> Float[Array, "*batch"]:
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
