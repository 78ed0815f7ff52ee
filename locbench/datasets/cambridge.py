"""Cambridge Landmarks (Kendall et al. 2015) in its on-disk format.

``dataset_train.txt`` / ``dataset_test.txt``: three header lines, then
``seqN/frameXXXXX.png X Y Z W P Q R`` where XYZ is the camera centre in world
coordinates and WPQR the w-first quaternion of the world-to-camera rotation.
Intrinsics come from, in this order: a COLMAP ``cameras.txt`` in the scene folder
(written by locbench's synthetic generator), ``reconstruction.nvm`` (per-image
focal and k1), or the nominal focal of the original 1920x1080 images.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np

from locbench.cameras import Camera, SimpleRadialCamera, read_colmap_cameras
from locbench.datasets.base import Dataset, Frame, Scene, Sequence, natural_key, read_lines
from locbench.errors import DatasetError
from locbench.geometry import Pose

log = logging.getLogger(__name__)

HEADER = ("Visual Landmark Dataset V1", "ImageFile, Camera Position [X Y Z W P Q R]", "")
SPLIT_FILES = {"train": "dataset_train.txt", "test": "dataset_test.txt"}
SCENE_INFO_FILE = "locbench_scene.json"  # optional: {"environment": "indoor", ...}
MASK_FILE = "mask.png"
NOMINAL_WIDTH, NOMINAL_FOCAL = 1920, 1673.0  # typical nvm focal of the 1920x1080 originals
MAX_CENTRE_NORM_M = 1e4  # larger centres are broken labels (GreatCourt seq5/frame00297)


def parse_pose_line(line: str, where: str) -> tuple[str, Pose]:
    """Parse ``name X Y Z W P Q R`` into (name, cam_from_world); ``where`` is ``file:line``."""
    fields = line.split()
    if len(fields) != 8:
        raise DatasetError(f"{where}: expected 8 columns 'image X Y Z W P Q R', got {len(fields)}")
    try:
        values = np.array([float(x) for x in fields[1:]])
    except ValueError:
        raise DatasetError(f"{where}: pose values are not numbers: {line.strip()!r}") from None
    if not np.all(np.isfinite(values)):
        raise DatasetError(f"{where}: pose has NaN or infinite values")
    quat = values[3:]
    if np.linalg.norm(quat) < 1e-8:
        raise DatasetError(f"{where}: zero quaternion")
    return fields[0], Pose.from_centre_quat(values[:3], quat)


def read_split_file(path: Path) -> list[tuple[str, Pose]]:
    """Read a Cambridge split file; labels with |centre| > 1e4 m are dropped with a warning."""
    lines = read_lines(path, "split file")
    entries, dropped, seen = [], [], {}
    for number, line in enumerate(lines, 1):
        if number <= len(HEADER) or not line.strip():
            continue
        name, pose = parse_pose_line(line, f"{path}:{number}")
        if name in seen:
            raise DatasetError(f"{path}:{number}: {name} is already listed at line {seen[name]}")
        seen[name] = number
        if np.linalg.norm(pose.centre) > MAX_CENTRE_NORM_M:
            dropped.append(name)
            continue
        entries.append((name, pose))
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
    return entries


def write_split_file(path: Path, entries: list[tuple[str, Pose]]) -> None:
    """Write a Cambridge split file (used by the synthetic generator and tests)."""
    rows = list(HEADER)
    for name, pose in entries:
        values = np.r_[pose.centre, pose.quat]
        rows.append(name + " " + " ".join(f"{v:.17g}" for v in values))
    path.write_text("\n".join(rows) + "\n", encoding="utf-8")


def read_nvm_cameras(path: Path) -> dict[str, tuple[float, float]]:
    """Per-image (focal px, k1) from an NVM_V3 file, keyed by image stem path (no extension).

    Lines after the camera count: ``name f qw qx qy qz cx cy cz k1 0``.
    """
    lines = path.read_text(encoding="utf-8", errors="replace").splitlines()
    out: dict[str, tuple[float, float]] = {}
    index = 1
    while index < len(lines) and not lines[index].strip():
        index += 1
    try:
        count = int(lines[index].split()[0])
    except (IndexError, ValueError):
        raise DatasetError(f"{path}:{index + 1}: expected the camera count") from None
    for number in range(index + 1, index + 1 + count):
        fields = lines[number].split() if number < len(lines) else []
        if len(fields) < 10:
            raise DatasetError(f"{path}:{number + 1}: expected 'name f qw qx qy qz cx cy cz k1 0'")
        try:
            out[str(Path(fields[0]).with_suffix(""))] = (float(fields[1]), float(fields[9]))
        except ValueError:
            raise DatasetError(f"{path}:{number + 1}: focal or k1 is not a number") from None
    return out


def image_size(path: Path) -> tuple[int, int]:
    """(width, height) from the file header, without decoding pixels."""
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(path) as image:
            return image.size
    except FileNotFoundError:
        raise DatasetError(f"{path}: image does not exist") from None
    except (OSError, UnidentifiedImageError):
        raise DatasetError(f"{path}: image is not readable") from None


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
        info = self._scene_info(folder)
        splits = {split: read_split_file(folder / f) for split, f in SPLIT_FILES.items()}
        cameras = self._cameras(folder, [n for entries in splits.values() for n, _ in entries])
        mask_path = folder / MASK_FILE if (folder / MASK_FILE).is_file() else None
        sequences = {
            split: self._sequences(folder, entries, cameras, mask_path, SPLIT_FILES[split])
            for split, entries in splits.items()
        }
        return Scene(
            dataset=self.name,
            name=scene,
            root=folder,
            train=sequences["train"],
            test=sequences["test"],
            environment=info.get("environment", self.environment),
            extra=info,
        )

    @staticmethod
    def _scene_info(folder: Path) -> dict:
        path = folder / SCENE_INFO_FILE
        if not path.is_file():
            return {}
        try:
            return json.loads(path.read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError) as exc:
            raise DatasetError(f"{path}: not valid JSON ({exc})") from None

    def _cameras(self, folder: Path, names: list[str]) -> dict[str, Camera]:
        """One camera per image name."""
        colmap = folder / "cameras.txt"
        if colmap.is_file():
            cameras = read_colmap_cameras(colmap)
            camera = cameras[min(cameras)]
            return dict.fromkeys(names, camera)
        width, height = image_size(folder / names[0])
        scale = width / NOMINAL_WIDTH
        nvm = folder / "reconstruction.nvm"
        per_image = read_nvm_cameras(nvm) if nvm.is_file() else {}
        if not per_image:
            log.warning(
                "%s: no reconstruction.nvm; assuming focal %.1f px for %dx%d images",
                folder,
                NOMINAL_FOCAL * scale,
                width,
                height,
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
        split_file: str,
    ) -> tuple[Sequence, ...]:
        groups: dict[str, list[Frame]] = {}
        for name, pose in entries:
            path = folder / name
            if not path.is_file():
                raise DatasetError(f"{path}: image listed in {folder / split_file} does not exist")
            group = name.split("/")[0] if "/" in name else "seq"
            groups.setdefault(group, []).append(
                Frame(name, path, pose, cameras[name], mask_path=mask_path)
            )
        return tuple(
            Sequence(group, tuple(sorted(frames, key=lambda f: natural_key(f.name))))
            for group, frames in sorted(groups.items(), key=lambda item: natural_key(item[0]))
        )
