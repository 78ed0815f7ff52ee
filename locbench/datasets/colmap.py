"""A scene in COLMAP's project layout: images, a COLMAP model, and train / test lists.

The scene folder (``images/``, ``sparse/0/`` or ``sparse/``, ``train.txt``, ``test.txt``,
optional ``locbench_scene.json`` and ``mask.png``), its ground truth, cameras and
sequences: docs/datasets.md, "COLMAP model". The model reads with pycolmap, a text
model's files first through :mod:`locbench.textfile`. :func:`read_colmap_results` reads
a COLMAP model of localized queries as a results file for ``locbench evaluate``.
"""

from __future__ import annotations

import contextlib
import hashlib
import logging
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath

import numpy as np

from locbench.cameras import Camera, camera_from_colmap
from locbench.datasets.base import (
    Dataset,
    Frame,
    Scene,
    Sequence,
    check_disjoint_splits,
    check_inside,
    listed_image_size,
    natural_key,
)
from locbench.errors import DatasetError
from locbench.geometry import Pose, quat_xyzw_to_wxyz
from locbench.results import UNIT_TOLERANCE, PoseLine, unit_quat
from locbench.store import file_sha256
from locbench.textfile import MAX_ABS, iter_lines, parse_int, parse_numbers, unknown_name

log = logging.getLogger(__name__)

IMAGES_FOLDER = "images"
MODEL_FOLDERS = ("sparse/0", "sparse")  # searched in this order, as COLMAP's GUI writes them
MODEL_FILES = ("cameras", "images", "points3D")
SPLIT_FILES = {"train": "train.txt", "test": "test.txt"}
ONE_SEQUENCE = "images"  # the sequence of names without a folder
_BOM = b"\xef\xbb\xbf"
INTRINSICS_TOLERANCE = 1e-6  # relative: a list's intrinsics that differ more are reported


def model_format(folder: Path) -> str | None:
    """``"bin"`` or ``"txt"`` when ``folder`` holds a COLMAP model's three files in that
    format (binary first, as pycolmap reads it), else None."""
    for suffix in ("bin", "txt"):
        if all((Path(folder) / f"{name}.{suffix}").is_file() for name in MODEL_FILES):
            return suffix
    return None


def find_model(folder: Path) -> Path | None:
    """The model folder of a project folder (``sparse/0``, then ``sparse``), or
    ``folder`` itself when it holds a model; None when none does."""
    folder = Path(folder)
    for candidate in (*(folder / sub for sub in MODEL_FOLDERS), folder):
        if model_format(candidate):
            return candidate
    return None


@dataclass
class TextModelLines:
    """Where a text model's cameras and images are, for messages.

    Attributes:
        cameras: camera id -> line of ``cameras.txt``.
        images: image name -> line of ``images.txt`` (its pose line).
    """

    cameras: dict[int, int] = field(default_factory=dict)
    images: dict[str, int] = field(default_factory=dict)


