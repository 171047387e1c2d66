"""Running a benchmark script at tiny sizes, for the `test_benchmarks*.py` files.

The runs are split over three files so that pytest-xdist (`--dist loadfile`) can put them on
different workers: each starts a fresh process that compiles from an empty cache, and in one
file they held one worker for ~11 minutes."""

import importlib.util
from pathlib import Path

import pytest

from helpers import fresh_env, run_python

BENCHMARKS = Path(__file__).resolve().parent.parent / "benchmarks"


def load_benchmark(name: str):
    """The benchmark script `benchmarks/<name>.py` as a module (its functions, for tests)."""
    spec = importlib.util.spec_from_file_location(name, BENCHMARKS / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def benchmark_test(runs):
    """The test of one `test_benchmarks*.py` file: each (script, tiny arguments, a line its
    output must contain) of `runs` runs and prints that line."""

    @pytest.mark.parametrize(("script", "arguments", "expected"), runs, ids=[r[0] for r in runs])
    def test_benchmark_runs(script, arguments, expected, tmp_path):
        run_benchmark(script, arguments, expected, tmp_path)

    return test_benchmark_runs


def run_benchmark(script, arguments, expected, tmp_path):
    """Run `script` with `arguments`; it must succeed and print `expected`."""
    if script == "bench_workers.py":
        pytest.importorskip("distributed")
    env = fresh_env(IMPACTSIM_CACHE_DIR=str(tmp_path / "cache"))  # never the user's own cache
    args = [str(BENCHMARKS / script), *arguments.split()]
    stdout = run_python(args, env, timeout=900, cwd=BENCHMARKS.parent)
    assert expected in stdout, stdout[-3000:]
