"""Force laws, one per channel, as small pure functions.

Sign convention: a positive force pushes the sphere away from the plate; `s` is the gap
(s < 0: overlap xi = -s) and `v = ds/dt`. The dissipated power of a force F is -F v.
Each law is smooth where its phase uses it; the phase integrator evaluates it slightly past
the event that ends the phase, so arguments are guarded (`max(s, 0)`, `safe_power`) and the
guards also keep gradients finite at the boundary.
"""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import ArrayLike

from .._core.types import Batched


def _power(x, p: float):
    # sqrt is several times cheaper than a general float64 pow, and these are hot
    if p == 0.25:
        return jnp.sqrt(jnp.sqrt(x))
    if p == 0.5:
        return jnp.sqrt(x)
    if p == 1.5:
        return x * jnp.sqrt(x)
    if p == 2.5:
        return x * x * jnp.sqrt(x)
    return x**p


def safe_power(x: ArrayLike, p: float) -> Batched:
    """x**p for x >= 0, 0 at x = 0, with a finite (zero) gradient at 0."""
    positive = x > 0
    x_safe = jnp.where(positive, x, 1.0)
    return jnp.where(positive, _power(x_safe, p), 0.0)


def hertz_force(xi: ArrayLike, k: ArrayLike) -> Batched:
    """Elastic Hertz force k xi^(3/2) at overlap xi >= 0."""
    return k * safe_power(xi, 1.5)


def hertz_energy(xi: ArrayLike, k: ArrayLike) -> Batched:
    """Elastic energy stored at overlap xi, 2/5 k xi^(5/2)."""
    return 0.4 * k * safe_power(xi, 2.5)


def contact_damping_force(xi: ArrayLike, xi_dot: ArrayLike, c_damp: ArrayLike) -> Batched:
    """Dashpot force c xi^(1/4) dxi/dt, c = alpha sqrt(ms k) (Tsuji's law)."""
    return c_damp * safe_power(xi, 0.25) * xi_dot


def willett_polynomial(S: ArrayLike) -> Batched:
    """F0 / F of Willett's closed form (his eq. 12) at S = (s / Rb) / sqrt(Vw) >= 0:
    1 + 1.05 S + 2.5 S^2."""
    return 1.0 + S * (1.05 + 2.5 * S)


def willett_denominator(s: ArrayLike, Rb: ArrayLike, Vw: ArrayLike) -> Batched:
    """`willett_polynomial` at the gap max(s, 0)."""
    return willett_polynomial(jnp.maximum(s, 0.0) / (Rb * jnp.sqrt(Vw)))


def capillary_force(s: ArrayLike, F0: ArrayLike, Rb: ArrayLike, Vw: ArrayLike) -> Batched:
    """Willett's quasi-static bridge force -F0 / (1 + 1.05 S + 2.5 S^2); -F0 in contact."""
    return -F0 / willett_denominator(s, Rb, Vw)


# Willett et al. (2000), appendix eq. A1: ln F* = f1 - f2 exp(f3 ln S+ + f4 ln^2 S+), with
# F* = F / (2 pi Rb gamma), S+ = (s/2) sqrt(Rb / V) and each f_i a polynomial in x = ln V*
# whose coefficients are quadratics in theta [rad]: rows are powers of x, columns of theta.
WILLETT_FIT = (
    ((-0.44507, 0.050832, -1.1466), (-0.1119, -0.000411, -0.1490),
     (-0.012101, -0.0036456, -0.01255), (-0.0005, -0.0003505, -0.00029076)),
    ((1.9222, -0.57473, -1.2918), (-0.0668, -0.1201, -0.22574),
     (-0.0013375, -0.0068988, -0.01137)),
    ((1.268, -0.01396, -0.23566), (0.198, 0.092, -0.06418),
     (0.02232, 0.02238, -0.009853), (0.0008585, 0.001318, -0.00053)),
    ((-0.010703, 0.073776, -0.34742), (0.03345, 0.04543, -0.09056),
     (0.0018574, 0.004456, -0.006257)),
)  # fmt: skip


def willett_fit_coefficients(Vw: ArrayLike, theta: ArrayLike, xp=jnp) -> tuple:
    """Willett's full-fit coefficients (f1, f2, f3, f4) at volume Vw = V / Rb^3 and contact
    angle theta [rad]; a dry contact (Vw = 0) gets those of Vw = 1, which nothing reads."""
    x = xp.log(xp.where(Vw > 0, Vw, 1.0))
    out = []
    for rows in WILLETT_FIT:
        total = 0.0
        for power, (c0, c1, c2) in enumerate(rows):
            total = total + (c0 + theta * (c1 + theta * c2)) * x**power
        out.append(total)
    return tuple(out)


def willett_fit_denominator(S: ArrayLike, f2: ArrayLike, f3: ArrayLike, f4: ArrayLike):
    """F(0) / F(S) of Willett's full fit at S = (s / Rb) / sqrt(Vw) >= 0 (S+ = S / 2):
    exp(f2 exp(f3 ln S+ + f4 ln^2 S+)), 1 at contact (where f4 < 0: `Params` checks)."""
    apart = S > 0
    log_s = jnp.log(jnp.where(apart, 0.5 * S, 1.0))
    return jnp.where(apart, jnp.exp(f2 * jnp.exp(log_s * (f3 + f4 * log_s))), 1.0)


