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
# # 02. A drop, and its return map
#
# The bead of notebook 01 is released from rest 2 cm above the wetted plate and bounces
# until the liquid captures it. This notebook shows
#
# - the apex energies E_n = m g s_apex of the bounces, and where each bounce's energy went,
# - the trajectory s(t) and the mechanical energy E(t) as a camera would see them,
# - the return map E_{n+1}(E_n) of the model, over a grid of impact energies,
# - and the paper's linear form E_{n+1} = eps^2 E_n - dE_cap beside it.
#
# Plain script or jupytext notebook; with `IMPACTSIM_NOTEBOOK_OUT=folder` the figures are
# also saved there as PNG.

# %%
import os

import matplotlib.pyplot  # noqa: F401  (in Jupyter: the inline display of Figure objects)
import numpy as np

import impactsim as im
from impactsim import plots
from impactsim.report import drop_table

OUT = os.environ.get("IMPACTSIM_NOTEBOOK_OUT")


def save(fig, name):
    """The figure, also written to $IMPACTSIM_NOTEBOOK_OUT/02_<name>.png when that is set."""
    if OUT:
        os.makedirs(OUT, exist_ok=True)
        fig.savefig(os.path.join(OUT, f"02_{name}.png"), dpi=110)
    return fig


# %% [markdown]
# ## The drop
#
# `im.trajectory` simulates the drop (`im.drop`: a `lax.scan` over bounces, here 12 at
# most) and samples the gap at the frames of the paper's camera, 491.3 frames/s. Its
# `drop` field is the `DropResult` itself: apex energies `E` (zero after the capture),
# apex and impact times, every impact's `ImpactResult`, and the losses of each bounce.
# Between impacts the bead flies under gravity and Stokes air drag (a closed form).

# %%
p = im.Params()
H0 = 0.02  # m, release gap
traj = im.trajectory(p, H0, 12, fps=491.3)
d = traj.drop
print(drop_table(d, f"A drop from {H0 * 100:g} cm"))

# %% [markdown]
# The first bounce keeps about half of the apex energy, the later ones less and less (the
# bridge takes the same 0.2 uJ from each), until the bead comes back with too little energy
# to tear the bridge: it is caught. Each bounce's ledger (apex to
# apex, flights included) closes; in the last one, what the losses leave is the energy the
# bead is held with, m g s at the gap where the bridge caught it (`E_out` of that impact).

# %%
n = int(d.num_impacts)
E = np.asarray(d.E)
print(f"{n} impacts, captured: {bool(d.captured)}")
for i in range(n + 1):
    print(f"  E_{i} = {E[i] * 1e6:8.4f} uJ   apex {E[i] / float(p.m * p.g) * 1e3:7.3f} mm")
losses = {name: np.asarray(v)[:n] for name, v in d.loss_per_bounce.items()}
stuck = np.asarray(d.stuck)
for i in range(n):
    left = E[i] - sum(v[i] for v in losses.values())  # E_n minus the losses of the bounce
    if not stuck[i]:
        print(f"  bounce {i}: E_n - losses - E_n+1 = {left - E[i + 1]:+.2e} J (of {E[i]:.3e} J)")
    else:
        held = float(d.impacts.E_out[i])
        s_end = float(d.impacts.s_end[i])
        print(f"  bounce {i}: captured; E_n - losses = {left:.4e} J")
        print(f"    held at s = {s_end * 1e6:.1f} um with E_out = m g s = {held:.4e} J")
        assert abs(left - held) < 1e-8 * E[i]
assert np.all(np.abs(np.asarray(d.ledger_residual)) < 1e-8)
assert np.all(np.diff(E[: n + 1]) < 0)  # every bounce loses energy

# %% [markdown]
# ## What a camera sees
#
# `plots.plot_trajectory` draws the gap and the mechanical energy 1/2 m v^2 + m g s at the
# frames, with the apex energies marked. In flight the energy is almost constant (air drag
# takes a few nJ); it drops at each impact, where the contact, the bridge and the liquid take
# their share.

# %%
fig_trajectory = save(
    plots.plot_trajectory(traj, title=f"a drop from {H0 * 100:g} cm"), "trajectory"
)
fig_trajectory

# %% [markdown]
# ## The return map
#
# `im.return_map(p, E_n)` is one bounce of the same drop, started from an apex of energy
# E_n: fall, impact, rise to the next apex. Here over a grid of 16 apex energies up to the
# drop's first one (zero where the bead is captured). It agrees with the drop itself at the
# drop's own apexes.

# %%
grid = np.linspace(0.25e-6, 1.05 * E[0], 16)
model = np.asarray(im.return_map(p, grid))
again = np.asarray(im.return_map(p, E[:n]))
print("return map at the drop's apexes vs the drop's next apexes:")
for e, a, b in zip(E[:n], again, E[1 : n + 1]):
    print(f"  E_n = {e * 1e6:7.4f} uJ: return_map {a * 1e6:9.6f} uJ, drop {b * 1e6:9.6f} uJ")
assert np.allclose(again, E[1 : n + 1], rtol=1e-9, atol=1e-15)

# %% [markdown]
# ## The paper's linear form
#
# Fingerle and Herminghaus write the return map as E_{n+1} = eps^2 E_n - dE_cap: the dry
# contact keeps eps^2 of the energy, and the bridge takes a fixed amount dE_cap, the work
# against Willett's force from contact to rupture (`closed_forms.capillary_loss`). The model
# adds what that form leaves out: the viscous loss, which grows with the speed, the bridge's
# pull during the contact, and air drag. A straight line fitted through the model's
# bouncing points (`ReturnMap.slope_intercept`) shows how far apart the two are.

# %%
eps2 = float(p.eps) ** 2
dE_cap = float(im.closed_forms.capillary_loss(p))
bouncing = model > 0
line = im.ReturnMap(E_n=grid[bouncing], E_next=model[bouncing]).slope_intercept()
print(f"paper:  slope eps^2 = {eps2:.4f},   intercept -dE_cap = {-dE_cap * 1e6:.4f} uJ")
print(f"model:  slope       = {line[0]:.4f},   intercept         = {line[1] * 1e6:.4f} uJ")
linear = eps2 * grid - dE_cap
for e, a, b in list(zip(grid, model, linear))[::3]:
    print(f"  E_n = {e * 1e6:6.3f} uJ: model {a * 1e6:7.4f} uJ, linear form {b * 1e6:7.4f} uJ")
# the model loses more than the linear form, and by less than 10% of E_n
assert np.all(model[bouncing] < linear[bouncing])
assert np.all(linear[bouncing] - model[bouncing] < 0.1 * grid[bouncing])

# %%
fig = plots.plot_return_map(
    E[:n][E[1 : n + 1] > 0],
    E[1 : n + 1][E[1 : n + 1] > 0],
    model=(grid, model),
    title="return map: the model (line), the drop's bounces (dots)",
)
ax = fig.axes[0]
keep = linear > 0
ax.plot(grid[keep] * 1e6, linear[keep] * 1e6, "--", color="tab:red", label="eps^2 E_n - dE_cap")
ax.legend(loc="upper left")
fig_return_map = save(fig, "return_map")
fig_return_map

# %% [markdown]
# The two lines are nearly parallel: the model's slope is a little below eps^2 (the viscous
# loss grows with the impact speed, ~ sqrt(E_n)), and its capture threshold, where the
# curve meets zero, lies a little above dE_cap / eps^2.
