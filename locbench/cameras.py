"""Camera models: project, unproject, and their pycolmap equivalents.

Pure numpy models of COLMAP's cameras, built from COLMAP's model names by
:func:`camera_from_colmap`; :meth:`Camera.to_pycolmap` builds the pycolmap camera with
the same parameters. The pixel and camera-frame conventions and the list of models:
docs/methods/metrics.md, "Conventions".
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, fields, is_dataclass, replace
from functools import cached_property
from typing import ClassVar

import numpy as np

from locbench.errors import DatasetError
from locbench.textfile import iter_lines, parse_int, parse_numbers


class _FieldsAfterSize:
    """``param_names`` by default: the dataclass fields after ``width`` and ``height``, the
    constructor's order (pycolmap's), so that a model names each parameter once."""

    def __get__(self, camera: Camera | None, cls: type[Camera]) -> tuple[str, ...]:
        # () while @dataclass builds the class itself (it reads every class attribute)
        return tuple(f.name for f in fields(cls))[2:] if is_dataclass(cls) else ()


@dataclass(frozen=True)
class Camera(ABC):
    """An intrinsic camera model for images of ``width`` x ``height`` pixels."""

    width: int
    height: int
    model: ClassVar[str]  # pycolmap / COLMAP model name
    param_names: ClassVar[tuple[str, ...]] = _FieldsAfterSize()  # type: ignore[assignment]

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
        """Unit viewing rays (N, 3) in the camera frame for pixels (N, 2).

        A row is NaN where the model has no ray for the pixel (past the image of a
        distorted lens, see :class:`DistortedCamera`); pinhole and equidistant
        fisheye lenses have a ray for every pixel.
        """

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

    def angle_mask(self, max_angle_deg: float) -> np.ndarray:
        """(H, W) bool: pixels whose ray is at most ``max_angle_deg`` off axis (image circle).

        A pixel without a ray (NaN, outside a distorted lens's image) is outside.
        """
        rays = self.unproject(self.pixel_grid())
        with np.errstate(invalid="ignore"):
            inside = rays[:, 2] >= np.cos(np.radians(max_angle_deg)) - 1e-12
        return inside.reshape(self.height, self.width)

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


def _perspective_depth(z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(zs, valid)`` for points at depths ``z`` (N,): valid in front of the lens; ``zs`` is
    ``z`` there and 1 elsewhere, so the division by it stays finite."""
    valid = z > 1e-9
    return np.where(valid, z, 1.0), valid


def _fisheye_scale(
    x: np.ndarray, y: np.ndarray, z: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(scale, theta, valid)``, each (N,): ``(x, y) * scale`` is ``theta`` (radians off the
    optical axis) along the ray's azimuth; valid for every ray but the one straight back."""
    rho = np.hypot(x, y)
    theta = np.arctan2(rho, z)
    scale = np.where(
        rho > 1e-12, theta / np.where(rho > 1e-12, rho, 1.0), 1.0 / np.maximum(z, 1e-12)
    )
    return scale, theta, (rho > 0) | (z > 0)


def _normalized(
    uv: np.ndarray, focal: tuple[float, float], cx: float, cy: float
) -> tuple[np.ndarray, np.ndarray]:
    """Pixels (N, 2) as normalized coordinates ``((u - cx) / fx, (v - cy) / fy)``, each (N,)."""
    uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    return (uv[:, 0] - cx) / focal[0], (uv[:, 1] - cy) / focal[1]


def _unit_rays(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Unit rays (N, 3) through the points ``(x, y, 1)`` of the normalized plane."""
    rays = np.stack([x, y, np.ones(len(x))], axis=1)
    return rays / np.linalg.norm(rays, axis=1, keepdims=True)


def _rays_from_theta(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Unit rays (N, 3) of theta-scaled coordinates ``(x, y) = theta * direction``: the ray
    is ``(sin theta direction, cos theta)``, defined beyond 90° off axis."""
    theta = np.hypot(x, y)
    sin_over = np.where(theta > 1e-12, np.sin(theta) / np.where(theta > 1e-12, theta, 1.0), 1.0)
    return np.stack([x * sin_over, y * sin_over, np.cos(theta)], axis=1)


@dataclass(frozen=True)
class _FocalPair(Camera):
    """Focal lengths and principal point in pixels, as COLMAP lists them first."""

    fx: float
    fy: float
    cx: float
    cy: float

    @property
    def focal(self) -> tuple[float, float]:
        """(fx, fy) in pixels."""
        return self.fx, self.fy


@dataclass(frozen=True)
class _SingleFocal(Camera):
    """One focal length for both axes and the principal point, pixels."""

    f: float
    cx: float
    cy: float

    @property
    def focal(self) -> tuple[float, float]:
        """(f, f) in pixels."""
        return self.f, self.f


@dataclass(frozen=True)
class PinholeCamera(_FocalPair):
    """Perspective projection ``u = fx x/z + cx`` (pycolmap ``PINHOLE``)."""

    model: ClassVar[str] = "PINHOLE"

    @classmethod
    def from_fov(cls, width: int, height: int, horizontal_fov_deg: float) -> PinholeCamera:
        """Square pixels, centred principal point, given horizontal field of view."""
        if not 0 < horizontal_fov_deg < 180:
            raise ValueError(f"pinhole field of view must be in (0, 180), got {horizontal_fov_deg}")
        f = (width / 2) / np.tan(np.radians(horizontal_fov_deg) / 2)
        return cls(width, height, f, f, width / 2, height / 2)

    def project(self, points_cam):
        x, y, z = _split_z(points_cam)
        zs, valid = _perspective_depth(z)
        uv = np.stack([self.fx * x / zs + self.cx, self.fy * y / zs + self.cy], axis=1)
        return uv, valid

    def unproject(self, uv):
        return _unit_rays(*_normalized(uv, self.focal, self.cx, self.cy))

    @property
    def horizontal_fov_deg(self) -> float:
        left = np.arctan(self.cx / self.fx)
        right = np.arctan((self.width - self.cx) / self.fx)
        return float(np.degrees(left + right))


@dataclass(frozen=True)
class EquidistantFisheyeCamera(_FocalPair):
    """Equidistant fisheye ``r = f * theta`` (pycolmap ``FISHEYE``: fx, fy, cx, cy).

    ``theta`` is the angle between the ray and the optical axis, so rays up to
    and beyond 90° off axis are represented (a 180° lens needs that).
    """

    model: ClassVar[str] = "FISHEYE"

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
        scale, _, valid = _fisheye_scale(x, y, z)
        uv = np.stack([self.fx * x * scale + self.cx, self.fy * y * scale + self.cy], axis=1)
        return uv, valid

    def unproject(self, uv):
        return _rays_from_theta(*_normalized(uv, self.focal, self.cx, self.cy))

    @property
    def horizontal_fov_deg(self) -> float:
        return float(np.degrees(self.cx / self.fx + (self.width - self.cx) / self.fx))


@dataclass(frozen=True)
class Distortion:
    """COLMAP's lens distortion of normalized coordinates, all its models in one form.

    ``(x, y)`` maps to ``(x R + 2 p1 x y + p2 (r^2 + 2 x^2) + sx1 r^2,
    y R + 2 p2 x y + p1 (r^2 + 2 y^2) + sy1 r^2)`` with ``r^2 = x^2 + y^2`` and the
    rational radial factor ``R = (1 + a1 r^2 + a2 r^4 + a3 r^6 + a4 r^8) /
    (1 + b1 r^2 + b2 r^4 + b3 r^6)``: RADIAL sets a1, a2; OPENCV adds p1, p2;
    FULL_OPENCV uses a1..a3 (k1, k2, k3) over b1..b3 (k4, k5, k6); the fisheye
    models apply it to ``theta``-scaled coordinates (OPENCV_FISHEYE: a1..a4 = k1..k4).
    """

    a: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    b: tuple[float, float, float] = (0.0, 0.0, 0.0)
    p1: float = 0.0
    p2: float = 0.0
    sx1: float = 0.0
    sy1: float = 0.0

    def radial(self, r2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """R and dR/d(r^2) at ``r2``."""
        a1, a2, a3, a4 = self.a
        b1, b2, b3 = self.b
        num = 1 + r2 * (a1 + r2 * (a2 + r2 * (a3 + r2 * a4)))
        dnum = a1 + r2 * (2 * a2 + r2 * (3 * a3 + r2 * 4 * a4))
        den = 1 + r2 * (b1 + r2 * (b2 + r2 * b3))
        dden = b1 + r2 * (2 * b2 + r2 * 3 * b3)
        return num / den, (dnum * den - num * dden) / (den * den)

    def apply(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Distorted coordinates of undistorted ``(x, y)`` (each (N,))."""
        r2 = x * x + y * y
        radial, _ = self.radial(r2)
        xy = x * y
        xd = x * radial + 2 * self.p1 * xy + self.p2 * (r2 + 2 * x * x) + self.sx1 * r2
        yd = y * radial + 2 * self.p2 * xy + self.p1 * (r2 + 2 * y * y) + self.sy1 * r2
        return xd, yd

    def jacobian(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, ...]:
        """d(xd, yd)/d(x, y) as its four entries (j_xx, j_xy, j_yx, j_yy), each (N,)."""
        radial, slope = self.radial(x * x + y * y)
        cross = 2 * x * y * slope
        j_xx = radial + 2 * x * x * slope + 2 * self.p1 * y + 6 * self.p2 * x + 2 * self.sx1 * x
        j_xy = cross + 2 * self.p1 * x + 2 * self.p2 * y + 2 * self.sx1 * y
        j_yx = cross + 2 * self.p2 * y + 2 * self.p1 * x + 2 * self.sy1 * x
        j_yy = radial + 2 * y * y * slope + 2 * self.p2 * x + 6 * self.p1 * y + 2 * self.sy1 * y
        return j_xx, j_xy, j_yx, j_yy

    def undistort(
        self, xd: np.ndarray, yd: np.ndarray, iterations: int = 100, skip: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Invert :meth:`apply` by Newton's method, vectorized (COLMAP's IterativeUndistortion).

        As COLMAP does, each step is clipped to ``max(0.1 |x|, 0.1)`` (a trust region
        that keeps strong distortion from overshooting), starting from the distorted
        point. Unlike COLMAP, which stops at a step of 1e-5, a point iterates until
        its step is below 1e-15 (relative; or ``iterations``), so the result is exact
        to rounding; points that have stopped drop out of the batch. Returns
        ``(x, y, converged)``: converged where the distortion of the solution lands
        within 1e-12 of ``(xd, yd)`` (about 1e-9 px). Points in ``skip`` (bool (N,),
        known to have no solution) are not iterated and come back not converged.
        """
        x, y = xd.copy(), yd.copy()
        active = np.arange(len(x)) if skip is None else np.flatnonzero(~skip)
        for _ in range(iterations):
            xa, ya = x[active], y[active]
            fx, fy = self.apply(xa, ya)
            rx, ry = fx - xd[active], fy - yd[active]
            j_xx, j_xy, j_yx, j_yy = self.jacobian(xa, ya)
            det = j_xx * j_yy - j_xy * j_yx
            det = np.where(np.abs(det) > 1e-300, det, 1e-300)
            step_x = (j_yy * rx - j_xy * ry) / det
            step_y = (j_xx * ry - j_yx * rx) / det
            step2 = step_x * step_x + step_y * step_y
            radius2 = np.maximum((xa * xa + ya * ya) * 0.01, 0.01)
            shrink = np.where(step2 > radius2, np.sqrt(radius2 / np.maximum(step2, 1e-300)), 1.0)
            x[active], y[active] = xa - step_x * shrink, ya - step_y * shrink
            # A NaN step (a non-finite input) stops too; the residual check below flags it.
            active = active[step2 > 1e-30 * np.maximum(1.0, xa * xa + ya * ya)]
            if not len(active):
                break
        fx, fy = self.apply(x, y)
        with np.errstate(invalid="ignore"):
            converged = np.hypot(fx - xd, fy - yd) <= 1e-12 * np.maximum(1.0, np.hypot(xd, yd))
        if skip is not None:
            converged &= ~skip
        return x, y, converged

    def monotone_limit(self, upper: float) -> float:
        """Largest radius in (0, upper] up to which the radial part of the map is one-to-one.

        Beyond the first radius where ``d(r R(r^2))/dr`` stops being positive (or the
        rational denominator reaches zero), a point would land on pixels that nearer
        points already occupy: :meth:`DistortedCamera.project` calls such points
        invalid. Tangential and thin-prism terms are ignored here (they are small).
        """
        r = np.linspace(0.0, upper, 20001)[1:]
        r2 = r * r
        radial, slope = self.radial(r2)
        b1, b2, b3 = self.b
        den = 1 + r2 * (b1 + r2 * (b2 + r2 * b3))
        bad = ~((radial + 2 * r2 * slope > 0) & (den > 0))
        if not bad.any():
            return upper
        first = int(np.argmax(bad))
        return float(r[first - 1]) if first > 0 else 0.0


@dataclass(frozen=True)
class DistortedCamera(Camera):
    """A COLMAP model with lens distortion: focal, principal point, distortion.

    Projection as COLMAP's ``ImgFromCam``: normalized coordinates ``(x/z, y/z)``
    (or, for ``fisheye`` models, ``theta (x, y) / |(x, y)|`` with ``theta`` the angle
    off the optical axis), distorted by :meth:`distortion`, then
    ``u = fx xd + cx``, ``v = fy yd + cy``. Unprojection inverts the distortion
    by Newton's method as COLMAP's ``CamFromImg`` does, to 1e-12 in normalized
    units; a pixel that no ray in the model's one-to-one range reaches
    (outside the lens's image) gets a NaN ray, as pycolmap returns NaN.

    Fisheye models here take rays up to and beyond 90° off axis (``theta`` from
    ``atan2``), like :class:`EquidistantFisheyeCamera`; COLMAP's own projection goes
    through ``x/z`` and so stops short of 90°, where the two otherwise agree.
    Subclasses name their parameters as pycolmap does; ``scaled`` scales the
    focal lengths and principal point and leaves the distortion as it is.
    """

    fisheye: ClassVar[bool] = False

    @property
    @abstractmethod
    def focal(self) -> tuple[float, float]:
        """(fx, fy) in pixels (one shared ``f`` for the single-focal models)."""

    @abstractmethod
    def distortion(self) -> Distortion:
        """The distortion's coefficients in the general form of :class:`Distortion`."""

    @cached_property
    def _limit(self) -> float:
        """Largest undistorted radius (``x/z`` plane, or ``theta`` for fisheyes) projected."""
        # A pinhole ray 87° off axis has r = tan(87°) ~ 19; fisheyes stop at theta = pi.
        return self.distortion().monotone_limit(np.pi if self.fisheye else 20.0)

    def project(self, points_cam):
        x, y, z = _split_z(points_cam)
        if self.fisheye:
            scale, theta, valid = _fisheye_scale(x, y, z)
            xn, yn = x * scale, y * scale
            valid &= theta <= self._limit
        else:
            zs, valid = _perspective_depth(z)
            xn, yn = x / zs, y / zs
            valid &= np.hypot(xn, yn) <= self._limit
        xd, yd = self.distortion().apply(xn, yn)
        (fx, fy), cx, cy = self.focal, self.cx, self.cy  # type: ignore[attr-defined]
        return np.stack([fx * xd + cx, fy * yd + cy], axis=1), valid

    def unproject(self, uv):
        xd, yd = _normalized(uv, self.focal, self.cx, self.cy)  # type: ignore[attr-defined]
        # Pixels well past the farthest the lens reaches (radially) have no ray: skip
        # their Newton iterations, which would run to the cap for nothing. The 5%
        # margin leaves room for the tangential terms the radial bound ignores.
        reach = self._limit * self.distortion().radial(np.array([self._limit**2]))[0][0]
        with np.errstate(invalid="ignore"):
            skip = ~(np.hypot(xd, yd) <= 1.05 * reach + 1e-9)
        x, y, ok = self.distortion().undistort(xd, yd, skip=skip)
        ok &= np.hypot(x, y) <= self._limit * (1 + 1e-9)
        rays = _rays_from_theta(x, y) if self.fisheye else _unit_rays(x, y)
        rays[~ok] = np.nan
        return rays

    @property
    def horizontal_fov_deg(self) -> float:
        """Off-axis angles of the left and right border at the principal point's row, summed.

        NaN when the model does not reach the image border.
        """
        return _fov_across_row(self, self.cy)  # type: ignore[attr-defined]


def _fov_across_row(camera: Camera, row: float) -> float:
    """Degrees between the rays of the left and the right image border at pixel ``row``
    (their off-axis angles summed; NaN where the model has no ray there)."""
    rays = camera.unproject(np.array([[0.0, row], [float(camera.width), row]]))
    return float(np.degrees(np.arctan2(np.hypot(rays[:, 0], rays[:, 1]), rays[:, 2]).sum()))


@dataclass(frozen=True)
class _RadialTangential(_FocalPair):
    """OpenCV's first four distortion terms (radial k1 k2, tangential p1 p2), which
    FULL_OPENCV and THIN_PRISM_FISHEYE extend."""

    k1: float
    k2: float
    p1: float
    p2: float


@dataclass(frozen=True)
class SimpleRadialCamera(_SingleFocal, DistortedCamera):
    """Pinhole with one radial term ``d = 1 + k r^2`` (pycolmap ``SIMPLE_RADIAL``).

    Cambridge Landmarks' ``reconstruction.nvm`` gives focal and k1 per image.
    """

    k: float
    model: ClassVar[str] = "SIMPLE_RADIAL"

    def distortion(self) -> Distortion:
        return Distortion(a=(self.k, 0.0, 0.0, 0.0))


@dataclass(frozen=True)
class RadialCamera(_SingleFocal, DistortedCamera):
    """Pinhole with two radial terms ``R = 1 + k1 r^2 + k2 r^4`` (COLMAP ``RADIAL``)."""

    k1: float
    k2: float
    model: ClassVar[str] = "RADIAL"

    def distortion(self) -> Distortion:
        return Distortion(a=(self.k1, self.k2, 0.0, 0.0))


@dataclass(frozen=True)
class OpenCVCamera(_RadialTangential, DistortedCamera):
    """OpenCV's radial-tangential model, k1 k2 p1 p2 (COLMAP ``OPENCV``)."""

    model: ClassVar[str] = "OPENCV"

    def distortion(self) -> Distortion:
        return Distortion(a=(self.k1, self.k2, 0.0, 0.0), p1=self.p1, p2=self.p2)


@dataclass(frozen=True)
class FullOpenCVCamera(_RadialTangential, DistortedCamera):
    """OpenCV's rational model (COLMAP ``FULL_OPENCV``).

    ``R = (1 + k1 r^2 + k2 r^4 + k3 r^6) / (1 + k4 r^2 + k5 r^4 + k6 r^6)`` plus p1, p2.
    """

    k3: float
    k4: float
    k5: float
    k6: float
    model: ClassVar[str] = "FULL_OPENCV"

    def distortion(self) -> Distortion:
        return Distortion(
            a=(self.k1, self.k2, self.k3, 0.0), b=(self.k4, self.k5, self.k6), p1=self.p1,
            p2=self.p2,
        )  # fmt: skip


@dataclass(frozen=True)
class OpenCVFisheyeCamera(_FocalPair, DistortedCamera):
    """OpenCV's fisheye model (COLMAP ``OPENCV_FISHEYE``).

    ``theta_d = theta (1 + k1 theta^2 + k2 theta^4 + k3 theta^6 + k4 theta^8)``, the
    pixel ``f theta_d`` from the principal point along the ray's azimuth.
    """

    k1: float
    k2: float
    k3: float
    k4: float
    model: ClassVar[str] = "OPENCV_FISHEYE"
    fisheye: ClassVar[bool] = True

    def distortion(self) -> Distortion:
        return Distortion(a=(self.k1, self.k2, self.k3, self.k4))


@dataclass(frozen=True)
class SimpleRadialFisheyeCamera(_SingleFocal, DistortedCamera):
    """Equidistant fisheye with ``theta_d = theta (1 + k theta^2)`` (``SIMPLE_RADIAL_FISHEYE``)."""

    k: float
    model: ClassVar[str] = "SIMPLE_RADIAL_FISHEYE"
    fisheye: ClassVar[bool] = True

    def distortion(self) -> Distortion:
        return Distortion(a=(self.k, 0.0, 0.0, 0.0))


@dataclass(frozen=True)
class RadialFisheyeCamera(_SingleFocal, DistortedCamera):
    """Equidistant fisheye, ``theta_d = theta (1 + k1 theta^2 + k2 theta^4)``.

    COLMAP ``RADIAL_FISHEYE``.
    """

    k1: float
    k2: float
    model: ClassVar[str] = "RADIAL_FISHEYE"
    fisheye: ClassVar[bool] = True

    def distortion(self) -> Distortion:
        return Distortion(a=(self.k1, self.k2, 0.0, 0.0))


@dataclass(frozen=True)
class ThinPrismFisheyeCamera(_RadialTangential, DistortedCamera):
    """Fisheye with radial k1..k4, tangential p1 p2 and thin prism sx1 sy1.

    COLMAP ``THIN_PRISM_FISHEYE`` (the radial polynomial in ``theta``, as OPENCV_FISHEYE).
    """

    k3: float
    k4: float
    sx1: float
    sy1: float
    model: ClassVar[str] = "THIN_PRISM_FISHEYE"
    fisheye: ClassVar[bool] = True

    def distortion(self) -> Distortion:
        return Distortion(
            a=(self.k1, self.k2, self.k3, self.k4), p1=self.p1, p2=self.p2, sx1=self.sx1,
            sy1=self.sy1,
        )  # fmt: skip


@dataclass(frozen=True)
class FOVCamera(_FocalPair):
    """Devernay and Faugeras' field-of-view model (COLMAP ``FOV``: fx, fy, cx, cy, omega).

    The normalized radius ``r = |(x/z, y/z)|`` becomes ``r_d = atan(2 r tan(omega/2)) / omega``,
    inverted in closed form: ``r = tan(r_d omega) / (2 tan(omega/2))``. These are the
    exact formulas; COLMAP (models.h, ``FOVCameraModel::Distortion``) switches to a
    Taylor expansion for ``omega^2 < 1e-4`` whose correction terms have the signs of
    the inverse's, so pycolmap differs from them (by ~1e-3 px at omega = 0.005) there.
    """

    omega: float
    model: ClassVar[str] = "FOV"

    def _tan_half(self) -> float:
        return float(np.tan(self.omega / 2))

    def project(self, points_cam):
        x, y, z = _split_z(points_cam)
        zs, valid = _perspective_depth(z)
        xn, yn = x / zs, y / zs
        r = np.hypot(xn, yn)
        if self.omega == 0:
            factor = np.ones_like(r)
        else:
            # r -> 0: atan(2 r t) / (r omega) -> 2 t / omega.
            safe = np.where(r > 1e-12, r, 1.0)
            factor = np.where(
                r > 1e-12,
                np.arctan(2 * safe * self._tan_half()) / (safe * self.omega),
                2 * self._tan_half() / self.omega,
            )
        uv = np.stack([self.fx * xn * factor + self.cx, self.fy * yn * factor + self.cy], axis=1)
        return uv, valid

    def unproject(self, uv):
        xd, yd = _normalized(uv, self.focal, self.cx, self.cy)
        r_d = np.hypot(xd, yd)
        if self.omega == 0:
            factor, reached = np.ones_like(r_d), np.ones(len(r_d), bool)
        else:
            # Past r_d omega = 90° the ray would be behind the lens: no pixel of the model.
            reached = np.abs(r_d * self.omega) < np.pi / 2
            safe = np.where(r_d > 1e-12, r_d, 1.0)
            factor = np.where(
                r_d > 1e-12,
                np.tan(np.where(reached, safe, 0.0) * self.omega) / (safe * 2 * self._tan_half()),
                self.omega / (2 * self._tan_half()),
            )
        rays = _unit_rays(xd * factor, yd * factor)
        rays[~reached] = np.nan
        return rays

    @property
    def horizontal_fov_deg(self) -> float:
        return _fov_across_row(self, self.cy)


CAMERA_MODELS: dict[str, type[Camera]] = {
    cls.model: cls
    for cls in (
        PinholeCamera,
        SimpleRadialCamera,
        EquidistantFisheyeCamera,
        RadialCamera,
        OpenCVCamera,
        FullOpenCVCamera,
        OpenCVFisheyeCamera,
        SimpleRadialFisheyeCamera,
        RadialFisheyeCamera,
        ThinPrismFisheyeCamera,
        FOVCamera,
    )
}

# COLMAP models with one focal length that a two-focal class represents exactly
# (fx = fy = f): model -> (class, parameter names as COLMAP lists them).
_SINGLE_FOCAL_ALIASES: dict[str, tuple[type[Camera], tuple[str, ...]]] = {
    "SIMPLE_PINHOLE": (PinholeCamera, ("f", "cx", "cy")),
    "SIMPLE_FISHEYE": (EquidistantFisheyeCamera, ("f", "cx", "cy")),
}


def register_camera_model(cls: type[Camera]) -> type[Camera]:
    """Add a camera model (class decorator) so :func:`camera_from_colmap` knows it."""
    CAMERA_MODELS[cls.model] = cls
    return cls


def supported_camera_models() -> list[str]:
    """COLMAP (and kapture) model names :func:`camera_from_colmap` accepts, sorted."""
    return sorted([*CAMERA_MODELS, *_SINGLE_FOCAL_ALIASES])


def camera_from_colmap(model, width: int, height: int, params) -> Camera:
    """Build a camera from a COLMAP model name and its parameter list (pycolmap's order).

    ``model`` is the name as COLMAP's ``cameras.txt`` and kapture's ``sensors.txt``
    write it (a ``pycolmap.CameraModelId`` works too). SIMPLE_PINHOLE becomes a
    :class:`PinholeCamera` and SIMPLE_FISHEYE an :class:`EquidistantFisheyeCamera`
    with ``fx = fy = f`` (so they write back as PINHOLE / FISHEYE, the same lens).

    Raises:
        ValueError: an unknown model (the message names it and lists the supported
            ones), a wrong number of parameters (it names the model and the
            expected parameters), a non-finite parameter, a focal length that is
            not positive or an empty image size; loaders add the camera id and file.
    """
    name = getattr(model, "name", model)  # pycolmap.CameraModelId -> its name
    if name in _SINGLE_FOCAL_ALIASES:
        cls, names = _SINGLE_FOCAL_ALIASES[name]
    elif name in CAMERA_MODELS:
        cls = CAMERA_MODELS[name]
        names = cls.param_names
    else:
        known = ", ".join(supported_camera_models())
        raise ValueError(f"unsupported camera model {name!r} (supported: {known})")
    try:
        params = [float(p) for p in params]
    except (TypeError, ValueError):
        raise ValueError(
            f"camera model {name}: parameters {list(params)!r} are not numbers"
        ) from None
    if len(params) != len(names):
        raise ValueError(
            f"camera model {name} takes {len(names)} parameters ({', '.join(names)}), "
            f"got {len(params)}"
        )
    bad = [n for n, p in zip(names, params, strict=True) if not np.isfinite(p)]
    bad += [n for n, p in zip(names, params, strict=True) if n in ("f", "fx", "fy") and not p > 0]
    if bad:
        values = ", ".join(f"{n}={p!r}" for n, p in zip(names, params, strict=True) if n in bad)
        raise ValueError(
            f"camera model {name}: {values} (parameters must be finite, focal lengths positive)"
        )
    if not (int(width) > 0 and int(height) > 0):
        raise ValueError(f"camera model {name}: image size {width}x{height} is not positive")
    if name in _SINGLE_FOCAL_ALIASES:
        f, cx, cy = params
        params = [f, f, cx, cy]
    return cls(int(width), int(height), *params)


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
