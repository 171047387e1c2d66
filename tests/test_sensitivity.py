"""Sensitivities: elasticities against finite differences of logs, drops, the report, the CLI.

The raw Jacobian of an impact against central differences is `test_transforms.py`
(`test_forward_gradients_match_central_differences`, through `sensitivity`)."""

import numpy as np
import pytest

import impactsim as im
from impactsim.cli import main

# the same request as test_transforms.py, so that every test shares one compilation
OUTPUTS = ("v_out", "loss_dry", "loss_cap", "loss_visc", "loss_air")
WRT = tuple(im.Params().float_fields())


def test_elasticities_match_finite_differences_of_logs():
    p, v = im.Params(), 0.6
    sens = im.sensitivity(p, v, outputs=OUTPUTS, wrt=WRT)
    for name in ("eps", "Vt", "delta"):
        j = sens.wrt.index(name)
        x0 = float(getattr(p, name))
        up = im.impact(p.replace(**{name: x0 * np.exp(1e-5)}), v)
        down = im.impact(p.replace(**{name: x0 * np.exp(-1e-5)}), v)
        for i, out in enumerate(sens.outputs):
            fd = (np.log(float(getattr(up, out))) - np.log(float(getattr(down, out)))) / 2e-5
            assert float(sens.elasticity[i, j]) == pytest.approx(fd, rel=1e-5, abs=1e-8), (
                name,
                out,
            )


def test_report_and_undefined_elasticities(tmp_path):
    sens = im.sensitivity(im.Params(Vt=0.0), 0.6, outputs=OUTPUTS, wrt=WRT)
    text = sens.report()
    assert "undefined" in text  # the capillary loss of a dry contact is 0
    assert "loss_cap" in text and "d ln y / d ln p" in text
    assert "dy / dp" in sens.report("raw")
    # a dry, airless-limit rebound: v_out = eps v_in, so d ln v_out / d ln eps = 1
    v_out, eps = sens.outputs.index("v_out"), sens.wrt.index("eps")
    assert float(sens.elasticity[v_out, eps]) == pytest.approx(1.0, rel=1e-4)
    with pytest.raises(ValueError, match="kind"):
        sens.report("percent")
    from impactsim.plots import plot_tornado

    plot_tornado(sens, "v_out", path=tmp_path / "t.png")
    assert (tmp_path / "t.png").stat().st_size > 5_000


def test_bad_requests_are_rejected():
    p = im.Params()
    with pytest.raises(ValueError, match="unknown output"):
        im.sensitivity(p, 0.6, outputs=("speed",))
    with pytest.raises(ValueError, match="unknown parameter"):
        im.sensitivity(p, 0.6, wrt=("colour",))
    with pytest.raises(ValueError, match="v_in"):
        im.sensitivity(p, -1.0)


def test_sensitivity_command(capsys, tmp_path):
    main(
        ["sensitivity", "--v-in", "0.6", "--wrt", ",".join(WRT), "--outputs", ",".join(OUTPUTS)]
        + ["--set", "Vt=0.0", "--plot", str(tmp_path / "tornado.png")]
    )
    out = capsys.readouterr().out
    assert "d ln y / d ln p" in out and "tornado" in out
    assert (tmp_path / "tornado.png").exists()
