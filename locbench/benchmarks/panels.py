"""The tuning and test panels: generated scenes on which sfm-sift's defaults are chosen
(``tuning``) and on which they are reported (``test``), never the same scenes.

A scene's world and walks are drawn from its ``seed`` (the world's geometry, textures
and the walks' styles and poses, :mod:`locbench.datasets.synthetic`): the panels' seeds
are their own, disjoint from each other and from every seed the suite renders by default
(the default scene, the studies', ``bench peers``' and the tests' scenes, all seed 0 or a
small test seed), so a default chosen on the tuning panel has seen none of the test
panel's worlds or walks.

The design, both panels: each world with each lens once (2 x 3 = 6 scenes), the image
size cycling over :data:`SIZES` with the lens, shifted by one for the indoor world, so
every size appears twice (once per world) and every lens at two sizes. The test panel
shifts the cycle by one more: no (world, lens, size) cell is in both panels, and the
third shift (not a panel) holds the remaining six of the 18 cells. Frame counts are
smaller than the default scene's, so that a panel renders and runs in minutes on two
cores (docs/benchmarks.md, "The tuning and test panels").
"""

from __future__ import annotations

from dataclasses import dataclass

from locbench.datasets.synthetic.generator import CAMERAS, SyntheticConfig
from locbench.datasets.synthetic.world import WORLDS
from locbench.errors import LocbenchError

SIZES = ((640, 480), (960, 540), (1280, 720))  # (width, height) pixels
# First seed of each panel; a scene's seed adds its index. Far from 0 and from the small
# seeds tests use; tests/benchmarks/test_panels.py checks it against all of them.
PANEL_SEEDS = {"tuning": 3701, "test": 3801}
PANEL_SHIFTS = {"tuning": 0, "test": 1}  # the size cycle's offset (see the docstring)


@dataclass(frozen=True)
class PanelScene:
    """One scene of a panel.

    Attributes:
        world: ``urban-canyon`` or ``indoor``.
        camera: ``perspective-90``, ``fisheye-130`` or ``fisheye-180``.
        width, height: image size, pixels.
        seed: the world and walk seed.
        train_sequences, train_frames: training walks and frames per walk.
        test_sequences, test_frames: test walks and frames per walk.
    """

    world: str
    camera: str
    width: int
    height: int
    seed: int
    train_sequences: int = 3
    train_frames: int = 50
    test_sequences: int = 2
    test_frames: int = 30

    def config(self) -> SyntheticConfig:
        """The scene's generator options (the other options: the default scene's)."""
        return SyntheticConfig(
            seed=self.seed,
            width=self.width,
            height=self.height,
            train_sequences=self.train_sequences,
            train_frames=self.train_frames,
            test_sequences=self.test_sequences,
            test_frames=self.test_frames,
        )


def _panel(name: str) -> tuple[PanelScene, ...]:
    scenes = []
    for w, world in enumerate(WORLDS):
        for c, camera in enumerate(CAMERAS):
            width, height = SIZES[(c + w + PANEL_SHIFTS[name]) % len(SIZES)]
            seed = PANEL_SEEDS[name] + len(scenes)
            scenes.append(PanelScene(world, camera, width, height, seed))
    return tuple(scenes)


PANELS: dict[str, tuple[PanelScene, ...]] = {name: _panel(name) for name in PANEL_SEEDS}


def panel(name: str) -> tuple[PanelScene, ...]:
    """The scenes of panel ``name`` (``tuning`` or ``test``), in world then lens order."""
    if name not in PANELS:
        raise LocbenchError(f"option --panel: unknown panel {name!r} (known: {', '.join(PANELS)})")
    return PANELS[name]
