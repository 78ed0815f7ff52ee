"""Walks through a world: camera poses of training and test sequences.

Every walk follows the world's free-space path; test walks differ from training walks
as separate Cambridge recordings do, so a test frame is never a training frame
re-sampled. Poses are ``cam_from_world``. How the walks differ, and the head's
orientation: docs/datasets.md, "The built-in synthetic world".
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from locbench.errors import LocbenchError
from locbench.geometry import Pose

# Camera axes in world coordinates for a camera looking along +x with z up: the
# columns are the camera's x (right = -y), y (down = -z) and z (forward = +x) axes.
_LOOK_ALONG_X = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


@dataclass(frozen=True)
class WalkStyle:
    """How one walk moves and looks around (angles in degrees, lengths in metres)."""

    direction: int  # +1 along the path, -1 against it
    lateral_m: float  # offset from the path, to the left of the path's direction
    weave_m: float  # amplitude of slow lateral weaving
    pace_unevenness: float  # 0: constant spacing; < 1 keeps the walk monotone
    yaw_deg: float
    yaw_period_m: float
    pitch_deg: float  # mean pitch, positive up
    pitch_amp_deg: float
    roll_deg: float
    bob_m: float
    phase: float  # radians, de-synchronizes the oscillations of different walks
    span_fraction: float  # fraction of the training stretch this walk covers


def camera_rotation(yaw: float, pitch: float, roll: float) -> np.ndarray:
    """``world_from_cam`` rotation (3, 3) for yaw about +z, pitch up, roll (radians)."""
    cy, sy = math.cos(yaw), math.sin(yaw)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cr, sr = math.cos(roll), math.sin(roll)
    rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    ry = np.array([[cp, 0.0, -sp], [0.0, 1.0, 0.0], [sp, 0.0, cp]])  # tilts +x towards +z
    rx = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
    return rz @ ry @ rx @ _LOOK_ALONG_X


def pose_from(centre_world: np.ndarray, yaw: float, pitch: float, roll: float) -> Pose:
    """A ``cam_from_world`` pose from a camera centre (m) and head angles (rad)."""
    world_from_cam = camera_rotation(yaw, pitch, roll)
    rotation = world_from_cam.T
    return Pose(rotation, -rotation @ np.asarray(centre_world, float))


class PathCurve:
    """Arc-length parametrization of a polyline (P, 2) in the ground plane."""

    def __init__(self, points_xy: np.ndarray):
        self.points = np.asarray(points_xy, float)
        seg = np.linalg.norm(np.diff(self.points, axis=0), axis=1)
        self.s = np.r_[0.0, np.cumsum(seg)]
        self.length = float(self.s[-1])

    def position(self, s: np.ndarray) -> np.ndarray:
        return np.stack(
            [np.interp(s, self.s, self.points[:, k]) for k in range(2)], axis=-1
        )  # (N, 2)

    def tangent(self, s: np.ndarray, window: float = 0.5) -> np.ndarray:
        """Unit tangent (N, 2), from a central difference over ``window`` metres."""
        a = self.position(np.clip(s - window, 0, self.length))
        b = self.position(np.clip(s + window, 0, self.length))
        d = b - a
        return d / np.maximum(np.linalg.norm(d, axis=-1, keepdims=True), 1e-12)


def walk_styles(world, n_train: int, n_test: int, seed: int):
    """Styles of the training and of the test walks (deterministic given ``seed``)."""
    rng = np.random.default_rng([seed, 101])
    lanes = np.asarray(world.lane_offsets_m, float)
    scale = world.lateral_m
    urban = world.name == "urban-canyon"
    train = []
    for i in range(n_train):
        lane = lanes[i % len(lanes)] * (1.0 - 0.15 * (i // len(lanes)))
        train.append(
            WalkStyle(
                direction=1 if i % 2 == 0 else -1,
                lateral_m=float(lane + rng.uniform(-0.03, 0.03) * scale),
                weave_m=0.05 * scale,
                pace_unevenness=0.1,
                yaw_deg=float(rng.uniform(6, 10)),
                yaw_period_m=25.0 if urban else 6.0,
                pitch_deg=float(rng.uniform(2, 5) if urban else rng.uniform(-2, 2)),
                pitch_amp_deg=2.0,
                roll_deg=1.0,
                bob_m=0.02,
                phase=float(rng.uniform(0, 2 * np.pi)),
                span_fraction=1.0,
            )
        )
    gaps = (lanes[:-1] + lanes[1:]) / 2 if len(lanes) > 1 else lanes + 0.5 * scale
    test = []
    for j in range(n_test):
        lane = gaps[(j * 2 + 1) % len(gaps)] if len(gaps) else 0.0
        test.append(
            WalkStyle(
                direction=-1 if j % 2 == 0 else 1,
                lateral_m=float(lane + rng.uniform(-0.05, 0.05) * scale),
                weave_m=0.12 * scale,
                pace_unevenness=0.35,
                yaw_deg=float(rng.uniform(14, 20)),
                yaw_period_m=17.0 if urban else 4.5,
                pitch_deg=float(rng.uniform(-3, 8) if urban else rng.uniform(-6, 6)),
                pitch_amp_deg=5.0,
                roll_deg=3.0,
                bob_m=0.04,
                phase=float(rng.uniform(0, 2 * np.pi)),
                span_fraction=0.9,
            )
        )
    return train, test


def training_stretch(world, frames: int, spacing_m: float) -> tuple[float, float]:
    """The arc-length interval (m) of the path that training walks cover."""
    curve = PathCurve(world.path_xy)
    length = (frames - 1) * spacing_m
    margin = 1.0
    if length > curve.length - 2 * margin:
        usable = curve.length - 2 * margin
        most = usable / max(frames - 1, 1)
        raise LocbenchError(
            f"option frame_spacing_m: {frames} frames {spacing_m:g} m apart need "
            f"{length:.0f} m, longer than the {world.name} path ({usable:.0f} m); "
            f"use a spacing of at most {most:.2f} m or fewer frames"
        )
    start = (curve.length - length) / 2
    return start, start + length


def walk_poses(world, style: WalkStyle, frames: int, stretch: tuple[float, float], seed: int):
    """Poses (``cam_from_world``) and walking headings of one walk.

    Returns:
        poses: list of ``frames`` Pose objects.
        headings: (frames, 2) unit walking direction in the ground plane (no head motion).
    """
    curve = PathCurve(world.path_xy)
    a, b = stretch
    centre, half = (a + b) / 2, (b - a) / 2 * style.span_fraction
    x = np.linspace(0.0, 1.0, frames) if frames > 1 else np.zeros(1)
    # Uneven pace: a monotone warp of [0, 1] (derivative 1 + u cos > 0 for u < 1).
    warp = x + style.pace_unevenness * np.sin(2 * np.pi * x + style.phase) / (2 * np.pi)
    warp -= style.pace_unevenness * np.sin(style.phase) / (2 * np.pi)
    warp /= max(warp[-1], 1e-9) if frames > 1 else 1.0
    along = centre - half + 2 * half * warp
    if style.direction < 0:
        along = along[::-1]
    xy = curve.position(along)
    path_tangent = curve.tangent(along)
    path_left = np.stack([-path_tangent[:, 1], path_tangent[:, 0]], axis=1)
    # The lane is an offset to the left of the path itself, whichever way the walk goes.
    lateral = style.lateral_m + style.weave_m * np.sin(
        2 * np.pi * along / (3.1 * style.yaw_period_m) + style.phase
    )
    lateral = np.clip(lateral, -world.lateral_m, world.lateral_m)
    xy = xy + path_left * lateral[:, None]
    tangent = path_tangent * style.direction
    rng = np.random.default_rng([seed, 202, int(style.phase * 1e6)])
    z = (
        world.floor_height(xy[:, 1])
        + world.camera_height_m
        + style.bob_m * rng.uniform(-1, 1, frames)
    )
    heading = np.arctan2(tangent[:, 1], tangent[:, 0])
    ang = 2 * np.pi * along / style.yaw_period_m + style.phase
    yaw = heading + np.radians(style.yaw_deg) * np.sin(ang)
    pitch = np.radians(style.pitch_deg + style.pitch_amp_deg * np.sin(0.7 * ang + 1.0))
    roll = np.radians(style.roll_deg * np.sin(1.3 * ang + 2.0))
    poses = [
        pose_from(np.array([xy[k, 0], xy[k, 1], z[k]]), yaw[k], pitch[k], roll[k])
        for k in range(frames)
    ]
    return poses, tangent
