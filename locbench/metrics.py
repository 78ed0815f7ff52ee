"""Localization metrics: per-frame errors, per-job summaries, recall, bootstrap CIs.

Pure numpy, no I/O. A failed query (no pose) has error inf m / 180° in every
all-queries statistic; the ``*_localized_*`` statistics use localized queries only.
Medians are ``np.median`` (the mean of the two middle values for an even count) and
recall counts errors strictly below both thresholds, as hloc's evaluation, evo and
the PoseNet test scripts compute them.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from locbench.bootstrap import block_indices, percentile_interval, resampled_medians
from locbench.geometry import Pose, rotation_error_deg, translation_error_m

FAILED_TRANSLATION_M = float("inf")
FAILED_ROTATION_DEG = 180.0
# A scene's length unit as tables print it: metres, or the units of a model whose
# scale is unknown (an SfM reconstruction's).
METRES, MODEL_UNITS = "m", "u"
DEFAULT_THRESHOLDS: tuple[tuple[float, float], ...] = ((0.25, 2.0), (0.5, 5.0), (5.0, 10.0))


def frame_errors(estimates: Sequence[Pose | None], truths: Sequence[Pose]) -> np.ndarray:
    """Errors (N, 2): translation in metres, rotation in degrees; failures -> (inf, 180)."""
    if len(estimates) != len(truths):
        raise ValueError(f"{len(estimates)} estimates for {len(truths)} ground-truth poses")
    out = np.empty((len(truths), 2))
    for i, (est, gt) in enumerate(zip(estimates, truths, strict=True)):
        if est is None:
            out[i] = FAILED_TRANSLATION_M, FAILED_ROTATION_DEG
        else:
            out[i] = translation_error_m(est, gt), rotation_error_deg(est, gt)
    return out


def threshold_text(value: float) -> str:
    """A threshold as column names and table headers write it: ``%g`` (``0.25``, ``2``),
    or every digit Python needs to tell it from its neighbours where ``%g`` would round
    it (``2.0000001``), so that two thresholds never share a column."""
    text = f"{value:g}"
    return text if float(text) == value else repr(float(value))


def recall_key(translation_m: float, rotation_deg: float) -> str:
    """Column name of a recall threshold, e.g. ``recall_0.25m_2deg``."""
    return f"recall_{threshold_text(translation_m)}m_{threshold_text(rotation_deg)}deg"


def recall(
    translation_m: np.ndarray,
    rotation_deg: np.ndarray,
    max_translation_m: float,
    max_rotation_deg: float,
) -> float:
    """Fraction of queries with both errors strictly below the thresholds (failures never are)."""
    if len(translation_m) == 0:
        return float("nan")
    ok = (translation_m < max_translation_m) & (rotation_deg < max_rotation_deg)
    return float(np.mean(ok))


def median(values: np.ndarray) -> float:
    """``np.median`` of (N,) errors, nan for none; a failure (inf) in the middle pair
    makes the median inf, as the mean of a finite value and inf is."""
    return float(np.median(values)) if len(values) else float("nan")


def _mean(values: np.ndarray) -> float:
    return float(np.mean(values)) if len(values) else float("nan")


def bootstrap_median_ci(
    values: np.ndarray, *, resamples: int = 1000, level: float = 0.95, seed: int = 0
) -> tuple[float, float]:
    """Percentile bootstrap interval of the median, queries resampled i.i.d.

    Args:
        values: (N,) per-query errors; inf (failures) allowed.
        resamples: number of bootstrap resamples.
        level: coverage of the interval.
        seed: the resampling is reproducible from it.
    Returns:
        (low, high); (nan, nan) for no values.
    """
    values = np.asarray(values, dtype=np.float64)
    if len(values) == 0:
        return float("nan"), float("nan")
    # i.i.d. over all the job's queries: blocks of one frame, one sequence.
    idx = block_indices(("",) * len(values), 1, resamples, np.random.default_rng(seed))
    return percentile_interval(resampled_medians(values, idx), level)


def summarize(
    errors: np.ndarray,
    localized: np.ndarray,
    *,
    times_s: np.ndarray | None = None,
    thresholds: Sequence[tuple[float, float]] = DEFAULT_THRESHOLDS,
    bootstrap_seed: int = 0,
    default_thresholds: bool = True,
) -> dict[str, float]:
    """Per-job summary of frame errors.

    Args:
        errors: (N, 2) from :func:`frame_errors` (failures already inf / 180).
        localized: (N,) bool, the localizer returned a pose.
        times_s: (N,) per-frame localization time in seconds, optional.
        thresholds: (metres, degrees) pairs for recall; the three standard ones
            are included unless ``default_thresholds`` is false.
        bootstrap_seed: seed of the bootstrap resampling.
        default_thresholds: include :data:`DEFAULT_THRESHOLDS` (false for errors in
            model units, to which metres mean nothing).
    """
    errors = np.asarray(errors, dtype=np.float64).reshape(-1, 2)
    localized = np.asarray(localized, dtype=bool)
    t_all, r_all = errors[:, 0], errors[:, 1]
    t_loc, r_loc = t_all[localized], r_all[localized]
    out: dict[str, float] = {
        "queries": int(len(errors)),
        "localized": int(localized.sum()),
        "localized_fraction": float(localized.mean()) if len(errors) else float("nan"),
        "median_translation_m": median(t_all),
        "median_rotation_deg": median(r_all),
        "mean_translation_m": _mean(t_all),
        "mean_rotation_deg": _mean(r_all),
        "median_translation_localized_m": median(t_loc),
        "median_rotation_localized_deg": median(r_loc),
        "mean_translation_localized_m": _mean(t_loc),
        "mean_rotation_localized_deg": _mean(r_loc),
    }
    t_low, t_high = bootstrap_median_ci(t_all, seed=bootstrap_seed)
    r_low, r_high = bootstrap_median_ci(r_all, seed=bootstrap_seed + 1)
    out.update(
        {
            "median_translation_ci_low_m": t_low,
            "median_translation_ci_high_m": t_high,
            "median_rotation_ci_low_deg": r_low,
            "median_rotation_ci_high_deg": r_high,
        }
    )
    defaults = DEFAULT_THRESHOLDS if default_thresholds else ()
    for t_max, r_max in dict.fromkeys([*defaults, *map(tuple, thresholds)]):
        out[recall_key(t_max, r_max)] = recall(t_all, r_all, t_max, r_max)
    if times_s is not None and len(times_s):
        times_ms = np.asarray(times_s, dtype=np.float64) * 1e3
        out["median_time_ms"] = float(np.median(times_ms))
        out["mean_time_ms"] = float(np.mean(times_ms))
    return out
