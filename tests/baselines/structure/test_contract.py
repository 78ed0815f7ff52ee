"""locbench.testing's contract for sfm-sift, on the rendered street (conftest.py): the
kit's generated images are unrelated textures, which no SfM maps."""

import pytest

from baselines.structure import SfmSiftLocalizer
from locbench.datasets.base import Scene
from locbench.testing import LocalizerContract


class TestSfmSiftContract(LocalizerContract):
    localizer = SfmSiftLocalizer
    bad_values = (
        {"ratio_test": 7.0},
        {"match_max_ratio": 0.0},
        {"pose_solver": "epnp"},
        {"mapping": "colmap"},
        {"max_num_features": 0},
        {"min_inliers": -1},
        {"refine_loss_scale_px": 0.0},
    )

    @pytest.fixture(scope="class")
    @classmethod
    def scene(cls, pinhole_street) -> Scene:
        street = pinhole_street
        return Scene("test", "street", street.root, street.train, (street.test,), "outdoor")
