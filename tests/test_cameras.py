import numpy as np
import pytest

from locbench.cameras import (
    EquidistantFisheyeCamera,
    PinholeCamera,
    SimpleRadialCamera,
    camera_from_colmap,
    read_colmap_cameras,
)
from locbench.errors import DatasetError

CAMERAS = [
    PinholeCamera.from_fov(640, 480, 90),
    SimpleRadialCamera(640, 480, 500.0, 320.0, 240.0, 0.05),
    EquidistantFisheyeCamera.from_fov(640, 480, 130),
    EquidistantFisheyeCamera.from_fov(640, 480, 180),
]


def points_in_front(rng, count=200):
    p = rng.normal(size=(count, 3))
    p[:, 2] = np.abs(p[:, 2]) + 0.5
    return p


@pytest.mark.parametrize("camera", CAMERAS, ids=lambda c: f"{c.model}-{c.horizontal_fov_deg:.0f}")
def test_project_unproject_round_trip_and_pycolmap_agrees(camera):
    rng = np.random.default_rng(0)
    points = points_in_front(rng)
    uv, valid = camera.project(points)
    assert valid.all()
    rays = camera.unproject(uv)
    np.testing.assert_allclose(
        rays, points / np.linalg.norm(points, axis=1, keepdims=True), atol=1e-9
    )
    np.testing.assert_allclose(camera.to_pycolmap().img_from_cam(points), uv, atol=1e-6)


def test_fisheye_represents_rays_beyond_90_degrees():
    camera = EquidistantFisheyeCamera.from_fov(640, 480, 180)
    ray = np.array([[np.sin(np.radians(100)), 0.0, np.cos(np.radians(100))]])
    uv, valid = camera.project(ray)
    assert valid[0]
    np.testing.assert_allclose(camera.unproject(uv), ray, atol=1e-12)
    # 90° off axis lands on the left/right border of a 180° lens.
    uv90, _ = camera.project(np.array([[1.0, 0.0, 0.0]]))
    np.testing.assert_allclose(uv90[0], [640, 240], atol=1e-9)


def test_fields_of_view():
    assert PinholeCamera.from_fov(640, 480, 90).horizontal_fov_deg == pytest.approx(90)
    assert EquidistantFisheyeCamera.from_fov(640, 480, 130).horizontal_fov_deg == pytest.approx(130)
    with pytest.raises(ValueError):
        EquidistantFisheyeCamera.from_fov(640, 480, 181)
    with pytest.raises(ValueError):
        PinholeCamera.from_fov(640, 480, 0)


def test_fisheye_image_circle_mask():
    camera = EquidistantFisheyeCamera.from_fov(64, 48, 180)
    mask = camera.angle_mask(90)
    assert mask[24, 32] and not mask[0, 0]  # centre inside, corner outside the circle


def test_scaled_camera_projects_to_scaled_pixels():
    rng = np.random.default_rng(1)
    points = points_in_front(rng, 20)
    for camera in CAMERAS:
        half = camera.scaled(0.5)
        assert (half.width, half.height) == (320, 240)
        np.testing.assert_allclose(half.project(points)[0], camera.project(points)[0] * 0.5)


def test_colmap_cameras_file_round_trip(tmp_path):
    path = tmp_path / "cameras.txt"
    lines = [c.to_colmap_line(i + 1) for i, c in enumerate(CAMERAS)]
    path.write_text("# COLMAP cameras\n" + "\n".join(lines) + "\n1000 SIMPLE_PINHOLE 10 10 5 5 5\n")
    cameras = read_colmap_cameras(path)
    for i, camera in enumerate(CAMERAS):
        assert cameras[i + 1] == camera
    assert cameras[1000] == PinholeCamera(10, 10, 5, 5, 5, 5)
    path.write_text("1 PINHOLE 640 480 1 2\n")
    with pytest.raises(DatasetError, match=r"cameras.txt:1"):
        read_colmap_cameras(path)
    with pytest.raises(ValueError, match="unsupported camera model"):
        camera_from_colmap("NOPE", 1, 1, [])
    path.write_text("1 PINHOLE 640 480 1 2 3 4\n", encoding="utf-16")  # not a traceback
    with pytest.raises(DatasetError, match=r"cameras.txt:1: cameras file is not UTF-8 text"):
        read_colmap_cameras(path)
