"""kapture (NAVER LABS Europe) scenes, results files and the kapture export of a job.

A scene folder holds two kaptures, ``mapping/`` (training) and ``query/`` (test; another
query kapture beside them is the scene ``NAME@KAPTURE``); the files' fields, the pose
and rig conventions and the rules: docs/datasets.md, "kapture". Loading a scene needs
the ``kapture`` package (``pip install 'locbench[kapture]'``); the results reader and
the job export (:func:`kapture_export`) are plain text and need it not.
"""

from __future__ import annotations

import logging
import math
import re
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import ModuleType
from typing import TYPE_CHECKING

import numpy as np

from locbench.cameras import Camera, camera_from_colmap
from locbench.datasets.base import (
    Dataset,
    Frame,
    Scene,
    Sequence,
    check_inside,
    file_problem,
    image_size,
    list_folder,
    natural_key,
)
from locbench.errors import DatasetError, LocbenchError
from locbench.geometry import Pose
from locbench.results import UNIT_TOLERANCE, PoseLine, quat_norm, unit_quat
from locbench.textfile import iter_lines, parse_int, parse_numbers

if TYPE_CHECKING:  # the extra: imported by the loader only, when it runs
    import kapture as kapture_package

log = logging.getLogger(__name__)

MAPPING, QUERY = "mapping", "query"
SEPARATOR = "@"  # scene@query-kapture
SENSORS_DIR = "sensors"
SENSORS_FILE, RECORDS_FILE = "sensors.txt", "records_camera.txt"
TRAJECTORIES_FILE, RIGS_FILE = "trajectories.txt", "rigs.txt"
RECORDS_DATA = "records_data"
FORMAT_HEADER = "# kapture format: 1.1"  # what kapture 1.1 writes (and reads up to)
SUPPORTED_VERSION = 1.1
INSTALL_HINT = "pip install 'locbench[kapture]'"

# kapture's camera types (kapture.CameraType) and their parameter counts after
# width and height: the export writes a locbench camera under its own model name when
# kapture knows it, else as UNKNOWN_CAMERA (width and height only).
KAPTURE_CAMERA_PARAMS = {
    "SIMPLE_PINHOLE": 3,
    "PINHOLE": 4,
    "SIMPLE_RADIAL": 4,
    "RADIAL": 5,
    "OPENCV": 8,
    "OPENCV_FISHEYE": 8,
    "FULL_OPENCV": 12,
    "FOV": 5,
    "SIMPLE_RADIAL_FISHEYE": 4,
    "RADIAL_FISHEYE": 5,
    "THIN_PRISM_FISHEYE": 12,
}


def import_kapture() -> ModuleType:
    """The ``kapture`` package; a LocbenchError names the extra that installs it."""
    try:
        import kapture
    except ImportError as exc:
        if exc.name not in (None, "kapture"):  # installed, but a dependency of it is not
            raise LocbenchError(
                f"the kapture package does not import ({exc}): {INSTALL_HINT}"
            ) from None
        raise LocbenchError(
            f"the kapture dataset needs the kapture package: {INSTALL_HINT}"
        ) from None
    return kapture


# --- kapture's CSV, line by line ------------------------------------------------------


@dataclass(frozen=True)
class Row:
    """One data line of a kapture CSV file: its fields (stripped) and where it is."""

    fields: list[str]
    path: Path
    line: int

    @property
    def where(self) -> str:
        return f"{self.path}:{self.line}"


