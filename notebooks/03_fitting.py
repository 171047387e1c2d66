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
# # 03. Fitting eps, Vt and delta to a return map
#
# The model's parameters can be read off measured bounces: a least-squares fit of the
# simulated return map to the measured one, through the differentiable simulator. This
# notebook
#
# - fits the example data set shipped in `fits/paper-like/` (**SYNTHETIC** data, made by
#   the model itself at the paper's parameters, with noise), as its `fit.toml` defines it,
# - reports the fitted values, standard errors and correlations,
# - asks whether the roughness cutoff delta is identified (its error on a log scale and
#   its chi^2 profile),
# - and goes through the whole path of an experiment: a **SYNTHETIC** camera record of a
#   drop (from `impactsim.trajectory`, with tracking noise) written as a CSV `t,s`, read by
#   `impactsim track` into a return map, and fitted.
#
# No data here are measured. With `IMPACTSIM_NOTEBOOK_OUT=folder` the figures (and the
# synthetic record's files) are written there; otherwise the files go to a temporary folder.
# The first fit in a fresh process with an empty compilation cache compiles the solver
# (a minute or two on 2 cores); with a warm cache it is loaded in seconds.

# %%
import os
import subprocess
import sys
import tempfile
import tomllib
from pathlib import Path

import matplotlib.pyplot  # noqa: F401  (in Jupyter: the inline display of Figure objects)
import numpy as np
from matplotlib.figure import Figure

import impactsim as im
from impactsim import plots

OUT = os.environ.get("IMPACTSIM_NOTEBOOK_OUT")
WORK = Path(OUT) if OUT else Path(tempfile.mkdtemp(prefix="impactsim_03_"))
WORK.mkdir(parents=True, exist_ok=True)
# the repository's root: this file's folder's parent (in Jupyter, the notebook's folder is
# the working directory)
HERE = Path(__file__).resolve().parent if "__file__" in globals() else Path.cwd()
ROOT = HERE.parent


def save(fig, name):
    """The figure, also written to $IMPACTSIM_NOTEBOOK_OUT/03_<name>.png when that is set."""
    if OUT:
        fig.savefig(os.path.join(OUT, f"03_{name}.png"), dpi=110)
    return fig


# %% [markdown]
# ## The example data set and its fit definition
#
# `fits/paper-like/` holds a return map (`E_n,E_next,sigma` in joules) and a `fit.toml`:
# which parameters are free (eps, Vt, delta), their starting values, the fixed ones (water:
# eta, gamma), and a Gaussian prior on the bridge volume, Vt = 0.25 +- 0.06, which the
# paper measured independently from images. The CSV's header says where the data came
# from: they are SYNTHETIC, the model's own return map at eps = 0.82, Vt = 0.25,
# delta = 1 um, plus 5 nJ of Gaussian noise.

# %%
folder = ROOT / "fits" / "paper-like"
with open(folder / "fit.toml", "rb") as handle:
    spec = tomllib.load(handle)
data = im.ReturnMap.read_csv(folder / spec["data"])
print(spec["title"])
print("provenance (the CSV's header):")
print("  " + data.comment.replace("\n", "\n  "))
assert "SYNTHETIC" in data.comment.upper()  # never shown as a measurement

start = im.Params(**spec["params"])
free = tuple(spec["free"])
priors = {name: tuple(value) for name, value in spec.get("priors", {}).items()}
print(f"{len(data)} points, free {free}, priors {priors}")
print("start: " + ", ".join(f"{n} = {float(getattr(start, n)):g}" for n in free))

# %% [markdown]
# ## The fit
#
# `im.fit_return_map` runs Levenberg-Marquardt on (E_next - model) / sigma, in
# unconstrained coordinates (logit eps, ln Vt, ln delta), with the Jacobian by forward-mode
# differentiation through the simulator. Its report follows lmfit's: statistics, values
# with standard errors, correlations, the profile of delta, and warnings.

# %%
fit = im.fit_return_map(data, start, free, priors=priors)
print(fit.report())

