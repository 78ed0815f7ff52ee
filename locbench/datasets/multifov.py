"""The Multi-FoV dataset (Zhang, Rebecq, Forster, Scaramuzza, ICRA 2016) as it is published.

Six scenes, ``rpg_{urban,vfr}_{pinhole,fisheye,cata}``, each from its two archives
(``<scene>_info`` and ``<scene>_data``, merged or side by side); the pinhole ``K`` or the
OCamCalib calibration of ``info/intrinsics.txt`` (:func:`valid_pixels` bounds the
image circle), and the split into held-out blocks of ``block_frames`` frames: the
layout and its rules are in docs/datasets.md, "Multi-FoV".
"""

from __future__ import annotations

import hashlib
import re
from dataclasses import dataclass
from pathlib import Path, PurePosixPath
from typing import ClassVar

import numpy as np

from locbench.cameras import Camera, PinholeCamera, register_camera_model
from locbench.datasets.base import (
    Dataset,
    Frame,
    Scene,
    Sequence,
    check_image_sizes,
    check_inside,
    image_size,
)
from locbench.errors import DatasetError, LocbenchError
from locbench.geometry import Pose, quat_to_rotmat, quat_xyzw_to_wxyz
from locbench.textfile import iter_lines, parse_int, parse_number, parse_numbers

PINHOLE_FOCAL, PINHOLE_CENTRE = 329.115520046, (320.0, 240.0)
IMAGE_PATTERN = "data/img/img{:04d}_0.png"
INFO_SUFFIX, DATA_SUFFIX = "_info", "_data"  # the two archives' folders: <scene>_info, <scene>_data
# A pixel is valid when the calibration's projection returns its ray to within this
# (pixels): half a pixel, so the ray lands back in the pixel it came from.
VALID_TOLERANCE_PX = 0.5
MIN_VALID_FRACTION = 0.1  # below it, the two polynomials of a calibration do not belong together
_NUMBER = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"


