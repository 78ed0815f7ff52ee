"""``sfm-sift``: the structure-based baseline (Sattler et al., ICCV 2011) on pycolmap."""

from __future__ import annotations

import contextlib
import logging
import math
import time
from collections.abc import Mapping
from collections.abc import Sequence as Sequence_
from pathlib import Path
from typing import Any

import numpy as np

from baselines.structure.database import FeatureStore, features_key
from baselines.structure.features import (
    FEATURE_DEFAULTS,
    SIFT_DIM,
    ImageFeatures,
    SiftExtractor,
    normalized_descriptors,
)
from baselines.structure.index import MapIndex
from baselines.structure.mapping import (
    MAPPING_DEFAULTS,
    build_model,
    given_model,
    pycolmap_cameras_of,
)
from baselines.structure.query import (
    PoseEstimate,
    estimate_pose_dlt,
    estimate_pose_p3p,
    passes_gate,
    prioritized_search,
)
from locbench.datasets.base import Frame, Scene, Sequence
from locbench.errors import JobFailed, LocbenchError
from locbench.localizer import (
    Localizer,
    Prediction,
    Resources,
    canonical_frames,
    frame_folder,
)
from locbench.store import read_model, write_model

log = logging.getLogger(__name__)

MODEL_STEM = "sfm_sift"  # sfm_sift.npz + sfm_sift.json
MODEL_FORMAT = 1
FEATURES_STEM = "features"  # the training features' database in the work folder
PAPER_WORDS = {"outdoor": 10_000, "indoor": 1_000}  # Sattler et al.'s vocabulary sizes


@contextlib.contextmanager
def quiet_pycolmap(level: int = 1):
    """Raise COLMAP's log threshold (1 = warnings) for a block, then restore it.

    COLMAP logs every registered image and bundle adjustment at INFO level, hundreds
    of lines per map, which would bury the runner's own log.
    """
    import pycolmap

    previous = pycolmap.logging.minloglevel
    pycolmap.logging.minloglevel = max(previous, level)
    try:
        yield
    finally:
        pycolmap.logging.minloglevel = previous


