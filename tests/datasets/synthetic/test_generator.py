"""Generated scenes: layout, poses through the Cambridge loader, determinism, bad options."""

import argparse
import json

import numpy as np
import pytest
from snapshots import snapshot

from locbench.datasets.cambridge import CambridgeDataset
from locbench.datasets.synthetic import (
    CAMERAS,
    SyntheticConfig,
    SyntheticDataset,
    cli,
    generate_scene,
    generator,
    plan_scene,
)
from locbench.errors import LocbenchError
from locbench.geometry import rotation_error_deg, translation_error_m

TINY = SyntheticConfig(
    width=64, height=48, supersample=1, train_sequences=2, train_frames=4, test_sequences=1,
    test_frames=3, frame_spacing_m=1.5,
)  # fmt: skip


def test_layout_and_loader_recover_the_generator_poses(tmp_path):
    out = generate_scene(tmp_path / "urban-canyon-fisheye-130", "urban-canyon", "fisheye-130", TINY)
    for name in ("dataset_train.txt", "dataset_test.txt", "cameras.txt", "mask.png",
                 "locbench_scene.json", "seq1/frame00001.png", "seq3/frame00003.png"):  # fmt: skip
        assert (out / name).is_file(), name
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no leftovers
    scene = CambridgeDataset().load_scene(tmp_path, out.name)
    planned = plan_scene("urban-canyon", TINY)
    assert [len(s) for s in scene.train] == [4, 4] and [len(s) for s in scene.test] == [3]
    for loaded, walks in ((scene.train, planned.train), (scene.test, planned.test)):
        for sequence, walk in zip(loaded, walks, strict=True):
            for frame, pose in zip(sequence, walk, strict=True):
                assert translation_error_m(frame.cam_from_world, pose) < 1e-9
                assert rotation_error_deg(frame.cam_from_world, pose) < 1e-6
                assert np.abs(frame.cam_from_world.R - pose.R).max() < 1e-12
    camera = scene.train[0][0].camera
    assert camera.model == "FISHEYE" and abs(camera.horizontal_fov_deg - 130) < 1e-9
    assert scene.environment == "outdoor"
    mask = scene.train[0][0].load_mask()
    assert mask.shape == (48, 64) and not mask[0, 0] and mask[24, 32]
    image = scene.train[0][0].load_image()
    fill = np.rint(scene.extra["fill_rgb"]).astype(int)
    assert np.abs(image[0, 0].astype(int) - fill).max() <= 1  # corners: the dataset mean


def test_three_cameras_share_poses_and_differ_in_optics(tmp_path):
    scenes = {}
    for camera in CAMERAS:
        generate_scene(tmp_path / f"indoor-{camera}", "indoor", camera, TINY)
        scenes[camera] = CambridgeDataset().load_scene(tmp_path, f"indoor-{camera}")
    reference = scenes[CAMERAS[0]]
    for camera, scene in scenes.items():
        assert scene.environment == "indoor"
        for a, b in zip(reference.train_frames + reference.test_frames,
                        scene.train_frames + scene.test_frames, strict=True):  # fmt: skip
            assert a.name == b.name
            assert np.array_equal(a.cam_from_world.matrix(), b.cam_from_world.matrix()), camera
    images = [s.train[0][1].load_image() for s in scenes.values()]
    assert not np.array_equal(images[0], images[1]) and not np.array_equal(images[1], images[2])


def test_same_seed_same_images_other_seed_other_images(tmp_path):
    a = generate_scene(tmp_path / "a" / "s", "urban-canyon", "perspective-90", TINY)
    b = generate_scene(tmp_path / "b" / "s", "urban-canyon", "perspective-90", TINY)
    c = generate_scene(tmp_path / "c" / "s", "urban-canyon", "perspective-90",
                       SyntheticConfig(**{**TINY.to_dict(), "seed": 1}))  # fmt: skip
    for name in ("seq1/frame00002.png", "seq3/frame00001.png"):
        assert (a / name).read_bytes() == (b / name).read_bytes()
        assert (a / name).read_bytes() != (c / name).read_bytes()
    assert (a / "dataset_train.txt").read_text() == (b / "dataset_train.txt").read_text()


