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

from .impact import impact
from .params import FIELD_RANGES, Params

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


def sensitivity(
    params: Params,
    v_in: float,
    *,
    outputs: tuple[str, ...] = DEFAULT_OUTPUTS,
    wrt: tuple[str, ...] = DEFAULT_WRT,
) -> Sensitivity:
    """Exact derivatives of one impact's outputs with respect to `Params` fields.

    Forward-mode autodiff through the integrator (`jax.jacfwd`); event times are
    differentiated by the implicit function theorem, so these are the derivatives of the
    discretised model, not finite differences. (A drop's apex energies are differentiable
    too, `jax.jacfwd(lambda q: drop(q, H0, n).E)`, but not yet offered here.)

    **Arguments:**

    - `params`: a `Params` (scalar fields).
    - `v_in`: the impact speed [m/s].
    - `outputs`: names of `ImpactResult` quantities (`IMPACT_OUTPUTS`).
    - `wrt`: `Params` float fields to differentiate with respect to.

    **Returns:**

    A `Sensitivity`.
    """
    outputs, wrt = tuple(outputs), tuple(wrt)
    _check_names(outputs, wrt, IMPACT_OUTPUTS)
    impact(params, v_in)  # validates v_in eagerly, with a clear message

    def fn(x):
        r = impact(params.replace(**x), v_in)
        return jnp.stack([jnp.asarray(getattr(r, name), jnp.float64) for name in outputs])

    x0 = {name: getattr(params, name) for name in wrt}
    # no outer jit: jacfwd of the jitted impact compiles several times faster than jit of it
    jac = jax.jacfwd(fn)(x0)
    return Sensitivity(
        outputs=outputs,
        wrt=wrt,
        values=fn(x0),
        inputs=jnp.stack([jnp.asarray(x0[name], jnp.float64) for name in wrt]),
        jacobian=jnp.stack([jac[name] for name in wrt], axis=1),
        title=f"Sensitivity of one impact at v_in = {float(v_in):g} m/s",
    )