# %% [markdown]
# The same numbers as Python values: `fit.values`, `fit.stderr`, `fit.correlation` (in the
# order of `fit.names`) and `fit.params`, the fitted `Params`. The synthetic data were made
# at eps = 0.82 and Vt = 0.25: the fit should find them within its errors.

# %%
truth = {"eps": 0.82, "Vt": 0.25, "delta": 1e-6}
for name in fit.names:
    value, se = fit.values[name], fit.stderr[name]
    pull = (value - truth[name]) / se
    print(f"{name:>6} = {value:.5g} +- {se:.2g}   (truth {truth[name]:g}: {pull:+.2f} sigma)")
corr = np.asarray(fit.correlation)
print("correlations:")
print("        " + "".join(f"{n:>8}" for n in fit.names))
for name, row in zip(fit.names, corr):
    print(f"  {name:>6}" + "".join(f"{c:8.3f}" for c in row))
for name in ("eps", "Vt"):
    assert abs(fit.values[name] - truth[name]) < 3 * fit.stderr[name]

# %% [markdown]
# ## Is delta identified?
#
# delta enters only through the viscous loss, ~ ln(1 + s_c / delta), which in water is a
# few per cent of the impact energy: against 5 nJ of noise it can be traded against eps and
# Vt (the correlations above are near 1). Two ways to see it:
#
# - the standard error of ln delta (`fit.stderr_log`): an error of several units on ln delta
#   is an uncertainty by factors of e^several;
# - the chi^2 profile (`fit.profiles["delta"]`, computed because delta is free): delta held
#   at each value of a grid, the others refitted. Where chi^2 rises by 1 above its minimum
#   is the 68% likelihood-ratio interval; here it never rises that far over four decades,
#   so the interval is open on both sides.

# %%
i_delta = fit.names.index("delta")
se_ln = float(fit.stderr_log[i_delta])
print(f"ln delta = {np.log(fit.values['delta']):.3f} +- {se_ln:.3f}")
print(f"  delta known to within a factor of e^{se_ln:.2f} = {np.exp(se_ln):.3g}")
profile = fit.profiles["delta"]
print(profile.describe())
assert se_ln > 1.0  # not identified by these data, as fits/README.md says

rise = np.asarray(profile.chi2) - profile.chi2_min
fig = Figure(figsize=(6, 4))
ax = fig.subplots()
ax.semilogx(np.asarray(profile.values), rise, "o-")
ax.axhline(1.0, color="tab:red", ls="--", label="chi^2_min + 1 (68% interval)")
ax.axvline(truth["delta"], color="grey", ls=":", label="delta of the SYNTHETIC data")
ax.set_xlabel("delta [m] (held)")
ax.set_ylabel("chi^2 - chi^2_min (others refitted)")
ax.set_title("profile of delta, paper-like SYNTHETIC data (water)", fontsize=10)
ax.set_ylim(-0.05, max(1.4, 1.1 * float(np.max(rise))))
ax.legend(loc="upper center", fontsize=8)
fig.tight_layout()
fig_profile = save(fig, "delta_profile")
fig_profile

# %% [markdown]
# The figure of the fit: data with error bars, the fitted return map on a fine grid
# (`im.return_map` at `fit.params`) and the residuals in units of sigma.

# %%
E_n = np.asarray(data.E_n)
grid = np.linspace(0.8 * E_n.min(), 1.05 * E_n.max(), 32)
curves = {"data": (grid, np.asarray(im.return_map(fit.params, grid)))}
fig_fit = save(plots.plot_fit(fit, curves, title=spec["title"]), "fit_paper_like")
fig_fit

# %% [markdown]
# ## From a camera record to a fit
#
# In the experiment the return map comes from a tracked video: the bead's gap s(t) at each
# frame. Here the record is SYNTHETIC: `im.trajectory` samples a simulated drop from 6 cm
# (the paper's parameters) at the paper's 491.3 frames/s, and we add 5 um of Gaussian
# tracking noise. Written as a CSV with the header `t,s` (seconds, metres), it is what
# `impactsim track` reads.

