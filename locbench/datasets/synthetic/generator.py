"""Render one synthetic scene to disk in the Cambridge Landmarks layout.

The scene is rendered into a hidden sibling folder and renamed into place at the end,
so an interrupted generation never looks complete. The folder's files:
docs/datasets.md, "The built-in synthetic world".
"""

from __future__ import annotations

import dataclasses
import json
import logging
import re
import shutil
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from locbench import store
from locbench.cameras import Camera, EquidistantFisheyeCamera, PinholeCamera
from locbench.datasets.cambridge import SCENE_INFO_FILE, write_split_file
from locbench.datasets.synthetic.render import Box, Boxes, Renderer, image_circle_deg
from locbench.datasets.synthetic.trajectories import training_stretch, walk_poses, walk_styles
from locbench.datasets.synthetic.world import WORLDS, World, build_world
from locbench.errors import DatasetError, LocbenchError

GENERATOR_VERSION = "2"
CAMERAS = ("perspective-90", "fisheye-130", "fisheye-180")
OCCLUDER_TAG = 1

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class SyntheticConfig:
    """Options of a synthetic scene.

    Attributes:
        seed: world and walk seed.
        width, height: image size, pixels.
        supersample: anti-aliasing samples per pixel along each axis (1 = none).
        train_sequences, train_frames: number of training walks and frames per walk.
        test_sequences, test_frames: the same for test walks.
        frame_spacing_m: distance between consecutive training frames; None takes the
            world's default (urban 2.0 m, indoor 0.6 m). Test walks cover 90 % of the
            training stretch with their own, uneven spacing.
        occluder: a car (indoors: a person) crosses in front of the camera for
            ``occluder_frames`` frames in the middle of every test walk.
        illumination_change: test walks are lit differently from training walks
            (evening sun outdoors, warm lamps indoors).
    """

    seed: int = 0
    width: int = 640
    height: int = 480
    supersample: int = 2
    train_sequences: int = 4
    train_frames: int = 75
    test_sequences: int = 2
    test_frames: int = 50
    frame_spacing_m: float | None = None
    occluder: bool = False
    occluder_frames: int = 5
    illumination_change: bool = False

    def validate(self) -> None:
        """Raise LocbenchError naming the first impossible option."""
        checks = [
            ("width", self.width >= 8, "at least 8 pixels"),
            ("height", self.height >= 8, "at least 8 pixels"),
            ("supersample", 1 <= self.supersample <= 4, "between 1 and 4"),
            ("train_sequences", self.train_sequences >= 1, "at least 1"),
            ("train_frames", self.train_frames >= 2, "at least 2"),
            ("test_sequences", self.test_sequences >= 1, "at least 1"),
            ("test_frames", self.test_frames >= 1, "at least 1"),
            ("occluder_frames", self.occluder_frames >= 1, "at least 1"),
        ]
        for name, ok, need in checks:
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int):
                raise LocbenchError(f"option {name}: expected an integer, got {value!r}")
            if not ok:
                raise LocbenchError(f"option {name}: must be {need} (got {value})")
        spacing = self.frame_spacing_m
        if spacing is not None and not (isinstance(spacing, int | float) and spacing > 0):
            raise LocbenchError(f"option frame_spacing_m: must be positive (got {spacing!r})")

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def parse_camera(name: str, width: int, height: int) -> Camera:
    """``perspective-<fov>`` or ``fisheye-<fov>`` (horizontal field of view, degrees)."""
    match = re.fullmatch(r"(perspective|fisheye)-(-?[0-9]+(?:\.[0-9]+)?)", name)
    if not match:
        raise LocbenchError(
            f"unknown camera {name!r} (known: {', '.join(CAMERAS)}; or perspective-<fov>, "
            "fisheye-<fov>)"
        )
    kind, fov = match.group(1), float(match.group(2))
    if fov <= 0:
        raise LocbenchError(f"camera {name}: field of view must be positive (got {fov:g}°)")
    if kind == "perspective":
        if fov >= 180:
            raise LocbenchError(
                f"camera {name}: a perspective field of view must be below 180° (got {fov:g}°)"
            )
        return PinholeCamera.from_fov(width, height, fov)
    if fov > 180:
        raise LocbenchError(
            f"camera {name}: the equidistant fisheye model covers at most 180° (got {fov:g}°)"
        )
    return EquidistantFisheyeCamera.from_fov(width, height, fov)


