"""The return map E_{n+1}(E_n) of a bouncing grain: a data container, its CSV file, a line fit.

A return map pairs the apex energy `E_n` [J] of one bounce with the apex energy `E_next` [J]
of the next. The paper reads the dry restitution and the energy lost to the liquid off its
straight line, E_next = eps^2 E_n - dE (`ReturnMap.slope_intercept`).

The CSV format (`ReturnMap.read_csv`, `ReturnMap.write_csv`):

```text
# SYNTHETIC: made by impactsim.drop ...      <- optional leading comment lines (`comment`)
E_n,E_next,sigma                              <- header: E_n and E_next required, sigma optional
1.2e-06,8.0e-07,1e-09                         <- one pair per line, joules
```

Columns may come in any order; blank lines are skipped; an empty `sigma` in every row means no
sigma. `write_csv` puts a first line `# impactsim return map: N points` before the comment and
ends every line with a newline; a file that has this line must hold N points and end with a
newline, so that a copy cut short is detected on reading instead of read as fewer points.
Every error is a `DataFileError` (a `ValueError`) naming the file and the 1-based line number.
"""

from __future__ import annotations

import csv
import io
import math
import os
import re

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .._core.files import DataFileError, atomic_write, read_text

COLUMNS = ("E_n", "E_next", "sigma")
REQUIRED_COLUMNS = ("E_n", "E_next")
MIN_POINTS = 3
# the first line `write_csv` writes: the number of points, so that truncation is detected
_MARKER = re.compile(r"# impactsim return map: (\d+) points?")


def _as_float_array(x) -> Float[Array, "*shape"]:
    return jnp.asarray(x, dtype=jnp.float64)


def _as_optional_float_array(x) -> Float[Array, "*shape"] | None:
    return None if x is None else _as_float_array(x)


def _is_concrete(x) -> bool:
    return not isinstance(x, jax.core.Tracer)


