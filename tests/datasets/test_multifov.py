"""Multi-FoV loader on small format fixtures, and the OCamCalib camera model checked
against the author's own implementation, zhangzichao/omni_cam."""

import numpy as np
import pytest
from runfolders import assert_one_error, call

from locbench.cameras import read_colmap_cameras
from locbench.datasets import get_dataset
from locbench.datasets.multifov import (
    Calibration,
    MultiFovDataset,
    OCamCalibCamera,
    read_calibration,
    read_intrinsics,
    valid_pixels,
)
from locbench.errors import DatasetError, LocbenchError
from locbench.geometry import look_at, quat_wxyz_to_xyzw

# A fisheye polynomial of the Multi-FoV kind (a0 < 0, a1 = 0), about 180° across 640 px.
OCAM = (-203.0, 0.0, 1.5e-3, -2.0e-6, 4.0e-9)
PINHOLE_K = "K = [[329.115520046, 0.0, 320.0],\n [0.0, 329.115520046, 240.0],\n [0.0, 0.0, 1.0]]\n"

# zhangzichao/omni_cam at commit 62968ca92cd651106cb3657750a3cab91626282e,
# test/ocam_param.txt (one line, the whole file): width height, a0..a4, cx cy,
# c d e (the affine "distortion"), then the 12 inverse-polynomial coefficients.
# Its polynomial is a catadioptric one (rays up to 161° off the axis at the corners).
OMNI_CAM_PARAM = (
    "640 480 -69.6915 0.000000e+00 5.4772e-4 2.1371e-5 -8.7523e-9 320.0 240.0 1.0 0.0 0.0 "
    "142.7468 104.8486 7.3973 17.4581 12.6308 -4.3751 6.9093 10.9703 -0.6053 -3.9119 -1.0675 0.0"
)
AFFINE = (1.02, 0.01, -0.005)  # the non-identity (c, d, e) of issue 25


class OmniCamReference:
    """A line-by-line transcription of omni_cam's ``src/ocam.cpp`` (same commit) -- the
    reference's formulas, not locbench's. Keypoints are omni_cam's pixel coordinates;
    locbench's pixel ``(u, v)`` is the keypoint ``(u - 0.5, v - 0.5)``.
    """

    def __init__(self, text: str):
        # OCam::loadOCam (lines 162-200): the numbers in this order.
        values = [float(x) for x in text.split()]
        self.image_size = values[0:2]
        self.polynomial = values[2:7]
        self.principal_point = np.array(values[7:9])
        distortion = values[9:12]
        self.inverse_polynomial = values[12:24]
        # distortionToAffineCorrection (lines 10-17): Eigen's comma initializer fills
        # row by row, "result << 1.0, distortion(2), distortion(1), distortion(0)".
        self.affine = np.array([[1.0, distortion[2]], [distortion[1], distortion[0]]])
        self.affine_inverse = np.linalg.inv(self.affine)  # line 29

    def back_project3(self, keypoint) -> np.ndarray:
        # OCam::backProject3 (lines 32-51).
        rectified = self.affine_inverse @ (np.asarray(keypoint, float) - self.principal_point)
        rho = np.linalg.norm(rectified)
        z = self.polynomial[4]
        z = self.polynomial[3] + z * rho
        z = self.polynomial[2] + z * rho
        z = self.polynomial[1] + z * rho
        z = self.polynomial[0] + z * rho
        bearing = np.array([rectified[0], rectified[1], -1.0 * z])
        return bearing / np.linalg.norm(bearing)

    def project3(self, point_3d) -> np.ndarray:
        # OCam::project3 (lines 53-81), without the Jacobian.
        x, y, z = point_3d[0], point_3d[1], -point_3d[2]
        xy_norm = np.sqrt(x**2 + y**2)
        theta = np.arctan(z / xy_norm)
        rho = sum(b * theta**i for i, b in enumerate(self.inverse_polynomial))
        raw_uv = np.array([x / xy_norm * rho, y / xy_norm * rho])
        return self.affine @ raw_uv + self.principal_point


@pytest.fixture(autouse=True)
def cache(tmp_path, monkeypatch):
    """The valid-pixel masks go to this test's own cache."""
    monkeypatch.setenv("LOCBENCH_CACHE", str(tmp_path / "cache"))
    return tmp_path / "cache"


def with_affine(text: str, affine) -> str:
    values = text.split()
    values[9:12] = [repr(float(a)) for a in affine]
    return " ".join(values)


