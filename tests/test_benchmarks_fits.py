"""Every benchmark script runs, at tiny sizes, so that none of them rots between the runs that
measure (their numbers are not checked here: speed is measured in `benchmarks/`, on a quiet
machine, never as a test). The fits' and the start-up's scripts; the other scripts in the
other `test_benchmarks*.py` files (`benchmark_runs.py`)."""

import pytest
from benchmark_runs import run_benchmark

# (script, tiny arguments, a line its output must contain)
RUNS = [
    ("bench_startup.py", "--only import,compile --repeats 1 --n 8", "XLA compile"),
    ("bench_fit_program.py", "--repeats 1 --generator package", "residuals + Jacobian"),
    ("bench_fit.py", "--warm 1 --scipy-evaluations 2", "scipy least_squares"),
]


@pytest.mark.parametrize(("script", "arguments", "expected"), RUNS, ids=[r[0] for r in RUNS])
def test_benchmark_runs(script, arguments, expected, tmp_path):
    run_benchmark(script, arguments, expected, tmp_path)