def iter_rows(path: Path, what: str, columns: str, count: int | None = None) -> Iterator[Row]:
    """The data lines of a kapture CSV file, split as kapture's ``table_from_file``
    splits them (``#`` lines and blank lines skipped, comma-separated, fields stripped).

    Args:
        columns: the layout, for messages (e.g. ``"timestamp, device_id, image_path"``).
        count: the number of fields a line must have (None: at least the layout's).
    """
    need = sum(1 for c in columns.split(",") if not c.strip().startswith("["))
    for number, line in iter_lines(path, what):
        if not line.strip() or line.startswith("#"):
            continue
        fields = [f.strip() for f in line.split(",")]
        if (count is not None and len(fields) != count) or len(fields) < need:
            raise DatasetError(
                f"{path}:{number}: expected {count or f'at least {need}'} comma-separated "
                f"fields '{columns}', got {len(fields)}"
            )
        yield Row(fields, Path(path), number)


def check_version(path: Path) -> None:
    """A ``# kapture format: X.Y`` first line above what this reader knows is refused
    (a file without one is read: kapture's own tools write it, others may not)."""
    lines = iter_lines(path, "sensors file")
    first = next(lines, None)
    lines.close()
    match = first and re.match(r"#\s*kapture format\s*:\s*(\S+)", first[1])
    if not match:
        return
    try:
        version = float(match.group(1))
    except ValueError:
        version = math.inf
    if not version <= SUPPORTED_VERSION:
        raise DatasetError(
            f"{path}:1: kapture format {match.group(1)} is newer than {SUPPORTED_VERSION} "
            "(the version this reader knows)"
        )


def parse_quat_t(fields: list[str], where: str) -> tuple[np.ndarray, np.ndarray]:
    """``qw, qx, qy, qz, tx, ty, tz`` as (unit quaternion (4,), t (3,)); both parts must
    be given (kapture allows empty ones, which no frame can be scored against)."""
    if any(f == "" for f in fields):
        raise DatasetError(f"{where}: the pose lacks its rotation or translation (empty field)")
    values = parse_numbers(fields, where, "pose value")
    quat = values[:4]
    norm = quat_norm(quat, where)
    if abs(norm - 1.0) > UNIT_TOLERANCE:
        log.warning("%s: quaternion norm %.6g is not 1; normalized", where, norm)
    return unit_quat(quat), values[4:7]


def parse_pose(fields: list[str], where: str) -> Pose:
    """:func:`parse_quat_t` as a Pose."""
    return Pose.from_quat_t(*parse_quat_t(fields, where))


@dataclass
class Record:
    """One line of ``records_camera.txt``."""

    timestamp: int
    sensor: str
    name: str
    line: int


@dataclass
class Kapture:
    """The parts of one kapture that locbench uses.

    Attributes:
        folder: the kapture folder (holding ``sensors/``).
        cameras: camera sensor id -> (camera, its sensors.txt line).
        records: camera records in file order.
        poses: (timestamp, camera id) -> (cam_from_world, the trajectories.txt line).
    """

    folder: Path
    cameras: dict[str, tuple[Camera, int]] = field(default_factory=dict)
    records: list[Record] = field(default_factory=list)
    poses: dict[tuple[int, str], tuple[Pose, int]] = field(default_factory=dict)

    def file(self, name: str) -> Path:
        return self.folder / SENSORS_DIR / name