def vocabulary_size(requested: int, environment: str, descriptors: int, per_word: int) -> int:
    """Words for a map of ``descriptors`` descriptors.

    ``requested`` > 0 wins; 0 takes the paper's size for the environment (10k outdoor,
    1k indoor). Either is capped so that a word holds ``per_word`` descriptors on
    average: a vocabulary much finer than its map splits true matches across words.
    """
    words = requested if requested > 0 else PAPER_WORDS.get(environment, PAPER_WORDS["outdoor"])
    return int(max(1, min(words, descriptors // max(1, per_word))))


def gate_prediction(estimate: PoseEstimate, min_inliers: int, **info: Any) -> Prediction:
    """The Prediction for a RANSAC result: a pose only with >= ``min_inliers`` inliers.

    Never a fallback pose: a query below the gate is a failure carrying its count.
    """
    info = {"inliers": estimate.inliers, **info}
    if passes_gate(estimate, min_inliers):
        return Prediction(estimate.cam_from_world, info)
    return Prediction.failure(reason=f"{estimate.inliers} inliers < {min_inliers}", **info)


class SfmSiftLocalizer(Localizer):
    """SfM map + vocabulary-prioritized SIFT 2D-3D matching + RANSAC, 12-inlier gate.

    Per-frame info: ``inliers``, ``correspondences``, ``features``, ``time_features_s``
    (image loading + SIFT), ``time_matching_s`` (word assignment + search),
    ``time_ransac_s`` and ``time_s`` (their sum). :meth:`runtime_info` states the map:
    ``vocabulary_words`` is the realized word count (the tree's rounding and empty
    clusters move it from ``vocabulary_words_target``), ``index_descriptors`` the
    descriptors searched (fewer than ``map_descriptors`` with per-word means).
    """

    description = "Structure-based: pycolmap SfM, prioritized SIFT 2D-3D matching, RANSAC"
    default_conf = {
        **FEATURE_DEFAULTS,
        **MAPPING_DEFAULTS,
        "vocabulary_words": 0,  # 0: the paper's 10k outdoor / 1k indoor (capped, see below)
        "min_descriptors_per_word": 50,  # caps the vocabulary of a small map
        "kmeans_iterations": 10,
        # "all": a point keeps every track descriptor | "word_mean": one per visual word
        # its descriptors fall into, their mean (ACG-Localizer's per-word mean)
        "point_descriptors": "all",
        "ratio_test": 0.7,
        # early stop of the prioritized search (the paper's N_t is 100: its preset)
        "max_correspondences": 300,
        "pose_solver": "p3p",  # "p3p": pycolmap LO-RANSAC + refinement | "dlt": 6-point DLT
        "ransac_max_error_px": 4.0,  # reprojection error of an inlier
        "ransac_max_trials": 10000,
        # p3p: the Cauchy loss scale of the final refinement on the inliers (pycolmap's
        # default is 1 px; 0.25 px: see docs/benchmarks.md)
        "refine_loss_scale_px": 0.25,
        "dlt_refine": True,  # non-linear refinement after the DLT RANSAC
        "min_inliers": 12,  # the acceptance gate
    }
    # ``paper``: close to the released code the paper ran (Sattler's ACG-Localizer):
    # the paper's vocabulary sizes uncapped, a per-word mean descriptor per point, its
    # ratio test and N_t = 100 correspondences, RANSAC over the 6-point DLT with ACG's
    # inlier rule (squared reprojection error below 10 px^2) and no refinement, the same
    # 12-inlier gate. Its values are pinned here, not inherited from the defaults above.
    presets = {
        "paper": {
            "vocabulary_words": 0,
            "min_descriptors_per_word": 1,
            "point_descriptors": "word_mean",
            "ratio_test": 0.7,
            "max_correspondences": 100,
            "pose_solver": "dlt",
            "ransac_max_error_px": math.sqrt(10.0),
            "dlt_refine": False,
            "min_inliers": 12,
            # SIFT at up to 1600 px, the suite's value when the preset was written (the
            # default is now smaller: a speed trade the paper did not make).
            "max_image_size": 1600,
        }
    }

    # Options that change only how queries are answered: a cached map stays valid.
    query_options = (
        "ratio_test",
        "max_correspondences",
        "pose_solver",
        "ransac_max_error_px",
        "ransac_max_trials",
        "refine_loss_scale_px",
        "dlt_refine",
        "min_inliers",
    )

    def __init__(self, conf: Mapping[str, Any] | None = None, context=None):
        super().__init__(conf, context)
        self._extractor: SiftExtractor | None = None
        self._masks: dict[Path, np.ndarray | None] = {}
        self.index: MapIndex | None = None
        self.fit_info: dict[str, Any] = {}

    @classmethod
    def validate_conf(cls, conf: Mapping[str, Any]) -> None:
        for key, choices in (
            ("mapping", ("triangulate", "incremental", "given")),
            ("pose_solver", ("p3p", "dlt")),
            ("feature_backend", ("opencv", "pycolmap")),
            ("point_descriptors", ("all", "word_mean")),
            ("verification", ("known_poses", "two_view")),
        ):
            if conf[key] not in choices:
                raise cls.conf_error(key, f"{' or '.join(map(repr, choices))}, got {conf[key]!r}")
        for key in ("ransac_max_error_px", "refine_loss_scale_px"):
            if not conf[key] > 0:
                raise cls.conf_error(key, f"must be > 0, got {conf[key]}")
        for key in ("ratio_test", "match_max_ratio"):
            if not 0 < conf[key] <= 1:
                raise cls.conf_error(key, f"must be in (0, 1], got {conf[key]}")
        for key in (
            "max_num_features",
            "max_image_size",
            "min_descriptors_per_word",
            "triangulation_refinements",
        ):
            if conf[key] < 1:
                raise cls.conf_error(key, f"must be at least 1, got {conf[key]}")
        for key in ("min_inliers", "max_correspondences", "vocabulary_words", "spatial_pairs"):
            if conf[key] < 0:
                raise cls.conf_error(key, f"must be >= 0, got {conf[key]}")

    @classmethod
    def check_scene(cls, conf: Mapping[str, Any], scene: Scene) -> None:
        """``mapping = given`` needs a scene that holds a COLMAP model."""
        if conf["mapping"] == "given":
            model, where = _given_model([f for sequence in scene.train for f in sequence])
            if model is None:
                raise cls.conf_error(
                    "mapping",
                    f"given needs {GIVEN_MODEL}; {scene.dataset} scene {scene.name} has none "
                    f"{where}",
                )

    @classmethod
    def declared_resources(cls, device: str, conf=None) -> Resources:
        """``num_threads`` CPUs (pycolmap's extraction, matching and bundle adjustment)."""
        return Resources(cpus=max(1, int(conf["num_threads"])) if conf else 1, gpus=0)

    def _thread_count(self) -> int:
        """``num_threads``, at most the CPUs the job was given."""
        own, given = int(self.conf["num_threads"]), self.context.cpus
        return min(own, given) if own > 0 and given else (given or own)

    @property
    def extractor(self) -> SiftExtractor:
        if self._extractor is None:
            self._extractor = SiftExtractor({**self.conf, "num_threads": self._thread_count()})
        return self._extractor

    def _features(self, frame: Frame) -> ImageFeatures:
        return self.extractor(frame.load_image(), self._mask(frame))

    def _mask(self, frame: Frame) -> np.ndarray | None:
        """The frame's valid-pixel mask, read once per mask file (a camera's frames share
        one) and read-only, so the extractor can keep its distance map too."""
        if frame.mask_path is None:
            return None
        path = Path(frame.mask_path)
        if path not in self._masks:
            mask = frame.load_mask()
            if mask is not None:
                mask.setflags(write=False)
            self._masks[path] = mask
        return self._masks[path]

    def fit(self, train: tuple[Sequence, ...], workdir: Path) -> None:
        with quiet_pycolmap():
            self._fit(train, workdir)

    def _fit(self, train: tuple[Sequence, ...], workdir: Path) -> None:
        # One order for any listing of the same frames: the database's image ids, the
        # pairs, the triangulation and the vocabulary's seeded sample all follow it.
        frames = canonical_frames(train)
        if len(frames) < 2:
            raise JobFailed(f"sfm-sift: {len(frames)} training frames; mapping needs at least 2")
        names = [frame.name for frame in frames]
        if len(set(names)) != len(names):
            raise JobFailed("sfm-sift: training frame names are not unique")
        given = None
        if self.conf["mapping"] == "given":
            given, where = _given_model(frames)
            if given is None:
                raise JobFailed(
                    f"sfm-sift: mapping = given needs {GIVEN_MODEL}, and there is none {where}"
                )
        start = time.perf_counter()
        features = self._feature_store(frames, Path(workdir))
        features_s = time.perf_counter() - start
        try:
            model = self._model(frames, features, given, Path(workdir))
            model_s = time.perf_counter() - start - features_s
            descriptors = observed_descriptors(features, model.obs_image, model.obs_keypoint)
        finally:
            features.close()
        words = vocabulary_size(
            self.conf["vocabulary_words"],
            self.context.environment,
            len(descriptors),
            self.conf["min_descriptors_per_word"],
        )
        index_start = time.perf_counter()
        rng = np.random.default_rng(self.context.seed)
        self.index = MapIndex.build(
            model.points_world,
            descriptors,
            model.obs_point,
            words,
            rng,
            self.conf["kmeans_iterations"],
            word_mean=self.conf["point_descriptors"] == "word_mean",
        )
        self.fit_info = {
            **model.info,
            "train_images": len(frames),
            "mean_features_per_image": float(np.mean(features.counts)),
            "vocabulary_words": int(self.index.vocabulary.words),
            "vocabulary_words_target": int(words),
            "map_descriptors": int(len(descriptors)),
            "index_descriptors": int(len(self.index.descriptors)),
            "fit_features_s": features_s,
            "fit_sfm_s": model_s,
            "fit_vocabulary_s": time.perf_counter() - index_start,
            "fit_s": time.perf_counter() - start,
        }
        self.fit_info["vocabulary"] = self._vocabulary_note(words, len(descriptors))
        info = self.fit_info
        log.info(
            "sfm-sift: %s of %d training images registered, %s points, in %.1f s",
            info.get("registered_images", "?"),
            info["train_images"],
            info.get("points3D", "?"),
            info["fit_s"],
        )
        log.debug("sfm-sift map: %s", info)  # every figure, with -v; also in run.json

    def _model(
        self,
        frames: list[Frame],
        features: FeatureStore,
        given: Path | None,
        workdir: Path,
    ):
        """The SparseModel of the frames (in canonical order): the given COLMAP model's
        points, or pycolmap's map."""
        names = [frame.name for frame in frames]
        if given is not None:
            return given_model(names, features, given)
        # Sequential pairs join neighbours of one folder in name order, not of one loaded
        # Sequence: a kapture rig and a flat listing of the same images group them
        # differently, and their maps must not differ.
        folders = [frame_folder(name) for name in names]
        sequence_ids = np.unique(folders, return_inverse=True)[1].reshape(-1)
        return build_model(
            names,
            sequence_ids,
            [frame.cam_from_world for frame in frames],
            [frame.camera for frame in frames],
            features,
            self.conf,
            workdir,
            seed=self.context.seed,
            threads=self._thread_count(),
            image_dir=_image_dir(frames),
        )

    def _feature_store(self, frames: list[Frame], workdir: Path) -> FeatureStore:
        """The frames' features in the COLMAP database in ``workdir``: extracted and
        written image by image, or reused when a complete one for the same images and
        feature options is there (an interrupted fit's partial one is rebuilt)."""
        workdir.mkdir(parents=True, exist_ok=True)
        names = [frame.name for frame in frames]
        key = features_key(names, [frame.image_path for frame in frames], self.conf)
        camera_ids, cameras = pycolmap_cameras_of([frame.camera for frame in frames])
        return FeatureStore.build(
            workdir / f"{FEATURES_STEM}-{key}.db",
            names,
            camera_ids,
            cameras,
            lambda i: self._features(frames[i]),
        )

    def _vocabulary_note(self, target: int, descriptors: int) -> str:
        """The realized vocabulary in words (a string: reports print it as a note)."""
        c, env = self.conf, self.context.environment
        paper = PAPER_WORDS.get(env, PAPER_WORDS["outdoor"])
        if c["vocabulary_words"] > 0:
            asked = f"{c['vocabulary_words']:,} asked"
        else:
            asked = f"the paper's {paper:,} for {env}"
        if target < (c["vocabulary_words"] or paper):
            asked += f", capped at {c['min_descriptors_per_word']} descriptors a word"
        where = f" on {self.context.scene}" if self.context.scene else ""
        return (
            f"{self.index.vocabulary.words:,} visual words{where} ({asked}; "
            f"{descriptors:,} map descriptors)"
        )

    def localize_frame(self, frame: Frame) -> Prediction:
        """One query: SIFT, prioritized search, RANSAC, gate."""
        if self.index is None:
            raise RuntimeError("sfm-sift: localize() before fit() or load()")
        c = self.conf
        t0 = time.perf_counter()
        features = self._features(frame)
        t1 = time.perf_counter()
        unit = normalized_descriptors(features.descriptors)
        words = self.index.vocabulary.assign(unit)
        matches = prioritized_search(
            unit, words, self.index, c["ratio_test"], c["max_correspondences"]
        )
        t2 = time.perf_counter()
        points2d = features.xy[matches.feature]
        points3d = self.index.points_world[matches.point]
        if c["pose_solver"] == "dlt":
            estimate = estimate_pose_dlt(
                points2d,
                points3d,
                frame.camera,
                c["ransac_max_error_px"],
                seed=self.context.seed,
                max_trials=c["ransac_max_trials"],
                refine=c["dlt_refine"],
            )
        else:
            estimate = estimate_pose_p3p(
                points2d,
                points3d,
                frame.camera,
                c["ransac_max_error_px"],
                seed=self.context.seed,
                max_trials=c["ransac_max_trials"],
                refine_loss_scale_px=c["refine_loss_scale_px"],
            )
        t3 = time.perf_counter()
        return gate_prediction(
            estimate,
            c["min_inliers"],
            correspondences=len(matches),
            features=len(features),
            searched=matches.searched,
            time_features_s=t1 - t0,
            time_matching_s=t2 - t1,
            time_ransac_s=t3 - t2,
            time_s=t3 - t0,
        )

    def localize(self, sequence: Sequence) -> list[Prediction]:
        with quiet_pycolmap():
            return [self.localize_frame(frame) for frame in sequence]

    def save(self, directory: Path) -> None:
        if self.index is None:
            raise RuntimeError("sfm-sift: save() before fit()")
        write_model(
            directory,
            MODEL_STEM,
            self.index.state(),
            {
                "format": MODEL_FORMAT,
                "fit_conf": self.fit_fingerprint(),
                "seed": self.context.seed,
                "environment": self.context.environment,
                "fit_info": self.fit_info,
            },
        )

    def load(self, directory: Path) -> None:
        directory = Path(directory)
        meta, arrays = read_model(
            directory,
            MODEL_STEM,
            "sfm-sift map",
            expect={
                "format": MODEL_FORMAT,
                "fit_conf": self.fit_fingerprint(),
                "environment": self.context.environment,
            },
        )
        try:
            index = MapIndex.from_state(arrays)
        except (ValueError, KeyError, TypeError) as exc:
            raise LocbenchError(f"{directory}: cannot load the sfm-sift map ({exc})") from None
        self.index = index
        self.fit_info = dict(meta.get("fit_info", {}))

    def runtime_info(self) -> dict[str, Any]:
        return dict(self.fit_info)


def observed_descriptors(
    features: Sequence_[ImageFeatures], obs_image: np.ndarray, obs_keypoint: np.ndarray
) -> np.ndarray:
    """(O, 128) uint8 descriptor of each observation (image ``obs_image``, keypoint
    ``obs_keypoint``; (O,) ints each), reading each observed image's features once."""
    out = np.empty((len(obs_image), SIFT_DIM), np.uint8)
    order = np.argsort(obs_image, kind="stable")
    images, starts = np.unique(np.asarray(obs_image)[order], return_index=True)
    ends = np.append(starts[1:], len(order))
    for image, lo, hi in zip(images.tolist(), starts.tolist(), ends.tolist(), strict=True):
        rows = order[lo:hi]
        out[rows] = features[image].descriptors[np.asarray(obs_keypoint)[rows]]
    return out


def _image_dir(frames: list[Frame]) -> Path | None:
    """The folder every frame's name is relative to (a scene folder), if there is one."""
    first = frames[0]
    depth = len(Path(first.name).parts)
    root = first.image_path.parents[depth - 1] if depth <= len(first.image_path.parents) else None
    if root is None or any(root / f.name != f.image_path for f in frames):
        return None
    return root


# What mapping = given asks of a scene, in the errors that say a scene lacks it.
GIVEN_MODEL = "the scene's COLMAP model (a --dataset colmap scene's sparse/0 or sparse)"


def _given_model(frames: list[Frame]) -> tuple[Path | None, str]:
    """The COLMAP model of the scene the frames come from (``mapping = given``): the
    ``sparse/0`` or ``sparse`` beside the folder their names are relative to, as a
    ``--dataset colmap`` scene holds it; (None, where it was looked for) when there is
    none."""
    from locbench.datasets.colmap import find_model

    image_dir = _image_dir(frames) if frames else None
    model = find_model(image_dir.parent) if image_dir is not None else None
    if model is None or model == image_dir.parent:
        return None, f"beside {image_dir}" if image_dir is not None else "for its frames"
    return model, ""