def test_test_walks_are_not_training_walks():
    planned = plan_scene(
        "urban-canyon", SyntheticConfig(width=64, height=48, train_frames=20, test_frames=15)
    )
    train = np.array([p.centre for walk in planned.train for p in walk])
    for walk in planned.test:
        for pose in walk:
            assert np.min(np.linalg.norm(train - pose.centre, axis=1)) > 0.2


def test_occluder_and_illumination_change(tmp_path):
    config = SyntheticConfig(**{**TINY.to_dict(), "test_frames": 5, "occluder": True,
                                "occluder_frames": 3, "illumination_change": True})  # fmt: skip
    plain_cfg = SyntheticConfig(**{**TINY.to_dict(), "test_frames": 5})
    out = generate_scene(tmp_path / "x" / "s", "urban-canyon", "fisheye-180", config)
    plain = generate_scene(tmp_path / "y" / "s", "urban-canyon", "fisheye-180", plain_cfg)
    info = json.loads((out / "locbench_scene.json").read_text())
    occluded = info["occluded_frames"]["seq3"]
    assert occluded and set(occluded) <= {f"seq3/frame0000{k}.png" for k in (2, 3, 4)}
    assert all(info["occluder_coverage"][name] > 0.01 for name in occluded)
    # Training frames are lit the same; test frames differ (light and occluder).
    assert (out / "seq1/frame00001.png").read_bytes() == (
        plain / "seq1/frame00001.png"
    ).read_bytes()
    assert (out / "seq3/frame00001.png").read_bytes() != (
        plain / "seq3/frame00001.png"
    ).read_bytes()


@pytest.mark.parametrize(
    ("world", "camera", "config", "needle"),
    [
        ("mars", "perspective-90", TINY, "unknown world"),
        ("indoor", "telescope-5", TINY, "unknown camera"),
        ("indoor", "fisheye-0", TINY, "positive"),
        ("indoor", "perspective--30", TINY, "positive"),
        ("indoor", "fisheye-200", TINY, "180"),
        ("indoor", "perspective-180", TINY, "180"),
        ("indoor", "fisheye-130", SyntheticConfig(**{**TINY.to_dict(), "train_frames": 0}),
         "train_frames"),
        ("indoor", "fisheye-130", SyntheticConfig(**{**TINY.to_dict(), "test_sequences": 0}),
         "test_sequences"),
        ("indoor", "fisheye-130", SyntheticConfig(**{**TINY.to_dict(), "frame_spacing_m": 50.0}),
         "frame_spacing_m"),
    ],
)  # fmt: skip
def test_bad_options_raise_locbench_error(tmp_path, world, camera, config, needle):
    with pytest.raises(LocbenchError, match=needle):
        generate_scene(tmp_path / "s", world, camera, config)
    assert not (tmp_path / "s").exists()