def read_sensors(path: Path) -> dict[str, tuple[Camera, int]]:
    """Camera sensors of ``sensors.txt``: id -> (camera, line). A repeated id names both
    lines; a model locbench lacks names the model, the sensor and the line."""
    kapture = import_kapture()
    check_version(path)
    cameras: dict[str, tuple[Camera, int]] = {}
    seen: dict[str, int] = {}
    layout = "sensor_id, name, sensor_type, [sensor_params]+"
    for row in iter_rows(path, "sensors file", layout):
        sensor_id, _, sensor_type, *params = row.fields
        if not sensor_id:
            raise DatasetError(f"{row.where}: empty sensor id")
        if sensor_id in seen:
            raise DatasetError(
                f"{row.where}: sensor {sensor_id} is already defined at line {seen[sensor_id]}"
            )
        seen[sensor_id] = row.line
        if sensor_type != "camera":
            continue  # depth, lidar, wifi...: not used
        if len(params) < 3:
            raise DatasetError(
                f"{row.where}: camera {sensor_id}: expected 'MODEL, width, height, params...'"
            )
        model, width, height, *values = params
        w = parse_int(width, row.where, "image width")
        h = parse_int(height, row.where, "image height")
        if w < 1 or h < 1:
            raise DatasetError(f"{row.where}: camera {sensor_id}: image size {w}x{h}")
        numbers = parse_numbers(values, row.where, "camera parameter")
        try:  # kapture's own definition of the camera: its model names and counts
            kapture.create_sensor(sensor_type, params, row.fields[1] or None)
        except (AssertionError, KeyError, ValueError, TypeError):
            known = ", ".join(t.name for t in kapture.CameraType)
            raise DatasetError(
                f"{row.where}: camera {sensor_id}: kapture has no camera model {model} with "
                f"{len(values)} parameters (its models: {known})"
            ) from None
        try:
            camera = camera_from_colmap(model, w, h, list(numbers))
        except (ValueError, TypeError) as exc:
            raise DatasetError(
                f"{row.where}: camera {sensor_id} of model {model} in {path.name}: {exc}"
            ) from None
        cameras[sensor_id] = (camera, row.line)
    return cameras


def read_records(path: Path, sensors: Mapping[str, object] | None) -> list[Record]:
    """``records_camera.txt``: every record, in file order. A repeated (timestamp,
    sensor) or image path names both lines; a sensor ``sensors`` lacks (when given)
    names the line."""
    records, keys, names = [], {}, {}
    for row in iter_rows(path, "camera records file", "timestamp, device_id, image_path", 3):
        stamp, sensor, name = row.fields
        timestamp = parse_int(stamp, row.where, "timestamp")
        if not name:
            raise DatasetError(f"{row.where}: empty image path")
        check_inside(name, row.where, RECORDS_DATA + "/")
        if sensors is not None and sensor not in sensors:
            raise DatasetError(
                f"{row.where}: camera {sensor!r} is not a camera of {path.parent / SENSORS_FILE}"
            )
        key = (timestamp, sensor)
        if key in keys:
            raise DatasetError(
                f"{row.where}: timestamp {timestamp} of camera {sensor} is already recorded "
                f"at line {keys[key]}"
            )
        if name in names:
            raise DatasetError(f"{row.where}: {name} is already recorded at line {names[name]}")
        keys[key], names[name] = row.line, row.line
        records.append(Record(timestamp, sensor, name, row.line))
    return records


def read_trajectories(path: Path) -> dict[tuple[int, str], tuple[np.ndarray, np.ndarray, int]]:
    """``trajectories.txt``: (timestamp, device) -> (q_wxyz, t, line) of device_from_world."""
    poses: dict[tuple[int, str], tuple[np.ndarray, np.ndarray, int]] = {}
    layout = "timestamp, device_id, qw, qx, qy, qz, tx, ty, tz"
    for row in iter_rows(path, "trajectories file", layout, 9):
        timestamp = parse_int(row.fields[0], row.where, "timestamp")
        key = (timestamp, row.fields[1])
        if key in poses:
            raise DatasetError(
                f"{row.where}: timestamp {timestamp} of device {row.fields[1]} already has a "
                f"pose at line {poses[key][2]}"
            )
        poses[key] = (*parse_quat_t(row.fields[2:], row.where), row.line)
    return poses


def read_rigs(path: Path) -> dict[str, dict[str, Pose]]:
    """``rigs.txt``: rig id -> {sensor id: sensor_from_rig}."""
    rigs: dict[str, dict[str, Pose]] = {}
    lines: dict[tuple[str, str], int] = {}
    layout = "rig_id, sensor_id, qw, qx, qy, qz, tx, ty, tz"
    for row in iter_rows(path, "rigs file", layout, 9):
        rig, sensor = row.fields[:2]
        if (rig, sensor) in lines:
            raise DatasetError(
                f"{row.where}: sensor {sensor} of rig {rig} is already placed at line "
                f"{lines[rig, sensor]}"
            )
        lines[rig, sensor] = row.line
        rigs.setdefault(rig, {})[sensor] = parse_pose(row.fields[2:], row.where)
    return rigs


