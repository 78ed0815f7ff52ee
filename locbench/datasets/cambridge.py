"""Cambridge Landmarks (Kendall et al. 2015) in its on-disk format.

``dataset_train.txt`` / ``dataset_test.txt``: three header lines, then
``seqN/frameXXXXX.png X Y Z W P Q R`` where XYZ is the camera centre in world
coordinates and WPQR the w-first quaternion of the world-to-camera rotation.
Intrinsics come from, in this order: a COLMAP ``cameras.txt`` in the scene folder
(written by locbench's synthetic generator), ``reconstruction.nvm`` (per-image
focal and k1; a listed image it lacks is an error), or the nominal focal of the
original 1920x1080 images.
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from locbench.cameras import Camera, SimpleRadialCamera, read_colmap_cameras
from locbench.datasets.base import (
    ENVIRONMENTS,
    Dataset,
    Frame,
    Scene,
    Sequence,
    check_disjoint_splits,
    check_image_sizes,
    check_inside,
    image_size,  # noqa: F401 (re-exported: other loaders import it from here)
    natural_key,
)
from locbench.errors import DatasetError
from locbench.geometry import Pose
from locbench.results import UNIT_TOLERANCE, parse_values, quat_norm
from locbench.textfile import iter_lines, parse_int, parse_number

log = logging.getLogger(__name__)

HEADER = ("Visual Landmark Dataset V1", "ImageFile, Camera Position [X Y Z W P Q R]", "")
SPLIT_FILES = {"train": "dataset_train.txt", "test": "dataset_test.txt"}
SCENE_INFO_FILE = "locbench_scene.json"  # optional: {"environment": "indoor", ...}
MASK_FILE = "mask.png"
NOMINAL_WIDTH, NOMINAL_FOCAL = 1920, 1673.0  # typical nvm focal of the 1920x1080 originals
MAX_CENTRE_NORM_M = 1e4  # larger centres are broken labels (GreatCourt seq5/frame00297)


def parse_pose_line(line: str, where: str) -> tuple[str, Pose, float]:
    """Parse ``name X Y Z W P Q R`` into (name, cam_from_world, quaternion norm).

    ``where`` is ``file:line``. The quaternion is normalized; its norm is returned so that
    the caller can warn about labels that are far from unit.
    """
    fields = line.split()
    if len(fields) != 8:
        raise DatasetError(f"{where}: expected 8 columns 'image X Y Z W P Q R', got {len(fields)}")
    values = parse_values(fields[1:], where)
    quat = values[3:]
    norm = quat_norm(quat, where)
    return fields[0], Pose.from_centre_quat(values[:3], quat), norm


@dataclass(frozen=True)
class SplitFile:
    """A parsed Cambridge split file.

    Attributes:
        path: the file.
        entries: (image name, cam_from_world) of every frame kept, in file order.
        lines: image name -> line number, for every listed frame (kept or dropped).
        dropped: names of frames left out for an absurd label (|centre| > 1e4 m).
    """

    path: Path
    entries: list[tuple[str, Pose]]
    lines: dict[str, int]
    dropped: list[str]


def check_header(number: int, text: str | None, path: Path) -> None:
    """Line ``number`` (1-based, at most ``len(HEADER)``) of a split file must be that
    line of ``HEADER`` (``text`` None: the file ended before it); DatasetError otherwise.

    A file without them is refused rather than guessed at: skipping three lines of a
    headerless file would silently lose three frames.
    """
    expected = HEADER[number - 1]
    got = None if text is None else text.strip()
    if got != expected:
        shown = "end of file" if got is None else repr(got)
        raise DatasetError(
            f"{path}:{number}: expected the header line {expected!r} (a split file starts "
            f"with {len(HEADER)} header lines, then 'image X Y Z W P Q R'), got {shown}"
        )


def read_split_file(path: Path) -> SplitFile:
    """Read a Cambridge split file; labels with |centre| > 1e4 m are dropped with a warning.

    The three header lines are checked; a repeated image is a DatasetError naming both
    lines; a quaternion whose norm is off 1 by more than 1e-3 is normalized with a warning.
    Numbers beyond 1e12 are errors (:mod:`locbench.textfile`), not dropped labels.
    """
    entries, dropped, seen, not_unit = [], [], {}, []
    number = 0
    for number, line in iter_lines(path, "split file"):
        if number <= len(HEADER):
            check_header(number, line, path)
            continue
        if not line.strip():
            continue
        name, pose, norm = parse_pose_line(line, f"{path}:{number}")
        check_inside(name, f"{path}:{number}", "the scene folder")
        if name in seen:
            raise DatasetError(f"{path}:{number}: {name} is already listed at line {seen[name]}")
        seen[name] = number
        if abs(norm - 1.0) > UNIT_TOLERANCE:
            not_unit.append((number, norm))
        if np.linalg.norm(pose.centre) > MAX_CENTRE_NORM_M:
            dropped.append(name)
            continue
        entries.append((name, pose))
    if number < len(HEADER):
        check_header(number + 1, None, path)
    if not_unit:
        number, norm = not_unit[0]
        more = f" (and {len(not_unit) - 1} more line(s))" if len(not_unit) > 1 else ""
        log.warning(
            "%s:%d: quaternion norm %.6g is not 1 (tolerance %g)%s; normalized",
            path,
            number,
            norm,
            UNIT_TOLERANCE,
            more,
        )
    if dropped:
        log.warning(
            "%s: dropped %d frame(s) with a camera centre beyond %g m (broken labels): %s",
            path,
            len(dropped),
            MAX_CENTRE_NORM_M,
            ", ".join(dropped),
        )
    if not entries:
        raise DatasetError(f"{path}: no frames listed")
    return SplitFile(Path(path), entries, seen, dropped)


def write_split_file(path: Path, entries: list[tuple[str, Pose]]) -> None:
    """Write a Cambridge split file (used by the synthetic generator and tests)."""
    rows = list(HEADER)
    for name, pose in entries:
        values = np.r_[pose.centre, pose.quat]
        rows.append(name + " " + " ".join(f"{v:.17g}" for v in values))
    path.write_text("\n".join(rows) + "\n", encoding="utf-8")


def read_nvm_cameras(path: Path) -> dict[str, tuple[float, float]]:
    """Per-image (focal px, k1) from an NVM_V3 file, keyed by image stem path (no extension).

    Lines after the camera count: ``name f qw qx qy qz cx cy cz k1 0``. Only the header
    and the camera lines are read (the 3D points after them are not used).
    """
    out: dict[str, tuple[float, float]] = {}
    lines = iter_lines(path, "nvm file")
    count, number = None, 0
    for number, line in lines:
        if number == 1 or not line.strip():
            continue
        count = parse_int(line.split()[0], f"{path}:{number}", "camera count")
        break
    if count is None:
        raise DatasetError(f"{path}:{number + 1}: expected the camera count")
    for _ in range(count):
        number, line = next(lines, (number + 1, ""))
        fields = line.split()
        where = f"{path}:{number}"
        if len(fields) != 11:  # a missing column would shift k1 into the focal's place
            raise DatasetError(
                f"{where}: expected 11 columns 'name f qw qx qy qz cx cy cz k1 0', "
                f"got {len(fields)}"
            )
        focal, k1 = parse_number(fields[1], where, "focal"), parse_number(fields[9], where, "k1")
        if not focal > 0:
            raise DatasetError(f"{where}: focal {fields[1]} is not a positive number")
        out[str(Path(fields[0]).with_suffix(""))] = (focal, k1)
    return out


def read_scene_info(folder: Path) -> dict:
    """The optional ``locbench_scene.json``: a JSON object; ``environment`` is checked."""
    path = folder / SCENE_INFO_FILE
    if not path.is_file():
        return {}
    try:
        info = json.loads(path.read_text(encoding="utf-8-sig"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DatasetError(f"{path}: not valid JSON ({exc})") from None
    if not isinstance(info, dict):
        raise DatasetError(
            f'{path}: expected a JSON object such as {{"environment": "indoor"}}, '
            f"got a JSON {type(info).__name__}"
        )
    environment = info.get("environment", "outdoor")
    if environment not in ENVIRONMENTS:
        raise DatasetError(
            f"{path}: environment {environment!r} is not one of {', '.join(ENVIRONMENTS)}"
        )
    if "metric" in info and not isinstance(info["metric"], bool):
        raise DatasetError(f"{path}: metric {info['metric']!r} is not true or false")
    if "metres_per_unit" in info:
        info["metres_per_unit"] = check_metres_per_unit(info["metres_per_unit"], str(path))
    return info


def check_metres_per_unit(value: object, where: str) -> float:
    """A scene file's ``metres_per_unit``: a positive finite number (JSON's ``true`` is
    none); else a DatasetError naming ``where``, the file."""
    number = value if isinstance(value, int | float) and not isinstance(value, bool) else None
    if number is None or not (math.isfinite(number) and number > 0):
        raise DatasetError(
            f"{where}: metres_per_unit {value!r} is not a positive finite number "
            "(the metres one unit of the scene's poses is)"
        )
    return float(number)


def scene_units(info: Mapping, folder: Path) -> tuple[bool, float]:
    """(metric, metres_per_unit) of a COLMAP or kapture scene from its checked
    ``locbench_scene.json`` (:func:`read_scene_info`): metric only when the file says
    ``"metric": true`` or gives a scale (a scaled scene is in metres once scaled)."""
    scale = float(info.get("metres_per_unit", 1.0))
    if info.get("metric") is False and "metres_per_unit" in info:
        raise DatasetError(
            f"{folder / SCENE_INFO_FILE}: metres_per_unit {scale:g} with metric false "
            "(a scale takes the poses to metres: leave out one of them)"
        )
    return bool(info.get("metric", False)) or "metres_per_unit" in info, scale


def check_metric_scene_info(info: Mapping, folder: Path, dataset: str) -> None:
    """A built-in dataset's scenes are in metres: a scene file there that says otherwise
    (``"metric": false``, a scale other than 1) is a DatasetError naming it."""
    if info.get("metric") is False or info.get("metres_per_unit", 1.0) != 1.0:
        raise DatasetError(
            f"{folder / SCENE_INFO_FILE}: {dataset} scenes are in metres; metric and "
            "metres_per_unit are for colmap and kapture scenes"
        )


def scene_mask(folder: Path) -> Path | None:
    """The optional ``mask.png`` of a scene folder (valid pixels of every image), or None."""
    return folder / MASK_FILE if (folder / MASK_FILE).is_file() else None


class CambridgeDataset(Dataset):
    """Cambridge Landmarks scenes: every sub-folder of the root with a ``dataset_train.txt``."""

    name = "cambridge"
    description = "Cambridge Landmarks (outdoor, PoseNet labels, dataset_train/test.txt)"
    environment = "outdoor"

    def scene_names(self, root: Path) -> list[str]:
        names = self.folders_with(root, SPLIT_FILES["train"])
        if not names and (Path(root) / SPLIT_FILES["train"]).is_file():
            raise DatasetError(
                f"{root}: this is a scene folder; pass its parent as --root ({Path(root).parent})"
            )
        return names

    def default_scenes(self, found: list[str]) -> list[str]:
        # Street is usually left out of comparisons: its SfM ground truth is poor.
        kept = [s for s in found if s != "Street"]
        if len(kept) < len(found):
            log.info("leaving out Street (poor SfM ground truth); name it in --scenes to run it")
        return kept

    def load_scene(self, root: Path, scene: str) -> Scene:
        folder = Path(root) / scene
        if not (folder / SPLIT_FILES["train"]).is_file():
            known = ", ".join(self.scene_names(root)) or "none"
            raise DatasetError(f"unknown scene {scene!r} under {root} (found: {known})")
        info = read_scene_info(folder)
        check_metric_scene_info(info, folder, self.name)
        splits = {split: read_split_file(folder / f) for split, f in SPLIT_FILES.items()}
        check_disjoint_splits(
            (splits["train"].path, splits["train"].lines),
            (splits["test"].path, splits["test"].lines),
            "image",
        )
        # Every image's header (not its pixels): the camera is per scene.
        size = check_image_sizes(
            (folder / name, split.path) for split in splits.values() for name, _ in split.entries
        )
        cameras = self._cameras(folder, list(splits.values()), size)
        mask_path = scene_mask(folder)
        sequences = {
            key: self._sequences(folder, split.entries, cameras, mask_path)
            for key, split in splits.items()
        }
        return Scene(
            dataset=self.name,
            name=scene,
            root=folder,
            train=sequences["train"],
            test=sequences["test"],
            environment=info.get("environment", self.environment),
            extra=info,
            dropped_frames={k: tuple(s.dropped) for k, s in splits.items() if s.dropped},
        )

    def _cameras(
        self, folder: Path, splits: list[SplitFile], size: tuple[int, int]
    ) -> dict[str, Camera]:
        """One camera per image name of ``splits``; ``size`` is the images' (width, height).

        With a ``reconstruction.nvm``, every listed image must have its camera there: a
        missing one is a DatasetError naming it (and the count), never a nominal focal.
        """
        names = [name for split in splits for name, _ in split.entries]
        colmap = folder / "cameras.txt"
        if colmap.is_file():
            cameras = read_colmap_cameras(colmap)
            camera = cameras[min(cameras)]
            if (camera.width, camera.height) != size:
                raise DatasetError(
                    f"{colmap}: camera {min(cameras)} is {camera.width}x{camera.height} but the "
                    f"images are {size[0]}x{size[1]}"
                )
            return dict.fromkeys(names, camera)
        width, height = size
        scale = width / NOMINAL_WIDTH
        nvm = folder / "reconstruction.nvm"
        has_nvm = nvm.is_file()
        per_image = read_nvm_cameras(nvm) if has_nvm else {}
        if not has_nvm:
            log.warning(
                "%s: no reconstruction.nvm; assuming focal %.1f px for %dx%d images",
                folder,
                NOMINAL_FOCAL * scale,
                width,
                height,
            )
        missing = [
            (split, name)
            for split in splits
            for name, _ in split.entries
            if has_nvm and str(Path(name).with_suffix("")) not in per_image
        ]
        if missing:
            split, name = missing[0]
            raise DatasetError(
                f"{split.path}:{split.lines[name]}: image {name} has no camera in {nvm} "
                f"({len(missing)} of the {len(names)} listed images have none)"
            )
        out = {}
        for name in names:
            focal, k1 = per_image.get(str(Path(name).with_suffix("")), (NOMINAL_FOCAL, 0.0))
            # VisualSfM undistorts with (1 + k r^2); its inverse is about -k to first order.
            out[name] = SimpleRadialCamera(width, height, focal * scale, width / 2, height / 2, -k1)
        return out

    @staticmethod
    def _sequences(
        folder: Path,
        entries: list[tuple[str, Pose]],
        cameras: dict[str, Camera],
        mask_path: Path | None,
    ) -> tuple[Sequence, ...]:
        groups: dict[str, list[Frame]] = {}
        for name, pose in entries:
            path = folder / name
            group = name.split("/")[0] if "/" in name else "seq"
            groups.setdefault(group, []).append(
                Frame(name, path, pose, cameras[name], mask_path=mask_path)
            )
        return tuple(
            Sequence(group, tuple(sorted(frames, key=lambda f: natural_key(f.name))))
            for group, frames in sorted(groups.items(), key=lambda item: natural_key(item[0]))
        )
