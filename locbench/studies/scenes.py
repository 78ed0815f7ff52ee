"""A study's synthetic scenes: their generator options, where they live, rendered when missing."""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from locbench.config import digest, thaw
from locbench.datasets.synthetic import SyntheticConfig, scene_name
from locbench.datasets.synthetic.generator import ensure_scene, split_scene_name
from locbench.studies.configuration import StudyContext

log = logging.getLogger(__name__)


def synthetic_config(scene_conf: Mapping[str, Any]) -> SyntheticConfig:
    """The generator options of a study's ``scene`` configuration."""
    config = SyntheticConfig(**thaw(scene_conf))
    config.validate()
    return config


def scene_root(workdir: Path, config: SyntheticConfig) -> Path | None:
    """Where a study's synthetic scenes live: None (the dataset's own cache, shared with
    ``locbench compare``) for the default options, else a folder keyed by the options."""
    if config == SyntheticConfig():
        return None
    return Path(workdir) / "synthetic" / f"options-{digest(config.to_dict(), length=10)}"


def prepare_scenes(root: Path | None, names: Sequence[str], config: SyntheticConfig) -> None:
    """Render the scenes under ``root`` that are missing or were made with other options."""
    if root is None:
        return  # the dataset renders its cache on first use
    for name in names:
        world, camera = split_scene_name(name)
        folder = Path(root) / name
        if ensure_scene(folder, world, camera, config, required=config):
            log.info("rendered %s into %s", name, folder)


def scene_names(worlds: Sequence[str], cameras: Sequence[str]) -> list[str]:
    return [scene_name(w, c) for w in worlds for c in cameras]


def scene_folder(context: StudyContext, scene_conf: Mapping[str, Any], scene: str) -> Path:
    """The folder of a study scene (for its ``locbench_scene.json``)."""
    from locbench.datasets.synthetic import SyntheticDataset

    config = synthetic_config(scene_conf)
    root = scene_root(context.workdir, config) or SyntheticDataset(config).default_root()
    return Path(root) / scene
