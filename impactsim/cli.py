"""Command line: `impactsim reproduce`, `impactsim impact --v-in 0.6 --set eps=0.8`,
`impactsim drop --height 0.02 --bounces 12 [--plot]`, `impactsim track TRAJECTORY.csv`,
`impactsim fit fits/paper-like/fit.toml` or `impactsim fit DATA.csv --free eps,Vt --set eta=0.01`,
`impactsim sensitivity --v-in 0.6` (or `--height 0.02` for a drop's apex energies),
`impactsim sweep --grid Vt=0.001:0.5:40:log --grid v_in=0.05:2:60 --out sweep.zarr`,
`impactsim cache info|clear` (JAX's persistent compilation cache)."""

from __future__ import annotations

import argparse
import sys

from ._arguments import (
    USER_ERRORS,
    dask_client,
    one_line,
    pairs,
    params_of,
    parse_grid,
)
from ._core.files import atomic_write
from ._core.results import to_host
from ._experiment.drop import drop
from ._model.impact import impact
from .report import channel_table, drop_table


def cmd_impact(args) -> None:
    params = params_of(args)
    result = to_host(impact(params, args.v_in))
    print(channel_table(result, f"One impact at {args.v_in} m/s"))


def cmd_reproduce(args) -> None:
    from . import paper, paper_figures

    params = params_of(args)
    print("impactsim: Fingerle & Herminghaus, 'Mechanisms of dissipation in wet granular")
    print("matter' (arXiv:0708.2597), reproduced: a 1 mm glass bead on wet glass, water,")
    print(f"eps = {float(params.eps):g}, Vt = {float(params.Vt):g} (docs/model.md, section 12)\n")
    print(paper.format_table(paper.paper_table(params)))
    print(f"\nThe paper's figures (and the loss per channel), to {args.out}/:", flush=True)
    paper_figures.reproduce(args.out, params, progress=lambda line: print(line, flush=True))
    print(f"written: {', '.join(f'{name}.png/.pdf' for name in paper_figures.FIGURES)}")


def cmd_drop(args) -> None:
    params = params_of(args)
    if args.plot:  # the trajectory carries its drop: one simulation for table and figures
        from ._experiment.trajectory import trajectory

        traj = trajectory(params, args.height, args.bounces)
        result = traj.drop
    else:
        result = drop(params, args.height, args.bounces)
    title = f"A drop from {args.height * 100:g} cm, {args.bounces} bounces at most"
    print(drop_table(to_host(result), title))
    if args.plot:
        _plot_drop(params, args, traj)


def _plot_drop(params, args, traj) -> None:
    from pathlib import Path

    import numpy as np

    from . import plots
    from ._experiment.drop import return_map

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    plots.plot_trajectory(traj, out / "trajectory.png")
    written = [out / "trajectory.png"]
    result = traj.drop
    E = np.asarray(result.E)
    n = int(result.num_impacts)
    E_n, E_next = E[:n], E[1 : n + 1]
    keep = E_next > 0
    if keep.sum() >= 1:
        lowest = float(params.weight * params.s_start) * (1 + 1e-9)
        grid = np.linspace(max(E_n.min() * 0.5, lowest), E[0] * 1.05, 60)
        model = (grid, np.asarray(return_map(params, grid)))
        plots.plot_return_map(
            E_n[keep],
            E_next[keep],
            model=model,
            path=out / "return_map.png",
            title="return map of the drop (simulated)",
        )
        written.append(out / "return_map.png")
    else:
        print("no bounce before the capture: no return map to plot")
    print("wrote " + " and ".join(str(p) for p in written))


