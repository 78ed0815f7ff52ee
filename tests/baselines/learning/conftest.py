"""The learning localizers' tests' fixtures: the tiny scene (testdata), one thread."""

from __future__ import annotations

import pytest
import torch
from testdata import TINY_LEARNER_CONF as TINY_CONF
from testdata import make_learner_scene

from locbench.datasets.base import Scene


@pytest.fixture(autouse=True)
def _one_thread():
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)


@pytest.fixture(scope="session")
def tiny_scene(tmp_path_factory) -> Scene:
    return make_learner_scene(tmp_path_factory.mktemp("tiny"))


@pytest.fixture
def tiny_conf() -> dict:
    """The tiny configuration (fresh copy per test)."""
    import copy

    return copy.deepcopy(TINY_CONF)


@pytest.fixture
def scene_factory():
    """``make_learner_scene`` itself, for tests that need other sequence lengths."""
    return make_learner_scene
