"""Learning-based localizers: PoseNet, Bayesian PoseNet, LSTM and LSTM-Reg (GoogLeNet backbone).

Registered as ``posenet``, ``bayesian-posenet``, ``lstm`` and ``lstm-reg`` in
the ``locbench.localizers`` entry-point group.
"""

from .localizers import (
    BayesianPoseNetLocalizer,
    LstmLocalizer,
    LstmRegLocalizer,
    PoseNetLocalizer,
)

__all__ = [
    "BayesianPoseNetLocalizer",
    "LstmLocalizer",
    "LstmRegLocalizer",
    "PoseNetLocalizer",
]
