import logging

import numpy as np
import pytest

from locbench.cameras import PinholeCamera, SimpleRadialCamera
from locbench.datasets import get_dataset
from locbench.datasets.cambridge import HEADER, read_nvm_cameras
from locbench.errors import DatasetError


def test_loader_recovers_exact_poses_in_the_pinned_convention(cambridge_scene):
    scene = get_dataset("cambridge").load_scene(cambridge_scene.root, cambridge_scene.scene)
    assert [s.name for s in scene.train] == ["seq1", "seq2"]
    assert [s.name for s in scene.test] == ["seq3"]
    for frames, truth in (
        (scene.train_frames, cambridge_scene.train),
        (scene.test_frames, cambridge_scene.test),
    ):
        assert [f.name for f in frames] == list(truth)
        for frame in frames:
            np.testing.assert_allclose(
                frame.cam_from_world.matrix(), truth[frame.name].matrix(), atol=1e-12
            )
    assert scene.environment == "outdoor"
    assert scene.train[0][0].load_image().shape == (48, 64, 3)


def test_label_columns_are_centre_and_world_to_camera_quaternion(tmp_path):
    folder = tmp_path / "S"
    import cv2

    # Rotation of 90° about z (w = x = cos 45°...): x_cam = R x_world + t with t = -R c.
    for seq, split in ((1, "train"), (2, "test")):
        (folder / f"seq{seq}").mkdir(parents=True)
        cv2.imwrite(str(folder / f"seq{seq}/frame00001.png"), np.zeros((4, 4, 3), np.uint8))
        line = f"seq{seq}/frame00001.png 1 2 3 0.7071067811865476 0 0 0.7071067811865476"
        (folder / f"dataset_{split}.txt").write_text("\n".join(HEADER) + "\n" + line + "\n")
    frame = get_dataset("cambridge").load_scene(tmp_path, "S").train_frames[0]
    np.testing.assert_allclose(frame.cam_from_world.centre, [1, 2, 3], atol=1e-12)
    np.testing.assert_allclose(
        frame.cam_from_world.R, [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-12
    )
    assert isinstance(frame.camera, SimpleRadialCamera)


def test_scene_discovery_and_unknown_scene(cambridge_scene, tmp_path):
    dataset = get_dataset("cambridge")
    assert dataset.scene_names(cambridge_scene.root) == ["Toy"]
    with pytest.raises(DatasetError, match="unknown scene 'Nope'.*found: Toy"):
        dataset.load_scene(cambridge_scene.root, "Nope")
    with pytest.raises(DatasetError, match="pass its parent"):
        dataset.scene_names(cambridge_scene.root / "Toy")


def replace_line(path, number, text):
    lines = path.read_text().splitlines()
    lines[number - 1] = text
    path.write_text("\n".join(lines) + "\n")


@pytest.mark.parametrize(
    "line, message",
    [
        ("seq1/frame00001.png 1 2 3 1 0 0", "expected 8 columns"),
        ("seq1/frame00001.png 1 nan 3 1 0 0 0", "pose value 'nan' is not a finite number"),
        ("seq1/frame00001.png 1 2 3 0 0 0 0", "zero quaternion"),
        ("seq1/frame00001.png 1 2 x 1 0 0 0", "pose value 'x' is not a number"),
    ],
)
def test_malformed_pose_lines_name_file_and_line(cambridge_scene, line, message):
    path = cambridge_scene.root / "Toy" / "dataset_train.txt"
    replace_line(path, 5, line)
    with pytest.raises(DatasetError, match=rf"dataset_train.txt:5: {message}"):
        get_dataset("cambridge").load_scene(cambridge_scene.root, "Toy")


def test_missing_split_file_and_missing_image(cambridge_scene):
    folder = cambridge_scene.root / "Toy"
    (folder / "seq1/frame00002.png").unlink()
    with pytest.raises(
        DatasetError, match=r"seq1/frame00002.png: image listed in .*dataset_train.txt"
    ):
        get_dataset("cambridge").load_scene(cambridge_scene.root, "Toy")
    (folder / "dataset_test.txt").unlink()
    with pytest.raises(DatasetError, match=r"dataset_test.txt: split file is missing"):
        get_dataset("cambridge").load_scene(cambridge_scene.root, "Toy")


def test_unreadable_image_is_named(cambridge_scene):
    scene = get_dataset("cambridge").load_scene(cambridge_scene.root, "Toy")
    frame = scene.train_frames[0]
    frame.image_path.write_bytes(b"not a png")
    with pytest.raises(DatasetError, match=r"frame00001.png: image is not a readable image"):
        frame.load_image()


def test_broken_label_is_dropped_with_a_warning_naming_it(cambridge_scene, caplog):
    path = cambridge_scene.root / "Toy" / "dataset_train.txt"
    replace_line(path, 5, "seq1/frame00002.png 3e9 1 1 1 0 0 0")
    with caplog.at_level(logging.WARNING):
        scene = get_dataset("cambridge").load_scene(cambridge_scene.root, "Toy")
    assert "seq1/frame00002.png" not in [f.name for f in scene.train_frames]
    assert len(scene.train_frames) == len(cambridge_scene.train) - 1
    assert "seq1/frame00002.png" in caplog.text


def test_intrinsics_from_nvm_scaled_to_the_image_size(cambridge_scene):
    folder = cambridge_scene.root / "Toy"
    names = list(cambridge_scene.train) + list(cambridge_scene.test)
    rows = [f"{n.replace('.png', '.jpg')} 1600 1 0 0 0 0 0 0 -0.01 0" for n in names]
    (folder / "reconstruction.nvm").write_text(
        "NVM_V3\n\n" + f"{len(rows)}\n" + "\n".join(rows) + "\n"
    )
    assert read_nvm_cameras(folder / "reconstruction.nvm")["seq1/frame00001"] == (1600.0, -0.01)
    scene = get_dataset("cambridge").load_scene(cambridge_scene.root, "Toy")
    camera = scene.train_frames[0].camera
    assert camera == SimpleRadialCamera(64, 48, 1600 * 64 / 1920, 32, 24, 0.01)


def test_cameras_file_mask_and_environment_are_read(cambridge_scene):
    import cv2

    folder = cambridge_scene.root / "Toy"
    camera = PinholeCamera.from_fov(64, 48, 90)
    (folder / "cameras.txt").write_text(camera.to_colmap_line() + "\n")
    mask = np.zeros((48, 64), np.uint8)
    mask[10:30, 10:40] = 255
    cv2.imwrite(str(folder / "mask.png"), mask)
    (folder / "locbench_scene.json").write_text('{"environment": "indoor"}')
    scene = get_dataset("cambridge").load_scene(cambridge_scene.root, "Toy")
    assert scene.environment == "indoor"
    assert all(f.camera == camera for f in scene.train_frames)
    np.testing.assert_array_equal(scene.test_frames[0].load_mask(), mask > 0)


def test_fingerprint_changes_with_labels(cambridge_scene):
    dataset = get_dataset("cambridge")
    before = dataset.load_scene(cambridge_scene.root, "Toy").fingerprint()
    assert before == dataset.load_scene(cambridge_scene.root, "Toy").fingerprint()
    replace_line(
        cambridge_scene.root / "Toy" / "dataset_test.txt", 4, "seq3/frame00001.png 9 9 9 1 0 0 0"
    )
    assert dataset.load_scene(cambridge_scene.root, "Toy").fingerprint() != before


def test_duplicate_frame_is_an_error_and_street_is_left_out_by_default(cambridge_scene):
    path = cambridge_scene.root / "Toy" / "dataset_train.txt"
    lines = path.read_text().splitlines()
    lines[4] = lines[3]
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(
        DatasetError, match=r"dataset_train.txt:5: seq1/frame00001.png is already listed at line 4"
    ):
        get_dataset("cambridge").load_scene(cambridge_scene.root, "Toy")
    assert get_dataset("cambridge").default_scenes(["KingsCollege", "Street"]) == ["KingsCollege"]


def load_toy(fixture):
    return get_dataset("cambridge").load_scene(fixture.root, fixture.scene)


@pytest.mark.parametrize(
    "keep, message",
    [
        (slice(3, None), "dataset_train.txt:1: expected the header line 'Visual Landmark Data"),
        (slice(1, None), r"dataset_train.txt:1: expected the header line"),
        (slice(0, 2), r"dataset_train.txt:3: expected the header line '' .*got end of file"),
    ],
)  # fmt: skip
def test_a_split_file_without_its_header_is_an_error_not_three_lost_frames(
    cambridge_scene, keep, message
):
    path = cambridge_scene.root / "Toy" / "dataset_train.txt"
    lines = path.read_text().splitlines()
    path.write_text("\n".join(lines[keep]) + "\n")
    with pytest.raises(DatasetError, match=message):
        load_toy(cambridge_scene)


def test_a_different_second_header_line_is_named(cambridge_scene):
    path = cambridge_scene.root / "Toy" / "dataset_test.txt"
    replace_line(path, 2, "ImageFile, Camera Position [X Y Z Q W P R]")
    with pytest.raises(DatasetError, match=r"dataset_test.txt:2: expected the header line"):
        load_toy(cambridge_scene)


def test_crlf_line_ends_and_a_byte_order_mark_load_identically(cambridge_scene):
    before = load_toy(cambridge_scene)
    for name in ("dataset_train.txt", "dataset_test.txt"):
        path = cambridge_scene.root / "Toy" / name
        path.write_bytes(b"\xef\xbb\xbf" + path.read_bytes().replace(b"\n", b"\r\n"))
    after = load_toy(cambridge_scene)
    assert after.fingerprint() == before.fingerprint()
    assert [f.name for f in after.train_frames] == [f.name for f in before.train_frames]


def test_an_image_in_both_splits_is_an_error_naming_both_lines(cambridge_scene):
    test_split = cambridge_scene.root / "Toy" / "dataset_test.txt"
    train_line = (cambridge_scene.root / "Toy" / "dataset_train.txt").read_text().splitlines()[5]
    replace_line(test_split, 5, train_line)  # seq1/frame00003.png, line 6 of the train file
    with pytest.raises(
        DatasetError,
        match=r"dataset_test.txt:5: image seq1/frame00003.png is also listed in "
        r".*dataset_train.txt:6 \(train and test must not overlap\)",
    ):
        load_toy(cambridge_scene)


@pytest.mark.parametrize(
    "focal, k1, message",
    [
        ("0", "0", "focal 0 is not a positive number"),
        ("-1600", "0", "focal -1600 is not a positive number"),
        ("nan", "0", "focal 'nan' is not a finite number"),
        ("inf", "0", "focal 'inf' is not a finite number"),
        ("1600", "nan", "k1 'nan' is not a finite number"),
    ],
)
def test_invalid_nvm_intrinsics_are_rejected_with_file_and_line(
    cambridge_scene, focal, k1, message
):
    folder = cambridge_scene.root / "Toy"
    names = list(cambridge_scene.train) + list(cambridge_scene.test)
    rows = [f"{n} 1600 1 0 0 0 0 0 0 0 0" for n in names]
    rows[2] = f"{names[2]} {focal} 1 0 0 0 0 0 0 {k1} 0"
    (folder / "reconstruction.nvm").write_text("NVM_V3\n\n" + f"{len(rows)}\n" + "\n".join(rows))
    with pytest.raises(DatasetError, match=rf"reconstruction.nvm:6: {message}"):
        load_toy(cambridge_scene)


@pytest.mark.parametrize(
    "text, message",
    [
        ("[1, 2]", r"expected a JSON object .*got a JSON list"),
        ('"indoor"', "expected a JSON object .*got a JSON str"),
        ('{"environment": "space"}', "environment 'space' is not one of outdoor, indoor"),
        ('{"environment": null}', "environment None is not one of outdoor, indoor"),
    ],
)
def test_scene_description_must_be_an_object_with_a_known_environment(
    cambridge_scene, text, message
):
    (cambridge_scene.root / "Toy" / "locbench_scene.json").write_text(text)
    with pytest.raises(DatasetError, match=rf"locbench_scene.json: {message}"):
        load_toy(cambridge_scene)


def test_a_non_unit_quaternion_is_normalized_with_a_warning_naming_the_line(
    cambridge_scene, caplog
):
    path = cambridge_scene.root / "Toy" / "dataset_train.txt"
    replace_line(path, 6, "seq1/frame00003.png 1 2 3 2 0 0 0")
    replace_line(path, 7, "seq1/frame00004.png 1 2 3 1.0005 0 0 0")  # within 1e-3: silent
    with caplog.at_level(logging.WARNING):
        scene = load_toy(cambridge_scene)
    assert f"{path}:6: quaternion norm 2 is not 1" in caplog.text
    assert ":7:" not in caplog.text and "more line" not in caplog.text
    np.testing.assert_allclose(scene.train_frames[2].cam_from_world.R, np.eye(3), atol=1e-12)


def test_an_image_of_another_size_is_an_error_naming_it(cambridge_scene):
    import cv2

    folder = cambridge_scene.root / "Toy"
    odd = folder / "seq3/frame00002.png"
    cv2.imwrite(str(odd), np.zeros((24, 32, 3), np.uint8))
    with pytest.raises(
        DatasetError, match=rf"{odd}: image is 32x24 but .*seq1/frame00001.png is 64x48"
    ):
        load_toy(cambridge_scene)


def test_cameras_file_must_match_the_image_size(cambridge_scene):
    camera = PinholeCamera.from_fov(32, 24, 90)
    (cambridge_scene.root / "Toy" / "cameras.txt").write_text(camera.to_colmap_line() + "\n")
    with pytest.raises(DatasetError, match=r"cameras.txt: camera 1 is 32x24 but the images"):
        load_toy(cambridge_scene)


def test_dropped_frames_are_recorded_in_the_scene(cambridge_scene):
    path = cambridge_scene.root / "Toy" / "dataset_train.txt"
    replace_line(path, 5, "seq1/frame00002.png 3e9 1 1 1 0 0 0")
    scene = load_toy(cambridge_scene)
    assert scene.dropped_frames == {"train": ("seq1/frame00002.png",)}
    assert load_toy(cambridge_scene).fingerprint() == scene.fingerprint()


def test_a_corrupt_png_is_one_error_and_nothing_from_libpng_on_stderr(cambridge_scene, capfd):
    scene = load_toy(cambridge_scene)
    frame = scene.train_frames[0]
    data = bytearray(frame.image_path.read_bytes())
    data[60:80] = bytes(20)  # inside the compressed pixels: the header still reads
    frame.image_path.write_bytes(bytes(data))
    capfd.readouterr()
    with pytest.raises(
        DatasetError, match=r"frame00001.png: image is not a readable image \(libpng"
    ):
        frame.load_image()
    captured = capfd.readouterr()
    assert captured.err == "" and captured.out == ""
    assert scene.train_frames[1].load_image().shape == (48, 64, 3)


def test_an_nvm_line_missing_a_column_is_an_error_not_a_shifted_focal(cambridge_scene):
    folder = cambridge_scene.root / "Toy"
    names = list(cambridge_scene.train) + list(cambridge_scene.test)
    rows = [f"{n} 1600 1 0 0 0 0 0 0 -0.01 0" for n in names]
    rows[1] = f"{names[1]} 1 0 0 0 0 0 0 -0.01 0"  # the focal is missing: qw would take it
    (folder / "reconstruction.nvm").write_text("NVM_V3\n\n" + f"{len(rows)}\n" + "\n".join(rows))
    with pytest.raises(DatasetError, match=r"reconstruction.nvm:5: expected 11 columns .* got 10"):
        load_toy(cambridge_scene)


def test_a_damaged_png_header_is_an_error_not_a_traceback(cambridge_scene):
    # Found by the fuzz suite: a flipped byte in the IHDR length made PIL raise
    # ValueError("Truncated IHDR chunk"), which image_size did not catch.
    image = cambridge_scene.root / "Toy" / "seq1" / "frame00001.png"
    data = bytearray(image.read_bytes())
    data[11] ^= 0x01  # IHDR length 13 -> 12
    image.write_bytes(bytes(data))
    with pytest.raises(DatasetError, match=rf"{image}: image is not readable"):
        load_toy(cambridge_scene)


@pytest.mark.parametrize(
    "value, message",
    [
        ("1_0", "pose value '1_0' is not a number"),  # float() would read 10
        ("1e200", r"pose value 1e200 is beyond ±1e\+12"),  # its square overflows later
        ("\u0661", "pose value '\u0661' is not a number"),  # an Arabic-Indic 1, float() reads it
    ],
)
def test_numbers_are_read_once_the_same_way(cambridge_scene, value, message):
    path = cambridge_scene.root / "Toy" / "dataset_train.txt"
    replace_line(path, 5, f"seq1/frame00002.png {value} 1 1 1 0 0 0")
    with pytest.raises(DatasetError, match=rf"dataset_train.txt:5: {message}"):
        load_toy(cambridge_scene)


def test_line_numbers_count_newlines_only(cambridge_scene):
    # a vertical tab or form feed is whitespace between fields, not a line end: the bad
    # line is the file's 6th (sed -n 6p), not the 7th that splitlines() would count
    path = cambridge_scene.root / "Toy" / "dataset_train.txt"
    lines = path.read_text().splitlines()
    lines[3] = lines[3].replace(" ", "\x0b", 1).replace(" ", "\x0c", 1)
    lines[5] = lines[5].split()[0] + " 1 2 x 1 0 0 0"
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(DatasetError, match=r"dataset_train.txt:6: pose value 'x'"):
        load_toy(cambridge_scene)


def test_an_image_path_that_is_a_folder_is_named_as_one(cambridge_scene):
    image = cambridge_scene.root / "Toy" / "seq1/frame00002.png"
    image.unlink()
    image.mkdir()
    with pytest.raises(DatasetError, match=r"frame00002.png: image listed in .* is a folder"):
        load_toy(cambridge_scene)


def test_an_unreadable_sequence_folder_is_one_error(tmp_path):
    from testdata import readable_tmp_dir, unprivileged, write_cambridge_scene

    with readable_tmp_dir() as root:
        write_cambridge_scene(root / "Cambridge", "Toy", frames=2, size=(32, 24))
        (root / "Cambridge" / "Toy" / "seq1").chmod(0o000)
        with unprivileged(), pytest.raises(DatasetError) as info:
            get_dataset("cambridge").load_scene(root / "Cambridge", "Toy")
        (root / "Cambridge" / "Toy" / "seq1").chmod(0o755)
    assert "seq1/frame00001.png: image listed in" in str(info.value)
    assert "cannot be read (Permission denied)" in str(info.value)


def test_an_nvm_without_a_listed_image_is_an_error_naming_it(cambridge_scene, capsys, tmp_path):
    from runfolders import assert_one_error, call

    folder = cambridge_scene.root / "Toy"
    names = list(cambridge_scene.train) + list(cambridge_scene.test)
    missing = ("seq2/frame00001.png", "seq3/frame00002.png")  # dataset_train.txt line 8, test
    rows = [f"{n} 1600 1 0 0 0 0 0 0 -0.01 0" for n in names if n not in missing]
    nvm = folder / "reconstruction.nvm"
    nvm.write_text("NVM_V3\n\n" + f"{len(rows)}\n" + "\n".join(rows) + "\n")
    message = (
        f"{folder / 'dataset_train.txt'}:8: image seq2/frame00001.png has no camera in {nvm} "
        f"(2 of the {len(names)} listed images have none)"
    )
    with pytest.raises(DatasetError) as info:
        load_toy(cambridge_scene)
    assert str(info.value) == message
    code, _, err = call(
        capsys, "compare", "--dataset", "cambridge", "--root", cambridge_scene.root,
        "--localizers", "mean-pose", "--out", tmp_path / "run", "--workdir", tmp_path / "c",
    )  # fmt: skip
    assert assert_one_error(code, err) == f"locbench: error: {message}"
    assert not (tmp_path / "run").exists()


def test_a_nul_byte_in_an_image_name_is_an_error_naming_the_line(cambridge_scene):
    path = cambridge_scene.root / "Toy" / "dataset_test.txt"
    replace_line(path, 4, "seq3/frame\x0000001.png 1 2 3 1 0 0 0")
    with pytest.raises(DatasetError) as caught:
        get_dataset("cambridge").load_scene(cambridge_scene.root, "Toy")
    assert str(caught.value) == f"{path}:4: split file holds a NUL byte (byte 11 of the line)"


@pytest.mark.parametrize(
    "name", ["../../outside.png", "/tmp/outside.png", "seq3/../../../outside.png"]
)
def test_an_image_name_leaving_the_scene_folder_is_an_error(cambridge_scene, tmp_path, name):
    """It would be read and scored, and copied into poses.txt and the kapture export."""
    import shutil

    outside = cambridge_scene.root.parent / "outside.png"
    shutil.copyfile(cambridge_scene.root / "Toy" / "seq3" / "frame00001.png", outside)
    name = name.replace("/tmp/outside.png", str(outside))
    path = cambridge_scene.root / "Toy" / "dataset_test.txt"
    replace_line(path, 4, f"{name} 1 2 3 1 0 0 0")
    with pytest.raises(DatasetError) as caught:
        get_dataset("cambridge").load_scene(cambridge_scene.root, "Toy")
    assert str(caught.value) == (
        f"{path}:4: image name {name!r} leaves the scene folder (expected a relative path "
        "below it, without '..')"
    )