def capillary_force_full(s: ArrayLike, Rb: ArrayLike, gamma: ArrayLike, Vw, theta) -> Batched:
    """Willett's full numerical fit of the bridge force (appendix eq. A1), at gap max(s, 0):
    -2 pi Rb gamma exp(f1 - f2 exp(f3 ln S+ + f4 ln^2 S+)); in contact its limit at s = 0+."""
    f1, f2, f3, f4 = willett_fit_coefficients(Vw, theta)
    S = jnp.maximum(s, 0.0) / (Rb * jnp.sqrt(Vw))
    contact = 2.0 * jnp.pi * Rb * gamma * jnp.exp(f1)
    return -contact / willett_fit_denominator(S, f2, f3, f4)


def rupture_distance(Rb: ArrayLike, Vw: ArrayLike, theta: ArrayLike, law: str = "willett"):
    """The bridge's rupture gap: Willett et al.'s (2000) Rb (1 + theta/2) (Vw^(1/3) +
    0.1 Vw^(2/3)), or Lian et al.'s (1993) (1 + theta/2) V^(1/3) = Rb (1 + theta/2) Vw^(1/3)."""
    cbrt = jnp.cbrt(Vw)
    if law == "lian":
        return Rb * (1.0 + theta / 2) * cbrt
    return Rb * (1.0 + theta / 2) * (cbrt + 0.1 * cbrt**2)


def lubrication_force(
    s: ArrayLike, v: ArrayLike, eta: ArrayLike, Rs: ArrayLike, delta: ArrayLike
) -> Batched:
    """Reynolds lubrication -6 pi eta Rs^2 v / (s + delta), evaluated at max(s, 0)."""
    return -6.0 * jnp.pi * eta * Rs**2 * v / (jnp.maximum(s, 0.0) + delta)


def stokes_drag(v: ArrayLike, eta_air: ArrayLike, R: ArrayLike) -> Batched:
    """Stokes drag -6 pi eta_air R v."""
    return -6.0 * jnp.pi * eta_air * R * v


def schiller_naumann_factor(
    v: ArrayLike, eta_air: ArrayLike, R: ArrayLike, rho_air: ArrayLike
) -> Batched:
    """Drag correction 1 + 0.15 Re^0.687, Re = rho_air |v| 2R / eta_air (1 without air)."""
    has_air = eta_air > 0
    Re = rho_air * jnp.abs(v) * 2.0 * R / jnp.where(has_air, eta_air, 1.0)
    return jnp.where(has_air, 1.0 + 0.15 * safe_power(Re, 0.687), 1.0)


def morrison_factor(v: ArrayLike, eta_air: ArrayLike, R: ArrayLike, rho_air: ArrayLike) -> Batched:
    """Drag over Stokes drag, C_D Re / 24, with Morrison's (2013) fit of the standard drag
    curve of a sphere, valid for Re < 10^6 (the drag crisis near 3e5 included):

    C_D = 24/Re + 2.6 (Re/5) / (1 + (Re/5)^1.52)
          + 0.411 (Re/263000)^-7.94 / (1 + (Re/263000)^-8) + 0.25 (Re/10^6) / (1 + Re/10^6).

    The third term is written as x^0.06 / (1 + x^8), x = Re/263000, which is the same and
    finite at Re = 0 (1 without air)."""
    has_air = eta_air > 0
    Re = rho_air * jnp.abs(v) * 2.0 * R / jnp.where(has_air, eta_air, 1.0)
    fifth, crisis, high = Re / 5.0, Re / 263_000.0, Re / 1e6
    wake = 2.6 * fifth / (1.0 + safe_power(fifth, 1.52))
    drop = 0.411 * safe_power(crisis, 0.06) / (1.0 + crisis**8)
    rise = 0.25 * high / (1.0 + high)
    return jnp.where(has_air, 1.0 + Re / 24.0 * (wake + drop + rise), 1.0)


def drag_factor(
    v: ArrayLike, eta_air: ArrayLike, R: ArrayLike, rho_air: ArrayLike, law: str = "stokes"
) -> Batched:
    """The drag law `law` over Stokes drag at speed `v`: 1, Schiller-Naumann's or Morrison's."""
    if law == "stokes":
        return jnp.ones_like(jnp.asarray(v, jnp.float64))
    if law == "schiller-naumann":
        return schiller_naumann_factor(v, eta_air, R, rho_air)
    if law == "morrison":
        return morrison_factor(v, eta_air, R, rho_air)
    raise ValueError(f"unknown drag law {law!r}")


def air_drag(
    v: ArrayLike,
    eta_air: ArrayLike,
    R: ArrayLike,
    rho_air: ArrayLike,
    law: str = "stokes",
) -> Batched:
    """Air drag on the sphere: Stokes drag times the factor of `law` (`drag_factor`)."""
    force = stokes_drag(v, eta_air, R)
    if law == "stokes":
        return force
    return force * drag_factor(v, eta_air, R, rho_air, law)
