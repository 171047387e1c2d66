"""Every benchmark script runs, at tiny sizes, so that none of them rots between the runs that
measure (their numbers are not checked here: speed is measured in `benchmarks/`, on a quiet
machine, never as a test). The impact's scripts; the other scripts in the other
`test_benchmarks*.py` files (`benchmark_runs.py`)."""

from benchmark_runs import benchmark_test

# (script, tiny arguments, a line its output must contain)
test_benchmark_runs = benchmark_test(
    [
        ("bench_impact.py", "--n 32 --n-scipy 2 --rounds 1 --devices 1", "solver overhead"),
        ("bench_field.py", "--n 64 --rounds 1", "ratio: median"),
        ("bench_ab.py", ". . --n 8 --rounds 1", "B/A time per impact"),
        ("bench_dynamic_bridge.py", "--n 8 --rounds 1", "dynamic / static"),
    ]
)
