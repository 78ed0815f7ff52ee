"""Geometric ground truth of the renderer: markers land where the camera model projects them."""

import numpy as np
import pytest

from locbench.cameras import EquidistantFisheyeCamera, PinholeCamera
from locbench.datasets.synthetic.render import (
    Atlas,
    Box,
    Boxes,
    Lighting,
    PlaneTexture,
    Renderer,
    SceneGeometry,
    image_circle_deg,
)
from locbench.datasets.synthetic.textures import solid
from locbench.geometry import look_at

GREY = Lighting(sun_dir=(0.0, 0.0, 1.0), sun_rgb=(0.0, 0.0, 0.0), ambient_rgb=(1.0, 1.0, 1.0))


def grey_world(boxes=()) -> SceneGeometry:
    """A uniform grey ground and sky: a red marker is then the only colour in view."""
    atlas = Atlas.pack([solid((100, 100, 100)), solid((150, 150, 150))])
    return SceneGeometry(
        boxes=Boxes.build(list(boxes)),
        atlas=atlas,
        ground=PlaneTexture(0.0, 0, (-50.0, -50.0), (100.0, 100.0)),
        ceiling=None,
        sky_tex=1,
    )


def marker_centroid(image: np.ndarray) -> np.ndarray:
    """Centroid (u, v) of the red excess, in COLMAP pixel coordinates (centres at +0.5)."""
    weight = np.clip(image[..., 0] - image[..., 1], 0, None).astype(np.float64)
    assert weight.sum() > 0, "marker not visible"
    v, u = np.mgrid[: image.shape[0], : image.shape[1]] + 0.5
    return np.array([(u * weight).sum(), (v * weight).sum()]) / weight.sum()


CAMERAS = {
    "perspective-90": PinholeCamera.from_fov(160, 120, 90),
    "fisheye-130": EquidistantFisheyeCamera.from_fov(160, 120, 130),
    "fisheye-180": EquidistantFisheyeCamera.from_fov(160, 120, 180),
}
# Marker directions in the camera frame (off-axis angles up to near each lens' edge).
DIRECTIONS = {
    "perspective-90": [(0.0, 0.0), (35.0, 10.0), (-20.0, -25.0)],
    "fisheye-130": [(0.0, 0.0), (55.0, -10.0), (-30.0, 40.0)],
    "fisheye-180": [(0.0, 0.0), (80.0, 5.0), (-60.0, -45.0)],
}


@pytest.mark.parametrize("name", list(CAMERAS))
def test_marker_appears_where_the_camera_model_projects_it(name):
    camera = CAMERAS[name]
    pose = look_at([1.0, -2.0, 1.6], [7.0, 1.0, 2.2])  # a generic rotation
    for yaw_deg, pitch_deg in DIRECTIONS[name]:
        yaw, pitch = np.radians(yaw_deg), np.radians(pitch_deg)
        ray_cam = np.array(
            [np.sin(yaw) * np.cos(pitch), -np.sin(pitch), np.cos(yaw) * np.cos(pitch)]
        )
        point_world = pose.inverse().transform(1.5 * ray_cam[None])[0]
        half = 0.03
        marker = Box(tuple(point_world - half), tuple(point_world + half), emissive=(255.0, 0, 0))
        renderer = Renderer(grey_world(), camera, 4, image_circle_deg(camera))
        result = renderer.render(pose, GREY, Boxes.build([marker]))
        found = marker_centroid(result.finish((0, 0, 0)).astype(np.int32))
        expected, valid = camera.project(pose.transform(point_world[None]))
        assert valid[0]
        assert np.linalg.norm(found - expected[0]) < 0.5, (
            name,
            yaw_deg,
            pitch_deg,
            found,
            expected,
        )


def test_wrong_pose_convention_would_be_caught():
    """The marker test is sensitive: the inverse pose puts the marker elsewhere."""
    camera = CAMERAS["perspective-90"]
    pose = look_at([0.0, 0.0, 1.6], [5.0, 1.0, 1.8])
    point_world = pose.inverse().transform(np.array([[0.4, -0.2, 2.0]]))[0]
    expected, _ = camera.project(pose.transform(point_world[None]))
    wrong, _ = camera.project(pose.inverse().transform(point_world[None]))
    assert np.linalg.norm(expected - wrong) > 5


def test_renderer_rays_are_the_camera_unprojection():
    camera = CAMERAS["fisheye-180"]
    renderer = Renderer(grey_world(), camera, 1, image_circle_deg(camera))
    layout = renderer.layout
    rays = np.stack(layout.rays, axis=1)
    # Reorder the tile-major layout back to row-major pixels and compare with unproject.
    pixel_rays = np.stack([layout.resolve_pixels(rays[:, k]) for k in range(3)], axis=-1)
    expected = camera.unproject(camera.pixel_grid()).reshape(camera.height, camera.width, 3)
    assert np.abs(pixel_rays - expected).max() < 1e-6


def test_box_faces_and_occlusion_order():
    """A near box hides a far one; the fisheye corners are outside the image circle."""
    camera = CAMERAS["fisheye-180"]
    near = Box((3.0, -0.5, 0.5), (3.2, 0.5, 1.5), emissive=(0.0, 255.0, 0.0))
    far = Box((6.0, -2.0, 0.0), (6.2, 2.0, 3.0), emissive=(255.0, 0.0, 0.0))
    renderer = Renderer(grey_world([far]), camera, 2, image_circle_deg(camera))
    pose = look_at([0.0, 0.0, 1.0], [1.0, 0.0, 1.0])
    image = renderer.render(pose, GREY, Boxes.build([near])).finish((7, 7, 7))
    centre = image[camera.height // 2, camera.width // 2]
    assert tuple(centre) == (0, 255, 0)
    assert tuple(image[0, 0]) == (7, 7, 7)
    assert (image[..., 0] == 255).any()  # the far box shows around the near one


def test_frames_are_byte_identical_across_renders_and_thread_counts():
    """Every pixel comes from its own samples only: same bytes twice, with 1 or N threads."""
    import numba

    camera = EquidistantFisheyeCamera.from_fov(96, 64, 130)
    boxes = [
        Box((3.0, -0.5, 0.0), (3.5, 0.4, 1.5), (0,) * 6),
        Box((5.0, 0.2, 0.0), (6.0, 2.0, 3.0), (1,) * 6),
        Box((2.5, 0.6, 0.9), (2.6, 0.7, 1.0), emissive=(255.0, 0.0, 0.0), tag=1),
    ]
    renderer = Renderer(grey_world(boxes), camera, 2, image_circle_deg(camera))
    pose = look_at([0.0, 0.0, 1.0], [4.0, 0.5, 1.2])
    first = renderer.render(pose, GREY)
    again = renderer.render(pose, GREY)
    threads = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        single = renderer.render(pose, GREY)
    finally:
        numba.set_num_threads(threads)
    assert first.image.tobytes() == again.image.tobytes() == single.image.tobytes()
    assert first.tag_fraction == single.tag_fraction
    assert 0 < first.tag_fraction[1] < 0.05
