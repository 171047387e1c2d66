"""How many valid parameter sets an impact finishes: a seeded draw over wide physical ranges.

All sets go through one `jax.jit(jax.vmap(impact))` program (the parameters as inputs,
`throw=False`, in chunks); the table counts the result codes, with and without a liquid
film and among the films that creep (`phases.creeps`: the stiff integrator's), the solver
steps, and the energy ledger's residual: over E_in, and over the largest energy in the
balance (a fine grain's bridge can do far more work than E_in when it pulls the grain into
the plate; the ledger is only as exact as its largest term).
The ranges (log-uniform unless stated): R 10 um-10 mm, rho 500-20000 kg/m^3, E_star
1e7-4e11 Pa, eps 0.05-1, gamma 0.005-0.5 N/m, theta 0-1.5 rad (uniform), Vt 0 (a fifth) or
1e-4-2, eta 1e-4-1 Pa s, delta 1 nm-100 um, h_film 0 (half) or 0.1-100 um, v_in 1 mm/s-20 m/s.

    python benchmarks/bench_random_params.py [--n 10000] [--seed 0]
        [--reference 200 [--reference-limit 600]] [--accuracy 2000] [--stiff-cost]
        [--gradients 500]
        [--geometry sphere-plate|sphere-sphere] [--stokes [PNG]]

`--reference K`: K of the film cases against scipy's Radau (a stiff method, for the approach
through the film; DOP853 for the other phases) at rtol = atol = 1e-12, a hundred times
tighter than the model's (at the same tolerance the reference's capture times were the less
exact: 1.8e-5 off, against 1e-8 for the model's), one process per core, each case printed
as it ends (`--reference-limit`: seconds a case may take). `--stiff-cost`: a batch of 10^4
impacts without a film, timed beside the same batch with 1 % of it replaced by creeping
grains (medians of 3). `--accuracy K`: K film cases against the model itself at
rtol = atol = 1e-13 (the solver's own error at the default tolerance). `--gradients K`:
the derivative of every output along one direction that moves every field and v_in at
once (forward mode), for K sets, all finite?
`--stokes [PNG]`: eps_wet against the Stokes number 0.1-10^4 through a film in one batch
(and its plot).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

FIELDS = ("R", "rho", "E_star", "eps", "gamma", "theta", "Vt", "eta", "delta", "h_film")
OUTPUTS = ("E_out", "loss_dry", "loss_cap", "loss_visc", "loss_air", "t_end", "v_out")


def draw(n: int, seed: int) -> tuple[dict, np.ndarray]:
    rng = np.random.default_rng(seed)

    def log_uniform(lo, hi):
        return np.exp(rng.uniform(np.log(lo), np.log(hi), n))

    fields = dict(
        R=log_uniform(1e-5, 1e-2),
        rho=log_uniform(500, 2e4),
        E_star=log_uniform(1e7, 4e11),
        eps=log_uniform(0.05, 1),
        gamma=log_uniform(5e-3, 0.5),
        theta=rng.uniform(0, 1.5, n),
        Vt=np.where(rng.uniform(size=n) < 0.2, 0.0, log_uniform(1e-4, 2)),
        eta=log_uniform(1e-4, 1),
        delta=log_uniform(1e-9, 1e-4),
        h_film=np.where(rng.uniform(size=n) < 0.5, 0.0, log_uniform(1e-7, 1e-4)),
    )
    return fields, log_uniform(1e-3, 20)


# a fixed direction in log-parameters (every field and v_in moved at once, by different
# amounts and signs): a derivative of any output that is NaN or inf with respect to any
# of them makes this directional derivative NaN or inf too
DIRECTION = dict(
    zip(FIELDS + ("v_in",), (0.9, -0.7, 0.3, 0.5, -0.4, 0.6, 0.8, -0.5, 0.7, 0.4, -0.6))
)


def run_batch(
    fields: dict,
    speeds: np.ndarray,
    chunk: int = 2000,
    geometry: str = "sphere-plate",
    directional: bool = False,
    tol: float | None = None,
) -> dict:
    """Every set through one vmapped program: a dict of numpy arrays (outputs, code, creep);
    `directional`: also `d_<output>`, each output's derivative along `DIRECTION` (d ln p
    for every field and v_in at once, forward mode), in the same program."""
    import jax
    import jax.numpy as jnp

    import impactsim as im
    from impactsim._core.results import code_of
    from impactsim._model.impact import V_FLOOR
    from impactsim._model.laws import Coefficients
    from impactsim._model.phases import creeps

    def one(f, v):
        params = im.Params(geometry=geometry, **f)
        out = im.impact(params, v, throw=False, rtol=tol, atol=tol)
        creeping = creeps(Coefficients.from_params(params), params.h_film, V_FLOOR * v)
        values = {k: getattr(out, k) for k in OUTPUTS + ("E_in", "num_steps", "stuck")}
        return dict(values, code=code_of(out.result), creeps=creeping)

    def with_derivatives(f, v):
        def floats(log_scale):  # the outputs at p * exp(log_scale * DIRECTION)
            moved = {k: f[k] * jnp.exp(log_scale * DIRECTION[k]) for k in FIELDS}
            out = one(moved, v * jnp.exp(log_scale * DIRECTION["v_in"]))
            return {k: out[k] for k in OUTPUTS}, out

        _, along, out = jax.jvp(floats, (0.0,), (1.0,), has_aux=True)
        return dict(out, **{f"d_{k}": along[k] for k in OUTPUTS})

    program = jax.jit(jax.vmap(with_derivatives if directional else one))
    n = len(speeds)
    parts = []
    for start in range(0, n, chunk):
        idx = np.arange(start, min(start + chunk, n))
        idx = np.pad(idx, (0, chunk - len(idx)), mode="edge")  # one program for every chunk
        batch = {k: jnp.asarray(fields[k][idx]) for k in FIELDS}
        parts.append(jax.tree.map(np.asarray, program(batch, jnp.asarray(speeds[idx]))))
    out = {k: np.concatenate([p[k] for p in parts])[:n] for k in parts[0]}
    terms = np.stack([np.abs(out[k]) for k in ("E_in", "E_out") + OUTPUTS[1:5]])
    residual = out["E_in"] - out["E_out"] - sum(out[k] for k in OUTPUTS[1:5])
    out["ledger_E_in"] = np.abs(residual) / out["E_in"]
    out["ledger_largest"] = np.abs(residual) / terms.max(axis=0)
    return out


def report(fields: dict, out: dict, elapsed: float, seed: int) -> None:
    from impactsim._core.results import message_of

    n = len(out["code"])
    film = fields["h_film"] > 0
    creeps = out["creeps"]
    ok = out["code"] == 0
    print(
        f"{n} parameter sets (seed {seed}), {film.sum()} with a film, {creeps.sum()} of them "
        f"creeping: {elapsed:.1f} s"
    )
    print(f"  {'result':<62}{'all':>7}{'film':>7}{'creep':>7}")
    for code in np.unique(out["code"]):
        name = message_of(code) or "successful"
        m = out["code"] == code
        print(f"  {name[:60]:<62}{m.sum():>7}{(m & film).sum():>7}{(m & creeps).sum():>7}")
    finite = np.all([np.isfinite(out[k]) for k in OUTPUTS], axis=0)
    print(f"  finished with a non-finite output: {(ok & ~finite).sum()}")
    for key, label in (("ledger_E_in", "E_in"), ("ledger_largest", "the largest energy term")):
        led = out[key][ok]
        print(
            f"  ledger residual over {label}: max {led.max():.1e}, "
            f"> 1e-8: {(led > 1e-8).sum()}, > 1e-9: {(led > 1e-9).sum()}"
        )
    over_E_in = ok & (out["ledger_E_in"] > 1e-8)
    if over_E_in.any():
        ratio = out["ledger_E_in"][over_E_in] / out["ledger_largest"][over_E_in]
        print(
            f"  where it is open past 1e-8 of E_in, the largest term is {ratio.min():.1e} to "
            f"{ratio.max():.1e} E_in"
        )
    open_sets = np.where(ok & (out["ledger_largest"] > 1e-8))[0]
    print(f"  sets whose ledger is open past 1e-8 of its largest term: {open_sets[:20].tolist()}")
    failed = np.where(~ok)[0]
    print(f"  sets that failed: {failed[:20].tolist()}")
    steps = out["num_steps"]
    for name, m in (("no film", ~film), ("film, explicit", film & ~creeps), ("creeping", creeps)):
        if m.any():
            print(f"  steps, {name}: mean {steps[m].mean():.0f}, max {steps[m].max():.0f}")


def _reference_case(case):
    """One film case through scipy (in a worker process): Radau, BDF where Radau finds no
    event; None where both fail or the case takes longer than its time limit."""
    import signal

    import impactsim as im

    from scipy_reference import impact_reference

    i, values, v_in, limit = case

    def out_of_time(signum, frame):
        raise TimeoutError

    signal.signal(signal.SIGALRM, out_of_time)
    start = time.perf_counter()
    params = im.Params(**values)
    ref, method = None, None
    signal.alarm(limit)
    try:
        for method in ("Radau", "BDF"):
            try:
                ref = impact_reference(params, v_in, rtol=1e-12, atol=1e-12, method=method)
                break
            except RuntimeError:
                continue
    except TimeoutError:
        method = "timeout"
    finally:
        signal.alarm(0)
    return i, ref, method, time.perf_counter() - start


def compare_with_radau(fields, speeds, out, k: int, limit: int = 600) -> None:
    """The first k film cases against scipy's Radau (BDF where Radau fails: the reference
    finds no event), in as many processes as there are cores, printing each case as it
    ends; cases where both fail or that run past `limit` seconds are counted, not compared."""
    import multiprocessing
    import os
    from concurrent.futures import ProcessPoolExecutor, as_completed

    film = np.where(fields["h_film"] > 0)[0][:k]
    cases = [
        (int(i), {f: float(fields[f][i]) for f in FIELDS}, float(speeds[i]), limit) for i in film
    ]
    worst = {key: 0.0 for key in OUTPUTS}
    over, failed, timed_out, fallback = [], [], [], 0
    start = time.perf_counter()
    # spawned, not forked: the parent has started JAX's threads
    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=os.cpu_count(), mp_context=context) as pool:
        futures = [pool.submit(_reference_case, case) for case in cases]
        for done, future in enumerate(as_completed(futures), 1):
            i, ref, method, seconds = future.result()
            if ref is None:
                (timed_out if method == "timeout" else failed).append(i)
                print(f"  [{done}/{len(cases)}] set {i}: no reference ({method}), {seconds:.0f} s")
                continue
            fallback += method == "BDF"
            case = 0.0
            for key in OUTPUTS:
                scale = {"t_end": abs(ref["t_end"]), "v_out": speeds[i]}.get(key, ref["E_in"])
                difference = abs(float(out[key][i]) - ref[key]) / scale
                worst[key] = max(worst[key], difference)
                case = max(case, difference)
            if case > 1e-6:
                over.append(i)
            kind = "creeps" if out["creeps"][i] else "explicit"
            print(
                f"  [{done}/{len(cases)}] set {i} ({kind}, {method}): largest difference "
                f"{case:.1e}, {seconds:.0f} s",
                flush=True,
            )
    print(
        f"{len(film)} film cases against scipy Radau (rtol = atol = 1e-12; BDF for {fallback} "
        f"where Radau found no event), {time.perf_counter() - start:.0f} s; the largest "
        "difference, over E_in (energies), v_in (v_out) and t_end:"
    )
    print("  " + ", ".join(f"{key} {value:.1e}" for key, value in worst.items()))
    print(
        f"  cases over 1e-6: {len(over)} {over[:10]}; both references failed: {failed[:10]}; "
        f"past {limit} s: {timed_out[:10]}"
    )


def stiff_cost(rounds: int = 3) -> None:
    """10^4 impacts without a film; the same with 1 % of them through a film that does not
    creep (eta 1 mPa s, the explicit integrator); and with those 1 % creeping (eta 0.27 Pa s,
    the stiff integrator). Medians of `rounds`, alternating."""
    import statistics

    import jax
    import jax.numpy as jnp

    import impactsim as im
    from impactsim._core.results import code_of

    n = 10_000
    rng = np.random.default_rng(1)
    base = {k: np.full(n, float(getattr(im.Params(), k))) for k in FIELDS}
    base["Vt"] = rng.uniform(0.0, 0.5, n)
    speeds = rng.uniform(0.05, 2.0, n)
    pick = rng.choice(n, n // 100, replace=False)
    delta = rng.uniform(1e-6, 3e-6, len(pick))
    batches = {"without a film": base}
    for name, eta in (("1 % through a film, explicit", 1e-3), ("1 % creeping, stiff", 0.27)):
        fields = dict(base, **{k: base[k].copy() for k in ("eta", "h_film", "delta")})
        fields["eta"][pick], fields["h_film"][pick], fields["delta"][pick] = eta, 84e-6, delta
        batches[name] = fields
    program = jax.jit(jax.vmap(lambda f, v: im.impact(im.Params(**f), v, throw=False)))
    inputs = {name: {k: jnp.asarray(f[k]) for k in FIELDS} for name, f in batches.items()}
    v = jnp.asarray(speeds)
    times = {name: [] for name in batches}
    for name, batch in inputs.items():
        out = jax.block_until_ready(program(batch, v))  # compiled once, for all three
        failed = int(np.sum(np.asarray(code_of(out.result)) != 0))
        steps = np.asarray(out.num_steps)
        print(
            f"  {name}: mean steps {steps.mean():.1f}, max {steps.max()}, failed {failed}",
            flush=True,
        )
    for _ in range(rounds):
        for name, batch in inputs.items():
            start = time.perf_counter()
            jax.block_until_ready(program(batch, v))
            times[name].append(time.perf_counter() - start)
    median = {name: statistics.median(t) for name, t in times.items()}
    for name, t in median.items():
        print(f"  {name}: {t:.3f} s per 10^4")
    creeping = median["1 % creeping, stiff"]
    print(
        f"  cost ratio, 1 % creeping / none: {creeping / median['without a film']:.2f}; "
        f"/ the same 1 % through a film that does not creep: "
        f"{creeping / median['1 % through a film, explicit']:.2f}"
    )


def accuracy(fields, speeds, out, k: int, tol: float = 1e-13) -> None:
    """The first k film cases against the model itself at rtol = atol = `tol`: the
    solver's own error at the default tolerance, over the largest energy term."""
    film = np.where(fields["h_film"] > 0)[0][:k]
    tight = run_batch({f: fields[f][film] for f in FIELDS}, speeds[film], tol=tol)
    energies = [key for key in OUTPUTS if key == "E_out" or key.startswith("loss_")]
    largest = np.max([np.abs(tight[key]) for key in ["E_in", *energies]], axis=0)
    error = np.max([np.abs(out[key][film] - tight[key]) / largest for key in energies], axis=0)
    creeping = tight["creeps"].astype(bool)
    print(
        f"{len(film)} film cases against the model at rtol = atol = {tol:g}: energies over "
        "their largest term, median / 99th percentile / max "
        + " / ".join(f"{x:.1e}" for x in np.percentile(error, [50, 99, 100]))
        + f"; over 1e-9: {np.sum(error > 1e-9)} ({np.sum(error[creeping] > 1e-9)} creeping)"
    )