@register_camera_model
@dataclass(frozen=True)
class OCamCalibCamera(Camera):
    """Scaramuzza's omnidirectional model (OCamCalib), as Multi-FoV's fisheye and
    catadioptric lenses use it, following zhangzichao/omni_cam (``src/ocam.cpp``).

    A pixel ``(u, v)`` (locbench convention, first pixel centre at 0.5) maps to
    ``p = A^-1 (u - 0.5 - cx, v - 0.5 - cy)`` (centre in OCamCalib's 0-based pixel
    indices) with the affine correction ``A = [[1, e], [d, c]]``: omni_cam's
    ``distortionToAffineCorrection``, OCamCalib's row-major ``[[c, d], [e, 1]]`` in
    column-first (u, v) order. The ray is ``(p_x, p_y, -f(rho))`` with ``rho = |p|``
    and ``f(rho) = a0 + a1 rho + ... + a4 rho^4`` (``a0 < 0``: OCamCalib's camera
    looks along -z; the sign flip makes z forward), as ``OCam::backProject3``.
    :meth:`project` inverts that exactly (omni_cam evaluates a fitted inverse
    polynomial instead, which agrees to its fitting error).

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
        """``A^-1 (du, dv)`` for ``A = [[1, e], [d, c]]`` (pixels, affine-corrected)."""
        det = self.c - self.d * self.e
        return (self.c * du - self.e * dv) / det, (-self.d * du + dv) / det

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
        u = qx + self.e * qy + self.cx + 0.5
        v = self.d * qx + self.c * qy + self.cy + 0.5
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
            "the Multi-FoV fisheye and catadioptric lenses use the OCamCalib model, which "
            "pycolmap does not implement; localizers that need a pycolmap camera cannot run on it"
        )


@dataclass(frozen=True)
class Calibration:
    """What ``info/intrinsics.txt`` gives.

    Attributes:
        camera: the lens (pinhole or OCamCalib), at the images' size.
        inverse_polynomial: OCamCalib's projection ``rho(theta) = sum_k b_k theta^k``
            (theta: the ray's elevation above the image plane, radians; rho: pixels),
            ``()`` when the file has none (a pinhole always).
    """

    camera: Camera
    inverse_polynomial: tuple[float, ...] = ()


def read_calibration(path: Path, first_image: Path | None = None) -> Calibration:
    """Parse ``info/intrinsics.txt``: pinhole ``K = [...]`` or omni_cam's OCamCalib line.

    ``first_image`` gives the pinhole's image size (else ``2 cx`` x ``2 cy``); the
    OCamCalib line carries its own. The OCamCalib numbers are, in omni_cam's
    ``OCam::loadOCam`` order, ``width height a0..a4 cx cy [c d e [b0..b11]]``; fewer
    than 12 inverse coefficients are the same polynomial with zeros after (as
    omni_cam's ``scripts/matlab_to_cpp.py`` pads them).
    """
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
        return Calibration(PinholeCamera(width, height, k[0, 0], k[1, 1], k[0, 2], k[1, 2]))
    form = "'width height a0 a1 a2 a3 a4 cx cy [c d e [up to 12 inverse coefficients]]'"
    if len(numbers) < 9 or len(numbers) in (10, 11) or len(numbers) > 24:
        raise DatasetError(f"{path}: expected {form}, found {len(numbers)} numbers")
    width, height = int(numbers[0]), int(numbers[1])
    if width <= 0 or height <= 0 or numbers[0] != width or numbers[1] != height:
        raise DatasetError(f"{path}: image size {numbers[0]:g} x {numbers[1]:g} is not valid")
    coeffs = numbers[2:7]
    cx, cy = numbers[7], numbers[8]
    affine = numbers[9:12] if len(numbers) >= 12 else [1.0, 0.0, 0.0]
    if coeffs[0] >= 0:
        raise DatasetError(f"{path}: OCamCalib a0 must be negative (got {coeffs[0]:g})")
    c, d, e = affine
    if abs(c - d * e) < 1e-9:
        raise DatasetError(f"{path}: the affine correction c d e = {c:g} {d:g} {e:g} is singular")
    camera = OCamCalibCamera(width, height, *coeffs, cx, cy, *affine)
    rho, theta = camera._theta_table()
    if not np.all(np.diff(theta) > 0):
        raise DatasetError(f"{path}: OCamCalib polynomial is not monotone over the image")
    return Calibration(camera, tuple(numbers[12:]))


def read_intrinsics(path: Path, first_image: Path | None = None) -> Camera:
    """The camera of ``info/intrinsics.txt`` (see :func:`read_calibration`)."""
    return read_calibration(path, first_image).camera


def valid_pixels(calibration: Calibration, tolerance_px: float = VALID_TOLERANCE_PX) -> np.ndarray:
    """(H, W) bool: the pixels whose ray the calibration describes.

    An OCamCalib calibration is a pair of polynomials fitted over the lens's image
    circle (or annulus): the backprojection ``f(rho)`` and the projection
    ``rho(theta)``. Outside the region they were fitted on, the fitted projection
    departs fast from the exact inverse (omni_cam's ``test/ocam_param.txt``: below
    0.01 px to rho = 244 px, 0.5 px at 274 px, 31 px at the image corner), so a
    pixel is valid when omni_cam's ``OCam::project3`` with the file's own inverse
    polynomial returns its backprojected ray to within ``tolerance_px`` of the pixel.
    All pixels are valid without an inverse polynomial (and for a pinhole), since
    the loader refuses a backprojection that is not one-to-one over the image.
    """
    camera = calibration.camera
    valid = np.ones((camera.height, camera.width), bool)
    if not calibration.inverse_polynomial or not isinstance(camera, OCamCalibCamera):
        return valid
    uv = camera.pixel_grid().reshape(-1, 2)
    rays = camera.unproject(uv)
    # omni_cam's project3: theta = atan(-z / |xy|), rho = sum b_k theta^k, then the affine.
    xy = np.hypot(rays[:, 0], rays[:, 1])
    theta = np.arctan2(-rays[:, 2], xy)
    rho = np.polynomial.polynomial.polyval(theta, calibration.inverse_polynomial)
    scale = np.divide(rho, xy, out=np.zeros_like(rho), where=xy > 0)
    qx, qy = rays[:, 0] * scale, rays[:, 1] * scale
    u = qx + camera.e * qy + camera.cx + 0.5
    v = camera.d * qx + camera.c * qy + camera.cy + 0.5
    error = np.hypot(u - uv[:, 0], v - uv[:, 1])
    return (error <= tolerance_px).reshape(camera.height, camera.width)


def mask_file(calibration: Calibration, source: Path, folder: Path | None = None) -> Path | None:
    """A PNG of :func:`valid_pixels` (255 valid) in the cache, or None when all are valid.

    ``source`` is the calibration's file, named when no pixel is valid; ``folder``
    replaces the cache folder.

    Kept under ``$LOCBENCH_CACHE/multifov-masks`` (the dataset's own folders are
    left untouched), named by the calibration's hash, and rewritten when it differs.
    """
    import cv2

    from locbench.store import default_cache_dir, write_bytes

    valid = valid_pixels(calibration)
    if valid.all():
        return None
    if valid.mean() < MIN_VALID_FRACTION:  # a thin ring where a wrong fit crosses the right one
        raise DatasetError(
            f"{source}: the inverse polynomial returns the rays of only {valid.mean():.1%} of "
            f"the pixels to within {VALID_TOLERANCE_PX} px; it does not belong to this "
            "backprojection"
        )
    camera = calibration.camera
    key = f"{camera.to_colmap_line(1)} {calibration.inverse_polynomial!r} {VALID_TOLERANCE_PX}"
    digest = hashlib.sha256(key.encode()).hexdigest()[:16]
    path = (folder or default_cache_dir() / "multifov-masks") / f"{digest}.png"
    _, png = cv2.imencode(".png", valid.astype(np.uint8) * 255)
    data = png.tobytes()
    try:
        # rewritten when absent or not byte-identical (damaged): the encoding is deterministic
        if not path.is_file() or path.read_bytes() != data:
            path.parent.mkdir(parents=True, exist_ok=True)
            write_bytes(path, data)
    except OSError as exc:
        raise DatasetError(
            f"{path}: cannot write the valid-pixel mask ({exc.strerror or exc}); "
            "set LOCBENCH_CACHE to a writable folder"
        ) from None
    return path


def read_groundtruth(path: Path) -> list[tuple[int, Pose]]:
    """``id tx ty tz qx qy qz qw`` lines (camera-to-world) as (id, cam_from_world).

    An id listed twice is an error naming both lines.
    """
    out, seen = [], {}
    for number, line in iter_lines(path, "ground-truth file"):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        fields = line.split()
        where = f"{path}:{number}"
        if len(fields) != 8:
            raise DatasetError(f"{where}: expected 8 columns 'id tx ty tz qx qy qz qw'")
        frame_id = parse_int(fields[0], where, "frame id")
        if frame_id in seen:
            raise DatasetError(
                f"{where}: frame id {frame_id} is listed twice (first on line {seen[frame_id]})"
            )
        seen[frame_id] = number
        values = parse_numbers(fields[1:], where, "pose value")
        if np.linalg.norm(values[3:]) < 1e-8:
            raise DatasetError(f"{where}: zero quaternion")
        world_from_cam = quat_to_rotmat(quat_xyzw_to_wxyz(values[3:]))
        rotation = world_from_cam.T
        out.append((frame_id, Pose(rotation, -rotation @ values[:3])))
    if not out:
        raise DatasetError(f"{path}: no poses listed")
    return out


def read_images(path: Path) -> dict[int, tuple[str, int]]:
    """``info/images.txt``: ``id seconds path`` lines as id -> (frame name, line number).

    The frame name is ``data/<path>``, the image relative to the scene's data folder.
    An id or a path listed twice, or a path leaving ``data/``, is an error naming the line.
    """
    out: dict[int, tuple[str, int]] = {}
    names: dict[str, int] = {}
    for number, line in iter_lines(path, "image list"):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        fields = line.split()
        where = f"{path}:{number}"
        if len(fields) != 3:
            raise DatasetError(f"{where}: expected 3 columns 'id seconds path', got {len(fields)}")
        frame_id = parse_int(fields[0], where, "image id")
        parse_number(fields[1], where, "time (seconds)")
        check_inside(fields[2], where, "data/")
        name = str(PurePosixPath("data") / fields[2])
        if frame_id in out:
            raise DatasetError(
                f"{where}: image id {frame_id} is listed twice (first on line {out[frame_id][1]})"
            )
        if name in names:
            raise DatasetError(
                f"{where}: image {fields[2]!r} is listed twice (first on line {names[name]})"
            )
        out[frame_id] = (name, number)
        names[name] = number
    if not out:
        raise DatasetError(f"{path}: no images listed")
    return out


@dataclass(frozen=True)
class SceneFolders:
    """Where one scene's two archives were unpacked.

    Attributes:
        info: the folder holding ``info/`` (``<scene>/`` or ``<scene>_info/``).
        data: the folder holding ``data/`` (``<scene>/`` or ``<scene>_data/``); frame
            names are relative to it.
    """

    info: Path
    data: Path


def _holds_info(folder: Path) -> bool:
    return (folder / "info" / "groundtruth.txt").is_file()


class MultiFovDataset(Dataset):
    """Multi-FoV scenes: every sub-folder of the root with ``info/groundtruth.txt``,
    named as its folder (``<scene>_info`` as ``<scene>``, its images in ``<scene>_data``).

    Args:
        block_frames: length of the consecutive-frame blocks of the split; every
            fourth block is a test sequence, the others are training sequences.
    """

    name = "multifov"
    description = (
        "Multi-FoV (Zhang et al. 2016): synthetic urban canyon and room (vfr), "
        "pinhole, fisheye and catadioptric"
    )

    def __init__(self, block_frames: int = 100):
        if block_frames < 1:
            raise LocbenchError("block_frames must be at least 1")
        self.block_frames = block_frames

    def scene_names(self, root: Path) -> list[str]:
        root = Path(root)
        if not root.is_dir():
            raise DatasetError(f"{root}: dataset root is not a folder")
        names = set()
        for path in root.iterdir():
            if _holds_info(path):
                names.add(
                    path.name[: -len(INFO_SUFFIX)] if path.name.endswith(INFO_SUFFIX) else path.name
                )
        if not names and (_holds_info(root) or (root / "data" / "img").is_dir()):
            raise DatasetError(
                f"{root}: this is a scene folder; pass its parent as --root ({root.parent})"
            )
        return sorted(names)

    def scene_folders(self, root: Path, scene: str) -> SceneFolders:
        """The info and data folders of ``scene`` under ``root``, in either layout."""
        root = Path(root)
        merged, info = root / scene, root / f"{scene}{INFO_SUFFIX}"
        if _holds_info(merged) and _holds_info(info):
            raise DatasetError(
                f"{root}: scene {scene!r} is there twice, in {merged.name}/ and {info.name}/ "
                "(keep one)"
            )
        if _holds_info(merged):
            return SceneFolders(merged, merged)
        if _holds_info(info):
            data = root / f"{scene}{DATA_SUFFIX}"
            if (info / "data").is_dir():  # the data archive unpacked into the info folder
                data = info
            elif not (data / "data").is_dir():
                raise DatasetError(
                    f"{data}: the images of {info.name}/ are missing (unpack "
                    f"{scene}{DATA_SUFFIX}.tar.gz there, to give {data.name}/data/img/)"
                )
            return SceneFolders(info, data)
        known = self.scene_names(root)
        hint = f"; the dataset's name is {'rpg_' + scene!r}" if f"rpg_{scene}" in known else ""
        raise DatasetError(
            f"unknown scene {scene!r} under {root} (found: {', '.join(known) or 'none'}){hint}"
        )

    def load_scene(self, root: Path, scene: str) -> Scene:
        folders = self.scene_folders(root, scene)
        truth = folders.info / "info" / "groundtruth.txt"
        poses = dict(read_groundtruth(truth))
        listing = folders.info / "info" / "images.txt"
        if listing.is_file():
            images = read_images(listing)
            for frame_id, (name, number) in images.items():
                if frame_id not in poses:
                    raise DatasetError(
                        f"{listing}:{number}: image id {frame_id} ({name}) has no pose in {truth}"
                    )
            listed = {frame_id: (name, listing) for frame_id, (name, _) in images.items()}
        else:
            listed = {frame_id: (IMAGE_PATTERN.format(frame_id), truth) for frame_id in poses}
        ids = sorted(listed)
        # Every image's header (not its pixels): one camera per scene.
        size = check_image_sizes(
            (folders.data / listed[frame_id][0], listed[frame_id][1]) for frame_id in ids
        )
        intrinsics = folders.info / "info" / "intrinsics.txt"
        calibration = read_calibration(intrinsics, folders.data / listed[ids[0]][0])
        camera = calibration.camera
        if (camera.width, camera.height) != size:
            raise DatasetError(
                f"{intrinsics}: the calibration is for {camera.width}x{camera.height} images "
                f"but {folders.data / listed[ids[0]][0]} is {size[0]}x{size[1]}"
            )
        mask_path = mask_file(calibration, intrinsics)
        frames = [
            Frame(listed[i][0], folders.data / listed[i][0], poses[i], camera, mask_path=mask_path)
            for i in ids
        ]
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
            raise DatasetError(f"{folders.info}: too few frames to split into training and test")
        indoor = any(word in scene.lower() for word in ("room", "vfr", "indoor"))
        return Scene(
            dataset=self.name,
            name=scene,
            root=folders.data,
            train=tuple(train),
            test=tuple(test),
            environment="indoor" if indoor else "outdoor",
            extra={
                "camera_model": camera.model,
                "block_frames": size,
                "valid_pixels": "all" if mask_path is None else "mask from the calibration",
            },
        )
