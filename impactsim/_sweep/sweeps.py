"""Parameter sweeps: grids of impacts (or drops), block by block, on every device or on Dask.

A sweep is the Cartesian product of 1-D grids of `Params` fields and the impact speed
`"v_in"` (impact sweeps) or the release gap `"H0"` (drop sweeps). The grid is cut into
rectangular blocks of at most `chunk` points; every block goes through one compiled
`jit(vmap(...))` program of one shape (edge blocks are padded), spread over a 1-D mesh of
all local JAX devices by `NamedSharding`. Memory is bounded by one block, whatever the grid.

With `out="sweep.zarr"` each finished block goes to a Zarr store at once, with a flag, so an
interrupted sweep resumes where it stopped and never recomputes a finished block; with
`client=dask.distributed.Client(...)` the blocks run as Dask tasks (a lost worker's blocks
are rerun elsewhere), which is how a sweep reaches a cluster (dask-jobqueue for Slurm/PBS).

xarray, zarr and dask are optional: `pip install 'impactsim[sweep]'`.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import hashlib
import json
import os
import sys
import time
import warnings
from collections.abc import Callable, Mapping

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from .._compile import compiler
from .._core.results import RESULTS, code_of, message_of
from .._experiment.drop import check_drop_params, drop
from .._model.impact import CHANNELS, check_solver_options, impact
from .._model.params import FIELD_RANGES, Params, describe_range, in_range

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
_DONE = "block_done"  # the per-block completion flags in a Zarr store


def _require(module: str):
    try:
        return __import__(module)
    except ImportError as error:  # pragma: no cover - depends on the installation
        raise ImportError(
            f"impactsim.sweep needs {module}: pip install 'impactsim[sweep]'"
        ) from error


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
    rtol: float
    atol: float
    max_steps: int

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


def _block_shape(shape: tuple[int, ...], chunk: int) -> tuple[int, ...]:
    """The largest C-order-contiguous block of at most `chunk` points: the trailing
    dimensions whole, then as many rows of the next as fit, ones before."""
    block = [1] * len(shape)
    points = 1
    for axis in range(len(shape) - 1, -1, -1):
        take = min(shape[axis], max(1, chunk // points))
        block[axis] = take
        points *= take
        if take < shape[axis]:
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
    rtol: float = 1e-10,
    atol: float = 1e-10,
    max_steps: int = 16384,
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
    check_solver_options(rtol, atol, max_steps)
    shape = tuple(len(v) for v in values.values())
    return SweepSpec(
        mode=mode,
        base=tuple((k, float(v)) for k, v in params.float_fields().items()),
        options=tuple((k, getattr(params, k)) for k in ("geometry", "clamp", "drag", "bridge")),
        names=tuple(values),
        values=tuple(values.values()),
        fixed=tuple(fixed.items()),
        outputs=outputs,
        block=_block_shape(shape, chunk),
        devices=int(devices),
        bounces=int(bounces),
        rtol=float(rtol),
        atol=float(atol),
        max_steps=int(max_steps),
    )


# --- one block ----------------------------------------------------------------------------


def _impact_outputs(result) -> dict:
    losses = jnp.stack([getattr(result, f"loss_{c}") for c in CHANNELS])
    out = {name: getattr(result, name) for name in IMPACT_SWEEP_OUTPUTS if hasattr(result, name)}
    out["loss_total"] = result.loss_total
    out["ledger_residual"] = result.ledger_residual
    out["dominant"] = jnp.argmax(losses).astype(jnp.int8)
    out["result"] = code_of(result.result).astype(jnp.int8)
    return out


def _drop_outputs(result) -> dict:
    per_bounce = result.loss_per_bounce
    losses = {f"loss_{c}": jnp.sum(per_bounce[c]) for c in CHANNELS}
    out = dict(E=result.E, t_apex=result.t_apex, num_impacts=result.num_impacts)
    out["captured"] = result.captured
    out["dominant"] = jnp.argmax(jnp.stack(list(losses.values()))).astype(jnp.int8)
    out["result"] = code_of(result.result).astype(jnp.int8)
    return out | losses


@functools.lru_cache(maxsize=8)
def _program(spec_key: tuple, size: int, devices: tuple):
    """The compiled block evaluator for one sweep definition and block size: the fixed
    parameters are inputs, not constants, so a new value never recompiles."""
    mode, names, options, outputs, bounces, rtol, atol, max_steps = spec_key
    options = dict(options)

    def one(base, swept):
        fields = {**base, **{k: v for k, v in swept.items() if k in FIELD_RANGES}}
        params = Params(**fields, **options)
        if mode == "impact":
            result = impact(
                params, swept["v_in"], rtol=rtol, atol=atol, max_steps=max_steps, throw=False
            )
            out = _impact_outputs(result)
        else:
            solver = dict(rtol=rtol, atol=atol, max_steps=max_steps, throw=False)
            result = drop(params, swept["H0"], bounces, **solver)
            out = _drop_outputs(result)
        return {name: out[name] for name in outputs}

    mesh = Mesh(np.asarray(devices), ("points",))
    spread = NamedSharding(mesh, PartitionSpec("points"))
    copies = NamedSharding(mesh, PartitionSpec())
    program = compiler.jit(jax.vmap(one, in_axes=(None, 0)), in_shardings=(copies, spread))
    return program, spread


def _local_devices(count: int) -> tuple:
    devices = jax.devices()
    if count > len(devices):
        raise ValueError(f"devices = {count}, but only {len(devices)} JAX devices are present")
    return tuple(devices[:count] if count else devices)


def compute_block(spec: SweepSpec, index: int) -> dict[str, np.ndarray]:
    """Evaluate block `index` of a sweep on this process's JAX devices.

    **Returns:**

    A dict from output name to an array of the block's shape (plus the `apex` axis of
    `E` and `t_apex`).
    """
    region = spec.region(index)
    coords = [v[r] for v, r in zip(spec.values, region)]
    mesh = np.meshgrid(*coords, indexing="ij")
    n = mesh[0].size
    devices = _local_devices(spec.devices)
    size = int(np.prod(spec.block))
    size = -(-size // len(devices)) * len(devices)  # shards of one size
    swept = {}
    for name, column in zip(spec.names, mesh):
        flat = column.reshape(-1)
        swept[name] = np.concatenate([flat, np.full(size - n, flat[-1])])  # pad: a real point
    for name, value in spec.fixed:
        swept[name] = np.full(size, value)
    key = (
        spec.mode,
        tuple(sorted(swept)),
        spec.options,
        spec.outputs,
        spec.bounces,
        spec.rtol,
        spec.atol,
        spec.max_steps,
    )
    program, spread = _program(key, size, devices)
    base = {k: np.float64(v) for k, v in spec.base}
    result = program(base, {k: jax.device_put(v, spread) for k, v in swept.items()})
    block_shape = mesh[0].shape
    return {
        name: np.asarray(value)[:n].reshape(block_shape + np.shape(value)[1:])
        for name, value in result.items()
    }


def _point(spec: SweepSpec, index: int, where: tuple) -> dict:
    region = spec.region(index)
    return {
        dim: float(grid[r][i]) for dim, grid, r, i in zip(spec.names, spec.values, region, where)
    }


def _check_finite(spec: SweepSpec, index: int, block: dict) -> list[tuple[dict, str]]:
    """Nothing silently NaN: a non-finite output at a point that did not fail raises,
    naming the point. Returns the block's failed points with their messages (a failed
    point's outputs are meaningless, and its `result` says why)."""
    codes = block["result"]
    ok = codes == 0
    for name, value in block.items():
        if not np.issubdtype(value.dtype, np.floating):
            continue
        bad = ~np.isfinite(value) & ok.reshape(ok.shape + (1,) * (value.ndim - ok.ndim))
        if bad.any():
            where = np.unravel_index(np.flatnonzero(bad.reshape(-1))[0], value.shape)
            raise FloatingPointError(f"sweep: {name} is not finite at {_point(spec, index, where)}")
    return [
        (_point(spec, index, where), message_of(codes[where])) for where in zip(*np.nonzero(~ok))
    ]


