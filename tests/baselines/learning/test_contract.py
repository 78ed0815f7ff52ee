"""locbench.testing's contract for the four learners, trained for a few epochs."""

from testdata import TINY_LEARNER_CONF

from baselines.learning import (
    BayesianPoseNetLocalizer,
    LstmLocalizer,
    LstmRegLocalizer,
    PoseNetLocalizer,
)
from locbench.config import merge
from locbench.testing import LocalizerContract

SHORT = merge(TINY_LEARNER_CONF, {"train": {"epochs": 3}}, strict=False)
BAD = (
    {"input": {"crop": 300}},
    {"input": {"crop": 16, "resize": 16}},
    {"head": {"centre_scale": "zscore"}},
    {"train": {"lr_schedule": "step"}},
    {"train": {"lr": 0.0}},
    {"train": {"epochs": 0}},
    {"backbone": {"weights": "/no/such/weights.pth"}},
)


class TestPoseNetContract(LocalizerContract):
    localizer = PoseNetLocalizer
    conf = SHORT
    bad_values = BAD
    atol = 1e-6
    # Training windows, batches and the held-back validation sequences are drawn from
    # the sequences as given: their order and grouping are the learners' input.
    order_independent = False


class TestBayesianPoseNetContract(TestPoseNetContract):
    localizer = BayesianPoseNetLocalizer
    bad_values = (*BAD, {"mc_samples": 0})


class TestLstmContract(TestPoseNetContract):
    localizer = LstmLocalizer
    bad_values = (*BAD, {"window": 0})


class TestLstmRegContract(TestLstmContract):
    localizer = LstmRegLocalizer