def note_pose(
    seen: dict[tuple[int, str], tuple[int, str]],
    key: tuple[int, str],
    device: str,
    line: int,
    path: Path,
) -> None:
    """Record that line ``line`` of the trajectories file ``path`` gives camera
    ``key[1]`` its pose at timestamp ``key[0]``, through ``device`` (the camera itself or
    a rig holding it); a camera given a pose twice at one timestamp (its own and its
    rig's, or two rigs') is a DatasetError naming both lines, as no pose may win."""

    def via(device: str) -> str:
        return "" if device == key[1] else f" through rig {device}"

    if key in seen:
        first, first_device = seen[key]
        raise DatasetError(
            f"{path}:{line}: timestamp {key[0]} gives camera {key[1]} a pose{via(device)}, "
            f"and line {first} gives it one{via(first_device)}: a pose given twice"
        )
    seen[key] = (line, device)


def camera_poses(
    trajectories: Mapping[tuple[int, str], tuple[np.ndarray, np.ndarray, int]],
    rigs: Mapping[str, Mapping[str, Pose]],
    path: Path,
) -> dict[tuple[int, str], tuple[Pose, int]]:
    """Every camera's ``cam_from_world`` at each timestamp, with its line of the
    trajectories file ``path``: a rig's pose becomes the pose of each sensor on it
    (``sensor_from_rig @ rig_from_world``, kapture's ``rigs_remove``; one level of rigs).
    A camera posed both by its own line and through a rig at one timestamp is a
    DatasetError (:func:`note_pose`)."""
    out: dict[tuple[int, str], tuple[Pose, int]] = {}
    seen: dict[tuple[int, str], tuple[int, str]] = {}
    for (timestamp, device), (quat, t, line) in trajectories.items():
        device_from_world = Pose.from_quat_t(quat, t)
        if device not in rigs:
            note_pose(seen, (timestamp, device), device, line, path)
            out[timestamp, device] = (device_from_world, line)
            continue
        for sensor, sensor_from_rig in rigs[device].items():
            note_pose(seen, (timestamp, sensor), device, line, path)
            out[timestamp, sensor] = (sensor_from_rig @ device_from_world, line)
    return out


def read_kapture(folder: Path) -> Kapture:
    """One kapture folder's cameras, records and camera poses (see the module docstring)."""
    folder = Path(folder)
    sensors = folder / SENSORS_DIR
    out = Kapture(folder)
    out.cameras = read_sensors(sensors / SENSORS_FILE)
    out.records = read_records(sensors / RECORDS_FILE, out.cameras)
    trajectories = read_trajectories(sensors / TRAJECTORIES_FILE)
    rigs = read_rigs(sensors / RIGS_FILE) if (sensors / RIGS_FILE).exists() else {}
    out.poses = camera_poses(trajectories, rigs, sensors / TRAJECTORIES_FILE)
    if not out.records:
        raise DatasetError(f"{sensors / RECORDS_FILE}: no camera record")
    return out


def to_kapture_objects(data: Kapture) -> kapture_package.Kapture:
    """The kapture package's own ``Kapture`` (sensors, camera records, trajectories of
    cameras) holding ``data``: what kapture's tools would use."""
    kapture = import_kapture()
    sensors = kapture.Sensors()
    for sensor_id, (camera, _) in data.cameras.items():
        sensors[sensor_id] = kapture.create_sensor("camera", kapture_camera_fields(camera))
    records = kapture.RecordsCamera()
    for record in data.records:
        records[record.timestamp, record.sensor] = record.name
    trajectories = kapture.Trajectories()
    for (timestamp, sensor), (pose, _) in data.poses.items():
        if sensor in data.cameras:
            trajectories[timestamp, sensor] = kapture.PoseTransform(pose.quat, pose.t)
    return kapture.Kapture(sensors=sensors, records_camera=records, trajectories=trajectories)


