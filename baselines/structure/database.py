"""The training images' features and verified matches on disk, in a COLMAP database.

Each image's features are written as soon as they are extracted and each verified
pair's matches as they are found, so a fit's memory does not grow with the training
set; pycolmap's triangulation reads the same file. Complete features are kept under a
name carrying :func:`features_key` (written as ``.partial`` first) and reused by a
later fit. Why a COLMAP database and the figures: docs/methods/baselines.md, "Mapping".
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from baselines.structure.features import FEATURE_DEFAULTS, ImageFeatures

PARTIAL_SUFFIX = ".partial"


def features_key(names: Sequence[str], paths: Sequence[Path], conf: Mapping[str, Any]) -> str:
    """A digest (16 hex digits) of the images (names, files: path, size, mtime) and the
    feature options of ``conf`` (the keys of FEATURE_DEFAULTS but ``num_threads``)."""
    files = []
    for name, path in zip(names, paths, strict=True):
        stat = Path(path).stat()
        files.append([name, str(path), stat.st_size, stat.st_mtime_ns])
    options = {k: conf[k] for k in FEATURE_DEFAULTS if k != "num_threads" and k in conf}
    text = json.dumps([files, options], sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def write_cameras(db, cameras: Mapping[int, Any]) -> None:
    """Each pycolmap camera (by id) and a trivial rig of the same id."""
    import pycolmap

    for camera_id, camera in cameras.items():
        db.write_camera(camera, use_camera_id=True)
        rig = pycolmap.Rig()
        rig.rig_id = camera_id
        rig.add_ref_sensor(pycolmap.sensor_t(pycolmap.SensorType.CAMERA, camera_id))
        db.write_rig(rig, use_rig_id=True)


def write_image(db, image_id: int, name: str, camera_id: int, features: ImageFeatures) -> None:
    """One image (id from 1), its trivial frame, keypoints and descriptors."""
    import pycolmap

    image = pycolmap.Image(name=name, camera_id=camera_id, image_id=image_id)
    db.write_image(image, use_image_id=True)
    frame = pycolmap.Frame()
    frame.frame_id = image_id
    frame.rig_id = camera_id
    frame.add_data_id(image.data_id)
    db.write_frame(frame, use_frame_id=True)
    db.write_keypoints(image_id, features.keypoints)
    db.write_descriptors(
        image_id,
        pycolmap.FeatureDescriptors(pycolmap.FeatureExtractorType.SIFT, features.descriptors),
    )


class FeatureStore(Sequence[ImageFeatures]):
    """The N training images' features in a COLMAP database, read per image.

    ``store[i]`` reads image i's (image id i + 1) keypoints and descriptors from disk;
    nothing is kept in memory but the counts. :meth:`write_pair` adds a verified pair.
    The connection opens on first use and :meth:`close` ends it (pycolmap's own readers
    open the file themselves).
    """

    def __init__(self, path: Path, counts: Sequence[int]):
        self.path = Path(path)
        self.counts = np.asarray(counts, dtype=np.int64)
        self._db = None

    @classmethod
    def build(
        cls,
        path: Path,
        names: Sequence[str],
        camera_ids: Sequence[int],
        cameras: Mapping[int, Any],
        extract: Callable[[int], ImageFeatures],
    ) -> FeatureStore:
        """The store at ``path``: reused when complete (its image names are ``names``),
        else written image by image from ``extract(i)`` under a partial name, renamed
        when complete."""
        path = Path(path)
        if path.exists():
            store = cls.open_complete(path, names)
            if store is not None:
                return store
            path.unlink()
        import pycolmap

        partial = path.with_name(path.name + PARTIAL_SUFFIX)
        partial.unlink(missing_ok=True)  # an interrupted extraction's
        counts = []
        with pycolmap.Database.open(partial) as db:
            write_cameras(db, cameras)
            for i, name in enumerate(names):
                features = extract(i)
                write_image(db, i + 1, name, camera_ids[i], features)
                counts.append(len(features))
        os.replace(partial, path)
        return cls(path, counts)

    @classmethod
    def open_complete(cls, path: Path, names: Sequence[str]) -> FeatureStore | None:
        """The store at ``path`` when it holds exactly ``names`` (ids 1..N, in order)
        with their keypoints and descriptors; None otherwise."""
        import pycolmap

        try:
            with pycolmap.Database.open(path) as db:
                if db.num_images() != len(names):
                    return None
                counts = []
                for i, name in enumerate(names):
                    if not db.exists_image(i + 1) or db.read_image(i + 1).name != name:
                        return None
                    count = db.num_keypoints_for_image(i + 1)
                    if db.num_descriptors_for_image(i + 1) != count:
                        return None
                    counts.append(count)
        except Exception:  # an unreadable file is rebuilt, never trusted
            return None
        return cls(path, counts)

    @property
    def database(self):
        """The open pycolmap.Database."""
        if self._db is None:
            import pycolmap

            self._db = pycolmap.Database.open(self.path)
        return self._db

    def close(self) -> None:
        if self._db is not None:
            self._db.close()
            self._db = None

    def __len__(self) -> int:
        return len(self.counts)

    def __getitem__(self, i):  # type: ignore[override]
        if isinstance(i, slice):
            return [self[k] for k in range(*i.indices(len(self)))]
        if not -len(self) <= i < len(self):
            raise IndexError(i)
        image_id = int(i) % len(self) + 1
        if self.counts[image_id - 1] == 0:
            return ImageFeatures.empty()
        keypoints = self.database.read_keypoints(image_id)
        descriptors = self.database.read_descriptors(image_id).data
        return ImageFeatures(np.ascontiguousarray(keypoints[:, :4]), descriptors)

    def __iter__(self) -> Iterator[ImageFeatures]:
        return (self[i] for i in range(len(self)))

    def clear_pairs(self) -> None:
        """Remove every match and two-view geometry (matching starts again)."""
        self.database.clear_matches()
        self.database.clear_two_view_geometries()

    def write_pair(self, i: int, j: int, geometry) -> None:
        """Images i, j's (from 0) verified matches and their two-view geometry."""
        self.database.write_matches(i + 1, j + 1, geometry.inlier_matches)
        self.database.write_two_view_geometry(i + 1, j + 1, geometry)