def _warn_failed(failed: list[tuple[dict, str]], size: int) -> None:
    if not failed:
        return
    shown = "; ".join(f"{point}: {message}" for point, message in failed[:3])
    more = f" (and {len(failed) - 3} more)" if len(failed) > 3 else ""
    warnings.warn(
        f"sweep: {len(failed)} of {size} points failed, see the 'result' variable "
        f"(impactsim.RESULTS codes): {shown}{more}",
        RuntimeWarning,
        stacklevel=3,
    )


# --- the Dataset and the Zarr store -------------------------------------------------------


def _template(spec: SweepSpec, lazy: bool):
    """The sweep's Dataset with every variable unfilled (NaN, False, -1): numpy arrays,
    or, `lazy`, dask arrays chunked by block (so `to_zarr(compute=False)` writes metadata)."""
    xr = _require("xarray")
    if lazy:
        da = _require("dask.array").array
    coords = {
        name: xr.Variable(
            (name,), values, {"units": DIMENSION_UNITS[name], "long_name": _long(name)}
        )
        for name, values in zip(spec.names, spec.values)
    }
    if spec.mode == "drop":
        coords["apex"] = np.arange(spec.bounces + 1)
    table = IMPACT_SWEEP_OUTPUTS if spec.mode == "impact" else DROP_SWEEP_OUTPUTS
    data = {}
    for name in spec.outputs:
        dims, shape, chunks = spec.names, spec.shape, spec.block
        if name in ("E", "t_apex"):
            dims, shape, chunks = dims + ("apex",), shape + (spec.bounces + 1,), chunks + (-1,)
        dtype, fill = _dtype(name)
        values = (
            da.full(shape, fill, dtype=dtype, chunks=chunks)
            if lazy
            else np.full(shape, fill, dtype=dtype)
        )
        attrs = {"units": table[name], "long_name": _long(name)}
        if name == "dominant":
            attrs |= {
                "flag_values": list(range(len(CHANNELS))),
                "flag_meanings": " ".join(CHANNELS),
            }
        if name == "result":
            attrs |= {
                "flag_values": list(range(len(RESULTS))),
                "flag_meanings": " ".join(RESULTS._name_to_item),
            }
        data[name] = xr.Variable(dims, values, attrs)
    done = np.zeros(spec.num_blocks, np.int8)
    data[_DONE] = xr.Variable(
        ("sweep_block",), da.zeros(spec.num_blocks, dtype=np.int8, chunks=1) if lazy else done
    )
    attrs = {
        "title": f"impactsim {spec.mode} sweep over {' x '.join(spec.names)}",
        "mode": spec.mode,
        "sweep_signature": spec.signature(),
        "block_shape": list(spec.block),
        "fixed_parameters": json.dumps(dict(spec.base) | dict(spec.fixed)),
        "options": json.dumps(dict(spec.options)),
        "solver": json.dumps(dict(rtol=spec.rtol, atol=spec.atol, max_steps=spec.max_steps)),
    }
    attrs |= {f"fixed_{k}": v for k, v in spec.fixed}
    if spec.mode == "drop":
        attrs["bounces"] = spec.bounces
    for name, value in spec.base:
        if name not in spec.names:
            attrs[f"param_{name}"] = value
    return xr.Dataset(data, coords=coords, attrs=attrs)


