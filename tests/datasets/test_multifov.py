"""Multi-FoV loader on small format fixtures, and the OCamCalib camera model."""

import numpy as np
import pytest

from locbench.cameras import read_colmap_cameras
from locbench.datasets import get_dataset
from locbench.datasets.multifov import MultiFovDataset, OCamCalibCamera, read_intrinsics
from locbench.errors import DatasetError, LocbenchError
from locbench.geometry import look_at, quat_wxyz_to_xyzw

# A fisheye polynomial of the Multi-FoV kind (a0 < 0, a1 = 0), about 180° across 640 px.
OCAM = (-203.0, 0.0, 1.5e-3, -2.0e-6, 4.0e-9)


def write_scene(folder, poses, intrinsics: str, size=(64, 48)):
    import cv2

    (folder / "data" / "img").mkdir(parents=True)
    (folder / "info").mkdir()
    rows = ["# id tx ty tz qx qy qz qw"]
    for k, pose in enumerate(poses, 1):
        world_from_cam = pose.inverse()
        q_xyzw = quat_wxyz_to_xyzw(world_from_cam.quat)
        rows.append(" ".join([str(k), *(repr(float(v)) for v in (*pose.centre, *q_xyzw))]))
        image = np.full((size[1], size[0], 3), k % 255, np.uint8)
        cv2.imwrite(str(folder / "data" / "img" / f"img{k:04d}_0.png"), image)
    (folder / "info" / "groundtruth.txt").write_text("\n".join(rows) + "\n")
    (folder / "info" / "intrinsics.txt").write_text(intrinsics)


def some_poses(n):
    return [look_at([0.3 * k, 0.1 * k, 1.5], [0.3 * k + 5, 2.0, 1.0 + 0.05 * k]) for k in range(n)]


def test_pinhole_scene_poses_split_and_intrinsics(tmp_path):
    poses = some_poses(10)
    intrinsics = (
        "K = [[329.115520046, 0.0, 320.0],\n [0.0, 329.115520046, 240.0],\n [0.0, 0.0, 1.0]]\n"
    )
    write_scene(tmp_path / "urban_pinhole", poses, intrinsics, size=(640, 480))
    dataset = MultiFovDataset(block_frames=2)
    assert dataset.scene_names(tmp_path) == ["urban_pinhole"]
    scene = dataset.load_scene(tmp_path, "urban_pinhole")
    frames = scene.train_frames + scene.test_frames
    assert sorted(f.name for f in frames)[0] == "data/img/img0001_0.png"
    assert [s.name for s in scene.test] == ["block004"]  # every fourth block of 2 frames
    assert len(scene.train_frames) == 8 and len(scene.test_frames) == 2
    by_name = {f.name: f for f in frames}
    for k, pose in enumerate(poses, 1):
        loaded = by_name[f"data/img/img{k:04d}_0.png"].cam_from_world
        assert np.abs(loaded.matrix() - pose.matrix()).max() < 1e-12
    camera = frames[0].camera
    assert camera.model == "PINHOLE" and (camera.width, camera.height) == (640, 480)
    assert camera.fx == pytest.approx(329.115520046) and camera.cx == 320.0
    assert scene.environment == "outdoor"


def test_groundtruth_is_camera_to_world_with_scalar_last_quaternion(tmp_path):
    # One frame, camera at (1, 2, 3) rotated 90° about world z: qx qy qz qw = 0 0 s s.
    folder = tmp_path / "vfr_room"
    write_scene(folder, some_poses(2), "K = [[100, 0, 32], [0, 100, 24], [0, 0, 1]]")
    s = np.sqrt(0.5)
    (folder / "info" / "groundtruth.txt").write_text(f"1 1 2 3 0 0 {s} {s}\n2 0 0 0 0 0 0 1\n")
    scene = MultiFovDataset(block_frames=1).load_scene(tmp_path, "vfr_room")
    pose = {f.name: f.cam_from_world for f in scene.train_frames + scene.test_frames}[
        "data/img/img0001_0.png"
    ]
    assert np.allclose(pose.centre, [1, 2, 3])
    # The camera x axis (first row of cam_from_world R) is world +y after a +90° turn about z.
    assert np.allclose(pose.R[0], [0, 1, 0])
    assert scene.environment == "indoor"


