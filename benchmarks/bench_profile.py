"""Where the time of the machine's step loop goes, kernel by kernel: a profile of
`jit(vmap(impact))` (or of its Jacobian over eps, Vt and delta).

JAX's profiler records every XLA kernel the program runs. The step loop's kernels are those
run once per iteration (of the call counts that at least 20 kernels share, the one that takes
the most time); the table gives their share of the loop's time by kind (XLA names a fusion
by its leading operations: `multiply_add_fusion` are mostly stage sums,
`multiply_divide_fusion` the force law, `select_select_fusion` the carries chosen per member,
`bitcast_concatenate_fusion` a stage's field assembled) and the costliest kernels, per
iteration. Shares are taken in one run, so
the machine's load moves them less than it moves seconds. (XLA may run two kernels at once
on two cores, so the shares are of kernel time, not of wall time.)

The profile's batch is `bench_impact.py`'s draw (v_in in [0.05, 2] m/s, Vt in [0, 0.5]).

Then the wall time of a batch is split into its step iterations and its rounds. The same
speeds are timed in alternating rounds wet (Vt in [0.01, 0.5]: a bridge in every impact, so
contact, coast and withdrawal, 3 rounds), dry (Vt = 0: contact and coast, 2 rounds) and with
every member masked (a speed that is not valid: no round at all, the per-call cost c: inputs,
coefficients, the ledger). Then time - c = iterations x a + rounds x b is solved for a (one
lockstep iteration) and b (one round's event location and booking), per member. The lockstep
loop runs as long as its slowest member, round by round; the split takes the wet batch's
iterations as its members' largest step count, which holds where every member's contact and
coast take the same steps (checked on the dry batch: each member the same count).

    python benchmarks/bench_profile.py [--n 4096] [--program forward|jac3] [--calls 3]
        [--rounds 7]
"""

from __future__ import annotations

import argparse
import collections
import glob
import gzip
import json
import re
import tempfile


def _program(program: str, n: int):
    """`(run, (Vt, v_in))`: `jit(vmap(impact))` over `bench_impact.py`'s draw of n impacts
    (program "forward", the whole result) or d v_out / d (eps, Vt, delta) ("jac3"),
    compiled with impactsim's own options."""
    import jax
    import jax.numpy as jnp
    from bench_impact import _draws

    import impactsim as im
    from impactsim._compile import compiler

    params = im.Params()

    def forward(vt, v):
        return im.impact(params.replace(Vt=vt), v)

    def jac3(vt, v):
        def v_out(eps, vt, delta):
            return im.impact(params.replace(eps=eps, Vt=vt, delta=delta), v).v_out

        return jax.jacfwd(v_out, argnums=(0, 1, 2))(params.eps, vt, params.delta)

    run = compiler.jit(jax.vmap(forward if program == "forward" else jac3))
    v_in, Vt = (jnp.asarray(x) for x in _draws(n))
    jax.block_until_ready(run(Vt, v_in))  # compiled before the profile
    return run, (Vt, v_in)


def split_iterations_and_rounds(run, draw, rounds: int) -> dict:
    """Per member: the time of one lockstep iteration of the step loop and of one round,
    from a wet, a dry and a masked batch of the same speeds timed alternately (medians);
    `run`, `draw`: the forward program and its inputs (`_program`)."""
    import time

    import jax
    import jax.numpy as jnp
    import numpy as np

    Vt, v_in = draw
    n = v_in.shape[0]
    wet = 0.01 + 0.98 * Vt  # the same draw moved into [0.01, 0.5]: a bridge in every impact
    batches = {"wet": (wet, v_in), "dry": (jnp.zeros(n), v_in), "masked": (wet, -v_in)}
    steps = {}
    for name, inputs in batches.items():
        out = jax.block_until_ready(run(*inputs))
        steps[name] = (int(out.num_steps.min()), int(out.num_steps.max()))
    times = {name: [] for name in batches}
    for _ in range(rounds):
        for name, inputs in batches.items():
            start = time.perf_counter()
            jax.block_until_ready(run(*inputs))
            times[name].append((time.perf_counter() - start) / n)
    # time - c = iterations a + rounds b: wet 3 rounds, dry 2; solved for each set of runs
    matrix = np.array([[steps["wet"][1], 3.0], [steps["dry"][1], 2.0]])
    solved = np.array(
        [
            np.linalg.solve(matrix, [t_wet - c, t_dry - c])
            for t_wet, t_dry, c in zip(times["wet"], times["dry"], times["masked"])
        ]
    )
    a, b = np.median(solved, axis=0)
    return dict(
        wet_s=float(np.median(times["wet"])),
        dry_s=float(np.median(times["dry"])),
        call_s=float(np.median(times["masked"])),
        iterations={name: steps[name][1] for name in ("wet", "dry")},
        uniform=steps["dry"][0] == steps["dry"][1],
        iteration_s=float(a),
        round_s=float(b),
        iteration_range_s=(float(solved[:, 0].min()), float(solved[:, 0].max())),
        round_range_s=(float(solved[:, 1].min()), float(solved[:, 1].max())),
    )


