"""Throughput of `jit(vmap(impact))` against scipy's solve_ivp, impact by impact.

Both integrate the same physics (impactsim.reference is an independent numpy/scipy model)
at the same tolerances, with events, for random impact speeds and bridge volumes. The
machines are shared and their speed drifts by 2x within minutes, so the two are timed in
alternating rounds (one JAX batch, then a slice of the scipy loop), and the table gives the
median of the per-round ratios with their range. Load moves the wall-clock ratio by 2x (XLA's
threads and scipy's one Python thread suffer differently), so two more figures come with it:

- the ratio of CPU (process) times, both sides (XLA may use both cores for one device);
- the solver's overhead, free of load: the time per impact over its floor, the number of
  right-hand-side evaluations it makes (12 new Dopri8 stages per step, accepted or not)
  times the time of one vmapped evaluation of the machine's force law over the same batch,
  timed in the same rounds. Event location's evaluations are left out of the floor, so the
  overhead is an upper bound.

    python benchmarks/bench_impact.py [--n 10000] [--n-scipy 200] [--rounds 5] [--devices 2]

`--devices D` also times the batch split over D forced host devices (one per core); it
must be set before JAX starts, so the script re-executes itself with XLA_FLAGS for it.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

import numpy as np


def _time(fn, repeats):
    best = np.inf
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - start)
    return best


def _timed(fn):
    """(wall, CPU) seconds of one call."""
    wall, cpu = time.perf_counter(), time.process_time()
    fn()
    return time.perf_counter() - wall, time.process_time() - cpu


STAGES_PER_STEP = 12  # Dopri8: 13 stages, the first carried over from the step before
FIELD_REPEATS = 50


def _field_evaluation(n: int):
    """One vmapped evaluation of the machine's force law, per member: a `fori_loop` of
    FIELD_REPEATS evaluations over n contact states, each member with its own phase and
    length scale (so nothing folds at compile time)."""
    import jax
    import jax.numpy as jnp

    import impactsim as im
    from impactsim._compile import compiler
    from impactsim._model import laws, machine_field

    coef = laws.Coefficients.from_params(im.Params())

    def one(y, scale):
        args = (machine_field._switches(machine_field.IN_CONTACT + 0 * scale.astype(int),
                                        1e-5 * scale, 0.5, coef, True), coef)  # fmt: skip

        def body(_, y):  # feeds the result back: each evaluation depends on the last
            return y + 1e-30 * machine_field._field(y, args)

        return jax.lax.fori_loop(0, FIELD_REPEATS, body, y)

    run = compiler.jit(jax.vmap(one))
    y0 = jnp.tile(jnp.asarray([-0.1, -1.0, 0, 0, 0, 0, 0.1]), (n, 1))
    scale = jnp.linspace(0.5, 1.5, n)
    y0 = y0 * scale[:, None]
    jax.block_until_ready(run(y0, scale))
    return lambda: jax.block_until_ready(run(y0, scale))


def _draws(n, seed=0):
    rng = np.random.default_rng(seed)
    return rng.uniform(0.05, 2.0, n), rng.uniform(0.0, 0.5, n)


def _scipy_cases(n: int):
    import impactsim as im

    from scipy_reference import impact_reference

    params = im.Params()
    alpha = float(params.alpha)  # the same inversion, computed once
    v_in, Vt = _draws(n, seed=1)
    cases = [(params.replace(Vt=float(vt)), float(v)) for v, vt in zip(v_in, Vt)]
    impact_reference(*cases[0], alpha=alpha)  # warm imports

    def run(chunk):
        start = time.perf_counter()
        for p, v in chunk:
            impact_reference(p, v, alpha=alpha)
        return (time.perf_counter() - start) / len(chunk)

    return cases, run


def measure_jax(n: int, devices: int, n_scipy: int, rounds: int) -> dict:
    import jax
    import jax.numpy as jnp
    from jax.sharding import Mesh, NamedSharding, PartitionSpec

    import impactsim as im
    from impactsim._compile import compiler  # impactsim's own compile options

    params = im.Params()
    v_in, Vt = (jnp.asarray(x) for x in _draws(n))

    def one(Vt, v):
        return im.impact(params.replace(Vt=Vt), v)

    batched = compiler.jit(jax.vmap(one))
    out = {}
    if devices > 1:
        mesh = Mesh(np.array(jax.devices()[:devices]), ("batch",))
        sharding = NamedSharding(mesh, PartitionSpec("batch"))
        v_in, Vt = jax.device_put(v_in, sharding), jax.device_put(Vt, sharding)
    start = time.perf_counter()
    result = jax.block_until_ready(batched(Vt, v_in))
    out["compile_s"] = time.perf_counter() - start
    # alternate: one batch, then a slice of the scipy loop; the ratio of each pair
    cases, run_scipy = _scipy_cases(n_scipy)
    per_round = len(cases) // rounds
    field = _field_evaluation(n) if devices == 1 else None
    jax_s, jax_cpu, scipy_s, scipy_cpu, field_s = [], [], [], [], []
    for r in range(rounds):
        wall, cpu = _timed(lambda: jax.block_until_ready(batched(Vt, v_in)))
        jax_s.append(wall / n)
        jax_cpu.append(cpu / n)
        chunk = cases[r * per_round : (r + 1) * per_round]
        cpu = time.process_time()
        scipy_s.append(run_scipy(chunk))
        scipy_cpu.append((time.process_time() - cpu) / len(chunk))
        if field is not None:
            field_s.append(_timed(field)[0] / (n * FIELD_REPEATS))
    out["per_impact_s"] = float(np.median(jax_s))
    out["scipy_per_impact_s"] = float(np.median(scipy_s))
    out["ratios"] = [s / j for s, j in zip(scipy_s, jax_s)]
    out["cpu_ratios"] = [s / j for s, j in zip(scipy_cpu, jax_cpu)]
    out["cpu_per_impact_s"] = float(np.median(jax_cpu))
    out["scipy_cpu_per_impact_s"] = float(np.median(scipy_cpu))
    out["stuck"] = int(result.stuck.sum())
    out["steps_mean"] = steps = float(result.num_steps.mean())
    if field is not None:
        out["field_s"] = float(np.median(field_s))
        out["overheads"] = [j / (steps * STAGES_PER_STEP * f) for j, f in zip(jax_s, field_s)]
    out["steps_max"] = int(result.num_steps.max())
    out["max_ledger"] = float(jnp.max(jnp.abs(result.ledger_residual)))
    if devices == 1:
        # forward-mode Jacobian of v_out w.r.t. every float field but h_film, per impact:
        # the batch has no film, where the film's derivative is one-sided, and a traced
        # h_film would put the stiff creep (`machine.may_creep`) into the program
        def jac_one(Vt, v):
            p = params.replace(Vt=Vt)
            fields = {k: x for k, x in p.float_fields().items() if k != "h_film"}
            return jax.jacfwd(lambda f: im.impact(p.replace(**f), v).v_out)(fields)

        # ... and w.r.t. the three a fit frees (the other fields' tangents are zero)
        def jac_three(Vt, v):
            def v_out(eps, Vt, delta):
                return im.impact(params.replace(eps=eps, Vt=Vt, delta=delta), v).v_out

            return jax.jacfwd(v_out, argnums=(0, 1, 2))(params.eps, Vt, params.delta)

        m = min(n, 2000)
        jac = compiler.jit(jax.vmap(jac_one))
        jax.block_until_ready(jac(Vt[:m], v_in[:m]))
        jac3 = compiler.jit(jax.vmap(jac_three))
        jax.block_until_ready(jac3(Vt[:m], v_in[:m]))
        fwd = compiler.jit(jax.vmap(one))
        jax.block_until_ready(fwd(Vt[:m], v_in[:m]))
        # in alternating rounds, as the rest: the ratio of each round, its median and range
        over_all, over_three = [], []
        for _ in range(rounds):
            t_fwd = _time(lambda: jax.block_until_ready(fwd(Vt[:m], v_in[:m])), 1)
            t_jac = _time(lambda: jax.block_until_ready(jac(Vt[:m], v_in[:m])), 1)
            t_jac3 = _time(lambda: jax.block_until_ready(jac3(Vt[:m], v_in[:m])), 1)
            over_all.append(t_jac / t_fwd)
            over_three.append(t_jac3 / t_fwd)
        out["jacfwd_over_forward"] = over_all
        out["jacfwd3_over_forward"] = over_three
        out["jacfwd_batch"] = m
        out["jacfwd_inputs"] = len(im.Params().float_fields()) - 1
    return out


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=10_000, help="impacts in the JAX batch")
    parser.add_argument("--n-scipy", type=int, default=200, help="impacts through scipy")
    parser.add_argument("--rounds", type=int, default=5, help="alternating timing rounds")
    parser.add_argument("--devices", type=int, default=2, help="also time on D host devices")
    parser.add_argument("--child", type=int, default=0, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        print(json.dumps(measure_jax(args.n, args.child, args.n_scipy, args.rounds)))
        return

    runs = {}
    for devices in sorted({1, args.devices}):
        env = dict(os.environ)
        if devices > 1:
            flag = f"--xla_force_host_platform_device_count={devices}"
            env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "") + " " + flag).strip()
        proc = subprocess.run(
            [
                sys.executable,
                __file__,
                *("--n", str(args.n), "--n-scipy", str(args.n_scipy)),
                *("--rounds", str(args.rounds), "--child", str(devices)),
            ],
            env=env,
            capture_output=True,
            text=True,
            check=True,
        )
        runs[devices] = json.loads(proc.stdout.strip().splitlines()[-1])

    print(f"impacts: {args.n} (JAX batch), {args.n_scipy} (scipy loop); v_in in [0.05, 2] m/s,")
    print("Vt in [0, 0.5], defaults otherwise; rtol = atol = 1e-10 in both;")
    print(f"{args.rounds} alternating rounds per row: medians, and the range of the ratios\n")
    print(f"{'method':<34}{'per impact':>12}{'scipy same run':>16}{'ratio':>8}{'range':>14}")
    for devices, run in runs.items():
        label = f"jit(vmap(impact)), {devices} device" + ("s" if devices > 1 else "")
        ratios = run["ratios"]
        print(
            f"{label:<34}{run['per_impact_s'] * 1e6:>9.1f} us"
            f"{run['scipy_per_impact_s'] * 1e6:>13.0f} us{np.median(ratios):>8.0f}"
            f"{min(ratios):>7.0f}-{max(ratios):<6.0f}"
        )
    one = runs[1]
    cpu = one["cpu_ratios"]
    print(
        f"\nCPU time, 1 device: {one['cpu_per_impact_s'] * 1e6:.1f} us per impact against scipy "
        f"{one['scipy_cpu_per_impact_s'] * 1e6:.0f} us: ratio {np.median(cpu):.0f} "
        f"(range {min(cpu):.0f}-{max(cpu):.0f})"
    )
    over = one["overheads"]
    print(
        f"solver overhead (load-free): {np.median(over):.2f}x its floor of "
        f"{one['steps_mean']:.1f} steps x {STAGES_PER_STEP} evaluations x "
        f"{one['field_s'] * 1e9:.1f} ns per vmapped evaluation (range {min(over):.2f}-"
        f"{max(over):.2f})"
    )
    print(f"jit compile time (batch of {args.n}): {one['compile_s']:.1f} s")
    every, three = one["jacfwd_over_forward"], one["jacfwd3_over_forward"]
    print(
        f"jacfwd of v_out w.r.t. {one['jacfwd_inputs']} float fields (all but h_film), over "
        f"the forward pass: {np.median(every):.1f}x (range {min(every):.1f}-{max(every):.1f}); "
        f"w.r.t. eps, Vt, delta: {np.median(three):.1f}x (range {min(three):.1f}-"
        f"{max(three):.1f}), {args.rounds} alternating rounds of {one['jacfwd_batch']} impacts"
    )
    print(f"captured in the batch: {one['stuck']}; max |ledger residual|: {one['max_ledger']:.1e}")
    print(
        f"solver steps per impact, all phases: mean {one['steps_mean']:.1f}, max {one['steps_max']}"
    )


if __name__ == "__main__":
    main()
