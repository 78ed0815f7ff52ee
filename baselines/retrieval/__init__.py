"""Image-retrieval baseline: the pose of the most similar training image.

Sattler et al. (CVPR 2019, "Understanding the limitations of CNN-based absolute
camera pose regression") show that pose regressors behave much like this
baseline, so every table should carry it. Similarity is the cosine of
DenseVLAD descriptors (:mod:`baselines.retrieval.densevlad`), which need no
learned weights: the only thing fitted is a k-means vocabulary (and optionally a
PCA-whitening) on the training images of the scene.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from baselines.retrieval.densevlad import DESCRIPTOR_DEFAULTS, SIFT_DIM, DenseVlad, matmul_bt
from locbench.datasets.base import Frame, Sequence
from locbench.errors import DatasetError, JobFailed, LocbenchError
from locbench.geometry import Pose, project_to_rotation
from locbench.localizer import Localizer, Prediction, RunContext, canonical_frames
from locbench.store import check_model_shapes, read_model, write_model

__all__ = ["RetrievalLocalizer", "weighted_mean_pose"]

log = logging.getLogger(__name__)

MODEL_STEM = "retrieval"  # retrieval.npz + retrieval.json
MODEL_FORMAT = 1


def weighted_mean_pose(poses: list[Pose], weights: np.ndarray) -> Pose:
    """Weighted mean camera centre and weighted chordal mean rotation.

    Args:
        poses: ``cam_from_world`` poses.
        weights: (len(poses),) non-negative; need not sum to 1.
    """
    w = np.asarray(weights, dtype=np.float64)
    w = w / w.sum() if w.sum() > 0 else np.full(len(poses), 1.0 / len(poses))
    rotation = project_to_rotation(np.einsum("n,nij->ij", w, np.stack([p.R for p in poses])))
    centre = np.einsum("n,ni->i", w, np.stack([p.centre for p in poses]))
    return Pose(rotation, -rotation @ centre)


class RetrievalLocalizer(Localizer):
    """Nearest training image by DenseVLAD cosine similarity; returns that image's pose.

    Per-frame info: ``matched_frame`` (the training frame's name), ``similarity``
    (cosine, in [-1, 1]), ``descriptors`` (local descriptors of the query) and
    ``time_s``. With ``interpolate_top_k`` > 1 the pose is the similarity-weighted
    mean of the k most similar training poses (Sattler et al.'s "DenseVLAD + Inter."
    in spirit); the default 1 is the plain nearest-neighbour baseline.
    """

    description = "Pose of the nearest training image by DenseVLAD (dense RootSIFT + VLAD)"
    default_conf = {
        **DESCRIPTOR_DEFAULTS,
        "interpolate_top_k": 1,  # 1: nearest neighbour's pose; k > 1: weighted mean of k
    }
    # Options that only change how a query is answered: a cached model stays valid.
    query_options = ("interpolate_top_k",)

    def __init__(self, conf: Mapping[str, Any] | None = None, context: RunContext | None = None):
        super().__init__(conf, context)
        self.descriptor = DenseVlad(self.conf)
        self.database: np.ndarray | None = None  # (N, d) float32, unit rows
        self.names: list[str] = []
        self.cam_from_world: list[Pose] = []
        self.fit_info: dict[str, Any] = {}

    @classmethod
    def validate_conf(cls, conf: Mapping[str, Any]) -> None:
        positive = (
            "image_size",
            "grid_step",
            "vocabulary_size",
            "vocabulary_images",
            "vocabulary_descriptors",
            "interpolate_top_k",
        )
        for key in positive:
            if conf[key] < 1:
                raise cls.conf_error(key, f"must be at least 1, got {conf[key]}")
        for key in ("kmeans_iterations", "pca_dim", "min_gradient"):
            if conf[key] < 0:
                raise cls.conf_error(key, f"must not be negative, got {conf[key]}")
        if not conf["bin_sizes"] or any(
            not isinstance(b, int | float) or isinstance(b, bool) or b <= 0
            for b in conf["bin_sizes"]
        ):
            raise cls.conf_error(
                "bin_sizes",
                f"a non-empty list of positive pixel widths, got {list(conf['bin_sizes'])}",
            )

    @staticmethod
    def _pixels(frame: Frame) -> tuple[np.ndarray, np.ndarray | None]:
        """The frame's RGB image (H, W, 3) and valid-pixel mask (H, W) or None."""
        rgb, mask = frame.load_image(), frame.load_mask()
        if mask is not None and mask.shape != rgb.shape[:2]:
            raise DatasetError(
                f"{frame.mask_path}: mask is {mask.shape[1]}x{mask.shape[0]} but image "
                f"{frame.image_path} is {rgb.shape[1]}x{rgb.shape[0]}"
            )
        return rgb, mask

    def _local(self, frame: Frame) -> np.ndarray:
        return self.descriptor.local_descriptors(*self._pixels(frame))

    def fit(self, train: tuple[Sequence, ...], workdir: Path) -> None:
        # The canonical order fixes the seeded vocabulary sample, the database's rows and
        # so which of equally similar training images a query retrieves.
        frames = canonical_frames(train)
        if not frames:
            raise JobFailed("retrieval: the scene has no training frames")
        rng = np.random.default_rng(self.context.seed)
        start = time.perf_counter()

        # Vocabulary: descriptors from a seeded subset of training images. The subset
        # keeps memory bounded (dense SIFT is ~10^4 descriptors per image); its images
        # are described again below, which costs a few seconds at most.
        count = min(len(frames), self.conf["vocabulary_images"])
        chosen = np.sort(rng.choice(len(frames), size=count, replace=False))
        per_image = math.ceil(self.conf["vocabulary_descriptors"] / count)
        samples = []
        for index in chosen:
            local = self._local(frames[index])
            if len(local) > per_image:
                local = local[np.sort(rng.choice(len(local), size=per_image, replace=False))]
            samples.append(local)
        samples = np.concatenate(samples) if samples else np.zeros((0, SIFT_DIM), np.float32)
        if len(samples) < self.conf["vocabulary_size"]:
            raise JobFailed(
                f"retrieval: only {len(samples)} descriptors in {count} training images for a "
                f"vocabulary of {self.conf['vocabulary_size']} words (lower vocabulary_size, "
                "grid_step or min_gradient)"
            )
        self.descriptor.fit_vocabulary(samples, rng)
        vocabulary_s = time.perf_counter() - start

        # One float32 row per image, filled as the images are described: the database
        # is this array normalized in place, the only copy of the VLAD vectors.
        vectors = np.empty((len(frames), len(self.descriptor.vocabulary) * SIFT_DIM), np.float32)
        names, poses, empty = [], [], []
        describe_start = time.perf_counter()
        for frame in frames:
            local = self._local(frame)
            if len(local) == 0:  # nothing to compare with: it could never be retrieved fairly
                empty.append(frame.name)
                continue
            vectors[len(names)] = self.descriptor.aggregate(local)
            names.append(frame.name)
            poses.append(frame.cam_from_world)
        if not names:
            raise JobFailed("retrieval: no training image has a valid descriptor")
        describe_s = time.perf_counter() - describe_start
        vectors = vectors[: len(names)]
        if self.conf["pca_dim"] > 0 and len(vectors) < 2:
            raise JobFailed("retrieval: PCA-whitening needs at least 2 training images")
        self.descriptor.fit_whitening(vectors)
        self.database = self.descriptor.project(vectors, in_place=True)
        self.names, self.cam_from_world = names, poses
        self.fit_info = {
            "database_images": len(names),
            "train_images_without_descriptors": len(empty),
            "vocabulary_samples": int(len(samples)),
            "descriptor_dim": int(self.database.shape[1]),
            "fit_s": time.perf_counter() - start,
            "fit_vocabulary_s": vocabulary_s,
            "fit_describe_ms_per_image": 1000 * describe_s / len(frames),
        }
        log.info(
            "retrieval: %d training images described in %.1f s (%.0f ms each), vocabulary %.1f s",
            len(frames),
            describe_s,
            self.fit_info["fit_describe_ms_per_image"],
            vocabulary_s,
        )

    def localize(self, sequence: Sequence) -> list[Prediction]:
        if self.database is None:
            raise RuntimeError("retrieval: localize() before fit() or load()")
        k = min(self.conf["interpolate_top_k"], len(self.names))
        predictions = []
        for frame in sequence:
            start = time.perf_counter()
            vector, count = self.descriptor.describe(*self._pixels(frame))
            if count == 0:
                predictions.append(
                    Prediction.failure(
                        reason="no valid local descriptors",
                        descriptors=0,
                        time_s=time.perf_counter() - start,
                    )
                )
                continue
            similarity = matmul_bt(self.database, vector[None, :])[:, 0]
            # Stable sort: equal similarities resolve to the earlier training frame in the
            # canonical order (by name), whatever order the scene listed them in.
            best = np.argsort(-similarity, kind="stable")[:k]
            if k == 1:
                cam_from_world = self.cam_from_world[best[0]]
            else:
                weights = np.maximum(similarity[best], 0.0)
                cam_from_world = weighted_mean_pose([self.cam_from_world[i] for i in best], weights)
            info = {
                "matched_frame": self.names[best[0]],
                "similarity": float(similarity[best[0]]),
                "descriptors": count,
                "time_s": time.perf_counter() - start,
            }
            predictions.append(Prediction(cam_from_world, info))
        return predictions

    def save(self, directory: Path) -> None:
        if self.database is None:
            raise RuntimeError("retrieval: save() before fit()")
        directory = Path(directory)
        arrays = {
            **self.descriptor.state(),
            "database": self.database,
            "cam_from_world_R": np.stack([p.R for p in self.cam_from_world]),
            "cam_from_world_t": np.stack([p.t for p in self.cam_from_world]),
        }
        write_model(
            directory,
            MODEL_STEM,
            arrays,
            {
                "format": MODEL_FORMAT,
                "fit_conf": self.fit_fingerprint(),
                "seed": self.context.seed,
                "names": self.names,
                "fit_info": self.fit_info,
            },
        )

    def load(self, directory: Path) -> None:
        directory = Path(directory)
        meta, arrays = read_model(
            directory,
            MODEL_STEM,
            "retrieval model",
            shapes={"vocabulary": (None, SIFT_DIM)},
            expect={"format": MODEL_FORMAT, "fit_conf": self.fit_fingerprint()},
        )
        names = meta.get("names")
        if not isinstance(names, list) or not names:
            raise LocbenchError(f"{directory}: retrieval model lists no training image names")
        # Shapes as a fresh fit makes them: n images, VLAD (or whitened) vectors.
        n, vlad_dim = len(names), len(arrays["vocabulary"]) * SIFT_DIM
        shapes = {"cam_from_world_R": (n, 3, 3), "cam_from_world_t": (n, 3)}
        if "pca_projection" in arrays:
            shapes |= {"pca_mean": (vlad_dim,), "pca_projection": (vlad_dim, None)}
            shapes["database"] = (n, arrays["pca_projection"].shape[-1])
        else:
            shapes["database"] = (n, vlad_dim)
        check_model_shapes(directory / f"{MODEL_STEM}.npz", "retrieval model", arrays, shapes)
        rotations, translations = arrays["cam_from_world_R"], arrays["cam_from_world_t"]
        for i, rotation in enumerate(rotations):
            if np.max(np.abs(rotation.T @ rotation - np.eye(3))) > 1e-6:
                raise LocbenchError(
                    f"{directory}: retrieval model pose {i} ({names[i]}) is not a rotation"
                )
        self.descriptor.set_state(arrays)
        self.database = arrays["database"].astype(np.float32)
        self.names = names
        self.cam_from_world = [Pose(r, t) for r, t in zip(rotations, translations, strict=True)]
        self.fit_info = dict(meta.get("fit_info", {}))

    def runtime_info(self) -> dict[str, Any]:
        return dict(self.fit_info)
