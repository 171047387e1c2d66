"""Closed forms of the loss channels: the integrator's test oracles.

Also the paper's own printed forms, so that users can see where they differ (docs/model.md,
sections 8 and 12).
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from jaxtyping import ArrayLike

from .._core.types import Batched
from . import forces
from .params import Params

# 1 + 1.05 S + 2.5 S^2 has no real root: its integral is an arctan with these constants.
_WILLETT_A, _WILLETT_B = 2.5, 1.05
_WILLETT_ROOT = jnp.sqrt(4 * _WILLETT_A - _WILLETT_B**2)  # sqrt(4ac - b^2), c = 1


# Gauss-Legendre quadrature for Willett's full fit, which has no closed integral, in
# S = S_c t^2: its force is smooth but not analytic at contact (F(S) - F(0) falls off like
# exp(f4 ln^2 S)), which held 64 nodes in S to 3e-10; in t^2, 32 nodes reach 1e-14 (the tests
# check it against adaptive quadrature). Weights on [0, 1], the Jacobian 2t included.
_LEGENDRE_X, _LEGENDRE_W = np.polynomial.legendre.leggauss(32)
_NODES = (0.5 * (_LEGENDRE_X + 1.0)) ** 2
_WEIGHTS = 0.5 * _LEGENDRE_W * (_LEGENDRE_X + 1.0)


def capillary_loss(params: Params) -> Batched:
    """Exact quasi-static capillary loss, the integral of the bridge force from 0 to s_c.

    Willett's closed form (`capillary="willett"`): with u = Rb sqrt(Vw), S = s / u and
    q = sqrt(4 * 2.5 - 1.05^2),
    dE_cap = F0 u (2 / q) [arctan((5 S_c + 1.05) / q) - arctan(1.05 / q)],
    i.e. 0.6705 F0 u [arctan(0.3520 + 1.6763 S_c) - arctan(0.3520)]. His full fit
    (`"willett-full"`) by 32-point Gauss-Legendre quadrature in sqrt(S). Zero when dry.
    """
    u = params.Rb * jnp.sqrt(params.Vw)
    S_c = params.s_c / jnp.where(u > 0, u, 1.0)
    if params.capillary == "willett-full":
        fit = [jnp.expand_dims(f, -1) for f in params.capillary_fit[1:]]
        inverse = 1.0 / forces.willett_fit_denominator(jnp.expand_dims(S_c, -1) * _NODES, *fit)
        return params.F0 * u * S_c * jnp.sum(_WEIGHTS * inverse, axis=-1)
    arc = jnp.arctan((2 * _WILLETT_A * S_c + _WILLETT_B) / _WILLETT_ROOT) - jnp.arctan(
        _WILLETT_B / _WILLETT_ROOT
    )
    return params.F0 * u * (2.0 / _WILLETT_ROOT) * arc


def capillary_loss_paper(params: Params) -> Batched:
    """The paper's printed form 0.67 F0 R sqrt(V) arctan(0.35 + 1.68 S_c) (R -> Rb, V -> Vw),
    for Willett's closed-form force.

    It drops the lower limit's arctan(0.352) ~ 0.34 and rounds the coefficients.
    """
    u = params.Rb * jnp.sqrt(params.Vw)
    S_c = params.s_c / jnp.where(u > 0, u, 1.0)
    return 0.67 * params.F0 * u * jnp.arctan(0.35 + 1.68 * S_c)


def capillary_loss_paper_rounded(params: Params) -> Batched:
    """The paper's final estimate dE_cap ~ F0 R sqrt(V), here F0 Rb sqrt(Vw)."""
    return params.F0 * params.Rb * jnp.sqrt(params.Vw)


def viscous_log(params: Params) -> Batched:
    """ln(1 + s_c / delta): the paper's ln(s_c / delta), regularised."""
    return jnp.log1p(params.s_c / params.delta)


def viscous_critical_speed(params: Params) -> Batched:
    """Withdrawal speed below which the viscous force alone captures: v0 ln(1 + s_c/delta)."""
    return params.v0_visc * viscous_log(params)


