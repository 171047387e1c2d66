"""Where the time of the machine's step loop goes, kernel by kernel: a profile of
`jit(vmap(impact))` (or of its Jacobian over eps, Vt and delta).

JAX's profiler records every XLA kernel the program runs. The step loop's kernels are those
run once per iteration (the largest count that at least 20 kernels share); the table gives
their share of the loop's time by kind (XLA names a fusion by its leading operations:
`multiply_add_fusion` are mostly stage sums, `multiply_divide_fusion` the force law,
`select_select_fusion` the carries chosen per member, `bitcast_concatenate_fusion` a stage's
field assembled) and the costliest kernels, per iteration. Shares are taken in one run, so
the machine's load moves them less than it moves seconds. (XLA may run two kernels at once
on two cores, so the shares are of kernel time, not of wall time.)

Then the wall time of a batch is split into its step iterations and its rounds: a wet batch
(a bridge in every impact: contact, coast and withdrawal, 3 rounds) and the same impacts dry
(contact and coast, 2 rounds) are timed in alternating rounds, and time = iterations x a +
rounds x b is solved for a (one lockstep iteration, all members) and b (one round's event
location and booking), per member.

    python benchmarks/bench_profile.py [--n 4096] [--program forward|jac3] [--calls 3]
        [--rounds 7]
"""

from __future__ import annotations

import argparse
import collections
import glob
import gzip
import json
import tempfile


def _program(program: str, n: int):
    import jax
    import jax.numpy as jnp
    import numpy as np

    import impactsim as im
    from impactsim._compile import compiler  # impactsim's own compile options

    params = im.Params()
    rng = np.random.default_rng(0)
    v_in = jnp.asarray(rng.uniform(0.05, 2.0, n))
    Vt = jnp.asarray(rng.uniform(0.0, 0.5, n))

    def forward(vt, v):
        return im.impact(params.replace(Vt=vt), v).v_out

    def jac3(vt, v):
        def v_out(eps, vt, delta):
            return im.impact(params.replace(eps=eps, Vt=vt, delta=delta), v).v_out

        return jax.jacfwd(v_out, argnums=(0, 1, 2))(params.eps, vt, params.delta)

    run = compiler.jit(jax.vmap(forward if program == "forward" else jac3))
    jax.block_until_ready(run(Vt, v_in))  # compiled before the profile
    return lambda: jax.block_until_ready(run(Vt, v_in))


def split_iterations_and_rounds(n: int, rounds: int) -> dict:
    """Per member: the time of one lockstep iteration of the step loop and of one round,
    from a wet and a dry batch of the same n impacts timed alternately (medians)."""
    import time

    import jax
    import jax.numpy as jnp
    import numpy as np

    import impactsim as im
    from impactsim._compile import compiler

    params = im.Params()
    run = compiler.jit(jax.vmap(lambda vt, v: im.impact(params.replace(Vt=vt), v)))
    rng = np.random.default_rng(0)
    v_in = jnp.asarray(rng.uniform(0.05, 2.0, n))
    batches = {"wet": jnp.asarray(rng.uniform(0.01, 0.5, n)), "dry": jnp.zeros(n)}
    steps = {}
    for name, Vt in batches.items():
        out = jax.block_until_ready(run(Vt, v_in))
        # the lockstep loop runs as long as its slowest member: the max over members of
        # each round's steps; every member of these batches runs the same rounds
        steps[name] = int(out.num_steps.max())
    times = {name: [] for name in batches}
    for _ in range(rounds):
        for name, Vt in batches.items():
            start = time.perf_counter()
            jax.block_until_ready(run(Vt, v_in))
            times[name].append((time.perf_counter() - start) / n)
    # t = iterations a + rounds b: wet 3 rounds, dry 2; solved for each pair of runs
    matrix = np.array([[steps["wet"], 3.0], [steps["dry"], 2.0]])
    solved = np.array([np.linalg.solve(matrix, pair) for pair in zip(times["wet"], times["dry"])])
    a, b = np.median(solved, axis=0)
    ratio = solved[:, 1] / solved[:, 0]
    return dict(
        wet_s=float(np.median(times["wet"])),
        dry_s=float(np.median(times["dry"])),
        iterations=steps,
        iteration_s=float(a),
        round_s=float(b),
        round_over_iteration=(float(np.median(ratio)), float(ratio.min()), float(ratio.max())),
    )


