"""Every benchmark script runs, at tiny sizes, so that none of them rots between the runs that
measure (their numbers are not checked here: speed is measured in `benchmarks/`, on a quiet
machine, never as a test). The fits' and the start-up's scripts; the other scripts in the
other `test_benchmarks*.py` files (`benchmark_runs.py`)."""

from benchmark_runs import benchmark_test

# (script, tiny arguments, a line its output must contain)
test_benchmark_runs = benchmark_test(
    [
        ("bench_startup.py", "--only import,compile --repeats 1 --n 8", "XLA compile"),
        ("bench_fit_program.py", "--repeats 1 --generator package", "residuals + Jacobian"),
        ("bench_fit.py", "--warm 1 --scipy-evaluations 2", "scipy least_squares"),
        (
            "bench_posterior.py",
            "--warmup 20 --draws 10 --chains 2 --walkers 8 --emcee-steps 20",
            "ESS/s, NUTS / emcee",
        ),
    ]
)
