"""Which experiment to run: the standard errors a planned experiment would give, before it is run.

For a planned experiment (the bead and liquid assumed, drop heights, bounces recorded, the
camera's frame rate and tracking noise, or the apex energies' errors directly), `design`
predicts the standard errors and correlations of the fitted parameters from the Fisher
information of the chain fit (`fit_apex_chain`) at the assumed truth: its exact Jacobian
J (forward mode through the simulator) at the experiment's own noise-free apex sequences
gives the covariance (J^T J)^-1, as the fit would report it at its optimum. It
needs no solve: one Jacobian of the chain's residuals per experiment.

This is the curvature at the truth (the Cramer-Rao bound of an unbiased estimate), valid where
the fit is near linear over its errors; where a parameter is not identified it says so (a
relative error beyond 50 %, or an undefined one), and a profile of a real fit says how open.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import equinox as eqx
import numpy as np

from .._experiment.drop import drop
from .._model.params import Params
from .chain_fit import ApexSequence, chain_problem
from .coordinates import _upper
from .fit_result import POOR_RELATIVE_ERROR, covariances
from .fitting import DEFAULT_FREE

CUT_SIGMAS = 3.0  # frames within s_c + 3 noise sigma of the plate are not fitted (tracking)


def camera_apex_error(params: Params, apex: float, fps: float, noise: float, release=False):
    """The standard error [J] of an apex energy read from a tracked flight.

    A flight of apex `apex` [m] is fitted where it is above the cut s_c + 3 `noise` (as
    `apex_energies` does): N = fps T frames, T = 2 sqrt(2 (apex - cut) / g). With g known,
    a parabola's apex height and time from N frames symmetric about the apex: the columns 1
    and g (t - t_a) are orthogonal, the height's variance noise^2 / N, so sigma_E =
    m g noise / sqrt(N). The release (`release=True`) is seen falling only, N / 2 frames on
    one side of t_a, where the two columns correlate: the variance is 4 noise^2 / (N / 2).
    Drag is left out. Returns inf for a flight with fewer than 3 frames above the cut.
    """
    cut = float(params.s_c) + CUT_SIGMAS * noise
    if apex <= cut:
        return math.inf
    frames = fps * 2.0 * math.sqrt(2.0 * (apex - cut) / float(params.g))
    frames, factor = (frames / 2, 2.0) if release else (frames, 1.0)
    if frames < 3:
        return math.inf
    return factor * float(params.weight) * noise / math.sqrt(frames)


class Experiment(eqx.Module):
    """A planned drop experiment.

    **Arguments:**

    - `params`: the bead and liquid assumed (the truth the design is computed at).
    - `heights`: release gaps [m], one drop each.
    - `bounces`: apexes recorded per drop after the release, at most (fewer where the
      model captures the bead).
    - `sigma_E`: the error of every apex energy [J]; or, instead, the camera's `fps`
      [frames/s] and tracking `noise` [m] (`camera_apex_error`).
    """

    params: Params
    heights: tuple[float, ...] = eqx.field(converter=lambda h: tuple(float(x) for x in h))
    bounces: int = 8
    sigma_E: float | None = None
    fps: float | None = None
    noise: float | None = None

    def __check_init__(self):
        if not self.heights or not all(math.isfinite(h) and h > 0 for h in self.heights):
            raise ValueError(f"Experiment.heights must be gaps > 0 [m], got {self.heights}")
        if not (isinstance(self.bounces, int) and self.bounces >= 1):
            raise ValueError(f"Experiment.bounces must be an int >= 1, got {self.bounces!r}")
        camera = self.fps is not None and self.noise is not None
        if (self.sigma_E is None) == (not camera):
            raise ValueError("give an Experiment either sigma_E or both fps and noise")
        for name in ("sigma_E", "fps", "noise"):
            value = getattr(self, name)
            if value is not None and not (math.isfinite(value) and value > 0):
                raise ValueError(f"Experiment.{name} = {value!r} must be > 0")

    def apex_sequences(self) -> dict[str, ApexSequence]:
        """The noise-free apex energies each drop would give, with their errors."""
        out = {}
        weight = float(self.params.weight)
        for h in self.heights:
            E = np.asarray(drop(self.params, h, self.bounces).E)
            E = E[: int(np.argmax(E <= 0)) if np.any(E <= 0) else E.size]
            if self.sigma_E is not None:
                sigma = np.full(E.size, float(self.sigma_E))
            else:
                sigma = np.array(
                    [
                        camera_apex_error(self.params, e / weight, self.fps, self.noise, k == 0)
                        for k, e in enumerate(E)
                    ]
                )
            seen = np.isfinite(sigma)  # apexes too low for the camera are not measured
            seen[1:] &= np.cumprod(seen[1:]).astype(bool)  # a chain ends at its first unseen
            if seen.sum() >= 2:
                out[f"H={h:g}"] = ApexSequence(E[seen], sigma[seen])
        if not out:
            raise ValueError("no drop of this experiment gives two measurable apexes")
        return out


class DesignResult(eqx.Module):
    """The predicted outcome of a planned experiment.

    **Fields:** `name`; `stderr` and `relative` (stderr / value) of each free field;
    `correlation` (a matrix over `free`); `num_apexes`, the energies measured.
    """

    name: str
    free: tuple[str, ...]
    stderr: dict
    relative: dict
    correlation: np.ndarray
    num_apexes: int

    def identified(self, name: str, within: float = POOR_RELATIVE_ERROR) -> bool:
        """Whether `name` is predicted within `within` (relative standard error)."""
        return bool(self.relative[name] <= within)

    def describe(self) -> str:
        parts = [f"{n} +-{self.relative[n]:.1%}" for n in self.free]
        return f"{self.name}: {self.num_apexes} apexes, " + ", ".join(parts)


def design(
    experiments: Experiment | Mapping[str, Experiment],
    free: Sequence[str] = DEFAULT_FREE,
    *,
    rank_by: str | None = None,
) -> list[DesignResult]:
    """The standard errors that planned experiments would give their fitted parameters.

    **Arguments:**

    - `experiments`: one `Experiment`, or several by name.
    - `free`: the fields the experiment's data would be fitted for (`fit_apex_chain`, each
      drop's first apex a nuisance parameter).
    - `rank_by`: a free field: the results sorted by its predicted relative error, best
      first (default: in the order given).

    **Returns:** a list of `DesignResult`s.
    """
    if isinstance(experiments, Experiment):
        experiments = {"experiment": experiments}
    free = (free,) if isinstance(free, str) else tuple(free)
    if rank_by is not None and rank_by not in free:
        raise ValueError(f"rank_by = {rank_by!r} is not among the free fields {free}")
    out = []
    for name, experiment in experiments.items():
        drops = experiment.apex_sequences()
        problem, z = chain_problem(drops, experiment.params, free)
        hi = np.array([_upper(f) for f in problem.entry_field])
        _, covariance = covariances(problem.jacobian(z), z[: len(problem.names)], hi)
        k = len(free)
        cov = covariance[:k, :k]
        stderr = {n: float(np.sqrt(cov[i, i])) for i, n in enumerate(free)}
        truth = {n: float(getattr(experiment.params, n)) for n in free}
        relative = {n: stderr[n] / abs(truth[n]) if truth[n] else math.inf for n in free}
        sd = np.sqrt(np.diag(cov))
        with np.errstate(invalid="ignore", divide="ignore"):
            correlation = cov / np.outer(sd, sd)
        out.append(
            DesignResult(
                name=str(name),
                free=free,
                stderr=stderr,
                relative=relative,
                correlation=correlation,
                num_apexes=sum(len(d) for d in drops.values()),
            )
        )
    if rank_by is not None:
        out.sort(key=lambda r: r.relative[rank_by])
    return out