def _dtype(name):
    if name in ("stuck", "captured"):
        return np.bool_, False
    if name in ("dominant", "result"):
        return np.int8, -1
    if name in ("num_steps", "num_impacts"):
        return np.int64, -1
    return np.float64, np.nan


def _long(name: str) -> str:
    return {
        "v_in": "impact speed",
        "H0": "release gap",
        "v_out": "rebound speed",
        "eps_eff": "effective restitution v_out / v_in",
        "stuck": "captured",
        "dominant": "loss channel with the largest loss",
        "E": "apex energy",
        "ledger_residual": "(E_in - E_out - losses) / E_in",
        "result": "impactsim.RESULTS code (0: successful)",
    }.get(name, name.replace("_", " "))


def _open_store(spec: SweepSpec, out, overwrite: bool):
    """Create the Zarr store for `spec`, or reopen it to resume; the done flags."""
    zarr = _require("zarr")
    path = os.fspath(out)
    if os.path.exists(path) and not overwrite:
        try:
            group = zarr.open_group(path, mode="r+")
            signature = group.attrs.get("sweep_signature")
        except Exception as error:
            raise ValueError(f"{path} exists and is not a sweep store ({error})") from None
        if signature != spec.signature():
            raise ValueError(
                f"{path} holds a different sweep (signature {signature}, this one "
                f"{spec.signature()}); pass overwrite=True or choose another path"
            )
        return group, np.asarray(group[_DONE][:]).astype(bool)
    with _quiet_zarr():
        _template(spec, lazy=True).to_zarr(path, mode="w", compute=False)
    group = zarr.open_group(path, mode="r+")
    return group, np.zeros(spec.num_blocks, bool)


