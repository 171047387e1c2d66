"""`impactsim reproduce`: the paper's numbers beside the model's, and its figures, checked
against the model and against hand calculations made here (so a figure that shows the
wrong numbers fails). The figures run once per module (`reproduced`)."""

import math
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import quad

import impactsim as im
from impactsim import paper, paper_figures

P = im.Params()
REPOSITORY = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def table():
    return {row.quantity: row for row in paper.paper_table(P)}


@pytest.fixture(scope="module")
def reproduced(tmp_path_factory):
    out = tmp_path_factory.mktemp("reproduced")
    return out, paper_figures.reproduce(out, P)


def _row(table, start):
    (row,) = [row for name, row in table.items() if name.startswith(start)]
    return row


def test_the_capillary_loss_row_is_the_models_ledger_and_the_exact_integral(table):
    row = _row(table, "dE_cap for Vt = 0.25")
    # Willett's force integrated here by quadrature, sphere on a plate: Rb = 2R, Vw = Vt / 8
    Rb, Vw = 2 * 1e-3, 0.25 / 8
    F0 = 2 * math.pi * Rb * 0.072
    s_c = Rb * (Vw ** (1 / 3) + 0.1 * Vw ** (2 / 3))
    exact, _ = quad(lambda s: F0 / (1 + 1.05 * s / Rb / Vw**0.5 + 2.5 * (s / Rb) ** 2 / Vw), 0, s_c)
    assert exact * 1e6 == pytest.approx(0.2035, abs=5e-5)
    assert row.model == pytest.approx(exact * 1e6, rel=1e-6)  # the ledger of an impact
    assert row.formula == pytest.approx(0.2760, abs=5e-5)  # the printed arctan form
    assert row.agrees and "0.179-0.225" in row.reason


def test_tau_and_the_energy_of_the_bridge_time(table):
    h = 1e-3 * math.sqrt(0.25 / (2 * math.pi))
    tau = math.sqrt(1000.0 * h**3 / 0.072)
    assert _row(table, "capillary-wave time").formula == pytest.approx(tau, rel=1e-12)
    assert f"{tau:.3g}" == "0.000332"
    E_tau = _row(table, "E_tau")
    hand = 8 * math.pi * 1e-6 * 0.072 * 2500 / (3 * (h / 1e-3) * 1000.0)
    assert E_tau.formula == pytest.approx(hand * 1e9, rel=1e-12)
    assert E_tau.formula == pytest.approx(7560, abs=5)
    assert not E_tau.agrees and "ten times" in E_tau.reason  # against the printed ~780 nJ


def test_the_straight_line_underestimates_eps(table):
    row = _row(table, "eps, sqrt of")
    assert row.formula == 0.82 and not row.agrees
    assert 0.79 < row.model < 0.82  # the viscous loss, growing with E, steepens nothing
    # the same line from return_map directly
    E = np.linspace(1e-6, 2e-6, 11)
    slope, _ = np.polyfit(E, np.asarray(im.return_map(P.replace(eta_air=0.0), E)), 1)
    assert row.model == pytest.approx(math.sqrt(slope), rel=1e-12)


def test_the_other_rows(table):
    visc = _row(table, "viscous loss")
    hit = im.impact(P, 0.6)
    assert visc.model == pytest.approx(float(hit.loss_visc) * 1e9, rel=1e-12)
    assert visc.formula == pytest.approx(2.95, abs=0.01) and visc.model > 50
    speed = _row(table, "impact speed")
    assert speed.formula == pytest.approx(math.sqrt(2 * 9.81 * 0.02), rel=1e-12)
    assert speed.model < speed.formula and speed.model == pytest.approx(speed.formula, rel=2e-3)
    air = _row(table, "air loss")  # a fall of 2 cm: half the flight of the paper's formula
    assert air.model == pytest.approx(air.formula, rel=0.01)
    assert _row(table, "Reynolds").model == pytest.approx(83.5, abs=0.1)
    assert _row(table, "bridge height").formula == pytest.approx(0.1995, abs=1e-4)
    text = paper.format_table(list(table.values()))
    assert text.count("discrepant") == sum(not r.agrees for r in table.values())


def test_every_figure_is_written(reproduced):
    out, made = reproduced
    assert set(made) == set(paper_figures.FIGURES)
    for name in made:
        for suffix in ("png", "pdf"):
            path = out / f"{name}.{suffix}"
            assert path.stat().st_size > 5000, path
    assert (out / "fig2_bouncing.png").read_bytes()[:4] == b"\x89PNG"
    assert (out / "fig2_bouncing.pdf").read_bytes()[:4] == b"%PDF"


def test_fig1b_is_willetts_force(reproduced):
    data = reproduced[1]["fig1b_bridge_force"].data
    for Vt in (0.025, 0.1, 0.25):
        x, F = data[f"s/R[{Vt:g}]"], data[f"F/F0[{Vt:g}]"]
        Vw = Vt / 8  # Rb = 2R
        S = (x / 2) / math.sqrt(Vw)
        np.testing.assert_allclose(F, 1 / (1 + 1.05 * S + 2.5 * S**2), rtol=1e-12)
        assert x[-1] == pytest.approx(2 * (Vw ** (1 / 3) + 0.1 * Vw ** (2 / 3)), rel=1e-12)


