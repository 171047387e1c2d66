"""The force laws of the phases, and the coefficients of one impact that they read.

A force law maps (s, v, coefficients) to the total force on the gap and the power
dissipated per loss channel (dry, cap, visc, air); `phases` gives each phase its law.
"""

from __future__ import annotations

from collections.abc import Callable

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Float

from .._core.types import Scalar
from . import forces
from .params import Params


class Coefficients(eqx.Module):
    """Everything the force laws of one impact need, computed once per impact."""

    ms: Scalar
    weight: Scalar  # m g acting on the gap (0 for two spheres)
    k: Scalar
    c_damp: Scalar  # alpha sqrt(ms k)
    F0: Scalar  # bridge force at contact (0 when dry)
    Rb: Scalar
    Vw: Scalar
    s_c: Scalar
    eta: Scalar
    Rs: Scalar
    delta: Scalar
    R: Scalar
    eta_air: Scalar
    rho_air: Scalar
    fit: tuple[Scalar, Scalar, Scalar]  # Willett's full fit (f2, f3, f4); unread otherwise
    drag: str = eqx.field(static=True)
    capillary: str = eqx.field(static=True, default="willett")

    @classmethod
    def from_params(cls, params: Params) -> Coefficients:
        bridge = params.Vt > 0
        return cls(
            ms=params.ms,
            weight=params.weight,
            k=params.k,
            c_damp=params.alpha * jnp.sqrt(params.ms * params.k),
            F0=jnp.where(bridge, params.F0, 0.0),
            Rb=params.Rb,
            Vw=jnp.where(bridge, params.Vw, 1.0),  # dummy volume keeps S finite when dry
            s_c=params.s_c,
            eta=params.eta,
            Rs=params.Rs,
            delta=params.delta,
            R=params.R,
            eta_air=params.eta_air_eff,
            rho_air=params.rho_air,
            fit=_fit_of(params),
            drag=params.drag,
            capillary=params.capillary,
        )

    @classmethod
    def for_flight(cls, params: Params) -> Coefficients:
        """Gravity and air only (a free flight): the contact and liquid terms are zero."""
        zero = jnp.zeros_like(params.R)
        return cls(
            ms=params.ms,
            weight=params.weight,
            k=zero,
            c_damp=zero,
            F0=zero,
            Rb=params.Rb,
            Vw=zero + 1.0,
            s_c=zero,
            eta=zero,
            Rs=params.Rs,
            delta=zero + 1.0,
            R=params.R,
            eta_air=params.eta_air_eff,
            rho_air=params.rho_air,
            fit=(zero, zero, zero),
            drag=params.drag,
        )

    def bridge_denominator(self, S):
        """F0 / F_cap at Willett's S = (s / Rb) / sqrt(Vw) >= 0, for the `capillary` law."""
        if self.capillary == "willett-full":
            return forces.willett_fit_denominator(S, *self.fit)
        return forces.willett_polynomial(S)

    def air(self, v):
        return forces.air_drag(v, self.eta_air, self.R, self.rho_air, self.drag)

    def lubrication(self, s, v):
        return forces.lubrication_force(s, v, self.eta, self.Rs, self.delta)


def _fit_of(params: Params):
    if params.capillary != "willett-full":
        zero = jnp.zeros_like(params.R)
        return (zero, zero, zero)
    return params.capillary_fit[1:]


# A force law maps (s, v, coefficients) to (total force, dissipated power per channel).
ForceLaw = Callable[[Scalar, Scalar, Coefficients], tuple[Scalar, Float[Array, "4"]]]


def approach_law(s, v, c: Coefficients):
    """No bridge yet: lubrication in the film, gravity, air."""
    f_visc, f_air = c.lubrication(s, v), c.air(v)
    power = jnp.stack([0.0 * v, 0.0 * v, -f_visc * v, -f_air * v])
    return f_visc + f_air - c.weight, power


def creep_law(s, v, c: Coefficients):
    """`approach_law` continued smoothly a little past touch (to s = -delta / 2).

    For the stiff integrator, whose steps are long: the step that crosses touch samples
    the field beyond it, and the kink of `lubrication` at s = 0 would spoil that step (an
    extrapolation assumes a smooth field). Identical for s >= 0.
    """
    film = jnp.maximum(s + c.delta, 0.5 * c.delta)
    f_visc, f_air = -6.0 * jnp.pi * c.eta * c.Rs**2 * v / film, c.air(v)
    power = jnp.stack([0.0 * v, 0.0 * v, -f_visc * v, -f_air * v])
    return f_visc + f_air - c.weight, power


def contact_law(s, v, c: Coefficients):
    """Solid contact: Hertz + dashpot, the bridge's constant pull -F0, gravity, air."""
    xi = jnp.maximum(-s, 0.0)
    f_el = forces.hertz_force(xi, c.k)
    f_damp = forces.contact_damping_force(xi, -v, c.c_damp)
    f_cap, f_air = -c.F0, c.air(v)
    power = jnp.stack([-f_damp * v, -f_cap * v, 0.0 * v, -f_air * v])
    return f_el + f_damp + f_cap + f_air - c.weight, power


def coast_law(s, v, c: Coefficients):
    """After the clamp released: still in overlap, no contact force, the bridge pulls -F0."""
    f_cap, f_air = -c.F0, c.air(v)
    power = jnp.stack([0.0 * v, -f_cap * v, 0.0 * v, -f_air * v])
    return f_cap + f_air - c.weight, power


def withdrawal_law(s, v, c: Coefficients):
    """Bridge stretched over the gap: Willett's capillary force, lubrication, gravity, air."""
    f_cap = -c.F0 / c.bridge_denominator(jnp.maximum(s, 0.0) / (c.Rb * jnp.sqrt(c.Vw)))
    f_visc, f_air = c.lubrication(s, v), c.air(v)
    power = jnp.stack([0.0 * v, -f_cap * v, -f_visc * v, -f_air * v])
    return f_cap + f_visc + f_air - c.weight, power


def flight_law(s, v, c: Coefficients):
    """Free flight between impacts: gravity and air (the bridge has ruptured)."""
    f_air = c.air(v)
    return f_air - c.weight, jnp.stack([0.0 * v, 0.0 * v, 0.0 * v, -f_air * v])