def scan_text_model(model: Path) -> TextModelLines:
    """Check a text model's ``cameras.txt``, ``images.txt`` and (COLMAP 3.12+)
    ``frames.txt`` with locbench's text reader and return their line numbers.

    Lines are read as COLMAP reads them: blank and ``#`` lines are skipped, except that
    each image line is followed by its points line (which may be blank). A camera line
    is ``ID MODEL WIDTH HEIGHT PARAMS...``, an image line ``ID QW QX QY QZ TX TY TZ
    CAMERA_ID NAME``; a field that is not a number, an id seen twice or a name seen twice
    is a DatasetError naming the file and line. A model with ``frames.txt`` takes the
    poses from there (``FRAME_ID RIG_ID QW QX QY QZ TX TY TZ ...``), as COLMAP does: its
    numbers are checked the same way.
    """
    out = TextModelLines()
    path = Path(model) / "cameras.txt"
    for number, line in iter_lines(path, "COLMAP cameras file"):
        fields = line.split()
        if not fields or fields[0].startswith("#"):
            continue
        where = f"{path}:{number}"
        if len(fields) < 5:
            raise DatasetError(f"{where}: expected 'CAMERA_ID MODEL WIDTH HEIGHT PARAMS...'")
        camera_id = parse_int(fields[0], where, "camera id")
        parse_int(fields[2], where, "width")
        parse_int(fields[3], where, "height")
        parse_numbers(fields[4:], where, "camera parameter")
        if camera_id in out.cameras:
            raise DatasetError(
                f"{where}: camera {camera_id} is already defined at line {out.cameras[camera_id]}"
            )
        out.cameras[camera_id] = number
    path = Path(model) / "images.txt"
    ids: dict[int, int] = {}
    image_line = 0  # the image line whose POINTS2D line comes next, if any
    for number, line in iter_lines(path, "COLMAP images file"):
        fields = line.split()
        if image_line:  # the image's 2D points: pycolmap checks their values
            _check_points_line(fields, f"{path}:{number}", image_line)
            image_line = 0
            continue
        if not fields or fields[0].startswith("#"):
            continue
        where = f"{path}:{number}"
        if len(fields) < 10:
            raise DatasetError(
                f"{where}: expected 'IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME', "
                f"got {len(fields)} fields"
            )
        image_id = parse_int(fields[0], where, "image id")
        quat = parse_numbers(fields[1:5], where, "pose value")
        parse_numbers(fields[5:8], where, "pose value")
        parse_int(fields[8], where, "camera id")
        if np.linalg.norm(quat) < 1e-8:
            raise DatasetError(f"{where}: zero quaternion")
        name = fields[9]
        if image_id in ids:
            raise DatasetError(
                f"{where}: image id {image_id} is already used at line {ids[image_id]}"
            )
        if name in out.images:
            raise DatasetError(f"{where}: {name} is already listed at line {out.images[name]}")
        ids[image_id] = number
        out.images[name] = number
        image_line = number
    path = Path(model) / "frames.txt"  # COLMAP 3.12+: the poses are the frames' (rig_from_world)
    if path.is_file():
        for number, line in iter_lines(path, "COLMAP frames file"):
            fields = line.split()
            if not fields or fields[0].startswith("#"):
                continue
            where = f"{path}:{number}"
            if len(fields) < 10:
                raise DatasetError(
                    f"{where}: expected 'FRAME_ID RIG_ID QW QX QY QZ TX TY TZ NUM_DATA_IDS "
                    f"DATA_IDS...', got {len(fields)} fields"
                )
            parse_int(fields[0], where, "frame id")
            parse_int(fields[1], where, "rig id")
            if np.linalg.norm(parse_numbers(fields[2:6], where, "pose value")) < 1e-8:
                raise DatasetError(f"{where}: zero quaternion")
            parse_numbers(fields[6:9], where, "pose value")
    return out


def _check_points_line(fields: list[str], where: str, image_line: int) -> None:
    """The line after an image line is its POINTS2D line, ``X Y POINT3D_ID`` triples (or
    empty); a DatasetError names it when it is not, e.g. the next image's line of a file
    written without them, which COLMAP would read as points, losing that image. The
    field count and the first and last fields tell (an image line ends with its name)."""
    if fields and (
        len(fields) % 3 or not all(_is_number(text) for text in (fields[0], fields[-1]))
    ):
        raise DatasetError(
            f"{where}: expected the POINTS2D line of the image on line {image_line} "
            f"('X Y POINT3D_ID ...', possibly empty), got {len(fields)} fields: images.txt "
            "gives two lines per image"
        )


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


@dataclass(frozen=True)
class ModelImage:
    """One image of a COLMAP model.

    Attributes:
        name: the name as the model stores it (relative to the images folder).
        image_id, camera_id: the model's ids.
        cam_from_world: the image's pose, or None when the model does not register it.
        quat: its unit (w, x, y, z) quaternion as the model stores it (None: no pose).
        where: ``file`` or ``file:line`` that defines it, for messages.
    """

    name: str
    image_id: int
    camera_id: int
    cam_from_world: Pose | None
    quat: np.ndarray | None
    where: str