def test_omni_cam_transcription_reproduces_its_own_unit_tests():
    # test/test_ocam.cpp (same commit), lines 42-64, with their tolerances.
    reference = OmniCamReference(OMNI_CAM_PARAM)
    keypoint = reference.project3(np.array([1.0, 1.0, -1.0]))
    assert np.abs(keypoint - [4.729118411664447e02, 3.929118411664447e02]).max() < 1e-4
    bearing = reference.back_project3([400.0, 300.0])
    assert np.abs(bearing - [0.733011271294813, 0.549758453471110, 0.400574735838165]).max() < 1e-5


@pytest.mark.parametrize("affine", [(1.0, 0.0, 0.0), AFFINE])
def test_ocamcalib_camera_agrees_with_omni_cam(tmp_path, affine):
    text = with_affine(OMNI_CAM_PARAM, affine)
    reference = OmniCamReference(text)
    path = tmp_path / "intrinsics.txt"
    path.write_text(text + "\n")
    calibration = read_calibration(path)
    camera = calibration.camera
    assert isinstance(camera, OCamCalibCamera) and (camera.c, camera.d, camera.e) == affine
    assert len(calibration.inverse_polynomial) == 12
    rng = np.random.default_rng(1)
    keypoints = np.vstack([[500.0, 100.0], [320.0, 240.0], [0.0, 0.0], [639.0, 479.0],
                           rng.uniform([0, 0], [640, 480], (200, 2))])  # fmt: skip
    expected = np.array([reference.back_project3(kp) for kp in keypoints])
    rays = camera.unproject(keypoints + 0.5)
    assert np.abs(rays - expected).max() < 1e-9
    # The exact inverse of backProject3: each ray returns to its keypoint.
    uv, valid = camera.project(expected * rng.uniform(0.5, 20, (len(expected), 1)))
    assert valid.all()
    assert np.abs(uv - 0.5 - keypoints).max() < 1e-9
    # omni_cam's own projection (its fitted inverse polynomial) within that fit's
    # accuracy, inside the image circle it was fitted on (rho < 240 px).
    inside = np.linalg.norm(np.linalg.solve(reference.affine, (keypoints - [320, 240]).T), axis=0)
    inside = (inside < 240) & (inside > 0)
    projected = np.array([reference.project3(ray) for ray in expected[inside]])
    assert np.abs(projected - (uv[inside] - 0.5)).max() < 0.01


def test_the_affine_correction_is_omni_cams_not_its_transpose(tmp_path):
    # Issue 25: read as A = [[c, d], [e, 1]], the ray at pixel (500, 100) was 0.435° off.
    text = with_affine(OMNI_CAM_PARAM, AFFINE)
    path = tmp_path / "intrinsics.txt"
    path.write_text(text)
    ray = read_intrinsics(path).unproject(np.array([[500.5, 100.5]]))[0]
    reference = OmniCamReference(text)
    assert np.degrees(np.arccos(min(1.0, ray @ reference.back_project3([500, 100])))) < 1e-6
    c, d, e = AFFINE
    reference.affine_inverse = np.linalg.inv([[c, d], [e, 1.0]])  # the transposed reading
    wrong = reference.back_project3([500, 100])
    assert np.degrees(np.arccos(ray @ wrong)) == pytest.approx(0.435, abs=5e-4)


def test_valid_pixels_are_where_the_calibrations_projection_holds(tmp_path):
    path = tmp_path / "intrinsics.txt"
    path.write_text(with_affine(OMNI_CAM_PARAM, AFFINE))
    calibration = read_calibration(path)
    valid = valid_pixels(calibration)
    assert valid.shape == (480, 640)
    camera = calibration.camera
    rho = np.hypot(*camera._affine_inverse(*(camera.pixel_grid() - 0.5 - [320, 240]).T))
    rho = rho.reshape(480, 640)
    # omni_cam's test polynomial agrees with its inverse to 0.5 px out to rho ~ 274 px,
    # beyond which its fit (on the 240 px image circle) runs off: a disc, cut by the frame.
    assert valid[rho < 265].all() and not valid[rho > 285].any()
    assert 0.72 < valid.mean() < 0.75  # 73% of the frame
    # The same camera without the inverse polynomial, or a pinhole: every pixel.
    assert valid_pixels(Calibration(camera)).all()
    assert valid_pixels(read_calibration(write(tmp_path / "k.txt", PINHOLE_K))).all()


def write(path, text):
    path.write_text(text)
    return path