def split_scene_name(scene: str) -> tuple[str, str]:
    """``urban-canyon-fisheye-130`` -> (``urban-canyon``, ``fisheye-130``)."""
    for world in WORLDS:
        if scene.startswith(world + "-"):
            return world, scene[len(world) + 1 :]
    raise LocbenchError(f"unknown synthetic scene {scene!r}")


def texture_detail(config: SyntheticConfig) -> float:
    """Texture density for an image size (1.0 at 640 px wide; coarser for small frames)."""
    return float(np.clip(max(config.width, config.height * 4 / 3) / 640.0, 0.12, 1.5))


def check_world(world: str) -> None:
    if world not in WORLDS:
        raise LocbenchError(f"unknown world {world!r} (known: {', '.join(WORLDS)})")


@dataclass(frozen=True)
class PlannedScene:
    """Poses and lighting of every frame of a scene, before rendering."""

    world: World
    train: list[list]  # per walk: list of Pose
    test: list[list]
    test_headings: list[np.ndarray]
    spacing_m: float


def plan_scene(world_name: str, config: SyntheticConfig) -> PlannedScene:
    """The walks of a scene; identical for every camera of the world."""
    check_world(world_name)
    config.validate()
    world = build_world(world_name, config.seed, texture_detail(config))
    spacing = config.frame_spacing_m or world.default_spacing_m
    stretch = training_stretch(world, config.train_frames, spacing)
    train_styles, test_styles = walk_styles(
        world, config.train_sequences, config.test_sequences, config.seed
    )
    train = [
        walk_poses(world, s, config.train_frames, stretch, config.seed)[0] for s in train_styles
    ]
    test, headings = [], []
    for style in test_styles:
        poses, heading = walk_poses(world, style, config.test_frames, stretch, config.seed)
        test.append(poses)
        headings.append(heading)
    return PlannedScene(world, train, test, headings, spacing)


def occluder_boxes(world: World, pose, heading_xy: np.ndarray, step: int, steps: int) -> Boxes:
    """The dynamic occluder at ``step`` of ``steps``: crossing the view ahead of the camera."""
    centre = pose.centre
    ahead = np.asarray(heading_xy, float)
    left = np.array([-ahead[1], ahead[0]])
    sweep = world.occluder_sweep_m
    offset = sweep - 2 * sweep * (step + 0.5) / steps  # left to right across the view
    xy = centre[:2] + world.occluder_distance_m * ahead + offset * left
    size = np.asarray(world.occluder_size_m, float)
    z0 = 0.2 if world.name == "urban-canyon" else 0.0
    lo = (xy[0] - size[0] / 2, xy[1] - size[1] / 2, z0)
    hi = (xy[0] + size[0] / 2, xy[1] + size[1] / 2, z0 + size[2])
    return Boxes.build([Box(lo, hi, tuple(world.occluder_tex), tag=OCCLUDER_TAG)])


def occluder_steps(config: SyntheticConfig, frames: int) -> dict[int, int]:
    """``{frame index: step}`` of the occluder event in the middle of a test walk."""
    if not config.occluder:
        return {}
    count = min(config.occluder_frames, frames)
    first = (frames - count) // 2
    return {first + k: k for k in range(count)}


def mean_fill_colour(planned: PlannedScene, camera: Camera) -> tuple[float, float, float]:
    """Mean RGB of the valid pixels of the training frames (fills the fisheye corners).

    Estimated from a quarter-resolution render of every training frame without
    anti-aliasing: the mean of an image barely depends on its resolution.
    """
    small = camera.scaled(0.25) if min(camera.width, camera.height) >= 32 else camera
    renderer = Renderer(planned.world.geometry, small, 1, image_circle_deg(small))
    total, count = np.zeros(3), 0
    lighting = planned.world.lighting_train
    for walk in planned.train:
        for pose in walk:
            result = renderer.render(pose, lighting)
            valid = result.coverage >= 1.0
            total += result.image[valid].sum(axis=0)
            count += int(valid.sum())
    mean = total / max(count, 1)
    return (float(mean[0]), float(mean[1]), float(mean[2]))


