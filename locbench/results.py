"""Pose files in the format of hloc and the long-term visual localization benchmark.

One line per image: ``name qw qx qy qz tx ty tz``, the ``cam_from_world`` pose
(``x_cam = R(q) x_world + t``, quaternion w first), optionally followed by extra
numeric columns (the pseudo ground truth of Brachmann et al. adds the focal length
``f``). Blank lines and lines starting with ``#`` are skipped. Lines and numbers are
read as every input is (:mod:`locbench.textfile`): UTF-8 with or without a byte-order
mark, ``\\n`` or ``\\r\\n`` line ends, and the file is streamed. This one reader
serves ``locbench evaluate``, the ``poses.txt`` every job exports, and the 7-Scenes
pseudo ground truth, so all three give the same error for the same mistake.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from locbench.errors import DatasetError
from locbench.geometry import Pose
from locbench.textfile import iter_lines, parse_numbers

log = logging.getLogger(__name__)

POSE_COLUMNS = ("qw", "qx", "qy", "qz", "tx", "ty", "tz")
UNIT_TOLERANCE = 1e-3  # a quaternion farther than this from unit length gets a warning
_EXACT = 1e-12  # closer than this to unit length counts as unit: no rounding added


def unit_quat(q_wxyz: np.ndarray) -> np.ndarray:
    """The quaternion (4,) scaled to unit length and flipped to w >= 0.

    Idempotent to the bit: a quaternion already within 1e-12 of unit length is not
    rescaled, so a pose written at full precision and read back is the same pose.
    """
    q = np.asarray(q_wxyz, dtype=np.float64).reshape(4)
    norm = float(np.linalg.norm(q))
    if abs(norm - 1.0) > _EXACT:
        q = q / norm
    return -q if q[0] < 0 else q


@dataclass(frozen=True, eq=False, slots=True)
class PoseLine:
    """One line of a pose file.

    Attributes:
        name: the image name as written (e.g. ``seq1/frame00001.png``).
        quat: world-to-camera quaternion (w, x, y, z), unit (:func:`unit_quat`).
        t: translation (3,), metres, ``x_cam = R(q) x_world + t``.
        line: 1-based line number in the file.
        extra: the extra columns' values, in the order they were asked for.
    """

    name: str
    quat: np.ndarray
    t: np.ndarray
    line: int
    extra: tuple[float, ...] = ()

    @property
    def cam_from_world(self) -> Pose:
        return Pose.from_quat_t(self.quat, self.t)


def parse_values(fields: list[str], where: str) -> np.ndarray:
    """The numeric columns of a pose line as floats (:func:`locbench.textfile.parse_number`:
    finite, no ``_``, at most 1e12 in magnitude); a DatasetError names ``where``
    (``file:line``)."""
    return parse_numbers(fields, where, "pose value")


def quat_norm(quat: np.ndarray, where: str) -> float:
    """The norm of a pose line's quaternion; a DatasetError for a zero one."""
    norm = float(np.linalg.norm(quat))
    if norm < 1e-8:
        raise DatasetError(f"{where}: zero quaternion")
    return norm


def iter_pose_file(
    path: Path, *, extra_columns: tuple[str, ...] = (), what: str = "results file"
) -> Iterator[PoseLine]:
    """Every pose of a pose file, in file order, streamed: a line is checked as it is
    read, so the first bad line is reported without reading the rest of the file.

    Args:
        path: the file.
        extra_columns: names of the numeric columns after ``tz`` (e.g. ``("f",)``).
        what: how messages call the file.
    Raises:
        DatasetError: naming the file and line, for a missing or unreadable file,
            a wrong column count, a value that is not a finite number (or beyond
            1e12), a zero quaternion, or a name listed twice.
    """
    path = Path(path)
    layout = " ".join(("name", *POSE_COLUMNS, *extra_columns))
    seen: dict[str, int] = {}
    for number, line in iter_lines(path, what):
        fields = line.split()
        if not fields or fields[0].startswith("#"):
            continue
        where = f"{path}:{number}"
        if len(fields) != 1 + len(POSE_COLUMNS) + len(extra_columns):
            raise DatasetError(f"{where}: expected {layout!r}, got {len(fields)} columns")
        values = parse_values(fields[1:], where)
        name = fields[0]
        if name in seen:
            raise DatasetError(f"{where}: {name} is already listed at line {seen[name]}")
        seen[name] = number
        quat, translation = values[:4], values[4:7]
        norm = quat_norm(quat, where)
        if abs(norm - 1.0) > UNIT_TOLERANCE:
            log.warning("%s: quaternion norm %.6g is not 1; normalized", where, norm)
        extra = tuple(float(v) for v in values[7:])
        yield PoseLine(name, unit_quat(quat), translation, number, extra)


def read_pose_file(
    path: Path, *, extra_columns: tuple[str, ...] = (), what: str = "results file"
) -> list[PoseLine]:
    """Every pose of a pose file, in file order (:func:`iter_pose_file`, as a list)."""
    return list(iter_pose_file(path, extra_columns=extra_columns, what=what))


def format_pose_lines(poses: Iterable[tuple[str, np.ndarray, np.ndarray]]) -> str:
    """A pose file's text from ``(name, q_wxyz (4,), t (3,))``, full precision."""
    rows = []
    for name, quat, translation in poses:
        values = np.r_[np.asarray(quat, dtype=np.float64), np.asarray(translation, np.float64)]
        rows.append(name + " " + " ".join(f"{v:.17g}" for v in values))
    return "".join(row + "\n" for row in rows)
