"""Shared fixtures (tests/ is on the pytest pythonpath: see pyproject.toml)."""

from pathlib import Path

import pytest
from testdata import CambridgeFixture, write_cambridge_scene


@pytest.fixture
def cambridge_scene(tmp_path: Path) -> CambridgeFixture:
    """A two-sequence training, one-sequence test Cambridge scene under tmp_path/Cambridge."""
    return write_cambridge_scene(tmp_path / "Cambridge")
