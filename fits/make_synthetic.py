"""Make the SYNTHETIC return maps under fits/ (run from the repository root).

    python fits/make_synthetic.py

Each data set is the model's own return map at known parameters plus Gaussian noise of a
stated sigma, with a fixed seed, so the files can be remade bit for bit and a fit's
recovered values can be checked against the truth written in each file's header.
"""

from __future__ import annotations

import os

import numpy as np

import impactsim as im

HERE = os.path.dirname(os.path.abspath(__file__))
SIGMA = 5e-9  # J: 5 nJ per apex energy, about 1/40 of the capillary loss
SETS = {
    # the paper's experiment: 1 mm glass bead, water, Vt = 0.25 (imaged), eps = 0.82;
    # apex energies 0.5-2.4 uJ (drops from 0.5 to 2.3 cm)
    "paper-like": dict(params=im.Params(), E=(0.5e-6, 2.4e-6), seed=2026),
    # the same bead in a 10 mPa s silicone oil (gamma = 0.021 N/m): the viscous loss is
    # large enough to pin delta; 0.6-4 uJ (0.6-3.9 cm)
    "silicone-oil": dict(params=im.Params(eta=0.01, gamma=0.021), E=(0.6e-6, 4e-6), seed=2027),
}


def make(name: str, params: im.Params, E: tuple[float, float], seed: int, n: int = 15):
    E_n = np.linspace(*E, n)
    E_next = np.asarray(im.return_map(params, E_n))
    if np.any(E_next <= 0):
        raise RuntimeError(f"{name}: the model captures a bounce; pick higher energies")
    rng = np.random.default_rng(seed)
    noisy = E_next + SIGMA * rng.standard_normal(n)
    truth = ", ".join(
        f"{k} = {float(getattr(params, k)):g}" for k in ("eps", "Vt", "delta", "eta", "gamma")
    )
    comment = (
        f"SYNTHETIC data, not a measurement: impactsim.return_map at {truth}\n"
        f"(other fields at the Params defaults), plus Gaussian noise sigma = {SIGMA:g} J, "
        f"numpy seed {seed}.\nMade by fits/make_synthetic.py."
    )
    data = im.ReturnMap(E_n, noisy, np.full(n, SIGMA), comment=comment)
    data.write_csv(os.path.join(HERE, name, "return_map.csv"))
    print(f"wrote fits/{name}/return_map.csv ({n} points)")


if __name__ == "__main__":
    for name, spec in SETS.items():
        make(name, **spec)