# --- the dataset ---------------------------------------------------------------------------


class KaptureDataset(Dataset):
    """kapture scenes: every sub-folder of the root with a ``mapping/`` kapture and a
    query kapture beside it (``query/``: the scene ``NAME``; another: ``NAME@KAPTURE``)."""

    name = "kapture"
    description = "kapture scenes (mapping/ trains, query/ tests; NAME@KAPTURE: another query)"
    scale_from_user = True  # a model's scale is arbitrary unless the user says

    def scene_names(self, root: Path) -> list[str]:
        root = Path(root)
        if not root.is_dir():
            raise DatasetError(f"{root}: dataset root is not a folder")
        if _is_kapture(root / MAPPING):
            raise DatasetError(
                f"{root}: this is a scene folder; pass its parent as --root ({root.parent})"
            )
        names = []
        for folder in sorted(
            list_folder(root, "*", "dataset root"), key=lambda p: natural_key(p.name)
        ):
            if not _is_kapture(folder / MAPPING):
                continue
            for query in _query_kaptures(folder):
                names.append(folder.name if query == QUERY else f"{folder.name}{SEPARATOR}{query}")
        return names

    def scene_notes(self, root: Path, scene: str) -> list[str]:
        """A scene whose kaptures hold a rig: its cameras' poses are the rig's composed
        with ``rigs.txt``'s offsets (kapture's ``kapture_import_7scenes`` puts the colour
        camera on a rig at the depth-to-colour offset, so its ground truth is not the
        published ``.pose.txt``)."""
        files = _rig_files(root, scene)
        if not files:
            return []
        named = ", ".join(str(path) for path in files)
        return [
            f"{scene}: rig offsets apply (each camera's pose is its rig's composed with "
            f"sensor_from_rig of {named})"
        ]

    def default_scenes(self, found: list[str]) -> list[str]:
        # The query/ kaptures; others (query_night, a test set without poses) when named.
        plain = [name for name in found if SEPARATOR not in name]
        return plain or found

    def load_scene(self, root: Path, scene: str) -> Scene:
        import_kapture()  # before any file: the one-line hint when it is missing
        folder, mapping, test = _scene_folders(root, scene)
        if not (_is_kapture(mapping) and _is_kapture(test)):
            self.explain_unlisted_scene(root, scene)
            known = ", ".join(self.scene_names(root)) or "none"
            raise DatasetError(f"unknown scene {scene!r} under {root} (found: {known})")
        from locbench.datasets.cambridge import read_scene_info, scene_mask, scene_units

        info = read_scene_info(folder)  # the same optional locbench_scene.json
        metric, metres_per_unit = scene_units(info, folder)
        kaptures = {"train": read_kapture(mapping), "test": read_kapture(test)}
        _check_disjoint(kaptures["train"], kaptures["test"])
        mask = scene_mask(folder)
        sequences = {split: _sequences(data, mask) for split, data in kaptures.items()}
        return Scene(
            dataset=self.name,
            name=scene,
            root=folder,
            train=sequences["train"],
            test=sequences["test"],
            environment=info.get("environment", "outdoor"),
            extra={**info, "kapture_records": _record_keys(kaptures["test"])},
            metric=metric,
            metres_per_unit=metres_per_unit,
        )

    def explain_unlisted_scene(self, root: Path, scene: str) -> None:
        """A scene whose ``mapping/`` and query folders are there, one without
        ``sensors/sensors.txt``: a DatasetError naming that file."""
        _, mapping, test = _scene_folders(root, scene)
        if not (mapping.is_dir() and test.is_dir()):
            return
        for role, part in (("tests", test), ("trains", mapping)):
            path = part / SENSORS_DIR / SENSORS_FILE
            if not _is_kapture(part):
                raise DatasetError(
                    f"{path}: {file_problem(path)} (scene {scene!r} {role} on {part}, "
                    "a kapture that needs it)"
                )


