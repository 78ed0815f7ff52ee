"""Dataset types: a Scene holds ordered train and test Sequences of Frames."""

from __future__ import annotations

import contextlib
import fnmatch
import hashlib
import os
import re
import stat
import struct
import sys
import tempfile
import threading
from abc import ABC, abstractmethod
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath
from typing import ClassVar, Literal

import numpy as np

from locbench.cameras import Camera
from locbench.errors import ConfigError, DatasetError
from locbench.geometry import Pose
from locbench.metrics import METRES, MODEL_UNITS

Environment = Literal["outdoor", "indoor"]
ENVIRONMENTS: tuple[str, ...] = ("outdoor", "indoor")


def natural_key(text: str) -> list:
    """Sort key that orders ``seq2`` before ``seq10``."""
    return [int(part) if part.isdigit() else part for part in re.split(r"(\d+)", text)]


_STDERR_LOCK = threading.Lock()


@contextlib.contextmanager
def captured_stderr() -> Iterator[list[str]]:
    """Capture what C libraries write to file descriptor 2 inside the block.

    libpng reports a corrupt PNG with its own ``libpng error: ...`` line on fd 2 (OpenCV's
    log level does not reach it). Yields a list that receives the captured text; the
    caller decides whether to show it. Serialized by a lock, since fd 2 is process-wide.
    """
    captured: list[str] = []
    with _STDERR_LOCK, tempfile.TemporaryFile() as sink:
        sys.stderr.flush()
        saved = os.dup(2)
        try:
            os.dup2(sink.fileno(), 2)
            yield captured
        finally:
            sys.stderr.flush()
            os.dup2(saved, 2)
            os.close(saved)
            sink.seek(0)
            captured.append(sink.read().decode("utf-8", errors="replace"))


def file_problem(path: Path) -> str | None:
    """Why ``path`` is not a file one can read, for a message (``does not exist``,
    ``is a folder, not a file``, ``cannot be read (Permission denied)``); None when it
    is a regular file."""
    try:
        mode = os.stat(path).st_mode
    except (FileNotFoundError, NotADirectoryError):
        return "does not exist"
    except OSError as exc:  # e.g. a folder on the way that this user may not enter
        return f"cannot be read ({exc.strerror or exc})"
    if stat.S_ISDIR(mode):
        return "is a folder, not a file"
    return None if stat.S_ISREG(mode) else "is not a regular file"


def check_inside(name: str, where: str, folder: str) -> None:
    """A DatasetError when an image name read from a file leaves the folder it is
    relative to (``folder``, for the message: ``the scene folder``, ``data/``): an
    absolute path, or one with a ``..`` part. Such an image would be read and scored,
    and its name copied into a job's ``poses.txt`` and kapture export."""
    relative = PurePosixPath(name)
    if relative.is_absolute() or ".." in relative.parts:
        raise DatasetError(
            f"{where}: image name {name!r} leaves {folder} (expected a relative path below "
            "it, without '..')"
        )


def image_size(path: Path) -> tuple[int, int]:
    """(width, height) from the file header, without decoding pixels."""
    from PIL import Image

    try:
        with Image.open(path) as image:
            return image.size
    except (FileNotFoundError, IsADirectoryError):
        raise DatasetError(f"{path}: image {file_problem(path) or 'cannot be read'}") from None
    except PermissionError as exc:
        raise DatasetError(f"{path}: cannot read image ({exc.strerror})") from None
    # PIL reports a damaged header as any of these (e.g. ValueError "Truncated IHDR chunk")
    except (OSError, ValueError, SyntaxError, EOFError, struct.error, Image.DecompressionBombError):
        raise DatasetError(f"{path}: image is not readable") from None


def list_folder(folder: Path, pattern: str, what: str) -> list[Path]:
    """The entries of ``folder`` whose names match the glob ``pattern``, sorted; a
    DatasetError says why the folder cannot be listed (``Path.glob`` would return
    nothing for a missing or unreadable folder, hiding the reason)."""
    try:
        names = os.listdir(folder)
    except (FileNotFoundError, NotADirectoryError):
        raise DatasetError(f"{folder}: {what} does not exist or is not a folder") from None
    except OSError as exc:
        raise DatasetError(f"{folder}: cannot read {what} ({exc.strerror or exc})") from None
    return sorted(Path(folder) / name for name in fnmatch.filter(names, pattern))


def listed_image_size(path: Path, listed_in: Path) -> tuple[int, int]:
    """(width, height) of the image ``path`` from its header; a missing or unreadable
    one is a DatasetError naming ``listed_in``, the file that lists it."""
    problem = file_problem(path)
    if problem:
        raise DatasetError(f"{path}: image listed in {listed_in} {problem}")
    return image_size(path)


