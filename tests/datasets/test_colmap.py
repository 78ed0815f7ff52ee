"""``--dataset colmap``: COLMAP projects as scenes, and COLMAP models as results files."""

import logging
import shutil

import cv2
import numpy as np
import pytest
from colmapdata import write_colmap_project, write_model
from runfolders import call
from testdata import QUICK_RETRIEVAL_SET

from locbench import store
from locbench.cameras import PinholeCamera, SimpleRadialCamera
from locbench.datasets import Scene, get_dataset
from locbench.datasets.colmap import read_colmap_results
from locbench.datasets.synthetic import SyntheticConfig, generate_scene
from locbench.errors import DatasetError
from locbench.geometry import Pose

TINY = SyntheticConfig(
    width=64, height=48, supersample=1, train_sequences=2, train_frames=4, test_sequences=1,
    test_frames=3, frame_spacing_m=1.5,
)  # fmt: skip


@pytest.fixture(scope="module")
def generated(tmp_path_factory):
    """A scene written by the generator (Cambridge layout), loaded by the Cambridge loader,
    and the same scene as COLMAP projects with a binary and a text model."""
    root = tmp_path_factory.mktemp("colmap-roundtrip")
    generate_scene(root / "cambridge" / "indoor-p90", "indoor", "perspective-90", TINY)
    scene = get_dataset("cambridge").load_scene(root / "cambridge", "indoor-p90")
    for fmt in ("bin", "txt"):
        write_colmap_project(scene, root / fmt / "indoor-p90", fmt)
    return root, scene


def toy(tmp_path, cambridge_scene, fmt="bin"):
    """The conftest Toy scene (pinhole cameras file) as a COLMAP project under tmp_path/c."""
    folder = cambridge_scene.root / cambridge_scene.scene
    (folder / "cameras.txt").write_text(PinholeCamera.from_fov(64, 48, 60).to_colmap_line() + "\n")
    scene = get_dataset("cambridge").load_scene(cambridge_scene.root, cambridge_scene.scene)
    return scene, write_colmap_project(scene, tmp_path / "c" / "Toy", fmt)


def load(project):
    return get_dataset("colmap").load_scene(project.parent, project.name)


@pytest.mark.parametrize("fmt", ["bin", "txt"])
def test_a_generated_scene_round_trips_through_a_colmap_model(generated, fmt):
    root, reference = generated
    scene = get_dataset("colmap").load_scene(root / fmt, "indoor-p90")
    assert [s.name for s in scene.train] == [s.name for s in reference.train] == ["seq1", "seq2"]
    assert [s.name for s in scene.test] == [s.name for s in reference.test] == ["seq3"]
    assert scene.environment == reference.environment == "indoor"
    for got, want in ((scene.train_frames, reference.train_frames),
                      (scene.test_frames, reference.test_frames)):  # fmt: skip
        assert [f.name for f in got] == [f.name for f in want]
        for a, b in zip(got, want, strict=True):
            assert a.camera == b.camera and a.camera.model == "PINHOLE"
            np.testing.assert_allclose(a.cam_from_world.matrix(), b.cam_from_world.matrix(),
                                       rtol=0, atol=1e-12)  # fmt: skip
            assert a.image_path.read_bytes() == b.image_path.read_bytes()
            assert a.mask_path is not None and b.mask_path is not None
    # The same frames; the COLMAP scene's fingerprint covers its model's points3D too.
    assert Scene.fingerprint(scene) == reference.fingerprint() != scene.fingerprint()


def test_compare_gives_the_same_medians_on_the_colmap_copy(generated, tmp_path, capsys):
    root, _ = generated
    medians = {}
    for dataset, where in (("cambridge", "cambridge"), ("colmap", "bin")):
        code, _, err = call(
            capsys, "-q", "compare", "--dataset", dataset, "--root", root / where,
            "--localizers", "mean-pose,retrieval", "--out", tmp_path / dataset,
            "--workdir", tmp_path / f"cache-{dataset}", *QUICK_RETRIEVAL_SET,
        )  # fmt: skip
        assert code == 0, err
        rows = store.read_csv(tmp_path / dataset / "metrics.csv")
        assert (rows["queries"] == 3).all()
        medians[dataset] = {
            row["localizer"]: (row["median_translation_m"], row["median_rotation_deg"])
            for _, row in rows.iterrows()
        }
    assert set(medians["colmap"]) == {"mean-pose", "retrieval"}
    assert medians["colmap"] == medians["cambridge"]


