"""The sweep's definition: the outputs a sweep can compute, the grid's validation and the
`SweepSpec` (`make_spec`) that names every block."""

from __future__ import annotations

import dataclasses
import hashlib
import json
from collections.abc import Mapping

import numpy as np

from .._experiment.drop import check_drop_params
from .._model.impact import CHANNELS
from .._model.params import FIELD_RANGES, STATIC_OPTIONS, Params, describe_range, in_range
from .._solver.options import SolverOptions, rk_only, solver_options

# what a sweep can compute, with units (attributes of the Dataset's variables)
IMPACT_SWEEP_OUTPUTS = {
    "v_out": "m/s",
    "eps_eff": "",
    "E_in": "J",
    "E_out": "J",
    "loss_dry": "J",
    "loss_cap": "J",
    "loss_visc": "J",
    "loss_air": "J",
    "loss_total": "J",
    "t_contact": "s",
    "t_end": "s",
    "s_end": "m",
    "stuck": "",
    "dominant": "",
    "num_steps": "",
    "ledger_residual": "",
    "result": "",
}
DROP_SWEEP_OUTPUTS = {
    "E": "J",
    "t_apex": "s",
    "num_impacts": "",
    "captured": "",
    **{f"loss_{c}": "J" for c in CHANNELS},
    "dominant": "",
    "result": "",
}
LOSSES = tuple(f"loss_{c}" for c in CHANNELS)
DEFAULT_IMPACT_OUTPUTS = ("v_out", "eps_eff", *LOSSES, "t_contact", "stuck", "dominant")
DEFAULT_DROP_OUTPUTS = ("E", "num_impacts", "captured", *LOSSES, "dominant")
DIMENSION_UNITS = {name: FIELD_RANGES[name][4] for name in FIELD_RANGES} | {
    "v_in": "m/s",
    "H0": "m",
}


