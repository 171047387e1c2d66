"""impactsim: a differentiable JAX model of a wet impact, every joule booked to its channel."""

import jax

# float64 everywhere: contact lasts ~8 us inside ~0.1 s flights, overlaps are ~1 um in mm gaps.
jax.config.update("jax_enable_x64", True)

from . import cache as _cache  # noqa: E402

_cache._at_import()  # the persistent compilation cache, unless the user configured one

from . import closed_forms, forces  # noqa: E402
from .compiler import compiler_options  # noqa: E402
from .drop import DropResult, drop, return_map  # noqa: E402
from .fitting import FitError, FitResult, Prior, fit_return_map  # noqa: E402
from .impact import ImpactResult, impact  # noqa: E402
from .params import Params  # noqa: E402
from .restitution import (  # noqa: E402
    EPS_MIN,
    alpha_closed_form,
    alpha_from_eps,
    restitution_of_alpha,
)
from .results import RESULTS, SimulationError, check_result  # noqa: E402
from .returnmap import ReturnMap  # noqa: E402
from .sensitivity import Sensitivity, sensitivity  # noqa: E402
from .sweeps import sweep  # noqa: E402  (xarray, zarr, dask: imported when a sweep runs)
from .tracking import apex_energies, fit_flights, from_bounce_times  # noqa: E402
from .trajectory import Trajectory, trajectory  # noqa: E402
from .trajectory_fit import fit_trajectory  # noqa: E402

__all__ = [
    "DropResult",
    "FitError",
    "FitResult",
    "Prior",
    "fit_return_map",
    "fit_trajectory",
    "ImpactResult",
    "RESULTS",
    "ReturnMap",
    "SimulationError",
    "check_result",
    "Sensitivity",
    "Trajectory",
    "apex_energies",
    "fit_flights",
    "from_bounce_times",
    "trajectory",
    "drop",
    "return_map",
    "sensitivity",
    "sweep",
    "Params",
    "closed_forms",
    "compiler_options",
    "forces",
    "impact",
    "EPS_MIN",
    "alpha_closed_form",
    "alpha_from_eps",
    "restitution_of_alpha",
]