def test_datasets_lists_the_scenes_and_a_scene_folder_is_named(generated, capsys):
    root, _ = generated
    code, out, err = call(capsys, "datasets", "--root", root / "bin")
    assert code == 0, err
    assert "colmap: COLMAP projects" in out and "scenes: indoor-p90" in out
    assert get_dataset("colmap").scene_names(root / "txt") == ["indoor-p90"]
    with pytest.raises(DatasetError, match="this is a scene folder; pass its parent"):
        get_dataset("colmap").scene_names(root / "bin" / "indoor-p90")
    with pytest.raises(DatasetError, match="unknown scene 'nope'.*found: indoor-p90"):
        get_dataset("colmap").load_scene(root / "bin", "nope")


def test_a_model_in_sparse_without_0_and_names_without_folders(tmp_path, cambridge_scene):
    _, project = toy(tmp_path, cambridge_scene)
    shutil.move(project / "sparse" / "0", project / "model")
    shutil.rmtree(project / "sparse")
    shutil.move(project / "model", project / "sparse")
    scene = load(project)
    assert [len(s) for s in scene.train] == [4, 4]
    # Flat names: one sequence, natural order (frame2 before frame10).
    flat = tmp_path / "flat" / "F"
    (flat / "images").mkdir(parents=True)
    camera = PinholeCamera.from_fov(8, 6, 60)
    frames = []
    for i in (10, 2, 1):
        name = f"frame{i}.png"
        cv2.imwrite(str(flat / "images" / name), np.zeros((6, 8, 3), np.uint8))
        pose = Pose.from_centre_quat([i, 0, 0], [1, 0, 0, 0])
        frames.append(type(scene.train_frames[0])(name, flat / "images" / name, pose, camera))
    write_model(flat / "sparse", frames, "txt")
    (flat / "train.txt").write_text("frame10.png\nframe2.png\n")
    (flat / "test.txt").write_text("# hloc query list\nframe1.png PINHOLE 8 6 " +
                                   " ".join(map(str, camera.params)) + "\n")  # fmt: skip
    scene = load(flat)
    assert [s.name for s in scene.train] == ["images"]
    assert [f.name for f in scene.train[0]] == ["frame2.png", "frame10.png"]
    assert scene.test_frames[0].cam_from_world.centre.tolist() == [1, 0, 0]
    assert scene.environment == "outdoor" and scene.train_frames[0].mask_path is None


def test_cameras_are_per_image_and_a_size_mismatch_names_the_camera(tmp_path, cambridge_scene):
    scene, project = toy(tmp_path, cambridge_scene)
    frames = [*scene.train_frames, *scene.test_frames]
    other = SimpleRadialCamera(64, 48, 40.0, 32.0, 24.0, 0.01)
    frames[-1] = type(frames[-1])(frames[-1].name, frames[-1].image_path,
                                  frames[-1].cam_from_world, other)  # fmt: skip
    write_model(project / "sparse" / "0", frames, "txt")
    loaded = load(project)
    assert loaded.test_frames[-1].camera == other
    assert loaded.test_frames[0].camera == scene.test_frames[0].camera
    wrong = SimpleRadialCamera(32, 24, 40.0, 16.0, 12.0, 0.0)
    frames[-1] = type(frames[-1])(frames[-1].name, frames[-1].image_path,
                                  frames[-1].cam_from_world, wrong)  # fmt: skip
    write_model(project / "sparse" / "0", frames, "txt")
    cameras = project / "sparse" / "0" / "cameras.txt"
    with pytest.raises(DatasetError, match=rf"{cameras}:\d+: camera 2 is 32x24 but image .* 64x48"):
        load(project)


