"""Same-run A/B of two versions of impactsim: compile and per-impact time of jit(vmap(impact)).

One worker process per version (a checkout's folder, e.g. made by `git worktree add
/tmp/base HEAD~1`), each compiles the same batch of random impacts; then the driver asks them
for timing rounds in turn (A, B, A, B, ...), so both see the same machine load. The table
gives the median of the per-round ratios B/A and their range, of wall time and of CPU time
(all threads), and the ratio of each side's fastest round. Each version compiles with the
XLA options it gives its own programs (`impactsim.compiler_options()`, where it has them):

    python benchmarks/bench_ab.py /tmp/base . [--n 10000] [--rounds 7] [--program traced]

`--program`: Params closed over (`forward`, the default), every float field an input
(`traced`: a sweep over parameters, a fit), or with d v_out / d (eps, Vt, delta) (`jac3`,
the forward pass in the same program); that Jacobian alone, as a fit takes it
(`jac3-alone`); or the Jacobian of v_out and three losses (`jac3-losses`). The two versions'
v_out over the first 50 impacts are compared, and for these programs their Jacobians (the
largest difference relative to an entry). The compiled program's size (lines of optimized
HLO) is a load-free figure beside the compile time, and so is one step's work: the
instructions of the step loop (the largest while loop with none inside it: the machine's
lockstep loop of Dopri8 steps), counted inside the fusions it runs, each of which is a pass
over the batch.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import statistics
import subprocess
import sys

import numpy as np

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
program = sys.argv[3]
if program == "forward":  # Params closed over, Vt and v_in batched
    fn, x = (lambda vt, v: im.impact(p.replace(Vt=vt), v)), Vt
elif program == "traced":  # every float field an input, as a sweep over parameters has them
    import equinox as eqx
    dyn, static = eqx.partition(p.replace(Vt=0.1), eqx.is_array)
    x = jax.tree.map(lambda a: jnp.full((n,), a), dyn)
    x = eqx.tree_at(lambda d: d.Vt, x, Vt)
    fn = lambda d, v: im.impact(eqx.combine(d, static), v)
else:  # d v_out (and, for jac3-losses, d losses) / d (eps, Vt, delta)
    def fn(vt, v):
        def outputs(e, vt, d):
            r = im.impact(p.replace(eps=e, Vt=vt, delta=d), v)
            if program == "jac3-losses":
                return jnp.stack([r.v_out, r.loss_dry, r.loss_cap, r.loss_visc])
            return r.v_out
        jacobian = jax.jacfwd(outputs, argnums=(0, 1, 2))(p.eps, vt, p.delta)
        if program == "jac3":  # with the forward pass, in one program
            return im.impact(p.replace(Vt=vt), v), jacobian
        return jacobian
    x = Vt
f = jax.jit(jax.vmap(fn), compiler_options=options)
t = time.perf_counter(); low = f.lower(x, v); lower = time.perf_counter() - t
t = time.perf_counter(); run = low.compile(); compile = time.perf_counter() - t
out = run(x, v)
jac = []  # a Jacobian program's first 50 members' Jacobians, flattened, to compare
if program == "jac3":
    out, jac = out[0], out[1]
elif program.startswith("jac3-"):  # v_out to compare, from the forward pass (not timed)
    jac = out
    out = jax.jit(jax.vmap(lambda vt, vv: im.impact(p.replace(Vt=vt), vv)))(x, v)
if program.startswith("jac3"):
    jac = np.stack([np.asarray(d)[:50] for d in jax.tree.leaves(jac)], axis=-1).ravel().tolist()
hlo = run.as_text()
print(json.dumps(dict(lower=lower, compile=compile, v_out=np.asarray(out.v_out).tolist()[:50],
                      jac=jac,
                      steps=float(np.mean(out.num_steps)), path=im.__file__,
                      lines=hlo.count("\n"), hlo=hlo)), flush=True)
for line in sys.stdin:
    t, c = time.perf_counter(), time.process_time()
    jax.block_until_ready(run(x, v))
    dt, dc = time.perf_counter() - t, time.process_time() - c  # CPU time of all threads
    print(json.dumps(dict(us=dt / n * 1e6, cpu_us=dc / n * 1e6)), flush=True)
"""


