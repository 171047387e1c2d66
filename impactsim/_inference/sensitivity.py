"""Exact sensitivities of an impact to the model parameters (forward-mode autodiff).

`sensitivity` returns the Jacobian of chosen outputs with respect to chosen `Params` fields,
and the elasticities d ln y / d ln p = (p / y) dy/dp that make channels and parameters of
different units comparable (a 1% change of p moves y by that many %).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .._experiment.drop import drop, prepare_drop
from .._model.impact import CHANNELS, impact
from .._model.params import FIELD_RANGES, Params
from .._solver.options import SolverOptions, solver_options

IMPACT_OUTPUTS = (
    "v_out",
    "eps_eff",
    "loss_dry",
    "loss_cap",
    "loss_visc",
    "loss_air",
    "t_contact",
    "t_end",
    "E_out",
)
DEFAULT_OUTPUTS = ("v_out", "eps_eff", "loss_dry", "loss_cap", "loss_visc", "loss_air")
DEFAULT_WRT = ("eps", "Vt", "delta", "eta", "gamma", "R")


class Sensitivity(eqx.Module):
    """The Jacobian of some outputs with respect to some parameters, labelled.

    **Fields:**

    - `outputs`, `wrt`: the row and column labels (output names; `Params` field names).
    - `values`: the outputs y at the nominal parameters.
    - `inputs`: the nominal parameter values p.
    - `jacobian`: dy/dp, shape `(len(outputs), len(wrt))`, in SI units.
    - `title`: what was differentiated (for reports).
    """

    outputs: tuple[str, ...] = eqx.field(static=True)
    wrt: tuple[str, ...] = eqx.field(static=True)
    values: Float[Array, " outputs"]
    inputs: Float[Array, " wrt"]
    jacobian: Float[Array, "outputs wrt"]
    title: str = eqx.field(static=True, default="")

    @property
    def elasticity(self) -> Float[Array, "outputs wrt"]:
        """d ln y / d ln p = (p / y) dy/dp. Undefined, and NaN, where y = 0 (say, the
        capillary loss of a dry contact); `report` prints those as "undefined"."""
        y = self.values[:, None]
        return jnp.where(
            y != 0, self.jacobian * self.inputs[None, :] / jnp.where(y != 0, y, 1), jnp.nan
        )

    def report(self, kind: str = "elasticity") -> str:
        """A text table: `kind="elasticity"` (d ln y / d ln p) or `"raw"` (dy/dp, SI)."""
        if kind not in ("elasticity", "raw"):
            raise ValueError(f"kind must be 'elasticity' or 'raw', got {kind!r}")
        table = np.asarray(self.elasticity if kind == "elasticity" else self.jacobian)
        head = "d ln y / d ln p" if kind == "elasticity" else "dy / dp [SI]"
        lines = [self.title] if self.title else []
        lines.append(f"  {head:<16}{'value y':>13}" + "".join(f"{name:>12}" for name in self.wrt))
        for i, out in enumerate(self.outputs):
            cells = "".join(
                f"{'undefined':>12}" if not np.isfinite(x) else f"{x:>12.4g}" for x in table[i]
            )
            lines.append(f"  {out:<16}{float(self.values[i]):>13.5g}{cells}")
        lines.append(
            "  at " + ", ".join(f"{n} = {float(v):.4g}" for n, v in zip(self.wrt, self.inputs))
        )
        return "\n".join(lines)


def _check_names(outputs, wrt, allowed_outputs):
    bad = [o for o in outputs if o not in allowed_outputs]
    if bad:
        raise ValueError(f"unknown output(s) {bad}; choose from {allowed_outputs}")
    bad = [w for w in wrt if w not in FIELD_RANGES]
    if bad:
        raise ValueError(f"unknown parameter(s) {bad}; choose from {tuple(FIELD_RANGES)}")
    if not outputs or not wrt:
        raise ValueError("outputs and wrt must each name at least one quantity")


def drop_outputs(bounces: int) -> tuple[str, ...]:
    """The outputs of a drop's sensitivity: `E_1`..`E_n` (the apex energy after impact k,
    0 after a capture), `t_apex_1`..`t_apex_n`, and the drop's losses by channel."""
    return (
        *(f"E_{k}" for k in range(1, bounces + 1)),
        *(f"t_apex_{k}" for k in range(1, bounces + 1)),
        *(f"loss_{c}" for c in CHANNELS),
    )