def test_images_of_several_sizes_load_with_their_cameras_and_run(tmp_path, cambridge_scene, capsys):
    """A model whose cameras differ in size (COLMAP's mapper gives each image size a
    camera): each image has its camera's size; mean-pose and retrieval run end to end."""
    scene, project = toy(tmp_path, cambridge_scene)
    frames = [*scene.train_frames, *scene.test_frames]
    sized = {  # a training sequence, and one test image of another aspect ratio
        "seq2/": PinholeCamera.from_fov(96, 72, 60),
        "seq3/frame00002": SimpleRadialCamera(80, 48, 50.0, 40.0, 24.0, 0.01),
    }
    for i, frame in enumerate(frames):
        camera = next((c for prefix, c in sized.items() if frame.name.startswith(prefix)), None)
        if camera is None:
            continue
        path = project / "images" / frame.name
        image = cv2.imread(str(path))
        cv2.imwrite(str(path), cv2.resize(image, (camera.width, camera.height)))
        frames[i] = type(frame)(frame.name, path, frame.cam_from_world, camera)
    write_model(project / "sparse" / "0", frames, "txt")
    loaded = load(project)
    sizes = {(f.camera.width, f.camera.height) for f in loaded.train_frames + loaded.test_frames}
    assert sizes == {(64, 48), (96, 72), (80, 48)}
    for got, want in zip(loaded.train_frames + loaded.test_frames, frames, strict=True):
        assert got.camera == want.camera and got.name == want.name
    code, _, err = call(
        capsys, "-q", "compare", "--dataset", "colmap", "--root", project.parent,
        "--localizers", "mean-pose,retrieval", "--out", tmp_path / "run",
        "--workdir", tmp_path / "cache", *QUICK_RETRIEVAL_SET,
    )  # fmt: skip
    assert code == 0, err
    rows = store.read_csv(tmp_path / "run" / "metrics.csv")
    assert sorted(rows["localizer"]) == ["mean-pose", "retrieval"]
    assert (rows["queries"] == 4).all() and (rows["localized_fraction"] == 1).all()
    # One mask.png for images of several sizes cannot fit them all: named in the loader.
    cv2.imwrite(str(project / "mask.png"), np.full((48, 64), 255, np.uint8))
    first, other = project / "images" / frames[0].name, project / "images" / frames[4].name
    message = (
        f"{project / 'mask.png'}: one mask for every image, but {first} is 64x48 and "
        f"{other} is 96x72 (a mask.png needs images of one size)"
    )
    with pytest.raises(DatasetError) as info:
        load(project)
    assert str(info.value) == message


def test_an_unsupported_camera_model_names_model_camera_and_file(tmp_path, cambridge_scene):
    _, project = toy(tmp_path, cambridge_scene, "txt")
    cameras = project / "sparse" / "0" / "cameras.txt"
    text = cameras.read_text().replace("PINHOLE 64 48", "RAD_TAN_THIN_PRISM_FISHEYE 64 48")
    cameras.write_text(text.replace("\n1 RAD", "\n1 RAD").rstrip("\n") + " 0" * 12 + "\n")
    message = f"{cameras}:4: camera 1 (RAD_TAN_THIN_PRISM_FISHEYE): unsupported camera model"
    with pytest.raises(DatasetError, match=message.replace("(", r"\(").replace(")", r"\)")):
        load(project)
    # The same in a binary model (pycolmap converts the text one), with a division model.
    import pycolmap

    cameras.write_text("1 SIMPLE_DIVISION 64 48 50 32 24 0.1\n")
    model = cameras.parent
    pycolmap.Reconstruction(str(model)).write_binary(str(model))
    with pytest.raises(
        DatasetError, match=rf"{model}/cameras.bin: camera 1 \(SIMPLE_DIVISION\): unsupported"
    ):
        load(project)


IMAGE = "seq1/frame00009.png"


@pytest.mark.parametrize(
    ("added", "message"),
    [
        ("seq9/frame00001.png",
         r"test.txt:5: 'seq9/frame00001.png' is not an image of the COLMAP model .*"
         r"; the closest is 'seq\d/"),
        ("seq3/frame00002.png", r"test.txt:5: seq3/frame00002.png is already listed at line 2"),
        ("seq1/frame00001.png",
         r"test.txt:5: image seq1/frame00001.png is also listed in .*train.txt:1"),
        (f"{IMAGE} PINHOLE 64 48 nan 1 2 3",
         r"test.txt:5: camera parameter 'nan' is not a finite number"),
        (f"{IMAGE} PINHOLE 64 x 1 1 2 3", r"test.txt:5: height 'x' is not an integer"),
        (f"{IMAGE} CUBE 64 48 1 1 2 3", r"test.txt:5: camera model CUBE: unsupported"),
        (f"{IMAGE} PINHOLE 64", r"test.txt:5: expected 'name' or 'name MODEL"),
        ("../outside.png", r"test.txt:5: image name '../outside.png' leaves images/ "),
        (None, r"test.txt: no image listed"),
    ],
)  # fmt: skip
def test_bad_lists_name_file_and_line(tmp_path, cambridge_scene, added, message):
    _, project = toy(tmp_path, cambridge_scene)
    path = project / "test.txt"
    text = path.read_text()
    path.write_text("\ufeff# nothing\n\n" if added is None else f"{text}{added}\n")
    with pytest.raises(DatasetError, match=message) as info:
        load(project)
    assert "\n" not in str(info.value) and str(project) in str(info.value)