class ReturnMap(eqx.Module):
    """A measured or simulated return map E_{n+1}(E_n) of a bouncing grain, in joules.

    Point `i` says: a bounce whose apex energy was `E_n[i]` was followed by one whose apex
    energy was `E_next[i]`. Arrays are stored as float64 JAX arrays (lists and numpy arrays
    are converted), so a `ReturnMap` can be passed through `jax.jit` and `jax.vmap`; it is
    validated on construction whenever its values are concrete (not traced).

    **Arguments:**

    - `E_n`: apex energies before each bounce [J], 1-D, >= 0, finite.
    - `E_next`: apex energies after the same bounces [J], 1-D, >= 0, finite, as long as `E_n`.
    - `sigma`: `None`, or the standard error of each `E_next` [J], 1-D, > 0, finite, as long
        as `E_n`. A fit weights its residuals by `1 / sigma` (so by `1 / sigma^2` in the sum
        of squares); `None` weighs every point alike.
    - `comment`: free-text provenance, e.g. `"SYNTHETIC: made by impactsim.drop ..."`; may
        span several lines. Written to the CSV as leading `# ` lines and read back from them.

    At least 3 points are needed. Invalid data raise `ValueError` naming the array and the
    offending index.
    """

    E_n: Float[Array, " n"] = eqx.field(converter=_as_float_array)
    E_next: Float[Array, " n"] = eqx.field(converter=_as_float_array)
    sigma: Float[Array, " n"] | None = eqx.field(default=None, converter=_as_optional_float_array)
    comment: str = eqx.field(static=True, default="")

    def __check_init__(self):
        if not isinstance(self.comment, str):
            raise ValueError(f"ReturnMap.comment must be a str, got {type(self.comment).__name__}")
        arrays = {"E_n": self.E_n, "E_next": self.E_next}
        if self.sigma is not None:
            arrays["sigma"] = self.sigma
        if not all(_is_concrete(a) for a in arrays.values()):
            return  # traced: the values are not known here
        values = {name: np.asarray(a) for name, a in arrays.items()}
        for name, a in values.items():
            if a.ndim != 1:
                raise ValueError(f"ReturnMap.{name} must be 1-D, got shape {a.shape}")
        n = len(values["E_n"])
        for name, a in values.items():
            if len(a) != n:
                raise ValueError(
                    f"ReturnMap.{name} has {len(a)} points but ReturnMap.E_n has {n}; "
                    "all arrays must have the same length"
                )
        if n < MIN_POINTS:
            raise ValueError(f"ReturnMap needs at least {MIN_POINTS} points, got {n}")
        for name, a in values.items():
            bad = np.flatnonzero(~np.isfinite(a))
            if bad.size:
                i = int(bad[0])
                raise ValueError(f"ReturnMap.{name}[{i}] = {float(a[i])!r} is not finite")
        for name in ("E_n", "E_next"):
            a = values[name]
            bad = np.flatnonzero(a < 0)
            if bad.size:
                i = int(bad[0])
                raise ValueError(
                    f"ReturnMap.{name}[{i}] = {float(a[i])!r} J is negative (energies must be >= 0)"
                )
        if "sigma" in values:
            a = values["sigma"]
            bad = np.flatnonzero(a <= 0)
            if bad.size:
                i = int(bad[0])
                raise ValueError(
                    f"ReturnMap.sigma[{i}] = {float(a[i])!r} J is not positive "
                    "(a standard error must be > 0)"
                )

    def __len__(self) -> int:
        return int(jnp.shape(self.E_n)[0])

    def __repr__(self) -> str:
        n = len(self)
        sigma = "None" if self.sigma is None else "given"
        if _is_concrete(self.E_n) and _is_concrete(self.E_next):
            lo, hi = float(jnp.min(self.E_n)), float(jnp.max(self.E_n))
            span = f", E_n in [{lo:.4g}, {hi:.4g}] J"
        else:
            span = ", traced"
        comment = f", comment={self.comment!r}" if self.comment else ""
        return f"ReturnMap(n={n}{span}, sigma={sigma}{comment})"

    # --- construction ---------------------------------------------------------------------

    @classmethod
    def from_apex_energies(cls, E, sigma=None, comment: str = "") -> ReturnMap:
        """The return map of one drop, from its consecutive apex energies.

        Pairs `(E[k], E[k + 1])`. An entry exactly 0 marks capture (the grain stopped
        bouncing) and ends the sequence: it and everything after it are dropped.

        **Arguments:**

        - `E`: apex energies E_0, E_1, ... of consecutive bounces [J], 1-D.
        - `sigma`: `None`, or the standard error of each `E[k]` [J], as long as `E`; the pair
            `(E[k], E[k + 1])` gets `sigma[k + 1]`, the error of its `E_next` (`sigma[0]` is
            not used).
        - `comment`: free-text provenance (see `ReturnMap`).

        **Returns:** a `ReturnMap` of `len(E') - 1` points, `E'` the energies before capture.
        At least 4 energies before capture are needed (3 pairs).
        """
        E = np.asarray(E, dtype=np.float64)
        if E.ndim != 1:
            raise ValueError(f"from_apex_energies: E must be 1-D, got shape {E.shape}")
        if sigma is not None:
            sigma = np.asarray(sigma, dtype=np.float64)
            if sigma.shape != E.shape:
                raise ValueError(
                    f"from_apex_energies: sigma has shape {sigma.shape} but E has shape "
                    f"{E.shape}; they must match"
                )
        captured = np.flatnonzero(E == 0.0)
        end = int(captured[0]) if captured.size else len(E)
        if end < MIN_POINTS + 1:
            where = f" (capture at E[{end}])" if captured.size else ""
            raise ValueError(
                f"from_apex_energies needs at least {MIN_POINTS + 1} apex energies before "
                f"capture ({MIN_POINTS} pairs), got {end}{where}"
            )
        E = E[:end]
        return cls(
            E_n=E[:-1],
            E_next=E[1:],
            sigma=None if sigma is None else sigma[1:end],
            comment=comment,
        )

    # --- analysis -------------------------------------------------------------------------

    def slope_intercept(self) -> tuple[float, float]:
        """The least-squares line E_next = a E_n + b through the points, as `(a, b)`.

        Ordinary least squares, or weighted by `1 / sigma` (residual `i` counts as
        `(E_next[i] - a E_n[i] - b) / sigma[i]`) when `sigma` is given; the same line as
        `numpy.polyfit(E_n, E_next, 1, w=1 / sigma)`. The slope `a` is eps^2 of the paper and
        `-b` [J] its energy loss dE per bounce. Raises `ValueError` if all `E_n` are equal.
        """
        x = np.asarray(self.E_n)
        y = np.asarray(self.E_next)
        w2 = np.ones_like(x) if self.sigma is None else 1.0 / np.asarray(self.sigma) ** 2
        W = np.sum(w2)
        xm = np.sum(w2 * x) / W
        ym = np.sum(w2 * y) / W
        dx = x - xm
        sxx = np.sum(w2 * dx * dx)
        if not sxx > 0:
            raise ValueError("ReturnMap.slope_intercept: all E_n are equal, the slope is undefined")
        a = np.sum(w2 * dx * (y - ym)) / sxx
        b = ym - a * xm
        return float(a), float(b)

    # --- CSV ------------------------------------------------------------------------------

    def write_csv(self, path: str | os.PathLike) -> None:
        """Write the map to a CSV file at `path` (overwritten).

        The first line `# impactsim return map: N points` lets `read_csv` detect a file cut
        short; then the `comment`, each of its lines as a `# ` line; then the header
        `E_n,E_next,sigma` and one row per point, in joules, each float written as
        `repr(float(x))` so that `read_csv` gives back the same bits. The sigma field is
        empty in every row when `sigma` is `None`. The file is written atomically (a
        temporary file renamed onto `path`): an interrupted write leaves an earlier file.
        """
        E_n = np.asarray(self.E_n)
        E_next = np.asarray(self.E_next)
        sigma = None if self.sigma is None else np.asarray(self.sigma)
        with atomic_write(path, "w", newline="") as f:
            f.write(f"# impactsim return map: {len(E_n)} points\n")
            if self.comment:
                for line in self.comment.split("\n"):
                    f.write(f"# {line}\n" if line else "#\n")
            writer = csv.writer(f, lineterminator="\n")
            writer.writerow(COLUMNS)
            for i in range(len(E_n)):
                s = "" if sigma is None else repr(float(sigma[i]))
                writer.writerow([repr(float(E_n[i])), repr(float(E_next[i])), s])

    @classmethod
    def read_csv(cls, path: str | os.PathLike) -> ReturnMap:
        """Read a return map from the CSV file at `path` (the format of the module docstring).

        Leading lines starting with `#` become `comment` (joined with newlines, the `#` and
        one following space stripped). The header names the columns `E_n` and `E_next`
        (required) and `sigma` (optional), in any order; any other column is an error.
        Values are in joules. Blank lines are skipped. A `sigma` column empty in every row
        means `sigma = None`; empty in some rows only is an error.

        Raises `DataFileError` (a `ValueError`) naming the file and the 1-based line number
        for: a file that cannot be read or is not UTF-8 text, no header, a missing, unknown
        or repeated column, a line with the wrong number of fields, a non-numeric value, a
        negative or non-finite energy, a non-positive or non-finite sigma, sigma given on
        some rows only, fewer than 3 data points, and a file written by `write_csv` that
        holds fewer points than its first line says (cut short).
        """
        name = os.fspath(path)
        comments: list[str] = []
        header: list[str] | None = None
        header_line = 0
        rows: list[tuple[int, float, float, float | None]] = []
        n_lines = 0

        def fail(lineno: int, message: str):
            raise DataFileError(f"{name}, line {lineno}: {message}")

        content = read_text(path)
        promised = None  # the point count of `write_csv`'s first line
        with io.StringIO(content, newline=None) as f:
            for lineno, raw in enumerate(f, start=1):
                n_lines = lineno
                line = raw.rstrip("\r\n")
                if not line.strip():
                    continue
                if n_lines == 1 and (marker := _MARKER.fullmatch(line.strip())):
                    promised = int(marker.group(1))
                    continue
                if line.lstrip().startswith("#"):
                    if header is not None:
                        fail(lineno, "comment line after the header (comments must lead the file)")
                    text = line.lstrip()[1:]
                    comments.append(text[1:] if text.startswith(" ") else text)
                    continue
                try:
                    fields = [s.strip() for s in next(csv.reader([line]))]
                except csv.Error as error:
                    fail(lineno, f"not a CSV line ({error})")
                if header is None:
                    header, header_line = fields, lineno
                    _check_header(header, fail, lineno)
                    continue
                if len(fields) != len(header):
                    fail(
                        lineno,
                        f"{len(fields)} field(s), expected {len(header)} ({','.join(header)})",
                    )
                row = dict(zip(header, fields))
                E_n = _parse_energy(row["E_n"], "E_n", fail, lineno)
                E_next = _parse_energy(row["E_next"], "E_next", fail, lineno)
                sigma = _parse_sigma(row.get("sigma", ""), fail, lineno)
                rows.append((lineno, E_n, E_next, sigma))

        if header is None:
            fail(max(n_lines, 1), "no header line (expected E_n,E_next and optionally sigma)")
        if promised is not None and (len(rows) != promised or not content.endswith("\n")):
            fail(
                max(n_lines, 1),
                f"the file ends after {len(rows)} point(s), but its first line says "
                f"{promised}: it was cut short (or edited); write it again",
            )
        if len(rows) < MIN_POINTS:
            last = rows[-1][0] if rows else header_line
            fail(
                last,
                f"{len(rows)} data row(s) after the header on line {header_line}; "
                f"at least {MIN_POINTS} are needed",
            )
        given = [r[3] is not None for r in rows]
        if any(given) and not all(given):
            first_given = rows[given.index(True)][0]
            first_empty = rows[given.index(False)][0]
            bad = max(first_given, first_empty)
            fail(
                bad,
                f"sigma is {'empty' if bad == first_empty else 'given'} here but "
                f"{'given' if bad == first_empty else 'empty'} on line "
                f"{min(first_given, first_empty)}; give sigma on every row or on none",
            )
        try:
            return cls(
                E_n=np.array([r[1] for r in rows]),
                E_next=np.array([r[2] for r in rows]),
                sigma=np.array([r[3] for r in rows]) if all(given) else None,
                comment="\n".join(comments),
            )
        except ValueError as error:  # what the container refuses, with the file's name
            raise DataFileError(f"{name}: {error}") from None