def test_unwritable_output_folder(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    with pytest.raises(LocbenchError, match="cannot write"):
        generate_scene(blocker / "scene", "indoor", "fisheye-130", TINY)
    stranger = tmp_path / "mine"
    stranger.mkdir()
    (stranger / "thesis.tex").write_text("keep me")
    with pytest.raises(LocbenchError, match="not empty"):
        generate_scene(stranger, "indoor", "fisheye-130", TINY)


def test_interrupted_generation_leaves_nothing(tmp_path, monkeypatch):
    calls = {"n": 0}
    original = generator.Renderer.render

    def failing(self, *args, **kwargs):
        calls["n"] += 1
        if calls["n"] > 3:
            raise KeyboardInterrupt
        return original(self, *args, **kwargs)

    monkeypatch.setattr(generator.Renderer, "render", failing)
    with pytest.raises(KeyboardInterrupt):
        generate_scene(tmp_path / "scene", "indoor", "perspective-90", TINY)
    assert list(tmp_path.iterdir()) == []


def test_dataset_generates_once_and_regenerates_on_config_change(tmp_path, monkeypatch):
    monkeypatch.setenv("LOCBENCH_CACHE", str(tmp_path))
    dataset = SyntheticDataset(TINY)
    root = dataset.default_root()
    assert len(dataset.scene_names(root)) == 6
    assert dataset.default_scenes(dataset.scene_names(root)) == ["urban-canyon-perspective-90"]
    scene = dataset.load_scene(None, "indoor-fisheye-130")
    assert scene.dataset == "synthetic" and scene.name == "indoor-fisheye-130"
    marker = root / "indoor-fisheye-130" / "seq1" / "frame00001.png"
    stamp = marker.stat().st_mtime_ns
    dataset.load_scene(root, "indoor-fisheye-130")
    assert marker.stat().st_mtime_ns == stamp  # reused
    other = SyntheticDataset(SyntheticConfig(**{**TINY.to_dict(), "train_frames": 3}))
    again = other.load_scene(None, "indoor-fisheye-130")
    assert [len(s) for s in again.train] == [3, 3]
    with pytest.raises(LocbenchError, match="urban-canyon-perspective-90"):
        dataset.load_scene(root, "moon-fisheye-130")


def test_a_scene_under_a_user_folder_is_used_whatever_its_options(tmp_path):
    generate_scene(tmp_path / "indoor-perspective-90", "indoor", "perspective-90", TINY)
    scene = SyntheticDataset().load_scene(tmp_path, "indoor-perspective-90")
    assert [len(s) for s in scene.train] == [TINY.train_frames] * TINY.train_sequences


def test_default_root_follows_the_cache_variable(monkeypatch, tmp_path):
    monkeypatch.setenv("LOCBENCH_CACHE", str(tmp_path))
    assert SyntheticDataset().default_root() == tmp_path / "synthetic"


def test_cli_writes_a_scene_and_rejects_bad_options(tmp_path, capsys):
    parser = argparse.ArgumentParser()
    cli.add_arguments(parser)
    base = ["--world", "indoor", "--width", "64", "--height", "48", "--supersample", "1",
            "--train-sequences", "1", "--train-frames", "2", "--test-sequences", "1",
            "--test-frames", "1", "--no-progress"]  # fmt: skip
    args = parser.parse_args([*base, "--camera", "fisheye-180", "--out", str(tmp_path / "s")])
    assert cli.run(args) == 0
    assert (tmp_path / "s" / "dataset_test.txt").is_file()
    for extra, needle in (
        (["--camera", "fisheye-130", "--fov", "-5"], "--fov"),
        (["--camera", "fisheye-130", "--fov", "181"], "180"),
        (["--camera", "zoom-50"], "unknown camera"),
        (["--camera", "fisheye-130", "--train-frames", "0"], "train_frames"),
    ):
        args = parser.parse_args([*base, *extra, "--out", str(tmp_path / "t")])
        with pytest.raises(LocbenchError, match=needle):
            cli.run(args)
    bad_world = parser.parse_args(
        ["--world", "moon", "--camera", "fisheye-130", "--out", str(tmp_path / "u")]
    )
    with pytest.raises(LocbenchError, match="--world"):
        cli.run(bad_world)


@pytest.mark.parametrize(
    "damage, needle",
    [
        (lambda info: info.write_text('{"world": "indoor",'), "does not parse"),
        (lambda info: info.write_text("[1, 2]"), "expected a JSON object, got a JSON list"),
        (lambda info: info.write_text('{"world": "indoor"}'), "'camera' must be a string"),
        (lambda info: (info.parent / "seq1" / "frame00001.png").write_bytes(b"x"), "differs"),
    ],
    ids=["truncated", "a-list", "no-camera", "an-image"],
)
def test_a_damaged_scene_under_a_user_folder_is_an_error_and_left_as_it_is(
    tmp_path, damage, needle
):
    from locbench.errors import DatasetError
    from locbench.runner import RunConfig, run

    folder = generate_scene(tmp_path / "indoor-perspective-90", "indoor", "perspective-90", TINY)
    damage(folder / "locbench_scene.json")
    before = snapshot(folder)
    config = RunConfig(
        dataset="synthetic",
        root=tmp_path,
        scenes=("indoor-perspective-90",),
        localizers=("mean-pose",),
        out=tmp_path / "run",
        workdir=tmp_path / "cache",
    )
    with pytest.raises(DatasetError, match=needle) as error:
        run(config)  # the CLI prints it as one line, exit code 2
    message = str(error.value)
    assert "\n" not in message and str(folder) in message
    assert snapshot(folder) == before  # never rendered over


def test_a_damaged_scene_in_the_cache_is_rendered_again_with_one_warning(
    tmp_path, monkeypatch, caplog
):
    import logging

    from locbench import store

    monkeypatch.setenv("LOCBENCH_CACHE", str(tmp_path))
    dataset = SyntheticDataset(TINY)
    dataset.load_scene(None, "indoor-perspective-90")
    folder = dataset.default_root() / "indoor-perspective-90"
    clean = snapshot(folder)
    for damage in ("[1, 2]", "{"):
        (folder / "locbench_scene.json").write_text(damage)
        caplog.clear()
        with caplog.at_level(logging.WARNING):
            scene = dataset.load_scene(None, "indoor-perspective-90")
        (warning,) = [r.getMessage() for r in caplog.records if "cached scene" in r.getMessage()]
        assert "locbench_scene.json" in warning and "rendering it again" in warning
        assert [len(s) for s in scene.test] == [TINY.test_frames]
        store.verify_entry(folder)
        again = snapshot(folder)
        # the same scene, but for the render time its description notes
        assert {k: v for k, v in again.items() if k.endswith(".png")} == {
            k: v for k, v in clean.items() if k.endswith(".png")
        }
    store.remove_entry(folder)
    folder.write_text("a file where the scene belongs")
    caplog.clear()
    with caplog.at_level(logging.WARNING):
        dataset.load_scene(None, "indoor-perspective-90")
    assert "is not a folder" in caplog.text and folder.is_dir()


def test_a_scene_generated_under_any_name_is_listed_and_used_by_it(tmp_path, capsys):
    from runfolders import call

    from locbench.errors import ConfigError
    from locbench.runner import select_scenes

    scenes = tmp_path / "scenes"
    size = ["--width", "64", "--height", "48", "--supersample", "1", "--no-progress"]
    frames = ["--train-sequences", "1", "--train-frames", "3", "--test-sequences", "1",
              "--test-frames", "2"]  # fmt: skip
    code, out, err = call(
        capsys, "generate", "synthetic", "--world", "indoor", "--camera", "perspective-90",
        "--fov", "100", "--out", scenes / "indoor-250", *size, *frames,
    )  # fmt: skip
    assert code == 0, err
    # a Cambridge scene's own locbench_scene.json ({"environment": ...}) is no generated scene
    (scenes / "KingsCollege").mkdir()
    (scenes / "KingsCollege" / "locbench_scene.json").write_text('{"environment": "outdoor"}')
    code, out, err = call(capsys, "datasets", "--dataset", "synthetic", "--root", scenes)
    assert code == 0, err
    assert out.startswith("synthetic: ") and out.count("scenes:") == 1
    listed = out.split("scenes: ", 1)[1].strip().split(", ")
    assert listed[-1] == "indoor-250" and "urban-canyon-perspective-90" in listed
    assert "KingsCollege" not in listed
    dataset = SyntheticDataset()  # other options than the scene's: used as it is
    assert select_scenes(dataset, scenes, ["indoor-250"]) == ["indoor-250"]
    scene = dataset.load_scene(scenes, "indoor-250")
    assert scene.dataset == "synthetic" and scene.name == "indoor-250"
    assert [len(s) for s in scene.train] == [3] and [len(s) for s in scene.test] == [2]
    assert scene.environment == "indoor" and scene.extra["camera"] == "perspective-100"
    # the cache keeps its six names; a damaged description is named, never rendered over
    assert "indoor-250" not in dataset.scene_names(dataset.default_root())
    with pytest.raises(ConfigError, match="unknown scene 'indoor-250'"):
        select_scenes(dataset, dataset.default_root(), ["indoor-250"])
    # without its manifest (nothing to check edits against), a description re-saved with
    # a byte-order mark still reads, as the Cambridge loader reads it
    description = scenes / "indoor-250" / "locbench_scene.json"
    (scenes / "indoor-250" / "locbench_manifest.json").unlink()
    description.write_bytes(b"\xef\xbb\xbf" + description.read_bytes())
    assert dataset.load_scene(scenes, "indoor-250").extra["camera"] == "perspective-100"
    description.write_text("{")
    with pytest.raises(LocbenchError, match=r"indoor-250/locbench_scene.json: does not parse"):
        dataset.load_scene(scenes, "indoor-250")
    code, _, err = call(capsys, "datasets", "--dataset", "nope")
    assert code == 2 and "option --dataset: unknown dataset 'nope'" in err