@dataclass
class ColmapModel:
    """A COLMAP model as locbench uses it: images by name and the pycolmap cameras.

    Attributes:
        path: the model folder.
        format: ``bin`` or ``txt``.
        images: name -> :class:`ModelImage`, in the model's order (file order for text,
            image id for binary).
        cameras: camera id -> pycolmap camera.
        lines: line numbers of a text model (empty for binary).
    """

    path: Path
    format: str
    images: dict[str, ModelImage]
    cameras: dict[int, object]
    lines: TextModelLines

    def file(self, kind: str) -> Path:
        """The model's ``cameras`` / ``images`` file."""
        return self.path / f"{kind}.{self.format}"

    def camera_where(self, camera_id: int) -> str:
        """``cameras.txt:LINE`` (text) or ``cameras.bin`` where camera ``camera_id`` is."""
        line = self.lines.cameras.get(camera_id)
        return f"{self.file('cameras')}" + (f":{line}" if line else "")


def read_reconstruction(model: Path):
    """The ``pycolmap.Reconstruction`` of a model folder (``.bin`` or ``.txt``; a text
    model with CRLF line ends or a byte-order mark too); a DatasetError names the folder
    and gives pycolmap's message when pycolmap refuses it."""
    import pycolmap

    model = Path(model)
    try:
        with _readable_by_colmap(model, model_format(model) or "") as readable:
            return pycolmap.Reconstruction(str(readable))
    except (ValueError, IndexError, RuntimeError, OSError) as exc:
        said = " ".join(str(exc).split())[:300]
        raise DatasetError(f"{model}: pycolmap cannot read the COLMAP model ({said})") from None


def read_model(model: Path) -> ColmapModel:
    """Read a COLMAP model folder (``.bin`` or ``.txt``) with pycolmap.

    Raises:
        DatasetError: no model in the folder, a text model's bad line (file and line),
            what pycolmap refuses (its message, with the folder), a non-finite pose, a
            zero quaternion, or an image name used twice.
    """
    model = Path(model)
    kind = model_format(model)
    if kind is None:
        wanted = ", ".join(f"{name}.bin" for name in MODEL_FILES)
        raise DatasetError(f"{model}: no COLMAP model ({wanted} or the same .txt files)")
    lines = scan_text_model(model) if kind == "txt" else TextModelLines()
    reconstruction = read_reconstruction(model)
    if kind == "txt":  # what locbench's reader found, pycolmap must have read
        for what, found, read in (
            ("cameras", len(lines.cameras), reconstruction.num_cameras()),
            ("images", len(lines.images), reconstruction.num_images()),
        ):
            if found != read:
                raise DatasetError(
                    f"{model / (what + '.txt')}: pycolmap read {read} of its {found} {what}"
                )
    images_file = model / f"images.{kind}"
    ordered = sorted(
        reconstruction.images.values(),
        key=lambda im: (lines.images.get(im.name, 0), im.image_id),
    )
    images: dict[str, ModelImage] = {}
    for image in ordered:
        line = lines.images.get(image.name)
        where = f"{images_file}:{line}" if line else f"{images_file} (image id {image.image_id})"
        if image.name in images:
            raise DatasetError(f"{where}: image name {image.name} is used twice in the model")
        quat, pose = _pose(image, where) if image.has_pose else (None, None)
        images[image.name] = ModelImage(
            image.name, image.image_id, image.camera_id, pose, quat, where
        )
    return ColmapModel(model, kind, images, dict(reconstruction.cameras), lines)


TEXT_MODEL_FILES = ("cameras", "images", "points3D", "rigs", "frames")  # rigs, frames: 3.12+


def _unlike_colmap_text(path: Path) -> bool:
    """Whether a text file starts with a byte-order mark or has CRLF line ends (its
    first 64 KiB tell)."""
    with open(path, "rb") as handle:
        head = handle.read(1 << 16)
    return head.startswith(_BOM) or b"\r\n" in head


@contextlib.contextmanager
def _readable_by_colmap(model: Path, kind: str) -> Iterator[Path]:
    """``model``, or a copy of its text files without a byte-order mark and with ``\\n``
    line ends: COLMAP's text reader takes a marked first line for data and reads a
    CRLF file as empty, without an error, where every other text file of a scene may
    have either (:mod:`locbench.textfile`)."""
    files = [model / f"{name}.txt" for name in TEXT_MODEL_FILES] if kind == "txt" else []
    files = [path for path in files if path.is_file()]
    if not any(_unlike_colmap_text(path) for path in files):
        yield model
        return
    with tempfile.TemporaryDirectory(prefix="locbench-colmap-") as tmp:
        for path in files:
            with open(path, "rb") as source, open(Path(tmp) / path.name, "wb") as target:
                for number, line in enumerate(source):
                    if number == 0 and line.startswith(_BOM):
                        line = line[len(_BOM) :]
                    target.write(line[:-2] + b"\n" if line.endswith(b"\r\n") else line)
        yield Path(tmp)