def gradients(fields, speeds, k: int) -> None:
    """The first `k` sets again, each output with its derivative along `DIRECTION`: a NaN
    or inf in any derivative by any field or v_in shows up there."""
    idx = np.arange(min(k, len(speeds)))
    start = time.perf_counter()
    out = run_batch({key: fields[key][idx] for key in FIELDS}, speeds[idx], directional=True)
    elapsed = time.perf_counter() - start
    bad = ~np.all([np.isfinite(out[f"d_{key}"]) for key in OUTPUTS], axis=0)
    print(
        f"{len(idx)} sets, d(outputs) along a direction moving every field and v_in: "
        f"{bad.sum()} not finite ({elapsed:.0f} s, compilation included)"
    )


def stokes_line(n: int = 64, v_in: float = 0.5, h_film: float = 50e-6, Vt: float = 0.05):
    """A 1 mm glass bead at v_in through a film of h_film, with eta set for Stokes numbers
    St = m v_in / (6 pi eta R^2) log-spaced from 0.1 to 10^4 (Gondret et al. 2002's St):
    the viscous regime from the overdamped creep (stiff) to nearly dry. Returns (fields,
    speeds, St)."""
    import impactsim as im

    p = im.Params(h_film=h_film, Vt=Vt)
    St = np.logspace(-1, 4, n)
    fields = {k: np.full(n, float(getattr(p, k))) for k in FIELDS}
    fields["eta"] = float(p.m) * v_in / (6 * np.pi * float(p.R) ** 2 * St)
    return fields, np.full(n, v_in), St


