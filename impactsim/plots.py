"""Figures: a drop's trajectory and energy (the paper's Fig. 2), and return maps.

Built on `matplotlib.figure.Figure` directly, not pyplot: no backend is selected or
changed (saving needs none, and a notebook displays the returned figure). The physics
modules never import this one.
"""

from __future__ import annotations

import os

import numpy as np
from matplotlib.figure import Figure

from ._core.files import atomic_write


def plot_trajectory(traj, path=None, title: str = ""):
    """Gap s(t) [mm] and mechanical energy E(t) [uJ] of a `Trajectory`, one panel each.

    **Arguments:**

    - `traj`: a `Trajectory`.
    - `path`: if given, the figure is saved there (and closed).
    - `title`: a figure title.

    **Returns:**

    The matplotlib `Figure` (None when saved).
    """
    t, s, E = (np.asarray(x) for x in (traj.t, traj.s, traj.E))
    fig = Figure(figsize=(7, 5.5))
    ax_s, ax_E = fig.subplots(2, 1, sharex=True)
    ax_s.plot(t, s * 1e3, ".", ms=3)
    ax_s.set_ylabel("gap s [mm]")
    ax_E.plot(t, E * 1e6, ".", ms=3)
    apex_t, apex_E = np.asarray(traj.drop.t_apex), np.asarray(traj.drop.E)
    keep = apex_E > 0
    ax_E.plot(apex_t[keep], apex_E[keep] * 1e6, "o", mfc="none", label="apex energies E_n")
    ax_E.set_ylabel("E = m v^2 / 2 + m g s [uJ]")
    ax_E.set_xlabel("time t [s]")
    ax_E.legend(loc="upper right")
    fig.suptitle(title or f"a drop seen at {traj.fps:g} frames/s")
    fig.tight_layout()
    return _finish(fig, path)


def plot_return_map(E_n, E_next, sigma=None, model=None, path=None, title: str = ""):
    """A return map E_{n+1}(E_n) [uJ], with error bars and an optional model curve.

    **Arguments:**

    - `E_n`, `E_next`, `sigma`: the points and the standard errors of E_next [J].
    - `model`: optional `(E, E_next)` arrays of a model curve [J].
    - `path`, `title`: as for `plot_trajectory`.
    """
    E_n, E_next = np.asarray(E_n), np.asarray(E_next)
    fig = Figure(figsize=(5.5, 5))
    ax = fig.subplots()
    yerr = None if sigma is None else np.asarray(sigma) * 1e6
    ax.errorbar(E_n * 1e6, E_next * 1e6, yerr=yerr, fmt="o", label="bounces")
    if model is not None:
        ax.plot(np.asarray(model[0]) * 1e6, np.asarray(model[1]) * 1e6, "-", label="model")
    top = max(E_n.max(), E_next.max()) * 1e6 * 1.05
    ax.plot([0, top], [0, top], ":", color="grey", label="E_n+1 = E_n")
    ax.set_xlim(0, top)
    ax.set_ylim(0, top)
    ax.set_xlabel("E_n [uJ]")
    ax.set_ylabel("E_n+1 [uJ]")
    ax.legend(loc="upper left")
    ax.set_title(title or "return map")
    fig.tight_layout()
    return _finish(fig, path)


