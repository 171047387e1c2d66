"""Same-run A/B of two versions of impactsim: compile and per-impact time of jit(vmap(impact)).

One worker process per version (a checkout's folder, e.g. made by `git worktree add
/tmp/base HEAD~1`), each compiles the same batch of random impacts; then the driver asks them
for timing rounds in turn (A, B, A, B, ...), so both see the same machine load. The table
gives the median of the per-round ratios B/A and their range. Each version compiles with the
XLA options it gives its own programs (`impactsim.compiler_options()`, where it has them):

    python benchmarks/bench_ab.py /tmp/base . [--n 10000] [--rounds 7]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys

WORKER = r"""
import json, sys, time
sys.path.insert(0, sys.argv[1])
import numpy as np, jax, jax.numpy as jnp
import impactsim as im
n = int(sys.argv[2])
p = im.Params()
rng = np.random.default_rng(0)
v = jnp.asarray(rng.uniform(0.05, 2.0, n)); Vt = jnp.asarray(rng.uniform(0.0, 0.5, n))
options = getattr(im, 'compiler_options', dict)() or None  # as the package compiles its own
f = jax.jit(jax.vmap(lambda vt, v: im.impact(p.replace(Vt=vt), v)), compiler_options=options)
t = time.perf_counter(); low = f.lower(Vt, v); lower = time.perf_counter() - t
t = time.perf_counter(); run = low.compile(); compile = time.perf_counter() - t
out = run(Vt, v)
print(json.dumps(dict(lower=lower, compile=compile, v_out=np.asarray(out.v_out).tolist()[:50],
                      steps=float(np.mean(out.num_steps)), path=im.__file__)), flush=True)
for line in sys.stdin:
    t = time.perf_counter(); jax.block_until_ready(run(Vt, v)); dt = time.perf_counter() - t
    print(json.dumps(dict(us=dt / n * 1e6)), flush=True)
"""


def _start(path: str, n: int):
    env = {k: v for k, v in os.environ.items() if not k.startswith("IMPACTSIM_")}
    env["IMPACTSIM_CACHE_DIR"] = "off"  # both compile from scratch
    proc = subprocess.Popen(
        [sys.executable, "-c", WORKER, os.path.abspath(path), str(n)],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
        env=env,
    )
    return proc


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("a", help="folder of version A (the baseline)")
    parser.add_argument("b", help="folder of version B")
    parser.add_argument("--n", type=int, default=10_000)
    parser.add_argument("--rounds", type=int, default=7)
    args = parser.parse_args()
    workers = {}
    for name, path in (("A", args.a), ("B", args.b)):  # one at a time: compiles don't overlap
        proc = _start(path, args.n)
        workers[name] = (proc, json.loads(proc.stdout.readline()))
    info = {k: v[1] for k, v in workers.items()}
    rounds = {"A": [], "B": []}
    for _ in range(args.rounds):
        for name in ("A", "B"):
            proc = workers[name][0]
            proc.stdin.write("go\n")
            proc.stdin.flush()
            rounds[name].append(json.loads(proc.stdout.readline())["us"])
    for proc, _ in workers.values():
        proc.stdin.close()
        proc.wait()
    ratios = [b / a for a, b in zip(rounds["A"], rounds["B"])]
    diff = max(abs(x - y) for x, y in zip(info["A"]["v_out"], info["B"]["v_out"]))
    for name in ("A", "B"):
        i = info[name]
        print(
            f"{name}: {i['path']}\n   trace+lower {i['lower']:.1f} s, XLA compile "
            f"{i['compile']:.1f} s, {statistics.median(rounds[name]):.1f} us/impact "
            f"(range {min(rounds[name]):.1f}-{max(rounds[name]):.1f}), mean steps {i['steps']:.1f}"
        )
    print(
        f"B/A time per impact: median {statistics.median(ratios):.3f} "
        f"(range {min(ratios):.3f}-{max(ratios):.3f}, {args.rounds} alternating rounds); "
        f"max |v_out difference| over the first 50: {diff:.1e} m/s"
    )


if __name__ == "__main__":
    main()
