"""The Multi-FoV dataset (Zhang, Rebecq, Forster, Scaramuzza, ICRA 2016) in its on-disk format.

One folder per scene (e.g. ``urban_pinhole``, ``urban_fisheye``)::

    data/img/img0001_0.png ...        frames, 1-based
    info/groundtruth.txt              ``id tx ty tz qx qy qz qw`` per frame: the camera-to-world
                                      pose (position, then the scalar-last quaternion)
    info/intrinsics.txt               pinhole: ``K = [[f, 0, cx], [0, f, cy], [0, 0, 1]]``;
                                      fisheye: ``width height a0 a1 a2 a3 a4 cx cy`` (the
                                      OCamCalib polynomial), optionally followed by the affine
                                      ``c d e`` and the inverse polynomial (recomputed here)

The camera frame is taken as x right, y down, z forward, as everywhere in locbench.
The dataset is one long trajectory with no train/test split; locbench splits it
into blocks of consecutive frames (``block_frames``, default 100; shorter when
the scene has fewer than four blocks' worth) and holds out every fourth block
for testing, so test frames are never interleaved with training frames.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import numpy as np

from locbench.cameras import Camera, PinholeCamera, register_camera_model
from locbench.datasets.base import Dataset, Frame, Scene, Sequence, file_problem
from locbench.datasets.cambridge import image_size
from locbench.errors import DatasetError, LocbenchError
from locbench.geometry import Pose, quat_to_rotmat, quat_xyzw_to_wxyz
from locbench.textfile import iter_lines, parse_int, parse_number, parse_numbers

PINHOLE_FOCAL, PINHOLE_CENTRE = 329.115520046, (320.0, 240.0)
IMAGE_PATTERN = "data/img/img{:04d}_0.png"
_NUMBER = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"


@register_camera_model
@dataclass(frozen=True)
class OCamCalibCamera(Camera):
    """Scaramuzza's omnidirectional model (OCamCalib), as the Multi-FoV fisheye uses it.

    A pixel ``(u, v)`` (locbench convention, first pixel centre at 0.5) maps to
    ``p = A^-1 (u - 0.5 - cx, v - 0.5 - cy)`` with the affine ``A = [[c, d], [e, 1]]``
    (centre in OCamCalib's 0-based pixel indices), and to the ray
    ``(p_x, p_y, -f(rho))`` with ``rho = |p|`` and ``f(rho) = a0 + a1 rho + ... + a4 rho^4``
    (``a0 < 0``: OCamCalib's camera looks along -z; the sign flip makes z forward).

    pycolmap has no such model: :meth:`to_pycolmap` raises a LocbenchError rather
    than substitute another lens silently.
    """

    a0: float
    a1: float
    a2: float
    a3: float
    a4: float
    cx: float
    cy: float
    c: float = 1.0
    d: float = 0.0
    e: float = 0.0
    model: ClassVar[str] = "OCAMCALIB"  # locbench's name; not a COLMAP model
    param_names: ClassVar[tuple[str, ...]] = (
        "a0", "a1", "a2", "a3", "a4", "cx", "cy", "c", "d", "e",
    )  # fmt: skip

    def _poly(self, rho: np.ndarray) -> np.ndarray:
        return self.a0 + rho * (self.a1 + rho * (self.a2 + rho * (self.a3 + rho * self.a4)))

    def _affine_inverse(self, du: np.ndarray, dv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        det = self.c - self.d * self.e
        return (du - self.d * dv) / det, (-self.e * du + self.c * dv) / det

    def unproject(self, uv):
        uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
        px, py = self._affine_inverse(uv[:, 0] - 0.5 - self.cx, uv[:, 1] - 0.5 - self.cy)
        rays = np.stack([px, py, -self._poly(np.hypot(px, py))], axis=1)
        return rays / np.linalg.norm(rays, axis=1, keepdims=True)

    def _theta_table(self) -> tuple[np.ndarray, np.ndarray]:
        """Off-axis angle as a function of rho, up to the farthest image corner."""
        corners = np.array([[0, 0], [self.width, 0], [0, self.height], [self.width, self.height]])
        px, py = self._affine_inverse(corners[:, 0] - 0.5 - self.cx, corners[:, 1] - 0.5 - self.cy)
        rho = np.linspace(0.0, 1.05 * float(np.max(np.hypot(px, py))), 4097)
        return rho, np.arctan2(rho, -self._poly(rho))

    def project(self, points_cam):
        p = np.asarray(points_cam, dtype=np.float64).reshape(-1, 3)
        rho_table, theta_table = self._theta_table()
        r_xy = np.hypot(p[:, 0], p[:, 1])
        theta = np.arctan2(r_xy, p[:, 2])
        monotone = np.all(np.diff(theta_table) > 0)
        if not monotone:
            raise LocbenchError("OCamCalib polynomial is not monotone over the image")
        valid = (theta <= theta_table[-1]) & (np.linalg.norm(p, axis=1) > 0)
        rho = np.interp(theta, theta_table, rho_table)
        for _ in range(3):  # Newton refinement of atan2(rho, -f(rho)) = theta
            f = -self._poly(rho)
            df = -(self.a1 + rho * (2 * self.a2 + rho * (3 * self.a3 + rho * 4 * self.a4)))
            g = np.arctan2(rho, f) - theta
            dg = (f - rho * df) / np.maximum(rho * rho + f * f, 1e-12)
            rho = rho - g / np.where(np.abs(dg) > 1e-15, dg, 1e-15)
        scale = np.where(r_xy > 1e-12, rho / np.maximum(r_xy, 1e-12), 0.0)
        qx, qy = p[:, 0] * scale, p[:, 1] * scale
        u = self.c * qx + self.d * qy + self.cx + 0.5
        v = self.e * qx + qy + self.cy + 0.5
        return np.stack([u, v], axis=1), valid

    @property
    def horizontal_fov_deg(self) -> float:
        rays = self.unproject(np.array([[0.0, self.cy + 0.5], [float(self.width), self.cy + 0.5]]))
        return float(np.degrees(np.arctan2(np.hypot(*rays[0, :2]), rays[0, 2])
                                + np.arctan2(np.hypot(*rays[1, :2]), rays[1, 2])))  # fmt: skip

    def scaled(self, factor: float) -> Camera:
        # rho scales with the image: f(rho) must scale too, so a_k scales by factor^(1-k).
        return OCamCalibCamera(
            round(self.width * factor),
            round(self.height * factor),
            *(getattr(self, f"a{k}") * factor ** (1 - k) for k in range(5)),
            (self.cx + 0.5) * factor - 0.5,
            (self.cy + 0.5) * factor - 0.5,
            self.c,
            self.d,
            self.e,
        )

    def to_pycolmap(self):
        raise LocbenchError(
            "the Multi-FoV fisheye uses the OCamCalib model, which pycolmap does not "
            "implement; localizers that need a pycolmap camera cannot run on it"
        )


def read_intrinsics(path: Path, first_image: Path | None = None) -> Camera:
    """Parse ``info/intrinsics.txt`` (pinhole ``K = [...]`` or the OCamCalib line)."""
    lines = list(iter_lines(path, "intrinsics file"))
    text = "\n".join(line for _, line in lines)
    numbers = []
    for number, line in lines:
        where = f"{path}:{number}"
        if re.search(r"\d_|_\d", line):  # 1_0 would be read as the two numbers 1 and 0
            raise DatasetError(f"{where}: a number has a '_' digit separator: {line.strip()!r}")
        numbers += [parse_number(x, where, "intrinsics value") for x in re.findall(_NUMBER, line)]
    if "K" in text.split("=")[0] and "=" in text:  # pinhole: a 3x3 matrix
        if len(numbers) != 9:
            raise DatasetError(f"{path}: expected a 3x3 matrix K, found {len(numbers)} numbers")
        k = np.array(numbers).reshape(3, 3)
        if first_image is not None:
            width, height = image_size(first_image)
        else:
            width, height = int(round(2 * k[0, 2])), int(round(2 * k[1, 2]))
        return PinholeCamera(width, height, k[0, 0], k[1, 1], k[0, 2], k[1, 2])
    if len(numbers) < 9:
        raise DatasetError(
            f"{path}: expected 'width height a0 a1 a2 a3 a4 cx cy [c d e ...]', "
            f"found {len(numbers)} numbers"
        )
    width, height = int(numbers[0]), int(numbers[1])
    if width <= 0 or height <= 0 or numbers[0] != width or numbers[1] != height:
        raise DatasetError(f"{path}: image size {numbers[0]:g} x {numbers[1]:g} is not valid")
    coeffs = numbers[2:7]
    cx, cy = numbers[7], numbers[8]
    affine = numbers[9:12] if len(numbers) >= 12 else [1.0, 0.0, 0.0]
    if coeffs[0] >= 0:
        raise DatasetError(f"{path}: OCamCalib a0 must be negative (got {coeffs[0]:g})")
    camera = OCamCalibCamera(width, height, *coeffs, cx, cy, *affine)
    rho, theta = camera._theta_table()
    if not np.all(np.diff(theta) > 0):
        raise DatasetError(f"{path}: OCamCalib polynomial is not monotone over the image")
    return camera


def read_groundtruth(path: Path) -> list[tuple[int, Pose]]:
    """``id tx ty tz qx qy qz qw`` lines (camera-to-world) as (id, cam_from_world)."""
    out = []
    for number, line in iter_lines(path, "ground-truth file"):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        fields = line.split()
        where = f"{path}:{number}"
        if len(fields) != 8:
            raise DatasetError(f"{where}: expected 8 columns 'id tx ty tz qx qy qz qw'")
        frame_id = parse_int(fields[0], where, "frame id")
        values = parse_numbers(fields[1:], where, "pose value")
        if np.linalg.norm(values[3:]) < 1e-8:
            raise DatasetError(f"{where}: zero quaternion")
        world_from_cam = quat_to_rotmat(quat_xyzw_to_wxyz(values[3:]))
        rotation = world_from_cam.T
        out.append((frame_id, Pose(rotation, -rotation @ values[:3])))
    if not out:
        raise DatasetError(f"{path}: no poses listed")
    return out


class MultiFovDataset(Dataset):
    """Multi-FoV scenes: every sub-folder of the root with ``info/groundtruth.txt``.

    Args:
        block_frames: length of the consecutive-frame blocks of the split; every
            fourth block is a test sequence, the others are training sequences.
    """

    name = "multifov"
    description = "Multi-FoV (Zhang et al. 2016): synthetic urban / room, pinhole and fisheye"

    def __init__(self, block_frames: int = 100):
        if block_frames < 1:
            raise LocbenchError("block_frames must be at least 1")
        self.block_frames = block_frames

    def scene_names(self, root: Path) -> list[str]:
        root = Path(root)
        if not root.is_dir():
            raise DatasetError(f"{root}: dataset root is not a folder")
        names = [p.name for p in root.iterdir() if (p / "info" / "groundtruth.txt").is_file()]
        if not names and (root / "info" / "groundtruth.txt").is_file():
            raise DatasetError(
                f"{root}: this is a scene folder; pass its parent as --root ({root.parent})"
            )
        return sorted(names)

    def load_scene(self, root: Path, scene: str) -> Scene:
        folder = Path(root) / scene
        truth = folder / "info" / "groundtruth.txt"
        if not truth.is_file():
            known = ", ".join(self.scene_names(root)) or "none"
            raise DatasetError(f"unknown scene {scene!r} under {root} (found: {known})")
        poses = sorted(read_groundtruth(truth), key=lambda item: item[0])
        first = folder / IMAGE_PATTERN.format(poses[0][0])
        camera = read_intrinsics(folder / "info" / "intrinsics.txt", first)
        frames = []
        for frame_id, pose in poses:
            name = IMAGE_PATTERN.format(frame_id)
            path = folder / name
            problem = file_problem(path)
            if problem:
                raise DatasetError(f"{path}: image listed in {truth} (id {frame_id}) {problem}")
            frames.append(Frame(name, path, pose, camera))
        train, test = [], []
        # Short scenes get shorter blocks, so that there are at least four.
        size = max(1, min(self.block_frames, len(frames) // 4))
        for start in range(0, len(frames), size):
            block = tuple(frames[start : start + size])
            index = start // size
            target = test if index % 4 == 3 else train
            target.append(Sequence(f"block{index + 1:03d}", block))
        if not test:  # fewer than four blocks: hold out the last one
            test.append(train.pop())
        if not train:
            raise DatasetError(f"{folder}: too few frames to split into training and test")
        indoor = any(word in scene.lower() for word in ("room", "vfr", "indoor"))
        return Scene(
            dataset=self.name,
            name=scene,
            root=folder,
            train=tuple(train),
            test=tuple(test),
            environment="indoor" if indoor else "outdoor",
            extra={"camera_model": camera.model, "block_frames": size},
        )