def _pose(image, where: str) -> tuple[np.ndarray, Pose]:
    """The image's unit quaternion (w, x, y, z) and cam_from_world; a non-unit
    quaternion is normalized with a warning."""
    rigid = image.cam_from_world()
    quat = quat_xyzw_to_wxyz(np.asarray(rigid.rotation.quat, dtype=np.float64))
    translation = np.asarray(rigid.translation, dtype=np.float64)
    values = np.r_[quat, translation]
    if not (np.all(np.isfinite(values)) and np.all(np.abs(values) <= MAX_ABS)):
        raise DatasetError(f"{where}: pose of {image.name} is not finite or beyond ±{MAX_ABS:g}")
    norm = float(np.linalg.norm(quat))
    if norm < 1e-8:
        raise DatasetError(f"{where}: zero quaternion")
    if abs(norm - 1.0) > UNIT_TOLERANCE:
        log.warning("%s: quaternion norm %.6g is not 1; normalized", where, norm)
    quat = unit_quat(quat)
    return quat, Pose.from_quat_t(quat, translation)


def locbench_camera(model: ColmapModel, camera_id: int) -> Camera:
    """The locbench camera of the model's camera ``camera_id``; a DatasetError names the
    camera model, the camera id and the file (line for text) for an unknown model or
    parameters that are not finite."""
    where = model.camera_where(camera_id)
    if camera_id not in model.cameras:
        raise DatasetError(f"{where}: camera {camera_id} is not defined")
    camera = model.cameras[camera_id]
    name = camera.model.name
    params = np.asarray(camera.params, dtype=np.float64)
    if not (np.all(np.isfinite(params)) and np.all(np.abs(params) <= MAX_ABS)):
        raise DatasetError(f"{where}: camera {camera_id} ({name}) has parameters {params.tolist()}")
    try:
        return camera_from_colmap(name, int(camera.width), int(camera.height), params.tolist())
    except (ValueError, TypeError) as exc:
        raise DatasetError(f"{where}: camera {camera_id} ({name}): {exc}") from None


@dataclass(frozen=True)
class ImageList:
    """A parsed ``train.txt`` / ``test.txt``.

    Attributes:
        path: the file.
        lines: image name -> line number, in file order.
        intrinsics: image name -> the camera its line gives (hloc's query lists).
    """

    path: Path
    lines: dict[str, int]
    intrinsics: dict[str, Camera]


def read_image_list(path: Path) -> ImageList:
    """An image list: ``name`` or ``name MODEL WIDTH HEIGHT PARAMS...`` per line.

    Blank and ``#`` lines are skipped. A name listed twice, a bad number or an unknown
    camera model is a DatasetError naming the file and line; an empty list too.
    """
    lines: dict[str, int] = {}
    intrinsics: dict[str, Camera] = {}
    for number, line in iter_lines(path, "image list"):
        fields = line.split()
        if not fields or fields[0].startswith("#"):
            continue
        where = f"{path}:{number}"
        name = fields[0]
        check_inside(name, where, IMAGES_FOLDER + "/")
        if name in lines:
            raise DatasetError(f"{where}: {name} is already listed at line {lines[name]}")
        lines[name] = number
        if len(fields) == 1:
            continue
        if len(fields) < 5:
            raise DatasetError(
                f"{where}: expected 'name' or 'name MODEL WIDTH HEIGHT PARAMS...', "
                f"got {len(fields)} fields"
            )
        width = parse_int(fields[2], where, "width")
        height = parse_int(fields[3], where, "height")
        params = parse_numbers(fields[4:], where, "camera parameter")
        if width < 1 or height < 1:
            raise DatasetError(f"{where}: image size {width}x{height} is not positive")
        try:
            intrinsics[name] = camera_from_colmap(fields[1], width, height, params.tolist())
        except (ValueError, TypeError) as exc:
            raise DatasetError(f"{where}: camera model {fields[1]}: {exc}") from None
    if not lines:
        raise DatasetError(f"{path}: no image listed")
    return ImageList(Path(path), lines, intrinsics)


