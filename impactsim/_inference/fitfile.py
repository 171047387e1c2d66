"""Fit definitions as files: `fit.toml` next to its data (the folders under `fits/`).

```toml
title = "paper-like (SYNTHETIC)"
data = "return_map.csv"            # a ReturnMap CSV, relative to this file
free = ["eps", "Vt", "delta"]

[params]                            # fixed values, and the start of the free ones
eta = 1.0e-3

[start]                             # optional: starting values that differ from [params]
eps = 0.7

[priors]                            # optional: Gaussian priors, [mean, sd]
Vt = [0.25, 0.06]

[bounds]                            # optional: log-uniform priors, [low, high], for the
delta = [1e-9, 1e-3]                # posterior (`sample_posterior`); the fit ignores them
```

A global fit lists its data sets instead of `data`, each with its own `[sets.NAME.params]`
(merged over the top-level `[params]`), and names the parameters they share:

```toml
free = ["eps", "Vt"]
shared = ["eps"]
[sets.water]
data = "water.csv"
[sets.oil]
data = "oil.csv"
params = { eta = 0.02, gamma = 0.021 }
```

Every error is a `DataFileError` (a `ValueError`) naming the file and the key.
"""

from __future__ import annotations

import dataclasses
import os
import tomllib

from .._core.files import DataFileError, read_text
from .._experiment.returnmap import ReturnMap
from .._model.params import FIELD_RANGES, STATIC_OPTIONS, Params

_TOP_KEYS = {
    "title", "data", "free", "shared", "params", "start", "priors", "bounds", "sets", "fit",
}  # fmt: skip
_STATIC_KEYS = set(STATIC_OPTIONS)


@dataclasses.dataclass(frozen=True)
class FitSpec:
    """A fit read from a file: the arguments of `fit_return_map`, and a title."""

    path: str
    title: str
    data: ReturnMap | dict[str, ReturnMap]
    params: Params | dict[str, Params]
    free: tuple[str, ...]
    shared: tuple[str, ...] | None
    priors: dict[str, tuple[float, float]]
    start: dict[str, float]
    options: dict
    bounds: dict[str, tuple[float, float]] = dataclasses.field(default_factory=dict)

    def run(self, **overrides):
        """`fit_return_map` with this file's arguments (keywords override them)."""
        from .fitting import fit_return_map

        kwargs = dict(shared=self.shared, priors=self.priors, start=self.start, **self.options)
        kwargs.update(overrides)
        return fit_return_map(self.data, self.params, self.free, **kwargs)

    def posterior(self, **overrides):
        """`sample_posterior` with this file's arguments (keywords override them)."""
        from .posterior import sample_posterior

        solver = {k: v for k, v in self.options.items() if k in ("rtol", "atol", "max_steps")}
        kwargs = dict(free=self.free, shared=self.shared, priors=self.priors, start=self.start)
        kwargs.update(bounds=self.bounds, **solver)
        kwargs.update(overrides)
        return sample_posterior(self.data, self.params, **kwargs)


def _number_pairs(spec: dict, name: str, form: str, path) -> dict[str, tuple[float, float]]:
    """The table `name` of `[a, b]` number pairs by key (priors, bounds)."""
    pairs = {}
    for key, value in _table(spec, name, path).items():
        if not (isinstance(value, list) and len(value) == 2 and all(map(_is_number, value))):
            raise DataFileError(f"{path}: {name}.{key} must be {form}, got {value!r}")
        pairs[key] = (float(value[0]), float(value[1]))
    return pairs


def _params_from(table: dict, where: str) -> Params:
    if not isinstance(table, dict):
        raise DataFileError(f"{where} must be a table of parameter values")
    unknown = set(table) - set(FIELD_RANGES) - _STATIC_KEYS
    if unknown:
        raise DataFileError(f"{where}: unknown parameter(s) {sorted(unknown)}")
    values = {}
    for key, value in table.items():
        if key in FIELD_RANGES:
            if not _is_number(value):
                raise DataFileError(f"{where}.{key} must be a number, got {value!r}")
            values[key] = float(value)
        else:
            values[key] = value
    try:
        return Params(**values)
    except ValueError as error:
        raise DataFileError(f"{where}: {error}") from None


def _is_number(value) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def _table(spec: dict, key: str, path: str) -> dict:
    value = spec.get(key, {})
    if not isinstance(value, dict):
        raise DataFileError(f"{path}: {key} must be a table ([{key}]), got {value!r}")
    return value


def _names(value, where: str) -> tuple[str, ...]:
    if isinstance(value, str):
        value = [v.strip() for v in value.split(",") if v.strip()]
    if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
        raise DataFileError(f"{where} must be a list of parameter names, got {value!r}")
    return tuple(value)


def load_fit_file(path: str | os.PathLike) -> FitSpec:
    """Read a `fit.toml` (format in this module's docstring) and its data files."""
    path = os.fspath(path)
    try:
        spec = tomllib.loads(read_text(path))
    except tomllib.TOMLDecodeError as error:
        raise DataFileError(f"{path}: not valid TOML: {error}") from None
    unknown = set(spec) - _TOP_KEYS
    if unknown:
        raise DataFileError(f"{path}: unknown key(s) {sorted(unknown)}; known: {sorted(_TOP_KEYS)}")
    folder = os.path.dirname(os.path.abspath(path))

    def read(name, where):
        if not isinstance(name, str):
            raise DataFileError(f"{path}: {where} must be a file name, got {name!r}")
        return ReturnMap.read_csv(os.path.join(folder, name))

    if "free" not in spec:
        raise DataFileError(f"{path}: 'free' is missing (the parameters to fit)")
    free = _names(spec["free"], f"{path}: free")
    base = _table(spec, "params", path)
    if ("data" in spec) == ("sets" in spec):
        raise DataFileError(f"{path}: give either 'data' (one data set) or [sets.NAME] tables")
    if "data" in spec:
        data = read(spec["data"], "data")
        params = _params_from(base, f"{path}: [params]")
    else:
        sets = spec["sets"]
        if not isinstance(sets, dict) or not sets:
            raise DataFileError(f"{path}: [sets] must hold at least one [sets.NAME] table")
        data, params = {}, {}
        for name, table in sets.items():
            where = f"{path}: [sets.{name}]"
            if not isinstance(table, dict) or "data" not in table:
                raise DataFileError(f"{where} needs a 'data' file")
            extra = set(table) - {"data", "params"}
            if extra:
                raise DataFileError(f"{where}: unknown key(s) {sorted(extra)}")
            data[name] = read(table["data"], f"[sets.{name}].data")
            own = _table(table, "params", where)
            params[name] = _params_from({**base, **own}, where + ".params")
    shared = _names(spec["shared"], f"{path}: shared") if "shared" in spec else None
    priors = _number_pairs(spec, "priors", "[mean, sd]", path)
    bounds = _number_pairs(spec, "bounds", "[low, high]", path)
    start = {}
    for key, value in _table(spec, "start", path).items():
        if not _is_number(value):
            raise DataFileError(f"{path}: start.{key} must be a number, got {value!r}")
        start[key] = float(value)
    options = dict(_table(spec, "fit", path))
    allowed = {"tol", "fit_steps", "rtol", "atol", "max_steps", "profiles"}
    if set(options) - allowed:
        raise DataFileError(f"{path}: [fit] accepts {sorted(allowed)}, got {sorted(options)}")
    title = spec.get("title", os.path.basename(folder))
    return FitSpec(path, str(title), data, params, free, shared, priors, start, options, bounds)
