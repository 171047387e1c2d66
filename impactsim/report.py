"""Plain-text tables of impact results (used by the CLI; no plotting, no I/O)."""

from __future__ import annotations

from ._model.impact import CHANNELS, ImpactResult

_LABELS = {
    "dry": "solid damping (dry)",
    "cap": "capillary hysteresis",
    "visc": "viscous liquid",
    "air": "air drag",
}


def channel_table(result: ImpactResult, title: str = "") -> str:
    """The energy channels of one impact as an aligned text table (energies in uJ)."""
    E_in = float(result.E_in)
    lines = [title] if title else []
    lines += [
        f"  v_in  = {float(result.v_in):.6g} m/s    v_out = {float(result.v_out):.6g} m/s"
        f"    eps_eff = {float(result.eps_eff):.6f}",
        f"  contact {float(result.t_contact) * 1e6:.3f} us, impact {float(result.t_end) * 1e3:.4f}"
        f" ms, {int(result.num_steps)} solver steps"
        + ("    CAPTURED (stuck)" if bool(result.stuck) else ""),
        f"  {'channel':<24}{'energy [uJ]':>14}{'of E_in':>10}",
        f"  {'E_in':<24}{E_in * 1e6:>14.6f}{1:>10.2%}",
    ]
    for name in CHANNELS:
        value = float(getattr(result, f"loss_{name}"))
        lines.append(f"  {_LABELS[name]:<24}{value * 1e6:>14.6f}{value / E_in:>10.2%}")
    lines.append(
        f"  {'E_out':<24}{float(result.E_out) * 1e6:>14.6f}{float(result.E_out) / E_in:>10.2%}"
    )
    lines.append(
        f"  ledger residual (E_in - E_out - losses) / E_in = {float(result.ledger_residual):.1e}"
    )
    return "\n".join(lines)


def drop_table(result, title: str = "") -> str:
    """A drop bounce by bounce: apex energy, impact speeds and the losses of each bounce
    (apex n to apex n + 1; air includes the flights), in uJ."""
    lines = [title] if title else []
    losses = {name: value for name, value in result.loss_per_bounce.items()}
    header = (
        f"  {'n':>3}{'t_impact [s]':>14}{'E_n [uJ]':>12}{'v_in [m/s]':>12}{'v_out [m/s]':>13}"
        + "".join(f"{name + ' [uJ]':>12}" for name in CHANNELS)
        + f"{'E_n+1 [uJ]':>12}"
    )
    lines.append(header)
    E = result.E
    for n in range(len(result.stuck)):
        if not bool(result.happened[n]):
            if bool(result.stuck[n]):
                lines.append(f"  apex {n} lies in the film: captured in the film")
            break
        row = (
            f"  {n:>3}{float(result.t_impact[n]):>14.6f}{float(E[n]) * 1e6:>12.5f}"
            f"{float(result.impacts.v_in[n]):>12.5f}{float(result.impacts.v_out[n]):>13.5f}"
            + "".join(f"{float(losses[name][n]) * 1e6:>12.5f}" for name in CHANNELS)
            + f"{float(E[n + 1]) * 1e6:>12.5f}"
        )
        lines.append(row + ("  CAPTURED" if bool(result.stuck[n]) else ""))
    n_imp = int(result.num_impacts)
    in_film = bool((result.stuck & ~result.happened).any())
    if bool(result.captured) and not in_film:
        lines.append(f"  captured at impact {n_imp - 1} (t = {float(result.t_apex[-1]):.6f} s)")
    elif in_film:
        lines.append(f"  captured in the film after {n_imp} impacts")
    else:
        lines.append(f"  still bouncing after {n_imp} impacts")
    residual = float(abs(result.ledger_residual).max())
    lines.append(f"  max ledger residual per bounce (E_n - E_n+1 - losses) / E_n = {residual:.1e}")
    return "\n".join(lines)
