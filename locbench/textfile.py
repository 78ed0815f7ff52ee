"""Text inputs, read one way everywhere: lines as the file has them, numbers read once.

Every text file locbench reads goes through :func:`iter_lines` and its numeric fields
through :func:`parse_number`, so the same mistake gives the same one-line error, naming
the file and the line, whichever reader meets it. The rules (line ends, encoding,
streaming, ``MAX_LINE_BYTES``, regular files only, ``MAX_ABS``) and why: docs/datasets.md,
"Text files".
"""

from __future__ import annotations

import difflib
import functools
import math
import os
import stat
from collections.abc import Iterable, Iterator
from pathlib import Path

import numpy as np

from locbench.errors import DatasetError

MAX_ABS = 1e12  # the largest magnitude a number of an input file may have
# difflib's ratio a suggestion needs: "chess/seq-05/frame-000013.color.png" and
# "seq-05/frame-000013.png" are 0.91 and 0.88 like "seq-05/frame-000013.color.png",
# and a name that shares little more than its extension stays below it.
SUGGEST_CUTOFF = 0.6
SUGGEST_SCAN = 20_000  # names compared in full; above, only those of the same stem
_BOM = b"\xef\xbb\xbf"
# The longest line read: a COLMAP images.txt POINTS2D line of 500,000 points fits, and
# memory stays bounded whatever the file.
MAX_LINE_BYTES = 16 * 2**20
_KINDS = (
    (stat.S_ISFIFO, "a pipe (FIFO)"),
    (stat.S_ISCHR, "a character device"),
    (stat.S_ISBLK, "a block device"),
    (stat.S_ISSOCK, "a socket"),
)


def check_not_special(path: Path, what: str) -> None:
    """A DatasetError when ``path`` is a pipe, FIFO, device or socket (``os.stat``, no
    ``open``: nothing blocks and nothing is read): ``{path}: {what} is a pipe (FIFO),
    not a regular file (save it to a file and give that)``. A regular file, a folder or
    a path that does not stat passes (their readers name what is wrong)."""
    try:
        mode = os.stat(path).st_mode
    except (OSError, ValueError):
        return
    if not (stat.S_ISREG(mode) or stat.S_ISDIR(mode)):
        raise _special(path, what, mode)


def _special(path: Path, what: str, mode: int) -> DatasetError:
    """The error for a file that is neither regular nor a folder, naming its kind."""
    kind = next((kind for test, kind in _KINDS if test(mode)), "a special file")
    return DatasetError(
        f"{path}: {what} is {kind}, not a regular file (save it to a file and give that)"
    )


def iter_lines(path: Path, what: str) -> Iterator[tuple[int, str]]:
    """``(line number, text)`` of every line of a UTF-8 text file, streamed.

    Line numbers are 1-based and count ``\\n`` only; the text excludes the line end
    (``\\n`` or ``\\r\\n``). A byte-order mark at the start is dropped.

    Args:
        path: the file.
        what: how messages call the file (e.g. ``"split file"``).
    Raises:
        DatasetError: ``{path}: {what} is missing`` / ``is a folder, not a file`` /
            ``is a pipe (FIFO), not a regular file ...`` (or a device, a socket) /
            ``cannot read {what} (reason)``, or naming ``{path}:{line}`` for a line that
            does not decode, holds a NUL byte or is longer than ``MAX_LINE_BYTES``.
    """
    path = Path(path)
    try:  # non-blocking: a FIFO without a writer opens at once, to be refused below
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK)
    except FileNotFoundError:
        raise DatasetError(f"{path}: {what} is missing") from None
    except OSError as exc:
        raise DatasetError(f"{path}: cannot read {what} ({exc.strerror or exc})") from None
    mode = os.fstat(fd).st_mode
    if not stat.S_ISREG(mode):
        os.close(fd)
        if stat.S_ISDIR(mode):
            raise DatasetError(f"{path}: {what} is a folder, not a file")
        raise _special(path, what, mode)
    with open(fd, "rb") as handle:  # binary lines end at b"\n" only
        number = 0
        lines = iter(functools.partial(handle.readline, MAX_LINE_BYTES + 1), b"")
        try:
            for number, raw in enumerate(lines, 1):  # noqa: B007 (number is read after an error)
                if len(raw) > MAX_LINE_BYTES and not raw.endswith(b"\n"):
                    raise DatasetError(
                        f"{path}:{number}: {what} has a line longer than "
                        f"{MAX_LINE_BYTES // 2**20} MiB (no line end in it): not a text file "
                        "of this kind"
                    )
                if number == 1 and raw.startswith(_BOM):
                    raw = raw[len(_BOM) :]
                if raw.endswith(b"\n"):
                    raw = raw[:-2] if raw.endswith(b"\r\n") else raw[:-1]
                try:
                    text = raw.decode("utf-8")
                except UnicodeDecodeError as exc:
                    raise DatasetError(
                        f"{path}:{number}: {what} is not UTF-8 text (byte {exc.start + 1} of the "
                        f"line is {raw[exc.start : exc.start + 1]!r})"
                    ) from None
                if "\0" in text:
                    raise DatasetError(
                        f"{path}:{number}: {what} holds a NUL byte (byte "
                        f"{raw.index(0) + 1} of the line)"
                    )
                yield number, text
        except OSError as exc:  # e.g. an I/O error mid-file
            raise DatasetError(
                f"{path}:{number + 1}: cannot read {what} ({exc.strerror or exc})"
            ) from None