def plot_fit(fit, curves=None, path=None, title: str = ""):
    """A fitted return map: data with error bars, the fitted model, and the residuals.

    **Arguments:**

    - `fit`: a `FitResult`.
    - `curves`: optional `{set name: (E, E_next)}` model curves on fine grids [J] (the
      caller evaluates `return_map` at `fit.params`); without them the model is drawn
      at the data points only.
    - `path`, `title`: as for `plot_trajectory`.
    """
    fig = Figure(figsize=(6.5, 6.5))
    ax, ax_res = fig.subplots(2, 1, sharex=True, height_ratios=(3, 1.3))
    top = 0.0
    for k, (name, data) in enumerate(fit.data.items()):
        colour = f"C{k}"
        E_n, E_next = np.asarray(data.E_n) * 1e6, np.asarray(data.E_next) * 1e6
        sigma = None if data.sigma is None else np.asarray(data.sigma)
        model = np.asarray(fit.model[name]) * 1e6
        label = name if len(fit.data) > 1 else "data"
        yerr = None if sigma is None else sigma * 1e6
        ax.errorbar(E_n, E_next, yerr=yerr, fmt="o", ms=4, color=colour, label=label)
        if curves is not None and name in curves:
            E, E_model = (np.asarray(x) * 1e6 for x in curves[name])
            ax.plot(
                E, E_model, "-", color=colour, label=f"fit ({name})" if len(fit.data) > 1 else "fit"
            )
        else:
            ax.plot(E_n, model, "x", color=colour, label="fit at the data")
        scale = sigma * 1e6 if sigma is not None else np.full(len(E_n), 1.0)
        ax_res.axhline(0.0, color="grey", lw=0.8)
        ax_res.plot(E_n, (E_next - model) / scale, "o", ms=4, color=colour)
        top = max(top, E_n.max(), E_next.max())
    top *= 1.05
    ax.plot([0, top], [0, top], ":", color="grey", label="E_n+1 = E_n")
    ax.set_xlim(0, top)
    ax.set_ylim(0, top)
    ax.set_ylabel("E_n+1 [uJ]")
    ax.legend(loc="upper left")
    ax_res.set_xlabel("E_n [uJ]")
    ax_res.set_ylabel("(data - fit) / sigma" if fit.absolute_sigma else "data - fit [uJ]")
    values = ", ".join(f"{n} = {v:.4g} +/- {fit.stderr[n]:.2g}" for n, v in fit.values.items())
    ax.set_title(title or "return-map fit", fontsize=10)
    fig.suptitle(values, fontsize=8, y=0.995)
    fig.tight_layout()
    return _finish(fig, path)


def _finish(fig, path):
    """The figure, or, given a `path`, None after writing it there atomically (the format
    from the suffix: .png, .pdf, .svg)."""
    if path is None:
        return fig
    suffix = os.path.splitext(os.fspath(path))[1].lstrip(".").lower() or "png"
    with atomic_write(path, "wb") as handle:
        fig.savefig(handle, format=suffix, dpi=120)
    return None


def plot_tornado(sens, output: str, path=None, title: str = ""):
    """A tornado chart: the elasticities d ln y / d ln p of one output, largest on top.

    **Arguments:**

    - `sens`: a `Sensitivity`.
    - `output`: the row to draw (one of `sens.outputs`).
    - `path`, `title`: as for `plot_trajectory`.
    """
    if output not in sens.outputs:
        raise ValueError(f"output {output!r} is not among {sens.outputs}")
    row = np.asarray(sens.elasticity)[sens.outputs.index(output)]
    keep = np.isfinite(row)
    names = np.asarray(sens.wrt)[keep]
    row = row[keep]
    order = np.argsort(np.abs(row))
    fig = Figure(figsize=(6, 0.45 * len(row) + 1.5))
    ax = fig.subplots()
    colours = ["tab:red" if x < 0 else "tab:blue" for x in row[order]]
    ax.barh(np.arange(len(row)), row[order], color=colours)
    ax.set_yticks(np.arange(len(row)), names[order])
    ax.axvline(0.0, color="black", lw=0.8)
    ax.set_xlabel(f"d ln({output}) / d ln(p)")
    ax.set_title(title or f"sensitivity of {output}")
    fig.tight_layout()
    return _finish(fig, path)


CHANNEL_COLOURS = ("tab:blue", "tab:orange", "tab:green", "tab:grey")  # dry, cap, visc, air


