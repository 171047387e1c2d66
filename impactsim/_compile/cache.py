"""JAX's persistent compilation cache, on by default for impactsim.

An impact compiles for tens of seconds and runs for microseconds, so every new process (a CLI
call, a notebook kernel, a Dask worker, a test file) would otherwise pay the compilation again.
At import, impactsim points JAX's persistent cache at a per-user folder unless the user has
configured one (`jax_compilation_cache_dir` or `JAX_COMPILATION_CACHE_DIR`):

- `IMPACTSIM_CACHE_DIR=/some/path` moves it; `IMPACTSIM_CACHE_DIR=off` turns it off.
- The default is `$XDG_CACHE_HOME/impactsim/jax` (`~/.cache/impactsim/jax`; on macOS
  `~/Library/Caches/impactsim/jax`, on Windows `%LOCALAPPDATA%\\impactsim\\jax`).
- `impactsim cache info` shows where it is and how big; `impactsim cache clear` empties it.

JAX keys each entry by a hash of the program (its HLO, so every static option and dtype),
the compile options, the backend and the jax/jaxlib versions: a cached program is reused
only for the same program on the same installation. It writes no program that holds a host
callback (JAX 0.10 refuses); impactsim's programs have none (see `results`).
"""

from __future__ import annotations

import os
import shutil
import sys
from pathlib import Path

import jax

ENV = "IMPACTSIM_CACHE_DIR"


def default_dir() -> Path:
    """The per-user cache folder of this platform."""
    if sys.platform == "darwin":
        base = Path.home() / "Library" / "Caches"
    elif os.name == "nt":
        base = Path(os.environ.get("LOCALAPPDATA", Path.home() / "AppData" / "Local"))
    else:
        base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return base / "impactsim" / "jax"


def user_configured() -> bool:
    """Whether the user configured JAX's cache themselves (impactsim then leaves it alone)."""
    return bool(jax.config.jax_compilation_cache_dir or os.environ.get("JAX_COMPILATION_CACHE_DIR"))


def configure() -> Path | None:
    """Turn the persistent cache on (called at import). Returns its folder, or None when
    it is off or the user's own configuration is in force."""
    setting = os.environ.get(ENV, "").strip()
    if setting.lower() in ("off", "0", "false", "no", "none"):
        return None
    if user_configured():
        return None
    path = Path(setting).expanduser() if setting else default_dir()
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError:  # a read-only home: run without a cache rather than fail
        return None
    # (no size limit: JAX's LRU eviction needs the filelock package; `impactsim cache
    # clear` empties the folder, and `impactsim cache info` shows its size)
    jax.config.update("jax_compilation_cache_dir", os.fspath(path))
    return path


def active_dir() -> Path | None:
    """The folder JAX's persistent cache uses now (None: off)."""
    path = jax.config.jax_compilation_cache_dir
    return Path(path) if path else None


def info() -> dict:
    """Where the cache is, how many programs it holds and their size in bytes."""
    path = active_dir()
    entries, size = 0, 0
    if path is not None and path.is_dir():
        for item in path.iterdir():
            if item.is_file() and not item.name.endswith("-atime"):
                entries += 1
                size += item.stat().st_size
    return {
        "path": None if path is None else os.fspath(path),
        "configured_by": "impactsim" if path is not None and path == _OURS else "user",
        "entries": entries,
        "bytes": size,
    }


def clear() -> int:
    """Delete every entry of the active cache folder; the number of files removed."""
    path = active_dir()
    if path is None or not path.is_dir():
        return 0
    removed = 0
    for item in path.iterdir():
        if item.is_dir():
            shutil.rmtree(item, ignore_errors=True)
        else:
            item.unlink(missing_ok=True)
        removed += 1
    return removed


_OURS: Path | None = None  # the folder impactsim configured at import


def _at_import() -> Path | None:
    global _OURS
    _OURS = configure()
    return _OURS
