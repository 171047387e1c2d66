"""Time to a converged fit: `fit_return_map` against scipy least_squares over the scipy model.

A 15-point SYNTHETIC return map (the paper-like water case of fits/, with the Vt prior), eps,
Vt and delta free from the same poor start (0.7, 0.1, 10 um), in the same coordinates
(logit eps, ln Vt, ln delta). impactsim: Levenberg-Marquardt (optimistix) on forward-mode
Jacobians through the JAX simulator, cold (a fresh process: compilation included) and warm
(the same process, a second data set). scipy: `least_squares` (method "lm", 2-point finite
differences) over `impactsim.reference` (solve_ivp, DOP853, events, the same tolerances),
run in the same process after the JAX fits.

    python benchmarks/bench_fit.py [--warm 5] [--scipy-evaluations N]

The cold fit runs with an empty compilation cache of its own; the warm fits load from it.
`--scipy-evaluations` caps scipy's model evaluations (a quick check that the script runs).
"""

from __future__ import annotations

import argparse
import atexit
import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
import time

import numpy as np

E_N = np.linspace(0.5e-6, 2.4e-6, 15)
SIGMA = 5e-9
START = dict(eps=0.7, Vt=0.1, delta=1e-5)
PRIOR = (0.25, 0.06)


def _data(seed):
    import impactsim as im

    E_next = np.asarray(im.return_map(im.Params(), E_N))
    rng = np.random.default_rng(seed)
    return im.ReturnMap(E_N, E_next + SIGMA * rng.standard_normal(len(E_N)), np.full(15, SIGMA))


def cold() -> None:
    """One fit in this (fresh) process; prints its time as JSON."""
    import impactsim as im
    from impactsim._inference.fitting import fit_return_map

    data = _data(0)  # the data's own simulation compiles return_map: not counted
    start = time.perf_counter()
    fit = fit_return_map(data, im.Params(**START), priors={"Vt": PRIOR}, profiles=())
    print(json.dumps({"cold_s": time.perf_counter() - start, "iterations": fit.iterations}))


def _reference_next(params, E_n, alpha):
    """E_{n+1} by the scipy model: Stokes fall (closed form, root by brentq), the
    solve_ivp impact, Stokes rise to the apex."""
    from scipy.optimize import brentq

    from impactsim._experiment.flight import phi1, phi2, stokes_apex_height

    from scipy_reference import impact_reference

    m, g = float(params.m), float(params.g)
    k = 6 * math.pi * float(params.eta_air) * float(params.R) / m
    apex = E_n / (m * g)
    height = apex - float(params.h_film)

    def gap(t):
        return height - g * t**2 * float(phi2(k * t, xp=np))

    t_fall = brentq(gap, 0.0, 10 * math.sqrt(2 * height / g) + 1e-6, xtol=1e-15, rtol=1e-14)
    v_in = g * t_fall * float(phi1(k * t_fall, xp=np))
    out = impact_reference(params, v_in, alpha=alpha)
    if out["stuck"]:
        return 0.0
    s_end = float(params.s_c)
    return m * g * (s_end + float(stokes_apex_height(k, g, out["v_out"], xp=np)))


def scipy_fit(data, max_evaluations: int | None = None) -> dict:
    from scipy.optimize import least_squares

    import impactsim as im

    E_next, sigma = np.asarray(data.E_next), np.asarray(data.sigma)
    evaluations = [0]

    def residuals(z):
        evaluations[0] += 1
        eps, Vt, delta = 1 / (1 + math.exp(-z[0])), math.exp(z[1]), math.exp(z[2])
        params = im.Params(eps=eps, Vt=Vt, delta=delta)
        alpha = float(params.alpha)
        model = np.array([_reference_next(params, e, alpha) for e in E_N])
        return np.r_[(model - E_next) / sigma, (Vt - PRIOR[0]) / PRIOR[1]]

    z0 = np.array([math.log(0.7 / 0.3), math.log(START["Vt"]), math.log(START["delta"])])
    start = time.perf_counter()
    sol = least_squares(residuals, z0, method="lm", x_scale="jac", max_nfev=max_evaluations)
    elapsed = time.perf_counter() - start
    eps, Vt, delta = 1 / (1 + math.exp(-sol.x[0])), math.exp(sol.x[1]), math.exp(sol.x[2])
    return dict(
        seconds=elapsed,
        evaluations=evaluations[0],
        values=dict(eps=eps, Vt=Vt, delta=delta),
        chi2=float(np.sum(sol.fun[:-1] ** 2)),
        status=sol.message,
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--warm", type=int, default=5, help="warm fits to time")
    parser.add_argument("--scipy-evaluations", type=int, default=None, help="cap scipy's")
    parser.add_argument("--cold-only", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.cold_only:
        cold()
        return
    cache = tempfile.mkdtemp(prefix="bench_fit_cache_")
    atexit.register(shutil.rmtree, cache, True)
    os.environ["IMPACTSIM_CACHE_DIR"] = cache  # empty for the cold fit, inherited by it
    out = subprocess.run(
        [sys.executable, __file__, "--cold-only"], capture_output=True, text=True, check=True
    )
    cold_result = json.loads(out.stdout.strip().splitlines()[-1])

    import impactsim as im
    from impactsim._inference.fitting import fit_return_map

    datasets = [_data(seed) for seed in range(args.warm + 1)]
    fit_return_map(datasets[0], im.Params(**START), priors={"Vt": PRIOR}, profiles=())
    warm, fits = [], []
    for data in datasets[1:]:
        start = time.perf_counter()
        fit = fit_return_map(data, im.Params(**START), priors={"Vt": PRIOR}, profiles=())
        warm.append(time.perf_counter() - start)
        fits.append(fit)
    ref = scipy_fit(datasets[1], args.scipy_evaluations)
    jax_fit = fits[0]
    print("fit of a 15-point return map, eps, Vt, delta free (SYNTHETIC paper-like data)")
    print(f"  {'':<36}{'seconds':>10}{'iterations':>12}")
    print(
        f"  {'impactsim cold (compile included)':<36}{cold_result['cold_s']:>10.2f}"
        f"{cold_result['iterations']:>12}"
    )
    print(
        f"  {'impactsim warm (median of ' + str(len(warm)) + ')':<36}{np.median(warm):>10.3f}"
        f"{jax_fit.iterations:>12}"
    )
    print(
        f"  {'scipy least_squares + solve_ivp':<36}{ref['seconds']:>10.2f}"
        f"{ref['evaluations']:>12}  (model evaluations)"
    )
    print(
        f"  scipy / impactsim warm = {ref['seconds'] / np.median(warm):.1f}x; "
        f"warm range {min(warm):.3f}-{max(warm):.3f} s"
    )
    print("  same data, both fits:")
    for name in ("eps", "Vt", "delta"):
        print(
            f"    {name:<6} impactsim {jax_fit.values[name]:.6g} +/- {jax_fit.stderr[name]:.3g}"
            f"   scipy {ref['values'][name]:.6g}"
        )
    print(f"    chi2   impactsim {jax_fit.chi2:.6g}   scipy {ref['chi2']:.6g} ({ref['status']})")


if __name__ == "__main__":
    main()
