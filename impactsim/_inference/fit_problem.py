"""What a fit problem provides to the solver, the result and the profiles: the interface
that the return-map problem (`problem._Problem`) and the trajectory problem
(`trajectory_fit._TrackProblem`) implement, so that `fit_result._finish`, `FitResult` and
`profiles` need not know which one they hold."""

from __future__ import annotations

import abc
from collections.abc import Mapping
from typing import ClassVar

import numpy as np

from .._model.params import STATIC_OPTIONS
from .coordinates import Prior, to_unconstrained

ENTRY_BUCKET = 4  # free entries are padded to a multiple of this (one compilation)


class AbstractFitProblem(abc.ABC):
    """A fit in host terms. The implementations are dataclasses with these attributes:

    - `sets`: the data sets' names; `data`, `params`: the data and base `Params` by set;
    - `names`: the label of each free entry (`"eps"`, `"Vt[water]"`, `"H0"`);
      `entry_field`: the field (or nuisance) each drives; `entry_sets`: the sets it acts on;
    - `priors`: Gaussian priors by entry label; `absolute_sigma`: whether the data's sigma
      is taken as known;
    - `tol`, `max_steps`: the solver's tolerance and step budget;
    - `loss`, `f_scale`: the robust loss and its scale (least squares by default);
    - `no_gradient_message`: what a fit that finds no gradient says.
    """

    sets: tuple[str, ...]
    data: dict
    params: dict
    names: tuple[str, ...]
    entry_field: tuple[str, ...]
    entry_sets: tuple[tuple[str, ...], ...]
    priors: dict[str, Prior]
    absolute_sigma: bool
    tol: float
    max_steps: int
    loss: str = "linear"
    f_scale: float = 1.0
    no_gradient_message: str

    @abc.abstractmethod
    def num_points(self) -> int:
        """The number of data points (rows of residuals before the priors)."""

    @abc.abstractmethod
    def padded_points(self) -> int:
        """`num_points`, padded to the problem's bucket (one compilation per bucket)."""

    def padded_entries(self) -> int:
        """The number of free entries, padded to `ENTRY_BUCKET` (one compilation)."""
        return -(-len(self.names) // ENTRY_BUCKET) * ENTRY_BUCKET

    @abc.abstractmethod
    def arrays(self, held: Mapping[str, float] | None = None):
        """The compiled residuals' inputs, with the entries in `held` fixed at the given
        natural values; returns `(arrays, free)`, `free` the mask of free entries."""

    @abc.abstractmethod
    def solve(self, z0: np.ndarray, held: Mapping[str, float] | None = None):
        """Levenberg-Marquardt from `z0` (unconstrained coordinates): a `_Solution`."""

    @abc.abstractmethod
    def model_values(self, data_residuals: np.ndarray) -> np.ndarray:
        """The model at the data points, from the weighted residuals."""

    @abc.abstractmethod
    def model_note(self, model: np.ndarray) -> str:
        """A remark on the model values for the fit's message ("" if none)."""

    @abc.abstractmethod
    def fitted(self, best: np.ndarray, model: np.ndarray) -> tuple[dict, dict]:
        """The fitted `Params` and the model values, by data set."""

    def z_start(
        self, defaults: Mapping[str, float], start: Mapping[str, float] | None = None
    ) -> np.ndarray:
        """The free vector (padded to the entry bucket) at the natural values `defaults`
        (one per free entry), overridden by the user's `start`, which may name free
        entries only: a start for a fixed one would be silently ignored."""
        values = dict(defaults)
        for name, value in (start or {}).items():
            if name not in self.names:
                free = ", ".join(self.names)
                raise ValueError(f"start names {name!r}, which is not free (free: {free})")
            values[name] = float(value)
        z = np.zeros(self.padded_entries())
        for e, name in enumerate(self.names):
            z[e] = to_unconstrained(self.entry_field[e], values[name])
        return z


class AbstractOneSetProblem(AbstractFitProblem):
    """A fit of one data set through the drop simulator, with nuisance entries beside the
    fields (the trajectory fit's release, the chain fit's first apexes): one base `Params`,
    in `params[set_name]`, every entry acting on the one set."""

    set_name: ClassVar[str]

    @property
    def sets(self) -> tuple[str, ...]:
        return (self.set_name,)

    @property
    def entry_sets(self) -> tuple[tuple[str, ...], ...]:
        return tuple(self.sets for _ in self.names)

    @property
    def statics(self) -> dict:
        """The base Params' static options (the compiled residuals' structure)."""
        p = self.params[self.set_name]
        return {name: getattr(p, name) for name in STATIC_OPTIONS}

    def model_note(self, model: np.ndarray) -> str:
        return ""
