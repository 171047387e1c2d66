"""The paper's figures made by the model (Fingerle & Herminghaus, arXiv:0708.2597), and one
it lacks: the loss per channel against impact energy.

Each function runs the model and returns a `PaperFigure`: the matplotlib `Figure` and the
numbers it draws (SI units), so a test can check the picture against the model. Figures
are built on `matplotlib.figure.Figure`, as in `plots`: no backend is chosen.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from matplotlib.figure import Figure

from . import paper
from ._core.results import to_host
from ._experiment.drop import return_map
from ._experiment.returnmap import ReturnMap
from ._experiment.trajectory import trajectory
from ._inference.coordinates import Prior
from ._inference.fitting import fit_return_map
from ._model import closed_forms, forces
from ._model.impact import impact
from ._model.params import Params

CHANNELS = ("dry", "cap", "visc", "air")
CHANNEL_NAMES = {"dry": "solid damping", "cap": "capillary", "visc": "viscous", "air": "air"}
CHANNEL_COLOURS = {"dry": "tab:blue", "cap": "tab:orange", "visc": "tab:green", "air": "tab:grey"}
SYNTHETIC_SIGMA = 5e-9  # J: the noise of the synthetic return map (as fits/paper-like)
SYNTHETIC_SEED = 2026
SILICONE_OIL = {"eta": 0.01, "gamma": 0.021}  # a 10 mPa s silicone oil [Pa s, N/m]


class PaperFigure(NamedTuple):
    """A figure and the numbers it draws (`data`: name -> array or float, SI units)."""

    figure: Figure
    data: dict


def bridge_force(params: Params | None = None, volumes=(0.025, 0.1, 0.25)) -> PaperFigure:
    """Fig. 1b: the bridge force over F0 against the separation s/R, to rupture, for a few
    bridge volumes; zero on the approach (the bridge forms at contact: the hysteresis).

    `data`: `"s/R[Vt]"`, `"F/F0[Vt]"` per volume, and `"s_c/R[Vt]"`.
    """
    p = Params() if params is None else params
    data = {}
    fig = Figure(figsize=(6, 4.2))
    ax = fig.subplots()
    for k, Vt in enumerate(volumes):
        q = p.replace(Vt=Vt)
        s_c = float(q.s_c)
        s = np.linspace(0.0, s_c, 200)
        F = -np.asarray(forces.capillary_force(s, q.F0, q.Rb, q.Vw)) / float(q.F0)
        key = f"{Vt:g}"
        data[f"s/R[{key}]"], data[f"F/F0[{key}]"] = s / float(q.R), F
        data[f"s_c/R[{key}]"] = s_c / float(q.R)
        line = ax.plot(s / float(q.R), F, color=f"C{k}", label=f"withdrawal, Vt = {key}")[0]
        ax.plot([s_c / float(q.R)] * 2, [F[-1], 0.0], ":", color=line.get_color())
    top = max(data[f"s_c/R[{v:g}]"] for v in volumes) * 1.05
    ax.plot([0, top], [0, 0], "--", color="black", lw=1, label="approach: no bridge yet")
    ax.set_xlim(0, top)
    ax.set_ylim(-0.03, 1.05)
    ax.set_xlabel("separation s / R")
    ax.set_ylabel("attractive bridge force F / F0")
    ax.set_title(
        f"Fig. 1b: Willett's bridge force to rupture (F0 = {float(p.F0) * 1e3:.3g} mN)", fontsize=10
    )
    ax.legend(fontsize=8)
    fig.tight_layout()
    return PaperFigure(fig, data)


def bouncing(params: Params | None = None, H0: float = paper.H_DROP, bounces: int = 12):
    """Fig. 2: height and total energy of the bouncing bead against time as the paper's camera
    saw it (491.3 frames/s), and a close-up of the first impact finely resolved.

    `data`: `"t"`, `"s"`, `"E"` at the camera's frames, `"t_apex"`, `"E_apex"`, and the
    close-up `"t_close"`, `"s_close"`, `"E_close"`.
    """
    p = Params() if params is None else params
    camera = trajectory(p, H0, bounces, fps=paper.FPS)
    result = to_host(camera.drop)
    apex = np.asarray(result.E) > 0
    t_hit = float(result.t_impact[0])
    span = float(result.impacts.t_end[0])
    close = trajectory(p, H0, 1, fps=400.0 / span, t0=t_hit - 0.5 * span)  # ~400 frames per impact
    inside = np.asarray(close.t) <= t_hit + 1.5 * span
    data = {
        "t": np.asarray(camera.t),
        "s": np.asarray(camera.s),
        "E": np.asarray(camera.E),
        "t_apex": np.asarray(result.t_apex)[apex],
        "E_apex": np.asarray(result.E)[apex],
        "t_close": np.asarray(close.t)[inside],
        "s_close": np.asarray(close.s)[inside],
        "E_close": np.asarray(close.E)[inside],
    }
    fig = Figure(figsize=(8, 6))
    grid = fig.add_gridspec(2, 3)
    ax_s = fig.add_subplot(grid[0, :2])
    ax_E = fig.add_subplot(grid[1, :2], sharex=ax_s)
    ax_cs = fig.add_subplot(grid[0, 2])
    ax_cE = fig.add_subplot(grid[1, 2], sharex=ax_cs)
    ax_s.plot(data["t"], data["s"] * 1e3, "o", ms=2.5, mfc="none", label="height (frames)")
    ax_s.set_ylabel("height s [mm]")
    ax_s.set_title(f"Fig. 2: a drop from {H0 * 100:g} cm at {paper.FPS:g} frames/s", fontsize=10)
    ax_E.plot(data["t"], data["E"] * 1e6, "s", ms=2, color="black", label="total energy")
    ax_E.plot(data["t_apex"], data["E_apex"] * 1e6, "_", ms=12, color="tab:red", label="apex E_n")
    ax_E.set_xlabel("time t [s]")
    ax_E.set_ylabel("E = m v^2/2 + m g s [uJ]")
    ax_E.legend(fontsize=8, loc="upper right")
    ms = (data["t_close"] - t_hit) * 1e3
    ax_cs.plot(ms, data["s_close"] * 1e6, "-")
    ax_cs.axhline(0.0, color="grey", lw=0.8)
    ax_cs.axhline(float(p.s_c) * 1e6, color="tab:orange", ls=":", lw=1, label="rupture s_c")
    ax_cs.set_ylabel("gap s [um]")
    ax_cs.set_title("close-up of the first impact", fontsize=9)
    ax_cs.legend(fontsize=7)
    ax_cE.plot(ms, data["E_close"] * 1e6, "-", color="black")
    ax_cE.set_xlabel("t - t_impact [ms]")
    ax_cE.set_ylabel("E [uJ] (elastic energy not counted)")
    fig.tight_layout()
    return PaperFigure(fig, data)


def synthetic_return_map(params: Params | None = None, n: int = 15) -> ReturnMap:
    """SYNTHETIC return-map data like the paper's Fig. 3a: the model's own return map at
    `params` over 0.5-2.4 uJ, plus Gaussian noise of 5 nJ (numpy seed 2026). The paper's
    points are not tabulated; these are what the model predicts at its parameters."""
    p = Params() if params is None else params
    E_n = np.linspace(0.5e-6, 2.4e-6, n)
    rng = np.random.default_rng(SYNTHETIC_SEED)
    E_next = np.asarray(return_map(p, E_n)) + SYNTHETIC_SIGMA * rng.standard_normal(n)
    comment = (
        "SYNTHETIC data, not a measurement: impactsim.return_map plus Gaussian noise "
        f"sigma = {SYNTHETIC_SIGMA:g} J, numpy seed {SYNTHETIC_SEED}"
    )
    return ReturnMap(E_n, E_next, np.full(n, SYNTHETIC_SIGMA), comment=comment)


def return_map_analysis(params: Params | None = None) -> PaperFigure:
    """Fig. 3a on SYNTHETIC data: the paper's straight-line analysis (eps from the slope,
    dE_cap from the intercept, over the points above 1 uJ) beside the full model fitted to
    the same points (eps, Vt, delta free, the imaged Vt = 0.25 +- 0.06 as a prior), and the
    inset: dE_cap of each pair, eps_line^2 E_n - E_{n+1}, as the paper computes it.

    `data`: `"E_n"`, `"E_next"`, `"sigma"`, `"eps_line"`, `"dE_cap_line"`, `"eps_fit"`,
    `"Vt_fit"`, `"delta_fit"`, `"E_model"`, `"E_next_model"`, `"dE_cap_pairs"`.
    """
    p = Params() if params is None else params
    data_set = synthetic_return_map(p)
    E_n, E_next = np.asarray(data_set.E_n), np.asarray(data_set.E_next)
    high = E_n >= paper.LINE_RANGE[0]
    eps_line, cap_line = paper.straight_line(E_n[high], E_next[high])
    start = p.replace(eps=0.7, Vt=0.1, delta=1e-5)  # poor starts, as fits/paper-like
    fit = fit_return_map(
        data_set, start, free=("eps", "Vt", "delta"), priors={"Vt": Prior(0.25, 0.06)}
    )
    grid = np.linspace(E_n.min(), E_n.max(), 40)
    data = {
        "E_n": E_n,
        "E_next": E_next,
        "sigma": np.asarray(data_set.sigma),
        "eps_line": eps_line,
        "dE_cap_line": cap_line,
        **{f"{name}_fit": float(fit.values[name]) for name in ("eps", "Vt", "delta")},
        **{f"{name}_stderr": float(fit.stderr[name]) for name in ("eps", "Vt", "delta")},
        "E_model": grid,
        "E_next_model": np.asarray(return_map(fit.params, grid)),
        "dE_cap_pairs": paper.capillary_loss_pairs(E_n, E_next, eps_line),
    }
    fig = Figure(figsize=(6.5, 5.5))
    ax = fig.subplots()
    uJ = 1e6
    ax.errorbar(
        E_n * uJ, E_next * uJ, yerr=data["sigma"] * uJ, fmt="o", ms=4, label="SYNTHETIC data"
    )
    ax.plot(
        grid * uJ, (eps_line**2 * grid - cap_line) * uJ, "--", color="tab:red",
        label=f"straight line: eps = {eps_line:.3f}, dE_cap = {cap_line * uJ:.3f} uJ",
    )  # fmt: skip
    ax.plot(
        grid * uJ, data["E_next_model"] * uJ, "-", color="black",
        label=f"full model fit: eps = {data['eps_fit']:.3f} +- {data['eps_stderr']:.3f}, "
        f"Vt = {data['Vt_fit']:.3f} +- {data['Vt_stderr']:.3f}",
    )  # fmt: skip
    ax.set_xlabel("E_n [uJ]")
    ax.set_ylabel("E_n+1 [uJ]")
    ax.set_title(
        f"Fig. 3a: return map (SYNTHETIC: model at eps = {float(p.eps):g}, Vt = "
        f"{float(p.Vt):g}, + 5 nJ noise)",
        fontsize=9,
    )
    ax.legend(fontsize=7, loc="upper left")
    inset = ax.inset_axes([0.6, 0.1, 0.36, 0.32])
    inset.plot(E_n * uJ, data["dE_cap_pairs"] * uJ, "o", ms=3)
    inset.axhline(float(closed_forms.capillary_loss(p)) * uJ, color="tab:orange", lw=1)
    inset.set_xlabel("E_n [uJ]", fontsize=7)
    inset.set_ylabel("dE_cap [uJ]", fontsize=7)
    inset.tick_params(labelsize=6)
    inset.set_title("pair by pair; line: quasi-static", fontsize=6)
    fig.tight_layout()
    return PaperFigure(fig, data)


def capillary_loss_vs_volume(params: Params | None = None, model_volumes=(0.01, 0.05, 0.25, 0.5)):
    """Fig. 3b: dE_cap against the bridge volume: the exact quasi-static integral, the
    paper's printed arctan form and its rounded F0 R sqrt(V), and the capillary work the
    model books in impacts at 0.6 m/s (which must lie on the exact curve).

    `data`: `"Vt"`, `"exact"`, `"printed"`, `"rounded"`, `"Vt_model"`, `"model"`.
    """
    p = Params() if params is None else params
    Vt = np.geomspace(1e-3, 0.5, 80)
    many = p.replace(Vt=Vt)
    model = [float(impact(p.replace(Vt=v), paper.V_EXAMPLE).loss_cap) for v in model_volumes]
    data = {
        "Vt": Vt,
        "exact": np.asarray(closed_forms.capillary_loss(many)),
        "printed": np.asarray(closed_forms.capillary_loss_paper(many)),
        "rounded": np.asarray(closed_forms.capillary_loss_paper_rounded(many)),
        "Vt_model": np.asarray(model_volumes, float),
        "model": np.asarray(model),
    }
    fig = Figure(figsize=(6, 4.4))
    ax = fig.subplots()
    uJ = 1e6
    ax.plot(Vt, data["exact"] * uJ, "-", color="black", label="exact quasi-static integral")
    ax.plot(
        Vt, data["printed"] * uJ, "--", label="paper: 0.67 F0 R sqrt(V) arctan(0.35 + 1.68 S_c)"
    )
    ax.plot(Vt, data["rounded"] * uJ, ":", label="paper: F0 R sqrt(V)")
    ax.plot(data["Vt_model"], data["model"] * uJ, "o", mfc="none", label="model's ledger, 0.6 m/s")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("bridge volume Vt = V / R^3")
    ax.set_ylabel("capillary loss dE_cap [uJ]")
    ax.set_title("Fig. 3b: the capillary loss against the bridge volume", fontsize=10)
    ax.legend(fontsize=7)
    fig.tight_layout()
    return PaperFigure(fig, data)


def loss_channels(params: Params | None = None, speeds=None) -> PaperFigure:
    """The figure the paper lacks: the loss per channel (solid damping, capillary, viscous,
    air) against the impact energy, stacked, for water and for a 10 mPa s silicone oil;
    one impact per speed. Captured impacts (all of E_in lost) are marked.

    `data`: per liquid (`"water"`, `"oil"`): `"E_in[liquid]"`, `"loss_<channel>[liquid]"`,
    `"E_out[liquid]"`, `"stuck[liquid]"` [J]; the figure stacks each over E_in.
    """
    p = Params() if params is None else params
    speeds = np.geomspace(0.1, 1.5, 16) if speeds is None else np.asarray(speeds, float)
    liquids = {"water": p, "oil": p.replace(**SILICONE_OIL)}
    data = {}
    fig = Figure(figsize=(10, 4.4))
    axes = fig.subplots(1, 2, sharey=True)
    uJ = 1e6
    for ax, (name, q) in zip(axes, liquids.items()):
        hits = [to_host(impact(q, float(v))) for v in speeds]
        E_in = np.array([float(h.E_in) for h in hits])
        data[f"E_in[{name}]"] = E_in
        data[f"stuck[{name}]"] = np.array([bool(h.stuck) for h in hits])
        stacked = [np.array([float(getattr(h, f"loss_{c}")) for h in hits]) for c in CHANNELS]
        for c, values in zip(CHANNELS, stacked):
            data[f"loss_{c}[{name}]"] = values
        kept = np.array([float(h.E_out) for h in hits])
        ax.stackplot(
            E_in * uJ, *(x / E_in for x in stacked), kept / E_in,
            labels=[CHANNEL_NAMES[c] for c in CHANNELS] + ["kept: E_out"],
            colors=[CHANNEL_COLOURS[c] for c in CHANNELS] + ["whitesmoke"], alpha=0.9,
        )  # fmt: skip
        data[f"E_out[{name}]"] = kept
        caught = data[f"stuck[{name}]"]
        if caught.any():
            ax.plot(
                E_in[caught] * uJ, np.full(caught.sum(), 1.02), "x", color="red", label="captured"
            )
        ax.set_xscale("log")
        ax.set_ylim(0, 1.05)
        ax.set_xlim(E_in.min() * uJ, E_in.max() * uJ)
        ax.set_xlabel("impact energy E_in [uJ]")
        viscosity = float(q.eta) * 1e3
        ax.set_title(
            f"{name}: eta = {viscosity:g} mPa s, gamma = {float(q.gamma):g} N/m", fontsize=9
        )
    axes[0].set_ylabel("fraction of E_in lost in one impact (stacked)")
    axes[1].legend(fontsize=7, loc="center right")
    fig.suptitle("Where the energy goes: loss per channel against impact energy", fontsize=10)
    fig.tight_layout()
    return PaperFigure(fig, data)


FIGURES = {
    "fig1b_bridge_force": bridge_force,
    "fig2_bouncing": bouncing,
    "fig3a_return_map": return_map_analysis,
    "fig3b_capillary_loss": capillary_loss_vs_volume,
    "loss_channels": loss_channels,
}


def reproduce(out, params: Params | None = None, progress=None) -> dict[str, PaperFigure]:
    """Every figure above, written to the folder `out` as PNG and PDF (atomically).

    **Arguments:**

    - `out`: the folder (made if missing).
    - `params`: the experiment (default `Params()`).
    - `progress`: called with a line of text before each figure (e.g. `print`).

    **Returns:**

    `{name: PaperFigure}`, the names those of the files (`fig2_bouncing.png`, ...).
    """
    from pathlib import Path

    from .plots import _finish

    folder = Path(out)
    folder.mkdir(parents=True, exist_ok=True)
    made = {}
    for name, make in FIGURES.items():
        if progress is not None:
            progress(f"  {name}: {(make.__doc__ or '').split(':')[0].strip()} ...")
        made[name] = make(params)
        for suffix in ("png", "pdf"):
            _finish(made[name].figure, folder / f"{name}.{suffix}")
    return made