def check_image_sizes(images: Iterable[tuple[Path, Path]]) -> tuple[int, int]:
    """The common (width, height) of images, read from their headers only (no pixels).

    ``images`` are (image path, the split file listing it). The camera is per scene, so
    an image of another size is a DatasetError that names it and the first image; a
    missing one names the file that lists it.
    """
    first, size = None, None
    for path, listed_in in images:
        this = listed_image_size(path, listed_in)
        if size is None:
            first, size = path, this
        elif this != size:
            raise DatasetError(
                f"{path}: image is {this[0]}x{this[1]} but {first} is {size[0]}x{size[1]} "
                "(one camera per scene: every image must have the same size)"
            )
    if size is None:
        raise DatasetError("no image listed")
    return size


def check_disjoint_splits(
    train: tuple[Path, Mapping[str, int]], test: tuple[Path, Mapping[str, int]], what: str
) -> None:
    """Train and test must not share an entry: a DatasetError names both files and lines.

    ``train`` and ``test`` are (split file, {entry: line number}); ``what`` names an entry
    (e.g. "image", "sequence").
    """
    (train_path, train_lines), (test_path, test_lines) = train, test
    for name, line in test_lines.items():
        if name in train_lines:
            raise DatasetError(
                f"{test_path}:{line}: {what} {name} is also listed in "
                f"{train_path}:{train_lines[name]} (train and test must not overlap)"
            )


def read_image(path: Path, flags: int, what: str = "image") -> np.ndarray:
    """``cv2.imread(path, flags)``; a DatasetError names a missing or unreadable file.

    The decoder's own messages (libpng's ``libpng error: ...``) become part of the error
    instead of a line of their own on stderr.
    """
    import cv2

    with captured_stderr() as captured:
        image = cv2.imread(str(path), flags)
    said = " ".join(captured[0].split())
    if image is None:
        problem = file_problem(path)
        if problem:
            raise DatasetError(f"{path}: {what} {problem}")
        raise DatasetError(
            f"{path}: {what} is not a readable image" + (f" ({said})" if said else "")
        )
    if said:  # a warning of a decoder that succeeded (or another thread's output): pass it on
        sys.stderr.write(captured[0])
    return image


