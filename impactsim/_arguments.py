"""The command line's arguments and errors: `--set`, `--grid`, `--prior`/`--start` parsed
into the package's values, the errors a command may meet (`USER_ERRORS`, which `main` turns
into a one-line message and a non-zero exit, no traceback), and a Dask client that is closed
however a sweep ends."""

from __future__ import annotations

import contextlib

from ._core.results import SimulationError
from ._inference.fit_result import FitError
from ._model.params import FIELD_RANGES, STATIC_OPTIONS, Params

TRUE_WORDS, FALSE_WORDS = ("1", "true", "yes", "on"), ("0", "false", "no", "off")
STATIC_FIELDS = tuple(sorted(STATIC_OPTIONS))


def parse_sets(items: list[str]) -> dict:
    """`--set NAME=VALUE` items as `Params` keywords (numbers, yes/no words, names)."""
    changes = {}
    for item in items:
        name, sep, value = item.partition("=")
        name = name.strip()
        if not sep:
            raise SystemExit(f"--set expects NAME=VALUE, got {item!r}")
        if name in FIELD_RANGES:
            try:
                changes[name] = float(value)
            except ValueError:
                raise SystemExit(f"--set {name}: {value!r} is not a number") from None
        elif name in ("clamp", "buoyancy"):
            word = value.strip().lower()
            if word not in TRUE_WORDS + FALSE_WORDS:
                words = ", ".join(TRUE_WORDS + FALSE_WORDS)
                raise SystemExit(f"--set {name}: {value!r} is not a yes or no ({words})")
            changes[name] = word in TRUE_WORDS
        elif name in STATIC_FIELDS:
            changes[name] = value.strip()
        else:
            known = sorted(FIELD_RANGES) + list(STATIC_FIELDS)
            raise SystemExit(f"--set: unknown parameter {name!r}; known: {known}")
    return changes


def params_of(args) -> Params:
    """The `Params` of a command's `--set` items."""
    return Params(**parse_sets(args.set))


# what a command may meet that is the user's input or the model's verdict, not a bug: `main`
# ends the command with its message on one line; anything else is a bug and keeps its
# traceback
USER_ERRORS = (ValueError, OSError, SimulationError, FitError, FloatingPointError, ImportError)


def one_line(error: BaseException) -> str:
    """The error's message on one line (a multi-line message joined with `; `)."""
    lines = [line.strip() for line in str(error).splitlines() if line.strip()]
    return "; ".join(lines) or type(error).__name__


def pairs(items: list[str], what: str) -> dict[str, list[float]]:
    """`NAME=NUMBER[,NUMBER]` items (`--prior`, `--start`) as lists of numbers."""
    out = {}
    for item in items:
        name, sep, value = item.partition("=")
        try:
            numbers = [float(x) for x in value.split(",")]
        except ValueError:
            numbers = None
        if not sep or not name.strip() or not numbers:
            raise SystemExit(f"{what} expects NAME=NUMBER[,NUMBER], got {item!r}")
        out[name.strip()] = numbers
    return out


def parse_grid(items: list[str]) -> dict:
    """`NAME=START:STOP:N[:log]` (N points, linear or geometric) or `NAME=V1,V2,...`."""
    import numpy as np

    grid = {}
    for item in items:
        name, sep, text = item.partition("=")
        name = name.strip()
        parts = text.split(":")
        try:
            if ":" in text and len(parts) in (3, 4):
                start, stop, num = float(parts[0]), float(parts[1]), int(parts[2])
                spacing = parts[3].strip() if len(parts) == 4 else "lin"
                if spacing not in ("lin", "log") or num < 1:
                    raise ValueError
                if spacing == "log" and (start <= 0 or stop <= 0):
                    raise SystemExit(f"--grid {name}: a log grid needs positive ends")
                maker = np.geomspace if spacing == "log" else np.linspace
                grid[name] = maker(start, stop, num)
            elif sep and ":" not in text:
                grid[name] = np.array([float(x) for x in text.split(",")])
            else:
                raise ValueError
        except ValueError:
            raise SystemExit(
                f"--grid expects NAME=START:STOP:N[:log] or NAME=V1,V2,..., got {item!r}"
            ) from None
        if not sep or not name:
            raise SystemExit(f"--grid expects NAME=..., got {item!r}")
    return grid


@contextlib.contextmanager
def dask_client(address: str):
    """A `distributed.Client` for `--dask` (an address, or `local[:N]` workers here), closed
    with the local cluster it started when the block ends, by success, error or Ctrl-C."""
    if not address:
        yield None
        return
    try:
        import distributed
    except ImportError:
        raise SystemExit(
            "error: --dask needs dask.distributed: pip install 'impactsim[sweep]'"
        ) from None
    with contextlib.ExitStack() as stack:
        if address.startswith("local"):
            _, _, workers = address.partition(":")
            if workers and not workers.isdigit():
                raise SystemExit(f"error: --dask local:N needs a worker count, got {workers!r}")
            cluster = distributed.LocalCluster(
                n_workers=int(workers or 2), threads_per_worker=1, dashboard_address=None
            )
            stack.callback(cluster.close)
            client = distributed.Client(cluster)
        else:
            client = distributed.Client(address)
        stack.callback(client.close)
        yield client
