"""Scoring as a stage of its own: predictions in, per-frame errors and summaries out.

A job's artifact is its predictions table (one row per test frame, estimate and
ground truth as stored in ``predictions.csv``); its score is a pure function of
that table and the recall thresholds, so a finished run is re-scored from its
files without fitting or localizing anything. Poses computed elsewhere enter the
same way: :func:`match_results` assigns the lines of a results file
(:mod:`locbench.results`) to the test frames of one or more scenes, and
:func:`predictions_table` turns them into the same table a built-in localizer's
job writes. No I/O here.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import PurePosixPath

import numpy as np
import pandas as pd

from locbench import metrics
from locbench.datasets.base import Scene
from locbench.errors import LocbenchError
from locbench.geometry import Pose
from locbench.localizer import Prediction
from locbench.results import PoseLine, unit_quat
from locbench.store import PREDICTION_COLUMNS, json_safe
from locbench.textfile import unknown_name


def predictions_table(
    scene: Scene,
    predictions: Mapping[str, Sequence[Prediction]],
    times_s: Mapping[str, np.ndarray] | None = None,
) -> pd.DataFrame:
    """One row per test frame (``store.PREDICTION_COLUMNS``), per-frame errors filled in.

    Args:
        scene: its test sequences give the frames, in order, and their ground truth.
        predictions: sequence name -> one Prediction per frame of that sequence.
        times_s: sequence name -> (N,) seconds per frame; None: unknown (NaN).
    """
    estimates, infos = {}, {}
    for sequence in scene.test:
        preds = predictions[sequence.name]
        estimates[sequence.name] = [
            None if p.cam_from_world is None else (p.cam_from_world.quat, p.cam_from_world.t)
            for p in preds
        ]
        infos[sequence.name] = [p.info for p in preds]
    return _table(scene, estimates, infos, times_s)


def results_table(scene: Scene, poses: Mapping[str, PoseLine]) -> pd.DataFrame:
    """The predictions table of poses read from a results file (test frame name ->
    line); a query the file does not list is a failure (inf m / 180°)."""
    estimates, infos = {}, {}
    for sequence in scene.test:
        lines = [poses.get(frame.name) for frame in sequence]
        estimates[sequence.name] = [None if x is None else (x.quat, x.t) for x in lines]
        infos[sequence.name] = [{"missing": True} if x is None else {"line": x.line} for x in lines]
    return _table(scene, estimates, infos, None)


def _table(
    scene: Scene,
    estimates: Mapping[str, Sequence[tuple[np.ndarray, np.ndarray] | None]],
    infos: Mapping[str, Sequence[Mapping]],
    times_s: Mapping[str, np.ndarray] | None,
) -> pd.DataFrame:
    # The stored quaternion and t are what is scored: poses.txt re-read by
    # `locbench evaluate` gives the same pose, so the same errors, to the bit.
    # Poses are stored in the scene's own units; only the errors are scaled to metres.
    scale = float(scene.metres_per_unit)
    rows = []
    nan4, nan3 = [np.nan] * 4, [np.nan] * 3
    for sequence in scene.test:
        times = times_s[sequence.name] if times_s is not None else [np.nan] * len(sequence)
        for frame, estimate, info, time_s in zip(
            sequence, estimates[sequence.name], infos[sequence.name], times, strict=True
        ):
            gt = frame.cam_from_world
            if estimate is None:
                est, (q, t, c) = None, (nan4, nan3, nan3)
            else:
                q, t = unit_quat(estimate[0]), np.asarray(estimate[1], dtype=np.float64)
                est = Pose.from_quat_t(q, t)
                c = est.centre
            (t_err, r_err) = metrics.frame_errors(
                [None if est is None else scaled(est, scale)], [scaled(gt, scale)]
            )[0]
            row = {"sequence": sequence.name, "frame": frame.name, "localized": est is not None}
            row.update(zip(("qw", "qx", "qy", "qz"), q, strict=True))
            row.update(zip(("tx", "ty", "tz"), t, strict=True))
            row.update(zip(("cx", "cy", "cz"), c, strict=True))
            row.update(zip(("gt_qw", "gt_qx", "gt_qy", "gt_qz"), gt.quat, strict=True))
            row.update(zip(("gt_tx", "gt_ty", "gt_tz"), gt.t, strict=True))
            row.update(zip(("gt_cx", "gt_cy", "gt_cz"), gt.centre, strict=True))
            extra = {k: v for k, v in info.items() if k != "time_s"}
            row.update(
                translation_error_m=t_err,
                rotation_error_deg=r_err,
                time_s=float(time_s),
                info=json.dumps(json_safe(extra), sort_keys=True),
            )
            rows.append(row)
    return pd.DataFrame(rows, columns=PREDICTION_COLUMNS)


def scaled(pose: Pose, metres_per_unit: float) -> Pose:
    """``pose`` with its translation multiplied by ``metres_per_unit`` (a scene's scale:
    camera centres scale with it, rotations do not); the pose itself for a factor of 1,
    so an unscaled scene's errors stay bit for bit what they were."""
    if metres_per_unit == 1.0:
        return pose
    return Pose(pose.R, pose.t * metres_per_unit)