def read_image_rgb(path: Path) -> np.ndarray:
    """Read an image as RGB uint8 (H, W, 3); a DatasetError names an unreadable file."""
    import cv2

    return cv2.cvtColor(read_image(path, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)


@dataclass(frozen=True, eq=False)
class Frame:
    """One image with its ground-truth pose.

    Attributes:
        name: path relative to the scene folder, as the split file lists it.
        image_path: absolute path of the image file.
        cam_from_world: ground-truth pose (world -> camera).
        camera: intrinsics of this image.
        mask_path: optional valid-pixel mask (non-zero = valid), e.g. a fisheye image circle.
    """

    name: str
    image_path: Path
    cam_from_world: Pose
    camera: Camera
    mask_path: Path | None = None

    def load_image(self) -> np.ndarray:
        """RGB uint8 image (H, W, 3)."""
        return read_image_rgb(self.image_path)

    def load_mask(self) -> np.ndarray | None:
        """Valid-pixel mask (H, W) bool, or None when every pixel is valid."""
        if self.mask_path is None:
            return None
        import cv2

        return read_image(self.mask_path, cv2.IMREAD_GRAYSCALE, "mask") > 0


@dataclass(frozen=True, eq=False)
class Sequence:
    """Frames of one walk, in capture order."""

    name: str
    frames: tuple[Frame, ...]

    def __len__(self) -> int:
        return len(self.frames)

    def __iter__(self) -> Iterator[Frame]:
        return iter(self.frames)

    def __getitem__(self, index: int) -> Frame:
        return self.frames[index]


@dataclass(frozen=True, eq=False)
class Scene:
    """A scene of a dataset: training and test sequences.

    Attributes:
        dataset: registry name of the dataset (e.g. ``cambridge``).
        name: scene name (e.g. ``KingsCollege``).
        root: the scene folder.
        train, test: ordered sequences; test frames are never used for fitting.
        environment: ``outdoor`` or ``indoor`` (learners and vocabularies size by it).
        extra: facts of the scene's own description (e.g. ``locbench_scene.json``).
        dropped_frames: split (``train``/``test``) -> names of listed frames the loader
            left out (e.g. broken labels), recorded in the run manifest and report.
        ground_truth: which poses score the scene, when not the dataset's own (e.g.
            a pseudo ground truth file); empty for the dataset's own.
        metric: whether its poses, once multiplied by ``metres_per_unit``, are in metres
            (the built-in datasets are; a COLMAP or kapture scene only when its
            ``locbench_scene.json`` says so). A non-metric scene is scored in model units.
        metres_per_unit: the factor that takes the scene's lengths to metres; ground
            truth and estimates are multiplied by it before scoring (1: as they are).
    """

    dataset: str
    name: str
    root: Path
    train: tuple[Sequence, ...]
    test: tuple[Sequence, ...]
    environment: Environment = "outdoor"
    extra: dict = field(default_factory=dict)
    dropped_frames: Mapping[str, tuple[str, ...]] = field(default_factory=dict)
    ground_truth: str = ""
    metric: bool = True
    metres_per_unit: float = 1.0

    @property
    def units(self) -> str:
        """``m`` for a metric scene, ``u`` (model units) otherwise."""
        return METRES if self.metric else MODEL_UNITS

    @property
    def train_frames(self) -> list[Frame]:
        return [f for s in self.train for f in s]

    @property
    def test_frames(self) -> list[Frame]:
        return [f for s in self.test for f in s]

    def fingerprint(self) -> str:
        """A content fingerprint: frame names, poses, intrinsics and image file sizes.

        Cheap to compute for tens of thousands of images (no pixel is read), and
        changes when a label, a split, a camera or an image file changes size.
        """
        h = hashlib.sha256()
        for split, sequences in (("train", self.train), ("test", self.test)):
            for sequence in sequences:
                h.update(f"{split}/{sequence.name}\n".encode())
                for frame in sequence:
                    try:
                        size = os.stat(frame.image_path).st_size
                    except OSError:
                        size = -1
                    h.update(frame.name.encode())
                    h.update(np.round(frame.cam_from_world.matrix(), 9).tobytes())
                    h.update(np.round(frame.camera.params, 9).tobytes())
                    h.update(
                        f"{frame.camera.model}{frame.camera.width}x{frame.camera.height}".encode()
                    )
                    h.update(str(size).encode())
        return h.hexdigest()[:16]


class Dataset(ABC):
    """A dataset format: discovers scenes under a root folder and loads them."""

    name: ClassVar[str]
    description: ClassVar[str]

    #: The ground truths a run may score with besides the dataset's own poses
    #: (``--gt NAME``): name -> what it is.
    ground_truths: ClassVar[dict[str, str]] = {}

    #: Whether the scale of its scenes is the user's to state (``locbench_scene.json``'s
    #: ``metric`` / ``metres_per_unit``, ``--metres-per-unit``): a COLMAP or kapture
    #: scene's; a built-in dataset's scenes are in metres.
    scale_from_user: ClassVar[bool] = False

    def default_root(self) -> Path | None:
        """Where the data lives when ``--root`` is not given (None: it must be given)."""
        return None

    def use_ground_truth(self, name: str, root: Path | None) -> None:
        """Score with the ground truth ``name`` (``dataset``: the dataset's own poses)
        read from ``root``; a ConfigError names the options."""
        if name == "dataset":
            if root is not None:
                raise ConfigError("option --gt-root: only with --gt NAME")
            return
        if name not in self.ground_truths:
            known = ", ".join(["dataset", *self.ground_truths])
            raise ConfigError(f"option --gt {name}: {self.name} has no such ground truth ({known})")
        raise NotImplementedError  # a dataset that lists ground truths implements this

    @abstractmethod
    def scene_names(self, root: Path) -> list[str]:
        """Scene folders found under ``root`` (sorted)."""

    @staticmethod
    def folders_with(root: Path, marker: str) -> list[str]:
        """Sub-folders of ``root`` that contain the file ``marker``, in natural order."""
        root = Path(root)
        if not root.is_dir():
            raise DatasetError(f"{root}: dataset root is not a folder")
        names = [p.name for p in root.iterdir() if (p / marker).is_file()]
        return sorted(names, key=natural_key)

    def default_scenes(self, found: list[str]) -> list[str]:
        """The scenes a comparison runs when ``--scenes`` is not given."""
        return found

    def scene_notes(self, root: Path, scene: str) -> list[str]:
        """What ``locbench datasets`` says of a scene beyond its name (e.g. that rig
        offsets place its cameras), one line each; none by default."""
        return []

    def explain_unlisted_scene(self, root: Path, scene: str) -> None:
        """Raise a DatasetError naming what the folder of ``scene``, which
        :meth:`scene_names` does not list, lacks when it is there but incomplete (a file
        it needs); return when there is no more to say than "unknown scene"."""
        return None  # by default "unknown scene" says it all

    @abstractmethod
    def load_scene(self, root: Path, scene: str) -> Scene:
        """Load one scene; DatasetError names the file and line of any bad input."""