def _check_header(header: list[str], fail, lineno: int) -> None:
    found = ", ".join(repr(c) for c in header)
    seen = set()
    for c in header:
        if c in seen:
            fail(lineno, f"column {c!r} appears twice (found columns: {found})")
        seen.add(c)
    extra = [c for c in header if c not in COLUMNS]
    if extra:
        fail(
            lineno,
            f"unexpected column(s) {', '.join(repr(c) for c in extra)} "
            f"(allowed: {', '.join(COLUMNS)}; found columns: {found})",
        )
    for c in REQUIRED_COLUMNS:
        if c not in header:
            fail(lineno, f"missing column {c!r} (found columns: {found})")


def _parse_float(text: str, column: str, fail, lineno: int) -> float:
    try:
        return float(text)
    except ValueError:
        fail(lineno, f"{column} value {text!r} is not a number")


def _parse_energy(text: str, column: str, fail, lineno: int) -> float:
    if not text:
        fail(lineno, f"empty {column} value")
    x = _parse_float(text, column, fail, lineno)
    if not math.isfinite(x):
        fail(lineno, f"{column} = {text!r} is not finite")
    if x < 0:
        fail(lineno, f"{column} = {text!r} J is negative (energies must be >= 0)")
    return x


def _parse_sigma(text: str, fail, lineno: int) -> float | None:
    if not text:
        return None
    x = _parse_float(text, "sigma", fail, lineno)
    if not (math.isfinite(x) and x > 0):
        fail(lineno, f"sigma = {text!r} J is not a finite positive number")
    return x
