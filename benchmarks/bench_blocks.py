"""How much a sweep's blocking costs in lockstep: the solver steps of every point of a grid,
and for each way of cutting it into blocks, the work the blocks do over the work the points
need (a block runs as long as its slowest member: sum over blocks of its largest step count
times its points, over the sum of all points' steps). Load-free: steps, not seconds.

The grid is one `Params` field (`--param`, `--lo`, `--hi`, `--log`) x the impact speed (100
values, 0.05 to 2 m/s); the blocks: the sweep's rule before 2026-12-24 (the trailing axis,
the speeds, whole), the shipped rule (`_sweep/spec._block_shape` with the speed first), and
tiles of a few speeds each (their rows shared out evenly).

    python benchmarks/bench_blocks.py [--param Vt --lo 0 --hi 0.5] [--rows 1000] [--chunk 4000]
"""

from __future__ import annotations

import argparse

import numpy as np

SPEEDS = 100


def _steps(param: str, values: np.ndarray, speeds: np.ndarray) -> np.ndarray:
    """Solver steps (all phases) of every point of values x speeds."""
    import jax
    import jax.numpy as jnp

    import impactsim as im

    grid_x, grid_v = np.meshgrid(values, speeds, indexing="ij")
    base = im.Params(Vt=0.1)
    run = jax.jit(jax.vmap(lambda x, v: im.impact(base.replace(**{param: x}), v).num_steps))
    flat_x, flat_v, batch = grid_x.ravel(), grid_v.ravel(), 8192
    steps = [
        np.asarray(run(jnp.asarray(flat_x[i : i + batch]), jnp.asarray(flat_v[i : i + batch])))
        for i in range(0, flat_x.size, batch)
    ]
    return np.concatenate(steps).reshape(grid_x.shape)


def lockstep(steps: np.ndarray, block: tuple[int, int]) -> float:
    """Work of the rectangular blocks of shape `block` (edge blocks padded to it) over the
    points' own steps."""
    rows, cols = steps.shape
    work = 0.0
    for i in range(0, rows, block[0]):
        for j in range(0, cols, block[1]):
            work += steps[i : i + block[0], j : j + block[1]].max() * block[0] * block[1]
    return work / steps.sum()


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--param", default="Vt", help="the Params field swept with v_in")
    parser.add_argument("--lo", type=float, default=0.0)
    parser.add_argument("--hi", type=float, default=0.5)
    parser.add_argument("--log", action="store_true", help="geometric spacing")
    parser.add_argument("--rows", type=int, default=1000, help="values of --param")
    parser.add_argument("--chunk", type=int, default=4000, help="points per block, at most")
    args = parser.parse_args(argv)

    from impactsim._sweep.spec import _block_shape

    space = np.geomspace if args.log else np.linspace
    values = space(args.lo, args.hi, args.rows)
    steps = _steps(args.param, values, np.linspace(0.05, 2.0, SPEEDS))
    shape = steps.shape
    print(
        f"{args.param} ({args.rows} values) x v_in ({SPEEDS}); steps mean {steps.mean():.1f}, "
        f"max {steps.max()}; blocks of at most {args.chunk} points"
    )
    rows = [
        ("every speed a block (before 2026-12-24)", _block_shape(shape, args.chunk)),
        ("speed first (shipped)", _block_shape(shape, args.chunk, first=1)),
    ]
    for speeds in (10, 25, 50):  # the rows shared out evenly, as the shipped rule does
        fit = min(shape[0], max(1, args.chunk // speeds))
        rows.append((f"tiles of {speeds} speeds", (-(-shape[0] // -(-shape[0] // fit)), speeds)))
    for label, block in rows:
        print(f"  {label:<42} block {str(block):<12} lockstep {lockstep(steps, block):.3f}x")


if __name__ == "__main__":
    main()
