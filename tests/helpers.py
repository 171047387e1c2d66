"""What several test files share: a new Python process, started as a user's would be."""

import json
import os
import subprocess
import sys


def fresh_env(**changes: str) -> dict[str, str]:
    """This process's environment without its JAX_ and IMPACTSIM_ settings, with `changes`."""
    env = {k: v for k, v in os.environ.items() if not k.startswith(("JAX_", "IMPACTSIM_"))}
    env.update(changes)
    return env


def run_python(args: list[str], env: dict[str, str], timeout: float = 600, cwd=None) -> str:
    """`python *args` in a new process, which must succeed (the failure shows the end of its
    stderr). Returns its stdout."""
    out = subprocess.run(
        [sys.executable, *args], env=env, cwd=cwd, capture_output=True, text=True, timeout=timeout
    )
    assert out.returncode == 0, out.stderr[-3000:]
    return out.stdout


def last_json(stdout: str):
    """The JSON value on the last line of a process's output."""
    return json.loads(stdout.strip().splitlines()[-1])