@contextlib.contextmanager
def _quiet_zarr():
    """Consolidated metadata (one read to open a store) is not yet in the Zarr 3 spec, and
    zarr warns so on every write; xarray reads it, which is all a sweep store needs."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="Consolidated metadata", category=UserWarning)
        yield


def _write_block(group, spec: SweepSpec, index: int, block: dict) -> None:
    region = spec.region(index)
    for name, value in block.items():
        group[name][region] = value
    group[_DONE][index] = 1  # last: a block is done only once all its data is written


class _Progress:
    """A progress line on stderr: blocks, impacts per second, time left."""

    def __init__(self, spec: SweepSpec, todo: int, show: bool | None):
        self.total, self.todo, self.done = spec.num_blocks, todo, 0
        self.points = spec.size / max(spec.num_blocks, 1)
        self.show = (todo > 1) if show is None else bool(show)
        self.start = time.perf_counter()
        self.tty = sys.stderr.isatty()
        self.last = -1.0

    def step(self) -> None:
        self.done += 1
        if not self.show:
            return
        elapsed = time.perf_counter() - self.start
        if self.done == 1:
            self.first = elapsed  # the first block carries the compilation
        if self.tty or self.done == self.todo or elapsed - self.last > 10:
            self.last = elapsed
            if self.done > 1:  # the rate after compilation, and the time left at that rate
                per_block = (elapsed - self.first) / (self.done - 1)
            else:
                per_block = elapsed
            rate = self.points / max(per_block, 1e-9)
            left = (self.todo - self.done) * per_block
            end = "\n" if self.done == self.todo or not self.tty else ""
            speed = (
                f"{rate:,.0f} points/s, {left:.0f} s left"
                if self.done > 1
                else f"the first includes compilation ({elapsed:.0f} s)"
            )
            print(
                f"\rsweep: {self.done}/{self.todo} blocks ({self.total} in all), {speed}   ",
                end=end,
                file=sys.stderr,
                flush=True,
            )


def sweep(
    params: Params,
    grid: Mapping[str, object],
    outputs=None,
    *,
    v_in=None,
    H0=None,
    bounces: int = 8,
    chunk: int = 4096,
    devices: int = 0,
    client=None,
    out=None,
    overwrite: bool = False,
    progress: bool | None = None,
    on_block: Callable[[int], None] | None = None,
    timeout: float | None = None,
    rtol: float = 1e-10,
    atol: float = 1e-10,
    max_steps: int = 16384,
):
    """Impacts (or drops) over the Cartesian product of 1-D grids, as an `xarray.Dataset`.

    **Arguments:**

    - `params`: the fixed `Params` (scalar fields); swept fields replace theirs.
    - `grid`: a dict from a dimension name (a `Params` float field, `"v_in"` for impact
      sweeps, `"H0"` for drop sweeps) to a 1-D array of values in SI units; one dimension
      of the Dataset each, in this order.
    - `outputs`: names of the variables to compute (`IMPACT_SWEEP_OUTPUTS` or
      `DROP_SWEEP_OUTPUTS`); `"dominant"` is the index into `CHANNELS` of the largest loss.
    - `v_in`, `H0`: the impact speed [m/s] or release gap [m] when not swept.
    - `bounces`: impacts per drop (drop sweeps).
    - `chunk`: the most grid points per block: memory is bounded by one block.
    - `devices`: spread each block over this many local JAX devices (0: all of them),
      through a 1-D mesh and `NamedSharding`. Results do not depend on it.
    - `client`: a `dask.distributed.Client`: blocks run as tasks on its workers (each uses
      its own devices); a lost worker's blocks are rerun. None: in this process.
    - `out`: a Zarr store path. Every finished block is written at once and flagged; with
      the same arguments, an interrupted sweep resumes and computes only what is missing.
      The returned Dataset then reads lazily from the store.
    - `overwrite`: start `out` afresh even when it holds this sweep or another one.
    - `progress`: show a progress line on stderr (None: when there is more than one block).
    - `on_block`: called with each finished block's index (after it is stored).
    - `timeout`: with `client`, give up (`TimeoutError`) when the blocks are not all done
      within this many seconds; finished blocks stay in `out`. None: wait as long as it takes.
    - `rtol`, `atol`, `max_steps`: the solver's options (see `impact`).

    **Returns:**

    An `xarray.Dataset`: one dimension per swept name (coordinates in SI, with units), one
    variable per output, the fixed parameters and options in its attributes, and
    `attrs["computed_blocks"]` / `attrs["resumed_blocks"]` for this call.
    """
    spec = make_spec(
        params,
        grid,
        outputs,
        v_in=v_in,
        H0=H0,
        bounces=bounces,
        chunk=chunk,
        devices=devices,
        rtol=rtol,
        atol=atol,
        max_steps=max_steps,
    )
    _local_devices(spec.devices)  # a clear error before any work
    if out is not None:
        group, done = _open_store(spec, out, overwrite)
        result = None
    else:
        group, done = None, np.zeros(spec.num_blocks, bool)
        result = _template(spec, lazy=False)
    todo = [i for i in range(spec.num_blocks) if not done[i]]
    bar = _Progress(spec, len(todo), progress)

    failed = []

    def store(index, block):
        failed.extend(_check_finite(spec, index, block))
        if group is not None:
            _write_block(group, spec, index, block)
        else:
            region = spec.region(index)
            for name, value in block.items():
                result[name].values[region] = value
        bar.step()
        if on_block is not None:
            on_block(index)

    if client is None:
        for index in todo:
            store(index, compute_block(spec, index))
    else:
        distributed = _require("distributed")
        futures = {client.submit(compute_block, spec, i, pure=False, retries=2): i for i in todo}
        for future in distributed.as_completed(futures, timeout=timeout):
            store(futures.pop(future), future.result())
            future.release()

    if group is not None:
        xr = _require("xarray")
        with _quiet_zarr():
            result = xr.open_zarr(os.fspath(out))
    result = result.drop_vars(_DONE)
    result.attrs |= {"computed_blocks": len(todo), "resumed_blocks": int(done.sum())}
    _warn_failed(failed, spec.size)
    return result