def test_fig2_shows_the_drop(reproduced):
    data = reproduced[1]["fig2_bouncing"].data
    t = data["t"]
    np.testing.assert_allclose(np.diff(t), 1 / 491.3, rtol=1e-9)
    result = im.drop(P, 0.02, 12)
    kept = np.asarray(result.E) > 0
    np.testing.assert_allclose(data["E_apex"], np.asarray(result.E)[kept], rtol=1e-12)
    # between impacts the energy at the frames is the apex energy, less a little air
    for E_apex, t_apex in zip(data["E_apex"], data["t_apex"]):
        near = np.abs(t - t_apex) < 0.01
        assert near.any()
        np.testing.assert_allclose(data["E"][near], E_apex, rtol=2e-3)
    # the close-up spans the first impact: down to the plate, up past rupture
    s = data["s_close"]
    assert s.min() < 0 < float(P.s_c) < s.max()


def test_fig3a_fit_and_line(reproduced):
    data = reproduced[1]["fig3a_return_map"].data
    assert abs(data["eps_fit"] - 0.82) < 3 * data["eps_stderr"]
    assert abs(data["Vt_fit"] - 0.25) < 3 * data["Vt_stderr"]
    # the line's bias is the model's, not the noise's: the same line through the noise-free
    # return map reads eps low too, and the noisy one lies within its own error of it
    high = data["E_n"] >= 1e-6
    E_high = data["E_n"][high]
    clean = np.polyfit(E_high, np.asarray(im.return_map(P, E_high)), 1)[0]
    assert math.sqrt(clean) < 0.815
    coef, cov = np.polyfit(
        E_high, data["E_next"][high], 1, w=1 / data["sigma"][high], cov="unscaled"
    )
    assert data["eps_line"] == pytest.approx(math.sqrt(coef[0]), rel=1e-12)
    assert abs(coef[0] - clean) < 3 * math.sqrt(cov[0, 0])
    # SYNTHETIC points: the model's return map plus 5 nJ of noise
    residual = data["E_next"] - np.asarray(im.return_map(P, data["E_n"]))
    assert np.all(np.abs(residual) < 5 * 5e-9) and np.std(residual) > 1e-9
    pairs = data["eps_line"] ** 2 * data["E_n"] - data["E_next"]
    np.testing.assert_allclose(data["dE_cap_pairs"], pairs, rtol=1e-12)


def test_fig3b_model_on_the_exact_curve(reproduced):
    data = reproduced[1]["fig3b_capillary_loss"].data
    exact_at = np.interp(np.log(data["Vt_model"]), np.log(data["Vt"]), data["exact"])
    np.testing.assert_allclose(data["model"], exact_at, rtol=2e-3)  # interpolation on the grid
    for Vt, model in zip(data["Vt_model"], data["model"]):
        assert model == pytest.approx(
            float(im.closed_forms.capillary_loss(P.replace(Vt=Vt))), rel=1e-6
        )
    assert np.all(data["printed"] > data["exact"])  # it drops the lower limit's arctan


def test_the_loss_channels_close_the_ledger(reproduced):
    data = reproduced[1]["loss_channels"].data
    for liquid in ("water", "oil"):
        E_in = data[f"E_in[{liquid}]"]
        lost = sum(data[f"loss_{c}[{liquid}]"] for c in ("dry", "cap", "visc", "air"))
        np.testing.assert_allclose(lost + data[f"E_out[{liquid}]"], E_in, rtol=1e-8)
        free = ~data[f"stuck[{liquid}]"]
        assert free.any() and (~free).any()  # both regimes on the figure
        # the dashpot takes 1 - eps^2 of the energy at contact, whatever the speed
        np.testing.assert_allclose(
            data[f"loss_dry[{liquid}]"][free] / E_in[free], 1 - 0.82**2, atol=0.01
        )
    assert np.all(data["loss_visc[oil]"] > 5 * data["loss_visc[water]"])


def test_the_installed_command_prints_the_table_and_writes_the_figures(tmp_path, reproduced):
    """`impactsim reproduce` as a user runs it: the console script of the installed package
    (in CI, a fresh venv's), in a new process, exit status 0."""
    script = shutil.which("impactsim", path=os.path.dirname(sys.executable)) or shutil.which(
        "impactsim"
    )
    command = [script] if script else [sys.executable, "-m", "impactsim.cli"]
    out = subprocess.run(
        [*command, "reproduce", "--out", str(tmp_path / "figures")],
        cwd=tmp_path, capture_output=True, text=True, timeout=900,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr[-3000:]
    assert "0.2035" in out.stdout and "discrepant" in out.stdout and "ten times" in out.stdout
    assert sorted(p.name for p in (tmp_path / "figures").iterdir()) == sorted(
        f"{name}.{suffix}" for name in paper_figures.FIGURES for suffix in ("pdf", "png")
    )


def test_nothing_refers_outside_the_repository():
    outside = ("physics" + ".md", "shared" + "/", "peer" + "-laws")
    skip = {".git", ".venv", "build", "__pycache__", ".ruff_cache", ".hypothesis"}
    hits = []
    for folder, dirs, files in os.walk(REPOSITORY):
        dirs[:] = [d for d in dirs if d not in skip and not d.endswith(".egg-info")]
        for name in files:
            path = Path(folder) / name
            if path.suffix not in (".py", ".md", ".toml", ".csv", ".txt", ".cfg", ".ipynb", ""):
                continue
            try:
                text = path.read_text()
            except (UnicodeDecodeError, OSError):
                continue
            hits += [f"{path.relative_to(REPOSITORY)}: {word}" for word in outside if word in text]
    assert not hits, hits