# %%
true_params = im.Params()
cam = im.trajectory(true_params, 0.06, 12, fps=491.3)
rng = np.random.default_rng(2026)
t = np.asarray(cam.t)
s = np.asarray(cam.s) + rng.normal(0.0, 5e-6, t.size)
record = WORK / "synthetic_record.csv"
with open(record, "w") as handle:
    handle.write("# SYNTHETIC record: impactsim.trajectory(Params(), 0.06, 12, fps=491.3)\n")
    handle.write("# plus Gaussian tracking noise of 5 um (numpy seed 2026); not a measurement\n")
    handle.write("t,s\n")
    for ti, si in zip(t, s):
        handle.write(f"{float(ti)!r},{float(si)!r}\n")
true_E = np.asarray(cam.drop.E)
true_E = true_E[true_E > 0]
impacts = int(cam.drop.num_impacts)
print(f"{t.size} frames, {impacts} impacts, {true_E.size} apexes -> {record.name}")

# %% [markdown]
# `impactsim track RECORD.csv --out return_map.csv` cuts the record into free flights
# (the frames above the bridge's rupture gap s_c plus a noise margin), fits each with the
# drag-aware ballistic model about its apex, and writes the return map of consecutive apex
# energies with their standard errors. We run the command line in a new process (the
# package has no `python -m impactsim`; its command line is the module `impactsim.cli`, or
# the `impactsim` console script).

# %%
tracked = WORK / "synthetic_return_map.csv"
command = [sys.executable, "-m", "impactsim.cli", "track", str(record), "--out", str(tracked)]
run = subprocess.run(command, capture_output=True, text=True, timeout=300)
print(run.stdout)
assert run.returncode == 0, run.stderr[-2000:]
rm = im.ReturnMap.read_csv(tracked)
print(rm)

# %% [markdown]
# The same in Python: `im.apex_energies(t, s, params)` (or `im.fit_flights` for each
# flight's frames, apex time and residuals). The tracked energies should match the
# simulation's true apex energies within their standard errors.

# %%
E, sigma = im.apex_energies(t, s, true_params)
assert np.allclose(np.r_[np.asarray(rm.E_n), np.asarray(rm.E_next)[-1]], E, rtol=1e-12)
pulls = (E - true_E[: E.size]) / sigma
for k, (e, sig, pull) in enumerate(zip(E, sigma, pulls)):
    truth_k = true_E[k] * 1e6
    print(f"  E_{k} = {e * 1e6:9.5f} +- {sig * 1e6:.5f} uJ, true {truth_k:9.5f}: {pull:+.2f} sigma")
assert np.all(np.abs(pulls) < 4)

# %% [markdown]
# Fitting the tracked return map with the same definition as above (eps, Vt and delta
# free, the imaged Vt as a prior) recovers the parameters of the simulated drop. Note the
# errors: each apex energy comes from a parabola through dozens of frames, so 5 um of
# tracking noise leaves it uncertain by only ~0.1 nJ, fifty times less than the 5 nJ the
# paper-like set assumes. With such errors even delta is identified (its profile closes),
# from five bounces. That holds only as long as the model is exact, as it is for
# synthetic data: in a measurement the model's own shortcomings (a quasi-static bridge,
# lubrication out to s_c) would set the floor long before the camera does.

# %%
fit_track = im.fit_return_map(rm, start, free, priors=priors)
for name in fit_track.names:
    value, se = fit_track.values[name], fit_track.stderr[name]
    print(f"{name:>6} = {value:.5g} +- {se:.2g}   (truth {truth[name]:g})")
print(fit_track.profiles["delta"].describe())
for name in fit_track.names:
    assert abs(fit_track.values[name] - truth[name]) < 3 * fit_track.stderr[name]

E_n = np.asarray(rm.E_n)
grid = np.linspace(0.8 * E_n.min(), 1.05 * E_n.max(), 32)
curves = {"data": (grid, np.asarray(im.return_map(fit_track.params, grid)))}
title = "SYNTHETIC camera record (5 um noise), read by impactsim track"
fig_track = save(plots.plot_fit(fit_track, curves, title=title), "fit_tracked")
fig_track
