# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # 04. Sensitivities: which parameter moves which loss
#
# The simulator is differentiable, so the derivative of any output of an impact (or of a
# drop) with respect to any parameter is exact, not a finite difference: forward-mode
# automatic differentiation through the integrator, with the event times (touch, release,
# rupture) differentiated by the implicit function theorem. This notebook shows
#
# - `im.sensitivity` of one impact at 0.6 m/s, as elasticities d ln y / d ln p (a 1% change
#   of p moves y by that many %), with a few of them checked against the closed forms,
# - the same for a drop from 2 cm: the apex energies after the first bounces,
# - tornado charts of both (`plots.plot_tornado`),
# - a check of one derivative against central finite differences.
#
# Each `sensitivity` call traces the derivative of the whole simulator in this process
# (tens of seconds; compiling it, the first time, takes a minute or two more).
# With `IMPACTSIM_NOTEBOOK_OUT=folder` the figures are also saved there as PNG.

# %%
import os

import matplotlib.pyplot  # noqa: F401  (in Jupyter: the inline display of Figure objects)
import numpy as np
from matplotlib.figure import Figure

import impactsim as im
from impactsim import plots

OUT = os.environ.get("IMPACTSIM_NOTEBOOK_OUT")


def save(fig, name):
    """The figure, also written to $IMPACTSIM_NOTEBOOK_OUT/04_<name>.png when that is set."""
    if OUT:
        os.makedirs(OUT, exist_ok=True)
        fig.savefig(os.path.join(OUT, f"04_{name}.png"), dpi=110)
    return fig


# %% [markdown]
# ## One impact
#
# The default outputs are the rebound speed, the effective restitution and the four loss
# channels; the default parameters are eps, the bridge volume Vt, the roughness cutoff
# delta, the viscosity eta, the surface tension gamma and the radius R. `report()` prints
# the elasticities, `report("raw")` the derivatives dy/dp in SI units.

# %%
p = im.Params()
v_in = 0.6
sens = im.sensitivity(p, v_in)
print(sens.report())
print()
print(sens.report("raw"))

# %% [markdown]
# Some of these numbers can be read off the physics:
#
# - the capillary loss is F0 times a length, F0 = 2 pi Rb gamma cos theta, so its
#   elasticity with respect to gamma is exactly 1 (and, in a quasi-static bridge, it does not
#   depend on eps or delta at all);
# - the viscous loss is proportional to eta (elasticity ~1) and depends on delta through
#   ln(1 + s_c / delta), so its elasticity with respect to delta is about
#   -1 / ln(1 + s_c / delta), a small number: delta is hard to measure (notebook 03);
# - v_out^2 ~ eps^2 v_in^2 - 2 dE_liquid / m: the liquid takes a roughly fixed amount, so
#   v_out is more than proportionally sensitive to eps, d ln v_out / d ln eps ~
#   eps^2 v_in^2 / v_out^2 > 1.

# %%
el = np.asarray(sens.elasticity)
row, col = sens.outputs.index, sens.wrt.index
v_out = float(sens.values[row("v_out")])
s_c, delta = float(p.s_c), float(p.delta)
expect_delta = -(s_c / (s_c + delta)) / np.log1p(s_c / delta)
expect_eps = float(p.eps) ** 2 * v_in**2 / v_out**2
checks = [
    ("d ln loss_cap / d ln gamma", el[row("loss_cap"), col("gamma")], 1.0, 1e-6),
    ("d ln loss_visc / d ln eta", el[row("loss_visc"), col("eta")], 1.0, 0.05),
    ("d ln loss_visc / d ln delta", el[row("loss_visc"), col("delta")], expect_delta, 0.05),
    ("d ln v_out / d ln eps", el[row("v_out"), col("eps")], expect_eps, 0.05),
]
for label, got, expected, rel in checks:
    print(f"{label:<28} {got:+.4f}   estimate {expected:+.4f}")
    assert abs(got - expected) < rel * abs(expected)

# %%
fig_tornado_impact = save(
    plots.plot_tornado(sens, "v_out", title=f"v_out of one impact at {v_in} m/s"),
    "tornado_impact",
)
fig_tornado_impact

# %% [markdown]
# eps dominates the rebound; every other parameter has an elasticity of 0.1 or less: a
# 10% error on gamma moves v_out by about 1%, one on delta by 0.05%.
#
# ## A drop
#
# With `H0` instead of `v_in`, `im.sensitivity` differentiates a drop: the apex energies
# `E_1`, `E_2`, ... after each impact, the apex times and the drop's total losses by
# channel. Errors compound from bounce to bounce, so later apexes are more sensitive.

# %%
sens_drop = im.sensitivity(p, H0=0.02, bounces=4, outputs=("E_1", "E_2", "t_apex_2", "loss_cap"))
print(sens_drop.report())
el_drop = np.asarray(sens_drop.elasticity)
of_eps = dict(zip(sens_drop.outputs, el_drop[:, sens_drop.wrt.index("eps")]))
assert of_eps["E_2"] > of_eps["E_1"] > 1  # the second apex is the more sensitive

# %%
fig_tornado_drop = save(
    plots.plot_tornado(sens_drop, "E_2", title="E_2, the second apex of a drop from 2 cm"),
    "tornado_drop",
)
fig_tornado_drop

# %% [markdown]
# ## Checking a derivative against finite differences
#
# The central difference [y(p + h) - y(p - h)] / 2h approaches the derivative as h
# shrinks, until the solver's own error (relative tolerance 1e-10) divided by h takes over.
# Here d v_out / d Vt of the single impact, over a range of steps; each point is two
# ordinary impacts, so this costs a fraction of a second.

# %%
exact = float(sens.jacobian[row("v_out"), col("Vt")])
Vt = float(p.Vt)
steps = Vt * np.logspace(-7, -1, 7)
central = []
for h in steps:
    up = float(im.impact(p.replace(Vt=Vt + h), v_in).v_out)
    down = float(im.impact(p.replace(Vt=Vt - h), v_in).v_out)
    central.append((up - down) / (2 * h))
error = np.abs(np.array(central) - exact) / abs(exact)
for h, c, e in zip(steps, central, error):
    print(f"  h = {h:8.2e}: central difference {c:+.10f}, relative error {e:.1e}")
print(f"  exact (forward mode):             {exact:+.10f}")
assert error.min() < 1e-6

fig = Figure(figsize=(5.5, 4))
ax = fig.subplots()
ax.loglog(steps / Vt, error, "o-")
ax.set_xlabel("relative step h / Vt")
ax.set_ylabel("|central difference - exact| / |exact|")
ax.set_title("d v_out / d Vt: finite differences against forward mode", fontsize=10)
fig.tight_layout()
fig_fd = save(fig, "finite_differences")
fig_fd

# %% [markdown]
# At large steps the difference carries the curvature (error ~ h^2); at small ones the
# integrator's rounding; in between it agrees with the exact derivative to the accuracy
# the simulation itself has.