def scene_renderer(
    planned: PlannedScene, lens: Camera, config: SyntheticConfig
) -> tuple[Renderer, tuple[float, float, float]]:
    """The renderer of a planned scene's frames through ``lens``, and the colour outside
    its image circle (the scene's mean colour for a fisheye; black without a circle)."""
    circle = image_circle_deg(lens)
    renderer = Renderer(planned.world.geometry, lens, config.supersample, circle)
    fill = mean_fill_colour(planned, lens) if circle is not None else (0.0, 0.0, 0.0)
    return renderer, fill


def generate_scene(
    out_dir: Path,
    world: str,
    camera: str,
    config: SyntheticConfig | None = None,
    *,
    progress: bool = False,
) -> Path:
    """Render scene ``<world>-<camera>`` into ``out_dir`` (replacing an older one there).

    Args:
        out_dir: the scene folder to write; its parent is created if needed.
        world: ``urban-canyon`` or ``indoor``.
        camera: ``perspective-90``, ``fisheye-130``, ``fisheye-180`` (or any
            ``perspective-<fov>`` / ``fisheye-<fov>``).
        config: options; defaults to :class:`SyntheticConfig()`.
        progress: show a tqdm progress bar on stderr.
    Returns:
        ``out_dir``.
    """
    config = config or SyntheticConfig()
    config.validate()
    check_world(world)
    lens = parse_camera(camera, config.width, config.height)
    out_dir = Path(out_dir)
    tmp = _partial_scene_dir(out_dir)
    started = time.perf_counter()
    try:
        planned = plan_scene(world, config)
        circle = image_circle_deg(lens)
        renderer, fill = scene_renderer(planned, lens, config)
        title = f"rendering {world}-{camera}"
        frames = _render_walks(tmp, out_dir, planned, config, renderer, fill, title, progress)
        _write_scene_files(tmp, frames.splits, lens, circle)
        info = {
            "environment": planned.world.environment,
            "world": world,
            "camera": camera,
            "camera_model": lens.to_dict(),
            "horizontal_fov_deg": lens.horizontal_fov_deg,
            "image_circle_deg": circle,
            "seed": config.seed,
            "config": config.to_dict(),
            "generator_version": GENERATOR_VERSION,
            "frame_spacing_m": planned.spacing_m,
            "fill_rgb": [round(v, 3) for v in fill],
            "illumination_change": config.illumination_change,
            "occluded_frames": frames.occluded,
            "occluder_coverage": frames.coverage,
            "render_seconds": round(time.perf_counter() - started, 2),
        }
        (tmp / SCENE_INFO_FILE).write_text(json.dumps(info, indent=2) + "\n", encoding="utf-8")
        # last: the sha256 of every file, which ensure_scene checks before trusting them
        store.write_entry_manifest(tmp, {"format": 1, "scene": f"{world}-{camera}"})
        store.move_into_place(tmp, out_dir)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out_dir


def _partial_scene_dir(out_dir: Path) -> Path:
    """The hidden sibling folder a scene for ``out_dir`` is rendered into, created after
    checking that ``out_dir`` may be replaced (absent, empty or a synthetic scene).

    Raises:
        LocbenchError: ``out_dir`` is a file or a foreign folder, or its parent is not
            writable.
    """
    if out_dir.exists() and not out_dir.is_dir():
        raise LocbenchError(f"--out {out_dir}: exists and is not a folder")
    if out_dir.is_dir() and any(out_dir.iterdir()) and not (out_dir / SCENE_INFO_FILE).is_file():
        raise LocbenchError(
            f"--out {out_dir}: folder is not empty and is not a synthetic scene; not replacing it"
        )
    try:
        out_dir.parent.mkdir(parents=True, exist_ok=True)
        return store.make_temp_dir(out_dir.parent, f"{out_dir.name}.partial")
    except OSError as exc:
        raise LocbenchError(
            f"--out {out_dir}: cannot write to {out_dir.parent} ({exc.strerror or exc})"
        ) from None


@dataclass
class _RenderedFrames:
    """What rendering the walks leaves for the split files and the scene description.

    Attributes:
        splits: ``train`` and ``test``: (frame name, cam_from_world) of every frame, in order.
        occluded: test sequence -> names of its frames the occluder shows in.
        coverage: frame name -> fraction of its pixels the occluder covers (4 decimals).
    """

    splits: dict[str, list]
    occluded: dict[str, list[str]]
    coverage: dict[str, float]