def cmd_track(args) -> None:
    from ._experiment.returnmap import ReturnMap
    from ._experiment.tracking import consecutive_apex_energies, read_track_csv

    params = params_of(args)
    if (args.trajectory is None) == (args.impact_times is None):
        raise SystemExit("error: give a tracked record (a t,s CSV) or --impact-times FILE")
    if args.impact_times is not None:
        _track_impact_times(params, args)
        return
    t, s = read_track_csv(args.trajectory)
    E, sigma = consecutive_apex_energies(t, s, params)
    comment = (
        f"apex energies tracked by impactsim track from {args.trajectory} "
        f"(m = {float(params.m):.6g} kg, g = {float(params.g):g} m/s^2, "
        f"s_c = {float(params.s_c):.6g} m)"
    )
    data = ReturnMap.from_apex_energies(E, sigma, comment=comment)
    data.write_csv(args.out)
    print(f"{len(E)} apexes, {len(data)} return-map points -> {args.out}")
    print(f"  {'n':>3}{'E_n [uJ]':>14}{'sigma [uJ]':>12}")
    for n, (e, sig) in enumerate(zip(E, sigma)):
        print(f"  {n:>3}{e * 1e6:>14.6f}{sig * 1e6:>12.6f}")


def _track_impact_times(params, args) -> None:
    """The acoustic method: apex energies from the intervals between impacts, per drop,
    and their consecutive pairs as one return map (no sigma: timing errors are unknown)."""
    import numpy as np

    from ._experiment.acoustic import from_bounce_times, read_impact_times
    from ._experiment.returnmap import ReturnMap

    drops = read_impact_times(args.impact_times)
    energies = {name: from_bounce_times(times, params) for name, times in drops.items()}
    E_n = np.concatenate([E[:-1] for E in energies.values()])
    E_next = np.concatenate([E[1:] for E in energies.values()])
    comment = (
        f"apex energies from impact times (acoustic method, drag {params.drag}) by impactsim "
        f"track --impact-times {args.impact_times}: {len(drops)} drop(s), "
        f"m = {float(params.m):.6g} kg, g = {float(params.g):g} m/s^2"
    )
    data = ReturnMap(E_n, E_next, comment=comment)
    data.write_csv(args.out)
    print(f"{len(drops)} drop(s), {len(data)} return-map points -> {args.out}")
    for name, E in energies.items():
        print(f"  {name}: E_n [uJ] = " + ", ".join(f"{e * 1e6:.6g}" for e in E))


def cmd_sensitivity(args) -> None:
    from ._inference.sensitivity import DEFAULT_WRT, sensitivity

    params = params_of(args)
    outputs = tuple(args.outputs.split(",")) if args.outputs else None
    wrt = tuple(args.wrt.split(",")) if args.wrt else DEFAULT_WRT
    if args.height is None and args.v_in is None:
        raise SystemExit("error: give --v-in (one impact) or --height (a drop)")
    sens = sensitivity(
        params,
        args.v_in,
        H0=args.height,
        bounces=args.bounces,
        outputs=outputs,
        wrt=wrt,
    )
    outputs = sens.outputs
    print(sens.report("elasticity"))
    print()
    print(sens.report("raw"))
    if args.plot:
        from . import plots

        plots.plot_tornado(sens, outputs[0], path=args.plot)
        print(f"wrote {args.plot} (tornado chart of {outputs[0]})")


def _fit_spec(args):
    """A `FitSpec` from a fit.toml, or from a return-map CSV and the options."""
    from ._experiment.returnmap import ReturnMap
    from ._inference.fitfile import FitSpec, load_fit_file

    if args.source.endswith(".toml"):
        if args.free or args.prior or args.start or args.set:
            raise SystemExit(
                "error: with a fit.toml, give --free/--set/--prior/--start in the file"
            )
        return load_fit_file(args.source)
    data = ReturnMap.read_csv(args.source)
    free = tuple(x.strip() for x in (args.free or "eps,Vt,delta").split(",") if x.strip())
    priors = {}
    for name, numbers in pairs(args.prior, "--prior").items():
        if len(numbers) != 2:
            raise SystemExit(f"--prior {name} expects MEAN,SD")
        priors[name] = tuple(numbers)
    start = {}
    for name, numbers in pairs(args.start, "--start").items():
        if len(numbers) != 1:
            raise SystemExit(f"--start {name} expects one number")
        start[name] = numbers[0]
    return FitSpec(args.source, args.source, data, params_of(args), free, None, priors, start, {})