def write_scene(folder, poses, intrinsics: str, size=(64, 48), data=None, images_txt=False):
    """A scene in the merged layout under ``folder``, or with its images in ``data``
    (the ``<scene>_info`` / ``<scene>_data`` layout)."""
    import cv2

    data = data or folder
    (data / "data" / "img").mkdir(parents=True)
    (folder / "info").mkdir(parents=True)
    rows = ["# id tx ty tz qx qy qz qw"]
    listing = ["# id timestamp image_name"]
    for k, pose in enumerate(poses, 1):
        world_from_cam = pose.inverse()
        q_xyzw = quat_wxyz_to_xyzw(world_from_cam.quat)
        rows.append(" ".join([str(k), *(repr(float(v)) for v in (*pose.centre, *q_xyzw))]))
        listing.append(f"{k} {k / 30:.6f} img/img{k:04d}_0.png")
        image = np.full((size[1], size[0], 3), k % 255, np.uint8)
        cv2.imwrite(str(data / "data" / "img" / f"img{k:04d}_0.png"), image)
    (folder / "info" / "groundtruth.txt").write_text("\n".join(rows) + "\n")
    (folder / "info" / "intrinsics.txt").write_text(intrinsics)
    if images_txt:
        (folder / "info" / "images.txt").write_text("\n".join(listing) + "\n")


def some_poses(n):
    return [look_at([0.3 * k, 0.1 * k, 1.5], [0.3 * k + 5, 2.0, 1.0 + 0.05 * k]) for k in range(n)]


def test_pinhole_scene_poses_split_and_intrinsics(tmp_path):
    poses = some_poses(10)
    write_scene(tmp_path / "rpg_urban_pinhole", poses, PINHOLE_K, size=(640, 480))
    dataset = MultiFovDataset(block_frames=2)
    assert dataset.scene_names(tmp_path) == ["rpg_urban_pinhole"]
    scene = dataset.load_scene(tmp_path, "rpg_urban_pinhole")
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
    assert scene.environment == "outdoor" and frames[0].mask_path is None
    # A folder under another name is a scene under that name; the short name of the
    # published folder is refused with the dataset's name in the message.
    with pytest.raises(DatasetError, match="the dataset's name is 'rpg_urban_pinhole'"):
        dataset.load_scene(tmp_path, "urban_pinhole")


def test_the_published_info_and_data_folders_are_one_scene(tmp_path, capsys):
    poses = some_poses(8)
    line = f"{with_affine(OMNI_CAM_PARAM, AFFINE)}\n"
    info, data = tmp_path / "rpg_urban_fisheye_info", tmp_path / "rpg_urban_fisheye_data"
    write_scene(info, poses, line, size=(640, 480), data=data, images_txt=True)
    assert (info / "info" / "groundtruth.txt").is_file()  # the third-party paths
    assert (data / "data" / "img" / "img0001_0.png").is_file()
    code, out, _ = call(capsys, "datasets", "--dataset", "multifov", "--root", tmp_path)
    assert code == 0 and "scenes: rpg_urban_fisheye\n" in out and "cambridge" not in out
    scene = get_dataset("multifov").load_scene(tmp_path, "rpg_urban_fisheye")
    assert scene.name == "rpg_urban_fisheye" and scene.root == data
    frames = scene.train_frames + scene.test_frames
    assert len(frames) == 8 and frames[0].image_path == data / "data/img/img0001_0.png"
    assert np.abs(frames[3].cam_from_world.matrix() - poses[3].matrix()).max() < 1e-12
    mask = frames[0].load_mask()
    assert mask.shape == (480, 640) and mask[240, 320] and not mask[0, 0]
    np.testing.assert_array_equal(
        mask, valid_pixels(read_calibration(info / "info/intrinsics.txt"))
    )
    # The data archive unpacked into the info folder is the merged layout's other form.
    (data / "data").rename(info / "data")
    assert get_dataset("multifov").load_scene(tmp_path, "rpg_urban_fisheye").root == info
    # Without its images, the scene names the folder to unpack them into.
    (info / "data").rename(tmp_path / "elsewhere")
    with pytest.raises(DatasetError, match=r"rpg_urban_fisheye_data: the images of .* missing"):
        get_dataset("multifov").load_scene(tmp_path, "rpg_urban_fisheye")
    # Both layouts at once: which one is meant is not guessed.
    write_scene(tmp_path / "rpg_urban_fisheye", poses, line, size=(640, 480))
    assert get_dataset("multifov").scene_names(tmp_path) == ["rpg_urban_fisheye"]
    with pytest.raises(DatasetError, match="is there twice"):
        get_dataset("multifov").load_scene(tmp_path, "rpg_urban_fisheye")
    code, _, err = call(capsys, "datasets", "--dataset", "nope")
    assert_one_error(code, err, "option --dataset", "'nope'")


