"""Rigid poses, quaternions and pose errors.

Conventions (see DESIGN.md): a :class:`Pose` holds ``cam_from_world`` (R, t),
``x_cam = R @ x_world + t``; the camera centre is ``c = -R.T @ t``.
Quaternions are (w, x, y, z), unit, with w >= 0. This module is pure numpy.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

_EPS = 1e-12


def normalize_quat(q_wxyz: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) on the w >= 0 hemisphere. Shape (4,) or (N, 4)."""
    q = np.asarray(q_wxyz, dtype=np.float64)
    norm = np.linalg.norm(q, axis=-1, keepdims=True)
    if np.any(norm < _EPS) or not np.all(np.isfinite(q)):
        raise ValueError(f"quaternion {q.tolist()} has zero norm or is not finite")
    q = q / norm
    sign = np.where(q[..., :1] < 0, -1.0, 1.0)
    return q * sign


def quat_to_rotmat(q_wxyz: np.ndarray) -> np.ndarray:
    """Rotation matrix (3, 3) of a quaternion (w, x, y, z); normalizes first."""
    w, x, y, z = normalize_quat(q_wxyz)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def rotmat_to_quat(rotation: np.ndarray) -> np.ndarray:
    """Quaternion (w, x, y, z), w >= 0, of a rotation matrix (3, 3).

    Shepperd's method: picks the largest diagonal term, so it is stable for
    every angle including 180°.
    """
    m = np.asarray(rotation, dtype=np.float64)
    trace = np.trace(m)
    diag = np.diag(m)
    i = int(np.argmax(np.r_[trace, diag]))
    if i == 0:
        s = 2.0 * np.sqrt(max(1.0 + trace, _EPS))
        q = [0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s]
    elif i == 1:
        s = 2.0 * np.sqrt(max(1.0 + m[0, 0] - m[1, 1] - m[2, 2], _EPS))
        q = [(m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s]
    elif i == 2:
        s = 2.0 * np.sqrt(max(1.0 - m[0, 0] + m[1, 1] - m[2, 2], _EPS))
        q = [(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s]
    else:
        s = 2.0 * np.sqrt(max(1.0 - m[0, 0] - m[1, 1] + m[2, 2], _EPS))
        q = [(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s]
    return normalize_quat(np.array(q))


def quat_xyzw_to_wxyz(q_xyzw: np.ndarray) -> np.ndarray:
    """Reorder a scalar-last quaternion (pycolmap, scipy, Multi-FoV) to (w, x, y, z)."""
    q = np.asarray(q_xyzw, dtype=np.float64)
    return np.concatenate([q[..., 3:], q[..., :3]], axis=-1)


def quat_wxyz_to_xyzw(q_wxyz: np.ndarray) -> np.ndarray:
    """Reorder a (w, x, y, z) quaternion to scalar-last (x, y, z, w) for pycolmap."""
    q = np.asarray(q_wxyz, dtype=np.float64)
    return np.concatenate([q[..., 1:], q[..., :1]], axis=-1)


def project_to_rotation(matrix: np.ndarray) -> np.ndarray:
    """Nearest rotation (Frobenius norm) to a 3x3 matrix, via SVD."""
    u, _, vt = np.linalg.svd(np.asarray(matrix, dtype=np.float64))
    d = np.sign(np.linalg.det(u @ vt))
    return u @ np.diag([1.0, 1.0, d]) @ vt


def rotation_angle_deg(rotation: np.ndarray) -> float:
    """Angle of a rotation matrix in degrees, in [0, 180].

    Uses atan2(sin, cos) from the skew part and the trace, which is accurate
    near 0° (where acos of the trace loses precision) and near 180°.
    """
    m = np.asarray(rotation, dtype=np.float64)
    cos = (np.trace(m) - 1.0) / 2.0
    skew = np.array([m[2, 1] - m[1, 2], m[0, 2] - m[2, 0], m[1, 0] - m[0, 1]])
    sin = np.linalg.norm(skew) / 2.0
    return float(np.degrees(np.arctan2(sin, np.clip(cos, -1.0, 1.0))))


@dataclass(frozen=True, eq=False)
class Pose:
    """A rigid transform ``cam_from_world``: ``x_cam = R @ x_world + t``.

    Attributes:
        R: rotation (3, 3), world-to-camera.
        t: translation (3,), metres, in the camera frame.
    """

    R: np.ndarray
    t: np.ndarray

    def __post_init__(self) -> None:
        rotation = np.asarray(self.R, dtype=np.float64).reshape(3, 3)
        translation = np.asarray(self.t, dtype=np.float64).reshape(3)
        if not (np.all(np.isfinite(rotation)) and np.all(np.isfinite(translation))):
            raise ValueError("pose has non-finite entries")
        rotation.setflags(write=False)
        translation.setflags(write=False)
        object.__setattr__(self, "R", rotation)
        object.__setattr__(self, "t", translation)

    @classmethod
    def identity(cls) -> Pose:
        return cls(np.eye(3), np.zeros(3))

    @classmethod
    def from_quat_t(cls, q_wxyz: np.ndarray, t: np.ndarray) -> Pose:
        """From a world-to-camera quaternion (w, x, y, z) and translation t (m)."""
        return cls(quat_to_rotmat(q_wxyz), t)

    @classmethod
    def from_centre_quat(cls, centre_world: np.ndarray, q_wxyz: np.ndarray) -> Pose:
        """From a camera centre in world coordinates (m) and a world-to-camera quaternion.

        This is the Cambridge Landmarks / PoseNet label (X Y Z W P Q R): t = -R c.
        """
        rotation = quat_to_rotmat(q_wxyz)
        return cls(rotation, -rotation @ np.asarray(centre_world, dtype=np.float64))

    @classmethod
    def from_world_from_cam_matrix(cls, world_from_cam: np.ndarray) -> Pose:
        """From a 4x4 (or 3x4) camera-to-world matrix, as 7-Scenes ``.pose.txt`` stores.

        The rotation block is re-orthonormalized (7-Scenes matrices carry noise).
        """
        m = np.asarray(world_from_cam, dtype=np.float64)
        rotation_wc = project_to_rotation(m[:3, :3])
        return cls(rotation_wc.T, -rotation_wc.T @ m[:3, 3])

    @classmethod
    def from_matrix(cls, cam_from_world: np.ndarray) -> Pose:
        """From a 4x4 (or 3x4) ``cam_from_world`` matrix."""
        m = np.asarray(cam_from_world, dtype=np.float64)
        return cls(m[:3, :3], m[:3, 3])

    @property
    def quat(self) -> np.ndarray:
        """World-to-camera rotation as (w, x, y, z), w >= 0."""
        return rotmat_to_quat(self.R)

    @property
    def centre(self) -> np.ndarray:
        """Camera centre in world coordinates (3,), metres."""
        return -self.R.T @ self.t

    def matrix(self) -> np.ndarray:
        """The 4x4 ``cam_from_world`` matrix."""
        out = np.eye(4)
        out[:3, :3] = self.R
        out[:3, 3] = self.t
        return out

    def inverse(self) -> Pose:
        """``world_from_cam`` as a Pose object (R^T, -R^T t)."""
        return Pose(self.R.T, -self.R.T @ self.t)

    def __matmul__(self, other: Pose) -> Pose:
        """Composition: ``(a_from_b @ b_from_c)`` is ``a_from_c``."""
        return Pose(self.R @ other.R, self.R @ other.t + self.t)

    def transform(self, points: np.ndarray) -> np.ndarray:
        """Apply to points (N, 3): ``R @ x + t`` row-wise."""
        return np.asarray(points, dtype=np.float64) @ self.R.T + self.t

    def to_pycolmap(self):
        """As ``pycolmap.Rigid3d`` (its quaternion is (x, y, z, w): converted here)."""
        import pycolmap

        return pycolmap.Rigid3d(pycolmap.Rotation3d(quat_wxyz_to_xyzw(self.quat)), self.t.copy())

    @classmethod
    def from_pycolmap(cls, rigid) -> Pose:
        """From a ``pycolmap.Rigid3d`` (``cam_from_world`` of an image)."""
        q_wxyz = quat_xyzw_to_wxyz(np.asarray(rigid.rotation.quat))
        return cls.from_quat_t(q_wxyz, np.asarray(rigid.translation))

    def __repr__(self) -> str:
        q = np.array2string(self.quat, precision=4)
        c = np.array2string(self.centre, precision=3)
        return f"Pose(q_wxyz={q}, centre={c})"


def translation_error_m(estimate: Pose, truth: Pose) -> float:
    """Distance between camera centres, metres."""
    return float(np.linalg.norm(estimate.centre - truth.centre))


def rotation_error_deg(estimate: Pose, truth: Pose) -> float:
    """Angle of ``R_est @ R_gt^T`` in degrees, in [0, 180]."""
    return rotation_angle_deg(estimate.R @ truth.R.T)


def mean_pose(poses: list[Pose]) -> Pose:
    """The mean pose: mean camera centre and chordal L2 mean rotation.

    The chordal mean is the rotation nearest (Frobenius) to the mean rotation
    matrix; it ignores quaternion signs and is exact for a single pose.
    """
    if not poses:
        raise ValueError("mean_pose of no poses")
    rotation = project_to_rotation(np.mean([p.R for p in poses], axis=0))
    centre = np.mean([p.centre for p in poses], axis=0)
    return Pose(rotation, -rotation @ centre)


def look_at(centre_world: np.ndarray, target_world: np.ndarray, up_world=(0.0, 0.0, 1.0)) -> Pose:
    """A camera at ``centre_world`` looking at ``target_world`` (x right, y down, z forward).

    Args:
        centre_world: camera centre (3,), metres.
        target_world: a point on the optical axis (3,), metres.
        up_world: the world direction that appears up in the image.
    """
    c = np.asarray(centre_world, dtype=np.float64)
    forward = np.asarray(target_world, dtype=np.float64) - c
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, np.asarray(up_world, dtype=np.float64))
    if np.linalg.norm(right) < 1e-9:
        raise ValueError("look_at: viewing direction is parallel to up")
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    rotation = np.stack([right, down, forward])  # rows: camera axes in world coordinates
    return Pose(rotation, -rotation @ c)