def sequence_name(image_name: str) -> str:
    """The sequence of an image: its folder (``seq1`` for ``seq1/frame00001.png``)."""
    parent = str(PurePosixPath(image_name).parent)
    return ONE_SEQUENCE if parent in ("", ".") else parent


@dataclass(frozen=True, eq=False)
class ColmapScene(Scene):
    """A scene of a COLMAP project, whose fingerprint also covers the model's 3D points.

    Attributes:
        points_digest: sha256 of the model's ``points3D`` file: ``sfm-sift`` with
            ``mapping = given`` maps with those points, so a fitted map (keyed by the
            fingerprint) must not outlive a change of them.
    """

    points_digest: str = ""

    def fingerprint(self) -> str:
        frames = super().fingerprint()
        if not self.points_digest:
            return frames
        return hashlib.sha256(f"{frames} {self.points_digest}".encode()).hexdigest()[:16]


class ColmapDataset(Dataset):
    """Scenes in COLMAP's project layout: ``images/``, ``sparse[/0]``, ``train.txt``,
    ``test.txt`` (module docstring)."""

    name = "colmap"
    description = "COLMAP projects: images/, a model in sparse/0 or sparse, train.txt / test.txt"
    scale_from_user = True  # a model's scale is arbitrary unless the user says
    environment = "outdoor"

    def scene_names(self, root: Path) -> list[str]:
        root = Path(root)
        if not root.is_dir():
            raise DatasetError(f"{root}: dataset root is not a folder")
        names = [p.name for p in root.iterdir() if p.is_dir() and find_model(p) not in (None, p)]
        if not names and find_model(root) not in (None, root):
            raise DatasetError(
                f"{root}: this is a scene folder; pass its parent as --root ({root.parent})"
            )
        return sorted(names, key=natural_key)

    def load_scene(self, root: Path, scene: str) -> Scene:
        folder = Path(root) / scene
        if scene not in self.scene_names(root):
            known = ", ".join(self.scene_names(root)) or "none"
            raise DatasetError(f"unknown scene {scene!r} under {root} (found: {known})")
        from locbench.datasets.cambridge import read_scene_info, scene_mask, scene_units

        info = read_scene_info(folder)  # the same optional locbench_scene.json
        metric, metres_per_unit = scene_units(info, folder)
        model = read_model(find_model(folder))
        lists = {split: read_image_list(folder / f) for split, f in SPLIT_FILES.items()}
        check_disjoint_splits(
            (lists["train"].path, lists["train"].lines),
            (lists["test"].path, lists["test"].lines),
            "image",
        )
        images = folder / IMAGES_FOLDER
        for listed in lists.values():
            for name, line in listed.lines.items():
                image = model.images.get(name)
                if image is None:
                    raise DatasetError(
                        unknown_name(
                            f"{listed.path}:{line}",
                            name,
                            f"is not an image of the COLMAP model {model.path}",
                            model.images,
                        )
                    )
                if image.cam_from_world is None:
                    raise DatasetError(
                        f"{listed.path}:{line}: image {name!r} has no pose in the COLMAP "
                        f"model ({image.where}: not registered)"
                    )
        # Every image's header (not its pixels): each image has its own camera's size.
        cameras: dict[int, Camera] = {}
        sizes: dict[tuple[int, int], Path] = {}  # each size -> the first image of it
        for listed in lists.values():
            for name in listed.lines:
                size = listed_image_size(images / name, listed.path)
                sizes.setdefault(size, images / name)
                camera_id = model.images[name].camera_id
                if camera_id not in cameras:
                    cameras[camera_id] = locbench_camera(model, camera_id)
                camera = cameras[camera_id]
                if (camera.width, camera.height) != size:
                    raise DatasetError(
                        f"{model.camera_where(camera_id)}: camera {camera_id} is "
                        f"{camera.width}x{camera.height} but image {images / name} is "
                        f"{size[0]}x{size[1]}"
                    )
            self._check_intrinsics(listed, model, cameras)
        mask_path = scene_mask(folder)
        if mask_path is not None and len(sizes) > 1:
            (a, first), (b, other) = list(sizes.items())[:2]
            raise DatasetError(
                f"{mask_path}: one mask for every image, but {first} is {a[0]}x{a[1]} and "
                f"{other} is {b[0]}x{b[1]} (a mask.png needs images of one size)"
            )
        sequences = {
            split: self._sequences(images, listed, model, cameras, mask_path)
            for split, listed in lists.items()
        }
        return ColmapScene(
            dataset=self.name,
            name=scene,
            root=folder,
            train=sequences["train"],
            test=sequences["test"],
            environment=info.get("environment", self.environment),
            extra={**info, "colmap_model": str(model.path)},
            metric=metric,
            metres_per_unit=metres_per_unit,
            points_digest=file_sha256(model.file("points3D")),
        )

    @staticmethod
    def _check_intrinsics(
        listed: ImageList, model: ColmapModel, cameras: dict[int, Camera]
    ) -> None:
        """One warning when a list's intrinsics differ from the model's camera (the
        model's is used: it is the camera the ground truth poses were estimated with)."""
        differing = []
        for name, given in listed.intrinsics.items():
            camera_id = model.images[name].camera_id
            camera = cameras[camera_id]
            same = (
                given.model == camera.model
                and (given.width, given.height) == (camera.width, camera.height)
                and np.allclose(given.params, camera.params, rtol=INTRINSICS_TOLERANCE, atol=0)
            )
            if not same:
                differing.append((name, camera_id))
        if differing:
            name, camera_id = differing[0]
            more = f" (and {len(differing) - 1} more)" if len(differing) > 1 else ""
            log.warning(
                "%s:%d: the intrinsics of %s differ from camera %d of the COLMAP model%s; "
                "the model's camera is used",
                listed.path,
                listed.lines[name],
                name,
                camera_id,
                more,
            )

    @staticmethod
    def _sequences(
        images: Path,
        listed: ImageList,
        model: ColmapModel,
        cameras: dict[int, Camera],
        mask_path: Path | None,
    ) -> tuple[Sequence, ...]:
        groups: dict[str, list[Frame]] = {}
        for name in listed.lines:
            image = model.images[name]
            frame = Frame(
                name, images / name, image.cam_from_world, cameras[image.camera_id], mask_path
            )
            groups.setdefault(sequence_name(name), []).append(frame)
        return tuple(
            Sequence(group, tuple(sorted(frames, key=lambda f: natural_key(f.name))))
            for group, frames in sorted(groups.items(), key=lambda item: natural_key(item[0]))
        )


