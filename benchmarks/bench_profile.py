"""Where the time of the machine's step loop goes, kernel by kernel: a profile of
`jit(vmap(impact))` (or of its Jacobian over eps, Vt and delta).

JAX's profiler records every XLA kernel the program runs. The step loop's kernels are those
run once per iteration (the largest count that at least 20 kernels share); the table gives
their share of the loop's time by kind (XLA names a fusion by its leading operations:
`multiply_add_fusion` are mostly stage sums, `multiply_divide_fusion` the force law,
`select_select_fusion` the carries chosen per member, `bitcast_concatenate_fusion` a stage's
field assembled) and the costliest kernels, per iteration. Shares are taken in one run, so
the machine's load moves them less than it moves seconds.

    python benchmarks/bench_profile.py [--n 4096] [--program forward|jac3] [--calls 3]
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


if __name__ == "__main__":
    main()
