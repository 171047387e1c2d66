"""impactsim: a differentiable JAX model of a wet impact, every joule booked to its channel."""

import jax

# float64 everywhere: contact lasts ~8 us inside ~0.1 s flights, overlaps are ~1 um in mm gaps.
jax.config.update("jax_enable_x64", True)

from . import closed_forms, forces  # noqa: E402
from .impact import ImpactResult, impact  # noqa: E402
from .params import Params  # noqa: E402
from .restitution import alpha_closed_form, alpha_from_eps, restitution_of_alpha  # noqa: E402

__all__ = [
    "ImpactResult",
    "Params",
    "closed_forms",
    "forces",
    "impact",
    "alpha_closed_form",
    "alpha_from_eps",
    "restitution_of_alpha",
]
