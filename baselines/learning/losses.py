"""The paper's loss: ||x̂ - x|| + β||q̂ - q/|q||| + δ||x̂_t - x̂_{t-1}||, summed over the window.

q and -q are the same rotation, and the labels' sign is a convention (w >= 0) that
cuts a walk turning through 180° into antipodal jumps between consecutive frames,
so the orientation term and every other quaternion comparison here takes the
nearer of the two: min(||q̂ - q||, ||q̂ + q||) (:func:`quat_distance`).

Weight decay (γ||θ||) is not part of these functions: Adam's ``weight_decay``
applies it (as the L2 penalty γ/2 ||θ||², whose gradient is γθ, as Caffe did).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch


@dataclass
class LossParts:
    """Loss terms, each summed over the window and averaged over the batch (scalars)."""

    total: torch.Tensor
    position_m: torch.Tensor
    orientation: torch.Tensor
    temporal: torch.Tensor


def quat_distance(predicted: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """min(||q̂ - q||, ||q̂ + q||) over the last axis (..., 4) -> (...): the same for q and
    -q, which are one rotation. Its gradient pulls q̂ towards whichever of the two is
    nearer."""
    return torch.minimum((predicted - target).norm(dim=-1), (predicted + target).norm(dim=-1))


def pose_loss(
    predicted: torch.Tensor,
    target: torch.Tensor,
    valid: torch.Tensor | None = None,
    beta: float = 1.0,
    delta: float = 0.0,
    log_vars: torch.Tensor | None = None,
) -> LossParts:
    """The pose regression loss of a batch of windows.

    Args:
        predicted: (B, T, 7) centre (m) and quaternion (w, x, y, z) outputs.
        target: (B, T, 7) ground truth; its quaternion is normalized here, and either
            sign gives the same loss (:func:`quat_distance`).
        valid: (B, T) bool, False for padding after a window shorter than T.
        beta: weight of the orientation term (ignored with ``log_vars``).
        delta: weight of the temporal term ||x̂_t - x̂_{t-1}|| for t >= 1
            (between consecutive valid steps only; zero for T = 1).
        log_vars: learned (s_x, s_q); the per-frame loss becomes
            L_x e^{-s_x} + s_x + L_q e^{-s_q} + s_q (Kendall & Cipolla 2017).
    """
    if valid is None:
        valid = torch.ones(predicted.shape[:2], dtype=torch.bool, device=predicted.device)
    weight = valid.to(predicted.dtype)
    batch = predicted.shape[0]
    q_target = target[..., 3:] / target[..., 3:].norm(dim=-1, keepdim=True).clamp_min(1e-12)
    position = (predicted[..., :3] - target[..., :3]).norm(dim=-1)
    orientation = quat_distance(predicted[..., 3:], q_target)
    position_sum = (position * weight).sum() / batch
    orientation_sum = (orientation * weight).sum() / batch
    if log_vars is not None:
        s_x, s_q = log_vars[0], log_vars[1]
        frames = weight.sum() / batch
        total = (
            position_sum * torch.exp(-s_x)
            + s_x * frames
            + orientation_sum * torch.exp(-s_q)
            + s_q * frames
        )
    else:
        total = position_sum + beta * orientation_sum
    temporal = predicted.new_zeros(())
    if predicted.shape[1] > 1:  # centres only: no quaternion, so no sign to care about
        step = (predicted[:, 1:, :3] - predicted[:, :-1, :3]).norm(dim=-1)
        pair = weight[:, 1:] * weight[:, :-1]
        temporal = (step * pair).sum() / batch
        total = total + delta * temporal
    return LossParts(total, position_sum, orientation_sum, temporal)


def mean_quat(quats_wxyz: np.ndarray) -> np.ndarray:
    """Average rotation of quaternions (N, 4) of either sign; unit (4,) with w >= 0.

    The principal eigenvector of sum q qᵀ (Markley et al. 2007): it minimizes the
    sum of squared chordal distances to the rotations, does not depend on any
    quaternion's sign nor on which comes first (flipping each to the side of the
    first, the usual shortcut, averages a walk that turns through 180° towards
    zero), and sets the regressor's initial orientation bias.
    """
    q = np.asarray(quats_wxyz, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    _, vectors = np.linalg.eigh(q.T @ q)
    mean = vectors[:, -1]  # eigh sorts the eigenvalues in ascending order
    return mean * (1.0 if mean[0] >= 0 else -1.0)


def quat_distances(quats_wxyz: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """min(||q - r||, ||q + r||) of quaternions (N, 4) to one quaternion (4,): (N,)."""
    q = np.asarray(quats_wxyz, dtype=np.float64)
    r = np.asarray(reference, dtype=np.float64)
    return np.minimum(np.linalg.norm(q - r, axis=1), np.linalg.norm(q + r, axis=1))


def auto_beta(centres: np.ndarray, quats_wxyz: np.ndarray) -> float:
    """β that gives both loss terms equal magnitude at the mean pose.

    β = mean ||c - c̄|| / mean d(q, q̄) over the training labels (d: the sign-invariant
    :func:`quat_distances`, q̄: :func:`mean_quat`): the
    position and orientation errors of the mean-pose predictor, weighted to
    be equal. PoseNet chose β by hand to the same end (250 to 2000 outdoors).

    Args:
        centres: (N, 3) camera centres, metres.
        quats_wxyz: (N, 4) unit quaternions, of either sign.
    """
    c = np.asarray(centres, dtype=np.float64)
    q = np.asarray(quats_wxyz, dtype=np.float64)
    spread_m = float(np.linalg.norm(c - c.mean(axis=0), axis=1).mean())
    spread_q = float(quat_distances(q, mean_quat(q)).mean())
    if spread_q < 1e-6 or spread_m < 1e-6:
        return 1.0  # one term is constant: its weight does not matter
    return spread_m / spread_q
