"""Every benchmark script runs, at tiny sizes, so that none of them rots between the runs
that measure (their numbers are not checked here: speed is measured in `benchmarks/`, on a
quiet machine, never as a test)."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

BENCHMARKS = Path(__file__).resolve().parent.parent / "benchmarks"

# (script, tiny arguments, a line its output must contain)
RUNS = [
    ("bench_impact.py", "--n 32 --n-scipy 2 --rounds 1 --devices 1", "solver overhead"),
    ("bench_field.py", "--n 64 --rounds 1", "ratio: median"),
    ("bench_ab.py", ". . --n 8 --rounds 1", "B/A time per impact"),
    ("bench_sweep.py", "--sizes 100 --devices 1 --scaling-size 100 --n-scipy 2", "impacts/s"),
    ("bench_startup.py", "--only import,compile --repeats 1 --n 8", "XLA compile"),
    ("bench_fit_program.py", "--repeats 1 --generator package", "residuals + Jacobian"),
    ("bench_fit.py", "--warm 1 --scipy-evaluations 2", "scipy least_squares"),
    ("bench_workers.py", "--workers 1", "empty cache"),
    ("bench_random_params.py", "--n 8", "parameter sets"),
]


@pytest.mark.parametrize(("script", "arguments", "expected"), RUNS, ids=[r[0] for r in RUNS])
def test_benchmark_runs(script, arguments, expected, tmp_path):
    if script == "bench_workers.py":
        pytest.importorskip("distributed")
    env = {k: v for k, v in os.environ.items() if not k.startswith(("JAX_", "IMPACTSIM_"))}
    env["IMPACTSIM_CACHE_DIR"] = str(tmp_path / "cache")  # never the user's own cache
    out = subprocess.run(
        [sys.executable, str(BENCHMARKS / script), *arguments.split()],
        cwd=BENCHMARKS.parent,
        env=env,
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    assert expected in out.stdout, out.stdout[-3000:]
