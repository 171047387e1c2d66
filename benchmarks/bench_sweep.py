"""Impacts per second of `impactsim.sweep` against the sweep size, the scaling with
1, 2 and 4 forced host devices, and scipy's solve_ivp impact by impact, in one run:

    python benchmarks/bench_sweep.py [--sizes 100,1000,10000,100000,1000000]
        [--chunk 4096] [--devices 1,2,4] [--scaling-size 100000] [--n-scipy 100]

The grid is Vt (0 to 0.5, size/100 values) x v_in (0.05 to 2 m/s, 100 values), the
paper's bead otherwise. Each device count runs in its own process (XLA_FLAGS must be set
before JAX starts). Compilation is reported apart (the first call of each block shape);
the rates are of a second, warm call. On a GPU machine, `--sizes 10000000 --devices 1`
gives the 10^7-impact figure.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

import numpy as np

SPEEDS = 100  # v_in values; Vt takes the rest of the size


def _grid(size: int) -> dict:
    rows = max(1, size // SPEEDS)
    return {"Vt": np.linspace(0.0, 0.5, rows), "v_in": np.linspace(0.05, 2.0, SPEEDS)}


def _scipy_per_impact(n: int) -> float:
    import impactsim as im

    from scipy_reference import impact_reference

    params = im.Params()
    alpha = float(params.alpha)
    rng = np.random.default_rng(1)
    cases = [
        (params.replace(Vt=float(vt)), float(v))
        for v, vt in zip(rng.uniform(0.05, 2.0, n), rng.uniform(0.0, 0.5, n))
    ]
    impact_reference(*cases[0], alpha=alpha)  # warm imports
    start = time.perf_counter()
    for p, v in cases:
        impact_reference(p, v, alpha=alpha)
    return (time.perf_counter() - start) / n


def child(sizes: list[int], chunk: int, n_scipy: int) -> dict:
    import jax

    import impactsim as im
    from impactsim._sweep.sweeps import sweep

    params = im.Params()
    rows = []
    for size in sizes:
        grid = _grid(size)
        points = len(grid["Vt"]) * SPEEDS
        start = time.perf_counter()
        sweep(params, grid, ("v_out", "stuck"), chunk=chunk, progress=False)
        first = time.perf_counter() - start
        start = time.perf_counter()
        ds = sweep(params, grid, ("v_out", "stuck"), chunk=chunk, progress=False)
        warm = time.perf_counter() - start
        rows.append(
            dict(
                size=points,
                first_s=first,
                warm_s=warm,
                rate=points / warm,
                stuck=float(ds.stuck.mean()),
                blocks=int(ds.attrs["computed_blocks"]),
            )
        )
    out = {"devices": jax.device_count(), "rows": rows}
    if n_scipy:
        out["scipy_per_impact_s"] = _scipy_per_impact(n_scipy)
    return out


def _spawn(devices: int, sizes, chunk, n_scipy) -> dict:
    env = dict(os.environ)
    if devices > 1:
        flag = f"--xla_force_host_platform_device_count={devices}"
        env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "") + " " + flag).strip()
    argv = [sys.executable, __file__, "--child", "--chunk", str(chunk), "--n-scipy", str(n_scipy)]
    argv += ["--sizes", ",".join(map(str, sizes))]
    proc = subprocess.run(argv, env=env, capture_output=True, text=True)
    if proc.returncode:
        raise RuntimeError(proc.stderr[-3000:])
    return json.loads(proc.stdout.strip().splitlines()[-1])


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="100,1000,10000,100000,1000000")
    parser.add_argument("--chunk", type=int, default=4096, help="grid points per block")
    parser.add_argument("--devices", default="1,2,4", help="forced host device counts")
    parser.add_argument("--scaling-size", type=int, default=100_000)
    parser.add_argument("--n-scipy", type=int, default=100, help="impacts through scipy")
    parser.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    sizes = [int(x) for x in args.sizes.split(",")]
    if args.child:
        print(json.dumps(child(sizes, args.chunk, args.n_scipy)))
        return

    devices = [int(x) for x in args.devices.split(",")]
    base = _spawn(devices[0], sizes, args.chunk, args.n_scipy)
    scipy_s = base["scipy_per_impact_s"]
    print(f"sweep of Vt x v_in (100 speeds 0.05-2 m/s), chunk {args.chunk}, rtol = atol = 1e-10")
    print(f"scipy solve_ivp (DOP853, events), same run: {scipy_s * 1e3:.2f} ms per impact\n")
    print(
        f"{'impacts':>10}{'blocks':>8}{'first call':>12}{'warm':>10}{'impacts/s':>12}"
        f"{'x scipy':>9}{'captured':>10}   ({base['devices']} device)"
    )
    for row in base["rows"]:
        print(
            f"{row['size']:>10}{row['blocks']:>8}{row['first_s']:>10.1f} s{row['warm_s']:>8.2f} s"
            f"{row['rate']:>12,.0f}{row['rate'] * scipy_s:>9.0f}{row['stuck'] * 100:>9.1f}%"
        )
    print(
        f"\nscaling at {args.scaling_size} impacts over forced host devices "
        f"({os.cpu_count()} cores):"
    )
    print(f"{'devices':>8}{'warm':>10}{'impacts/s':>12}{'speed-up':>10}")
    rates = {}
    for count in devices:
        run = base if count == devices[0] and args.scaling_size in sizes else None
        run = run or _spawn(count, [args.scaling_size], args.chunk, 0)
        row = next(r for r in run["rows"] if r["size"] == args.scaling_size)
        rates[count] = row["rate"]
        print(
            f"{count:>8}{row['warm_s']:>8.2f} s{row['rate']:>12,.0f}"
            f"{row['rate'] / rates[devices[0]]:>9.2f}x"
        )


if __name__ == "__main__":
    main()
