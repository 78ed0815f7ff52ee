import numpy as np
import torch

from baselines.learning.models import LstmHead, PoseNetHead, PoseRegressor
from baselines.learning.train import predict_features, predict_features_with_gates


def _lstm(hidden=8, dim=16):
    torch.manual_seed(0)
    return LstmHead(dim, hidden, 0.5, PoseRegressor(hidden, 0.5)).eval()


def test_hand_unrolled_lstm_equals_torch_lstm():
    head = _lstm()
    x = torch.randn(3, 4, 16)
    with torch.no_grad():
        poses, gates = head.forward_with_gates(x)
        assert torch.allclose(poses, head(x), atol=1e-6)
    assert gates.shape == (3, 4, 8) and gates.min() >= 0 and gates.max() <= 1


def test_regressor_starts_at_the_given_mean_pose():
    reg = PoseRegressor(4, 0.5, 0.01, centre_mean=[10.0, 20.0, 30.0], quat_mean=[0.0, 1, 0, 0])
    out = reg(torch.zeros(1, 4))
    assert torch.allclose(out, torch.tensor([[10.0, 20, 30, 0, 1, 0, 0]]))
    assert 0.3 < float(reg.position.weight.detach().std()) < 0.7


def test_causal_prediction_never_looks_ahead():
    head = _lstm()
    feats = torch.randn(6, 16)
    first = predict_features(head, feats, 3)
    changed = feats.clone()
    changed[4:] = torch.randn(2, 16)
    second = predict_features(head, changed, 3)
    assert torch.equal(first[:4], second[:4])
    assert not torch.allclose(first[4:], second[4:])
    # frame i equals the window that ends at it, run from a zero state
    with torch.no_grad():
        assert torch.allclose(first[1], head(feats[None, :2])[0, -1], atol=1e-6)
        assert torch.allclose(first[5], head(feats[None, 3:6])[0, -1], atol=1e-6)


def test_sequence_shorter_than_the_window():
    head = _lstm()
    poses, gates = predict_features_with_gates(head, torch.randn(2, 16), 3)
    assert poses.shape == (2, 7) and gates.shape == (2, 8)


def test_posenet_head_is_per_frame():
    torch.manual_seed(0)
    head = PoseNetHead(16, 32, 0.5, PoseRegressor(32, 0.5)).eval()
    feats = torch.randn(5, 16)
    poses, gates = predict_features_with_gates(head, feats, 1)
    assert gates is None
    with torch.no_grad():
        assert torch.allclose(poses[2], head(feats[None, 2:3])[0, 0], atol=1e-6)


def test_standardized_regressor_outputs_metres_and_keeps_the_paper_init():
    mean, scale = np.array([100.0, -2.0, 1.6]), np.array([40.0, 4.0, 0.05])
    torch.manual_seed(0)
    reg = PoseRegressor(2000, 0.5, 0.01, centre_mean=mean, centre_scale=scale)
    # starts at the mean centre, the position bias at zero (the z-score of the mean)
    assert torch.allclose(reg(torch.zeros(1, 2000))[0, :3], torch.tensor(mean, dtype=torch.float32))
    assert torch.equal(reg.position.bias.detach(), torch.zeros(3))
    # row i has σ 0.5 / scale_i, so the outputs in metres spread as without scaling
    h = torch.randn(4000, 2000) / np.sqrt(2000)
    with torch.no_grad():
        spread = (reg(h)[:, :3] - torch.tensor(mean, dtype=torch.float32)).std(dim=0)
    assert torch.allclose(spread, torch.full((3,), 0.5), rtol=0.1)
    # a unit step of the raw output is one standard deviation of that axis, in metres
    with torch.no_grad():
        reg.position.bias.copy_(torch.tensor([1.0, 1.0, 1.0]))
    step = reg(torch.zeros(1, 2000))[0, :3] - torch.tensor(mean, dtype=torch.float32)
    assert torch.allclose(step, torch.tensor(scale, dtype=torch.float32))
