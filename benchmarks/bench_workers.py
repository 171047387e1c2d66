"""New worker processes load the sweep program from the compilation cache instead of compiling.

A Dask `LocalCluster` of fresh worker processes runs the same small impact sweep twice, each
time with new processes: first with an empty cache folder, then with the folder the first
cluster filled. The difference is what every new Dask worker (or CLI call) no longer pays.

    python benchmarks/bench_workers.py [--workers 2]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time

import numpy as np


def _sweep_on_fresh_cluster(workers: int) -> float:
    import distributed

    import impactsim as im

    grid = {"Vt": np.linspace(0.05, 0.5, 2 * workers), "v_in": np.linspace(0.1, 1.5, 64)}
    with (
        distributed.LocalCluster(
            n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None
        ) as cluster,
        distributed.Client(cluster) as client,
    ):
        start = time.perf_counter()
        im.sweep(im.Params(), grid, chunk=64, client=client, progress=False)
        return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as folder:
        os.environ["IMPACTSIM_CACHE_DIR"] = folder  # inherited by the worker processes
        cold = _sweep_on_fresh_cluster(args.workers)
        warm = _sweep_on_fresh_cluster(args.workers)
    print(f"{args.workers} fresh workers, {2 * args.workers} blocks of 64 impacts:")
    print(f"  empty cache: {cold:.1f} s    cache filled by the first cluster: {warm:.1f} s")


if __name__ == "__main__":
    main()