def read_colmap_results(path: Path) -> list[PoseLine]:
    """The poses of a COLMAP model of localized queries, as a results file's lines.

    ``path`` is the model folder (``cameras``, ``images``, ``points3D`` as ``.bin`` or
    ``.txt``) or a project folder with the model in ``sparse/0`` or ``sparse``. One
    :class:`~locbench.results.PoseLine` per image with a pose, in the model's order:
    ``name`` as the model stores it, the unit w-first quaternion and translation of
    ``cam_from_world``, ``line`` the image's line of ``images.txt`` (0 for a binary
    model). An image the model holds without a pose (not registered) is a failed query
    and is left out.

    Raises:
        DatasetError: no model at ``path``, or a model that does not read
            (:func:`read_model`).
    """
    path = Path(path)
    model = find_model(path) if path.is_dir() else None
    if model is None:
        wanted = ", ".join(f"{name}.bin" for name in MODEL_FILES)
        raise DatasetError(
            f"{path}: not a COLMAP model folder ({wanted} or the same .txt files, "
            "in the folder, sparse/0 or sparse)"
        )
    out = []
    colmap = read_model(model)
    for image in colmap.images.values():
        if image.cam_from_world is None:
            continue
        line = colmap.lines.images.get(image.name, 0)
        out.append(
            PoseLine(image.name, image.quat, image.cam_from_world.t, line, where=image.where)
        )
    return out