def _rig_files(root: Path, scene: str) -> list[Path]:
    """The ``rigs.txt`` files of a scene's two kaptures that place a camera on a rig."""
    _, mapping, test = _scene_folders(root, scene)
    found = []
    for part in (mapping, test):
        path = part / SENSORS_DIR / RIGS_FILE
        if path.is_file() and read_rigs(path):
            found.append(path)
    return found


def _scene_folders(root: Path, scene: str) -> tuple[Path, Path, Path]:
    """(scene folder, its mapping kapture, its query kapture) of ``NAME[@KAPTURE]``."""
    folder_name, _, query = scene.partition(SEPARATOR)
    folder = Path(root) / folder_name
    return folder, folder / MAPPING, folder / (query or QUERY)


def _is_kapture(folder: Path) -> bool:
    """``folder`` holds ``sensors/sensors.txt``; a DatasetError where this user may not
    look (``Path.is_file`` would raise PermissionError)."""
    try:
        return (folder / SENSORS_DIR / SENSORS_FILE).is_file()
    except OSError as exc:
        raise DatasetError(f"{folder}: cannot be read ({exc.strerror or exc})") from None


def _query_kaptures(folder: Path) -> list[str]:
    """The query kaptures beside ``mapping/``: ``query`` first, then the others by name."""
    names = [
        p.name
        for p in list_folder(folder, "*", "scene folder")
        if p.name != MAPPING and _is_kapture(p)
    ]
    return sorted(names, key=lambda n: (n != QUERY, natural_key(n)))


def _check_disjoint(train: Kapture, test: Kapture) -> None:
    """An image path recorded in both kaptures is an error naming both lines: results
    files name frames by it."""
    lines = {record.name: record.line for record in train.records}
    for record in test.records:
        if record.name in lines:
            raise DatasetError(
                f"{test.file(RECORDS_FILE)}:{record.line}: image {record.name} is also recorded "
                f"in {train.file(RECORDS_FILE)}:{lines[record.name]} (mapping and query must "
                "not share an image name)"
            )


def _sequences(data: Kapture, mask: Path | None) -> tuple[Sequence, ...]:
    """One sequence per camera, its records in timestamp order; sequences in the order of
    their first timestamp. Every record needs a pose and an image of its camera's size."""
    records_file = data.file(RECORDS_FILE)
    groups: dict[str, list[tuple[int, Frame]]] = {}
    for record in data.records:
        where = f"{records_file}:{record.line}"
        posed = data.poses.get((record.timestamp, record.sensor))
        if posed is None:
            raise DatasetError(
                f"{where}: image {record.name} (timestamp {record.timestamp}, camera "
                f"{record.sensor}) has no pose in {data.file(TRAJECTORIES_FILE)}"
            )
        camera = data.cameras[record.sensor][0]
        path = data.folder / SENSORS_DIR / RECORDS_DATA / record.name
        problem = file_problem(path)
        if problem:
            raise DatasetError(f"{path}: image recorded at {where} {problem}")
        size = image_size(path)
        if size != (camera.width, camera.height):
            raise DatasetError(
                f"{path}: image is {size[0]}x{size[1]} but its camera {record.sensor} "
                f"({data.file(SENSORS_FILE)}:{data.cameras[record.sensor][1]}) is "
                f"{camera.width}x{camera.height}"
            )
        frame = Frame(record.name, path, posed[0], camera, mask_path=mask)
        groups.setdefault(record.sensor, []).append((record.timestamp, frame))
    ordered = []
    for sensor, frames in groups.items():
        frames.sort(key=lambda item: item[0])
        ordered.append((frames[0][0], natural_key(sensor), sensor, frames))
    ordered.sort(key=lambda item: item[:2])
    return tuple(
        Sequence(sensor, tuple(frame for _, frame in frames)) for *_, sensor, frames in ordered
    )


