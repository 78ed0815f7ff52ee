"""Camera models: project, unproject, and their pycolmap equivalents.

Pixel coordinates follow COLMAP: the centre of the top-left pixel is (0.5, 0.5),
x to the right, y down. Camera frame: x right, y down, z forward (optical axis).
Every model is pure numpy; :meth:`Camera.to_pycolmap` builds the pycolmap
camera with the same parameters, named as pycolmap names the model.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, replace
from typing import ClassVar

import numpy as np

from locbench.errors import DatasetError
from locbench.textfile import iter_lines, parse_int, parse_numbers


@dataclass(frozen=True)
class Camera(ABC):
    """An intrinsic camera model for images of ``width`` x ``height`` pixels."""

    width: int
    height: int
    model: ClassVar[str]  # pycolmap / COLMAP model name
    param_names: ClassVar[tuple[str, ...]]

    @property
    def params(self) -> np.ndarray:
        """Parameters in pycolmap's order (``param_names``)."""
        return np.array([getattr(self, name) for name in self.param_names], dtype=np.float64)

    @abstractmethod
    def project(self, points_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Project camera-frame points (N, 3) to pixels (N, 2).

        Returns:
            uv: pixel coordinates (N, 2); meaningless where ``valid`` is False.
            valid: (N,) bool, the point is in front of the lens and inside its model.
        """

    @abstractmethod
    def unproject(self, uv: np.ndarray) -> np.ndarray:
        """Unit viewing rays (N, 3) in the camera frame for pixels (N, 2)."""

    @property
    @abstractmethod
    def horizontal_fov_deg(self) -> float:
        """Field of view across the image width, degrees."""

    def scaled(self, factor: float) -> Camera:
        """The same lens for an image resized by ``factor`` (focal and centre scale)."""
        values = {}
        for name in self.param_names:
            value = getattr(self, name)
            values[name] = value * factor if name in ("f", "fx", "fy", "cx", "cy") else value
        width, height = round(self.width * factor), round(self.height * factor)
        return replace(self, width=width, height=height, **values)

    def pixel_grid(self) -> np.ndarray:
        """Centres of all pixels (H*W, 2), row-major."""
        u, v = np.meshgrid(np.arange(self.width) + 0.5, np.arange(self.height) + 0.5)
        return np.stack([u.ravel(), v.ravel()], axis=1)

    def to_pycolmap(self):
        """The equivalent ``pycolmap.Camera``."""
        import pycolmap

        return pycolmap.Camera(
            model=self.model, width=self.width, height=self.height, params=self.params.tolist()
        )

    def to_colmap_line(self, camera_id: int = 1) -> str:
        """A line of COLMAP's ``cameras.txt``: ``ID MODEL WIDTH HEIGHT PARAMS...``."""
        params = " ".join(repr(float(p)) for p in self.params)
        return f"{camera_id} {self.model} {self.width} {self.height} {params}"

    def to_dict(self) -> dict:
        return {
            "model": self.model,
            "width": self.width,
            "height": self.height,
            "params": self.params.tolist(),
        }


def _split_z(points_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    p = np.asarray(points_cam, dtype=np.float64).reshape(-1, 3)
    return p[:, 0], p[:, 1], p[:, 2]


@dataclass(frozen=True)
class PinholeCamera(Camera):
    """Perspective projection ``u = fx x/z + cx`` (pycolmap ``PINHOLE``)."""

    fx: float
    fy: float
    cx: float
    cy: float
    model: ClassVar[str] = "PINHOLE"
    param_names: ClassVar[tuple[str, ...]] = ("fx", "fy", "cx", "cy")

    @classmethod
    def from_fov(cls, width: int, height: int, horizontal_fov_deg: float) -> PinholeCamera:
        """Square pixels, centred principal point, given horizontal field of view."""
        if not 0 < horizontal_fov_deg < 180:
            raise ValueError(f"pinhole field of view must be in (0, 180), got {horizontal_fov_deg}")
        f = (width / 2) / np.tan(np.radians(horizontal_fov_deg) / 2)
        return cls(width, height, f, f, width / 2, height / 2)

    def project(self, points_cam):
        x, y, z = _split_z(points_cam)
        valid = z > 1e-9
        zs = np.where(valid, z, 1.0)
        uv = np.stack([self.fx * x / zs + self.cx, self.fy * y / zs + self.cy], axis=1)
        return uv, valid

    def unproject(self, uv):
        uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
        rays = np.stack(
            [(uv[:, 0] - self.cx) / self.fx, (uv[:, 1] - self.cy) / self.fy, np.ones(len(uv))],
            axis=1,
        )
        return rays / np.linalg.norm(rays, axis=1, keepdims=True)

    @property
    def horizontal_fov_deg(self) -> float:
        left = np.arctan(self.cx / self.fx)
        right = np.arctan((self.width - self.cx) / self.fx)
        return float(np.degrees(left + right))


@dataclass(frozen=True)
class SimpleRadialCamera(Camera):
    """Pinhole with one radial term ``d = 1 + k r^2`` (pycolmap ``SIMPLE_RADIAL``).

    Cambridge Landmarks' ``reconstruction.nvm`` gives focal and k1 per image.
    """

    f: float
    cx: float
    cy: float
    k: float
    model: ClassVar[str] = "SIMPLE_RADIAL"
    param_names: ClassVar[tuple[str, ...]] = ("f", "cx", "cy", "k")

    def project(self, points_cam):
        x, y, z = _split_z(points_cam)
        valid = z > 1e-9
        zs = np.where(valid, z, 1.0)
        xn, yn = x / zs, y / zs
        d = 1.0 + self.k * (xn * xn + yn * yn)
        uv = np.stack([self.f * xn * d + self.cx, self.f * yn * d + self.cy], axis=1)
        return uv, valid

    def unproject(self, uv):
        uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
        xd, yd = (uv[:, 0] - self.cx) / self.f, (uv[:, 1] - self.cy) / self.f
        radius_d = np.hypot(xd, yd)
        radius_u = radius_d.copy()
        for _ in range(30):  # Newton on r_d = r_u (1 + k r_u^2)
            residual = radius_u * (1 + self.k * radius_u**2) - radius_d
            slope = 1 + 3 * self.k * radius_u**2
            radius_u = radius_u - residual / np.where(np.abs(slope) > 1e-12, slope, 1e-12)
        ratio = np.where(radius_d > 1e-12, radius_u / np.where(radius_d > 1e-12, radius_d, 1), 1)
        xn, yn = xd * ratio, yd * ratio
        rays = np.stack([xn, yn, np.ones(len(uv))], axis=1)
        return rays / np.linalg.norm(rays, axis=1, keepdims=True)

    @property
    def horizontal_fov_deg(self) -> float:
        rays = self.unproject(np.array([[0.0, self.cy], [self.width, self.cy]]))
        return float(np.degrees(np.arccos(np.clip(rays[0] @ rays[1], -1, 1))))


@dataclass(frozen=True)
class EquidistantFisheyeCamera(Camera):
    """Equidistant fisheye ``r = f * theta`` (pycolmap ``FISHEYE``: fx, fy, cx, cy).

    ``theta`` is the angle between the ray and the optical axis, so rays up to
    and beyond 90° off axis are represented (a 180° lens needs that).
    """

    fx: float
    fy: float
    cx: float
    cy: float
    model: ClassVar[str] = "FISHEYE"
    param_names: ClassVar[tuple[str, ...]] = ("fx", "fy", "cx", "cy")

    @classmethod
    def from_fov(
        cls, width: int, height: int, horizontal_fov_deg: float
    ) -> EquidistantFisheyeCamera:
        """Field of view across the image width; square pixels, centred principal point."""
        if not 0 < horizontal_fov_deg <= 180:
            raise ValueError(
                f"equidistant fisheye field of view must be in (0, 180], got {horizontal_fov_deg}"
            )
        f = (width / 2) / np.radians(horizontal_fov_deg / 2)
        return cls(width, height, f, f, width / 2, height / 2)

    def project(self, points_cam):
        x, y, z = _split_z(points_cam)
        rho = np.hypot(x, y)
        theta = np.arctan2(rho, z)
        valid = (rho > 0) | (z > 0)
        scale = np.where(
            rho > 1e-12, theta / np.where(rho > 1e-12, rho, 1.0), 1.0 / np.maximum(z, 1e-12)
        )
        uv = np.stack([self.fx * x * scale + self.cx, self.fy * y * scale + self.cy], axis=1)
        return uv, valid

    def unproject(self, uv):
        uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
        mx, my = (uv[:, 0] - self.cx) / self.fx, (uv[:, 1] - self.cy) / self.fy
        theta = np.hypot(mx, my)
        sin_over = np.where(theta > 1e-12, np.sin(theta) / np.where(theta > 1e-12, theta, 1.0), 1.0)
        return np.stack([mx * sin_over, my * sin_over, np.cos(theta)], axis=1)

    @property
    def horizontal_fov_deg(self) -> float:
        return float(np.degrees(self.cx / self.fx + (self.width - self.cx) / self.fx))

    def angle_mask(self, max_angle_deg: float) -> np.ndarray:
        """(H, W) bool: pixels whose ray is at most ``max_angle_deg`` off axis (image circle)."""
        rays = self.unproject(self.pixel_grid())
        inside = rays[:, 2] >= np.cos(np.radians(max_angle_deg)) - 1e-12
        return inside.reshape(self.height, self.width)


CAMERA_MODELS: dict[str, type[Camera]] = {
    cls.model: cls for cls in (PinholeCamera, SimpleRadialCamera, EquidistantFisheyeCamera)
}


def register_camera_model(cls: type[Camera]) -> type[Camera]:
    """Add a camera model (class decorator) so :func:`camera_from_colmap` knows it."""
    CAMERA_MODELS[cls.model] = cls
    return cls


def camera_from_colmap(model: str, width: int, height: int, params) -> Camera:
    """Build a camera from a COLMAP model name and parameter list."""
    if model == "SIMPLE_PINHOLE":  # f, cx, cy
        f, cx, cy = params
        return PinholeCamera(int(width), int(height), f, f, cx, cy)
    if model == "SIMPLE_FISHEYE":
        f, cx, cy = params
        return EquidistantFisheyeCamera(int(width), int(height), f, f, cx, cy)
    if model not in CAMERA_MODELS:
        known = ", ".join(sorted([*CAMERA_MODELS, "SIMPLE_PINHOLE", "SIMPLE_FISHEYE"]))
        raise ValueError(f"unsupported camera model {model!r} (supported: {known})")
    cls = CAMERA_MODELS[model]
    if len(params) != len(cls.param_names):
        raise ValueError(f"camera model {model} takes {len(cls.param_names)} parameters")
    return cls(int(width), int(height), *(float(p) for p in params))


def read_colmap_cameras(path) -> dict[int, Camera]:
    """Read COLMAP's ``cameras.txt`` (``ID MODEL WIDTH HEIGHT PARAMS...``; '#' comments)."""
    cameras: dict[int, Camera] = {}
    for number, line in iter_lines(path, "cameras file"):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        fields = line.split()
        where = f"{path}:{number}"
        if len(fields) < 4:
            raise DatasetError(
                f"{where}: bad camera line (expected ID MODEL WIDTH HEIGHT PARAMS...)"
            )
        camera_id = parse_int(fields[0], where, "camera id")
        width, height = (parse_int(x, where, "image size") for x in fields[2:4])
        params = parse_numbers(fields[4:], where, "camera parameter")
        try:
            cameras[camera_id] = camera_from_colmap(fields[1], width, height, list(params))
        except (ValueError, TypeError) as exc:
            raise DatasetError(f"{where}: bad camera line ({exc})") from None
    if not cameras:
        raise DatasetError(f"{path}: no camera defined")
    return cameras