def step_loop_instructions(hlo: str) -> int:
    """Instructions in the largest while-loop body of optimized HLO text `hlo` that holds
    no loop itself, those of the computations it calls (fusions) included."""
    bodies, current = {}, None
    for line in hlo.splitlines():
        head = re.match(r"^(?:ENTRY )?(%[\w.\-]+) ", line)
        if head and line.rstrip().endswith("{"):
            current = bodies.setdefault(head.group(1), [])
        elif line.startswith("}"):
            current = None
        elif current is not None:
            current.append(line)

    def walk(name):  # (instructions, holds a loop), through the computations called
        count, loops = 0, False
        for line in bodies.get(name, ()):
            count += 1
            loops |= " while(" in line
            called = re.search(r"calls=(%[\w.\-]+)", line)
            if called:
                inner, inner_loops = walk(called.group(1))
                count, loops = count + inner, loops | inner_loops
        return count, loops

    loop_bodies = re.findall(r" while\(.*?body=(%[\w.\-]+)", hlo)
    sizes = [n for n, loops in map(walk, loop_bodies) if not loops]
    return max(sizes, default=0)


def _start(path: str, n: int, program: str):
    env = {k: v for k, v in os.environ.items() if not k.startswith("IMPACTSIM_")}
    env["IMPACTSIM_CACHE_DIR"] = "off"  # both compile from scratch
    proc = subprocess.Popen(
        [sys.executable, "-c", WORKER, os.path.abspath(path), str(n), program],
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
    parser.add_argument(
        "--program",
        choices=("forward", "traced", "jac3", "jac3-alone", "jac3-losses"),
        default="forward",
        help="jit(vmap(impact)) with Params closed over (forward), with every float field "
        "an input (traced), or with d v_out / d (eps, Vt, delta) (jac3); that Jacobian "
        "alone, as a fit takes it (jac3-alone), or of v_out and three losses (jac3-losses)",
    )
    args = parser.parse_args()
    workers = {}
    for name, path in (("A", args.a), ("B", args.b)):  # one at a time: compiles don't overlap
        proc = _start(path, args.n, args.program)
        workers[name] = (proc, json.loads(proc.stdout.readline()))
    info = {k: v[1] for k, v in workers.items()}
    rounds, cpu = {"A": [], "B": []}, {"A": [], "B": []}
    for _ in range(args.rounds):
        for name in ("A", "B"):
            proc = workers[name][0]
            proc.stdin.write("go\n")
            proc.stdin.flush()
            timing = json.loads(proc.stdout.readline())
            rounds[name].append(timing["us"])
            cpu[name].append(timing["cpu_us"])
    for proc, _ in workers.values():
        proc.stdin.close()
        proc.wait()
    ratios = [b / a for a, b in zip(rounds["A"], rounds["B"])]
    cpu_ratios = [b / a for a, b in zip(cpu["A"], cpu["B"])]
    diff = max(abs(x - y) for x, y in zip(info["A"]["v_out"], info["B"]["v_out"]))
    jac_a, jac_b = (np.asarray(info[name]["jac"]) for name in ("A", "B"))
    for name in ("A", "B"):
        i = info[name]
        print(
            f"{name}: {i['path']}\n   trace+lower {i['lower']:.1f} s, XLA compile "
            f"{i['compile']:.1f} s ({i['lines']} lines of compiled HLO; step loop "
            f"{step_loop_instructions(i['hlo'])} instructions), "
            f"{statistics.median(rounds[name]):.1f} us/impact "
            f"(range {min(rounds[name]):.1f}-{max(rounds[name]):.1f}), CPU "
            f"{statistics.median(cpu[name]):.1f} us/impact, mean steps {i['steps']:.1f}"
        )
    print(
        f"B/A time per impact: median {statistics.median(ratios):.3f} "
        f"(range {min(ratios):.3f}-{max(ratios):.3f}, {args.rounds} alternating rounds); "
        f"max |v_out difference| over the first 50: {diff:.1e} m/s"
    )
    if jac_a.size:  # relative to each Jacobian entry, where it is not ~0 beside the largest
        big = np.abs(jac_a) > 1e-12 * np.abs(jac_a).max()
        worst = np.max(np.abs(jac_b - jac_a)[big] / np.abs(jac_a)[big])
        print(f"max relative Jacobian difference over the first 50: {worst:.1e}")
    # the least disturbed round of each side, and CPU time (which a waiting thread does not
    # accrue): the figures that the machine's load moves least
    print(
        f"B/A fastest rounds: {min(rounds['B']) / min(rounds['A']):.3f}; CPU time per impact: "
        f"median {statistics.median(cpu_ratios):.3f} (range {min(cpu_ratios):.3f}-"
        f"{max(cpu_ratios):.3f}), fastest rounds {min(cpu['B']) / min(cpu['A']):.3f}"
    )


if __name__ == "__main__":
    main()
