"""The tutorial notebooks run: every `notebooks/NN_*.py` (jupytext percent scripts) runs as a
plain Python script in a new process, ends with exit status 0 (their asserts check the
physics they show: ledgers close, closed forms agree, fits find the synthetic truth) and
writes its figures as PNG to `IMPACTSIM_NOTEBOOK_OUT`.

The environment is inherited, so the suite's compilation cache (`IMPACTSIM_CACHE_DIR`)
carries over; a later notebook (06, ...) is picked up by the glob.
"""

import os
import subprocess
import sys
from pathlib import Path

import pytest

NOTEBOOKS = Path(__file__).resolve().parent.parent / "notebooks"
SCRIPTS = sorted(NOTEBOOKS.glob("[0-9][0-9]_*.py"))


def test_the_folder_holds_the_tutorials():
    assert len(SCRIPTS) >= 5, [p.name for p in SCRIPTS]
    for prefix in ("01_", "02_", "03_", "04_", "05_"):
        assert any(p.name.startswith(prefix) for p in SCRIPTS), prefix


@pytest.mark.parametrize("script", SCRIPTS, ids=[p.stem for p in SCRIPTS])
def test_notebook_runs_and_draws(script, tmp_path):
    env = {**os.environ, "IMPACTSIM_NOTEBOOK_OUT": str(tmp_path)}
    out = subprocess.run(
        [sys.executable, str(script)],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert out.returncode == 0, f"{script.name} failed:\n{out.stderr[-3000:]}"
    figures = sorted(tmp_path.glob("*.png"))
    assert figures, f"{script.name} wrote no PNG to IMPACTSIM_NOTEBOOK_OUT"