def score(
    predictions: pd.DataFrame,
    thresholds: Sequence[tuple[float, float]] = (),
    bootstrap_seed: int = 0,
    *,
    metric: bool = True,
) -> dict[str, float]:
    """A job's summary (:func:`locbench.metrics.summarize`) from its predictions table.

    The per-frame errors are the table's own ``translation_error_m`` and
    ``rotation_error_deg`` (failures inf / 180), so every median equals
    ``np.median`` of those columns. Frame times enter only when every frame has one.
    A job of a non-metric scene (``metric`` false: errors in model units) is recalled at
    ``thresholds`` only, read in its units: the default ones are metres.
    """
    times = predictions["time_s"].to_numpy(dtype=np.float64)
    return metrics.summarize(
        predictions[["translation_error_m", "rotation_error_deg"]].to_numpy(dtype=np.float64),
        predictions["localized"].to_numpy(dtype=bool),
        times_s=times if len(times) and np.all(np.isfinite(times)) else None,
        thresholds=thresholds,
        bootstrap_seed=bootstrap_seed,
        default_thresholds=metric,
    )


@dataclass(frozen=True)
class MatchedResults:
    """A results file's poses assigned to test frames.

    Attributes:
        poses: scene name -> test frame name -> the line that gives its pose.
        scenes: the scenes at least one line belongs to, in the order given.
        training: scene name -> how many lines named a training image of it (skipped),
            for the scenes with any.
    """

    poses: Mapping[str, Mapping[str, PoseLine]]
    scenes: tuple[str, ...]
    training: Mapping[str, int] = field(default_factory=dict)


def match_results(lines: Iterable[PoseLine], scenes: Sequence[Scene], where: str) -> MatchedResults:
    """Assign each line of a results file to one test frame of ``scenes``, in one pass
    over ``lines`` (a reader's stream: the first line that fits no frame stops it).

    A line's name may be the frame's name as the dataset lists it
    (``seq1/frame00001.png``), that name prefixed with the scene
    (``KingsCollege/seq1/frame00001.png``), or the bare file name when it is
    unique among the test frames. A line naming a training image (by the same rules) is
    skipped and counted: a model that COLMAP's ``image_registrator`` or ``mapper
    --input_path`` writes, or a kapture with its mapping records, holds them beside the
    queries.

    Raises:
        LocbenchError: naming the line (``where``, the file, or the line's own
            :attr:`~locbench.results.PoseLine.where` inside a results folder), for a name
            that is neither a test query nor a training image (shown with ``repr`` and
            the closest query name suggested, :func:`locbench.textfile.unknown_name`), one
            that fits several, or two lines for one frame.
    """
    exact: dict[str, list[tuple[str, str]]] = {}
    bare: dict[str, list[tuple[str, str]]] = {}
    train_exact: dict[str, str] = {}
    train_bare: dict[str, str] = {}
    for scene in scenes:
        for frame in scene.test_frames:
            target = (scene.name, frame.name)
            exact.setdefault(frame.name, []).append(target)
            exact.setdefault(f"{scene.name}/{frame.name}", []).append(target)
            bare.setdefault(PurePosixPath(frame.name).name, []).append(target)
        for frame in scene.train_frames:
            train_exact[frame.name] = train_exact[f"{scene.name}/{frame.name}"] = scene.name
            train_bare[PurePosixPath(frame.name).name] = scene.name
    poses: dict[str, dict[str, PoseLine]] = {}
    lines_of: dict[tuple[str, str], int] = {}
    training: dict[str, int] = {}
    names = ", ".join(scene.name for scene in scenes)
    for line in lines:
        at = line.where or f"{where}:{line.line}"
        candidates = exact.get(line.name) or ("/" not in line.name and bare.get(line.name)) or []
        if not candidates:
            owner = train_exact.get(line.name) or (
                "/" not in line.name and train_bare.get(line.name)
            )
            if owner:
                training[owner] = training.get(owner, 0) + 1
                continue
            raise LocbenchError(
                unknown_name(
                    at, line.name, f"is neither a test query nor a training image of {names}", exact
                )
            )
        if len(set(candidates)) > 1:
            owners = list(dict.fromkeys(scene for scene, _ in candidates))
            if len(owners) == 1:
                frames = ", ".join(frame for _, frame in candidates)
                raise LocbenchError(
                    f"{at}: {line.name} names a test image of several sequences of "
                    f"{owners[0]} ({frames}); write it as one of those"
                )
            raise LocbenchError(
                f"{at}: {line.name} names a test image of several scenes "
                f"({', '.join(owners)}); write it as SCENE/{candidates[0][1]}"
            )
        target = candidates[0]
        if target in lines_of:
            raise LocbenchError(
                f"{at}: {target[0]}/{target[1]} is already given at line {lines_of[target]}"
            )
        lines_of[target] = line.line
        poses.setdefault(target[0], {})[target[1]] = line
    order = tuple(scene.name for scene in scenes if scene.name in poses)
    return MatchedResults(poses, order, training)
