"""A sweep's blocks as Dask tasks: each worker evaluates `compute_block` on its own devices,
and a lost worker's blocks are rerun elsewhere (`retries`)."""

from __future__ import annotations

from collections.abc import Callable

from .blocks import compute_block
from .spec import SweepSpec
from .storage import _require


def _run_on_dask(
    client, spec: SweepSpec, todo: list[int], store: Callable, timeout: float | None
) -> None:
    """Submit the blocks `todo` to `client` and `store(index, block)` each as it finishes;
    `TimeoutError` when they are not all done within `timeout` seconds (None: no limit)."""
    distributed = _require("distributed")
    futures = {client.submit(compute_block, spec, i, pure=False, retries=2): i for i in todo}
    for future in distributed.as_completed(futures, timeout=timeout):
        store(futures.pop(future), future.result())
        future.release()
