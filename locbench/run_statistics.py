"""Statistics of a run across seeds and scenes, apart from their presentation. No I/O.

From the metrics table (``metrics.csv``: one row per job) this module computes what
the tables, studies and plots show, as typed values: :func:`summarize` (the paper
table's cells, a :class:`Summary`) and :func:`details` (the wide table's rows).
:mod:`locbench.report.tables` formats them; nothing here imports :mod:`locbench.report`.
The paired rule (:func:`paired_difference`, :func:`difference_replicates`,
:func:`decide`, :func:`mark_within_noise`, :func:`choose_blocks`) and its references:
docs/methods/paired-rule.md. Recall thresholds are data (:class:`Threshold`,
:func:`recall_thresholds`).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd
from scipy.special import ndtri, stdtr, stdtrit

from locbench.bootstrap import (
    block_indices,
    correlation_length,
    percentile_interval,
    resample_counts,
    resampled_medians,
    resampled_seed_means,
    seed_indices,
    sequence_bounds,
    two_sided_p_value,
)
from locbench.metrics import DEFAULT_THRESHOLDS, FAILED_ROTATION_DEG, METRES, recall_key

AVERAGE = "Average"
BEST, WITHIN_NOISE = "best", "within_noise"  # values of a cell's ``mark``

_T, _R, _FRACTION = "median_translation_m", "median_rotation_deg", "localized_fraction"
_CI_COLUMNS = (
    "median_translation_ci_low_m",
    "median_translation_ci_high_m",
    "median_rotation_ci_low_deg",
    "median_rotation_ci_high_deg",
)
_LOCALIZED_COLUMNS = ("median_translation_localized_m", "median_rotation_localized_deg")


# --- recall thresholds --------------------------------------------------------------------


@dataclass(frozen=True)
class Threshold:
    """A recall threshold: a query counts when both errors are strictly below it."""

    metres: float
    degrees: float

    @property
    def key(self) -> str:
        """Its column in metrics.csv, e.g. ``recall_0.25m_2deg``."""
        return recall_key(self.metres, self.degrees)

    def pair(self) -> tuple[float, float]:
        return (self.metres, self.degrees)


def recall_thresholds(extra: Iterable[Sequence[float]] = ()) -> tuple[Threshold, ...]:
    """The three default thresholds, then ``extra`` ((metres, degrees) pairs, e.g. a
    run.json's ``thresholds``), each once."""
    pairs = dict.fromkeys(
        (float(t), float(r)) for t, r in [*DEFAULT_THRESHOLDS, *(tuple(p) for p in extra)]
    )
    return tuple(Threshold(t, r) for t, r in pairs)


# --- the jobs behind a table --------------------------------------------------------------


@dataclass(frozen=True)
class JobSet:
    """The jobs behind one table: one dataset; scenes are rows, localizers columns.

    Attributes:
        dataset: dataset name.
        scenes: row order (the run's scene order).
        localizers: column order (the run's localizer order).
        seeds: the seeds every (scene, localizer) cell was meant to run.
        units: (scene, ``m`` or ``u``) for the scenes whose jobs say; a scene not
            listed is in metres.
    """

    dataset: str
    scenes: tuple[str, ...]
    localizers: tuple[str, ...]
    seeds: tuple[int, ...]
    units: tuple[tuple[str, str], ...] = ()

    def unit(self, scene: str) -> str:
        """``m`` or ``u`` (model units) for a scene; the common unit for Average."""
        if scene == AVERAGE:
            return self.table_unit or METRES
        return dict(self.units).get(scene, METRES)

    @property
    def table_unit(self) -> str | None:
        """The unit every scene of the table is in, None when they differ (a table
        mixing metres with model units, which no Average may pool)."""
        found = {self.unit(scene) for scene in self.scenes} or {METRES}
        return found.pop() if len(found) == 1 else None

    @property
    def any_metric(self) -> bool:
        """Whether some scene is in metres (the default recall thresholds apply to it)."""
        return not self.scenes or any(self.unit(s) == METRES for s in self.scenes)

    @property
    def rows(self) -> tuple[str, ...]:
        """The table's rows: the scenes, then Average unless units differ."""
        return (*self.scenes, AVERAGE) if self.table_unit else self.scenes


def ordered_unique(*iterables: Iterable[Any]) -> list[Any]:
    """The items of all iterables, first occurrence kept, in order."""
    return list(dict.fromkeys(item for iterable in iterables for item in iterable))


def _localizer_names(manifest: Mapping[str, Any]) -> list[str]:
    localizers = manifest.get("localizers") or []
    if isinstance(localizers, Mapping):
        return [str(name) for name in localizers]
    return [str(item["name"]) if isinstance(item, Mapping) else str(item) for item in localizers]


def job_sets(
    metrics: pd.DataFrame,
    manifest: Mapping[str, Any],
    *,
    localizer_order: Sequence[str] = (),
) -> list[JobSet]:
    """One job set per dataset, with scenes, localizers and seeds in run order.

    Args:
        metrics: the metrics table (one row per job, columns of ``metrics.csv``).
        manifest: ``run.json``; its ``scenes``, ``localizers`` and ``seeds`` give
            the intended matrix, so a job absent from ``metrics`` shows as missing.
        localizer_order: the column order when known (e.g. from the ``jobs``
            list, which is in matrix order); ``run.json`` stores ``localizers``
            as a mapping with sorted keys, so it cannot tell the order alone.
    """
    datasets = ordered_unique(
        [manifest["dataset"]] if manifest.get("dataset") else [], metrics.get("dataset", [])
    )
    seeds = ordered_unique(
        (int(s) for s in manifest.get("seeds") or []), (int(s) for s in metrics.get("seed", []))
    )
    localizers = ordered_unique(
        localizer_order, metrics.get("localizer", []), _localizer_names(manifest)
    )
    manifest_scenes = [str(s) for s in manifest.get("scenes") or []]
    sets = []
    for dataset in datasets:
        rows = metrics[metrics["dataset"] == dataset] if len(metrics) else metrics
        found = list(rows.get("scene", []))
        if len(datasets) == 1:
            scenes = ordered_unique(manifest_scenes, found)
        else:  # the manifest's scenes are a union over datasets: keep this dataset's
            rank = {scene: i for i, scene in enumerate(manifest_scenes)}
            scenes = sorted(ordered_unique(found), key=lambda s: rank.get(s, len(rank)))
        units = {}
        if "units" in rows.columns:
            for scene, unit in zip(rows["scene"], rows["units"], strict=True):
                units.setdefault(str(scene), str(unit or METRES))
        sets.append(
            JobSet(
                str(dataset),
                tuple(scenes),
                tuple(localizers),
                tuple(seeds),
                tuple((scene, units[scene]) for scene in scenes if scene in units),
            )
        )
    return sets


def _cell_jobs(metrics: pd.DataFrame, dataset: str, scene: str, localizer: str) -> pd.DataFrame:
    if metrics.empty:
        return metrics
    mask = (
        (metrics["dataset"] == dataset)
        & (metrics["scene"] == scene)
        & (metrics["localizer"] == localizer)
    )
    return metrics[mask].drop_duplicates("seed", keep="last").sort_values("seed", kind="stable")


def _done(jobs: pd.DataFrame) -> pd.DataFrame:
    return jobs[jobs["status"] == "done"] if len(jobs) else jobs


def mean(values: Iterable[float]) -> float:
    """The mean; nan for no values."""
    values = np.asarray(list(values), dtype=np.float64)
    return float(np.mean(values)) if len(values) else math.nan


def std(values: Iterable[float]) -> float:
    """Sample standard deviation (ddof=1); nan below two values or with inf (inf - inf)."""
    values = np.asarray(list(values), dtype=np.float64)
    if len(values) < 2 or not np.all(np.isfinite(values)):
        return math.nan
    return float(np.std(values, ddof=1))


def _status(n_done: int, n_expected: int, n_present: int) -> str:
    if n_done == 0:
        return "failed" if n_present else "missing"
    return "done" if n_done >= n_expected else "partial"


def _average_status(scene_rows: Sequence[RowIdentity]) -> str:
    """Average is done when every scene is, failed/missing when no scene has a result."""
    if all(row.status == "done" for row in scene_rows) and scene_rows:
        return "done"
    if any(row.scenes_done for row in scene_rows):
        return "partial"
    return "failed" if any(row.status == "failed" for row in scene_rows) else "missing"


def _extreme(done: pd.DataFrame, column: str, reduce: Any) -> float:
    """min/max of a column over a cell's successful seeds; nan when absent (older runs)."""
    if column not in done.columns or not len(done):
        return math.nan
    values = done[column].to_numpy(dtype=np.float64)
    return math.nan if np.isnan(values).any() else float(reduce(values))


def _scene_major(rows: Sequence[Any], job_set: JobSet) -> list[Any]:
    """Rows ordered by scene (Average last), then localizer, in run order."""
    scene_rank = {scene: i for i, scene in enumerate([*job_set.scenes, AVERAGE])}
    localizer_rank = {name: i for i, name in enumerate(job_set.localizers)}
    return sorted(rows, key=lambda row: (scene_rank[row.scene], localizer_rank[row.localizer]))


# --- the paired bootstrap of a difference of medians ------------------------------------


AUTO = "auto"  # ``--block auto``: block lengths chosen from the data (:func:`choose_blocks`)
DEFAULT_BLOCK: int | str = AUTO  # frames per moving block (``--block``), or AUTO
Block = int | str  # a block option: frames, or AUTO
BLOCKS_PER_LENGTH = 4  # a chosen block is this many correlation lengths
SEGMENT_BLOCKS = 6  # a one-seed comparison's walk segments: at least this many blocks
SEGMENT_MIN_FRAMES = 10  # ... and at least this many frames
MIN_SEGMENTS = 3  # the fewest segments a comparison's walks are cut into
RESAMPLES = 2000  # bootstrap replicates of every paired comparison
LEVEL = 0.95  # coverage of the interval that decides ≈
BOOTSTRAP_SEED = 0  # the replicates are reproducible from it


@dataclass(frozen=True, eq=False)
class QueryErrors:
    """Per-query errors of one cell's seeds, the queries in test order.

    Attributes:
        queries: (N,) query names (a predictions table's ``frame``); the key that pairs
            two cells' errors.
        sequences: (N,) the test sequence of each query; a sequence's queries are
            consecutive frames, in frame order.
        seeds: the seeds, one row of ``errors`` each.
        errors: (S, N) translation errors in metres; a failed query is inf.
        rotation_errors: (S, N) rotation errors in degrees; a failed query is 180.
    """

    queries: tuple[str, ...]
    sequences: tuple[str, ...]
    seeds: tuple[int, ...]
    errors: np.ndarray
    rotation_errors: np.ndarray

    def aligned_to(self, queries: Sequence[str]) -> QueryErrors | None:
        """These errors in the order of ``queries``; None when the query sets differ
        (two cells scored on different queries cannot be paired)."""
        if tuple(queries) == self.queries:
            return self
        position = {name: i for i, name in enumerate(self.queries)}
        if len(queries) != len(position) or any(q not in position for q in queries):
            return None
        order = np.array([position[q] for q in queries], dtype=np.int64)
        sequences = tuple(self.sequences[i] for i in order)
        return QueryErrors(
            tuple(queries),
            sequences,
            self.seeds,
            self.errors[:, order],
            self.rotation_errors[:, order],
        )


def query_errors(frames: Mapping[int, pd.DataFrame]) -> QueryErrors:
    """One cell's :class:`QueryErrors` from its seeds' predictions tables.

    Args:
        frames: seed -> predictions table (``sequence``, ``frame``, ``localized``,
            ``translation_error_m``, ``rotation_error_deg``; one row per test frame, in
            test order). The first seed's table gives the query order; the others are
            aligned to it by frame name, and a query a seed's table lacks counts as a
            failure (inf m, 180°).
    """
    seeds = sorted(frames)
    if not seeds:
        raise ValueError("query_errors needs at least one seed's predictions")
    first = frames[seeds[0]]
    queries = tuple(str(q) for q in first["frame"])
    translations, rotations = [], []
    for seed in seeds:
        frame = frames[seed]
        names = [str(q) for q in frame["frame"]]
        localized = frame["localized"].to_numpy(dtype=bool)
        # A query not localized is a failure whatever its stored errors say.
        for column, failed, out in (
            ("translation_error_m", np.inf, translations),
            ("rotation_error_deg", FAILED_ROTATION_DEG, rotations),
        ):
            values = np.where(localized, frame[column].to_numpy(dtype=np.float64), failed)
            by_name = pd.Series(values, index=names)
            by_name = by_name[~by_name.index.duplicated(keep="last")]
            out.append(by_name.reindex(list(queries), fill_value=failed).to_numpy(np.float64))
    sequences = tuple(str(s) for s in first["sequence"])
    return QueryErrors(
        queries,
        sequences,
        tuple(int(s) for s in seeds),
        np.vstack(translations),
        np.vstack(rotations),
    )


@dataclass(frozen=True)
class PairedDifference:
    """The paired hierarchical bootstrap of ``b - a``, the differences of two cells' median
    errors (each the mean over its seeds of the per-seed medians over all queries).

    Attributes:
        difference_m: the translation difference, metres (inf when only b's median is inf,
            -inf when only a's is, 0 when both are).
        low_m, high_m: its interval (:func:`decide`; possibly infinite ends).
        level, block, resamples: how the intervals were made (``block``: the option,
            frames or :data:`AUTO`).
        blocks: the block length of each test walk, frames (chosen from the data with
            :data:`AUTO`; the Average: every scene's walks in order).
        rotation_difference_deg, rotation_low_deg, rotation_high_deg: the same for the
            median rotation errors, degrees.
        p_translation, p_rotation: two-sided bootstrap p-values of "no difference", from
            the same (widened) replicates as the intervals (for Holm's correction).
        seeds_a, seeds_b: each cell's number of seeds; with one seed in either cell the
            interval cannot see that cell's training noise (:attr:`covers_seeds`).
    """

    difference_m: float
    low_m: float
    high_m: float
    level: float = LEVEL
    block: Block = DEFAULT_BLOCK
    resamples: int = RESAMPLES
    rotation_difference_deg: float = 0.0
    rotation_low_deg: float = 0.0
    rotation_high_deg: float = 0.0
    p_translation: float = 1.0
    p_rotation: float = 1.0
    seeds_a: int = 1
    seeds_b: int = 1
    blocks: tuple[int, ...] = ()

    @property
    def translation_separated(self) -> bool:
        """Whether the translation interval excludes 0."""
        return not (self.low_m <= 0.0 <= self.high_m)

    @property
    def rotation_separated(self) -> bool:
        """Whether the rotation interval excludes 0."""
        return not (self.rotation_low_deg <= 0.0 <= self.rotation_high_deg)

    @property
    def separated(self) -> bool:
        """Whether either interval excludes 0: a cell is within noise only when both
        its translation and its rotation intervals contain 0."""
        return self.translation_separated or self.rotation_separated

    @property
    def covers_seeds(self) -> bool:
        """Whether the intervals cover training noise: both cells have several seeds."""
        return min(self.seeds_a, self.seeds_b) > 1


@dataclass(frozen=True)
class Replicates:
    """The bootstrap of one metric's difference ``b - a`` before it is decided.

    Attributes:
        point: the difference of the mean-of-seed-medians on the original sample.
        replicates: (R,) the hierarchical replicates (queries and seeds resampled).
        query_replicates: (R,) the same query draws with every seed kept: the test-sample
            part alone (today's rule read its interval off these).
        shared_variance: the part of the query replicates' variance that the seeds of a
            cell share (the test sample; nan when unknown, e.g. infinite replicates).
        seed_terms: per cell with two seeds or more and finite medians, (the unbiased
            variance of its mean over seeds, s^2 / S; its degrees of freedom, S - 1).
        block_dof: the degrees of freedom of the query replicates' variance with blocks
            chosen from the data and one seed a cell (about 1.5 per block drawn: the
            moving-block variance's own spread, Künsch 1989); inf otherwise.
        walk_terms: with blocks chosen from the data and one seed a cell, per scene (the
            variance of the difference read off its walks' segments, :func:`_walk_term`;
            its degrees of freedom, segments - 1); none otherwise.
        blocks: the block length of each test walk, frames.
    """

    point: float
    replicates: np.ndarray
    query_replicates: np.ndarray
    shared_variance: float
    seed_terms: tuple[tuple[float, int], ...]
    block_dof: float = math.inf
    walk_terms: tuple[tuple[float, int], ...] = ()
    blocks: tuple[int, ...] = ()


@dataclass(frozen=True)
class Decision:
    """What :func:`decide` reads off :class:`Replicates`: the interval (low, high) of
    coverage ``level``, the p-value, the effective degrees of freedom (inf when no seed
    term) and the widening factor of the replicates' spread (1 when none)."""

    low: float
    high: float
    p_value: float
    dof: float
    widening: float


def _medians(errors: np.ndarray, idx: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """(S, R) each seed's median over each replicate's queries (``idx`` (R, N), ``counts``
    its :func:`~locbench.bootstrap.resample_counts`)."""
    return np.stack([resampled_medians(row, idx, counts) for row in errors])


class _Resamples:
    """The draws and medians that the comparisons of one table share, made once.

    Every comparison of a row draws from the same stream (:func:`pair_replicates`), so its
    query draws are the same for every pair, and the row's best cell meets each
    contender under them: its medians are taken once, not once per contender. Only the
    latest draws are kept (an (R, N) array each); the medians are small. Keys hold the
    arrays they name (an ``id`` stays theirs while this lives)."""

    def __init__(self) -> None:
        self._latest: tuple[tuple, tuple[np.ndarray, ...]] | None = None
        self._medians: dict[tuple, tuple[np.ndarray, np.ndarray]] = {}

    def draws(self, key: tuple, seeds: tuple[int, int]) -> tuple[np.ndarray, ...]:
        """(idx, counts, draws_a, draws_b) of ``key`` = (sequences, block, resamples,
        stream), drawn in :func:`pair_replicates`' order."""
        if self._latest is None or self._latest[0] != (key, seeds):
            sequences, block, resamples, seed = key
            rng = np.random.default_rng(list(seed))
            # Query indices first: with one seed per cell the replicates are the query
            # bootstrap's.
            idx = block_indices(sequences, block, resamples, rng)
            draws_a = seed_indices(seeds[0], resamples, rng)
            draws_b = seed_indices(seeds[1], resamples, rng)
            counts = resample_counts(idx, len(sequences))
            self._latest = ((key, seeds), (idx, counts, draws_a, draws_b))
        return self._latest[1]

    def medians(
        self, errors: np.ndarray, key: tuple, idx: np.ndarray, counts: np.ndarray
    ) -> np.ndarray:
        """:func:`_medians` of ``errors`` under the query draws ``key`` (``idx``), once."""
        memo = (id(errors), key)
        if memo not in self._medians:
            self._medians[memo] = (errors, _medians(errors, idx, counts))
        return self._medians[memo][1]


def _difference(b: np.ndarray | float, a: np.ndarray | float) -> np.ndarray:
    """b - a, with two inf medians (both cells failed on most queries) not differing."""
    b, a = np.asarray(b, dtype=np.float64), np.asarray(a, dtype=np.float64)
    with np.errstate(invalid="ignore"):
        return np.where(a == b, 0.0, b - a)


def _seed_term(medians: np.ndarray) -> tuple[tuple[float, int], ...]:
    """A cell's (s^2 / S, S - 1) from its (S,) seed medians; none with one seed or inf."""
    n = len(medians)
    if n < 2 or not np.all(np.isfinite(medians)):
        return ()
    return ((float(np.var(medians, ddof=1)) / n, n - 1),)


def _shared_variance(med_a: np.ndarray, med_b: np.ndarray) -> float:
    """The variance over replicates of mean(med_b) - mean(med_a) ((S, R) each) that the
    seeds of a cell share: a seed's own variance (the diagonal of their covariance) is
    replaced by the mean covariance between two seeds of its cell, where there are two."""
    values = np.vstack([med_a, med_b])
    if not np.all(np.isfinite(values)):
        return math.nan
    n_a, n_b = len(med_a), len(med_b)
    covariance = np.atleast_2d(np.cov(values, ddof=0))
    weights = np.r_[np.full(n_a, -1.0 / n_a), np.full(n_b, 1.0 / n_b)]
    for cell in (slice(0, n_a), slice(n_a, n_a + n_b)):
        block = covariance[cell, cell]
        n = len(block)
        if n > 1:
            between = (block.sum() - np.trace(block)) / (n * (n - 1))
            covariance[cell, cell] = block - np.diag(np.diag(block)) + np.eye(n) * between
    return max(float(weights @ covariance @ weights), 0.0)


# --- the block length chosen from the data -----------------------------------------------


def _below_median(errors: np.ndarray) -> np.ndarray:
    """(N,) per query, the share of a cell's seeds whose error is at or below that seed's
    median ((S, N) errors; a failure's inf counts as above a finite median)."""
    medians = np.median(errors, axis=1, keepdims=True)
    return np.mean(errors <= medians, axis=0)


def _median_differences(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(N,) the series whose autocorrelation the difference of two cells' medians has:
    per query, b's below-median indicator minus a's (the medians' linearization, each
    cell's density at its median taken as equal)."""
    return _below_median(b) - _below_median(a)


def _walks(sequences: Sequence[str]) -> list[tuple[int, int]]:
    bounds = sequence_bounds(sequences)
    return [(int(x), int(y)) for x, y in zip(bounds[:-1], bounds[1:], strict=True)]


def choose_blocks(a: QueryErrors, b: QueryErrors) -> tuple[tuple[int, ...], tuple[float, ...]]:
    """Per test walk, the moving-block length of the comparison of ``b`` with ``a`` (the
    same queries in the same order), and per metric (translation, rotation) the
    correlation length of their paired differences, frames.

    The correlation length G / g (:func:`locbench.bootstrap.correlation_length`, the
    spectral estimates of Politis & White 2004 with the correction of Patton, Politis &
    White 2009) is read off :func:`_median_differences` pooled over the walks; each walk's
    block is :data:`BLOCKS_PER_LENGTH` times the larger of the two metrics', at least 1
    frame and at most the walk. Why not their MSE-optimal length, (1.5 (G / g)^2 n)^(1/3):
    it trades the bias of the bootstrap variance, about G / (g L) of it for blocks of L,
    against its noise, and an interval needs the bias small: in the simulation
    (``locbench bench statistics``) those lengths separated two equal one-seed cells of
    3 walks of 67 frames at rho = 0.9 25% of the time. The bias left is corrected
    (:func:`_from_medians`).
    """
    walks = _walks(a.sequences)
    ratios = tuple(
        correlation_length([d[x:y] for x, y in walks])
        for d in (
            _median_differences(a.errors, b.errors),
            _median_differences(a.rotation_errors, b.rotation_errors),
        )
    )
    length = max(ratios)
    lengths = tuple(
        int(min(y - x, max(1, math.ceil(BLOCKS_PER_LENGTH * length)))) for x, y in walks
    )
    return lengths, ratios


def _segments(walks: Sequence[tuple[int, int]], blocks: Sequence[int]) -> list[tuple[int, int]]:
    """The walks cut into consecutive segments of about :data:`SEGMENT_BLOCKS` blocks (at
    least :data:`SEGMENT_MIN_FRAMES` frames), and into :data:`MIN_SEGMENTS` in all at
    least where there are fewer walks."""
    out: list[tuple[int, int]] = []
    at_least = -(-MIN_SEGMENTS // len(walks)) if len(walks) < MIN_SEGMENTS else 1
    for (x, y), block in zip(walks, blocks, strict=True):
        n = y - x
        count = min(n, max(at_least, n // max(SEGMENT_MIN_FRAMES, SEGMENT_BLOCKS * block)))
        edges = np.linspace(x, y, count + 1).round().astype(int)
        out.extend((int(p), int(q)) for p, q in zip(edges[:-1], edges[1:], strict=True))
    return out


def _walk_term(
    a: np.ndarray, b: np.ndarray, segments: Sequence[tuple[int, int]]
) -> tuple[tuple[float, int], ...]:
    """((variance, segments - 1),) of the difference b - a of two one-seed cells' medians
    ((1, N) errors each) read off their walks' segments: the variance of the per-segment
    differences of medians over the number of segments. Segments far apart are nearly
    independent where frames within a walk are not: this sees a correlation longer than
    the walk's own estimate of it, at the segments' few degrees of freedom. None with
    fewer than two segments or an infinite segment median."""
    if len(segments) < 2:
        return ()
    per_segment = np.array(
        [_difference(np.median(b[0, x:y]), np.median(a[0, x:y])) for x, y in segments]
    )
    if not np.all(np.isfinite(per_segment)):
        return ()
    return ((float(np.var(per_segment, ddof=1)) / len(segments), len(segments) - 1),)


@dataclass(frozen=True)
class _Floor:
    """What a one-seed comparison with blocks chosen from the data adds to its replicates:
    the bias correction of their spread, the block variance's degrees of freedom and the
    walk term (:func:`_walk_term`)."""

    widening: float
    block_dof: float
    walk_terms: tuple[tuple[float, int], ...]


def _floor(
    a: np.ndarray,
    b: np.ndarray,
    sequences: Sequence[str],
    blocks: Sequence[int],
    correlation: float,
) -> _Floor:
    """The :class:`_Floor` of one metric's comparison ((1, N) errors each).

    The moving-block variance with blocks of L is short of the long-run one by about
    G / (g L) (Künsch 1989; Lahiri 2003, *Resampling Methods for Dependent Data*, 3.3), so
    the replicates' spread is widened by 1 / sqrt(1 - that), the bias averaged over the
    walks by their frames (at most sqrt(10)); the variance of n / L blocks has about
    1.5 n / L degrees of freedom."""
    walks = _walks(sequences)
    frames = sum(y - x for x, y in walks)
    drawn = sum((y - x) / block for (x, y), block in zip(walks, blocks, strict=True))
    short = correlation * drawn / frames
    widening = 1.0 / math.sqrt(max(1.0 - short, 0.1))
    segments = _segments(walks, blocks)
    return _Floor(widening, max(1.5 * drawn - 1.0, 1.0), _walk_term(a, b, segments))


def difference_replicates(
    a: np.ndarray, b: np.ndarray, idx: np.ndarray, draws_a: np.ndarray, draws_b: np.ndarray
) -> Replicates:
    """The hierarchical bootstrap of ``b - a`` for one metric.

    Args:
        a, b: (S_a, N), (S_b, N) per-query errors of the two cells' seeds, the same
            queries in the same order.
        idx: (R, N) query indices (:func:`locbench.bootstrap.block_indices`), the same
            for both cells and every seed: what the cells share cancels.
        draws_a, draws_b: (R, S_a), (R, S_b) seed draws
            (:func:`locbench.bootstrap.seed_indices`), independent per cell.

    Replicate r is ``point + lambda (q_r - point) + e_b,r - e_a,r``: q_r the difference of
    the means over all seeds of the medians over query draw r, shrunk by lambda^2 = shared
    / total variance of q to the part the seeds share; e_x,r the deviation of the mean
    of cell x's drawn seeds' medians from their mean (deviations scaled by
    sqrt(S / (S - 1))). A seed's own query noise is in its median already, so the seed
    level counts it and the query level does not count it again. With a single seed in
    a cell nothing of its query noise is removed; with infinite medians the replicate
    is the plain two-level one, the mean over drawn seeds of their medians over draw r.
    """
    counts = resample_counts(idx, a.shape[1])
    return _from_medians(a, b, _medians(a, idx, counts), _medians(b, idx, counts), draws_a, draws_b)


def _from_medians(
    a: np.ndarray,
    b: np.ndarray,
    med_a: np.ndarray,
    med_b: np.ndarray,
    draws_a: np.ndarray,
    draws_b: np.ndarray,
    floor: _Floor | None = None,
    blocks: tuple[int, ...] = (),
) -> Replicates:
    """:func:`difference_replicates` from the cells' (S, R) medians under the query draws;
    with a ``floor`` (one seed a cell, blocks chosen from the data) the replicates' spread
    about the point is widened by its bias correction and its terms are kept."""
    point_a, point_b = np.median(a, axis=1), np.median(b, axis=1)
    point = float(_difference(point_b.mean(), point_a.mean()))
    queries = _difference(med_b.mean(axis=0), med_a.mean(axis=0))
    shared = _shared_variance(med_a, med_b)
    total = float(np.var(queries)) if np.all(np.isfinite(queries)) else math.nan
    finite = np.all(np.isfinite(point_a)) and np.all(np.isfinite(point_b))
    if math.isfinite(shared) and math.isfinite(point) and finite:
        shrink = math.sqrt(shared / total) if total > 0 else 0.0
        resamples = med_a.shape[1]
        seeds_b = resampled_seed_means(np.repeat(point_b[:, None], resamples, 1), draws_b)
        seeds_a = resampled_seed_means(np.repeat(point_a[:, None], resamples, 1), draws_a)
        seed_part = (seeds_b - point_b.mean()) - (seeds_a - point_a.mean())
        replicates = point + shrink * (queries - point) + seed_part
    else:
        replicates = _difference(
            resampled_seed_means(med_b, draws_b), resampled_seed_means(med_a, draws_a)
        )
    if floor is None:
        return Replicates(
            point=point,
            replicates=replicates,
            query_replicates=queries,
            shared_variance=shared,
            seed_terms=_seed_term(point_a) + _seed_term(point_b),
            blocks=blocks,
        )
    if math.isfinite(point) and np.all(np.isfinite(replicates)):
        replicates = point + floor.widening * (replicates - point)
    return Replicates(
        point=point,
        replicates=replicates,
        query_replicates=queries,
        shared_variance=shared,
        seed_terms=(),
        block_dof=floor.block_dof,
        walk_terms=floor.walk_terms,
        blocks=blocks,
    )


def decide(found: Replicates, level: float = LEVEL) -> Decision:
    """The interval and p-value of a difference from its hierarchical replicates.

    Without seed terms (one seed per cell) the interval is the replicates' percentile
    interval. With them the replicates' spread about the point is widened by the larger
    of t_df(q) / z(q) and t_df(q) sqrt(V) / h, q = (1 + level) / 2, h the half-width of
    the unwidened percentile interval: the interval is at least Welch's
    point ± t_df(q) sqrt(V) (Welch 1947, Biometrika 34:28), with
    V = shared query variance + sum(v_i), v_i = s_i^2 / S_i each cell's seed variance of
    its mean, and the Welch-Satterthwaite degrees of freedom
    df = V^2 / sum(v_i^2 / (S_i - 1)) (Satterthwaite 1946, Biometrics Bulletin 2:110).
    Why: the percentile interval of a mean of 3 or 5 resampled seeds has lighter tails
    than the t law of the seeds' mean (the bootstrap's distribution of a mean of few
    values is too short-tailed), so alone it separates too often. When the shared
    variance is unknown (infinite replicates) it counts as 0: the widest df correction.
    The p-value is the widened replicates' two-sided one, but with seed terms never
    below Welch's, 2 T_df(-|point| / sqrt(V)): so p < 1 - level still implies that the
    interval excludes 0, and the small p-values that Holm's correction compares with
    alpha / m are not 0 merely because no replicate reached that far.

    One seed a cell with blocks chosen from the data (:func:`choose_blocks`): the interval
    is at least point ± the larger of t_df(q) sd (sd the replicates' standard deviation,
    df their ``block_dof``) and t_df(q) sqrt(W) (W the walk terms' variance, df their
    Welch-Satterthwaite degrees of freedom), and the p-value never below that t's.
    """
    if not found.seed_terms and (found.walk_terms or math.isfinite(found.block_dof)):
        floored = _decide_floored(found, level)
        if floored is not None:
            return floored
    terms = found.seed_terms
    seed_variance = sum(v for v, _ in terms)
    replicates = found.replicates
    dof, widening = math.inf, 1.0
    if seed_variance > 0 and math.isfinite(found.point) and np.all(np.isfinite(replicates)):
        shared = found.shared_variance if math.isfinite(found.shared_variance) else 0.0
        total = shared + seed_variance
        dof = total**2 / sum(v**2 / d for v, d in terms)
        q = (1 + level) / 2
        t = float(stdtrit(dof, q))
        low, high = percentile_interval(replicates, level)
        half = (high - low) / 2
        widening = t / float(ndtri(q))
        if half > 0:
            widening = max(widening, t * math.sqrt(total) / half)
        replicates = found.point + widening * (replicates - found.point)
        # The far tail Holm reads is empty in the replicates (a mean of resampled seeds
        # never leaves their range): the p-value is never below Welch's from the same V.
        welch = 2 * float(stdtr(dof, -abs(found.point) / math.sqrt(total)))
        low, high = percentile_interval(replicates, level)
        return Decision(low, high, max(two_sided_p_value(replicates), welch), dof, widening)
    low, high = percentile_interval(replicates, level)
    return Decision(low, high, two_sided_p_value(replicates), dof, widening)


def _decide_floored(found: Replicates, level: float) -> Decision | None:
    """:func:`decide` of a one-seed comparison with blocks chosen from the data; None when
    the point or a replicate is infinite (the percentile interval alone)."""
    replicates = found.replicates
    point = found.point
    if not (math.isfinite(point) and np.all(np.isfinite(replicates))):
        return None
    q = (1 + level) / 2
    spread = float(np.std(replicates))
    options = [(float(stdtrit(found.block_dof, q)) * spread, found.block_dof, spread)]
    if found.walk_terms:
        variance = sum(v for v, _ in found.walk_terms)
        if variance > 0:
            dof = variance**2 / sum(v**2 / d for v, d in found.walk_terms)
            options.append((float(stdtrit(dof, q)) * math.sqrt(variance), dof, variance**0.5))
    half, dof, scale = max(options)
    low, high = percentile_interval(replicates, level)
    widening = 1.0
    if (high - low) / 2 > 0 and half > (high - low) / 2:
        widening = half / ((high - low) / 2)
        replicates = point + widening * (replicates - point)
        low, high = percentile_interval(replicates, level)
    low, high = min(low, point - half), max(high, point + half)
    p_value = two_sided_p_value(replicates)
    if scale > 0:
        p_value = max(p_value, 2 * float(stdtr(dof, -abs(point) / scale)))
    elif point != 0:
        p_value = 0.0
    return Decision(low, high, p_value, dof, widening)


def pair_replicates(
    a: QueryErrors,
    b: QueryErrors,
    block: Block,
    resamples: int,
    seed: Sequence[int],
    shared: _Resamples | None = None,
    at_least: Sequence[int] = (),
) -> tuple[Replicates, Replicates] | None:
    """The (translation, rotation) replicates of b - a, one set of query and seed draws
    for both metrics (stream ``seed``; through ``shared`` when the comparisons of a table
    share them); None when the two were not scored on the same queries. With
    :data:`AUTO`, ``at_least``: per walk, the shortest block (a row's longest choice, so
    that its comparisons share one set of draws: :func:`row_blocks`)."""
    b = b.aligned_to(a.queries)
    if b is None or not len(a.queries):
        return None
    shared = shared or _Resamples()
    if block == AUTO:
        blocks, correlations = choose_blocks(a, b)
        if at_least:
            blocks = tuple(max(x, y) for x, y in zip(blocks, at_least, strict=True))
    else:
        blocks, correlations = (int(block),) * len(_walks(a.sequences)), ()
    key = (a.sequences, blocks, resamples, tuple(seed))
    idx, counts, draws_a, draws_b = shared.draws(key, (len(a.seeds), len(b.seeds)))
    one_seed = len(a.seeds) == len(b.seeds) == 1
    pairs = ((a.errors, b.errors), (a.rotation_errors, b.rotation_errors))
    return tuple(
        _from_medians(
            x,
            y,
            shared.medians(x, key, idx, counts),
            shared.medians(y, key, idx, counts),
            draws_a,
            draws_b,
            _floor(x, y, a.sequences, blocks, correlation)
            if one_seed and correlation is not None
            else None,
            blocks,
        )
        for (x, y), correlation in zip(pairs, correlations or (None, None), strict=True)
    )


def _paired(
    found: tuple[Replicates, Replicates], level: float, block: Block, seeds: tuple[int, int]
) -> PairedDifference:
    translation, rotation = found
    t, r = decide(translation, level), decide(rotation, level)
    return PairedDifference(
        difference_m=translation.point,
        low_m=t.low,
        high_m=t.high,
        level=level,
        block=block,
        resamples=len(translation.replicates),
        rotation_difference_deg=rotation.point,
        rotation_low_deg=r.low,
        rotation_high_deg=r.high,
        p_translation=t.p_value,
        p_rotation=r.p_value,
        seeds_a=seeds[0],
        seeds_b=seeds[1],
        blocks=translation.blocks,
    )


def paired_difference(
    a: QueryErrors,
    b: QueryErrors,
    *,
    block: Block = DEFAULT_BLOCK,
    resamples: int = RESAMPLES,
    level: float = LEVEL,
    seed: int = BOOTSTRAP_SEED,
    shared: _Resamples | None = None,
    at_least: Sequence[int] = (),
) -> PairedDifference | None:
    """The paired hierarchical bootstrap of ``median(b) - median(a)`` on shared queries,
    translation and rotation (the rule: the module docstring); ``shared``: the draws and
    medians of the other comparisons of a table (:func:`mark_within_noise`), reused.

    Each replicate draws one set of query indices (:func:`locbench.bootstrap.block_indices`)
    and applies it to both cells, both metrics and every seed, so what the two cells share
    (the same hard and easy frames) cancels in the difference; and it draws each cell's
    seeds with replacement (:func:`locbench.bootstrap.seed_indices`), independently per
    cell, so the spread of the training runs enters too. Returns None when the two cells
    were not scored on the same queries.
    """
    found = pair_replicates(a, b, block, resamples, (seed, 0), shared, at_least)
    if found is None:
        return None
    return _paired(found, level, block, (len(a.seeds), len(b.seeds)))


def _mean_over_scenes(found: Sequence[Replicates]) -> Replicates:
    """The Average's replicates: per replicate the mean over scenes (drawn independently)."""
    with np.errstate(invalid="ignore"):
        # inf in one scene and -inf in another: no defined difference, counted as none.
        point = np.nan_to_num(
            np.mean([f.point for f in found]), nan=0.0, posinf=np.inf, neginf=-np.inf
        )
        replicates = np.mean([f.replicates for f in found], axis=0)
        queries = np.mean([f.query_replicates for f in found], axis=0)
    scenes = len(found)
    return Replicates(
        point=float(point),
        replicates=np.where(np.isnan(replicates), 0.0, replicates),
        query_replicates=np.where(np.isnan(queries), 0.0, queries),
        shared_variance=sum(f.shared_variance for f in found) / scenes**2,
        # The mean over K scenes scales every variance by 1 / K^2; the df are unchanged.
        seed_terms=tuple((v / scenes**2, d) for f in found for v, d in f.seed_terms),
        block_dof=min(f.block_dof for f in found),
        walk_terms=tuple((v / scenes**2, d) for f in found for v, d in f.walk_terms),
        blocks=tuple(b for f in found for b in f.blocks),
    )


def average_paired_difference(
    pairs: Sequence[tuple[QueryErrors, QueryErrors]],
    *,
    block: Block = DEFAULT_BLOCK,
    resamples: int = RESAMPLES,
    level: float = LEVEL,
    seed: int = BOOTSTRAP_SEED,
    shared: _Resamples | None = None,
    at_least: Sequence[Sequence[int]] = (),
) -> PairedDifference | None:
    """The paired bootstrap of the Average row's differences: per replicate, the mean over
    scenes of each scene's ``median(b) - median(a)`` (scenes resampled independently, as
    their queries and seeds are). ``pairs``: one (a, b) per scene; None when a pair cannot
    be paired or there is none. ``seeds_a``, ``seeds_b``: the fewest over the scenes.
    ``shared``, ``at_least`` (one per scene): as :func:`paired_difference`'s."""
    # Scene k draws from stream (seed, k): the scenes' resamples are independent.
    found = [
        pair_replicates(a, b, block, resamples, (seed, k), shared, at_least[k] if at_least else ())
        for k, (a, b) in enumerate(pairs)
    ]
    if not found or any(f is None for f in found):
        return None
    translation = _mean_over_scenes([f[0] for f in found])
    rotation = _mean_over_scenes([f[1] for f in found])
    seeds = (min(len(a.seeds) for a, _ in pairs), min(len(b.seeds) for _, b in pairs))
    return _paired((translation, rotation), level, block, seeds)


# --- the paper table's cells --------------------------------------------------------------


@dataclass(frozen=True)
class RowIdentity:
    """What names one (scene or Average, localizer) row of a table, and how complete it is.

    Attributes:
        status: ``done``, ``partial`` (some seeds or scenes have no result), ``failed``
            or ``missing``.
        seeds, seeds_done: seeds planned and finished (Average: the fewest of its scenes).
        scenes, scenes_done: 1 and whether it has a result (Average: scenes, with one).
    """

    dataset: str
    scene: str
    localizer: str
    status: str
    seeds: int
    seeds_done: int
    scenes: int
    scenes_done: int

    def fields(self) -> dict[str, Any]:
        """The identity's fields by name (to build a :class:`Cell` or :class:`DetailRow`)."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(RowIdentity)}


@dataclass(frozen=True)
class Cell(RowIdentity):
    """One (scene or Average, localizer) cell of the paper table (its identity first).

    Attributes:
        median_translation_m, median_rotation_deg: mean over seeds of the medians
            over all queries (Average: mean over scenes).
        median_translation_std_m, median_rotation_std_deg: their spread across seeds.
        localized_fraction: mean over seeds (and scenes).
        difference: the paired bootstrap of this cell's median errors minus the row's
            best one's (:func:`paired_difference`: translation m, rotation °, both 95%
            intervals; the flat files' ``difference_*`` columns, :data:`DIFFERENCE_COLUMNS`);
            None for the best cell and for cells not compared.
        mark: ``best``, ``within_noise`` (both intervals contain 0) or empty
            (:func:`mark_within_noise`).
    """

    median_translation_m: float
    median_translation_std_m: float
    median_rotation_deg: float
    median_rotation_std_deg: float
    localized_fraction: float
    difference: PairedDifference | None = None
    mark: str = ""
    units: str = METRES


# The flat files' columns (table.csv, details.csv) of a row's ``difference`` to its
# row's best, in order, and the PairedDifference field each holds (nan without one).
DIFFERENCE_COLUMNS = {
    "difference_to_best_m": "difference_m",
    "difference_low_m": "low_m",
    "difference_high_m": "high_m",
    "difference_rotation_to_best_deg": "rotation_difference_deg",
    "difference_rotation_low_deg": "rotation_low_deg",
    "difference_rotation_high_deg": "rotation_high_deg",
}


def flat_columns(row_type: type) -> list[str]:
    """The flat files' column names of a :class:`Cell` or :class:`DetailRow` type: its
    fields in order, ``difference`` spread over :data:`DIFFERENCE_COLUMNS`."""
    names: list[str] = []
    for f in dataclasses.fields(row_type):
        names += list(DIFFERENCE_COLUMNS) if f.name == "difference" else [f.name]
    return names


def flat_fields(row: Any) -> dict[str, Any]:
    """A :class:`Cell`'s or :class:`DetailRow`'s values by :func:`flat_columns` name."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(row):
        value = getattr(row, f.name)
        if f.name == "difference":
            out.update(
                {c: math.nan if value is None else getattr(value, name)
                 for c, name in DIFFERENCE_COLUMNS.items()}
            )  # fmt: skip
        else:
            out[f.name] = value
    return out


CELL_COLUMNS = flat_columns(Cell)


@dataclass(frozen=True)
class Summary:
    """The paper table's cells of one job set, scene-major (Average last), then localizer."""

    job_set: JobSet
    cells: tuple[Cell, ...]

    def cell(self, scene: str, localizer: str) -> Cell | None:
        for cell in self.cells:
            if cell.scene == scene and cell.localizer == localizer:
                return cell
        return None

    def to_frame(self) -> pd.DataFrame:
        """One row per cell, a column per field (the rows of ``table.csv``)."""
        return pd.DataFrame([flat_fields(c) for c in self.cells], columns=CELL_COLUMNS)


def _identity(
    job_set: JobSet, scene: str, localizer: str, n_seeds: int, n_jobs: int, n_done: int
) -> RowIdentity:
    """One (scene, localizer) row's identity and how many of its seeds finished."""
    return RowIdentity(
        job_set.dataset,
        scene,
        localizer,
        _status(n_done, n_seeds, n_jobs),
        n_seeds,
        n_done,
        scenes=1,
        scenes_done=int(n_done > 0),
    )


def _average_identity(
    job_set: JobSet, localizer: str, n_seeds: int, scene_rows: Sequence[RowIdentity]
) -> RowIdentity:
    """The Average row's identity over one localizer's scene rows."""
    with_values = [r for r in scene_rows if r.scenes_done]
    return RowIdentity(
        job_set.dataset,
        AVERAGE,
        localizer,
        _average_status(scene_rows),
        n_seeds,
        min((r.seeds_done for r in with_values), default=0),
        scenes=len(job_set.scenes),
        scenes_done=len(with_values),
    )


CellErrors = Mapping[tuple[str, str], QueryErrors]  # (scene, localizer) -> its errors


def summarize(
    metrics: pd.DataFrame,
    job_set: JobSet,
    errors: CellErrors | None = None,
    *,
    block: Block = DEFAULT_BLOCK,
) -> Summary:
    """The paper table's cells (see the module docstring), marked by
    :func:`mark_within_noise` from the cells' per-query ``errors`` (without them, or
    when a contender's errors do not cover the seeds its cell averages, a row is not
    marked); ``block``: the moving-block length in frames, or :data:`AUTO`."""
    n_seeds = max(len(job_set.seeds), 1)
    cells: list[Cell] = []
    usable: dict[tuple[str, str], QueryErrors] = {}
    for localizer in job_set.localizers:
        scene_cells = []
        per_seed: dict[int, list[tuple[float, float]]] = {}
        for scene in job_set.scenes:
            jobs = _cell_jobs(metrics, job_set.dataset, scene, localizer)
            done = _done(jobs)
            for seed, t, r in zip(done["seed"], done[_T], done[_R], strict=True):
                per_seed.setdefault(int(seed), []).append((float(t), float(r)))
            found = (errors or {}).get((scene, localizer))
            # The marks must judge the numbers shown: the errors of exactly the cell's seeds.
            if found is not None and set(found.seeds) == {int(s) for s in done["seed"]}:
                usable[(scene, localizer)] = found
            some = bool(len(done))
            scene_cells.append(
                Cell(
                    **_identity(job_set, scene, localizer, n_seeds, len(jobs), len(done)).fields(),
                    median_translation_m=mean(done[_T]) if some else math.nan,
                    median_translation_std_m=std(done[_T]) if some else math.nan,
                    median_rotation_deg=mean(done[_R]) if some else math.nan,
                    median_rotation_std_deg=std(done[_R]) if some else math.nan,
                    localized_fraction=mean(done[_FRACTION]) if some else math.nan,
                    units=job_set.unit(scene),
                )
            )
        cells.extend(scene_cells)
        if not job_set.table_unit:  # metres and model units: no Average may pool them
            continue
        with_values = [c for c in scene_cells if c.scenes_done]
        identity = _average_identity(job_set, localizer, n_seeds, scene_cells)
        # The spread of the Average is that of the per-seed averages, so each seed must
        # cover every scene; otherwise it is left out rather than mixing scene subsets.
        done_all = identity.status == "done"
        averages = [np.mean(v, axis=0) for v in per_seed.values()] if done_all else []
        cells.append(
            Cell(
                **identity.fields(),
                median_translation_m=mean(c.median_translation_m for c in with_values),
                median_translation_std_m=std(a[0] for a in averages),
                median_rotation_deg=mean(c.median_rotation_deg for c in with_values),
                median_rotation_std_deg=std(a[1] for a in averages),
                localized_fraction=mean(c.localized_fraction for c in with_values),
                units=job_set.unit(AVERAGE),
            )
        )
    marked = mark_within_noise(_scene_major(cells, job_set), usable, block=block)
    return Summary(job_set, tuple(marked))


def _row_at_least(
    cells: Sequence[Cell],
    row: str,
    best: int,
    contenders: Sequence[int],
    scenes: Sequence[str],
    errors: CellErrors,
) -> dict[str, Any]:
    """The blocks a row's comparisons share (:func:`row_blocks`): ``{row: lengths}``, or
    for the Average ``{AVERAGE: [lengths of each scene]}``; empty where a contender's
    errors are missing (the row is not marked then)."""
    a = cells[best].localizer
    others = [cells[i].localizer for i in contenders if i != best]
    if row != AVERAGE:
        pairs = [(errors.get((row, a)), errors.get((row, b))) for b in others]
        if any(x is None or y is None for x, y in pairs):
            return {}
        return {row: row_blocks(pairs)}
    per_scene = []
    for scene in scenes:
        pairs = [(errors.get((scene, a)), errors.get((scene, b))) for b in others]
        if any(x is None or y is None for x, y in pairs):
            return {}
        per_scene.append(row_blocks(pairs))
    return {AVERAGE: per_scene}


def _contender(cell: Cell) -> bool:
    """A cell that can be best: a result (not failed or missing), a finite median, and for
    Average every scene."""
    if cell.status not in ("done", "partial") or not math.isfinite(cell.median_translation_m):
        return False
    return cell.scene != AVERAGE or cell.scenes_done == cell.scenes


def row_blocks(pairs: Sequence[tuple[QueryErrors, QueryErrors]]) -> tuple[int, ...]:
    """Per walk, the longest block :func:`choose_blocks` picks for any of ``pairs`` (a
    row's best against each contender, the same queries): the row's comparisons then
    share one set of query draws and the best cell's medians under them, and none is
    cut finer than its own data ask."""
    aligned = [(a, b.aligned_to(a.queries)) for a, b in pairs]
    chosen = [choose_blocks(a, b)[0] for a, b in aligned if b is not None and len(a.queries)]
    return tuple(max(lengths) for lengths in zip(*chosen, strict=True)) if chosen else ()


def mark_within_noise(
    cells: Sequence[Cell], errors: CellErrors, *, block: Block = DEFAULT_BLOCK
) -> list[Cell]:
    """``cells`` with ``mark`` set per scene (and Average): ``best`` and ``within_noise``.

    Best: the lowest median translation error among the contenders (ties: lower
    rotation error, then order in ``cells``). Within noise: a contender whose paired
    bootstrap 95% intervals of the differences to the best (:func:`paired_difference`;
    Average: :func:`average_paired_difference` over the scenes of ``cells``), of the
    median translation and of the median rotation error, both contain 0. Each mark is
    per cell, at its interval's own level: marks describe a table, so no correction
    for the many cells of a table is made (a study's findings are: :func:`holm`).
    A row is marked only with two contenders or more, and not at all when a contender
    has no per-query ``errors`` or cannot be paired with the best (nothing to judge
    noise by). Failed cells and inf medians are never contenders.
    """
    out = [dataclasses.replace(c, mark="") for c in cells]
    scenes = [s for s in ordered_unique(c.scene for c in out) if s != AVERAGE]
    shared = _Resamples()
    for row in ordered_unique(c.scene for c in out):
        contenders = [i for i, c in enumerate(out) if c.scene == row and _contender(c)]
        if len(contenders) < 2:
            continue
        best = min(
            contenders,
            key=lambda i: (out[i].median_translation_m, out[i].median_rotation_deg, i),
        )
        at_least = {}
        if block == AUTO:
            at_least = _row_at_least(out, row, best, contenders, scenes, errors)
        differences = {}
        for i in contenders:
            if i == best:
                continue
            a, b = out[best].localizer, out[i].localizer
            if row == AVERAGE:
                pairs = [(errors.get((s, a)), errors.get((s, b))) for s in scenes]
                missing = any(x is None or y is None for x, y in pairs)
                found = (
                    None
                    if missing
                    else average_paired_difference(
                        pairs, block=block, shared=shared, at_least=at_least.get(AVERAGE, ())
                    )
                )
            elif (row, a) in errors and (row, b) in errors:
                found = paired_difference(
                    errors[(row, a)],
                    errors[(row, b)],
                    block=block,
                    shared=shared,
                    at_least=at_least.get(row, ()),
                )
            else:
                found = None
            if found is None:
                break
            differences[i] = found
        else:
            out[best] = dataclasses.replace(out[best], mark=BEST)
            for i, found in differences.items():
                out[i] = dataclasses.replace(
                    out[i],
                    # separated: the translation or the rotation interval excludes 0
                    mark="" if found.separated else WITHIN_NOISE,
                    difference=found,
                )
    return out


def mean_over_scenes(values: Mapping[str, tuple[float, float]], scenes: Sequence[str]):
    """(mean translation, mean rotation) over ``scenes`` of ``values`` (scene -> pair),
    nan when a scene has none (e.g. a published column's Average)."""
    if not scenes or any(scene not in values for scene in scenes):
        return math.nan, math.nan
    return mean(values[s][0] for s in scenes), mean(values[s][1] for s in scenes)


# --- the wide table's rows ----------------------------------------------------------------


@dataclass(frozen=True)
class DetailRow(RowIdentity):
    """One (scene or Average, localizer) row of the wide table (its identity first).

    Every value is the mean over the job's successful seeds, except the bootstrap 95%
    interval bounds of the all-queries medians: with several seeds they are the lowest
    lower and the highest upper bound over the seeds (the noise interval). Average rows
    are the mean over the scenes that have a result (``scenes_done`` says how many).
    ``recall``: (threshold, fraction of all queries) pairs; ``median_time_ms`` per frame.

    ``difference`` and ``mark``: the paper table's cell's (:class:`Cell`): the paired
    bootstrap of the difference to the row's best; None (and no mark) for the best cell,
    cells not compared, or without a :class:`Summary`. ``seed_medians``: (seed, median
    translation m, median rotation °) of each successful seed in seed order (Average:
    the mean over scenes, for the seeds with a result in every scene).
    """

    localized_fraction: float
    median_translation_m: float
    median_rotation_deg: float
    median_translation_ci_low_m: float
    median_translation_ci_high_m: float
    median_rotation_ci_low_deg: float
    median_rotation_ci_high_deg: float
    median_translation_localized_m: float
    median_rotation_localized_deg: float
    recall: tuple[tuple[Threshold, float], ...]
    median_time_ms: float
    fit_s: float
    difference: PairedDifference | None = None
    mark: str = ""
    seed_medians: tuple[tuple[int, float, float], ...] = ()
    units: str = METRES


def seed_median_columns(seed: int) -> tuple[str, str]:
    """details.csv's columns of one seed's medians: ``median_translation_m_seed<k>``,
    ``median_rotation_deg_seed<k>``."""
    return f"{_T}_seed{seed}", f"{_R}_seed{seed}"


@dataclass(frozen=True)
class Details:
    """The wide table's rows of one job set (scene-major) and the thresholds they recall."""

    job_set: JobSet
    thresholds: tuple[Threshold, ...]
    rows: tuple[DetailRow, ...]

    def to_frame(self) -> pd.DataFrame:
        """One row per (scene, localizer), recall as ``recall_<t>m_<r>deg`` columns, each
        planned seed's medians as :func:`seed_median_columns` (nan where it has none; the
        rows of ``details.csv``)."""
        nested = ("recall", "seed_medians")
        columns = [c for c in flat_columns(DetailRow) if c not in nested]
        at = columns.index("median_time_ms")
        columns[at:at] = [t.key for t in self.thresholds]
        columns += [c for seed in self.job_set.seeds for c in seed_median_columns(seed)]
        records = []
        for row in self.rows:
            flat = flat_fields(row)
            record = {k: flat[k] for k in columns if k in flat}
            record.update({t.key: value for t, value in row.recall})
            for seed, t, r in row.seed_medians:
                record.update(zip(seed_median_columns(seed), (t, r), strict=True))
            records.append(record)
        return pd.DataFrame(records, columns=columns)


_VALUE_COLUMNS = (_FRACTION, _T, _R, *_CI_COLUMNS, *_LOCALIZED_COLUMNS)
_TIME_COLUMNS = ("median_time_ms", "fit_s")


def details(
    metrics: pd.DataFrame,
    job_set: JobSet,
    thresholds: Sequence[Threshold] | None = None,
    summary: Summary | None = None,
) -> Details:
    """The wide table's numbers (see :class:`DetailRow`) with recall at ``thresholds``
    (default: :func:`recall_thresholds`, the three defaults; none of them for a job set
    whose scenes are all in model units); ``summary``
    (:func:`summarize` of the same job set) gives each row's difference to the best."""
    if thresholds is None:
        thresholds = recall_thresholds()
    if not job_set.any_metric:  # metres mean nothing in model units
        thresholds = [t for t in thresholds if t.pair() not in DEFAULT_THRESHOLDS]
    thresholds = tuple(thresholds)
    columns = [*_VALUE_COLUMNS, *(t.key for t in thresholds), *_TIME_COLUMNS]
    n_seeds = max(len(job_set.seeds), 1)
    rows: list[DetailRow] = []

    def row_of(
        identity: RowIdentity,
        values: dict[str, float],
        seed_medians: Mapping[int, tuple[float, float]],
    ) -> DetailRow:
        recall = tuple((t, values[t.key]) for t in thresholds)
        plain = {c: values[c] for c in (*_VALUE_COLUMNS, *_TIME_COLUMNS)}
        cell = summary.cell(identity.scene, identity.localizer) if summary else None
        compared = {"difference": cell.difference, "mark": cell.mark} if cell else {}
        per_seed = tuple((seed, *seed_medians[seed]) for seed in sorted(seed_medians))
        return DetailRow(
            **identity.fields(),
            **plain,
            recall=recall,
            **compared,
            seed_medians=per_seed,
            units=job_set.unit(identity.scene),
        )

    for localizer in job_set.localizers:
        scene_rows, with_values = [], []
        # seed -> scene -> (median translation, median rotation) of its finished jobs
        by_seed: dict[int, dict[str, tuple[float, float]]] = {}
        for scene in job_set.scenes:
            jobs = _cell_jobs(metrics, job_set.dataset, scene, localizer)
            done = _done(jobs)
            seed_medians = {
                int(seed): (float(t), float(r))
                for seed, t, r in zip(done["seed"], done[_T], done[_R], strict=True)
            } if len(done) else {}  # fmt: skip
            for seed, pair in seed_medians.items():
                by_seed.setdefault(seed, {})[scene] = pair
            identity = _identity(job_set, scene, localizer, n_seeds, len(jobs), len(done))
            values = {
                c: mean(done[c]) if c in done.columns and len(done) else math.nan for c in columns
            }
            # Interval bounds are not averaged over seeds but joined: the noise interval.
            for low, high in (_CI_COLUMNS[:2], _CI_COLUMNS[2:]):
                values[low] = _extreme(done, low, np.min)
                values[high] = _extreme(done, high, np.max)
            scene_rows.append(row_of(identity, values, seed_medians))
            if identity.scenes_done:
                with_values.append(values)
        rows.extend(scene_rows)
        if not job_set.table_unit:  # metres and model units: no Average may pool them
            continue
        identity = _average_identity(job_set, localizer, n_seeds, scene_rows)
        # A seed's Average only over every scene, as the paper table's spread is.
        averages = {
            seed: mean_over_scenes(pairs, job_set.scenes) for seed, pairs in by_seed.items()
        }
        averages = {seed: pair for seed, pair in averages.items() if not math.isnan(pair[0])}
        values = {c: mean(v[c] for v in with_values) for c in columns}
        rows.append(row_of(identity, values, averages))
    return Details(job_set, thresholds, tuple(_scene_major(rows, job_set)))


# --- a family of findings -----------------------------------------------------------------


def holm(p_values: Sequence[float], alpha: float = 0.05) -> list[bool]:
    """Holm's step-down correction: which of a family of comparisons are rejected (the
    difference is a finding) at family-wise error rate ``alpha``.

    The p-values are taken in increasing order p_(1) <= ... <= p_(m); p_(k) is rejected
    when p_(j) <= alpha / (m - j + 1) for every j <= k, so the first one that fails stops
    the rest (Holm 1979, Scand. J. Statist. 6:65). Ties pass or fail together (the later
    of two equal p-values has the looser threshold). A nan p-value (a comparison that
    could not be made) is never rejected but still counts in m: the family is what a
    study states, not what it could decide.

    Args:
        p_values: (m,) p-values in [0, 1], or nan.
        alpha: the family-wise error rate.

    Returns:
        (m,) booleans in the order of ``p_values``.
    """
    p = np.asarray(list(p_values), dtype=np.float64)
    m = len(p)
    rejected = [False] * m
    order = np.argsort(np.where(np.isnan(p), np.inf, p), kind="stable")
    for j, i in enumerate(order):
        if not p[i] <= alpha / (m - j):  # nan compares False: never rejected
            break
        rejected[int(i)] = True
    return rejected