def parse_number(text: str, where: str, what: str = "value") -> float:
    """A numeric field as a float; a DatasetError names ``where`` (``file:line``).

    Refused: anything ``float`` does not read, ``_`` digit separators and non-ASCII
    digits (which ``float`` accepts), NaN, infinities, and magnitudes above
    ``MAX_ABS`` (1e12).
    """
    try:
        value = float(text)
    except ValueError:
        value = None
    if value is None or "_" in text or not text.isascii():
        raise DatasetError(f"{where}: {what} {text!r} is not a number")
    if not math.isfinite(value):
        raise DatasetError(f"{where}: {what} {text!r} is not a finite number")
    if abs(value) > MAX_ABS:
        raise DatasetError(
            f"{where}: {what} {text} is beyond ±{MAX_ABS:g} (no real scene or camera has it)"
        )
    return value


def parse_numbers(fields: list[str], where: str, what: str = "value") -> np.ndarray:
    """The fields (:func:`parse_number` each) as a float64 array of the same length."""
    return np.array([parse_number(field, where, what) for field in fields], dtype=np.float64)


def parse_int(text: str, where: str, what: str = "value") -> int:
    """An integer field: ASCII digits with an optional sign, no ``_``; a DatasetError
    names ``where``."""
    body = text[1:] if text[:1] in "+-" else text
    if not (body.isascii() and body.isdigit()):
        raise DatasetError(f"{where}: {what} {text!r} is not an integer")
    return int(text)


def closest_name(name: str, known: Iterable[str]) -> str | None:
    """The name of ``known`` most like ``name`` (:func:`difflib.get_close_matches`,
    ratio at least ``SUGGEST_CUTOFF``), or None when none is close.

    Beyond ``SUGGEST_SCAN`` names, only those with the same file stem (the file name up
    to its first ``.``, invisible characters dropped: ``frame-000013``) are compared:
    difflib takes ~20 µs a name, a minute for a million-query scene's names."""
    candidates = list(known)
    if len(candidates) > SUGGEST_SCAN:
        stem = _stem(name)
        candidates = [k for k in candidates if _stem(k) == stem]
    matches = difflib.get_close_matches(name, candidates, n=1, cutoff=SUGGEST_CUTOFF)
    return matches[0] if matches else None


def _stem(name: str) -> str:
    """A name's file name up to its first ``.``, without invisible characters."""
    visible = "".join(c for c in name if c.isprintable() and not c.isspace())
    return visible.rsplit("/", 1)[-1].split(".", 1)[0]


def unknown_name(where: str, name: str, what: str, known: Iterable[str]) -> str:
    """The one-line message for a name that matches nothing it should:
    ``{where}: {name!r} {what}; the closest is {closest!r}``.

    The name is shown with ``repr``, so an invisible character (a zero-width space, a
    byte-order mark, a non-breaking space inside the name) shows as its escape. Every
    reader that matches names (results files, pseudo ground truth) words it this way.

    Args:
        where: ``file:line``.
        name: the name as the file writes it.
        what: what it is not, e.g. ``"is not a test query of KingsCollege"``.
        known: the names it could have been.
    """
    closest = closest_name(name, known)
    hint = f"; the closest is {closest!r}" if closest is not None else ""
    return f"{where}: {name!r} {what}{hint}"
