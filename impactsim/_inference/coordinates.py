"""A free parameter's coordinates: its bounds, the unconstrained z the solver moves in, and
a Gaussian prior on it.

Free parameters are fitted in unconstrained coordinates z: p = exp(z) for fields bounded
below by 0 (Vt, delta, eta, ...), p = hi sigmoid(z) for fields in (0, hi) (eps in (0, 1),
theta in (0, pi/2)), so every trial point is physical.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

from .._model.params import FIELD_RANGES

FIELDS = tuple(FIELD_RANGES)  # every float field of Params, in declaration order
Z_LIMIT = 30.0  # |z| bound: exp(+-30) and sigmoid(+-30) stay finite and in range


# Fit entries that are not Params fields: a trajectory's release height and a drop's first
# apex energy in a chain fit (positive: log map), and the release time (any sign: the
# identity map, marked by an upper bound of nan).
NUISANCE_UPPER = {"H0": math.inf, "t0": math.nan, "E0": math.inf}


def _upper(name: str) -> float:
    """Upper bound of an entry: inf (log map), finite (scaled logistic), nan (identity)."""
    if name in NUISANCE_UPPER:
        return NUISANCE_UPPER[name]
    hi = FIELD_RANGES[name][2]
    return math.inf if hi is None else float(hi)


def to_unconstrained(name: str, value: float) -> float:
    """z for the value of field `name`: ln p, or logit(p / hi) for fields in (0, hi)."""
    hi = _upper(name)
    if math.isnan(hi):
        if not math.isfinite(value):
            raise ValueError(f"cannot fit {name} from {value!r}: the start must be finite")
        return float(value)
    if not (value > 0 and value < hi) and not (hi == 1.0 and value == 1.0):
        raise ValueError(
            f"cannot fit {name} from {value!r}: a free parameter needs a start inside "
            f"(0, {hi:g}) (a field at 0, such as a dry Vt, cannot be freed from 0)"
        )
    if math.isinf(hi):
        return math.log(value)
    u = min(value / hi, 1 - 1e-12)
    return math.log(u / (1 - u))


def _natural(z, hi):
    """p(z) for entries with upper bounds `hi` (inf: exp; finite: hi sigmoid; nan: z)."""
    finite = jnp.isfinite(hi)
    clipped = jnp.clip(z, -Z_LIMIT, Z_LIMIT)  # keeps exp finite and sigmoid short of hi
    bounded = jnp.where(finite, hi, 1.0) * jax.nn.sigmoid(clipped)
    mapped = jnp.where(finite, bounded, jnp.exp(clipped))
    return jnp.where(jnp.isnan(hi), z, mapped)


def pick(entry, natural, base):
    """The natural value of free entry `entry` where it is >= 0, else `base` (fixed)."""
    return jnp.where(entry >= 0, natural[jnp.maximum(entry, 0)], base)


def field_values(natural, entry_of, base, driven) -> dict:
    """Every Params field at the entries' natural values: field f from entry `entry_of[f]`
    (-1: fixed at `base[f]`). A field outside `driven` (the fields some entry drives) is a
    constant, so its tangent is a symbolic zero and the simulator's Jacobian skips it."""
    return {
        name: pick(entry_of[f], natural, base[f]) if name in driven else base[f]
        for f, name in enumerate(FIELDS)
    }


def _natural_np(z: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """`_natural` on the host, clipped as the model clips (reported values are the model's)."""
    clipped = np.clip(z, -Z_LIMIT, Z_LIMIT)
    sig = 1.0 / (1.0 + np.exp(-clipped))
    finite = np.isfinite(hi)
    mapped = np.where(finite, np.where(finite, hi, 1.0) * sig, np.exp(clipped))
    return np.where(np.isnan(hi), z, mapped)


def _unconstrained_np(p: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """The inverse of `_natural` on the host (`to_unconstrained` for arrays of values,
    unchecked): ln p, logit(p / hi), or p itself where hi is nan."""
    finite = np.isfinite(hi)
    u = np.clip(p / np.where(finite, hi, 1.0), 1e-300, 1 - 1e-16)
    mapped = np.where(finite, np.log(u / (1 - u)), np.log(np.maximum(p, 1e-300)))
    return np.where(np.isnan(hi), p, mapped)


def _dnatural_np(z: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """dp/dz of `_natural`: zero past the clip, where the model does not move with z (so
    a parameter run into its clip carries no information, as the model's Jacobian says)."""
    clipped = np.clip(z, -Z_LIMIT, Z_LIMIT)
    sig = 1.0 / (1.0 + np.exp(-clipped))
    finite = np.isfinite(hi)
    mapped = np.where(finite, np.where(finite, hi, 1.0) * sig * (1 - sig), np.exp(clipped))
    mapped = np.where(np.abs(z) <= Z_LIMIT, mapped, 0.0)
    return np.where(np.isnan(hi), 1.0, mapped)


@dataclasses.dataclass(frozen=True)
class Prior:
    """A Gaussian prior on a parameter, from an independent measurement: `mean +- sd`."""

    mean: float
    sd: float

    def __post_init__(self):
        if not (math.isfinite(self.mean) and math.isfinite(self.sd) and self.sd > 0):
            raise ValueError(
                f"a prior needs a finite mean and sd > 0, got {self.mean!r} +- {self.sd!r}"
            )


def free_fields(free) -> tuple[str, ...]:
    """`free` (a field name or several) as a tuple, each a float field of `Params`."""
    free = (free,) if isinstance(free, str) else tuple(free)
    for name in free:
        if name not in FIELD_RANGES:
            raise ValueError(f"unknown parameter {name!r} in free; known: {list(FIELDS)}")
    return free


def priors_on(priors, names: tuple[str, ...]) -> dict[str, Prior]:
    """Gaussian priors by entry label, each on one of the free entries `names`."""
    by_name = {key: _as_prior(v) for key, v in (priors or {}).items()}
    unknown = set(by_name) - set(names)
    if unknown:
        raise ValueError(f"prior on {sorted(unknown)}, which are not free ({names})")
    return by_name


def _as_prior(value) -> Prior:
    if isinstance(value, Prior):
        return value
    try:
        mean, sd = value
    except (TypeError, ValueError):
        raise ValueError(f"a prior is (mean, sd), got {value!r}") from None
    return Prior(float(mean), float(sd))
