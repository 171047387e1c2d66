"""The paper's numbers beside the model's: Fingerle & Herminghaus, "Mechanisms of
dissipation in wet granular matter" (arXiv:0708.2597), reproduced by `impactsim reproduce`.

Each row of `paper_table` holds the value the paper prints, what the model gives when it
is run (an impact, a drop, a return map), what the paper's own formula gives with the
paper's inputs, and a verdict with its reason (docs/model.md, section 12, discusses
each). Host-level code: it runs the model, it is not itself traced.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from ._core.results import to_host
from ._experiment.drop import drop, return_map
from ._model import closed_forms
from ._model.impact import impact
from ._model.params import Params

FPS = 491.3  # the paper's camera [frames/s]: frames 2.04 ms apart
RHO_LIQ = 1000.0  # water's density [kg/m^3], for the capillary-wave time
H_DROP = 0.02  # the paper's drop height [m]
V_EXAMPLE = 0.6  # an impact from about 2 cm [m/s]
LINE_RANGE = (1e-6, 2e-6)  # apex energies [J] of the straight-line analysis


class PaperRow(NamedTuple):
    """One of the paper's numbers.

    - `quantity`: what it is; `unit`: the unit of the three values (as printed).
    - `paper`: the paper's printed value, as text (with its error where given).
    - `model`: what the model gives when run (NaN where the model has no such output).
    - `formula`: the paper's formula evaluated with the paper's inputs (NaN where none).
    - `agrees`: whether the paper's value stands; `reason`: one line on why (not).
    """

    quantity: str
    unit: str
    paper: str
    model: float
    formula: float
    agrees: bool
    reason: str


def bridge_height(params: Params) -> float:
    """The bridge's height at contact over R, the paper's h/R = sqrt(Vt / 2 pi)."""
    return math.sqrt(float(params.Vt) / (2 * math.pi))


def capillary_wave_time(params: Params, rho_liq: float = RHO_LIQ) -> float:
    """The paper's tau = sqrt(rho_liq h^3 / gamma), the time of a capillary wave of length h."""
    h = float(params.R) * bridge_height(params)
    return math.sqrt(rho_liq * h**3 / float(params.gamma))


def energy_of_bridge_time(params: Params, rho_liq: float = RHO_LIQ) -> float:
    """The paper's E_tau = 8 pi R^2 gamma rho / (3 (h/R) rho_liq): the impact energy at which
    the surfaces stay closer than h for a time tau [J]."""
    R, gamma, rho = (float(x) for x in (params.R, params.gamma, params.rho))
    return 8 * math.pi * R**2 * gamma * rho / (3 * bridge_height(params) * rho_liq)


def straight_line(E_n, E_next) -> tuple[float, float]:
    """The paper's analysis of a return map: a least-squares line E_{n+1} = a E_n + b,
    read as eps = sqrt(a) and dE_cap = -b. Returns `(eps, dE_cap)`."""
    slope, intercept = np.polyfit(np.asarray(E_n, float), np.asarray(E_next, float), 1)
    return math.sqrt(max(slope, 0.0)), -float(intercept)


def capillary_loss_pairs(E_n, E_next, eps: float):
    """dE_cap of each consecutive pair, eps^2 E_n - E_{n+1}, as in the paper's inset."""
    return eps**2 * np.asarray(E_n, float) - np.asarray(E_next, float)


def volume_for_capillary_loss(params: Params, loss: float) -> float:
    """The bridge volume Vt whose exact quasi-static capillary loss is `loss` [J]
    (monotonic in Vt: found on a log grid, then refined by bisection)."""
    lo, hi = 1e-6, 2.0
    for _ in range(60):
        mid = math.sqrt(lo * hi)
        value = float(closed_forms.capillary_loss(params.replace(Vt=mid)))
        lo, hi = (mid, hi) if value < loss else (lo, mid)
    return math.sqrt(lo * hi)


