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
# # 01. One wet impact
#
# A 1 mm glass bead hits a wetted glass plate at 0.6 m/s, with the package's default
# parameters (the experiment of Fingerle and Herminghaus: dry restitution eps = 0.82,
# bridge volume V / R^3 = 0.25, water). This notebook shows
#
# - the phases of the impact and how long each lasts,
# - the forces the bead feels on the way (contact and capillary bridge, against the gap),
# - the energy ledger: where each joule of the impact went, and that it adds up,
# - a dry impact, where the model's restitution v_out / v_in is the eps it was given.
#
# It runs as a plain script (`python notebooks/01_single_impact.py`) and opens as a
# notebook with jupytext. With `IMPACTSIM_NOTEBOOK_OUT=folder` it also saves its figures
# there as PNG.

# %%
import os

import matplotlib.pyplot  # noqa: F401  (in Jupyter: the inline display of Figure objects)
import numpy as np
from matplotlib.figure import Figure

import impactsim as im
from impactsim import forces
from impactsim.report import channel_table

OUT = os.environ.get("IMPACTSIM_NOTEBOOK_OUT")


def save(fig, name):
    """The figure, also written to $IMPACTSIM_NOTEBOOK_OUT/01_<name>.png when that is set."""
    if OUT:
        os.makedirs(OUT, exist_ok=True)
        fig.savefig(os.path.join(OUT, f"01_{name}.png"), dpi=110)
    return fig


# %% [markdown]
# ## The impact
#
# `im.Params()` holds the defaults, in SI units. `im.impact` integrates one impact from
# the moment liquid is first felt, moving down at `v_in`, to the rupture of the capillary
# bridge (or to capture). The first call in a fresh process loads (or, the very first time,
# compiles) the program; later calls with other parameter values reuse it.

# %%
p = im.Params()
v_in = 0.6  # m/s
r = im.impact(p, v_in)
print(channel_table(r, f"One impact at {v_in} m/s, default parameters"))

# %% [markdown]
# ## The phases and their times
#
# An impact runs through up to three phases:
#
# 1. **approach**: the bead sinks through a liquid film of thickness `h_film` before it
#    touches the plate. The defaults have no film (`h_film = 0`, as in the paper), so this
#    phase is empty and the impact starts at the touch, s = 0.
# 2. **contact**: Hertz elasticity with a dashpot (which sets eps) and the bridge's pull
#    F0. The contact ends when the (clamped, never pulling) contact force has fallen to
#    zero; the bead then coasts out of the remaining overlap. `t_contact` covers both.
# 3. **withdrawal**: the bead climbs out against the bridge (Willett's force) and
#    lubrication, until the bridge ruptures at the gap s_c.
#
# `t_end` is the whole impact, so without a film the withdrawal lasts `t_end - t_contact`.
# For scale: an elastic Hertz contact (no dashpot, no bridge) at the same speed lasts
# 2.94 xi_max / v, where xi_max = (5 m v^2 / 4 k)^(2/5) is its largest overlap; and the
# withdrawal crosses s_c at a mean speed between `v_out` and the speed the contact
# returns, about eps v_in.

# %%
m, k, s_c = float(p.ms), float(p.k), float(p.s_c)
t_contact, t_end = float(r.t_contact), float(r.t_end)
t_withdrawal = t_end - t_contact
xi_max = (1.25 * m * v_in**2 / k) ** 0.4
t_hertz = 2.9432 * xi_max / v_in

print(f"approach:   {0.0:10.3f} us   (no film: h_film = {float(p.h_film)} m)")
print(f"contact:    {t_contact * 1e6:10.3f} us   (elastic Hertz contact: {t_hertz * 1e6:.3f} us)")
print(f"withdrawal: {t_withdrawal * 1e6:10.3f} us   to rupture at s_c = {s_c * 1e3:.3f} mm")
print(f"whole impact t_end = {t_end * 1e3:.4f} ms, {int(r.num_steps)} solver steps")
print(
    f"mean withdrawal speed s_c / t = {s_c / t_withdrawal:.3f} m/s, "
    f"v_out = {float(r.v_out):.3f} m/s"
)
assert 1.0 < t_contact / t_hertz < 1.1  # the dashpot and the bridge lengthen the contact
assert float(r.v_out) < s_c / t_withdrawal < float(p.eps) * v_in  # slowing on the way out

# %% [markdown]
# The contact lasts microseconds, the withdrawal about a millisecond: almost all of the
# impact's time is spent in the bridge.
#
# ## The forces along the way
#
# `impactsim.forces` holds one pure function per force law (positive: pushing the bead
# away from the plate; `s` is the gap, negative in overlap). Below, the elastic Hertz
# force `k xi^(3/2)` over the overlaps this impact reaches (up to the elastic contact's
# xi_max from above), and, above the plate, Willett's
# bridge force up to its rupture at s_c, with the lubrication force at the speed
# `v_out` for comparison. The contact pushes with newtons, the bridge pulls with about a
# millinewton (F0 = 2 pi Rb gamma cos theta), about nine times the bead's weight; at
# s_c the bridge snaps and its force drops to zero: the work done against it is lost.

# %%
xi = np.linspace(0.0, xi_max, 200)
gap = np.linspace(0.0, s_c, 300)
hertz = np.asarray(forces.hertz_force(xi, p.k))
bridge = np.asarray(forces.capillary_force(gap, p.F0, p.Rb, p.Vw))
lubrication = np.asarray(forces.lubrication_force(gap, r.v_out, p.eta, p.Rs, p.delta))
weight = float(p.m * p.g)