def test_a_list_with_crlf_and_a_byte_order_mark_loads_identically(tmp_path, cambridge_scene):
    scene, project = toy(tmp_path, cambridge_scene)
    path = project / "train.txt"
    path.write_bytes(b"\xef\xbb\xbf" + path.read_bytes().replace(b"\n", b"\r\n"))
    assert load(project).fingerprint() == load(project).fingerprint()
    assert [f.name for f in load(project).train_frames] == [f.name for f in scene.train_frames]


def test_differing_intrinsics_on_a_query_line_are_reported_once(tmp_path, cambridge_scene, caplog):
    _, project = toy(tmp_path, cambridge_scene)
    path = project / "test.txt"
    lines = path.read_text().splitlines()
    path.write_text("".join(f"{line} SIMPLE_PINHOLE 64 48 40 32 24\n" for line in lines))
    with caplog.at_level(logging.WARNING):
        load(project)
    warned = [r.getMessage() for r in caplog.records if "intrinsics" in r.getMessage()]
    assert len(warned) == 1 and f"{path}:1:" in warned[0] and "(and 3 more)" in warned[0]


@pytest.mark.parametrize(
    ("line", "message"),
    [
        ("1 nan 0 0 0 0 0 0 1 seq1/frame00001.png",
         r"images.txt:5: pose value 'nan' is not a finite number"),
        ("1 1 0 0 0 1e200 0 0 1 seq1/frame00001.png", r"images.txt:5: pose value 1e200 is beyond"),
        ("1 0 0 0 0 0 0 0 1 seq1/frame00001.png", r"images.txt:5: zero quaternion"),
        ("1 1 0 0 0 0 0 0 seq1/frame00001.png", r"images.txt:5: expected 'IMAGE_ID QW"),
        ("2 1 0 0 0 0 0 0 1 seq1/frame00001.png",
         r"images.txt:7: image id 2 is already used at line 5"),
    ],
)  # fmt: skip
def test_a_bad_text_model_line_is_named(tmp_path, cambridge_scene, line, message):
    _, project = toy(tmp_path, cambridge_scene, "txt")
    path = project / "sparse" / "0" / "images.txt"
    lines = path.read_text().splitlines()
    assert lines[4].startswith("1 ")
    lines[4] = line
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(DatasetError, match=message):
        load(project)


def test_a_broken_binary_model_is_one_error_naming_the_folder(tmp_path, cambridge_scene):
    _, project = toy(tmp_path, cambridge_scene)
    model = project / "sparse" / "0"
    images = model / "images.bin"
    images.write_bytes(images.read_bytes()[:30])
    with pytest.raises(DatasetError, match=rf"{model}: pycolmap cannot read the COLMAP model"):
        load(project)
    (model / "points3D.bin").unlink()
    with pytest.raises(DatasetError, match="unknown scene 'Toy'"):
        load(project)


def test_a_listed_image_the_model_does_not_register_is_an_error(tmp_path, cambridge_scene):
    import pycolmap

    _, project = toy(tmp_path, cambridge_scene)
    model = project / "sparse" / "0"
    reconstruction = pycolmap.Reconstruction(str(model))
    image = reconstruction.find_image_with_name("seq3/frame00002.png")
    reconstruction.deregister_frame(image.frame_id)
    reconstruction.write_binary(str(model))
    with pytest.raises(
        DatasetError, match=r"test.txt:2: 'seq3/frame00002.png' is not an image of the COLMAP"
    ):
        load(project)
    poses = read_colmap_results(model)
    assert "seq3/frame00002.png" not in {p.name for p in poses} and len(poses) == 11


@pytest.mark.parametrize("fmt", ["bin", "txt"])
def test_a_model_of_localized_queries_reads_as_results(tmp_path, cambridge_scene, fmt):
    scene, _ = toy(tmp_path, cambridge_scene)
    folder = tmp_path / "localized"
    write_model(folder, scene.test_frames, fmt)
    for path in (folder, tmp_path):
        if path == tmp_path:  # a project folder: its sparse/0
            shutil.copytree(folder, tmp_path / "sparse" / "0")
        poses = read_colmap_results(path)
        assert [p.name for p in poses] == [f.name for f in scene.test_frames]
        for line, frame in zip(poses, scene.test_frames, strict=True):
            np.testing.assert_allclose(line.cam_from_world.matrix(),
                                       frame.cam_from_world.matrix(), atol=1e-12)  # fmt: skip
            assert line.quat[0] >= 0 and abs(np.linalg.norm(line.quat) - 1) < 1e-12
        # images.txt: 4 comment lines, then a pose line and a points line per image
        assert [p.line for p in poses] == ([5, 7, 9, 11] if fmt == "txt" else [0] * 4)
    with pytest.raises(DatasetError, match=r"not a COLMAP model folder"):
        read_colmap_results(tmp_path / "nothing")