def paper_table(params: Params | None = None) -> list[PaperRow]:
    """The paper's numbers, each beside the model's and the formula's.

    **Arguments:**

    - `params`: the experiment (default `Params()`: the paper's 1 mm glass bead on wet
      glass, water, Vt = 0.25, eps = 0.82).

    **Returns:**

    A list of `PaperRow`.
    """
    p = Params() if params is None else params
    uJ, nJ = 1e6, 1e9
    rows = []
    hit = to_host(impact(p, V_EXAMPLE))

    # the straight-line analysis of the model's own return map (no air: the paper corrects
    # for it), over the energies where the paper's line lies
    still = p.replace(eta_air=0.0)
    E_line = np.linspace(*LINE_RANGE, 11)
    eps_line, cap_line = straight_line(E_line, np.asarray(return_map(still, E_line)))
    rows.append(
        PaperRow(
            "eps, sqrt of the return map's slope", "", "0.82 +- 0.02", eps_line, float(p.eps),
            False,
            f"the model made with eps = {float(p.eps):g} gives sqrt(slope) = {eps_line:.3f}: "
            "the viscous loss grows with E, so the slope underestimates eps",
        )
    )  # fmt: skip
    cap_exact = float(closed_forms.capillary_loss(p))
    vt_intercept = volume_for_capillary_loss(p, 0.07e-6)
    rows.append(
        PaperRow(
            "dE_cap, the line's intercept (high energies)", "uJ", "0.07 +- 0.02",
            cap_line * uJ, cap_exact * uJ, False,
            f"the imaged Vt = {float(p.Vt):g} gives {cap_exact * uJ:.3f} uJ quasi-statically; "
            f"0.07 uJ needs Vt = {vt_intercept:.3f} (the paper: a bridge that has no time to form)",
        )
    )  # fmt: skip
    printed = float(closed_forms.capillary_loss_paper(p))
    rounded = float(closed_forms.capillary_loss_paper_rounded(p))
    pair = p.replace(geometry="sphere-sphere")
    pair_printed = float(closed_forms.capillary_loss_paper(pair))
    spread = [float(closed_forms.capillary_loss(p.replace(Vt=p.Vt + d))) for d in (-0.06, 0.06)]
    rows.append(
        PaperRow(
            f"dE_cap for Vt = {float(p.Vt):g}", "uJ", "0.214 +- 0.056",
            float(hit.loss_cap) * uJ, printed * uJ, True,
            f"within its error of the exact integral {cap_exact * uJ:.4f} (printed arctan form "
            f"{printed * uJ:.4f} on a plate, {pair_printed * uJ:.4f} for two spheres; F0 R "
            f"sqrt(V) {rounded * uJ:.4f}); Vt +- 0.06 gives {spread[0] * uJ:.3f}-"
            f"{spread[1] * uJ:.3f} uJ, not +- 0.056",
        )
    )  # fmt: skip
    h = bridge_height(p)
    rows.append(PaperRow("bridge height h/R = sqrt(Vt / 2 pi)", "", "~0.2", math.nan, h, True, ""))
    tau = capillary_wave_time(p)
    rows.append(
        PaperRow("capillary-wave time tau", "s", "3.3e-4", math.nan, tau, True, "")
    )  # fmt: skip
    E_tau = energy_of_bridge_time(p)
    rows.append(
        PaperRow(
            "E_tau = 8 pi R^2 gamma rho / (3 h/R rho_liq)", "nJ", "~780", math.nan,
            E_tau * nJ, False,
            f"the formula gives {E_tau * uJ:.2f} uJ: the printed value is ten times too small",
        )
    )  # fmt: skip
    v_from_2cm = math.sqrt(2 * float(p.g) * H_DROP)
    paper_visc = float(p.m * closed_forms.paper_v0(p)) * v_from_2cm
    rows.append(
        PaperRow(
            f"viscous loss of an impact at {V_EXAMPLE:g} m/s, ~ m v0 v", "nJ", "< 3",
            float(hit.loss_visc) * nJ, paper_visc * nJ, False,
            f"the log factor ln(1 + s_c / delta) = {float(closed_forms.viscous_log(p)):.1f} and "
            "the plate's prefactor (4x the two spheres') make it comparable to dE_cap",
        )
    )  # fmt: skip
    fall = to_host(drop(p, H_DROP, 1))
    fast = to_host(drop(p.replace(drag="schiller-naumann"), H_DROP, 1))
    stokes_air = 0.5 * float(closed_forms.air_loss_flight(p, float(fall.E[0])))
    rows.append(
        PaperRow(
            "air loss of the fall from 2 cm (Stokes)", "nJ", "above the viscous loss",
            float(fall.loss_air_fall[0]) * nJ, stokes_air * nJ, False,
            f"below the viscous loss; with Schiller-Naumann drag "
            f"{float(fast.loss_air_fall[0]) * nJ:.1f} nJ (Re ~ 80: Stokes is too low)",
        )
    )  # fmt: skip
    Re = float(p.rho_air) * v_from_2cm * 2 * float(p.R) / float(p.eta_air)
    rows.append(
        PaperRow(
            "Reynolds number from 2 cm, rho_air v 2R / eta_air", "", "~30", Re,
            math.sqrt(H_DROP / 15.6e-6), False,
            "the paper's sqrt(H / 15.6 um) is not the Reynolds number of the fall; "
            "Stokes drag underestimates the air loss there",
        )
    )  # fmt: skip
    v_first = float(fall.impacts.v_in[0])
    rows.append(
        PaperRow(
            "impact speed from 2 cm",
            "m/s",
            "a few cm/s",
            v_first,
            v_from_2cm,
            False,
            "sqrt(2 g H) = 0.63 m/s (air drag removes a fraction of a percent): a slip",
        )
    )
    return rows


def format_table(rows: list[PaperRow]) -> str:
    """The rows as a plain-text table (quantity, paper, model, formula, verdict), each
    discrepant row followed by its reason."""
    head = f"{'quantity':<52}{'paper':>24}{'model':>11}{'formula':>11}  verdict"
    lines = [head, "-" * len(head)]
    for row in rows:
        unit = f" [{row.unit}]" if row.unit else ""
        shown = [_number(x) for x in (row.model, row.formula)]
        verdict = "agrees" if row.agrees else "discrepant"
        lines.append(
            f"{row.quantity + unit:<52}{row.paper:>24}{shown[0]:>11}{shown[1]:>11}  {verdict}"
        )
        if row.reason:
            lines.append(f"{'':<4}{row.reason}")
    return "\n".join(lines)


def _number(x: float) -> str:
    if not math.isfinite(x):
        return "-"
    return f"{x:.3e}" if (abs(x) < 1e-2 or abs(x) >= 1e4) and x != 0 else f"{x:.4g}"
