"""Time to the first answer: what a person waits for in a new process, cache empty and warm.

Every command runs in a fresh process. "cold" gives it an empty compilation cache (a new
temporary IMPACTSIM_CACHE_DIR each time); "warm" reuses one that a first run filled. The
table gives the median of `--repeats` runs (the machines are shared: read the spread too).

    python benchmarks/bench_startup.py [--repeats 3] [--only impact,fit,reproduce,compile,import]

`compile` is the XLA compile of `jit(vmap(impact))` over `--n` impacts in a fresh process with
the cache off (trace and lower timed apart): as a plain `jax.jit` compiles it, and with the
options impactsim compiles its own programs with (`impactsim.compiler_options()`).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
COMMANDS = {
    "import": [sys.executable, "-c", "import impactsim"],
    "impact": [sys.executable, "-m", "impactsim.cli", "impact", "--v-in", "0.6"],
    "reproduce": [sys.executable, "-m", "impactsim.cli", "reproduce"],
    "fit": [
        sys.executable,
        "-m",
        "impactsim.cli",
        "fit",
        str(ROOT / "fits" / "paper-like" / "fit.toml"),
        "--no-plot",
    ],
}
COMPILE = """
import json, time, numpy as np, jax, jax.numpy as jnp
import impactsim as im
n = {n}
p = im.Params()
rng = np.random.default_rng(0)
v = jnp.asarray(rng.uniform(0.05, 2.0, n)); Vt = jnp.asarray(rng.uniform(0.0, 0.5, n))
f = jax.jit(jax.vmap(lambda vt, v: im.impact(p.replace(Vt=vt), v)))
t = time.perf_counter(); low = f.lower(Vt, v); lower = time.perf_counter() - t
t = time.perf_counter(); low.compile(); compile = time.perf_counter() - t
t = time.perf_counter(); low.compile(im.compiler_options()); ours = time.perf_counter() - t
print(json.dumps(dict(lower=lower, compile=compile, ours=ours)))
"""


def im_options() -> str:
    out = subprocess.run(
        [sys.executable, "-c", "import impactsim as im; print(im.compiler_options())"],
        env=_env(None),
        capture_output=True,
        text=True,
        check=True,
    )
    return out.stdout.strip()


def _env(cache_dir: str | None) -> dict:
    env = {k: v for k, v in os.environ.items() if not k.startswith(("JAX_", "IMPACTSIM_"))}
    env["IMPACTSIM_CACHE_DIR"] = cache_dir or "off"
    return env


def _timed(cmd, cache_dir, cwd) -> float:
    start = time.perf_counter()
    out = subprocess.run(cmd, env=_env(cache_dir), cwd=cwd, capture_output=True, text=True)
    elapsed = time.perf_counter() - start
    if out.returncode != 0:
        raise RuntimeError(f"{cmd} failed:\n{out.stderr[-2000:]}")
    return elapsed


def _summary(times: list[float]) -> str:
    if not times:
        return "-"
    return f"{statistics.median(times):.1f} s ({min(times):.1f}-{max(times):.1f})"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--only", default="import,impact,reproduce,fit,compile")
    parser.add_argument("--n", type=int, default=10_000, help="batch of the compile timing")
    args = parser.parse_args()
    only = [x.strip() for x in args.only.split(",") if x.strip()]
    rows = {}
    with tempfile.TemporaryDirectory() as scratch:
        for name in only:
            if name == "compile":
                continue
            cmd = COMMANDS[name]
            cold = []
            warm_dir = os.path.join(scratch, f"warm-{name}")
            for i in range(args.repeats):
                cold.append(_timed(cmd, os.path.join(scratch, f"cold-{name}-{i}"), scratch))
            _timed(cmd, warm_dir, scratch)  # fills the warm cache
            warm = [_timed(cmd, warm_dir, scratch) for _ in range(args.repeats)]
            rows[name] = (cold, warm)
            print(f"{name:<10} cold {_summary(cold):<22} warm {_summary(warm)}", flush=True)
        if "compile" in only:
            runs = []
            for _ in range(args.repeats):
                out = subprocess.run(
                    [sys.executable, "-c", COMPILE.format(n=args.n)],
                    env=_env(None),
                    capture_output=True,
                    text=True,
                    check=True,
                )
                runs.append(json.loads(out.stdout.strip().splitlines()[-1]))
            lower = [r["lower"] for r in runs]
            compile_ = [r["compile"] for r in runs]
            ours = [r["ours"] for r in runs]
            print(
                f"jit(vmap(impact)) over {args.n}: trace+lower {_summary(lower)}, "
                f"XLA compile {_summary(compile_)}, with impactsim.compiler_options() "
                f"{_summary(ours)} ({im_options()})",
                flush=True,
            )


if __name__ == "__main__":
    main()