def plot_sweep(ds, x: str | None = None, y: str | None = None, path=None, title: str = ""):
    """Maps over two swept dimensions: the effective restitution (impact sweeps; the number
    of impacts for drop sweeps) and the dominant loss channel, the capture boundary drawn
    on both. Other swept dimensions are shown at their first value.

    **Arguments:**

    - `ds`: the `xarray.Dataset` of `impactsim.sweep`.
    - `x`, `y`: the dimensions on the axes (default: the last two swept; a single swept
      dimension gives line plots instead).
    - `path`, `title`: as for `plot_trajectory`.
    """
    from matplotlib.colors import BoundaryNorm, ListedColormap
    from matplotlib.patches import Patch

    swept = [d for d in ds.dims if d in ds.coords and d != "apex"]
    if x is None and y is None:
        x, y = (swept[-1], swept[-2]) if len(swept) > 1 else (swept[0], None)
    for name in (x, y):
        if name is not None and name not in swept:
            raise ValueError(f"{name!r} is not a swept dimension; choose from {swept}")
    if x == y:
        raise ValueError("x and y must be different dimensions")
    rest = {d: 0 for d in swept if d not in (x, y)}
    view = ds.isel(rest)
    main = "eps_eff" if "eps_eff" in view else "num_impacts" if "num_impacts" in view else None
    capture = "stuck" if "stuck" in view else "captured" if "captured" in view else None
    panels = [name for name in (main, "dominant") if name is not None and name in view]
    if not panels:
        raise ValueError("the sweep has neither eps_eff/num_impacts nor dominant to map")
    fig = Figure(figsize=(5.2 * len(panels), 4.4))
    axes = np.atleast_1d(fig.subplots(1, len(panels)))
    xs = np.asarray(view[x])
    for ax, name in zip(axes, panels):
        field = view[name]
        if y is None:  # one swept dimension: a curve
            ax.plot(xs, np.asarray(field), "o-", ms=3)
            ax.set_ylabel(field.attrs.get("long_name", name))
        else:
            ys = np.asarray(view[y])
            values = np.asarray(field.transpose(y, x), dtype=float)
            if name == "dominant":
                cmap = ListedColormap(CHANNEL_COLOURS)
                norm = BoundaryNorm(np.arange(-0.5, 4.5), cmap.N)
                ax.pcolormesh(xs, ys, values, cmap=cmap, norm=norm, shading="nearest")
                names = field.attrs.get("flag_meanings", "dry cap visc air").split()
                present = sorted({int(v) for v in values.ravel() if v >= 0})
                handles = [Patch(color=CHANNEL_COLOURS[i], label=names[i]) for i in present]
                ax.legend(handles=handles, loc="best", fontsize=8, title="largest loss")
            else:
                mesh = ax.pcolormesh(xs, ys, values, shading="nearest", cmap="viridis")
                fig.colorbar(mesh, ax=ax, label=field.attrs.get("long_name", name))
            if capture is not None and len(xs) > 1 and len(ys) > 1:
                caught = np.asarray(view[capture].transpose(y, x), dtype=float)
                if 0 < caught.mean() < 1:
                    ax.contour(xs, ys, caught, levels=[0.5], colors="red", linewidths=1.5)
            ax.set_ylabel(_axis_label(view, y))
            if _log_spaced(ys):
                ax.set_yscale("log")
        ax.set_xlabel(_axis_label(view, x))
        if _log_spaced(xs):
            ax.set_xscale("log")
        ax.set_title(
            ("dominant loss channel" if name == "dominant" else field.attrs.get("long_name", name))
            + (" (red: capture boundary)" if capture and y is not None else ""),
            fontsize=9,
        )
    fixed = ", ".join(f"{d} = {float(ds[d][0]):.3g}" for d in rest)
    fig.suptitle((title or ds.attrs.get("title", "sweep")) + (f" at {fixed}" if fixed else ""))
    fig.tight_layout()
    return _finish(fig, path)