def _record_keys(data: Kapture) -> dict[str, tuple[int, str]]:
    """Image name -> (timestamp, camera id) of a query kapture: the export reuses them."""
    return {record.name: (record.timestamp, record.sensor) for record in data.records}


# --- results files ----------------------------------------------------------------------------


def read_kapture_results(path: Path) -> list[PoseLine]:
    """The poses of a kapture ``trajectories.txt`` (or of the kapture folder holding
    ``sensors/trajectories.txt``), named by the ``records_camera.txt`` beside it.

    One PoseLine per camera pose, in file order: ``name`` the image path as recorded,
    ``line`` the pose's line in ``trajectories.txt``. A rig's pose (``rigs.txt`` beside
    it) gives one per camera on the rig. Plain text: the kapture package is not needed.

    Raises:
        DatasetError: naming the file and line, for a bad line, a repeated pose (a
            camera's own and its rig's too), or a pose whose (timestamp, device) has no
            camera record.
    """
    path = Path(path)
    if path.is_dir():  # the kapture folder, or its sensors/ folder
        sensors = path / SENSORS_DIR if (path / SENSORS_DIR).is_dir() else path
        path = sensors / TRAJECTORIES_FILE
    folder = path.parent
    records = read_records(folder / RECORDS_FILE, None)
    by_key = {(r.timestamp, r.sensor): r.name for r in records}
    rigs = read_rigs(folder / RIGS_FILE) if (folder / RIGS_FILE).exists() else {}
    trajectories = read_trajectories(path)
    out = []
    seen: dict[tuple[int, str], tuple[int, str]] = {}
    for (timestamp, device), (quat, t, line) in trajectories.items():
        devices = list(rigs[device].items()) if device in rigs else [(device, None)]
        named = False
        for sensor, sensor_from_rig in devices:
            name = by_key.get((timestamp, sensor))
            if name is None:
                continue
            note_pose(seen, (timestamp, sensor), device, line, path)
            if sensor_from_rig is None:
                out.append(PoseLine(name, quat, t, line, where=f"{path}:{line}"))
            else:  # a camera on the rig
                placed = sensor_from_rig @ Pose.from_quat_t(quat, t)
                out.append(
                    PoseLine(name, placed.quat, placed.t.copy(), line, where=f"{path}:{line}")
                )
            named = True
        if not named:
            raise DatasetError(
                f"{path}:{line}: timestamp {timestamp} of device {device} has no image in "
                f"{folder / RECORDS_FILE}"
            )
    out.sort(key=lambda pose: pose.line)
    return out


# --- the export of a job's poses ----------------------------------------------------------


def kapture_camera_fields(camera: Camera) -> list[str]:
    """A locbench camera as kapture's ``MODEL, width, height, params...``: its own model
    when kapture knows it, the equidistant fisheye as OPENCV_FISHEYE with k1..k4 = 0
    (the same projection), else UNKNOWN_CAMERA (size only)."""
    model, params = camera.model, camera.params.tolist()
    if model == "FISHEYE" and len(params) == 4:
        model, params = "OPENCV_FISHEYE", [*params, 0.0, 0.0, 0.0, 0.0]
    if KAPTURE_CAMERA_PARAMS.get(model) != len(params):
        model, params = "UNKNOWN_CAMERA", []
    return [model, str(camera.width), str(camera.height), *(repr(float(p)) for p in params)]