def _render_walks(
    tmp: Path,
    out_dir: Path,
    planned: PlannedScene,
    config: SyntheticConfig,
    renderer: Renderer,
    fill: tuple[float, float, float],
    title: str,
    progress: bool,
) -> _RenderedFrames:
    """Render every walk to ``tmp/seqN/frameXXXXX.png`` (training walks first, N and the
    frames 1-based), the occluder crossing test walks and test walks lit by the test
    lighting when ``config`` asks; a progress bar ``title`` on stderr if ``progress``.

    Raises:
        LocbenchError: a frame cannot be written (names ``out_dir``).
    """
    import cv2
    from tqdm import tqdm

    total = sum(len(w) for w in planned.train) + sum(len(w) for w in planned.test)
    bar = tqdm(total=total, desc=title, unit="frame", disable=not progress, file=sys.stderr)
    frames = _RenderedFrames({"train": [], "test": []}, {}, {})
    number = 0
    with bar:
        for split, walks in (("train", planned.train), ("test", planned.test)):
            lighting = (
                planned.world.lighting_test
                if split == "test" and config.illumination_change
                else planned.world.lighting_train
            )
            for w, walk in enumerate(walks):
                number += 1
                sequence = f"seq{number}"
                (tmp / sequence).mkdir()
                events = occluder_steps(config, len(walk)) if split == "test" else {}
                for k, pose in enumerate(walk):
                    extra = None
                    if k in events:
                        heading = planned.test_headings[w][k]
                        extra = occluder_boxes(planned.world, pose, heading, events[k], len(events))
                    result = renderer.render(pose, lighting, extra)
                    name = f"{sequence}/frame{k + 1:05d}.png"
                    image = result.finish(fill)
                    if not cv2.imwrite(str(tmp / name), image[..., ::-1]):
                        raise LocbenchError(f"--out {out_dir}: cannot write {name}")
                    fraction = result.tag_fraction.get(OCCLUDER_TAG, 0.0)
                    if fraction > 0:
                        frames.occluded.setdefault(sequence, []).append(name)
                        frames.coverage[name] = round(fraction, 4)
                    frames.splits[split].append((name, pose))
                    bar.update(1)
    return frames


def _write_scene_files(
    tmp: Path, splits: dict[str, list], lens: Camera, circle: float | None
) -> None:
    """The split files, the COLMAP cameras file and the valid-pixel mask (all 255 without
    an image circle) of a scene rendered into ``tmp``."""
    import cv2

    write_split_file(tmp / "dataset_train.txt", splits["train"])
    write_split_file(tmp / "dataset_test.txt", splits["test"])
    (tmp / "cameras.txt").write_text(
        "# Camera list with one line of data per camera:\n"
        "#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]\n"
        f"{lens.to_colmap_line(1)}\n",
        encoding="utf-8",
    )
    if circle is not None:
        mask = lens.angle_mask(circle)
    else:
        mask = np.ones((lens.height, lens.width), bool)
    cv2.imwrite(str(tmp / "mask.png"), mask.astype(np.uint8) * 255)


def scene_info(folder: Path) -> dict | None:
    """The ``locbench_scene.json`` of a generated scene, or None if absent, unreadable or
    not a JSON object."""
    try:
        info = json.loads((Path(folder) / SCENE_INFO_FILE).read_text(encoding="utf-8-sig"))
    except (OSError, ValueError):
        return None
    return info if isinstance(info, dict) else None


def read_scene_description(folder: Path) -> dict:
    """The ``locbench_scene.json`` of a generated scene, checked for what locbench reads:
    ``world``, ``camera`` and ``generator_version`` strings and a ``config`` object.

    Raises:
        DatasetError: ``folder`` is not a folder, or its description is missing, does not
            parse or has the wrong structure; one line naming the file.
    """
    folder = Path(folder)
    path = folder / SCENE_INFO_FILE
    if not folder.is_dir():
        raise DatasetError(f"{folder}: is not a folder")
    try:
        # utf-8-sig: a byte-order mark is fine, as in every input (and as the Cambridge
        # loader reads this file)
        info = json.loads(path.read_text(encoding="utf-8-sig"))
    except FileNotFoundError:
        raise DatasetError(f"{path}: missing, so {folder} is not a synthetic scene") from None
    except (OSError, ValueError) as exc:
        raise DatasetError(f"{path}: does not parse ({' '.join(str(exc).split())})") from None
    if not isinstance(info, dict):
        raise DatasetError(f"{path}: expected a JSON object, got a JSON {type(info).__name__}")
    for key, kind, what in (
        ("world", str, "a string"),
        ("camera", str, "a string"),
        ("generator_version", str, "a string"),
        ("config", dict, "an object"),
    ):
        if not isinstance(info.get(key), kind):
            raise DatasetError(f"{path}: {key!r} must be {what}, got {info.get(key)!r}")
    return info


