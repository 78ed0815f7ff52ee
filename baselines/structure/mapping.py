"""The reference model: image pairs, matching, verification, and pycolmap SfM.

Three ways to obtain 3D points from the training images (``mapping``): ``triangulate``
(default, the training poses held: :func:`_triangulate_known_poses`), ``incremental``
(SfM, then a Sim3 into the training poses' frame) and ``given`` (the scene's own COLMAP
model: :func:`given_model`). Features and verified matches live in the fit's COLMAP
database on disk (:mod:`baselines.structure.database`). The method, pairs and
verification: docs/methods/baselines.md, "sfm-sift".
"""

from __future__ import annotations

import contextlib
import ctypes
import functools
import logging
import time
from array import array
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from baselines.structure.database import FeatureStore
from baselines.structure.features import ImageFeatures, normalized_descriptors
from locbench.cameras import Camera
from locbench.errors import JobFailed
from locbench.geometry import Pose

log = logging.getLogger(__name__)

MAPPING_DEFAULTS: Mapping[str, Any] = {
    # "triangulate" from known poses | "incremental" SfM + Sim3 | "given": the 3D points of
    # the scene's own COLMAP model (--dataset colmap), which saw the test images too
    "mapping": "triangulate",
    "sequential_pairs": 5,  # following frames of the same sequence paired with each image
    "spatial_pairs": 10,  # nearest training cameras paired with each image
    "spatial_max_angle_deg": 90.0,  # ... among those whose optical axes differ by less
    "match_max_ratio": 0.8,  # COLMAP's SIFT matching defaults
    "match_max_distance": 0.7,  # angle between RootSIFT unit vectors, radians
    "match_cross_check": True,
    # "known_poses" (triangulate only): a match is verified when its rays meet the
    # epipolar geometry of the known training poses | "two_view": pycolmap's two-view
    # geometry RANSAC (incremental mapping always uses it: it knows no poses).
    "verification": "known_poses",
    "verify_max_error_px": 4.0,  # epipolar / two-view RANSAC threshold
    "min_pair_inliers": 15,  # verified matches for a pair to count
    "ignore_two_view_tracks": False,  # with known poses, two-view points are trustworthy
    "min_points": 50,  # fewer triangulated points: the scene does not reconstruct
    # triangulate: pycolmap's rounds of bundle adjustment (points only: the poses are
    # known), filtering and retriangulation after the first triangulation. pycolmap's
    # default is 5; one round halves the reconstruction time and the queries' errors
    # did not change on the four benchmark scenes (docs/benchmarks.md).
    "triangulation_refinements": 1,
    "sim3_max_error_m": 0.5,  # incremental: camera-centre inlier threshold of the Sim3
}


@dataclass
class SparseModel:
    """3D points of the reference model with their observations in the training images.

    Attributes:
        points_world: (P, 3) float64, metres, in the frame of the training poses.
        obs_point: (O,) int32 index into ``points_world`` of each observation.
        obs_image: (O,) int32 index of the training image (order of ``fit``'s frames).
        obs_keypoint: (O,) int32 index of the keypoint in that image's features.
        info: facts for ``runtime_info`` (pairs, verified pairs, alignment residual...).
    """

    points_world: np.ndarray
    obs_point: np.ndarray
    obs_image: np.ndarray
    obs_keypoint: np.ndarray
    info: dict[str, Any] = field(default_factory=dict)


PAIR_BLOCK_ELEMENTS = 1 << 20  # camera distances per block of select_pairs (~25 MB)
# Images whose unit descriptors (and rays) matching keeps: pairs join sequential and
# spatial neighbours, so an image's pairs come close together in the sorted pair list.
MATCH_CACHE_IMAGES = 64


