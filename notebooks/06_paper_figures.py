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
# # 06. The paper reproduced
#
# Fingerle and Herminghaus, "Mechanisms of dissipation in wet granular matter"
# (arXiv:0708.2597), made by the model: its numbers beside the model's, and its figures.
# This is what `impactsim reproduce` prints and writes; here each figure comes with the
# numbers it draws (`PaperFigure.data`), so they can be looked at and checked.
#
# It runs as a plain script (`python notebooks/06_paper_figures.py`) and opens as a
# notebook with jupytext. With `IMPACTSIM_NOTEBOOK_OUT=folder` it also saves its figures
# there as PNG.

# %%
import os

import matplotlib.pyplot  # noqa: F401  (in Jupyter: the inline display of Figure objects)
import numpy as np

import impactsim as im
from impactsim import paper, paper_figures

OUT = os.environ.get("IMPACTSIM_NOTEBOOK_OUT")
params = im.Params()  # the paper's 1 mm glass bead on wet glass, water, Vt = 0.25


def show(made, name):
    if OUT:
        made.figure.savefig(os.path.join(OUT, f"06_{name}.png"), dpi=100)
    return made.figure


# %% [markdown]
# ## The paper's numbers
#
# Each row: the value the paper prints, what the model gives when it runs (an impact, a
# drop, a return map), the paper's own formula with the paper's inputs, and whether the
# printed value stands. The discrepant rows are the paper's slips and its open finding:
# the capillary loss at high energy is three times below the quasi-static bridge's.

# %%
rows = paper.paper_table(params)
print(paper.format_table(rows))

# %% [markdown]
# ## Fig. 1b: the bridge force
#
# Willett's quasi-static force, normalised by the contact force F0, from contact to
# rupture. On the approach there is no bridge yet: the area under the withdrawal curve is
# the energy the bridge takes (the hysteresis).

# %%
fig1b = paper_figures.bridge_force(params)
print({k: round(v, 4) for k, v in fig1b.data.items() if k.startswith("s_c")})
show(fig1b, "fig1b")

# %% [markdown]
# ## Fig. 2: a drop seen by the paper's camera
#
# Height and mechanical energy at 491.3 frames/s, and a close-up of the first impact: the
# energy falls in the contact (the dashpot; the elastic energy is not counted in
# E = m v^2/2 + m g s) and then, more slowly, while the bridge pulls the bead back.

# %%
fig2 = paper_figures.bouncing(params)
print("apex energies [uJ]:", np.round(fig2.data["E_apex"] * 1e6, 4))
show(fig2, "fig2")

# %% [markdown]
# ## Fig. 3a: the return map, read as the paper does and by the full model
#
# The data are SYNTHETIC (the model at the defaults plus 5 nJ of noise). A straight line
# through the high-energy points reads eps from the slope and the capillary loss from the
# intercept; it reads eps low, because the viscous loss grows with the energy. The full
# model, fitted to the same points, recovers the eps the data were made with.

# %%
fig3a = paper_figures.return_map_analysis(params)
d = fig3a.data
print(f"straight line: eps = {d['eps_line']:.4f}, dE_cap = {d['dE_cap_line'] * 1e6:.4f} uJ")
print(f"full model:    eps = {d['eps_fit']:.4f} +- {d['eps_stderr']:.4f} (made with 0.82)")
show(fig3a, "fig3a")

# %% [markdown]
# ## Fig. 3b: the capillary loss against the bridge volume
#
# The exact integral of Willett's force, the paper's printed form (which drops the lower
# limit's arctan) and its rounded F0 R sqrt(V); the circles are the capillary work the
# model books in simulated impacts, on the exact curve.

# %%
fig3b = paper_figures.capillary_loss_vs_volume(params)
assert np.allclose(fig3b.data["model"], [
    float(im.closed_forms.capillary_loss(params.replace(Vt=v))) for v in fig3b.data["Vt_model"]
], rtol=1e-6)  # fmt: skip
show(fig3b, "fig3b")

# %% [markdown]
# ## Where the energy goes
#
# The figure the paper lacks: the fraction of the impact energy each channel takes, for
# water and for a 10 mPa s silicone oil. In water the bridge dominates at low energy and
# the solid contact at high energy; in the oil the viscous liquid takes over, and captures
# the bead below about half a microjoule.

# %%
channels = paper_figures.loss_channels(params)
show(channels, "channels")
