"""The plug-in contract as tests: run it against a localizer class in three lines.

::

    from locbench.testing import LocalizerContract

    class TestMyLocalizer(LocalizerContract):
        localizer = MyLocalizer
        bad_values = ({"size": 0},)   # configurations validate_conf must reject

:class:`LocalizerContract` checks what every localizer promises (:class:`locbench.Localizer`)
on :func:`tiny_scene`, a small generated scene; what it checks and how to adapt it:
docs/writing-a-localizer.md.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import pytest

from locbench.datasets.base import Scene, Sequence
from locbench.datasets.cambridge import write_split_file
from locbench.errors import ConfigError, JobFailed, LocbenchError
from locbench.geometry import Pose, look_at
from locbench.localizer import Localizer, Prediction, RunContext, check_predictions

__all__ = [
    "CambridgeFixture",
    "LocalizerContract",
    "fit",
    "one_frame_scene",
    "textured_image",
    "tiny_scene",
    "walk_poses",
    "write_cambridge_scene",
]


# --- a generated scene -------------------------------------------------------------------


def walk_poses(count: int, offset: float, rng: np.random.Generator) -> list[Pose]:
    """A short walk along +x looking roughly along +y, with some yaw jitter."""
    poses = []
    for i in range(count):
        centre = np.array([0.7 * i + offset, 0.1 * offset, 1.5])
        yaw = rng.uniform(-0.3, 0.3)
        target = centre + np.array([np.sin(yaw), np.cos(yaw), rng.uniform(-0.1, 0.1)])
        poses.append(look_at(centre, target))
    return poses


def textured_image(rng: np.random.Generator, size: tuple[int, int]) -> np.ndarray:
    """A distinctive RGB image (H, W, 3) for ``size`` (W, H): smooth colour blobs plus
    rectangles (corners)."""
    import cv2

    width, height = size
    coarse = rng.integers(0, 255, size=(4, 4, 3), dtype=np.uint8)
    image = cv2.resize(coarse, (width, height), interpolation=cv2.INTER_CUBIC)
    for _ in range(12):
        x, y = rng.integers(0, width), rng.integers(0, height)
        w, h = rng.integers(3, max(4, width // 4)), rng.integers(3, max(4, height // 4))
        colour = tuple(int(c) for c in rng.integers(0, 255, 3))
        cv2.rectangle(image, (int(x), int(y)), (int(x + w), int(y + h)), colour, -1)
    return image


@dataclass
class CambridgeFixture:
    """A written scene and the truth a test compares against."""

    root: Path
    scene: str
    train: dict[str, Pose] = field(default_factory=dict)
    test: dict[str, Pose] = field(default_factory=dict)
    test_source: dict[str, str] = field(default_factory=dict)  # test frame -> copied train frame


def write_cambridge_scene(
    root: Path,
    scene: str = "Toy",
    *,
    train_sequences: int = 2,
    test_sequences: int = 1,
    frames: int = 4,
    size: tuple[int, int] = (64, 48),
    seed: int = 0,
) -> CambridgeFixture:
    """A Cambridge-format scene under ``root/scene`` whose test images are slightly noisy
    copies of training images (their labels near, not at, the copied image's pose)."""
    import cv2

    rng = np.random.default_rng(seed)
    folder = Path(root) / scene
    fixture = CambridgeFixture(Path(root), scene)
    images: dict[str, np.ndarray] = {}
    for s in range(1, train_sequences + 1):
        for i, pose in enumerate(walk_poses(frames, offset=3.0 * s, rng=rng)):
            name = f"seq{s}/frame{i + 1:05d}.png"
            fixture.train[name] = pose
            images[name] = textured_image(rng, size)
    train_names = list(fixture.train)
    for s in range(train_sequences + 1, train_sequences + test_sequences + 1):
        for i in range(frames):
            name = f"seq{s}/frame{i + 1:05d}.png"
            source = train_names[(3 * i + s) % len(train_names)]
            noise = rng.integers(-3, 4, size=images[source].shape)
            images[name] = np.clip(images[source].astype(int) + noise, 0, 255).astype(np.uint8)
            src = fixture.train[source]
            fixture.test[name] = Pose(src.R, src.t + rng.normal(0, 0.2, 3))
            fixture.test_source[name] = source
    for name, image in images.items():
        (folder / name).parent.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(folder / name), cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
    write_split_file(folder / "dataset_train.txt", list(fixture.train.items()))
    write_split_file(folder / "dataset_test.txt", list(fixture.test.items()))
    return fixture


def tiny_scene(root: Path, **kwargs: Any) -> Scene:
    """:func:`write_cambridge_scene` (keyword arguments passed on) with a pinhole
    ``cameras.txt``, loaded by the Cambridge loader as a run loads it."""
    from locbench.cameras import PinholeCamera
    from locbench.datasets import get_dataset

    fixture = write_cambridge_scene(root, **kwargs)
    width, height = kwargs.get("size", (64, 48))
    camera = PinholeCamera.from_fov(width, height, 60.0)
    (fixture.root / fixture.scene / "cameras.txt").write_text(camera.to_colmap_line() + "\n")
    return get_dataset("cambridge").load_scene(fixture.root, fixture.scene)


def one_frame_scene(scene: Scene) -> Scene:
    """``scene`` cut to its first training frame and its first test frame."""
    from dataclasses import replace

    train = Sequence(scene.train[0].name, scene.train[0].frames[:1])
    test = Sequence(scene.test[0].name, scene.test[0].frames[:1])
    return replace(scene, train=(train,), test=(test,))


def fit(
    cls: type[Localizer],
    scene: Scene,
    workdir: Path,
    conf: dict | None = None,
    seed: int = 0,
) -> Localizer:
    """An instance of ``cls`` (``conf`` over its defaults) fitted on ``scene``'s training
    sequences, in the context a job gives it (one CPU, no shared cache)."""
    context = RunContext(
        seed=seed,
        device="cpu",
        environment=scene.environment,
        scene=f"{scene.dataset}/{scene.name}",
        cpus=1,
    )
    localizer = cls(conf, context)
    Path(workdir).mkdir(parents=True, exist_ok=True)
    localizer.fit(scene.train, Path(workdir))
    return localizer


def _poses(predictions: list[Prediction]) -> list[np.ndarray | None]:
    return [None if p.cam_from_world is None else p.cam_from_world.matrix() for p in predictions]


def assert_same_predictions(
    a: list[Prediction], b: list[Prediction], atol: float = 0.0, what: str = ""
) -> None:
    """Equal failures and poses equal to ``atol`` (exactly, with 0), frame by frame."""
    assert len(a) == len(b), f"{what}: {len(a)} predictions against {len(b)}"
    for index, (p, q) in enumerate(zip(_poses(a), _poses(b), strict=True)):
        assert (p is None) == (q is None), f"{what}: frame {index} localized in only one"
        if p is not None:
            np.testing.assert_allclose(p, q, rtol=0, atol=atol, err_msg=f"{what}: frame {index}")


# --- the contract ------------------------------------------------------------------------


class LocalizerContract:
    """Subclass as ``Test...`` with ``localizer`` set; see the module docstring.

    Attributes:
        localizer: the class under test.
        conf: options over its defaults for every test (e.g. a short training).
        bad_values: configurations (over ``conf``) that :meth:`Localizer.validate_conf`
            must reject; each test names the option it gets wrong.
        atol: tolerance of the determinism and save/load comparisons (0: identical).
        order_independent: whether the fit must not depend on the order and grouping of
            the training frames (:func:`locbench.localizer.canonical_frames`); False for
            a method whose input is the sequences themselves (a recurrent learner).
    """

    localizer: ClassVar[type[Localizer]]
    conf: ClassVar[dict[str, Any]] = {}
    bad_values: ClassVar[tuple[dict[str, Any], ...]] = ()
    atol: ClassVar[float] = 0.0
    order_independent: ClassVar[bool] = True

    @pytest.fixture(scope="class")
    @classmethod
    def scene(cls, tmp_path_factory) -> Scene:
        """The scene the contract runs on (override for a localizer that needs another)."""
        return tiny_scene(tmp_path_factory.mktemp("contract-scene"))

    @pytest.fixture(scope="class")
    @classmethod
    def fitted(cls, scene, tmp_path_factory) -> Localizer:
        return fit(cls.localizer, scene, tmp_path_factory.mktemp("contract-fit"), cls.conf)

    def test_one_prediction_per_frame_in_order(self, fitted, scene):
        name = self.localizer.name or self.localizer.__name__
        for sequence in scene.test:
            predictions = fitted.localize(sequence)
            check_predictions(predictions, sequence, name)  # count, types, finite poses
            for prediction in predictions:
                if not prediction.localized:  # a failure is Prediction.failure(**info)
                    assert prediction.cam_from_world is None
                for key, value in prediction.info.items():
                    assert isinstance(value, str | int | float | bool | None), (
                        f"info {key!r} is a {type(value).__name__}, not a JSON scalar"
                    )

    def test_deterministic_for_a_seed(self, fitted, scene, tmp_path):
        again = fit(self.localizer, scene, tmp_path, self.conf)
        for sequence in scene.test:
            assert_same_predictions(
                fitted.localize(sequence), again.localize(sequence), self.atol, "refit, same seed"
            )

    @pytest.fixture(scope="class")
    @classmethod
    def fitted_shuffled(cls, scene, tmp_path_factory) -> Localizer:
        """Fitted on the scene's training frames shuffled and regrouped into other
        sequences, as another format may list the same images."""
        if not cls.order_independent:
            pytest.skip("the training sequences are the method's input")
        from dataclasses import replace

        frames = [frame for sequence in scene.train for frame in sequence]
        shuffled = [frames[i] for i in np.random.default_rng(1).permutation(len(frames))]
        cut = max(1, len(shuffled) // 3)
        regrouped = (
            Sequence("first", tuple(shuffled[:cut])),
            Sequence("second", tuple(shuffled[cut:])),
        )
        workdir = tmp_path_factory.mktemp("contract-fit-shuffled")
        return fit(cls.localizer, replace(scene, train=regrouped), workdir, cls.conf)

    def test_the_order_and_grouping_of_training_frames_do_not_matter(
        self, fitted_shuffled, fitted, scene
    ):
        # fitted_shuffled first: a method that opts out is skipped before it is fitted.
        for sequence in scene.test:
            assert_same_predictions(
                fitted.localize(sequence), fitted_shuffled.localize(sequence), self.atol, "shuffled"
            )

    def test_save_and_load_give_the_same_predictions(self, fitted, scene, tmp_path):
        if not self.localizer.supports_caching():
            pytest.skip("no save and load: fitted models are not cached")
        fitted.save(tmp_path)
        loaded = self.localizer(self.conf, fitted.context)
        loaded.load(tmp_path)
        for sequence in scene.test:
            assert_same_predictions(
                fitted.localize(sequence), loaded.localize(sequence), self.atol, "loaded"
            )

    def test_an_unknown_option_is_rejected(self):
        with pytest.raises(ConfigError, match="unknown option .*no_such_option"):
            self.localizer({**self.conf, "no_such_option": 1})

    def test_bad_values_are_rejected_by_validate_conf(self):
        if not self.bad_values:
            pytest.skip("no bad_values given")
        from locbench.config import merge

        for bad in self.bad_values:
            conf = merge(self.localizer.resolve_conf(self.conf), bad)
            with pytest.raises(ConfigError, match=r"^option \S+: "):
                self.localizer.validate_conf(conf)

    def test_a_scene_with_one_training_frame(self, scene, tmp_path):
        """Fitted (then one prediction per frame) or refused with a message."""
        small = one_frame_scene(scene)
        try:
            localizer = fit(self.localizer, small, tmp_path, self.conf)
        except (JobFailed, LocbenchError) as exc:
            assert str(exc), "a refusal says why"
            return
        check_predictions(localizer.localize(small.test[0]), small.test[0], "one frame")

    def test_a_sequence_of_one_frame(self, fitted, scene):
        sequence = Sequence(scene.test[0].name, scene.test[0].frames[:1])
        predictions = fitted.localize(sequence)
        check_predictions(predictions, sequence, "one-frame sequence")
