"""Regression heads and the full pose network.

Every head maps backbone features (B, T, 1024) to poses (B, T, 7): camera
centre in world coordinates (3, metres) followed by the world-to-camera
quaternion (4, w first, not normalized: the loss and the prediction
normalize). PoseNet treats each frame on its own (T is just a batch axis);
the LSTM head carries state along T.
"""

from __future__ import annotations

import functools
import logging

import numpy as np
import torch
from torch import nn

log = logging.getLogger(__name__)


@functools.cache
def cpu_bf16_lstm_runs() -> bool:
    """Whether ``torch.nn.LSTM`` runs under bfloat16 autocast on this CPU: oneDNN's
    bfloat16 LSTM needs AVX-512, and without it the call raises (a one-step probe, run
    once per process; False is logged once)."""
    probe = nn.LSTM(1, 1, batch_first=True)
    try:
        with torch.autocast("cpu", dtype=torch.bfloat16):
            probe(torch.zeros(1, 1, 1))
    except RuntimeError:
        log.info("this CPU has no bfloat16 LSTM (oneDNN): the LSTM layer runs in float32")
        return False
    return True


class PoseRegressor(nn.Module):
    """Linear position (3) and orientation (4) regressors, Gaussian-initialized.

    The weights are drawn with the paper's standard deviations (position 0.5
    outdoor / 0.1 indoor, orientation 0.01). The biases start at the mean
    training centre and quaternion so that the first outputs are the mean
    pose rather than the origin; with scenes whose coordinates are hundreds of
    metres from the origin this saves many epochs.

    With ``centre_scale`` (3,) (metres per unit; a quick-preset option, not
    the paper's) the position layer regresses the z-scored centre and the
    module undoes it: position = centre_mean + centre_scale * (W h + b), b
    starting at 0. The output and so the loss stay in metres; only the
    layer's working scale changes, so a fixed Adam step moves a 150 m street's
    predictions as fast as a 1 m room's. The weights' σ is divided by the
    scale, so the initial outputs in metres are the same as without it.
    """

    def __init__(
        self,
        in_dim: int,
        position_sigma: float,
        orientation_sigma: float = 0.01,
        centre_mean: np.ndarray | None = None,
        quat_mean: np.ndarray | None = None,
        centre_scale: np.ndarray | None = None,
    ):
        super().__init__()
        self.position = nn.Linear(in_dim, 3)
        self.orientation = nn.Linear(in_dim, 4)
        mean = torch.as_tensor(_or(centre_mean, np.zeros(3)))
        standardized = centre_scale is not None
        scale = torch.as_tensor(_or(centre_scale, np.ones(3)))
        # Row i drawn with σ / scale_i: the initial outputs in metres are the paper's.
        nn.init.normal_(self.position.weight)
        with torch.no_grad():
            self.position.weight.mul_((position_sigma / scale)[:, None])
        nn.init.normal_(self.orientation.weight, std=orientation_sigma)
        # Buffers, so that a saved model carries its de-standardization.
        self.register_buffer("centre_offset", mean.clone() if standardized else torch.zeros(3))
        self.register_buffer("centre_scale", scale.clone())
        with torch.no_grad():
            self.position.bias.copy_(torch.zeros(3) if standardized else mean)
            self.orientation.bias.copy_(torch.as_tensor(_or(quat_mean, np.array([1.0, 0, 0, 0]))))

    def forward(self, h: torch.Tensor) -> torch.Tensor:
        """(..., in_dim) -> (..., 7)."""
        position = self.centre_offset + self.centre_scale * self.position(h)
        return torch.cat([position, self.orientation(h)], dim=-1)


def _or(value: np.ndarray | None, default: np.ndarray) -> np.ndarray:
    return np.asarray(default if value is None else value, dtype=np.float32)


class PoseNetHead(nn.Module):
    """PoseNet: dropout -> FC ``hidden`` + ReLU -> dropout -> regressors, per frame.

    The dropout layers are the ones Bayesian PoseNet keeps active at test time
    (after pool5 and after the fully connected layer, as Kendall & Cipolla).
    """

    def __init__(self, in_dim: int, hidden: int, dropout: float, regressor: PoseRegressor):
        super().__init__()
        self.drop_in = nn.Dropout(dropout)
        self.fc = nn.Linear(in_dim, hidden)
        self.drop_out = nn.Dropout(dropout)
        self.regressor = regressor

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        """features (B, T, in_dim) -> poses (B, T, 7)."""
        h = torch.relu(self.fc(self.drop_in(features)))
        return self.regressor(self.drop_out(h))


