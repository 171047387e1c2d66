"""The event conditions of the phases: each maps (s, v, coefficients, floor) to a float
whose zero is the event (touch, rupture, a turn, a capture, the clamp's release)."""

from __future__ import annotations

from collections.abc import Callable

import jax.numpy as jnp

from .._core.types import Scalar
from . import forces
from .laws import Coefficients

# An event condition maps (s, v, coefficients, scales) to a float whose zero is the event.
EventCondition = Callable[[Scalar, Scalar, Coefficients, Scalar], Scalar]


def gap(s, v, c, floor):
    return s


def gap_to_rupture(s, v, c, floor):
    return s - c.s_c


def speed(s, v, c, floor):
    return v


def speed_above_floor(s, v, c, floor):
    return v - floor


def downward_speed_above_floor(s, v, c, floor):
    return -v - floor


# `at_rest`: its speed floor over the contact's speed (the touch speed, or the speed the pull
# gives, whichever is larger). The settling is exponential, so its end is as exact in time
# as the speed there is in relative terms, and the solver resolves that speed to rtol of
# the contact's largest: at 1e-6 the capture time was good to only 1e-4 of the settling
# time (t_end 1e-4 off scipy's in a random draw), at 1e-4 to 1e-6. What the grain has
# left at capture, ~1e-8 of the contact's kinetic energy, stays in E_out.
REST_FLOOR = 1e-4


def at_rest(s, v, c, floor):
    """Caught at rest in the overlap: slower than the floor, with an acceleration below
    the floor times the contact's natural frequency at its resting overlap (so within the
    floor of rest in speed and in force; either alone is not: the force passes zero at
    full speed where the clamp lets go, the speed at the turn of a rebound).

    `floor`: REST_FLOOR times the touch speed (the contact is handed this floor, not the
    capture speed of the other phases); the floor used is the larger of it and REST_FLOOR
    times the speed the pull gives (a strong pull speeds a slow grain far beyond its touch
    speed).

    Why: an overdamped contact (alpha > 2 sqrt(3/2), eps below about 0.12) that the bridge's
    pull or the weight holds settles into its resting overlap without the speed changing
    sign, so `speed` alone never fires. The force term keeps it from firing at the turn of
    a rebound (there the grain is slow, but the force is large); where it fires, the grain
    sits within (floor / omega) of its resting overlap. Never fires without a pull.
    """
    held, pull, inverse_force, rest_floor = rest_scales(c, floor)
    return jnp.where(held, slowness(s, v, c, pull, inverse_force, rest_floor), 1.0)


def rest_scales(c: Coefficients, floor):
    """`at_rest`'s constants in one contact: (held: is there a pull, the pull m g + F0,
    1 / (ms omega), the floor)."""
    pull = c.F0 + c.weight
    held = pull > 0
    # at rest k xi^(3/2) = pull: xi_rest = (pull / k)^(2/3), stiffness 3/2 k xi_rest^(1/2)
    xi_rest = (jnp.where(held, pull, 1.0) / c.k) ** (2.0 / 3.0)
    omega = jnp.sqrt(1.5 * c.k * jnp.sqrt(xi_rest) / c.ms)
    rest_floor = jnp.maximum(floor, REST_FLOOR * jnp.sqrt(pull * xi_rest / c.ms))
    return held, pull, 1.0 / (c.ms * omega), rest_floor


def slowness(s, v, c: Coefficients, pull, inverse_force, rest_floor):
    """The larger of the speed and the force over ms omega, less the floor (`at_rest`)."""
    # Hertz k xi^(3/2) and the dashpot c xi^(1/4) dxi/dt by square roots, not powers:
    # the machine evaluates this at every step
    xi = jnp.maximum(-s, 0.0)
    touching = xi > 0
    root = jnp.sqrt(jnp.where(touching, xi, 1.0))
    contact = jnp.where(touching, c.k * xi * root - c.c_damp * jnp.sqrt(root) * v, 0.0)
    force = contact - pull
    return jnp.maximum(jnp.abs(v), jnp.abs(force) * inverse_force) - rest_floor


def clamp_release(s, v, c, floor):
    # (F_el + F_d) / xi^(1/4) = k xi^(5/4) - c v, continued smoothly to xi < 0
    xi = -s
    return c.k * xi * forces.safe_power(jnp.abs(xi), 0.25) - c.c_damp * v