def kernel_times(trace_events) -> tuple[collections.Counter, collections.Counter]:
    """(calls, microseconds) per XLA kernel name in a perfetto trace's events."""
    calls, micros = collections.Counter(), collections.Counter()
    for event in trace_events:
        name = event.get("name", "")
        if event.get("ph") != "X" or name.startswith("$"):
            continue  # not a complete event, or a Python frame
        if any(word in name for word in ("Thunk", "Pjit", "Threadpool", "Execute")):
            continue  # the executor's own regions, around the kernels
        if re.fullmatch(r"(while|call|conditional)\.\d+", name):
            continue  # a loop or call: its kernels are recorded on their own
        calls[name] += 1
        micros[name] += event.get("dur", 0)
    return calls, micros


def step_loop(calls, micros, min_kernels: int = 20):
    """The step loop's kernels: of the call counts that at least `min_kernels` kernels
    share, the one whose kernels take the most time. (Not the largest count: in the jac3
    program the event location's Newton loop runs more often than the step loop, with
    fewer and cheaper kernels.) Returns (calls per kernel, {name: microseconds})."""
    shared, time_of = collections.Counter(), collections.Counter()
    for name, count in calls.items():
        shared[count] += 1
        time_of[count] += micros[name]
    counts = [c for c, k in shared.items() if k >= min_kernels]
    top = max(counts, key=lambda c: time_of[c], default=0)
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

    run, draw = _program(args.program, args.n)
    with tempfile.TemporaryDirectory() as folder:
        with jax.profiler.trace(folder, create_perfetto_trace=True):
            for _ in range(args.calls):
                jax.block_until_ready(run(*draw))
        (path,) = glob.glob(f"{folder}/**/perfetto_trace.json.gz", recursive=True)
        with gzip.open(path) as file:
            trace = json.load(file)
    events = trace["traceEvents"] if isinstance(trace, dict) else trace
    calls, micros = kernel_times(events)
    count, loop = step_loop(calls, micros)
    if count <= args.calls:  # nothing runs more than once a call
        print(f"{args.program}: no step loop among the kernels (XLA ran it as one kernel)")
    else:
        _print_shares(args, calls, micros, count, loop)
    if args.program != "forward":  # the split times the forward program
        run, draw = _program("forward", args.n)
    split = split_iterations_and_rounds(run, draw, args.rounds)
    wet, dry = split["iterations"]["wet"], split["iterations"]["dry"]
    a, b = split["iteration_s"] * 1e9, split["round_s"] * 1e9
    (a_low, a_high), (b_low, b_high) = (
        (low * 1e9, high * 1e9)
        for low, high in (split["iteration_range_s"], split["round_range_s"])
    )
    print(
        f"wall time per impact, wet {split['wet_s'] * 1e6:.2f} us ({wet} iterations, 3 rounds), "
        f"dry {split['dry_s'] * 1e6:.2f} us ({dry} iterations, 2 rounds), every member masked "
        f"{split['call_s'] * 1e6:.2f} us (the per-call cost)"
    )
    if a > 0 and b > 0 and split["uniform"]:
        print(
            f"one iteration {a:.0f} ns (runs: {a_low:.0f}-{a_high:.0f}), one round {b:.0f} ns "
            f"({b_low:.0f}-{b_high:.0f}) per member, medians: a round costs {b / a:.1f} "
            f"iterations; in the wet batch the rounds are "
            f"{100 * 3 * b / (split['wet_s'] * 1e9):.0f} % of the time, the per-call cost "
            f"{100 * split['call_s'] / split['wet_s']:.0f} %"
        )
    else:  # a small batch: per-call costs swamp the split, or the dry steps differ
        print("iterations and rounds not resolved at this batch size: use a larger --n")


def _print_shares(args, calls, micros, count, loop) -> None:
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


if __name__ == "__main__":
    main()