def kernel_times(trace_events) -> tuple[collections.Counter, collections.Counter]:
    """(calls, microseconds) per XLA kernel name in a perfetto trace's events."""
    calls, micros = collections.Counter(), collections.Counter()
    for event in trace_events:
        name = event.get("name", "")
        if event.get("ph") != "X" or name.startswith("$"):
            continue  # not a complete event, or a Python frame
        if any(word in name for word in ("Thunk", "Pjit", "Threadpool")):
            continue  # the executor's own regions, around the kernels
        calls[name] += 1
        micros[name] += event.get("dur", 0)
    return calls, micros


def step_loop(calls, micros, min_kernels: int = 20):
    """The step loop's kernels: those with the largest call count that at least
    `min_kernels` kernels share. Returns (calls per kernel, {name: microseconds})."""
    shared = collections.Counter(calls.values())
    top = max((c for c, k in shared.items() if k >= min_kernels), default=0)
    return top, {name: micros[name] for name in calls if calls[name] == top}


def _kind(name: str) -> str:
    base = name.rsplit(".", 1)[0] if name[-1].isdigit() else name
    return base.removeprefix("end: ")


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=4096, help="impacts in the batch")
    parser.add_argument("--program", choices=("forward", "jac3"), default="forward")
    parser.add_argument("--calls", type=int, default=3, help="calls inside the profile")
    parser.add_argument("--rounds", type=int, default=7, help="alternating timing rounds")
    args = parser.parse_args(argv)

    import jax

    call = _program(args.program, args.n)
    with tempfile.TemporaryDirectory() as folder:
        with jax.profiler.trace(folder, create_perfetto_trace=True):
            for _ in range(args.calls):
                call()
        (path,) = glob.glob(f"{folder}/**/perfetto_trace.json.gz", recursive=True)
        with gzip.open(path) as file:
            trace = json.load(file)
    events = trace["traceEvents"] if isinstance(trace, dict) else trace
    calls, micros = kernel_times(events)
    count, loop = step_loop(calls, micros)
    total = sum(loop.values())
    iterations = count / args.calls
    print(
        f"{args.program}, {args.n} impacts: the step loop ran {iterations:.0f} iterations a call, "
        f"{len(loop)} kernels each; {total / 1e3:.1f} ms of {sum(micros.values()) / 1e3:.1f} ms "
        f"of all kernels, {total / count:.0f} us per iteration, "
        f"{total / count / args.n * 1e3:.0f} ns per member"
    )
    kinds = collections.Counter()
    for name, us in loop.items():
        kinds[_kind(name)] += us
    print("share of the step loop by kind of kernel:")
    for kind, us in kinds.most_common(8):
        print(f"  {100 * us / total:5.1f} %  {kind}")
    print("costliest kernels, per iteration:")
    for name, us in sorted(loop.items(), key=lambda item: -item[1])[:8]:
        print(f"  {us / count:8.1f} us  {name}")
    split = split_iterations_and_rounds(args.n, args.rounds)
    wet, dry = split["iterations"]["wet"], split["iterations"]["dry"]
    a, b = split["iteration_s"] * 1e9, split["round_s"] * 1e9
    ratio, low, high = split["round_over_iteration"]
    print(
        f"wall time per impact, wet {split['wet_s'] * 1e6:.2f} us ({wet} iterations, 3 rounds), "
        f"dry {split['dry_s'] * 1e6:.2f} us ({dry} iterations, 2 rounds)"
    )
    if a > 0 and b > 0:
        print(
            f"one iteration {a:.0f} ns, one round {b:.0f} ns per member: a round costs {ratio:.1f} "
            f"iterations (range {low:.1f}-{high:.1f}); in the wet batch the rounds are "
            f"{100 * 3 * b / (3 * b + wet * a):.0f} % of the time"
        )
    else:  # a small batch: per-call costs swamp the per-member split
        print("iterations and rounds not resolved at this batch size: use a larger --n")


if __name__ == "__main__":
    main()
