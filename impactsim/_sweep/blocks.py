"""One block of a sweep on this process's JAX devices: one compiled `jit(vmap(...))`
program run on every device's shard, the checks of a block's results, and the progress
line."""

from __future__ import annotations

import functools
import sys
import time
import warnings

import jax
import jax.numpy as jnp
import numpy as np

from .._compile import compiler
from .._core.results import code_of, message_of
from .._experiment.drop import drop
from .._model.impact import CHANNELS, impact
from .._model.params import FIELD_RANGES, Params
from .spec import IMPACT_SWEEP_OUTPUTS, SweepSpec

# --- one block ----------------------------------------------------------------------------

# Every device's shard is padded to a multiple of this many points. XLA's CPU loops run
# whole vectors of float64 and a scalar remainder that rounds some functions differently:
# measured, batches of 24, 32 and 96 impacts give the same bits for the same member, a batch
# of 30 differs in the last bits of ~2 % of its values. With whole vectors only (8 float64
# in AVX-512; 16 leaves room for unrolling), a sweep's bits do not depend on the block
# size or the device count. At most 15 padded points per shard.
SHARD_MULTIPLE = 16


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
def _program(spec_key: tuple):
    """The compiled evaluator of one device's shard, for one sweep definition: the fixed
    parameters are inputs, not constants, so a new value never recompiles."""
    mode, names, options, outputs, bounces, solver = spec_key
    options = dict(options)

    def one(base, swept):
        fields = {**base, **{k: v for k, v in swept.items() if k in FIELD_RANGES}}
        params = Params(**fields, **options)
        if mode == "impact":
            result = impact(params, swept["v_in"], solver=solver, throw=False)
            out = _impact_outputs(result)
        else:
            result = drop(params, swept["H0"], bounces, solver=solver, throw=False)
            out = _drop_outputs(result)
        return {name: out[name] for name in outputs}

    # one one-device program, dispatched to every device on its own shard (asynchronously,
    # so they run at once): a device's loops end when its own members are done, not with
    # the slowest of all devices, and its bits are a one-device block's. (A program XLA
    # partitions over the devices, by sharding or shard_map, rounded ~1 % of the values
    # differently, by up to 4e-14.)
    return compiler.jit(jax.vmap(one, in_axes=(None, 0)))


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
    unit = len(devices) * SHARD_MULTIPLE
    size = -(-size // unit) * unit  # shards of one size, each a multiple of SHARD_MULTIPLE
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
        spec.solver,
    )
    program = _program(key)
    base = {k: np.float64(v) for k, v in spec.base}
    shard = size // len(devices)
    running = [
        program(
            jax.device_put(base, device),
            {k: jax.device_put(v[i * shard : (i + 1) * shard], device) for k, v in swept.items()},
        )
        for i, device in enumerate(devices)
    ]  # every device at work before the first result is waited for
    result = {name: np.concatenate([np.asarray(r[name]) for r in running]) for name in running[0]}
    block_shape = mesh[0].shape
    return {
        name: value[:n].reshape(block_shape + value.shape[1:]) for name, value in result.items()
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