def test_fisheye_scene_uses_the_ocamcalib_model(tmp_path):
    line = "640 480 " + " ".join(repr(c) for c in OCAM) + " 319.5 239.5 1.0 0.0 0.0\n"
    write_scene(tmp_path / "urban_fisheye", some_poses(8), line, size=(640, 480))
    scene = get_dataset("multifov").load_scene(tmp_path, "urban_fisheye")
    camera = scene.train_frames[0].camera
    assert isinstance(camera, OCamCalibCamera)
    assert 150 < camera.horizontal_fov_deg < 200
    with pytest.raises(LocbenchError, match="pycolmap"):
        camera.to_pycolmap()


def test_ocamcalib_project_unproject_round_trip():
    camera = OCamCalibCamera(640, 480, *OCAM, 319.5, 239.5, 1.0, 0.02, -0.01)
    rng = np.random.default_rng(0)
    uv = rng.uniform([20, 20], [620, 460], (200, 2))
    rays = camera.unproject(uv)
    assert np.allclose(np.linalg.norm(rays, axis=1), 1.0)
    back, valid = camera.project(rays * rng.uniform(0.5, 20, (200, 1)))
    assert valid.all()
    assert np.abs(back - uv).max() < 1e-6
    # The optical centre projects to the principal point (0-based centre + 0.5).
    centre, _ = camera.project(np.array([[0.0, 0.0, 1.0]]))
    assert np.allclose(centre, [[320.0, 240.0]])
    # Scaling keeps the lens: the same ray lands at scaled pixels.
    half = camera.scaled(0.5)
    assert np.abs(half.project(rays)[0] - uv * 0.5).max() < 1e-6


def test_ocamcalib_cameras_file_round_trip(tmp_path):
    camera = OCamCalibCamera(640, 480, *OCAM, 319.5, 239.5)
    path = tmp_path / "cameras.txt"
    path.write_text(camera.to_colmap_line(3) + "\n")
    loaded = read_colmap_cameras(path)[3]
    assert loaded == camera


@pytest.mark.parametrize(
    ("content", "needle"),
    [
        ("K = [[1, 0, 2], [0, 1, 3]]", "3x3"),
        ("640 480 -200 0 0.001", "expected"),
        ("640 480 200 0 0.001 0 0 320 240", "negative"),
        ("640.5 480 -200 0 0.001 0 0 320 240", "size"),
        ("K = [[1e400, 0, 2], [0, 1, 3], [0, 0, 1]]", r"intrinsics.txt:1: .*1e400.* not a finite"),
        ("640 480\n-2_00 0 0.001 0 0 320 240", r"intrinsics.txt:2: a number has a '_'"),
    ],
)
def test_bad_intrinsics_name_the_file(tmp_path, content, needle):
    path = tmp_path / "intrinsics.txt"
    path.write_text(content)
    with pytest.raises(DatasetError, match=needle):
        read_intrinsics(path)


def test_bad_groundtruth_and_missing_images(tmp_path):
    folder = tmp_path / "urban_pinhole"
    write_scene(folder, some_poses(3), "K = [[100, 0, 32], [0, 100, 24], [0, 0, 1]]")
    truth = folder / "info" / "groundtruth.txt"
    good = truth.read_text()
    truth.write_text(good + "4 0 0 0 0 0 0\n")
    with pytest.raises(DatasetError, match="groundtruth.txt:5"):
        MultiFovDataset().load_scene(tmp_path, "urban_pinhole")
    truth.write_text(good + "1_0 0 0 0 0 0 0 1\n")  # int() and float() read 10
    with pytest.raises(DatasetError, match=r"groundtruth.txt:5: frame id '1_0' is not an integer"):
        MultiFovDataset().load_scene(tmp_path, "urban_pinhole")
    truth.write_text(good.replace("\n", "\x0c", 1) + "5 0 0 0 0 0 0 x\n")
    # the comment on line 1 runs on past the form feed (sed -n 4p shows the bad line)
    with pytest.raises(DatasetError, match=r"groundtruth.txt:4: pose value 'x' is not a number"):
        MultiFovDataset().load_scene(tmp_path, "urban_pinhole")
    truth.write_text(good + "9 0 0 0 0 0 0 1\n")
    with pytest.raises(DatasetError, match="img0009_0.png"):
        MultiFovDataset().load_scene(tmp_path, "urban_pinhole")
    with pytest.raises(DatasetError, match="unknown scene"):
        MultiFovDataset().load_scene(tmp_path, "nope")
    with pytest.raises(DatasetError, match="scene folder"):
        MultiFovDataset().scene_names(folder)