def _axis_label(ds, name: str) -> str:
    units = ds[name].attrs.get("units", "")
    return f"{name} [{units}]" if units else name


def _log_spaced(values) -> bool:
    values = np.asarray(values, dtype=float)
    if len(values) < 3 or np.any(values <= 0):
        return False
    ratios = values[1:] / values[:-1]
    return bool(np.allclose(ratios, ratios[0], rtol=1e-6) and abs(ratios[0] - 1) > 1e-9)


def plot_corner(posterior, path=None, title: str = ""):
    """A corner plot of a `Posterior`: each parameter's marginal on the diagonal, each pair's
    draws below it, with the least-squares optimum and its one-sigma covariance ellipse (the
    Gaussian picture the draws correct) and the divergent transitions' draws in red.

    A positive parameter whose draws span more than a decade is drawn on a log axis (delta
    where the data cannot see it).

    **Arguments:**

    - `posterior`: an `impactsim.Posterior`.
    - `path`, `title`: as for `plot_trajectory`.
    """
    names = posterior.names
    k = len(names)
    flat = np.asarray(posterior.draws).reshape(-1, k)
    divergent = np.asarray(posterior.divergent).ravel()
    best = np.asarray(posterior.fit.best)
    cov = np.asarray(posterior.fit.covariance)
    logs = [bool(np.all(flat[:, i] > 0) and np.ptp(np.log10(flat[:, i])) > 1) for i in range(k)]
    with np.errstate(divide="ignore", invalid="ignore"):  # drawn only where logs says so
        shown = np.where(logs, np.log10(flat), flat)
        best_shown = np.where(logs, np.log10(best), best)
    fig = Figure(figsize=(2.3 * k + 0.6, 2.3 * k + 0.4))
    axes = np.atleast_2d(fig.subplots(k, k, squeeze=False))
    for row in range(k):
        for col in range(k):
            ax = axes[row, col]
            if col > row:
                ax.set_visible(False)
                continue
            x = shown[:, col]
            if row == col:
                ax.hist(x, bins=40, color="C0", histtype="stepfilled", alpha=0.6)
                ax.axvline(best_shown[col], color="k", lw=1)
                ax.set_yticks([])
            else:
                y = shown[:, row]
                ax.plot(x[~divergent], y[~divergent], ".", ms=1.5, alpha=0.3, color="C0")
                if divergent.any():
                    ax.plot(x[divergent], y[divergent], ".", ms=3, color="red")
                pair = cov[np.ix_([col, row], [col, row])]
                if not (logs[row] or logs[col]) and np.all(np.isfinite(pair)):
                    _ellipse(ax, best[[col, row]], pair)
                ax.plot(best_shown[col], best_shown[row], "k+", ms=10)
            if row == k - 1:
                ax.set_xlabel(f"log10 {names[col]}" if logs[col] else names[col])
            else:
                ax.set_xticklabels([])
            if col == 0 and row > 0:
                ax.set_ylabel(f"log10 {names[row]}" if logs[row] else names[row])
            elif col > 0:
                ax.set_yticklabels([])
    rhat = ", ".join(f"{n} {float(r):.3f}" for n, r in zip(names, np.asarray(posterior.rhat)))
    fig.suptitle(
        (title or "posterior (NUTS); + and ellipse: least squares")
        + f"\nR-hat: {rhat}; {posterior.divergences} divergences",
        fontsize=9,
    )
    fig.tight_layout()
    return _finish(fig, path)


def _ellipse(ax, centre, cov):
    """The one-sigma ellipse of a 2x2 covariance around `centre`."""
    values, vectors = np.linalg.eigh(cov)
    angle = np.linspace(0, 2 * np.pi, 100)
    circle = np.stack([np.cos(angle), np.sin(angle)])
    points = vectors @ (np.sqrt(np.clip(values, 0, None))[:, None] * circle)
    ax.plot(centre[0] + points[0], centre[1] + points[1], "k-", lw=0.8)
