"""Programs that a new process loads instead of tracing: `jax.export`, kept on disk.

JAX's persistent cache (see `cache`) spares a new process the XLA compilation, but not the
Python tracing and lowering that come before it: seconds for an impact, most of the time a
CLI call or a fit waits once the cache is warm. So the public entry points, when called at
top level with concrete inputs, run their program through `call`: the first process exports
it (`jax.export`: the lowered StableHLO, serialized) next to the compilation cache; a later
process deserializes it, which takes milliseconds, and the compilation is a cache hit.

An exported program is keyed by a hash of impactsim's own source files, the jax and jaxlib
versions, the entry point, its static options, and the structure, shapes and dtypes of its
inputs: it is reused only for the same program. Under a caller's `jit`, `vmap` or autodiff
the entry points trace as usual (nothing here is involved), so derivatives are unaffected.
"""

from __future__ import annotations

import hashlib
import os
import pickle
import re
import warnings
from collections.abc import Callable
from pathlib import Path

import equinox as eqx
import jax
import jaxlib
import numpy as np

from . import cache, compiler

_SOURCE_HASH: str | None = None
_LOADED: dict[str, tuple[Callable, list] | None] = {}  # key -> (compiled call, output names)


def _source_hash() -> str:
    global _SOURCE_HASH
    if _SOURCE_HASH is None:
        digest = hashlib.sha256()
        package = Path(__file__).parents[1]
        for path in sorted(package.rglob("*.py")):
            digest.update(path.relative_to(package).as_posix().encode())
            digest.update(path.read_bytes())
        digest.update(f"jax {jax.__version__} jaxlib {jaxlib.__version__}".encode())
        digest.update(jax.default_backend().encode())
        _SOURCE_HASH = digest.hexdigest()
    return _SOURCE_HASH


def _folder() -> Path | None:
    root = cache.active_dir()
    if root is None or os.environ.get("IMPACTSIM_AOT", "").lower() in ("off", "0"):
        return None
    return root / "exported"


def key_of(name: str, static, leaves, treedef) -> str:
    """The key of a program: source, versions, entry point, statics, input structure."""
    avals = [(np.shape(x), str(np.result_type(x))) for x in leaves]
    text = repr((_source_hash(), name, static, str(treedef), avals))
    return hashlib.sha256(text.encode()).hexdigest()[:32]


def call(name: str, fn: Callable, inputs, static=()):
    """`fn(inputs)` through an exported program, loaded from disk when a previous process
    made it. `inputs`: a pytree of concrete arrays; `fn` must return a flat dict of arrays
    (its structure is stored with the program); `static`: everything else `fn` depends on
    (a deterministic repr: options, static fields; a closure's captured values are not
    seen, so `fn` must be the same function for the same `name` and `static`). With the
    cache off, the program is compiled in this process only (once per key), with the
    same compile options."""
    leaves, treedef = jax.tree.flatten(inputs)
    leaves = [np.asarray(x) for x in leaves]
    folder = _folder()
    key = key_of(name, static, leaves, treedef) + ("-direct" if folder is None else "")
    if key not in _LOADED:
        if folder is None:  # no cache: compiled here, with impactsim's options all the same
            _LOADED[key] = (compiler.jit(_flat(fn, treedef, out_names := [])), out_names)
        else:
            try:
                _LOADED[key] = _load_or_export(folder / key, fn, leaves, treedef)
            except Exception as error:  # noqa: BLE001 - never fail a call for want of a cache
                message = f"impactsim: running {name} without an exported program ({error})"
                warnings.warn(message, stacklevel=3)
                _LOADED[key] = None
    if _LOADED[key] is None:
        return fn(inputs)
    compiled, names = _LOADED[key]
    return dict(zip(names, compiled(*leaves)))


def call_with_params(name: str, fn: Callable, params, *args, static=()):
    """`call` for `fn(params, *args)` (a dict of arrays): the arrays of the `Params` are
    the program's inputs, with `args`; its static fields join `static` in the key."""
    dynamic, fixed = eqx.partition(params, eqx.is_array)

    def run(inputs):
        return fn(eqx.combine(inputs[0], fixed), *inputs[1:])

    return call(name, run, (dynamic, *args), static=(fixed, static))


def _flat(fn, treedef, out_names: list):
    """`fn` as a function of the input leaves returning a list (the names go to out_names)."""

    def flat(*args):
        out = fn(jax.tree.unflatten(treedef, args))
        if not (isinstance(out, dict) and all(isinstance(k, str) for k in out)):
            raise TypeError("an exported program returns a dict of arrays")
        out_names[:] = sorted(out)
        return [out[k] for k in out_names]

    return flat


# LAPACK calls jax.export refuses for want of a cross-version guarantee (the fit's QR
# solves use some). These programs are only ever loaded by the same jaxlib (its version is
# in the key), so the checks are lifted up front: a refusal costs a second trace (1.3 s of
# the fit's cold start). A target missing here is found from the refusal.
_LAPACK_TARGETS = tuple(
    f"lapack_{kind}{op}_ffi"
    for kind in "sd"
    for op in ("geqrf", "orgqr", "ormqr", "geqp3", "potrf", "getrf", "trsm", "gesdd", "syevd")
)


def _export(jitted, specs):
    """`jax.export` of `jitted`, with the checks of LAPACK calls lifted (by name)."""
    targets = list(_LAPACK_TARGETS)
    while True:
        checks = [jax.export.DisabledSafetyCheck.custom_call(t) for t in targets]
        try:
            return jax.export.export(jitted, disabled_checks=checks)(*specs)
        except ValueError as error:
            missing = set(re.findall(r"custom_call @(\w+)", str(error))) - set(targets)
            if not missing:
                raise
            targets += sorted(missing)


def _load_or_export(path: Path, fn, leaves, treedef):
    try:
        blob = path.read_bytes()
        serialized, names = pickle.loads(blob)
        exported = jax.export.deserialize(bytearray(serialized))
    except (OSError, pickle.UnpicklingError, EOFError, ValueError, TypeError, AttributeError):
        names = []
        specs = [jax.ShapeDtypeStruct(np.shape(x), np.result_type(x)) for x in leaves]
        exported = _export(jax.jit(_flat(fn, treedef, names)), specs)
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_suffix(f".tmp{os.getpid()}")
            tmp.write_bytes(pickle.dumps((exported.serialize(), names)))
            tmp.replace(path)  # atomic: a concurrent reader sees all of it or nothing
        except OSError:
            pass  # a read-only cache: the program still runs, it is just not kept
    return compiler.jit(exported.call), names