def test_a_text_model_with_crlf_and_a_byte_order_mark_loads_identically(tmp_path, cambridge_scene):
    """COLMAP's own reader would read such a model as empty, without an error."""
    scene, project = toy(tmp_path, cambridge_scene, "txt")
    before = Scene.fingerprint(load(project))  # frames, poses, cameras
    for path in (project / "sparse" / "0").glob("*.txt"):
        path.write_bytes(b"\xef\xbb\xbf" + path.read_bytes().replace(b"\n", b"\r\n"))
    assert Scene.fingerprint(load(project)) == before == scene.fingerprint()
    poses = read_colmap_results(project / "sparse" / "0")
    assert [p.line for p in poses][:2] == [5, 7]


def test_a_model_with_frames_takes_its_poses_from_them_and_names_their_lines(
    tmp_path, cambridge_scene
):
    """COLMAP 3.12+ text models: a frame's rig_from_world is the pose (images.txt's
    copy is ignored, as COLMAP ignores it); its numbers are checked like images.txt's."""
    scene, project = toy(tmp_path, cambridge_scene, "txt")
    model = project / "sparse" / "0"
    images = model / "images.txt"
    lines = images.read_text().splitlines()
    fields = lines[4].split()
    fields[5] = "123"  # tx of the first image, in images.txt only
    lines[4] = " ".join(fields)
    images.write_text("\n".join(lines) + "\n")
    first = load(project).train_frames[0]
    assert first.name == fields[9]
    np.testing.assert_allclose(first.cam_from_world.t, scene.train_frames[0].cam_from_world.t)
    frames = model / "frames.txt"
    lines = frames.read_text().splitlines()
    assert lines[3].split()[:2] == ["1", "1"]
    lines[3] = lines[3].replace(lines[3].split()[6], "inf", 1)
    frames.write_text("\n".join(lines) + "\n")
    with pytest.raises(DatasetError, match=rf"{frames}:4: pose value 'inf' is not a finite"):
        load(project)


def test_the_docs_colmap_commands_work_as_printed(tmp_path, cambridge_scene, capsys, monkeypatch):
    """The docs' "COLMAP model" commands (docs/datasets.md), run in a folder holding
    scenes/myscene."""
    import shlex
    from pathlib import Path

    page = Path(__file__).parents[2] / "docs" / "datasets.md"
    section = page.read_text().split("### COLMAP model")[1]
    block = section.split("```sh\n", 1)[1].split("```", 1)[0]
    commands = [shlex.split(line.split("#")[0]) for line in block.splitlines() if line.strip()]
    assert [c[:2] for c in commands] == [["locbench", "datasets"], ["locbench", "compare"]]
    scene, _ = toy(tmp_path / "x", cambridge_scene)
    write_colmap_project(scene, tmp_path / "scenes" / "myscene")
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("LOCBENCH_CACHE", str(tmp_path / "cache"))
    code, out, err = call(capsys, *commands[0][1:])
    assert code == 0 and "scenes: myscene" in out.split("colmap:")[1].splitlines()[1], err
    code, out, err = call(capsys, *commands[1][1:])
    assert code == 0, err
    row = next(line for line in out.splitlines() if line.startswith("| myscene"))
    assert "—" not in row and row.count("°") == 2  # the table shows both results
    rows = store.read_csv(tmp_path / "runs" / "colmap" / "metrics.csv")
    assert sorted(rows["localizer"]) == ["mean-pose", "retrieval"] and (rows["queries"] == 4).all()


def test_the_fingerprint_follows_the_model_points(tmp_path, cambridge_scene):
    """sfm-sift's mapping = given maps with the points: a cached map must not outlive them."""
    _, project = toy(tmp_path, cambridge_scene, "txt")
    before = load(project).fingerprint()
    points = project / "sparse" / "0" / "points3D.txt"
    points.write_text(points.read_text() + "# edited\n")
    assert load(project).fingerprint() != before


