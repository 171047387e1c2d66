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
# # 05. Sweeps: regime maps over bridge volume and impact speed
#
# `im.sweep` runs impacts over the Cartesian product of 1-D grids (any `Params` fields and
# the impact speed `v_in`) and returns an `xarray.Dataset`, one dimension per swept name.
# This notebook sweeps the bridge volume Vt = V / R^3 against the impact speed on a small
# grid (16 x 20 impacts, one compiled block) and shows
#
# - the effective restitution eps_eff = v_out / v_in and where the bead is captured,
# - which loss channel dominates where,
# - the capture boundary and eps_eff against the paper's simple estimate.
#
# Big grids go the same way, block by block, to a resumable Zarr store and onto a Dask
# cluster (see the README); here everything stays in memory. With
# `IMPACTSIM_NOTEBOOK_OUT=folder` the figures are also saved there as PNG.

# %%
import os

import matplotlib.pyplot  # noqa: F401  (in Jupyter: the inline display of Figure objects)
import numpy as np
from matplotlib.figure import Figure

import impactsim as im
from impactsim import plots

OUT = os.environ.get("IMPACTSIM_NOTEBOOK_OUT")


def save(fig, name):
    """The figure, also written to $IMPACTSIM_NOTEBOOK_OUT/05_<name>.png when that is set."""
    if OUT:
        os.makedirs(OUT, exist_ok=True)
        fig.savefig(os.path.join(OUT, f"05_{name}.png"), dpi=110)
    return fig


# %% [markdown]
# ## The sweep
#
# Vt from 0.001 to 0.5 (log-spaced) and v_in from 0.05 to 1.5 m/s; every other parameter
# at its default. The outputs are the `ImpactResult` fields plus `eps_eff` and `dominant`,
# the index of the channel with the largest loss (its `flag_meanings` attribute names them:
# dry, cap, visc, air), and a `result` code per point (0: the impact succeeded).

# %%
p = im.Params()
Vt = np.geomspace(1e-3, 0.5, 16)
v_in = np.linspace(0.05, 1.5, 20)
ds = im.sweep(p, {"Vt": Vt, "v_in": v_in})
print(ds)
assert int(ds.result.max()) == 0  # every impact of the grid succeeded

# %% [markdown]
# ## Regime maps
#
# `plots.plot_sweep` draws eps_eff and the dominant channel over the two swept dimensions,
# with the capture boundary in red. Slow impacts into big bridges are captured (eps_eff =
# 0); fast ones rebound with nearly the dry eps = 0.82, their loss dominated by the contact.
# In water the viscous channel dominates nowhere on this grid; try `p.replace(eta=0.01)`
# (a silicone oil) to see it take over at low speed.

# %%
fig_maps = save(plots.plot_sweep(ds, x="v_in", y="Vt"), "regime_maps")
fig_maps

# %%
names = ds.dominant.attrs["flag_meanings"].split()
print(f"captured: {float(ds.stuck.mean()):.0%} of the grid")
for i, name in enumerate(names):
    print(f"  largest loss {name:<5}: {float((ds.dominant == i).mean()):6.1%} of the grid")
fast = ds.sel(v_in=v_in[-1])
low, high = float(fast.eps_eff.min()), float(fast.eps_eff.max())
print(f"at v_in = {v_in[-1]} m/s: eps_eff from {low:.4f} to {high:.4f}")
assert bool(ds.stuck.isel(Vt=-1, v_in=0)) and not bool(ds.stuck.isel(Vt=0, v_in=-1))
assert float(fast.eps_eff.max()) < float(p.eps)  # the liquid always takes something

# %% [markdown]
# ## The paper's estimate
#
# Neglect the viscous loss and the bridge's pull during contact: the contact keeps eps^2 of
# the kinetic energy and the bridge takes dE_cap(Vt) on the way out. Then
#
#   1/2 m v_out^2 = eps^2 1/2 m v_in^2 - dE_cap,   eps_eff = sqrt(eps^2 - 2 dE_cap / (m v_in^2)),
#
# and the bead is captured below v_c = sqrt(2 dE_cap / (m eps^2)). `closed_forms` gives
# dE_cap for an array of bridge volumes (`Params` fields may be arrays). The estimate
# should lie on the bouncing side of the simulated boundary and above the simulated eps_eff:
# the viscous loss, which it leaves out, only adds.

# %%
m, eps = float(p.m), float(p.eps)
dE_cap = np.asarray(im.closed_forms.capillary_loss(p.replace(Vt=Vt)))
v_c = np.sqrt(2 * dE_cap / (m * eps**2))
for ax in fig_maps.axes[:2]:
    ax.plot(v_c, Vt, "w--", lw=1.5, label="paper's estimate v_c")
fig_maps.axes[0].legend(loc="lower right", fontsize=8)
fig_maps = save(fig_maps, "regime_maps")

# the simulated capture speed at each Vt lies above the estimate: the first bouncing speed
stuck = np.asarray(ds.stuck.transpose("Vt", "v_in"))
first_free = np.array([v_in[np.argmin(row)] if not row.all() else np.inf for row in stuck])
for V, vc, vf in list(zip(Vt, v_c, first_free))[::3]:
    print(
        f"  Vt = {V:7.4f}: estimate v_c = {vc:.3f} m/s, first rebound on the grid at {vf:.3f} m/s"
    )
assert np.all(first_free >= v_c)
fig_maps

# %%
fig = Figure(figsize=(6, 4.2))
ax = fig.subplots()
for k, V in enumerate((0.01, 0.1, 0.5)):
    line = ds.eps_eff.sel(Vt=V, method="nearest")
    Vk = float(line.Vt)
    dE = float(im.closed_forms.capillary_loss(p.replace(Vt=Vk)))
    v_fine = np.linspace(v_in[0], v_in[-1], 200)
    estimate = np.sqrt(np.clip(eps**2 - 2 * dE / (m * v_fine**2), 0.0, None))
    ax.plot(v_in, line, "o", color=f"C{k}", ms=4, label=f"sweep, Vt = {Vk:.3g}")
    label = "estimate sqrt(eps^2 - 2 dE_cap / (m v^2))" if k == 0 else None
    ax.plot(v_fine, estimate, "-", color=f"C{k}", lw=1, label=label)
    bouncing = np.asarray(line) > 0
    assert np.all(np.asarray(line)[bouncing] <= np.interp(v_in, v_fine, estimate)[bouncing])
ax.axhline(eps, color="grey", ls=":", label="dry eps")
ax.set_xlabel("v_in [m/s]")
ax.set_ylabel("eps_eff = v_out / v_in")
ax.set_ylim(0, 0.9)
ax.legend(fontsize=7, loc="lower right")
ax.set_title("effective restitution: simulated and the capillary-only estimate", fontsize=10)
fig.tight_layout()
fig_eps = save(fig, "eps_eff_vs_estimate")
fig_eps

# %% [markdown]
# The simulated eps_eff stays below the estimate by the viscous loss, which is largest for
# the big bridges at low speed, and approaches the dry eps only slowly: even at 1.5 m/s a
# bridge of Vt = 0.5 costs a few per cent of the rebound speed.