# --- the sweep's definition ---------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class SweepSpec:
    """Everything that defines a sweep; picklable, so Dask workers receive it whole.

    Built and validated by `sweep`; `compute_block(spec, i)` evaluates block `i`.
    """

    mode: str  # "impact" or "drop"
    base: tuple[tuple[str, float], ...]  # every float field of the fixed Params
    options: tuple[tuple[str, object], ...]  # the static Params options
    names: tuple[str, ...]  # swept dimensions, in order
    values: tuple[np.ndarray, ...]  # their grids
    fixed: tuple[tuple[str, float], ...]  # v_in or H0 when not swept
    outputs: tuple[str, ...]
    block: tuple[int, ...]  # block shape
    devices: int  # local devices a block is spread over (0: all)
    bounces: int
    solver: SolverOptions  # backend "rk"

    @property
    def shape(self) -> tuple[int, ...]:
        return tuple(len(v) for v in self.values)

    @property
    def size(self) -> int:
        return int(np.prod(self.shape))

    @property
    def block_grid(self) -> tuple[int, ...]:
        return tuple(-(-n // b) for n, b in zip(self.shape, self.block))

    @property
    def num_blocks(self) -> int:
        return int(np.prod(self.block_grid))

    def region(self, index: int) -> tuple[slice, ...]:
        """The slices of the grid that block `index` (C order over blocks) covers."""
        corner = np.unravel_index(index, self.block_grid)
        return tuple(
            slice(int(c) * b, min((int(c) + 1) * b, n))
            for c, b, n in zip(corner, self.block, self.shape)
        )

    def signature(self) -> str:
        """A hash of the whole definition: a Zarr store resumes only the same sweep."""
        record = {
            f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name != "devices"
        }
        record["values"] = [np.asarray(v).tolist() for v in self.values]
        text = json.dumps(record, sort_keys=True, default=str)
        return hashlib.sha256(text.encode()).hexdigest()[:16]


def _block_shape(shape: tuple[int, ...], chunk: int, first: int | None = None) -> tuple[int, ...]:
    """The block of at most `chunk` points: the trailing dimensions whole, then as many rows
    of the next as fit, ones before; axis `first` (the impact speed) counts as the leading
    one, so that a block spans as few of its values as the chunk allows. The cut axis takes
    the fewest rows for its number of blocks, so that the padding of the last is least.

    Why the speed first: a block runs as long as its slowest member (its loops run in
    lockstep), and an impact's solver steps change fastest with its speed (slow grains near
    capture take the longest withdrawals). Over grids of 1000 values x 100 speeds
    (`benchmarks/bench_blocks.py`), blocks across every speed did 1.15-1.17x the points' own
    steps; this rule's (1000 x 4) 1.04x for Vt, 1.11-1.12x for R and eta, but 1.17x for eps,
    whose steps change as fast. Tiles of 10-25 speeds did 1.04-1.08x on both: a lead, not
    taken yet. The cost:
    where the other axes hold just over `chunk` points, a block holds about half of it
    (4100 values of Vt: 2050 a block, where blocks across the speeds held 4000), and blocks
    of 2048 points ran at 0.81x the rate of 4096; the lockstep's gain (1.31-1.35x) is larger."""
    order = list(range(len(shape)))
    if first is not None:
        order.remove(first)
        order.insert(0, first)
    block = [1] * len(shape)
    points = 1
    for axis in reversed(order):
        take = min(shape[axis], max(1, chunk // points))
        cut = take < shape[axis]
        if cut:
            take = -(-shape[axis] // -(-shape[axis] // take))  # even rows: fewer padded
        block[axis] = take
        points *= take
        if cut:
            break
    return tuple(block)


def _as_grid(name, values) -> np.ndarray:
    arr = np.asarray(values, dtype=float)
    if arr.ndim != 1 or arr.size == 0:
        raise ValueError(f"grid[{name!r}] must be a non-empty 1-D array, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"grid[{name!r}] holds non-finite values")
    if name in FIELD_RANGES:
        bad = arr[~in_range(name, arr)]
        if bad.size:
            raise ValueError(
                f"grid[{name!r}] = {bad[0]!r} is outside the allowed range "
                f"{describe_range(name)} of Params.{name}"
            )
    elif name == "v_in" and np.any(arr <= 0):
        raise ValueError("grid['v_in'] must be > 0 m/s (the impact speed, downwards)")
    return arr


def make_spec(
    params: Params,
    grid: Mapping[str, object],
    outputs=None,
    *,
    v_in=None,
    H0=None,
    bounces: int = 8,
    chunk: int = 4096,
    devices: int = 0,
    solver: SolverOptions | None = None,
    rtol: float | None = None,
    atol: float | None = None,
    max_steps: int | None = None,
) -> SweepSpec:
    """Validate a sweep request (see `sweep`) and return its `SweepSpec`."""
    if not isinstance(params, Params):
        raise TypeError(f"params must be impactsim.Params, got {type(params).__name__}")
    if not isinstance(grid, Mapping) or not grid:
        raise ValueError("grid must be a non-empty dict from a dimension name to a 1-D array")
    known = (*FIELD_RANGES, "v_in", "H0")
    for name in grid:
        if name not in known:
            raise ValueError(f"cannot sweep {name!r}; choose Params fields, 'v_in' or 'H0'")
    for name, value in params.float_fields().items():
        if np.ndim(value):
            raise ValueError(f"params.{name} must be a scalar; sweep it through grid instead")
    mode = "drop" if ("H0" in grid or H0 is not None) else "impact"
    if mode == "drop" and ("v_in" in grid or v_in is not None):
        raise ValueError("a sweep is of impacts (v_in) or of drops (H0), not both")
    fixed = {}
    if mode == "impact" and "v_in" not in grid:
        if v_in is None:
            raise ValueError("an impact sweep needs v_in: in grid, or v_in=... fixed")
        fixed["v_in"] = float(_as_grid("v_in", [v_in])[0])
    if mode == "drop" and "H0" not in grid:
        fixed["H0"] = float(_as_grid("H0", [H0])[0])
    values = {name: _as_grid(name, grid[name]) for name in grid}
    table = IMPACT_SWEEP_OUTPUTS if mode == "impact" else DROP_SWEEP_OUTPUTS
    if outputs is None:
        outputs = DEFAULT_IMPACT_OUTPUTS if mode == "impact" else DEFAULT_DROP_OUTPUTS
    outputs = (outputs,) if isinstance(outputs, str) else tuple(outputs)
    bad = [o for o in outputs if o not in table]
    if bad or not outputs:
        raise ValueError(f"unknown {mode} sweep output(s) {bad}; choose from {tuple(table)}")
    if "result" not in outputs:  # every sweep keeps which points failed, and why
        outputs = (*outputs, "result")
    if mode == "drop":
        check_drop_params(params)  # geometry and g
        if "g" in values and np.any(values["g"] <= 0):
            raise ValueError("a drop sweep needs g > 0 at every grid point")
        if not (isinstance(bounces, int) and bounces > 0):
            raise ValueError(f"bounces must be a positive int, got {bounces!r}")
        lowest = values["H0"].min() if "H0" in values else fixed["H0"]
        film = values["h_film"].max() if "h_film" in values else float(params.h_film)
        if not lowest > film:
            raise ValueError(f"H0 = {lowest!r} m must lie above the film (h_film = {film!r} m)")
    if not (isinstance(chunk, int) and chunk > 0):
        raise ValueError(f"chunk must be a positive int (points per block), got {chunk!r}")
    solver = rk_only(solver_options(solver, rtol=rtol, atol=atol, max_steps=max_steps), "a sweep")
    shape = tuple(len(v) for v in values.values())
    return SweepSpec(
        mode=mode,
        base=tuple((k, float(v)) for k, v in params.float_fields().items()),
        options=tuple((k, getattr(params, k)) for k in STATIC_OPTIONS),
        names=tuple(values),
        values=tuple(values.values()),
        fixed=tuple(fixed.items()),
        outputs=outputs,
        block=_block_shape(
            shape, chunk, first=list(values).index("v_in") if "v_in" in values else None
        ),
        devices=int(devices),
        bounces=int(bounces),
        solver=solver,
    )