def cmd_fit(args) -> None:
    import json
    from pathlib import Path

    import numpy as np

    from ._experiment.drop import return_map

    spec = _fit_spec(args)
    print(f"fitting {spec.title}: free {', '.join(spec.free)}")
    print("(the first fit with these options compiles the model: ~30 s on 2 cores, then cached)")
    fit = spec.run()
    print(fit.report())
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    summary = fit.to_dict()
    summary["title"] = spec.title
    summary["source"] = spec.path
    summary["comment"] = {name: data.comment for name, data in fit.data.items()}
    with atomic_write(out / "result.json") as handle:
        handle.write(json.dumps(summary, indent=2) + "\n")
    written = [out / "result.json"]
    if not args.no_plot:
        from . import plots  # matplotlib: imported only when a figure is drawn

        fitted = fit.params if isinstance(fit.params, dict) else {"data": fit.params}
        curves = {}
        for name, data in fit.data.items():
            p = fitted[name]
            E_n = np.asarray(data.E_n)
            lowest = float(p.weight * p.s_start) * (1 + 1e-9) + 1e-15
            grid = np.linspace(max(E_n.min() * 0.8, lowest), E_n.max() * 1.05, 48)
            curves[name] = (grid, np.asarray(return_map(p, grid)))
        synthetic = any("SYNTHETIC" in d.comment.upper() for d in fit.data.values())
        title = spec.title + (
            " [SYNTHETIC data]" if synthetic and "SYNTHETIC" not in spec.title.upper() else ""
        )
        plots.plot_fit(fit, curves, out / "fit.png", title=title)
        written.append(out / "fit.png")
    print("wrote " + " and ".join(str(p) for p in written))


def cmd_sweep(args) -> None:
    import time

    import numpy as np

    from ._sweep.sweeps import sweep

    params = params_of(args)
    grid = parse_grid(args.grid)
    if not grid:
        raise SystemExit("error: give at least one --grid NAME=START:STOP:N[:log]")
    outputs = tuple(x.strip() for x in args.outputs.split(",")) if args.outputs else None
    if "H0" not in grid and "v_in" not in grid and args.v_in is None and args.height is None:
        args.v_in = 0.6
    points = int(np.prod([len(v) for v in grid.values()]))
    print(f"sweeping {' x '.join(f'{k} ({len(v)})' for k, v in grid.items())}: {points} points")
    print("(the first block compiles the model: about half a minute on 2 cores)")
    start = time.perf_counter()
    with dask_client(args.dask) as client:  # closed however the sweep ends
        ds = sweep(
            params,
            grid,
            outputs,
            v_in=args.v_in,
            H0=args.height,
            bounces=args.bounces,
            chunk=args.chunk,
            client=client,
            out=args.out or None,
            overwrite=args.overwrite,
            progress=True,
        )
    elapsed = time.perf_counter() - start
    print(
        f"{ds.attrs['computed_blocks']} blocks computed, {ds.attrs['resumed_blocks']} resumed "
        f"from {args.out}, in {elapsed:.1f} s"
        if args.out
        else f"{ds.attrs['computed_blocks']} blocks in {elapsed:.1f} s (compilation included)"
    )
    capture = "stuck" if "stuck" in ds else "captured" if "captured" in ds else None
    if capture:
        print(f"captured: {float(ds[capture].mean()) * 100:.1f}% of the grid")
    if "eps_eff" in ds:
        print(f"eps_eff: {float(ds.eps_eff.min()):.4f} to {float(ds.eps_eff.max()):.4f}")
    if "dominant" in ds:
        names = ds.dominant.attrs["flag_meanings"].split()
        shares = [float((ds.dominant == i).mean()) * 100 for i in range(len(names))]
        print("largest loss: " + ", ".join(f"{n} {s:.1f}%" for n, s in zip(names, shares)))
    if args.out:
        print(f"wrote {args.out} (xarray.open_zarr reads it)")
    if not args.no_plot:
        from . import plots

        x, y = (args.x or None), (args.y or None)
        plots.plot_sweep(ds, x, y, path=args.plot)
        print(f"wrote {args.plot}")