def ensure_scene(
    folder: Path,
    world: str,
    camera: str,
    config: SyntheticConfig,
    *,
    required: SyntheticConfig | None = None,
) -> bool:
    """Render the scene into ``folder`` unless it holds a usable one; returns True if it
    rendered. Workers that need the same scene at once render it once: the first under a
    file lock, the others wait and reuse it.

    With ``required`` (a cache folder), a scene rendered with other options or by
    another generator is rendered again, and one whose files do not match its manifest,
    whose description does not parse or that is not a folder is rendered again after one
    warning. Without it (a folder the user named), an existing scene is used whatever
    its options, and is never rendered over: see :func:`check_user_scene`.
    """
    folder = Path(folder)
    if required is None:
        if check_user_scene(folder, world, camera):
            return False
    elif _cached_scene_usable(folder, world, camera, required, warn=False):
        return False
    with store.file_lock(folder.parent / f".{folder.name}.lock"):
        if required is not None:
            if _cached_scene_usable(folder, world, camera, required, warn=True):
                return False
            store.remove_entry(folder)  # an interrupted render leaves nothing broken
        elif check_user_scene(folder, world, camera):
            return False  # another worker rendered it meanwhile
        generate_scene(folder, world, camera, config, progress=True)
        return True


def check_user_scene(folder: Path, world: str, camera: str) -> bool:
    """True if the user's ``folder`` holds scene ``<world>-<camera>`` (rendered with any
    options) whose files match its manifest; False if it is absent or an empty folder (to
    be rendered). A scene without a manifest (an older locbench's, or made by hand) is
    used as it is: there is nothing to check it against.

    Raises:
        DatasetError: anything else; such a folder is the user's, never rendered over:
            its description is missing, does not parse or has the wrong structure, it
            describes another scene or generator version, or a file differs from the
            manifest. One line naming the file.
    """
    if not (folder.exists() or folder.is_symlink()) or (
        folder.is_dir() and not any(folder.iterdir())
    ):
        return False
    info = read_scene_description(folder)
    path = folder / SCENE_INFO_FILE
    if (info["world"], info["camera"]) != (world, camera):
        raise DatasetError(
            f"{path}: describes scene {info['world']}-{info['camera']}, not {world}-{camera}"
        )
    if info["generator_version"] != GENERATOR_VERSION:
        raise DatasetError(
            f"{path}: rendered by generator version {info['generator_version']}, this "
            f"locbench renders version {GENERATOR_VERSION}; render it again with "
            "`locbench generate`"
        )
    if (folder / store.CACHE_MANIFEST).exists():
        try:
            store.verify_entry(folder, extra_files=True)
        except store.DamagedEntry as exc:
            raise DatasetError(
                f"{exc}; render the scene again with `locbench generate`, or delete "
                f"{store.CACHE_MANIFEST} to use the files as they are"
            ) from None
    return True


def _cached_scene_usable(
    folder: Path, world: str, camera: str, config: SyntheticConfig, *, warn: bool
) -> bool:
    """True if the cache folder holds scene ``<world>-<camera>`` rendered by this
    generator with ``config``, its files matching its manifest. With ``warn``, say why a
    damaged one (not one rendered with other options) cannot be used."""
    if not (folder.exists() or folder.is_symlink()):
        return False
    try:
        info = read_scene_description(folder)
        store.verify_entry(folder)  # first: an edited description is damage, not options
    except LocbenchError as exc:
        if warn:
            log.warning("cached scene %s is unusable (%s); rendering it again", folder, exc)
        return False
    # another scene, generator or options: rendered again, no damage to report
    return (
        info["generator_version"] == GENERATOR_VERSION
        and (info["world"], info["camera"]) == (world, camera)
        and info["config"] == json.loads(json.dumps(config.to_dict()))
    )
