"""Command line: `impactsim reproduce`, `impactsim impact --v-in 0.6 --set eps=0.8`."""

from __future__ import annotations

import argparse
import math
import sys

from . import closed_forms
from .impact import impact
from .params import FIELD_RANGES, Params
from .report import channel_table


def _parse_sets(items: list[str]) -> dict:
    changes = {}
    for item in items:
        name, sep, value = item.partition("=")
        name = name.strip()
        if not sep:
            raise SystemExit(f"--set expects NAME=VALUE, got {item!r}")
        if name in FIELD_RANGES:
            try:
                changes[name] = float(value)
            except ValueError:
                raise SystemExit(f"--set {name}: {value!r} is not a number") from None
        elif name == "clamp":
            changes[name] = value.strip().lower() in ("1", "true", "yes", "on")
        elif name in ("geometry", "drag", "bridge"):
            changes[name] = value.strip()
        else:
            raise SystemExit(f"--set: unknown parameter {name!r}; known: {sorted(FIELD_RANGES)}")
    return changes


def _params(args) -> Params:
    try:
        return Params(**_parse_sets(args.set))
    except ValueError as error:
        raise SystemExit(f"error: {error}") from None


def cmd_impact(args) -> None:
    params = _params(args)
    try:
        result = impact(params, args.v_in)
    except ValueError as error:
        raise SystemExit(f"error: {error}") from None
    print(channel_table(result, f"One impact at {args.v_in} m/s"))


def cmd_reproduce(args) -> None:
    params = _params(args)
    H0 = args.height
    v_drop = math.sqrt(2 * float(params.g) * H0)
    print("impactsim: the paper's experiment (Fingerle & Herminghaus), 1 mm glass bead on")
    print("wet glass, Vt = 0.25, eps = 0.82 (physics.md defaults)\n")
    print(channel_table(impact(params, 0.6), "1. One impact at 0.6 m/s (physics.md section 8)"))
    print()
    title = (
        f"2. The first impact of a drop from {H0 * 100:g} cm: v_in = sqrt(2 g H0) = "
        f"{v_drop:.4f} m/s\n   (free fall without air: drops with flights come with issue 3)"
    )
    print(channel_table(impact(params, v_drop), title))
    print("\nClosed forms (physics.md section 5) for these parameters:")
    rows = [
        ("capillary loss, exact integral", closed_forms.capillary_loss(params)),
        ("  the paper's printed form", closed_forms.capillary_loss_paper(params)),
        ("  the paper's F0 R sqrt(V)", closed_forms.capillary_loss_paper_rounded(params)),
        (
            "air loss of a 2 cm flight (Stokes)",
            closed_forms.air_loss_flight(params, float(params.m * params.g) * H0),
        ),
    ]
    for label, value in rows:
        print(f"  {label:<38}{float(value) * 1e6:>10.4f} uJ")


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
    p_repro.add_argument("--height", type=float, default=0.02, help="release height [m]")
    p_repro.set_defaults(func=cmd_reproduce)
    args = parser.parse_args(argv)
    args.func(args)


if __name__ == "__main__":
    main(sys.argv[1:])