def stokes(plot: str | None) -> None:
    """eps_wet = v_out / v_in against St through a film, in one batch."""
    fields, speeds, St = stokes_line()
    start = time.perf_counter()
    out = run_batch(fields, speeds, chunk=len(St))
    eps_wet = out["v_out"] / speeds
    print(
        f"eps_wet against St through a {fields['h_film'][0] * 1e6:.0f} um film, 1 mm glass at "
        f"{speeds[0]} m/s, Vt = {fields['Vt'][0]}: {len(St)} impacts, "
        f"{time.perf_counter() - start:.1f} s; failed {(out['code'] != 0).sum()}, "
        f"creeping {out['creeps'].sum()}, captured {out['stuck'].sum()}, ledger over its "
        f"largest term max {out['ledger_largest'].max():.1e}"
    )
    print(f"  {'St':>10}{'eta [Pa s]':>12}{'eps_wet':>10}{'steps':>7}  path")
    for i in range(0, len(St), max(1, len(St) // 16)):
        path = "stiff" if out["creeps"][i] else "explicit"
        print(
            f"  {St[i]:>10.3g}{fields['eta'][i]:>12.3g}{eps_wet[i]:>10.4f}"
            f"{out['num_steps'][i]:>7}  {path}{' (captured)' if out['stuck'][i] else ''}"
        )
    if plot:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(6, 4))
        creep = out["creeps"].astype(bool)
        ax.semilogx(St, eps_wet, "-", color="0.6", lw=1)
        ax.semilogx(St[creep], eps_wet[creep], "o", ms=3, label="stiff integrator (creep)")
        ax.semilogx(St[~creep], eps_wet[~creep], "s", ms=3, label="explicit integrator")
        ax.set_xlabel("Stokes number St = m v_in / (6 pi eta R^2)")
        ax.set_ylabel("wet restitution eps_wet = v_out / v_in")
        ax.set_title("1 mm glass bead, 50 um film, v_in = 0.5 m/s (model)")
        ax.legend()
        fig.tight_layout()
        fig.savefig(plot, dpi=120)
        print(f"  plot: {plot}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=10_000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--reference", type=int, default=0, metavar="K")
    parser.add_argument("--reference-limit", type=int, default=600, metavar="SECONDS")
    parser.add_argument("--stiff-cost", action="store_true")
    parser.add_argument("--gradients", type=int, default=0, metavar="K")
    parser.add_argument("--accuracy", type=int, default=0, metavar="K")
    parser.add_argument("--stokes", nargs="?", const="", default=None, metavar="PNG")
    parser.add_argument(
        "--geometry", default="sphere-plate", choices=("sphere-plate", "sphere-sphere")
    )
    args = parser.parse_args()
    fields, speeds = draw(args.n, args.seed)
    start = time.perf_counter()
    out = run_batch(fields, speeds, chunk=min(2000, args.n), geometry=args.geometry)
    print(args.geometry, end=": ")
    report(fields, out, time.perf_counter() - start, args.seed)
    if args.reference:
        compare_with_radau(fields, speeds, out, args.reference, args.reference_limit)
    if args.accuracy:
        accuracy(fields, speeds, out, args.accuracy)
    if args.gradients:
        gradients(fields, speeds, args.gradients)
    if args.stiff_cost:
        stiff_cost()
    if args.stokes is not None:
        stokes(args.stokes or None)


if __name__ == "__main__":
    main()
