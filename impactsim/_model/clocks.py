"""The units and the clocks of a phase: the scales its state is integrated in, and the
independent variables (other than time) that keep its solution smooth."""

from __future__ import annotations

import abc
from typing import ClassVar

import equinox as eqx
import jax.numpy as jnp

from .._core.types import Scalar


class Scales(eqx.Module):
    """Units of one phase: length L, speed V (time L / V, energy ms V^2).

    `accel` and `power` turn a force and a power into scaled rates (multiplications only:
    these run 13 times a step).
    """

    L: Scalar
    V: Scalar
    E: Scalar
    accel: Scalar
    power: Scalar

    @classmethod
    def of(cls, L, V, ms):
        E = ms * V**2
        time_unit = L / V
        return cls(L=L, V=V, E=E, accel=time_unit / (V * ms), power=time_unit / E)


class AbstractClock(eqx.Module):
    """The independent variable a phase is integrated in, and how it runs against time.

    `extra`: whether the clock carries one extra state component (so that the scaled
    field stays autonomous); `time(sigma, extra)` is the scaled time at clock value sigma,
    `rates(y, args)` the pair (dt / d sigma, d extra / d sigma).
    """

    extra: ClassVar[bool] = True

    @abc.abstractmethod
    def time(self, sigma, extra): ...

    @abc.abstractmethod
    def rates(self, y, args): ...


class TimeClock(AbstractClock):
    """Time itself: no extra component."""

    extra: ClassVar[bool] = False

    def time(self, sigma, extra):
        return sigma

    def rates(self, y, args):
        return 1.0, None


class QuarticClock(AbstractClock):
    """Integrate in sigma with t = sigma^4 / (c + sigma^3) (scaled time).

    Why: the contact damping grows like xi^(1/4) ~ t^(1/4) from touch, so the contact
    solution is a series in t^(1/4). In t it is singular (the controller starts with tiny
    steps and needs ~20 extra); in sigma it is smooth, since t ~ sigma^4 / c near touch.
    Later t ~ sigma, so the rest of the contact is not compressed into a short sigma range
    (t = sigma^4 took ~15% more steps, and more near eps = 1; of c = 0.1, 0.3 and 1, c = 1
    took the fewest on the benchmark batch).

    The extra state component is sigma itself.
    """

    c: float = eqx.field(static=True, default=1.0)

    def time(self, sigma, extra):
        return sigma**4 / (self.c + sigma**3)

    def rates(self, y, args):
        """(dt / d sigma, d extra / d sigma)."""
        cube = y[-1] ** 3
        return cube * (4 * self.c + cube) / (self.c + cube) ** 2, 1.0


class GapClock(AbstractClock):
    """Integrate in tau with dt / d tau = (s + delta) / L (a Sundman transformation).

    Why: lubrication, -6 pi eta Rs^2 v / (s + delta), has no scale but the distance to
    the plate, so in t the solution is self-similar in s + delta and the controller can
    only grow the step by a constant factor (~25 steps from s ~ delta to s_c). In tau one
    step covers a fixed fraction of s + delta. Unlike the gap itself as independent
    variable, this stays regular where the grain turns (v = 0).

    The extra state component is the scaled time t.
    """

    def time(self, tau, extra):
        return extra

    def rates(self, y, args):
        coef, scales = args[0], args[1]
        rate = jnp.maximum(y[0], 0.0) + coef.delta / scales.L
        return rate, rate