def sensitivity(
    params: Params,
    v_in: float | None = None,
    *,
    H0: float | None = None,
    bounces: int = 4,
    outputs: tuple[str, ...] | None = None,
    wrt: tuple[str, ...] = DEFAULT_WRT,
    solver: SolverOptions | None = None,
) -> Sensitivity:
    """Exact derivatives of one impact's (or one drop's) outputs with respect to `Params`
    fields.

    Forward-mode autodiff through the integrator (`jax.jacfwd`); event times are
    differentiated by the implicit function theorem, so these are the derivatives of the
    discretised model, not finite differences.

    **Arguments:**

    - `params`: a `Params` (scalar fields).
    - `v_in`: the impact speed [m/s], for one impact.
    - `H0`, `bounces`: instead of `v_in`, a drop from rest at gap `H0` [m] with `bounces`
      impacts: its apex energies, apex times and losses (`drop_outputs(bounces)`).
    - `outputs`: names of `ImpactResult` quantities (`IMPACT_OUTPUTS`; default
      `DEFAULT_OUTPUTS`), or of the drop's (default: the apex energies `E_1`..`E_n`).
    - `wrt`: `Params` float fields to differentiate with respect to.
    - `solver`: the simulator's `SolverOptions` (default `SolverOptions()`).

    **Returns:**

    A `Sensitivity`.
    """
    if (v_in is None) == (H0 is None):
        raise ValueError("give either v_in (one impact) or H0 (a drop), not both or neither")
    wrt = tuple(wrt)
    solver = solver_options(solver)
    if v_in is not None:
        outputs = tuple(outputs) if outputs is not None else DEFAULT_OUTPUTS
        _check_names(outputs, wrt, IMPACT_OUTPUTS)
        impact(params, v_in, solver=solver)  # validates v_in eagerly, with a clear message

        def fn(x):
            r = impact(params.replace(**x), v_in, solver=solver)
            return jnp.stack([jnp.asarray(getattr(r, name), jnp.float64) for name in outputs])

        title = f"Sensitivity of one impact at v_in = {float(v_in):g} m/s"
    else:
        # validates params, H0 and bounces eagerly, without running the drop
        prepare_drop(params, H0, bounces, solver, "auto")
        allowed = drop_outputs(bounces)
        outputs = tuple(outputs) if outputs is not None else allowed[:bounces]
        _check_names(outputs, wrt, allowed)

        def fn(x):
            d = drop(params.replace(**x), H0, bounces, solver=solver)
            losses = {f"loss_{c}": jnp.sum(v) for c, v in d.loss_per_bounce.items()}
            series = {"E": d.E, "t_apex": d.t_apex}
            values = [
                losses[name]
                if name in losses
                else series[name.rsplit("_", 1)[0]][int(name.rsplit("_", 1)[1])]
                for name in outputs
            ]
            return jnp.stack(values)

        title = f"Sensitivity of a drop from H0 = {float(H0):g} m, {bounces} impacts at most"
    x0 = {name: getattr(params, name) for name in wrt}
    # no outer jit: jacfwd of the jitted model compiles several times faster than jit of it
    jac = jax.jacfwd(fn)(x0)
    return Sensitivity(
        outputs=outputs,
        wrt=wrt,
        values=fn(x0),
        inputs=jnp.stack([jnp.asarray(x0[name], jnp.float64) for name in wrt]),
        jacobian=jnp.stack([jac[name] for name in wrt], axis=1),
        title=title,
    )