def select_pairs(
    sequence_ids: np.ndarray,
    cam_from_world: list[Pose],
    sequential: int,
    spatial: int,
    max_angle_deg: float,
) -> np.ndarray:
    """Image pairs to match: sequential neighbours plus spatial neighbours.

    Args:
        sequence_ids: (N,) int, the sequence of each image; images of a sequence are
            consecutive and in capture order.
        cam_from_world: N known poses (their centres and optical axes choose spatial pairs).
        sequential: pair image i with the next ``sequential`` images of its sequence.
        spatial: pair each image with its ``spatial`` nearest cameras (centre distance)
            whose optical axes differ by less than ``max_angle_deg``.

    Returns:
        (M, 2) int64 pairs (i < j), unique, sorted.
    """
    n = len(cam_from_world)
    pairs: set[tuple[int, int]] = set()
    for i in range(n):
        for j in range(i + 1, min(n, i + sequential + 1)):
            if sequence_ids[j] == sequence_ids[i]:
                pairs.add((i, j))
    if spatial > 0 and n > 1:
        centres = np.stack([p.centre for p in cam_from_world])
        axes = np.stack([p.R[2] for p in cam_from_world])  # optical axis in world coordinates
        k = min(spatial, n - 1)
        # Row blocks: the (N, N) distances of a large map at once would cost O(N^2) memory.
        block = max(1, PAIR_BLOCK_ELEMENTS // n)
        for lo in range(0, n, block):
            rows = np.arange(lo, min(n, lo + block))
            distance = np.linalg.norm(centres[rows, None] - centres[None], axis=-1)
            compatible = axes[rows] @ axes.T >= np.cos(np.radians(max_angle_deg))
            distance = np.where(compatible, distance, np.inf)
            distance[np.arange(len(rows)), rows] = np.inf
            nearest = np.argsort(distance, axis=1, kind="stable")[:, :k]
            for r, i in enumerate(rows.tolist()):
                for j in nearest[r]:
                    if np.isfinite(distance[r, j]):
                        pairs.add((min(i, int(j)), max(i, int(j))))
    if not pairs:
        return np.zeros((0, 2), np.int64)
    return np.array(sorted(pairs), dtype=np.int64)


def match_descriptors(
    descriptors1: np.ndarray,
    descriptors2: np.ndarray,
    max_ratio: float = 0.8,
    max_distance: float = 0.7,
    cross_check: bool = True,
) -> np.ndarray:
    """Nearest-neighbour matches between two images' SIFT descriptors (COLMAP's rule).

    The distance is the angle (radians) between the RootSIFT unit vectors; a match
    needs best < ``max_distance`` and best < ``max_ratio`` * second best, and with
    ``cross_check`` it must be the best both ways.

    Args:
        descriptors1, descriptors2: (N1, 128), (N2, 128) uint8 or float.

    Returns:
        (M, 2) uint32 indices (into 1, into 2).
    """
    return match_unit_descriptors(
        normalized_descriptors(descriptors1),
        normalized_descriptors(descriptors2),
        max_ratio,
        max_distance,
        cross_check,
    )


def match_unit_descriptors(
    unit1: np.ndarray,
    unit2: np.ndarray,
    max_ratio: float = 0.8,
    max_distance: float = 0.7,
    cross_check: bool = True,
) -> np.ndarray:
    """:func:`match_descriptors` on (N1, 128), (N2, 128) float32 unit rows (as
    :func:`normalized_descriptors` gives them: mapping normalizes each image once)."""
    empty = np.zeros((0, 2), np.uint32)
    if len(unit1) < 2 or len(unit2) < 2:
        return empty
    similarity = unit1 @ unit2.T
    rows = np.arange(len(similarity))
    best12 = np.argmax(similarity, axis=1)
    first = similarity[rows, best12]
    # The second best: the row maximum once the best is masked (argpartition is ~3x slower).
    saved = first.copy()
    similarity[rows, best12] = -np.inf
    second = similarity.max(axis=1)
    similarity[rows, best12] = saved
    d1 = np.arccos(np.clip(first, -1.0, 1.0))
    d2 = np.arccos(np.clip(second, -1.0, 1.0))
    keep = (d1 < max_distance) & (d1 < max_ratio * d2)
    if cross_check:
        # Only the kept rows' best columns are searched back: an argmax down every
        # column would copy the whole matrix (numpy reduces the last axis in place).
        candidates = np.flatnonzero(keep)
        keep[candidates] = np.argmax(similarity.T[best12[candidates]], axis=1) == candidates
    idx1 = np.flatnonzero(keep)
    return np.stack([idx1, best12[idx1]], axis=1).astype(np.uint32)


def pycolmap_cameras_of(cameras: list[Camera]) -> tuple[list[int], dict[int, Any]]:
    """A pycolmap camera (id from 1) per distinct Camera; returns per-image ids and cameras."""
    ids: dict[Camera, int] = {}
    per_image = []
    out = {}
    for camera in cameras:
        if camera not in ids:
            ids[camera] = len(ids) + 1
            pc = camera.to_pycolmap()
            pc.camera_id = ids[camera]
            # The intrinsics are known: verification estimates E, not F.
            pc.has_prior_focal_length = True
            out[ids[camera]] = pc
        per_image.append(ids[camera])
    return per_image, out


def epipolar_errors(
    rays1: np.ndarray, rays2: np.ndarray, cam1_from_world: Pose, cam2_from_world: Pose
) -> np.ndarray:
    """(M,) symmetric epipolar error of ray pairs under known poses, radians.

    The larger of two angles: ray 2 to the epipolar plane through the baseline and
    ray 1, and ray 1 to the plane through the baseline and ray 2. Rays (M, 3) are
    unit vectors in their cameras, so any lens model (and rays beyond 90°) works.
    """
    rotation = cam2_from_world.R @ cam1_from_world.R.T  # cam2_from_cam1
    baseline = cam2_from_world.t - rotation @ cam1_from_world.t  # camera 1's centre in 2
    ray1 = rays1 @ rotation.T  # in camera 2
    out = np.zeros(len(rays1))
    for a, b in ((ray1, rays2), (rays2, ray1)):
        normal = np.cross(baseline, a)
        norm = np.linalg.norm(normal, axis=1)
        sin = np.abs(np.einsum("ij,ij->i", normal, b)) / np.maximum(norm, 1e-12)
        out = np.maximum(out, np.where(norm > 1e-12, np.arcsin(np.minimum(sin, 1.0)), np.pi))
    return out


def verify_pairs(
    features: Sequence[ImageFeatures],
    camera_ids: list[int],
    cameras: dict[int, Any],
    pairs: np.ndarray,
    conf: Mapping[str, Any],
    seed: int,
    cam_from_world: list[Pose] | None = None,
    lenses: list[Camera] | None = None,
    cache_images: int | None = None,
) -> Iterator[tuple[int, int, Any]]:
    """Match and verify every pair; yields ``(i, j, pycolmap.TwoViewGeometry)`` for each
    verified pair, in the order of ``pairs``.

    With ``cam_from_world`` and ``lenses`` (N known poses and intrinsics) a match is
    kept when its epipolar error is below ``verify_max_error_px`` (as an angle: over
    the mean focal length), as hloc verifies matches for triangulation from known
    poses; otherwise pycolmap estimates each pair's two-view geometry by RANSAC.
    ``features[i]`` is read when image i is needed; the last ``cache_images`` images'
    unit descriptors and rays are kept (None: ``MATCH_CACHE_IMAGES``; each image is
    normalized once while it is kept).
    """
    import pycolmap

    options = pycolmap.TwoViewGeometryOptions()
    options.min_num_inliers = int(conf["min_pair_inliers"])
    options.ransac.max_error = float(conf["verify_max_error_px"])
    options.ransac.random_seed = int(seed)
    bad = {
        pycolmap.TwoViewGeometryConfiguration.UNDEFINED,
        pycolmap.TwoViewGeometryConfiguration.DEGENERATE,
        pycolmap.TwoViewGeometryConfiguration.WATERMARK,
    }
    known = cam_from_world is not None and lenses is not None

    @functools.lru_cache(maxsize=max(2, cache_images or MATCH_CACHE_IMAGES))
    def image(i: int) -> tuple[np.ndarray, np.ndarray]:
        """Image i's unit descriptors and its rays (known poses) or pixels (two-view)."""
        feats = features[i]
        points = lenses[i].unproject(feats.xy) if known else feats.xy
        return normalized_descriptors(feats.descriptors), points

    for i, j in pairs.tolist():
        (unit_i, points_i), (unit_j, points_j) = image(i), image(j)
        matches = match_unit_descriptors(
            unit_i,
            unit_j,
            conf["match_max_ratio"],
            conf["match_max_distance"],
            conf["match_cross_check"],
        )
        if len(matches) < options.min_num_inliers:
            continue
        if known:
            focal = 0.5 * (_focal(lenses[i]) + _focal(lenses[j]))
            error = epipolar_errors(
                points_i[matches[:, 0]],
                points_j[matches[:, 1]],
                cam_from_world[i],
                cam_from_world[j],
            )
            inliers = matches[error < conf["verify_max_error_px"] / focal]
            if len(inliers) < options.min_num_inliers:
                continue
            geometry = pycolmap.TwoViewGeometry()
            geometry.config = pycolmap.TwoViewGeometryConfiguration.CALIBRATED
            geometry.inlier_matches = np.ascontiguousarray(inliers, dtype=np.uint32)
            yield i, j, geometry
            continue
        geometry = pycolmap.estimate_two_view_geometry(
            cameras[camera_ids[i]], points_i, cameras[camera_ids[j]], points_j, matches, options
        )
        if geometry.config in bad or len(geometry.inlier_matches) < options.min_num_inliers:
            continue
        yield i, j, geometry
    log.debug("matching's image cache: %s", image.cache_info())


def _focal(camera: Camera) -> float:
    """Mean focal length of a lens model, pixels."""
    return float(np.mean([getattr(camera, n) for n in ("fx", "fy", "f") if hasattr(camera, n)]))


def release_freed_heap() -> None:
    """Give the C heap's free pages back to the system (glibc's ``malloc_trim``; a
    no-op elsewhere).

    pycolmap's triangulation frees its working memory (correspondence graph, bundle
    adjustment, the reconstruction) into the heap, which keeps it; the map index's
    large arrays that follow are mapped outside it, so the two would add up in the
    fit's peak memory.
    """
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL("libc.so.6").malloc_trim(0)


def _pipeline_options(conf: Mapping[str, Any], seed: int, threads: int):
    import pycolmap

    options = pycolmap.IncrementalPipelineOptions()
    options.extract_colors = False  # colours are not used, and images need not be re-read
    options.num_threads = threads
    options.random_seed = int(seed)
    options.min_num_matches = int(conf["min_pair_inliers"])
    options.triangulation.ignore_two_view_tracks = bool(conf["ignore_two_view_tracks"])
    if conf["mapping"] == "triangulate":
        options.ba_global_max_refinements = int(conf["triangulation_refinements"])
        options.fix_existing_frames = True  # the known poses (as COLMAP's triangulator)
    # The intrinsics are known (dataset calibration): never refine them.
    options.ba_refine_focal_length = False
    options.ba_refine_principal_point = False
    options.ba_refine_extra_params = False
    options.mapper.abs_pose_refine_focal_length = False
    options.mapper.abs_pose_refine_extra_params = False
    return options


def _model_from_reconstruction(reconstruction, image_index: dict[int, int]) -> SparseModel:
    def tracks():
        for point in reconstruction.points3D.values():
            elements = [(e.image_id, e.point2D_idx) for e in point.track.elements]
            elements = [(image_index[i], k) for i, k in elements if i in image_index]
            if len(elements) >= 2:
                yield point.xyz, elements

    return _sparse_model(tracks())


def _sparse_model(tracks: Iterable[tuple[np.ndarray, list[tuple[int, int]]]]) -> SparseModel:
    """The map of points with their tracks: per point its position (3,) in world metres
    and its observations ``(image index, keypoint index)``, in that order."""
    # Flat typed arrays: a Python int per observation would cost ~10x the memory.
    points, obs_point, obs_image, obs_keypoint = array("d"), array("i"), array("i"), array("i")
    for p, (xyz, elements) in enumerate(tracks):
        points.extend(np.asarray(xyz, dtype=np.float64).reshape(3).tolist())
        for image, keypoint in elements:
            obs_point.append(p)
            obs_image.append(image)
            obs_keypoint.append(keypoint)
    return SparseModel(
        np.frombuffer(points, dtype=np.float64).reshape(-1, 3).copy(),
        np.frombuffer(obs_point, dtype=np.int32).copy(),
        np.frombuffer(obs_image, dtype=np.int32).copy(),
        np.frombuffer(obs_keypoint, dtype=np.int32).copy(),
    )


def build_model(
    names: list[str],
    sequence_ids: np.ndarray,
    cam_from_world: list[Pose],
    cameras: list[Camera],
    features: FeatureStore,
    conf: Mapping[str, Any],
    workdir: Path,
    seed: int = 0,
    threads: int = 2,
    image_dir: Path | None = None,
) -> SparseModel:
    """Pairs, matching, verification and pycolmap SfM for N training images.

    Args:
        names: N unique image names (as the database and reconstruction store them).
        sequence_ids: (N,) int sequence of each image, images of a sequence consecutive.
        cam_from_world: N known training poses.
        cameras: N intrinsics (equal cameras share one pycolmap camera).
        features: the N images' SIFT features in their database (image i has id i + 1,
            its camera the id :func:`pycolmap_cameras_of` gives ``cameras``); the verified
            pairs are written there (any earlier ones removed first).
        conf: the keys of :data:`MAPPING_DEFAULTS`.
        workdir: scratch folder for the reconstructions.
        image_dir: the folder ``names`` are relative to (COLMAP reads point colours
            from the images there); None: colours are left out.

    Raises:
        JobFailed: too few verified pairs or 3D points (the images do not reconstruct).
    """
    if conf["mapping"] not in ("triangulate", "incremental"):
        raise ValueError(f"mapping must be 'triangulate' or 'incremental', got {conf['mapping']}")
    workdir = Path(workdir)
    workdir.mkdir(parents=True, exist_ok=True)
    pairs = select_pairs(
        sequence_ids,
        cam_from_world,
        conf["sequential_pairs"],
        conf["spatial_pairs"],
        conf["spatial_max_angle_deg"],
    )
    camera_ids, pycolmap_cameras = pycolmap_cameras_of(cameras)
    info = _verified_pairs(
        features, camera_ids, pycolmap_cameras, pairs, conf, seed, cam_from_world, cameras
    )
    features.close()  # pycolmap reads the database itself
    start = time.perf_counter()
    database = features.path
    image_index = {i + 1: i for i in range(len(names))}
    options = _pipeline_options(conf, seed, threads)
    output = workdir / conf["mapping"]
    output.mkdir(exist_ok=True)
    if conf["mapping"] == "triangulate":
        images = (names, camera_ids, cam_from_world)
        reconstruction = _triangulate_known_poses(
            images, pycolmap_cameras, database, output, options
        )
        info["registered_images"] = len(names)
    else:
        reconstruction = _incremental_mapping(database, image_dir or workdir, output, options)
        info.update(align_to_poses(reconstruction, cam_from_world, conf["sim3_max_error_m"]))
    info["fit_reconstruction_s"] = time.perf_counter() - start
    model = _model_from_reconstruction(reconstruction, image_index)
    del reconstruction
    release_freed_heap()
    info["points3D"] = int(len(model.points_world))
    info["observations"] = int(len(model.obs_point))
    model.info = info
    if len(model.points_world) < conf["min_points"]:
        raise JobFailed(
            f"sfm-sift: only {len(model.points_world)} 3D points triangulated from "
            f"{info['verified_pairs']} verified pairs (need {conf['min_points']}): the training "
            "images do not reconstruct"
        )
    return model


GIVEN_MATCH_PX = 1.0  # a model's 2D point takes the nearest own keypoint this close


def given_model(
    names: list[str], features: Sequence[ImageFeatures], model_dir: Path
) -> SparseModel:
    """The 3D points of a given COLMAP model, observed in the N training images.

    The model's points keep their positions (its frame must be the training poses' frame,
    as a ``--dataset colmap`` scene's model is its ground truth). Each of a training
    image's 2D points takes the nearest of that image's own SIFT keypoints within
    ``GIVEN_MATCH_PX`` pixels (each keypoint at most once, the nearest point wins), so the
    map's descriptors are the localizer's own; observations in other images (the test
    images the model also saw) are left out, and so is a point left without one.

    Args:
        names: N training image names, as the model names them.
        features: N images' SIFT features (read per image: a :class:`FeatureStore`).
        model_dir: the model folder (``.bin`` or ``.txt``).

    Raises:
        JobFailed: the model cannot be read, has no 3D points, holds no training image
            with 2D points, or no point is near a training image's keypoint.
    """
    from scipy.spatial import cKDTree

    from locbench.datasets.colmap import read_reconstruction
    from locbench.errors import DatasetError

    try:
        reconstruction = read_reconstruction(model_dir)
    except DatasetError as exc:
        raise JobFailed(f"sfm-sift: {exc}") from None
    if reconstruction.num_points3D() == 0:
        raise JobFailed(f"sfm-sift: the given COLMAP model {model_dir} has no 3D points")
    index = {name: i for i, name in enumerate(names)}
    # image id -> (training image index, own keypoint of each 2D point or -1)
    keypoint_of: dict[int, tuple[int, np.ndarray]] = {}
    for image in reconstruction.images.values():
        i = index.get(image.name)
        if i is None or not image.has_pose or image.num_points2D() == 0:
            continue
        xy = np.array([p.xy for p in image.points2D], dtype=np.float64).reshape(-1, 2)
        own = features[i].xy
        assigned = np.full(len(xy), -1, np.int64)
        if len(own):
            distance, nearest = cKDTree(own).query(xy, distance_upper_bound=GIVEN_MATCH_PX)
            for k in np.argsort(distance, kind="stable"):  # nearest first: it keeps the keypoint
                if np.isfinite(distance[k]) and nearest[k] not in assigned:
                    assigned[k] = nearest[k]
        keypoint_of[image.image_id] = (i, assigned)
    if not keypoint_of:
        raise JobFailed(
            f"sfm-sift: the given COLMAP model {model_dir} has no training image with 2D points"
        )
    tracks = []
    total = dropped = 0
    for point in reconstruction.points3D.values():
        total += 1
        elements = []
        for element in point.track.elements:
            if element.image_id in keypoint_of:
                i, assigned = keypoint_of[element.image_id]
                if assigned[element.point2D_idx] >= 0:
                    elements.append((i, int(assigned[element.point2D_idx])))
                    continue
            dropped += 1
        if elements:
            tracks.append((point.xyz, elements))
    model = _sparse_model(tracks)
    model.info = {
        "given_model": str(model_dir),
        "given_points3D": total,
        "given_observations_left_out": dropped,  # other images' or without a keypoint near
        "registered_images": len(keypoint_of),
        "points3D": int(len(model.points_world)),
        "observations": int(len(model.obs_point)),
    }
    if not len(model.points_world):
        raise JobFailed(
            f"sfm-sift: no point of the given COLMAP model {model_dir} is near a SIFT keypoint "
            f"of a training image (within {GIVEN_MATCH_PX} px)"
        )
    return model


def _verified_pairs(
    features: FeatureStore,
    camera_ids: list[int],
    pycolmap_cameras: dict[int, Any],
    pairs: np.ndarray,
    conf: Mapping[str, Any],
    seed: int,
    cam_from_world: list[Pose],
    cameras: list[Camera],
) -> dict[str, Any]:
    """Match and verify the image ``pairs`` (with the known poses when ``conf`` triangulates
    with ``verification = known_poses``), each verified pair written to the database as
    it is found (the database's earlier pairs removed first).

    Returns the first fit facts (matching time, pair counts, mean verified matches).

    Raises:
        JobFailed: no pair verified.
    """
    start = time.perf_counter()
    known = conf["mapping"] == "triangulate" and conf["verification"] == "known_poses"
    features.clear_pairs()
    counts = []
    for i, j, geometry in verify_pairs(
        features,
        camera_ids,
        pycolmap_cameras,
        pairs,
        conf,
        seed,
        cam_from_world if known else None,
        cameras if known else None,
    ):
        features.write_pair(i, j, geometry)
        counts.append(len(geometry.inlier_matches))
    info: dict[str, Any] = {
        "fit_matching_s": time.perf_counter() - start,
        "pairs": int(len(pairs)),
        "verified_pairs": len(counts),
        "mean_verified_matches": float(np.mean(counts) if counts else 0.0),
    }
    if not counts:
        raise JobFailed(
            f"sfm-sift: none of {len(pairs)} training image pairs has {conf['min_pair_inliers']} "
            f"verified SIFT matches ({int(features.counts.sum())} features in "
            f"{len(features)} images): the training images do not reconstruct"
        )
    return info


def known_pose_reconstruction(
    images: tuple[list[str], list[int], list[Pose]], pycolmap_cameras: dict[int, Any]
) -> Any:
    """A pycolmap reconstruction of the N images at their known poses, without 2D or 3D
    points (``images``: names, pycolmap camera ids, cam_from_world): COLMAP's
    triangulator takes each image's keypoints from the database."""
    import pycolmap

    names, camera_ids, cam_from_world = images
    reconstruction = pycolmap.Reconstruction()
    for camera in pycolmap_cameras.values():
        reconstruction.add_camera_with_trivial_rig(camera)
    for index, name in enumerate(names):
        image = pycolmap.Image(name=name, camera_id=camera_ids[index], image_id=index + 1)
        reconstruction.add_image_with_trivial_frame(image, cam_from_world[index].to_pycolmap())
    return reconstruction


# Bundle adjustment of a triangulation from known poses moves only the points, so each
# point's problem is its own: above this many observations (~550 bytes each in Ceres)
# the points are adjusted in chunks of about this many, which bounds its memory. The
# reports' scenes (~215,000 on 300 images) stay one problem, as COLMAP solves it.
BA_CHUNK_OBSERVATIONS = 250_000


def _triangulate_known_poses(
    images: tuple[list[str], list[int], list[Pose]],
    pycolmap_cameras: dict[int, Any],
    database: Path,
    output: Path,
    options: Any,
) -> Any:
    """pycolmap's point triangulation with every image at its known pose.

    COLMAP's point triangulator (``pycolmap.triangulate_points``) step by step: the
    database cache, each image triangulated, then ``ba_global_max_refinements`` rounds
    of bundle adjustment, track completion and merging, and filtering; the one change
    is that a bundle adjustment of more than :data:`BA_CHUNK_OBSERVATIONS` observations
    runs on chunks of points (:func:`_adjust_points_in_chunks`).

    Args:
        images: the N images' names, pycolmap camera ids and cam_from_world.
        pycolmap_cameras: camera id -> pycolmap camera.
        database, output: the matches database, the reconstruction's folder.
        options: pycolmap pipeline options.
    Returns:
        the pycolmap reconstruction (also written to ``output``; without colours, which
        nothing reads).
    """
    import pycolmap

    reconstruction = known_pose_reconstruction(images, pycolmap_cameras)
    cache_options = pycolmap.DatabaseCacheOptions()
    cache_options.min_num_matches = int(options.min_num_matches)
    cache_options.ignore_watermarks = bool(options.ignore_watermarks)
    cache_options.load_all_images = True
    with pycolmap.Database.open(database) as db:
        cache = pycolmap.DatabaseCache.create(db, cache_options)
    mapper_options, triangulation = options.get_mapper(), options.get_triangulation()
    ba_options = options.get_global_bundle_adjustment()
    mapper = pycolmap.IncrementalMapper(cache)
    mapper.begin_reconstruction(reconstruction)
    for image_id in reconstruction.reg_image_ids():
        mapper.triangulate_image(triangulation, image_id)
    mapper.complete_and_merge_tracks(triangulation)
    mapper.retriangulate(triangulation)
    for _ in range(options.ba_global_max_refinements):  # IterativeGlobalRefinement
        observations = reconstruction.compute_num_observations()
        if observations <= BA_CHUNK_OBSERVATIONS:
            mapper.adjust_global_bundle(mapper_options, ba_options)
        else:
            mapper.observation_manager.filter_observations_with_negative_depth()
            _adjust_points_in_chunks(reconstruction, ba_options)
        changed = mapper.complete_and_merge_tracks(triangulation)
        changed += mapper.filter_points(mapper_options)
        if observations == 0 or changed / observations < options.ba_global_max_refinement_change:
            break
    mapper.clear_modified_points3D()
    mapper.end_reconstruction(False)
    reconstruction.update_point_3d_errors()
    reconstruction.write(output)
    return reconstruction


def _adjust_points_in_chunks(reconstruction: Any, ba_options: Any) -> None:
    """Bundle-adjust the points of ``reconstruction`` with every pose and camera held
    constant, in chunks of about :data:`BA_CHUNK_OBSERVATIONS` observations (in point
    id order): each point's residuals are those the whole problem gives it."""
    import pycolmap

    def adjust(point_ids: list[int]) -> None:
        config = pycolmap.BundleAdjustmentConfig()
        for point_id in point_ids:
            config.add_variable_point(point_id)
        for frame_id in reconstruction.reg_frame_ids():
            config.set_constant_rig_from_world_pose(frame_id)
        for camera_id in reconstruction.cameras:
            config.set_constant_cam_intrinsics(camera_id)
        pycolmap.create_default_bundle_adjuster(ba_options, config, reconstruction).solve()

    chunk, observations = [], 0
    for point_id in sorted(reconstruction.point3D_ids()):
        chunk.append(point_id)
        observations += reconstruction.points3D[point_id].track.length()
        if observations >= BA_CHUNK_OBSERVATIONS:
            adjust(chunk)
            chunk, observations = [], 0
    if chunk:
        adjust(chunk)


def _incremental_mapping(database: Path, image_dir: Path, output: Path, options: Any) -> Any:
    """pycolmap's incremental SfM; returns the model with the most registered images
    (in SfM's own frame, see :func:`align_to_poses`).

    Raises:
        JobFailed: SfM registered no image pair.
    """
    import pycolmap

    models = pycolmap.incremental_mapping(database, image_dir, output, options=options)
    if not models:
        raise JobFailed("sfm-sift: incremental SfM registered no image pair")
    return max(models.values(), key=lambda r: r.num_reg_images())


def align_to_poses(reconstruction, cam_from_world: list[Pose], max_error_m: float) -> dict:
    """Move an SfM model into the training poses' frame by a robust Sim3 on camera centres.

    Transforms ``reconstruction`` in place. Returns the alignment facts: registered
    images, Sim3 scale, and the residual camera-centre distances (metres) after it.

    Raises:
        JobFailed: fewer than 3 registered images, or no Sim3 with 3 inliers.
    """
    import pycolmap

    ids = sorted(reconstruction.reg_image_ids())
    if len(ids) < 3:
        raise JobFailed(f"sfm-sift: incremental SfM registered only {len(ids)} images")
    src = np.stack(
        [Pose.from_pycolmap(reconstruction.image(i).cam_from_world()).centre for i in ids]
    )
    tgt = np.stack([cam_from_world[i - 1].centre for i in ids])
    options = pycolmap.RANSACOptions()
    options.max_error = float(max_error_m)
    options.random_seed = 0
    result = pycolmap.estimate_sim3d_robust(src, tgt, options)
    if result is None or int(np.sum(result["inlier_mask"])) < 3:
        raise JobFailed("sfm-sift: no Sim3 aligns the SfM model to the training poses")
    sim3 = result["tgt_from_src"]
    reconstruction.transform(sim3)
    aligned = np.stack(
        [Pose.from_pycolmap(reconstruction.image(i).cam_from_world()).centre for i in ids]
    )
    residual = np.linalg.norm(aligned - tgt, axis=1)
    return {
        "registered_images": len(ids),
        "alignment_scale": float(sim3.scale),
        "alignment_residual_median_m": float(np.median(residual)),
        "alignment_residual_rmse_m": float(np.sqrt(np.mean(residual**2))),
        "alignment_residual_max_m": float(residual.max()),
        "alignment_inliers": int(np.sum(result["inlier_mask"])),
    }
