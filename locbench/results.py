"""Pose files in the format of hloc and the long-term visual localization benchmark,
and the one door through which every results format enters ``locbench evaluate``.

One line per image, ``name qw qx qy qz tx ty tz`` (``cam_from_world``), read as every
input is (:mod:`locbench.textfile`): :func:`iter_pose_file` serves ``locbench
evaluate``, the ``poses.txt`` every job exports and the 7-Scenes pseudo ground truth.
Other formats (:data:`RESULT_FORMATS`) are read by their own modules, imported only when
asked for (:func:`results_reader`); :func:`detect_format` tells them apart by content.
The format's rules: docs/scoring.md.
"""

from __future__ import annotations

import importlib
import logging
import re
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from locbench.errors import ConfigError, DatasetError
from locbench.geometry import Pose
from locbench.textfile import check_not_special, iter_lines, parse_numbers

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
        where: the file (and line, or image id) that gives the pose, for messages, when
            it is not the results file itself at ``line`` (a file inside a results
            folder: a COLMAP model's ``images.txt``, a kapture's ``trajectories.txt``).
    """

    name: str
    quat: np.ndarray
    t: np.ndarray
    line: int
    extra: tuple[float, ...] = ()
    where: str = ""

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
    path: Path,
    *,
    extra_columns: tuple[str, ...] = (),
    what: str = "results file",
    ignore_trailing: bool = False,
) -> Iterator[PoseLine]:
    """Every pose of a pose file, in file order, streamed: a line is checked as it is
    read, so the first bad line is reported without reading the rest of the file.

    Args:
        path: the file.
        extra_columns: names of the numeric columns after ``tz`` (e.g. ``("f",)``).
        what: how messages call the file.
        ignore_trailing: columns after the layout's are ignored, unread, as the reader
            of Brachmann et al.'s estimate files does (visloc_pseudo_gt_limitations,
            ``evaluation_util.read_pose_data``: columns 1-8), with one warning per file
            naming how many; else they are an error.
    Raises:
        DatasetError: naming the file and line, for a missing or unreadable file,
            a wrong column count (too few, or too many without ``ignore_trailing``),
            a value that is not a finite number (or beyond 1e12), a zero quaternion,
            or a name listed twice.
    """
    path = Path(path)
    layout = " ".join(("name", *POSE_COLUMNS, *extra_columns))
    expected = 1 + len(POSE_COLUMNS) + len(extra_columns)
    seen: dict[str, int] = {}
    warned = False
    for number, line in iter_lines(path, what):
        fields = line.split()
        if not fields or fields[0].startswith("#"):
            continue
        where = f"{path}:{number}"
        if len(fields) > expected and ignore_trailing:
            if not warned:
                extra = len(fields) - expected
                log.warning(
                    "%s: %d column(s) after %r ignored (only columns 1-%d are read)",
                    where,
                    extra,
                    layout,
                    expected,
                )
                warned = True
            fields = fields[:expected]
        if len(fields) != expected:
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


def iter_hloc_results(path: Path) -> Iterator[PoseLine]:
    """An hloc results file, streamed: ``name qw qx qy qz tx ty tz`` per line, trailing
    columns ignored with one warning (:func:`iter_pose_file` with ``ignore_trailing``)."""
    return iter_pose_file(path, ignore_trailing=True)


def format_pose_lines(poses: Iterable[tuple[str, np.ndarray, np.ndarray]]) -> str:
    """A pose file's text from ``(name, q_wxyz (4,), t (3,))``, full precision."""
    rows = []
    for name, quat, translation in poses:
        values = np.r_[np.asarray(quat, dtype=np.float64), np.asarray(translation, np.float64)]
        rows.append(name + " " + " ".join(f"{v:.17g}" for v in values))
    return "".join(row + "\n" for row in rows)


# format -> "module:function" of its reader, ``reader(path) -> poses`` (PoseLine in the
# file's order; ``line`` is the pose's 1-based line in its text file, 0 in a binary
# model). Imported on first use: kapture is an optional dependency.
RESULT_FORMATS: dict[str, str] = {
    "hloc": "locbench.results:iter_hloc_results",
    "kapture": "locbench.datasets.kapture:read_kapture_results",
    "colmap": "locbench.datasets.colmap:read_colmap_results",
}
# kapture's own header (kapture/io/csv.py, KAPTURE_FORMAT_PARSING_RE), the first line
# of every file kapture writes: "# kapture format: 1.0"
_KAPTURE_HEADER = re.compile(r"#\s*kapture format\s*:\s*\d+\.\d+")
# the headers COLMAP writes atop its text model files
_COLMAP_HEADERS = ("# Image list with two lines of data per image", "# Camera list with one line")
_COLMAP_FILES = ("cameras", "images")
_HEAD_LINES = 50  # lines read to tell a text file's format