def test_an_images_txt_without_its_points_lines_is_an_error_naming_the_line(
    tmp_path, cambridge_scene
):
    """Without the (possibly empty) POINTS2D line after each image line, every second
    image line would be read as points and its query lost as a failure."""
    scene, project = toy(tmp_path, cambridge_scene, "txt")
    folder = tmp_path / "localized"
    write_model(folder, scene.test_frames, "txt")
    images = folder / "images.txt"
    lines = images.read_text().splitlines()
    assert lines[4].split()[9] == scene.test_frames[0].name and lines[5] == ""
    points = "12.5 7.25 -1 3 4 -1"  # two 2D points, neither triangulated
    kept = [*lines[:5], points, *(line for line in lines[6:] if line)]
    images.write_text("\n".join(kept) + "\n")
    with pytest.raises(DatasetError) as caught:
        read_colmap_results(folder)
    assert str(caught.value) == (
        f"{images}:8: expected the POINTS2D line of the image on line 7 ('X Y POINT3D_ID "
        "...', possibly empty), got 10 fields: images.txt gives two lines per image"
    )
    model = project / "sparse" / "0" / "images.txt"
    lines = model.read_text().splitlines()
    model.write_text("\n".join(line for line in lines if line) + "\n")
    with pytest.raises(DatasetError, match=rf"{model}:6: expected the POINTS2D line of the "):
        load(project)


# --- units: a COLMAP model's scale is the user's to state --------------------------------


def test_a_colmap_scene_is_metric_only_when_its_scene_file_says_so(tmp_path, cambridge_scene):
    reference, project = toy(tmp_path, cambridge_scene)
    assert reference.metric and reference.units == "m"  # a built-in dataset: metres
    scene = load(project)
    assert (scene.metric, scene.metres_per_unit, scene.units) == (False, 1.0, "u")
    (project / "locbench_scene.json").write_text('{"metric": true}')
    assert (load(project).metric, load(project).units) == (True, "m")
    (project / "locbench_scene.json").write_text('{"metres_per_unit": 0.25}')
    scaled = load(project)
    assert (scaled.metric, scaled.metres_per_unit, scaled.units) == (True, 0.25, "m")
    # the poses are the model's as they are: only their errors are scaled when scored
    for a, b in zip(scaled.test_frames, scene.test_frames, strict=True):
        np.testing.assert_array_equal(a.cam_from_world.t, b.cam_from_world.t)


@pytest.mark.parametrize(
    "content, message",
    [
        ('{"metres_per_unit": -2}', "metres_per_unit -2 is not a positive finite number"),
        ('{"metres_per_unit": 0}', "metres_per_unit 0 is not a positive finite number"),
        ('{"metres_per_unit": NaN}', "metres_per_unit nan is not a positive finite number"),
        ('{"metres_per_unit": Infinity}', "metres_per_unit inf is not a positive finite"),
        ('{"metres_per_unit": "2"}', "metres_per_unit '2' is not a positive finite number"),
        ('{"metres_per_unit": true}', "metres_per_unit True is not a positive finite number"),
        ('{"metric": "yes"}', "metric 'yes' is not true or false"),
        ('{"metric": 1}', "metric 1 is not true or false"),
        ('{"metric": false, "metres_per_unit": 2}', "metres_per_unit 2 with metric false"),
    ],
)
def test_bad_units_in_the_scene_file_are_errors_naming_it(
    tmp_path, cambridge_scene, content, message
):
    _, project = toy(tmp_path, cambridge_scene)
    (project / "locbench_scene.json").write_text(content)
    with pytest.raises(DatasetError) as info:
        load(project)
    assert str(info.value).startswith(f"{project / 'locbench_scene.json'}: ")
    assert message in str(info.value) and "\n" not in str(info.value)


def test_a_cambridge_scene_file_cannot_unmake_metres(cambridge_scene):
    folder = cambridge_scene.root / cambridge_scene.scene
    for content in ('{"metric": false}', '{"metres_per_unit": 2}'):
        (folder / "locbench_scene.json").write_text(content)
        with pytest.raises(DatasetError, match="cambridge scenes are in metres"):
            get_dataset("cambridge").load_scene(cambridge_scene.root, cambridge_scene.scene)
    (folder / "locbench_scene.json").write_text('{"metric": true, "metres_per_unit": 1}')
    assert get_dataset("cambridge").load_scene(cambridge_scene.root, cambridge_scene.scene).metric