def kapture_export(
    rows: Iterable[tuple[str, bool, np.ndarray, np.ndarray]],
    cameras: Mapping[str, Camera],
    keys: Mapping[str, tuple[int, str]] | None = None,
) -> dict[str, str]:
    """A job's poses as a kapture: ``{relative path: text}`` of ``sensors/sensors.txt``,
    ``sensors/records_camera.txt`` and ``sensors/trajectories.txt``.

    Args:
        rows: every test query in order: (image name, localized, q_wxyz (4,), t (3,)),
            ``cam_from_world`` (kapture's ``device_from_world``).
        cameras: image name -> its camera (one sensor per distinct camera).
        keys: image name -> (timestamp, camera id) of a kapture scene, kept so the
            export lines up with its query kapture; otherwise the timestamp is the
            query's index and the cameras are ``cam0``, ``cam1``, ...
    Every query is recorded; only the localized ones get a trajectory line.

    Raises:
        ValueError: an image name that kapture's CSV cannot hold (a comma, a line end,
            or whitespace at either end, which its reader strips).
    """
    sensors: dict[str, list[str]] = {}
    by_fields: dict[tuple[str, ...], str] = {}
    records, poses = [], []
    for index, (name, localized, quat, translation) in enumerate(rows):
        if "," in name or "\n" in name or "\r" in name or name != name.strip():
            raise ValueError(f"image name {name!r} cannot be written in kapture's CSV")
        fields = kapture_camera_fields(cameras[name])
        if keys and name in keys:
            timestamp, sensor = keys[name]
            sensors.setdefault(sensor, fields)
        else:
            timestamp = index
            sensor = by_fields.setdefault(tuple(fields), f"cam{len(by_fields)}")
            sensors.setdefault(sensor, fields)
        records.append((timestamp, sensor, name))
        if localized:
            values = [*np.asarray(quat, np.float64), *np.asarray(translation, np.float64)]
            poses.append((timestamp, sensor, ", ".join(repr(float(v)) for v in values)))

    def text(header: str, lines: Iterable[str]) -> str:
        return "".join(f"{line}\n" for line in (FORMAT_HEADER, header, *lines))

    prefix = f"{SENSORS_DIR}/"
    return {
        prefix + SENSORS_FILE: text(
            "# sensor_id, name, sensor_type, [sensor_params]+",
            (f"{sid}, , camera, {', '.join(fields)}" for sid, fields in sensors.items()),
        ),
        prefix + RECORDS_FILE: text(
            "# timestamp, device_id, image_path",
            (f"{t}, {s}, {n}" for t, s, n in sorted(records, key=lambda r: r[:2])),
        ),
        prefix + TRAJECTORIES_FILE: text(
            "# timestamp, device_id, qw, qx, qy, qz, tx, ty, tz",
            (f"{t}, {s}, {v}" for t, s, v in sorted(poses, key=lambda r: r[:2])),
        ),
    }


EXPORT_DIR = "kapture"  # a job folder's kapture export: jobs/<job_id>/kapture/sensors/...


def job_export(scene: Scene, predictions) -> dict[str, str]:
    """A job's kapture export, ``{path relative to the job folder: text}``
    (:func:`kapture_export` under ``kapture/``), from its predictions table
    (``locbench.store.PREDICTION_COLUMNS``: one row per test query)."""
    cameras = {frame.name: frame.camera for frame in scene.test_frames}
    quats = predictions[["qw", "qx", "qy", "qz"]].to_numpy(dtype=np.float64)
    translations = predictions[["tx", "ty", "tz"]].to_numpy(dtype=np.float64)
    rows = zip(
        predictions["frame"].astype(str),
        predictions["localized"].astype(bool),
        quats,
        translations,
        strict=True,
    )
    keys = scene.extra.get("kapture_records") if scene.dataset == KaptureDataset.name else None
    try:
        files = kapture_export(rows, cameras, keys)
    except ValueError as exc:  # poses.txt still holds the poses; the job goes on
        log.warning("%s/%s: no kapture export (%s)", scene.dataset, scene.name, exc)
        return {}
    return {f"{EXPORT_DIR}/{name}": text for name, text in files.items()}