def results_reader(fmt: str) -> Callable[[Path], Iterable[PoseLine]]:
    """The reader of results format ``fmt`` (a key of :data:`RESULT_FORMATS`), imported.

    Raises:
        ConfigError: an unknown format, or one whose module or the package it needs is
            not installed (one line naming ``--format`` and what is missing).
    """
    if fmt not in RESULT_FORMATS:
        raise ConfigError(
            f"option --format: unknown results format {fmt!r} (known: {', '.join(RESULT_FORMATS)})"
        )
    module_name, function = RESULT_FORMATS[fmt].split(":")
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        missing = exc.name or module_name
        if module_name == missing or module_name.startswith(missing + "."):
            raise ConfigError(
                f"option --format {fmt}: this locbench has no {fmt} reader ({module_name} "
                "is not installed)"
            ) from None
        raise ConfigError(
            f"option --format {fmt}: the {fmt} reader needs the Python package {missing!r}, "
            f"which is not installed (pip install 'locbench[{fmt}]')"
        ) from None
    reader = getattr(module, function, None)
    if reader is None:
        raise ConfigError(f"option --format {fmt}: {module_name} has no {function}()")
    return reader


def check_source(path: Path) -> None:
    """A results source every reader can read, checked before any reads it.

    Raises:
        DatasetError: a pipe, FIFO or device (:func:`locbench.textfile.check_not_special`:
            it gives its bytes once, and every source is read more than once: its format
            told, its poses read, its digest taken), or an empty file (no pose at all is
            a file not written, not a method that failed every query).
    """
    path = Path(path)
    check_not_special(path, "results file")
    if path.is_file() and path.stat().st_size == 0:
        raise DatasetError(f"{path}: results file is empty")


def detect_format(path: Path) -> str:
    """The results format of ``path``, a key of :data:`RESULT_FORMATS`, by its content.

    - ``colmap``: a folder holding a COLMAP model (``cameras`` and ``images``, ``.bin``
      or ``.txt``; in the folder, ``sparse/0`` or ``sparse``, as COLMAP projects keep
      it), or one of those files itself (a ``.bin`` by its name, a ``.txt`` by the
      header COLMAP writes).
    - ``kapture``: a kapture folder (``sensors/trajectories.txt``, or a ``sensors``
      folder given itself: ``trajectories.txt`` beside ``records_camera.txt``), or a
      file whose first line is kapture's
      ``# kapture format: 1.x`` header or whose first data line is kapture's
      comma-separated ``timestamp, device_id, qw, qx, qy, qz, tx, ty, tz``.
    - ``hloc``: any other file (its reader then says what is wrong with it).

    Raises:
        DatasetError: ``path`` is missing, or is a folder of neither kind.
    """
    path = Path(path)
    if path.is_dir():
        if any(_colmap_model(folder) for folder in (path, path / "sparse" / "0", path / "sparse")):
            return "colmap"
        if (path / "sensors" / "trajectories.txt").is_file() or (
            (path / "trajectories.txt").is_file() and (path / "records_camera.txt").is_file()
        ):
            return "kapture"
        raise DatasetError(
            f"{path}: a folder, but neither a COLMAP model (cameras and images, .bin or "
            ".txt, in it, sparse/0 or sparse) nor a kapture (sensors/trajectories.txt); "
            "give a results file, or --format"
        )
    if not path.exists():
        raise DatasetError(f"{path}: results file is missing")
    if path.suffix == ".bin" and path.stem in _COLMAP_FILES:
        return "colmap"
    try:
        for number, line in iter_lines(path, "results file"):
            text = line.strip()
            if number == 1 and _KAPTURE_HEADER.match(text):
                return "kapture"
            if text.startswith(_COLMAP_HEADERS):
                return "colmap"
            if text and not text.startswith("#"):
                # kapture separates by commas (and spaces); hloc by spaces only
                return "kapture" if len(re.split(r"\s*,\s*", text)) == 9 else "hloc"
            if number >= _HEAD_LINES:
                break
    except DatasetError:
        pass  # not text: the hloc reader names the line
    return "hloc"


def _colmap_model(folder: Path) -> bool:
    """True if ``folder`` holds a COLMAP model's ``cameras`` and ``images`` files."""
    return any(
        all((folder / f"{name}{suffix}").is_file() for name in _COLMAP_FILES)
        for suffix in (".bin", ".txt")
    )
