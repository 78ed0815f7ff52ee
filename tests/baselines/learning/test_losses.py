import numpy as np
import torch

from baselines.learning.losses import auto_beta, hemisphere_mean_quat, pose_loss


def _targets(steps, batch=2):
    t = torch.zeros(batch, steps, 7)
    t[..., 0] = torch.arange(steps, dtype=torch.float32)  # walking along x, 1 m per frame
    t[..., 3] = 1.0
    return t


def test_delta_term_is_zero_for_a_single_frame():
    target = _targets(1)
    predicted = target + 0.3 * torch.randn_like(target)
    with_delta = pose_loss(predicted, target, beta=10.0, delta=5.0)
    without = pose_loss(predicted, target, beta=10.0, delta=0.0)
    assert float(with_delta.temporal) == 0.0
    assert torch.equal(with_delta.total, without.total)


def test_delta_term_increases_the_loss_for_jittery_outputs():
    target = _targets(3)
    offsets = torch.tensor([0.5, -0.5, 0.5])  # same error size each frame, alternating sign
    jittery, smooth = target.clone(), target.clone()
    jittery[..., 1] += offsets
    smooth[..., 1] += offsets.abs()
    delta = 0.1
    j = pose_loss(jittery, target, delta=delta)
    s = pose_loss(smooth, target, delta=delta)
    assert torch.allclose(j.position_m, s.position_m)
    assert float(j.temporal) > float(s.temporal)
    assert float(j.total) > float(s.total)
    assert float(j.total) > float(pose_loss(jittery, target, delta=0.0).total)
    # the increase is delta times the summed step lengths
    expected = delta * float(j.temporal)
    assert np.isclose(float(j.total - pose_loss(jittery, target).total), expected, rtol=1e-5)


def test_loss_terms_and_padding():
    target = _targets(3, batch=1)
    predicted = target.clone()
    predicted[0, 0, :3] += torch.tensor([3.0, 4.0, 0.0])  # 5 m off
    predicted[0, 1, 3:] = torch.tensor([2.0, 0.0, 0.0, 0.0])  # |q̂ - q| = 1
    parts = pose_loss(predicted, target, beta=2.0)
    assert np.isclose(float(parts.position_m), 5.0)
    assert np.isclose(float(parts.orientation), 1.0)
    assert np.isclose(float(parts.total), 7.0)
    # a padded step counts neither in the terms nor in the temporal pairs
    valid = torch.tensor([[True, True, False]])
    predicted[0, 2, :3] += 100.0
    masked = pose_loss(predicted, target, valid, beta=2.0, delta=1.0)
    assert np.isclose(float(masked.position_m), 5.0)
    assert float(masked.temporal) < 10.0


def test_target_quaternion_is_normalized():
    target = _targets(1, batch=1)
    target[..., 3] = 3.0  # not unit
    predicted = _targets(1, batch=1)
    assert float(pose_loss(predicted, target).orientation) < 1e-6


def test_learned_weights_form():
    target = _targets(1, batch=1)
    predicted = target.clone()
    predicted[0, 0, 0] += 2.0
    log_vars = torch.tensor([0.5, -3.0], requires_grad=True)
    parts = pose_loss(predicted, target, log_vars=log_vars)
    assert np.isclose(float(parts.total.detach()), 2.0 * np.exp(-0.5) + 0.5 - 3.0, rtol=1e-6)
    parts.total.backward()
    assert log_vars.grad is not None and torch.all(torch.isfinite(log_vars.grad))


def test_auto_beta_balances_the_terms_at_the_mean_pose():
    rng = np.random.default_rng(0)
    centres = rng.normal(scale=20.0, size=(50, 3))
    angles = rng.normal(scale=0.2, size=50)
    quats = np.stack([np.cos(angles / 2), np.zeros(50), np.zeros(50), np.sin(angles / 2)], 1)
    beta = auto_beta(centres, quats)
    mean_q = hemisphere_mean_quat(quats)
    pos = np.linalg.norm(centres - centres.mean(0), axis=1).mean()
    rot = np.linalg.norm(quats - mean_q, axis=1).mean()
    assert np.isclose(pos, beta * rot)
    assert auto_beta(centres, np.tile([1.0, 0, 0, 0], (50, 1))) == 1.0


def test_hemisphere_mean_ignores_quaternion_signs():
    q = np.array([[1.0, 0, 0, 0], [-1.0, 0, 0, 0], [0.0, 0, 0, 1.0]])
    mean = hemisphere_mean_quat(q[:2])
    assert np.allclose(mean, [1, 0, 0, 0])
    assert np.isclose(np.linalg.norm(hemisphere_mean_quat(q)), 1.0)