class LstmHead(nn.Module):
    """LSTM over the window -> dropout on h_t -> FC 7 (the paper's network).

    LSTM weights are Xavier-initialized, biases zero. :meth:`forward_with_gates`
    unrolls the same cell by hand to expose the input-gate activations (the
    paper's input-gate analysis); it equals ``forward`` in eval mode.
    """

    def __init__(self, in_dim: int, hidden: int, dropout: float, regressor: PoseRegressor):
        super().__init__()
        self.lstm = nn.LSTM(in_dim, hidden, num_layers=1, batch_first=True)
        for name, param in self.lstm.named_parameters():
            if name.startswith("weight"):
                nn.init.xavier_uniform_(param)
            else:
                nn.init.zeros_(param)
        self.drop = nn.Dropout(dropout)
        self.regressor = regressor

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        """features (B, T, in_dim) -> poses (B, T, 7); the state starts at zero.

        Under bfloat16 autocast on a CPU whose oneDNN has no bfloat16 LSTM (no AVX-512:
        :func:`cpu_bf16_lstm_runs`), the recurrent layer alone runs in float32.
        """
        if (
            features.device.type == "cpu"
            and torch.is_autocast_enabled("cpu")
            and not cpu_bf16_lstm_runs()
        ):
            with torch.autocast("cpu", enabled=False):
                h, _ = self.lstm(features.float())
        else:
            h, _ = self.lstm(features)
        return self.regressor(self.drop(h))

    def input_projection(self, features: torch.Tensor) -> torch.Tensor:
        """W_ih x + b_ih + b_hh of features (..., in_dim) -> (..., 4 hidden).

        Depends on one frame only, so overlapping windows can share it.
        """
        bias = self.lstm.bias_ih_l0 + self.lstm.bias_hh_l0
        return features @ self.lstm.weight_ih_l0.T + bias

    def forward_with_gates(self, features: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Poses (B, T, 7) and input-gate activations (B, T, hidden) in [0, 1]."""
        return self.from_projection(self.input_projection(features))

    def from_projection(self, x_proj: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """:meth:`forward_with_gates` from :meth:`input_projection` outputs (B, T, 4 hidden)."""
        w_hh = self.lstm.weight_hh_l0
        batch, steps, _ = x_proj.shape
        hidden = w_hh.shape[1]
        h = x_proj.new_zeros(batch, hidden)
        c = x_proj.new_zeros(batch, hidden)
        outputs, input_gates = [], []
        for t in range(steps):  # gate order i, f, g, o as in torch.nn.LSTM
            i, f, g, o = (x_proj[:, t] + h @ w_hh.T).chunk(4, dim=-1)
            i, f, g, o = torch.sigmoid(i), torch.sigmoid(f), torch.tanh(g), torch.sigmoid(o)
            c = f * c + i * g
            h = o * torch.tanh(c)
            outputs.append(h)
            input_gates.append(i)
        hs = torch.stack(outputs, dim=1)
        return self.regressor(self.drop(hs)), torch.stack(input_gates, dim=1)


class PoseNetwork(nn.Module):
    """Trainable part of the backbone followed by a head.

    Args:
        trunk: maps backbone inputs (N, ...) to features (N, 1024); the part
            of GoogLeNet after the frozen stages (may be empty when frozen
            features are fed directly).
        head: :class:`PoseNetHead` or :class:`LstmHead`.
        learn_weights: add the learned loss weights s_x, s_q (Kendall &
            Cipolla 2017) as parameters, initialized to ``s_init``.
    """

    def __init__(
        self,
        trunk: nn.Module,
        head: nn.Module,
        learn_weights: bool = False,
        s_init: tuple[float, float] = (0.0, -3.0),
    ):
        super().__init__()
        self.trunk = trunk
        self.head = head
        self.log_vars = nn.Parameter(torch.tensor(s_init)) if learn_weights else None

    def features(self, inputs: torch.Tensor) -> torch.Tensor:
        """inputs (B, T, ...) -> features (B, T, 1024)."""
        batch, steps = inputs.shape[:2]
        flat = inputs.reshape(batch * steps, *inputs.shape[2:])
        # cuDNN's and (under bf16 autocast) oneDNN's fast convolutions want channels-last
        if flat.dim() == 4 and (flat.is_cuda or torch.is_autocast_enabled("cpu")):
            flat = flat.contiguous(memory_format=torch.channels_last)
        return self.trunk(flat).reshape(batch, steps, -1)

    def forward(self, inputs: torch.Tensor) -> torch.Tensor:
        """inputs (B, T, ...) -> poses (B, T, 7)."""
        return self.head(self.features(inputs))
