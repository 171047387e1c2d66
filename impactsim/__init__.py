"""impactsim: a differentiable JAX model of a wet impact, every joule booked to its channel.

The package's layout follows its architecture, each family a private folder whose public
names are re-exported here (arrows point one way, from each line to those above it):

- `_core`: the parameters' allowed ranges and the error codes (`RESULTS`);
- `_compile`: XLA's options, the persistent cache, exported programs;
- `_solver`: the fused Dopri8 step with exact events, the stiff integrator, derivatives;
- `_model`: parameters, force laws, restitution, phases, the phase machine, `impact`;
- `_experiment`: flights, drops and return maps, trajectories, tracking of records;
- `_inference`: fits of return maps, trajectories and apex chains, experiment design, fit
  files, sensitivities;
- `_sweep`: sweeps over parameter grids, on every device, to xarray, Zarr and Dask;
- `plots`, `report`, `cli`: figures, tables and the command line.
"""

import importlib.metadata

import jax

# float64 everywhere: contact lasts ~8 us inside ~0.1 s flights, overlaps are ~1 um in mm gaps.
jax.config.update("jax_enable_x64", True)

from ._compile import cache as _cache  # noqa: E402

_cache._at_import()  # the persistent compilation cache, unless the user configured one

from ._compile.compiler import compiler_options as compiler_options  # noqa: E402
from ._core.files import DataFileError as DataFileError  # noqa: E402
from ._core.ranges import EPS_MIN as EPS_MIN  # noqa: E402
from ._core.results import RESULTS as RESULTS  # noqa: E402
from ._core.results import SimulationError as SimulationError  # noqa: E402
from ._core.results import check_result as check_result  # noqa: E402
from ._experiment.acoustic import from_bounce_times as from_bounce_times  # noqa: E402
from ._experiment.drop import DropResult as DropResult  # noqa: E402
from ._experiment.drop import drop as drop  # noqa: E402
from ._experiment.drop import return_map as return_map  # noqa: E402
from ._experiment.returnmap import ReturnMap as ReturnMap  # noqa: E402
from ._experiment.tracking import apex_energies as apex_energies  # noqa: E402
from ._experiment.tracking import fit_flights as fit_flights  # noqa: E402
from ._experiment.trajectory import Trajectory as Trajectory  # noqa: E402
from ._experiment.trajectory import trajectory as trajectory  # noqa: E402
from ._inference.chain_fit import ApexSequence as ApexSequence  # noqa: E402
from ._inference.chain_fit import fit_apex_chain as fit_apex_chain  # noqa: E402
from ._inference.coordinates import Prior as Prior  # noqa: E402
from ._inference.design import DesignResult as DesignResult  # noqa: E402
from ._inference.design import Experiment as Experiment  # noqa: E402
from ._inference.design import camera_apex_error as camera_apex_error  # noqa: E402
from ._inference.design import design as design  # noqa: E402
from ._inference.fit_result import FitError as FitError  # noqa: E402
from ._inference.fit_result import FitResult as FitResult  # noqa: E402
from ._inference.fitting import fit_return_map as fit_return_map  # noqa: E402
from ._inference.posterior import sample_posterior as sample_posterior  # noqa: E402
from ._inference.posterior_result import Posterior as Posterior  # noqa: E402
from ._inference.sensitivity import Sensitivity as Sensitivity  # noqa: E402
from ._inference.sensitivity import sensitivity as sensitivity  # noqa: E402
from ._inference.stokes_fit import WetRestitutionFit as WetRestitutionFit  # noqa: E402
from ._inference.stokes_fit import fit_wet_restitution as fit_wet_restitution  # noqa: E402
from ._inference.trajectory_fit import fit_trajectory as fit_trajectory  # noqa: E402
from ._model import closed_forms as closed_forms  # noqa: E402
from ._model import forces as forces  # noqa: E402
from ._model.impact import ImpactResult as ImpactResult  # noqa: E402
from ._model.impact import impact as impact  # noqa: E402
from ._model.params import Params as Params  # noqa: E402
from ._model.presets import DEM_PRESETS as DEM_PRESETS  # noqa: E402
from ._model.presets import dem_preset as dem_preset  # noqa: E402
from ._model.restitution import alpha_closed_form as alpha_closed_form  # noqa: E402
from ._model.restitution import alpha_from_eps as alpha_from_eps  # noqa: E402
from ._model.restitution import restitution_clamped as restitution_clamped  # noqa: E402
from ._model.restitution_ode import restitution_of_alpha as restitution_of_alpha  # noqa: E402
from ._solver.options import SolverOptions as SolverOptions  # noqa: E402
from ._sweep.sweeps import sweep as sweep  # noqa: E402  (xarray, zarr, dask: when a sweep runs)

try:
    __version__ = importlib.metadata.version("impactsim")
except importlib.metadata.PackageNotFoundError:  # a source tree on sys.path, not installed
    __version__ = "0+unknown"

__all__ = [
    "DataFileError",
    "DropResult",
    "FitError",
    "FitResult",
    "Prior",
    "fit_return_map",
    "fit_trajectory",
    "fit_apex_chain",
    "sample_posterior",
    "Posterior",
    "ApexSequence",
    "design",
    "Experiment",
    "DesignResult",
    "camera_apex_error",
    "fit_wet_restitution",
    "WetRestitutionFit",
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
    "DEM_PRESETS",
    "dem_preset",
    "SolverOptions",
    "closed_forms",
    "compiler_options",
    "forces",
    "impact",
    "EPS_MIN",
    "alpha_closed_form",
    "alpha_from_eps",
    "restitution_clamped",
    "restitution_of_alpha",
]