def test_catadioptric_scene_of_the_room(tmp_path, cache):
    write_scene(tmp_path / "rpg_vfr_cata", some_poses(8), OMNI_CAM_PARAM + "\n", size=(640, 480))
    scene = MultiFovDataset().load_scene(tmp_path, "rpg_vfr_cata")
    frame = scene.train_frames[0]
    assert isinstance(frame.camera, OCamCalibCamera) and scene.environment == "indoor"
    assert frame.mask_path.parent == cache / "multifov-masks"
    assert scene.extra["valid_pixels"] == "mask from the calibration"
    mask = frame.load_mask()
    frame.mask_path.write_bytes(b"damaged")  # a damaged cached mask is written again
    again = MultiFovDataset().load_scene(tmp_path, "rpg_vfr_cata").train_frames[0]
    np.testing.assert_array_equal(again.load_mask(), mask)
    # the rays run past 90°: the mirror shows the room around and behind the camera axis
    corner = frame.camera.unproject(np.array([[0.5, 0.5]]))[0]
    assert np.degrees(np.arccos(corner[2])) > 150


def test_images_txt_lists_the_images(tmp_path):
    folder = tmp_path / "rpg_vfr_pinhole"
    write_scene(folder, some_poses(8), "K = [[100, 0, 32], [0, 100, 24], [0, 0, 1]]")
    (folder / "data" / "img").rename(folder / "data" / "rgb")
    listing = "".join(f"{k} {k / 30} rgb/img{k:04d}_0.png\n" for k in range(1, 8))
    (folder / "info" / "images.txt").write_text(listing)  # frame 8 not listed
    scene = MultiFovDataset().load_scene(tmp_path, "rpg_vfr_pinhole")
    names = sorted(f.name for f in scene.train_frames + scene.test_frames)
    assert names == [f"data/rgb/img{k:04d}_0.png" for k in range(1, 8)]
    images = folder / "info" / "images.txt"
    for content, needle in [
        (listing + "3 0.1 rgb/img0008_0.png\n", r"images.txt:8: image id 3 is listed twice"),
        (listing + "8 0.1 rgb/img0001_0.png\n", r"images.txt:8: image 'rgb/img0001_0.png' is"),
        (listing + "9 0.3 rgb/img0008_0.png\n", r"images.txt:8: image id 9 .* has no pose"),
        (listing + "8 0.3\n", r"images.txt:8: expected 3 columns"),
        (listing + "8 x rgb/img0008_0.png\n", r"images.txt:8: time \(seconds\) 'x'"),
        (listing + "8 0.3 ../img0008_0.png\n", r"images.txt:8: .* leaves data/"),
        (listing + "8 0.3 rgb/none.png\n", r"none.png: image listed in .*images.txt does not"),
    ]:
        images.write_text(content)
        with pytest.raises(DatasetError, match=needle):
            MultiFovDataset().load_scene(tmp_path, "rpg_vfr_pinhole")


def test_groundtruth_is_camera_to_world_with_scalar_last_quaternion(tmp_path):
    # One frame, camera at (1, 2, 3) rotated 90° about world z: qx qy qz qw = 0 0 s s.
    folder = tmp_path / "rpg_vfr_pinhole"
    write_scene(folder, some_poses(2), "K = [[100, 0, 32], [0, 100, 24], [0, 0, 1]]")
    s = np.sqrt(0.5)
    (folder / "info" / "groundtruth.txt").write_text(f"1 1 2 3 0 0 {s} {s}\n2 0 0 0 0 0 0 1\n")
    scene = MultiFovDataset(block_frames=1).load_scene(tmp_path, "rpg_vfr_pinhole")
    pose = {f.name: f.cam_from_world for f in scene.train_frames + scene.test_frames}[
        "data/img/img0001_0.png"
    ]
    assert np.allclose(pose.centre, [1, 2, 3])
    # The camera x axis (first row of cam_from_world R) is world +y after a +90° turn about z.
    assert np.allclose(pose.R[0], [0, 1, 0])
    assert scene.environment == "indoor"