def cmd_cache(args) -> None:
    from ._compile import cache

    if args.action == "clear":
        removed = cache.clear()
        print(f"removed {removed} cached programs from {cache.active_dir()}")
        return
    state = cache.info()
    if state["path"] is None:
        print(f"the compilation cache is off ({cache.ENV}=off, or no writable folder)")
        return
    print(f"compilation cache: {state['path']} (configured by {state['configured_by']})")
    print(f"  {state['entries']} programs, {state['bytes'] / 1e6:.1f} MB")
    print(f"  move it with {cache.ENV}=PATH, turn it off with {cache.ENV}=off")


def cmd_posterior(args) -> None:
    from pathlib import Path

    import numpy as np

    spec = _fit_spec(args)
    bounds = dict(spec.bounds)
    for name, numbers in pairs(args.bounds, "--bounds").items():
        if len(numbers) != 2:
            raise SystemExit(f"--bounds {name} expects LOW,HIGH")
        bounds[name] = tuple(numbers)
    print(f"sampling the posterior of {spec.title}: free {', '.join(spec.free)}")
    print("(the first run with these options compiles the sampler: ~2 min on 2 cores, then cached)")
    sampler = ("chains", "warmup", "draws", "seed")  # sample_posterior's defaults if not given
    given = {key: getattr(args, key) for key in sampler if getattr(args, key) is not None}
    post = spec.posterior(bounds=bounds, **given)
    print(post.report())
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    with atomic_write(out / "posterior.npz", "wb") as handle:
        np.savez(
            handle,
            names=np.array(post.names),
            draws=np.asarray(post.draws),
            divergent=np.asarray(post.divergent),
            rhat=np.asarray(post.rhat),
            ess_bulk=np.asarray(post.ess_bulk),
        )
    written = [out / "posterior.npz"]
    if not args.no_plot:
        from . import plots

        plots.plot_corner(post, out / "corner.png", title=f"{spec.title}: posterior (NUTS)")
        written.append(out / "corner.png")
    print("wrote " + ", ".join(map(str, written)))


