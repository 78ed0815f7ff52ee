import numpy as np
import torch

from baselines.learning.losses import auto_beta, mean_quat, pose_loss, quat_distances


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
    mean_q = mean_quat(quats)
    pos = np.linalg.norm(centres - centres.mean(0), axis=1).mean()
    rot = np.linalg.norm(quats - mean_q, axis=1).mean()
    assert np.isclose(pos, beta * rot)
    assert auto_beta(centres, np.tile([1.0, 0, 0, 0], (50, 1))) == 1.0
    # either sign of any label gives the same β
    flipped = quats * np.where(np.arange(50) % 3 == 0, -1.0, 1.0)[:, None]
    assert np.isclose(auto_beta(centres, flipped), beta)


def test_mean_quat_ignores_signs_and_order():
    q = np.array([[1.0, 0, 0, 0], [-1.0, 0, 0, 0], [0.0, 0, 0, 1.0]])
    assert np.allclose(mean_quat(q[:2]), [1, 0, 0, 0])
    assert np.isclose(np.linalg.norm(mean_quat(q)), 1.0)
    # yaw from 0 to 160° about z, labels canonicalized to w >= 0 (as the datasets store
    # them) or flipped at random: the mean is the 80° rotation either way
    yaw = np.deg2rad(np.linspace(0, 160, 17))
    quats = np.stack([np.cos(yaw / 2), 0 * yaw, 0 * yaw, np.sin(yaw / 2)], 1)
    signs = np.random.default_rng(1).choice([-1.0, 1.0], size=(17, 1))
    expected = [np.cos(np.deg2rad(40)), 0, 0, np.sin(np.deg2rad(40))]
    for order in (slice(None), slice(None, None, -1)):
        assert np.allclose(mean_quat((quats * signs)[order]), expected, atol=1e-9)
    assert np.allclose(quat_distances(-quats, quats[0]), quat_distances(quats, quats[0]))


def test_antipodal_targets_give_the_same_loss_and_gradient():
    # An indoor loop: yaw through 360°, whose w >= 0 labels jump to the antipode halfway
    # (||Δq|| about 2 between two consecutive frames); the same walk with continuous signs.
    yaw = torch.linspace(0, 2 * np.pi, 12)
    continuous = torch.stack(
        [torch.cos(yaw / 2), 0 * yaw, 0 * yaw, torch.sin(yaw / 2)], dim=-1
    )  # (12, 4): w goes negative past 180°
    canonical = continuous * torch.where(continuous[:, :1] < 0, -1.0, 1.0)
    assert (canonical[1:] - canonical[:-1]).norm(dim=-1).max() > 1.8  # the cut
    target_c = torch.zeros(2, 6, 7)
    target_c[..., :3] = torch.randn(2, 6, 3)
    target_c[..., 3:] = continuous.reshape(2, 6, 4)
    target_w = target_c.clone()
    target_w[..., 3:] = canonical.reshape(2, 6, 4)
    predicted = (target_c + 0.2 * torch.randn_like(target_c)).requires_grad_(True)
    losses, grads = [], []
    for target in (target_c, target_w):
        total = pose_loss(predicted, target, beta=3.0, delta=0.5).total
        (grad,) = torch.autograd.grad(total, predicted)
        losses.append(float(total.detach()))
        grads.append(grad)
    assert np.isclose(losses[0], losses[1], rtol=1e-6)
    assert torch.allclose(grads[0], grads[1], atol=1e-6)
    # and the labels do differ: a sign-sensitive distance would not give the same loss
    q = predicted.detach()[..., 3:]
    naive = [float((q - t[..., 3:]).norm(dim=-1).sum()) for t in (target_c, target_w)]
    assert naive[1] > naive[0] + 1.0
