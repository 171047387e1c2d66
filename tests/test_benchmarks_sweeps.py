"""Every benchmark script runs, at tiny sizes, so that none of them rots between the runs that
measure (their numbers are not checked here: speed is measured in `benchmarks/`, on a quiet
machine, never as a test). The sweeps' and the random draw's scripts; the other scripts in
the other `test_benchmarks*.py` files (`benchmark_runs.py`)."""

from benchmark_runs import benchmark_test

# (script, tiny arguments, a line its output must contain)
test_benchmark_runs = benchmark_test(
    [
        ("bench_sweep.py", "--sizes 100 --devices 1 --scaling-size 100 --n-scipy 2", "impacts/s"),
        ("bench_workers.py", "--workers 1", "empty cache"),
        ("bench_random_params.py", "--n 8", "parameter sets"),
        ("bench_blocks.py", "--rows 4 --chunk 64", "speed first (shipped)"),
    ]
)