def viscous_withdrawal_speed(params: Params, v_start: ArrayLike) -> Batched:
    """Speed at rupture under lubrication alone: v_start - v0 ln(1 + s_c / delta).

    From ms dv/ds = -6 pi eta Rs^2 / (s + delta) (no gravity, air or capillary force).
    Negative values mean capture before s_c.
    """
    return v_start - viscous_critical_speed(params)


def viscous_loss(params: Params, v_start: ArrayLike) -> Batched:
    """Viscous loss of a withdrawal that reaches s_c: 1/2 ms (v_start^2 - v(s_c)^2)."""
    v_end = viscous_withdrawal_speed(params, v_start)
    return 0.5 * params.ms * (v_start**2 - v_end**2)


def stokes_number(params: Params, v: ArrayLike) -> Batched:
    """The Stokes number of an impact at speed v, St = ms v / (6 pi eta Rs^2) = v / v0
    (on a plate m v / (6 pi eta R^2) = rho v D / (9 eta), as Gondret et al. 2002 define it)."""
    return v / params.v0_visc


def critical_stokes(params: Params) -> Batched:
    """St_c of the wet restitution eps_wet = eps (1 - St_c / St) under lubrication alone.

    With no gravity, air or capillary force the approach through the film loses
    v0 ln(1 + h_film / delta) of speed, the contact keeps eps of the rest, and the viscous
    withdrawal to rupture loses v0 ln(1 + s_c / delta) (`viscous_withdrawal_speed`), so
    v_out = eps (v_in - v0 L_film) - v0 L_bridge exactly: the literature's form, with
    St_c = ln(1 + h_film / delta) + ln(1 + s_c / delta) / eps. Below St_c: no rebound.
    """
    return jnp.log1p(params.h_film / params.delta) + viscous_log(params) / params.eps


def viscous_loss_paper(params: Params, v: ArrayLike) -> Batched:
    """The paper's high-speed estimate (3 pi / 2) R^2 eta v ln(s_c / delta)."""
    return 1.5 * jnp.pi * params.R**2 * params.eta * v * jnp.log(params.s_c / params.delta)


def paper_v0(params: Params) -> Batched:
    """The paper's v0 = 9 eta / (8 rho R) (two-sphere prefactor over the full mass)."""
    return 9.0 * params.eta / (8.0 * params.rho * params.R)


def air_loss_flight(params: Params, E: ArrayLike) -> Batched:
    """First-order Stokes loss of a full up-and-down flight of apex energy E.

    dE_air ~ 4 pi R eta_air / g (2 E / m)^(3/2), the paper's eq. for Delta E_air.
    """
    return 4.0 * jnp.pi * params.R * params.eta_air / params.g * (2.0 * E / params.m) ** 1.5


def stokes_linear_speed(params: Params, v_start: ArrayLike, distance: ArrayLike) -> Batched:
    """Speed after travelling `distance` under Stokes drag alone: v - 6 pi eta_air R d / ms.

    Linear drag gives ms dv/ds = -6 pi eta_air R exactly (no gravity, no other force).
    """
    return v_start - 6.0 * jnp.pi * params.eta_air * params.R * distance / params.ms


def eps_cap(dE_cap: ArrayLike, E: ArrayLike) -> Batched:
    """Capillary restitution sqrt(1 - dE_cap / E); zero at and below E = dE_cap."""
    ratio = 1.0 - jnp.asarray(dE_cap) / E
    return jnp.sqrt(jnp.maximum(ratio, 0.0))


def eps_visc(E0: ArrayLike, E: ArrayLike) -> Batched:
    """Viscous restitution 1 - sqrt(E0 / E); zero at and below the sticking energy E0."""
    return jnp.maximum(1.0 - jnp.sqrt(jnp.asarray(E0) / E), 0.0)


def viscous_sticking_energy(params: Params) -> Batched:
    """E0 = 1/2 ms [v0 ln(1 + s_c / delta)]^2, the impact energy below which sticking occurs."""
    return 0.5 * params.ms * viscous_critical_speed(params) ** 2
