"""The embedded default dataset: a synthetic multi-field-of-view world.

Two procedural worlds (``urban-canyon``, ``indoor``) seen through three lenses
(``perspective-90``, ``fisheye-130``, ``fisheye-180``) along identical walks, so
that only the optics differ, as in the Multi-FoV study of Zhang et al. (2016).
Scenes are named ``<world>-<camera>``, rendered on first use into the cache and
read back with the Cambridge Landmarks loader.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from locbench.datasets.base import Dataset, Scene
from locbench.datasets.synthetic.generator import (
    CAMERAS,
    GENERATOR_VERSION,
    SyntheticConfig,
    ensure_scene,
    generate_scene,
    parse_camera,
    plan_scene,
    split_scene_name,
)
from locbench.datasets.synthetic.world import WORLDS
from locbench.errors import LocbenchError

__all__ = [
    "CAMERAS",
    "GENERATOR_VERSION",
    "WORLDS",
    "SyntheticConfig",
    "SyntheticDataset",
    "ensure_scene",
    "generate_scene",
    "parse_camera",
    "plan_scene",
    "scene_name",
]


def scene_name(world: str, camera: str) -> str:
    return f"{world}-{camera}"


class SyntheticDataset(Dataset):
    """Synthetic scenes ``<world>-<camera>``, generated on first use.

    Args:
        config: the options every scene of this dataset is generated with; a cached
            scene generated with other options (or an older generator) is regenerated.
    """

    name = "synthetic"
    description = "procedural urban canyon and indoor worlds, perspective 90° / fisheye 130° / 180°"

    def __init__(self, config: SyntheticConfig | None = None):
        self.config = config or SyntheticConfig()

    def default_root(self) -> Path:
        """``$LOCBENCH_CACHE/synthetic``, else ``~/.cache/locbench/synthetic``."""
        from locbench.store import default_cache_dir

        return default_cache_dir() / "synthetic"

    def default_scenes(self, found: list[str]) -> list[str]:
        """The urban canyon through the perspective lens: the default comparison."""
        return [scene_name("urban-canyon", "perspective-90")]

    def scene_names(self, root: Path | None = None) -> list[str]:
        return [scene_name(w, c) for w in WORLDS for c in CAMERAS]

    def load_scene(self, root: Path | None, scene: str) -> Scene:
        from locbench.datasets.cambridge import CambridgeDataset

        if scene not in self.scene_names(root):
            raise LocbenchError(
                f"unknown synthetic scene {scene!r} (known: {', '.join(self.scene_names(root))})"
            )
        default_root = self.default_root()
        root = Path(root) if root is not None else default_root
        world, camera = split_scene_name(scene)
        folder = root / scene
        # In the cache a scene must match the configuration and its manifest, or it is
        # rendered again; under a folder the user names (e.g. written by `locbench
        # generate`), a scene of any options is used as is and never rendered over.
        required = self.config if root == default_root else None
        ensure_scene(folder, world, camera, self.config, required=required)
        loaded = CambridgeDataset().load_scene(root, scene)
        return dataclasses.replace(loaded, dataset=self.name)
