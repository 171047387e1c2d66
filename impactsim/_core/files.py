"""Files the package reads and writes: one error type for a file it cannot read, text read
strictly, and writes that cannot leave a half-written file behind."""

from __future__ import annotations

import contextlib
import os
import tempfile


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


_UMASK = _umask()


class DataFileError(ValueError):
    """A file the package reads is missing, malformed, truncated, or holds values the model
    cannot take. The message names the file (and the line or key where it can).

    A `ValueError`, so that code catching bad input as `ValueError` catches this too.
    """


def read_text(path: str | os.PathLike) -> str:
    """The whole text of `path`, decoded as UTF-8 (a leading byte-order mark dropped).

    Raises `DataFileError` naming the file when it cannot be opened, is not UTF-8 text (with
    the line of the first bad byte), or holds a NUL character (a binary file, or a copy that
    was cut short and padded).
    """
    name = os.fspath(path)
    try:
        with open(path, "rb") as handle:
            raw = handle.read()
    except OSError as error:
        raise DataFileError(f"{name}: cannot be read ({error.strerror or error})") from None
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as error:
        line = raw[: error.start].count(b"\n") + 1
        raise DataFileError(
            f"{name}, line {line}: not UTF-8 text (byte 0x{raw[error.start]:02x} at offset "
            f"{error.start}); is this the right file?"
        ) from None
    if "\0" in text:
        line = text[: text.index("\0")].count("\n") + 1
        raise DataFileError(f"{name}, line {line}: a NUL character (a binary file?)")
    return text


def csv_rows(path: str | os.PathLike):
    """`(line number, stripped fields)` of each CSV row of `path` (read by `read_text`),
    `#` comment rows and blank rows skipped; a row the csv module cannot parse raises
    `DataFileError` with its line."""
    import csv
    import io

    rows = csv.reader(io.StringIO(read_text(path), newline=None))
    lineno = 0
    while True:
        try:
            row = next(rows)
        except StopIteration:
            return
        except csv.Error as error:
            raise DataFileError(f"{path}, line {lineno + 1}: not a CSV line ({error})") from None
        lineno = rows.line_num
        fields = [field.strip() for field in row]
        if fields and any(fields) and not fields[0].startswith("#"):
            yield lineno, fields


@contextlib.contextmanager
def atomic_write(path: str | os.PathLike, mode: str = "w", **kwargs):
    """Open a temporary file beside `path` for writing; on success, rename it onto `path`.

    The rename is atomic on POSIX and Windows file systems, so a reader sees either the
    earlier file or the complete new one, never a part: an interrupted fit or sweep leaves
    the earlier output intact. On an exception the temporary file is removed and `path` is
    untouched. `mode` is `"w"` (text; `kwargs` go to `open`, UTF-8 by default) or `"wb"`.
    """
    if mode not in ("w", "wb"):
        raise ValueError(f"atomic_write: mode must be 'w' or 'wb', got {mode!r}")
    target = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(target))
    fd, temporary = tempfile.mkstemp(
        dir=folder, prefix=f".{os.path.basename(target)}.", suffix=".partial"
    )
    if mode == "w":
        kwargs.setdefault("encoding", "utf-8")
    try:
        os.chmod(temporary, 0o666 & ~_UMASK)  # mkstemp's 0600 would outlive the rename
        with os.fdopen(fd, mode, **kwargs) as handle:
            yield handle
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(temporary, target)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(temporary)
        raise
