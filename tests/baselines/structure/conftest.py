"""A small test world for the structure-based localizer: textured walls of a street.

Five textured rectangles (two facades, the road, two end walls) are ray-cast for any
camera model of :mod:`locbench.cameras` (2x2 supersampled), so pinhole and fisheye
views share one exact geometry. Scenes are built once per test session.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pytest

from locbench.cameras import Camera, EquidistantFisheyeCamera, PinholeCamera
from locbench.datasets.base import Frame, Sequence
from locbench.geometry import Pose, look_at

WIDTH, HEIGHT = 200, 150


def make_texture(rng: np.random.Generator, size: int = 512) -> np.ndarray:
    """RGB (size, size, 3) float32: multi-scale colour noise plus discs and boxes (corners)."""
    image = np.zeros((size, size, 3), np.float32)
    for cells, weight in ((8, 0.5), (32, 0.3), (128, 0.2)):
        coarse = rng.random((cells, cells, 3)).astype(np.float32)
        image += weight * cv2.resize(coarse, (size, size), interpolation=cv2.INTER_CUBIC)
    image *= 255
    for _ in range(120):
        colour = rng.integers(0, 256, 3).tolist()
        x, y = (int(v) for v in rng.integers(0, size, 2))
        r = int(rng.integers(4, 24))
        if rng.random() < 0.5:
            cv2.circle(image, (x, y), r, colour, -1)
        else:
            cv2.rectangle(image, (x, y), (x + r, y + int(rng.integers(4, 24))), colour, -1)
    return np.clip(image, 0, 255)


@dataclass
class Rectangle:
    """``origin + a u + b v`` for a in [0, width], b in [0, height] (metres), textured."""

    origin: np.ndarray
    u: np.ndarray
    v: np.ndarray
    width: float
    height: float
    texture: np.ndarray

    @property
    def normal(self) -> np.ndarray:
        return np.cross(self.u, self.v)


def street(rng: np.random.Generator, length=40.0, half_width=6.0, height=10.0) -> list[Rectangle]:
    x0 = -5.0
    ex, ey, ez = np.eye(3)
    spec = [
        ([x0, half_width, 0], ex, ez, length, height),
        ([x0, -half_width, 0], ex, ez, length, height),
        ([x0, -half_width, 0], ex, ey, length, 2 * half_width),
        ([x0 + length, -half_width, 0], ey, ez, 2 * half_width, height),
        ([x0, -half_width, 0], ey, ez, 2 * half_width, height),
    ]
    return [Rectangle(np.array(o, float), u, v, w, h, make_texture(rng)) for o, u, v, w, h in spec]


def _bilinear(texture: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    h, w = texture.shape[:2]
    x = np.clip(x, 0, w - 1.001)
    y = np.clip(y, 0, h - 1.001)
    x0, y0 = x.astype(int), y.astype(int)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]
    top = (1 - fx) * texture[y0, x0] + fx * texture[y0, x0 + 1]
    bottom = (1 - fx) * texture[y0 + 1, x0] + fx * texture[y0 + 1, x0 + 1]
    return (1 - fy) * top + fy * bottom


def render(world: list[Rectangle], camera: Camera, cam_from_world: Pose) -> np.ndarray:
    """RGB uint8 (H, W, 3) view; every sample is one ray of the camera model."""
    big = camera.scaled(2)
    rays = big.unproject(big.pixel_grid()) @ cam_from_world.R  # directions in the world
    centre = cam_from_world.centre
    nearest = np.full(len(rays), np.inf)
    colour = np.zeros((len(rays), 3), np.float32)
    for rect in world:
        with np.errstate(divide="ignore", invalid="ignore"):
            t = ((rect.origin - centre) @ rect.normal) / (rays @ rect.normal)
        hit = centre + t[:, None] * rays
        a, b = (hit - rect.origin) @ rect.u, (hit - rect.origin) @ rect.v
        ok = (t > 1e-6) & (t < nearest) & (a >= 0) & (a <= rect.width) & (b >= 0)
        ok &= b <= rect.height
        th, tw = rect.texture.shape[:2]
        x, y = a[ok] / rect.width * tw - 0.5, b[ok] / rect.height * th - 0.5
        colour[ok] = _bilinear(rect.texture, x, y)
        nearest[ok] = t[ok]
    image = colour.reshape(big.height, big.width, 3)
    image = cv2.resize(image, (camera.width, camera.height), interpolation=cv2.INTER_AREA)
    return np.clip(image, 0, 255).astype(np.uint8)


def walk(count: int, y: float, rng: np.random.Generator, x0=0.0, step=2.0) -> list[Pose]:
    """Cameras along the street (+x), looking roughly down it, with jitter."""
    poses = []
    for i in range(count):
        centre = np.array([x0 + step * i, y + rng.uniform(-0.3, 0.3), 1.6 + rng.uniform(-0.1, 0.1)])
        yaw = rng.uniform(-0.25, 0.25)
        target = centre + np.array([np.cos(yaw), np.sin(yaw), rng.uniform(-0.1, 0.1)])
        poses.append(look_at(centre, target))
    return poses


@dataclass
class StreetScene:
    train: tuple[Sequence, ...]
    test: Sequence
    camera: Camera
    root: Path


def write_street(
    root: Path,
    camera: Camera,
    mask: np.ndarray | None = None,
    train_frames: int = 8,
    step: float = 2.0,
) -> StreetScene:
    """Two training walks (``train_frames`` each) and one test walk (4 frames) between them."""
    rng = np.random.default_rng(0)
    world = street(rng)
    mask_path = None
    if mask is not None:
        mask_path = root / "mask.png"
        root.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(mask_path), mask.astype(np.uint8) * 255)

    def sequence(name: str, poses: list[Pose]) -> Sequence:
        frames = []
        for i, pose in enumerate(poses):
            path = root / name / f"frame{i:05d}.png"
            path.parent.mkdir(parents=True, exist_ok=True)
            image = render(world, camera, pose)
            if mask is not None:
                image[~mask] = 0
            cv2.imwrite(str(path), cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
            frames.append(Frame(f"{name}/{path.name}", path, pose, camera, mask_path))
        return Sequence(name, tuple(frames))

    train = (
        sequence("seq1", walk(train_frames, -1.5, rng, step=step)),
        sequence("seq2", walk(train_frames, 1.5, rng, step=step)),
    )
    test = sequence("seq3", walk(4, 0.0, rng, x0=1.0, step=3.0))
    return StreetScene(train, test, camera, root)


@pytest.fixture(scope="session")
def pinhole_street(tmp_path_factory) -> StreetScene:
    camera = PinholeCamera.from_fov(WIDTH, HEIGHT, 90.0)
    return write_street(tmp_path_factory.mktemp("street_pinhole"), camera)


@pytest.fixture(scope="session")
def fisheye_street(tmp_path_factory) -> StreetScene:
    """A 180° equidistant fisheye whose image circle (90° off axis) is masked."""
    camera = EquidistantFisheyeCamera.from_fov(WIDTH, HEIGHT, 180.0)
    return write_street(tmp_path_factory.mktemp("street_fisheye"), camera, camera.angle_mask(90.0))


@pytest.fixture(scope="session")
def street_writer():
    """:func:`write_street` itself, for tests that need their own scene."""
    return write_street