fig = Figure(figsize=(10, 4))
ax_c, ax_b = fig.subplots(1, 2)
ax_c.plot(-xi * 1e6, hertz, color="tab:blue", label="Hertz contact force k xi^(3/2)")
ax_c.set_xlabel("gap s [um] (negative: overlap)")
ax_c.set_ylabel("force [N]")
ax_c.set_title(f"contact, overlap up to ~{xi_max * 1e6:.2f} um")
ax_c.legend(loc="upper right", fontsize=8)
ax_b.plot(gap * 1e3, bridge * 1e3, color="tab:orange", label="capillary bridge (Willett)")
ax_b.plot(
    gap * 1e3,
    lubrication * 1e3,
    color="tab:green",
    label=f"lubrication at v = v_out = {float(r.v_out):.2f} m/s",
)
ax_b.axhline(-weight * 1e3, color="grey", ls=":", label="weight -m g")
ax_b.axvline(s_c * 1e3, color="black", lw=0.8, ls="--", label="rupture gap s_c")
ax_b.set_ylim(-1.2 * float(p.F0) * 1e3, 0.1 * float(p.F0) * 1e3)
ax_b.set_xlabel("gap s [mm]")
ax_b.set_ylabel("force [mN]")
ax_b.set_title("withdrawal: the liquid pulls the bead back")
ax_b.legend(loc="lower right", fontsize=8)
fig.tight_layout()
fig_forces = save(fig, "forces")
fig_forces

# %% [markdown]
# The lubrication force -6 pi eta R^2 v / (s + delta) diverges towards contact, cut off
# at the roughness scale delta = 1 um. It is largest in the first micrometres, but its
# work, ~ ln(1 + s_c / delta), collects alike from every decade of the gap: that is why the
# viscous loss depends on delta only logarithmically. The bridge pulls over the whole
# 0.65 mm.
#
# ## The energy ledger
#
# Every joule is booked to a channel: the contact's dashpot (`dry`, including the elastic
# energy still stored when the clamp lets go), the bridge (`cap`, capillary hysteresis: the
# work against the bridge, lost when it ruptures), the liquid's viscosity (`visc`) and the
# air (`air`). E_in is the mechanical energy where the impact starts and E_out where the
# bridge ruptures (kinetic plus potential, the potential taken as zero at contact). What
# went in and did not come out must be the sum of the losses.

# %%
losses = r.losses()
E_in, E_out = float(r.E_in), float(r.E_out)
for name, value in losses.items():
    print(f"loss_{name:<5} {float(value) * 1e6:11.6f} uJ  {float(value) / E_in:8.3%} of E_in")
total = sum(float(v) for v in losses.values())
print(f"E_in - E_out = {(E_in - E_out) * 1e6:.9f} uJ")
print(f"sum of losses = {total * 1e6:.9f} uJ")
print(f"relative residual = {float(r.ledger_residual):.2e}")
assert abs(E_in - E_out - total) < 1e-8 * E_in  # the ledger closes

# %% [markdown]
# The capillary loss is the integral of Willett's force from contact to rupture: a
# quasi-static bridge does the same work whatever the speed, so the simulated loss should
# equal the closed form of `impactsim.closed_forms`.

# %%
cap_exact = float(im.closed_forms.capillary_loss(p))
print(f"capillary loss: simulated {float(r.loss_cap) * 1e6:.6f} uJ")
print(f"               closed form {cap_exact * 1e6:.6f} uJ")
assert abs(float(r.loss_cap) - cap_exact) < 1e-6 * cap_exact

fig = Figure(figsize=(7, 3))
ax = fig.subplots()
ax.barh([1], [E_in * 1e6], color="tab:grey", height=0.6)
parts = [("E_out", E_out), *((f"loss_{n}", float(v)) for n, v in losses.items())]
colours = ["tab:purple", "tab:blue", "tab:orange", "tab:green", "black"]
left = 0.0
for (label, value), colour in zip(parts, colours):
    ax.barh([0], [value * 1e6], left=left * 1e6, color=colour, height=0.6, label=label)
    left += value
ax.set_yticks([0, 1], ["E_out + losses", "E_in"])
ax.set_ylim(-0.5, 2.2)
ax.set_xlabel("energy [uJ]")
ax.legend(loc="upper center", ncol=5, fontsize=8)
ax.set_title(f"where the energy of a {v_in} m/s impact goes")
fig.tight_layout()
fig_ledger = save(fig, "ledger")
fig_ledger

# %% [markdown]
# ## A dry impact: v_out / v_in = eps
#
# Without a bridge (`Vt = 0`) only the contact's dashpot dissipates, and its damping
# constant is chosen so that a contact returns the bead at eps times its speed. With gravity
# on, the bead also loses a little speed to its weight during the ~8 us of contact (about
# 1e-5 of v_out here); with gravity and air off, v_out / v_in is eps to the solver's
# accuracy, and the dashpot takes exactly (1 - eps^2) of the energy.

# %%
dry = im.impact(p.replace(Vt=0.0), v_in)
pure = im.impact(p.replace(Vt=0.0, g=0.0, eta_air=0.0), v_in)
eps = float(p.eps)
print(f"eps = {eps}")
print(f"dry, with gravity and air: v_out / v_in = {float(dry.eps_eff):.8f}")
print(f"dry, no gravity, no air:   v_out / v_in = {float(pure.eps_eff):.12f}")
dashpot, expected = float(pure.loss_dry), (1 - eps**2) * float(pure.E_in)
print(f"dashpot loss {dashpot * 1e6:.6f} uJ = (1 - eps^2) E_in = {expected * 1e6:.6f} uJ")
assert abs(float(dry.eps_eff) - eps) < 1e-4
assert abs(float(pure.eps_eff) - eps) < 1e-8
assert abs(dashpot - expected) < 1e-8 * expected
assert float(dry.loss_cap) == 0.0 and float(dry.loss_visc) == 0.0