def _fit_source(parser, source_help: str) -> None:
    """The arguments that state a fit (`_fit_spec`): a source and, for a CSV, its options."""
    parser.add_argument("source", help=source_help)
    parser.add_argument("--free", help="comma-separated fields to fit (default eps,Vt,delta)")
    parser.add_argument(
        "--prior", action="append", default=[], metavar="NAME=MEAN,SD", help="Gaussian prior"
    )
    parser.add_argument(
        "--start", action="append", default=[], metavar="NAME=VALUE", help="starting value"
    )


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        prog="impactsim", description="Differentiable model of a wet impact."
    )
    sub = parser.add_subparsers(dest="command", required=True)
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="change a Params field (SI units), e.g. --set eps=0.8 --set Vt=0.1",
    )
    p_impact = sub.add_parser("impact", parents=[common], help="one impact: channel table")
    p_impact.add_argument("--v-in", type=float, required=True, help="impact speed [m/s]")
    p_impact.set_defaults(func=cmd_impact)
    p_repro = sub.add_parser("reproduce", parents=[common], help="the paper's experiment")
    p_repro.add_argument("--out", default="reproduced", help="folder for the figures")
    p_repro.set_defaults(func=cmd_reproduce)
    p_drop = sub.add_parser("drop", parents=[common], help="a drop: apex energies, losses")
    p_drop.add_argument("--height", type=float, default=0.02, help="release gap [m]")
    p_drop.add_argument("--bounces", type=int, default=12, help="impacts at most")
    p_drop.add_argument("--plot", action="store_true", help="write trajectory and return map")
    p_drop.add_argument("--out", default=".", help="folder for the figures")
    p_drop.set_defaults(func=cmd_drop)
    p_track = sub.add_parser(
        "track", parents=[common], help="a tracked record t,s (or impact times) -> a return-map CSV"
    )
    p_track.add_argument("trajectory", nargs="?", help="CSV with the header t,s (seconds, metres)")
    p_track.add_argument(
        "--impact-times",
        metavar="FILE.csv",
        help="impact instants instead (the acoustic method): one column per drop [s]",
    )
    p_track.add_argument("--out", default="return_map.csv", help="return-map CSV to write")
    p_track.set_defaults(func=cmd_track)
    p_fit = sub.add_parser(
        "fit", parents=[common], help="fit eps, Vt, delta to a return map (or a fit.toml)"
    )
    _fit_source(p_fit, "fit.toml, or a return-map CSV (E_n,E_next[,sigma])")
    p_fit.add_argument("--out", default=".", help="folder for result.json and fit.png")
    p_fit.add_argument("--no-plot", action="store_true", help="skip fit.png")
    p_fit.set_defaults(func=cmd_fit)
    p_post = sub.add_parser(
        "posterior", parents=[common], help="sample the posterior of a fit (NUTS), a corner plot"
    )
    _fit_source(p_post, "fit.toml, or a return-map CSV with sigma")
    p_post.add_argument(
        "--bounds", action="append", default=[], metavar="NAME=LOW,HIGH", help="log-uniform prior"
    )
    p_post.add_argument("--chains", type=int, help="independent chains (default 4)")
    p_post.add_argument("--warmup", type=int, help="adapting transitions per chain (400)")
    p_post.add_argument("--draws", type=int, help="kept transitions per chain (600)")
    p_post.add_argument("--seed", type=int, help="random seed (0)")
    p_post.add_argument("--out", default=".", help="folder for posterior.npz and corner.png")
    p_post.add_argument("--no-plot", action="store_true", help="skip corner.png")
    p_post.set_defaults(func=cmd_posterior)
    p_sens = sub.add_parser(
        "sensitivity", parents=[common], help="exact derivatives of one impact's outputs"
    )
    p_sens.add_argument("--v-in", type=float, help="impact speed [m/s] (one impact)")
    p_sens.add_argument("--height", type=float, help="release gap H0 [m] (a drop instead)")
    p_sens.add_argument("--bounces", type=int, default=4, help="impacts of the drop")
    p_sens.add_argument("--outputs", default="", help="comma-separated, e.g. v_out,loss_cap")
    p_sens.add_argument("--wrt", default="", help="comma-separated Params fields, e.g. eps,Vt")
    p_sens.add_argument("--plot", default="", help="write a tornado chart of the first output")
    p_sens.set_defaults(func=cmd_sensitivity)
    p_sweep = sub.add_parser(
        "sweep", parents=[common], help="impacts (or drops) over a grid of parameters"
    )
    p_sweep.add_argument(
        "--grid",
        action="append",
        default=[],
        metavar="NAME=START:STOP:N[:log]",
        help="a swept dimension: a Params field, v_in or H0 (repeat for more)",
    )
    p_sweep.add_argument("--v-in", type=float, help="impact speed when not swept [m/s]")
    p_sweep.add_argument("--height", type=float, help="release gap H0 for drop sweeps [m]")
    p_sweep.add_argument("--bounces", type=int, default=8, help="impacts per drop")
    p_sweep.add_argument("--outputs", default="", help="comma-separated output names")
    p_sweep.add_argument("--chunk", type=int, default=4096, help="grid points per block")
    p_sweep.add_argument("--out", default="", help="Zarr store (resumes an interrupted sweep)")
    p_sweep.add_argument("--overwrite", action="store_true", help="start --out afresh")
    p_sweep.add_argument(
        "--dask", default="", help="scheduler address, or local[:N] for N local workers"
    )
    p_sweep.add_argument("--plot", default="sweep.png", help="the maps' image file")
    p_sweep.add_argument("--x", default="", help="dimension on the maps' x axis")
    p_sweep.add_argument("--y", default="", help="dimension on the maps' y axis")
    p_sweep.add_argument("--no-plot", action="store_true", help="skip the maps")
    p_sweep.set_defaults(func=cmd_sweep)
    p_cache = sub.add_parser("cache", help="the compilation cache: where, how big; clear it")
    p_cache.add_argument("action", choices=("info", "clear"))
    p_cache.set_defaults(func=cmd_cache)
    args = parser.parse_args(argv)
    try:
        args.func(args)
    except USER_ERRORS as error:  # the user's input or the model's verdict: one line
        raise SystemExit(f"error: {one_line(error)}") from None
    except KeyboardInterrupt:
        # files are written atomically: what was there before the command is intact
        raise SystemExit("interrupted (earlier output files are left as they were)") from None


if __name__ == "__main__":
    main(sys.argv[1:])
