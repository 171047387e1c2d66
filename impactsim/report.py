"""Plain-text tables of impact results (used by the CLI; no plotting, no I/O)."""

from __future__ import annotations

from .impact import CHANNELS, ImpactResult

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