def test_fisheye_scene_uses_the_ocamcalib_model(tmp_path):
    line = "640 480 " + " ".join(repr(c) for c in OCAM) + " 319.5 239.5 1.0 0.0 0.0\n"
    write_scene(tmp_path / "rpg_urban_fisheye", some_poses(8), line, size=(640, 480))
    scene = get_dataset("multifov").load_scene(tmp_path, "rpg_urban_fisheye")
    camera = scene.train_frames[0].camera
    assert isinstance(camera, OCamCalibCamera)
    assert 150 < camera.horizontal_fov_deg < 200
    assert scene.train_frames[0].mask_path is None  # no inverse polynomial: no bound given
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
    camera = OCamCalibCamera(640, 480, *OCAM, 319.5, 239.5, 1.02, 0.01, -0.005)
    path = tmp_path / "cameras.txt"
    path.write_text(camera.to_colmap_line(3) + "\n")
    loaded = read_colmap_cameras(path)[3]
    assert loaded == camera


@pytest.mark.parametrize(
    ("content", "needle"),
    [
        ("K = [[1, 0, 2], [0, 1, 3]]", "3x3"),
        ("640 480 -200 0 0.001", "expected"),
        ("640 480 -200 0 0.001 0 0 320 240 1 0", "found 11 numbers"),
        (OMNI_CAM_PARAM + " 0.5", "found 25 numbers"),
        ("640 480 200 0 0.001 0 0 320 240", "negative"),
        ("640 480 -200 0 0.001 0 0 320 240 0 1 0", "singular"),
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


def test_bad_groundtruth_missing_images_and_sizes(tmp_path):
    folder = tmp_path / "rpg_urban_pinhole"
    write_scene(folder, some_poses(3), "K = [[100, 0, 32], [0, 100, 24], [0, 0, 1]]")
    truth = folder / "info" / "groundtruth.txt"
    good = truth.read_text()
    truth.write_text(good + "4 0 0 0 0 0 0\n")
    with pytest.raises(DatasetError, match="groundtruth.txt:5"):
        MultiFovDataset().load_scene(tmp_path, "rpg_urban_pinhole")
    truth.write_text(good + "1_0 0 0 0 0 0 0 1\n")  # int() and float() read 10
    with pytest.raises(DatasetError, match=r"groundtruth.txt:5: frame id '1_0' is not an integer"):
        MultiFovDataset().load_scene(tmp_path, "rpg_urban_pinhole")
    truth.write_text(good.replace("\n", "\x0c", 1) + "5 0 0 0 0 0 0 x\n")
    # the comment on line 1 runs on past the form feed (sed -n 4p shows the bad line)
    with pytest.raises(DatasetError, match=r"groundtruth.txt:4: pose value 'x' is not a number"):
        MultiFovDataset().load_scene(tmp_path, "rpg_urban_pinhole")
    truth.write_text(good + "2 0 0 0 0 0 0 1\n")
    with pytest.raises(DatasetError, match=r"groundtruth.txt:5: frame id 2 is listed twice .*3\)"):
        MultiFovDataset().load_scene(tmp_path, "rpg_urban_pinhole")
    truth.write_text(good + "9 0 0 0 0 0 0 1\n")
    with pytest.raises(DatasetError, match="img0009_0.png: image listed in .*groundtruth.txt"):
        MultiFovDataset().load_scene(tmp_path, "rpg_urban_pinhole")
    truth.write_text(good)
    import cv2

    cv2.imwrite(str(folder / "data/img/img0002_0.png"), np.zeros((24, 32, 3), np.uint8))
    with pytest.raises(DatasetError, match="img0002_0.png: image is 32x24 but .* is 64x48"):
        MultiFovDataset().load_scene(tmp_path, "rpg_urban_pinhole")
    fisheye = tmp_path / "rpg_urban_fisheye"
    write_scene(fisheye, some_poses(8), OMNI_CAM_PARAM, size=(64, 48))
    with pytest.raises(DatasetError, match=r"intrinsics.txt: the calibration is for 640x480 "):
        MultiFovDataset().load_scene(tmp_path, "rpg_urban_fisheye")
    fisheye.rename(tmp_path / "moved")
    write_scene(fisheye, some_poses(8), OMNI_CAM_PARAM.replace(" 142.7468", " 9"), size=(640, 480))
    with pytest.raises(
        DatasetError, match=r"intrinsics.txt: the inverse polynomial returns the rays of only .*%"
    ):
        MultiFovDataset().load_scene(tmp_path, "rpg_urban_fisheye")
    with pytest.raises(DatasetError, match="unknown scene"):
        MultiFovDataset().load_scene(tmp_path, "nope")
    with pytest.raises(DatasetError, match="scene folder"):
        MultiFovDataset().scene_names(folder)
