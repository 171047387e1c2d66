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
# # 07. The viscous regime: wet restitution against the Stokes number
#
# Through a liquid film the impact is decided by the Stokes number
# St = m v / (6 pi eta R^2) (Gondret et al. 2002 write it rho v D / (9 eta)): the grain's
# momentum over the viscous force's scale. Experiments find no rebound below St of about
# 10 and the dry restitution above about 500 (Joseph et al. 2001), and fit
# eps_wet = e_dry (1 - St_c / St). This notebook
#
# - shows that this form is the model's exact law under lubrication alone, with
#   St_c = ln(1 + h_film / delta) + ln(1 + s_c / delta) / eps,
# - sweeps St from 0.1 to 10^4 through a film with gravity and the bridge's pull on
#   (one batch: the overdamped creep and the nearly dry impact alike),
# - fits St_c with its uncertainty, and follows it over the film thickness.
#
# With `IMPACTSIM_NOTEBOOK_OUT=folder` the figures are also saved there as PNG.

# %%
import os

import jax
import matplotlib.pyplot  # noqa: F401  (in Jupyter: the inline display of Figure objects)
import numpy as np
from matplotlib.figure import Figure

import impactsim as im
from impactsim import closed_forms as cf

OUT = os.environ.get("IMPACTSIM_NOTEBOOK_OUT")


def save(fig, name):
    """The figure, also written to $IMPACTSIM_NOTEBOOK_OUT/07_<name>.png when that is set."""
    if OUT:
        os.makedirs(OUT, exist_ok=True)
        fig.savefig(os.path.join(OUT, f"07_{name}.png"), dpi=110)
    return fig


# %% [markdown]
# ## One batch over the Stokes number
#
# The 1 mm glass bead hits at 0.5 m/s through a 50 um film with a small bridge (Vt = 0.05);
# the viscosity sets St from 0.1 (eta ~ 0.9 Pa s: the grain creeps through the film) to
# 10^4 (about water). `Params` fields may be arrays: one `jax.vmap` runs them all.

# %%
V_IN = 0.5
St = np.logspace(-1, 4, 48)


def eps_wet_over_St(base):
    """eps_wet = v_out / v_in at each St (eta = m v / (6 pi R^2 St)), one batch."""
    p = base.replace(eta=float(base.m) * V_IN / (6 * np.pi * float(base.R) ** 2 * St))
    out = jax.jit(jax.vmap(im.impact, in_axes=(p.vmap_axes(), None)))(p, V_IN)
    assert np.all(np.abs(np.asarray(out.ledger_residual)) < 1e-8)  # every ledger closes
    return np.asarray(out.v_out) / V_IN


lubrication = im.Params(h_film=50e-6, Vt=0.05, g=0.0, gamma=0.0, eta_air=0.0)
wet = im.Params(h_film=50e-6, Vt=0.05)
eps_lub, eps_wet = eps_wet_over_St(lubrication), eps_wet_over_St(wet)

# %% [markdown]
# ## Lubrication alone: the literature's form, exactly
#
# With no gravity, air or capillary force the approach through the film loses
# v0 ln(1 + h_film / delta) of speed (v0 = 6 pi eta R^2 / m = v / St), the contact keeps eps
# of what is left, and the withdrawal to rupture loses v0 ln(1 + s_c / delta). So
# v_out = eps (v_in - v0 L_film) - v0 L_bridge, i.e. eps_wet = eps (1 - St_c / St) with
# St_c = L_film + L_bridge / eps (`closed_forms.critical_stokes`).

# %%
St_c = float(cf.critical_stokes(lubrication))
exact = np.maximum(float(lubrication.eps) * (1 - St_c / St), 0.0)
print(f"St_c = ln(1 + h/delta) + ln(1 + s_c/delta)/eps = {St_c:.4f}")
print(f"largest difference from the model: {np.max(np.abs(eps_lub - exact)):.1e}")
assert np.max(np.abs(eps_lub - exact)) < 1e-9

# %% [markdown]
# ## With gravity and the bridge's pull: the fit
#
# `im.fit_wet_restitution` fits e_dry and St_c (linear least squares in 1 / St over the
# rebounds). The model's points carry no noise: the reported errors measure how far the
# curve departs from the form, which it does near the threshold, where the weight and the
# capillary pull (neither scales with St) matter most.

# %%
fit = im.fit_wet_restitution(St, eps_wet)
print(fit)
print(f"lubrication's estimate: St_c = {float(cf.critical_stokes(wet)):.2f}")
assert float(cf.critical_stokes(wet)) < fit.St_c < 30

fig = Figure(figsize=(7, 4.2), layout="constrained")
ax = fig.add_subplot()
ax.semilogx(St, eps_lub, "o", ms=4, mfc="none", label="model, lubrication only")
ax.semilogx(St, exact, "-", lw=1, label=f"eps (1 - St_c/St), St_c = {St_c:.1f} (exact)")
ax.semilogx(St, eps_wet, "s", ms=4, label="model, with gravity, bridge and air")
fitted = f"fit: St_c = {fit.St_c:.1f} +- {fit.stderr['St_c']:.1f}"
ax.semilogx(St, fit(St), "--", lw=1, label=fitted)
ax.axvspan(St[0], 10, color="0.9", zorder=-1, label="no rebound in experiments (St < ~10)")
ax.set(xlabel="Stokes number St = m v / (6 pi eta R^2)", ylabel="wet restitution v_out / v_in")
ax.set_title("1 mm glass at 0.5 m/s through a 50 um film", fontsize=10)
ax.legend(fontsize=8, loc="upper left")
save(fig, "eps_wet_vs_St")

# %% [markdown]
# ## St_c against the film thickness
#
# Lubrication predicts St_c to grow as ln(1 + h_film / delta). Five films, one batch each,
# fitted as above.

# %%
films = np.array([2e-6, 10e-6, 50e-6, 200e-6, 1e-3])
fits = [im.fit_wet_restitution(St, eps_wet_over_St(wet.replace(h_film=h))) for h in films]
predicted = [float(cf.critical_stokes(wet.replace(h_film=h))) for h in films]
for h, f, q in zip(films, fits, predicted):
    print(f"h_film = {h * 1e6:7.1f} um: St_c = {f.St_c:6.2f} +- {f.stderr['St_c']:.2f} "
          f"(lubrication alone {q:6.2f}), e_dry = {f.e_dry:.3f}")  # fmt: skip
assert np.all(np.diff([f.St_c for f in fits]) > 0)

fig = Figure(figsize=(6, 4), layout="constrained")
ax = fig.add_subplot()
x = np.log1p(films / float(wet.delta))
ax.errorbar(x, [f.St_c for f in fits], [f.stderr["St_c"] for f in fits], fmt="o", label="fitted")
ax.plot(x, predicted, "-", label="lubrication alone (closed form)")
ax.set(xlabel="ln(1 + h_film / delta)", ylabel="critical Stokes number St_c")
ax.legend(fontsize=8)
save(fig, "St_c_vs_film")
