"""Statistics of a run across seeds and scenes, apart from their presentation. No I/O.

From the metrics table (``metrics.csv``: one row per job) this module computes what
the tables, studies and plots show, as typed values: :func:`summarize` (the paper
table's cells, a :class:`Summary`) and :func:`details` (the wide table's rows).
:mod:`locbench.report.tables` formats them; nothing here imports :mod:`locbench.report`.

Per (scene, localizer) cell: the mean over the job's successful seeds of the medians
over all queries (failures count as inf m / 180°), their sample standard deviation
across seeds (nan with one seed), and the mean localized fraction. ``Average``: the
mean over scenes of those per-scene values (the paper's convention, not a median
over all queries pooled); its standard deviation is that of the per-seed averages,
given only when every scene has every seed.

Within-noise marking (:func:`mark_within_noise`). Per row (scene or Average) the
localizer with the lowest median translation error is marked best, and every other
localizer is marked within noise (≈) when the paired bootstrap 95% interval of its
difference to the best contains 0 (:func:`paired_difference`): both cells are
resampled at the same query indices, in moving blocks of consecutive frames within
each test sequence (``block`` frames, default :data:`DEFAULT_BLOCK`), and a cell's
median is the mean over its seeds of the per-seed medians, so the interval covers the
test sample and the seeds' medians enter as measured. The Average row's interval
averages the per-scene differences inside each replicate and is made only when both
cells have a result in every scene. Failed cells and inf medians never take part, and
a row with a contender whose per-query errors are unknown is not marked. Why not
the overlap of two cells' intervals: it marks real differences as noise (the overlap
of two 95% intervals is a far stricter test than 5%, more so as intervals joined over
seeds widen), ignores that both cells are scored on the same queries, and an i.i.d.
bootstrap ignores that consecutive frames are correlated.

Recall thresholds are data (:class:`Threshold`): the three defaults plus those a run
records in ``run.json`` (:func:`recall_thresholds`).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from locbench.bootstrap import block_indices, percentile_interval
from locbench.metrics import DEFAULT_THRESHOLDS, recall_key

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
    """

    dataset: str
    scenes: tuple[str, ...]
    localizers: tuple[str, ...]
    seeds: tuple[int, ...]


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
        sets.append(JobSet(str(dataset), tuple(scenes), tuple(localizers), tuple(seeds)))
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


DEFAULT_BLOCK = 10  # frames per moving block (``--block``)
RESAMPLES = 2000  # bootstrap replicates of every paired comparison
LEVEL = 0.95  # coverage of the interval that decides ≈
BOOTSTRAP_SEED = 0  # the replicates are reproducible from it


@dataclass(frozen=True, eq=False)
class QueryErrors:
    """Per-query translation errors of one cell's seeds, the queries in test order.

    Attributes:
        queries: (N,) query names (a predictions table's ``frame``); the key that pairs
            two cells' errors.
        sequences: (N,) the test sequence of each query; a sequence's queries are
            consecutive frames, in frame order.
        seeds: the seeds, one row of ``errors`` each.
        errors: (S, N) translation errors in metres; a failed query is inf.
    """

    queries: tuple[str, ...]
    sequences: tuple[str, ...]
    seeds: tuple[int, ...]
    errors: np.ndarray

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
        return QueryErrors(tuple(queries), sequences, self.seeds, self.errors[:, order])


def query_errors(frames: Mapping[int, pd.DataFrame]) -> QueryErrors:
    """One cell's :class:`QueryErrors` from its seeds' predictions tables.

    Args:
        frames: seed -> predictions table (``sequence``, ``frame``, ``localized``,
            ``translation_error_m``; one row per test frame, in test order). The first
            seed's table gives the query order; the others are aligned to it by frame
            name, and a query a seed's table lacks counts as a failure.
    """
    seeds = sorted(frames)
    if not seeds:
        raise ValueError("query_errors needs at least one seed's predictions")
    first = frames[seeds[0]]
    queries = tuple(str(q) for q in first["frame"])
    rows = []
    for seed in seeds:
        frame = frames[seed]
        # A query not localized is a failure (inf m) whatever its stored error says.
        errors = np.where(
            frame["localized"].to_numpy(dtype=bool),
            frame["translation_error_m"].to_numpy(dtype=np.float64),
            np.inf,
        )
        by_name = pd.Series(errors, index=[str(q) for q in frame["frame"]])
        by_name = by_name[~by_name.index.duplicated(keep="last")]
        rows.append(by_name.reindex(list(queries), fill_value=np.inf).to_numpy(np.float64))
    sequences = tuple(str(s) for s in first["sequence"])
    return QueryErrors(queries, sequences, tuple(int(s) for s in seeds), np.vstack(rows))


@dataclass(frozen=True)
class PairedDifference:
    """The paired bootstrap of ``b - a``, the difference of two cells' median translation
    errors (each the mean over its seeds of the per-seed medians), metres.

    Attributes:
        difference_m: the difference itself (inf when only b's median is inf, -inf when
            only a's is, 0 when both are).
        low_m, high_m: its percentile bootstrap interval (possibly infinite ends).
        level, block, resamples: how the interval was made.
    """

    difference_m: float
    low_m: float
    high_m: float
    level: float = LEVEL
    block: int = DEFAULT_BLOCK
    resamples: int = RESAMPLES

    @property
    def separated(self) -> bool:
        """Whether the interval excludes 0: the data tell the two cells apart."""
        return not (self.low_m <= 0.0 <= self.high_m)


def _mean_of_medians(errors: np.ndarray, idx: np.ndarray | None) -> np.ndarray | float:
    """Mean over seeds (rows of ``errors``, (S, N)) of the median over queries, for the
    original sample (``idx`` None: a float) or each replicate (``idx`` (R, N): (R,))."""
    if idx is None:
        return float(np.mean(np.median(errors, axis=1)))
    total = np.zeros(len(idx))
    for row in errors:  # seed by seed: (R, N) at a time, not (S, R, N)
        total += np.median(row[idx], axis=1)
    return total / len(errors)


def _difference(b: np.ndarray | float, a: np.ndarray | float) -> np.ndarray:
    """b - a, with two inf medians (both cells failed on most queries) not differing."""
    b, a = np.asarray(b, dtype=np.float64), np.asarray(a, dtype=np.float64)
    with np.errstate(invalid="ignore"):
        return np.where(a == b, 0.0, b - a)


def _replicates(
    a: QueryErrors, b: QueryErrors, block: int, resamples: int, seed: Sequence[int]
) -> tuple[float, np.ndarray] | None:
    """(b - a, its (R,) bootstrap replicates), both cells resampled at the same queries;
    None when the two were not scored on the same queries."""
    b = b.aligned_to(a.queries)
    if b is None or not len(a.queries):
        return None
    idx = block_indices(a.sequences, block, resamples, np.random.default_rng(list(seed)))
    point = float(_difference(_mean_of_medians(b.errors, None), _mean_of_medians(a.errors, None)))
    replicates = _difference(_mean_of_medians(b.errors, idx), _mean_of_medians(a.errors, idx))
    return point, replicates


def _interval(point: float, replicates: np.ndarray, level: float, block: int) -> PairedDifference:
    low, high = percentile_interval(replicates, level)
    return PairedDifference(point, low, high, level, block, len(replicates))


def paired_difference(
    a: QueryErrors,
    b: QueryErrors,
    *,
    block: int = DEFAULT_BLOCK,
    resamples: int = RESAMPLES,
    level: float = LEVEL,
    seed: int = BOOTSTRAP_SEED,
) -> PairedDifference | None:
    """The paired moving-block bootstrap of ``median(b) - median(a)`` on shared queries.

    Each replicate draws one set of query indices (:func:`locbench.bootstrap.block_indices`)
    and applies it to both cells and to every seed of each, so what the two cells share
    (the same hard and easy frames) cancels in the difference; a cell's median is the mean
    over its seeds of the per-seed medians, which is how seed-to-seed spread enters. Returns None
    when the two cells were not scored on the same queries.

    Why moving blocks: consecutive video frames are correlated (a localizer that is off
    at frame t is usually off at t + 1), so an i.i.d. bootstrap of frames treats N
    correlated errors as N independent ones and gives intervals that are too narrow.
    Blocks of ``block`` consecutive frames keep the correlation within a block; with
    blocks longer than the correlation length the interval is valid (Künsch 1989, Ann.
    Statist. 17:1217), and a block of 1 is the i.i.d. bootstrap within each sequence.
    """
    found = _replicates(a, b, block, resamples, (seed, 0))
    return None if found is None else _interval(*found, level, block)


def average_paired_difference(
    pairs: Sequence[tuple[QueryErrors, QueryErrors]],
    *,
    block: int = DEFAULT_BLOCK,
    resamples: int = RESAMPLES,
    level: float = LEVEL,
    seed: int = BOOTSTRAP_SEED,
) -> PairedDifference | None:
    """The paired bootstrap of the Average row's difference: per replicate, the mean over
    scenes of each scene's ``median(b) - median(a)`` (scenes resampled independently, as
    their queries are). ``pairs``: one (a, b) per scene; None when a pair cannot be paired
    or there is none."""
    # Scene k draws from stream (seed, k): the scenes' resamples are independent.
    found = [_replicates(a, b, block, resamples, (seed, k)) for k, (a, b) in enumerate(pairs)]
    if not found or any(f is None for f in found):
        return None
    with np.errstate(invalid="ignore"):
        # inf in one scene and -inf in another: no defined difference, counted as none.
        point = np.nan_to_num(
            np.mean([f[0] for f in found]), nan=0.0, posinf=np.inf, neginf=-np.inf
        )
        replicates = np.mean([f[1] for f in found], axis=0)
    replicates = np.where(np.isnan(replicates), 0.0, replicates)
    return _interval(float(point), replicates, level, block)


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
        difference_to_best_m, difference_low_m, difference_high_m: this cell's median
            translation error minus the row's best one's and the paired bootstrap 95%
            interval of that difference (:func:`paired_difference`); nan for the best
            cell and for cells not compared.
        difference_rotation_to_best_deg, difference_rotation_low_deg,
            difference_rotation_high_deg: the same for the median rotation error, degrees.
        mark: ``best``, ``within_noise`` (both intervals contain 0) or empty
            (:func:`mark_within_noise`).
    """

    median_translation_m: float
    median_translation_std_m: float
    median_rotation_deg: float
    median_rotation_std_deg: float
    localized_fraction: float
    difference_to_best_m: float = math.nan
    difference_low_m: float = math.nan
    difference_high_m: float = math.nan
    difference_rotation_to_best_deg: float = math.nan
    difference_rotation_low_deg: float = math.nan
    difference_rotation_high_deg: float = math.nan
    mark: str = ""


CELL_COLUMNS = [f.name for f in dataclasses.fields(Cell)]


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
        return pd.DataFrame([dataclasses.asdict(c) for c in self.cells], columns=CELL_COLUMNS)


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
    block: int = DEFAULT_BLOCK,
) -> Summary:
    """The paper table's cells (see the module docstring), marked by
    :func:`mark_within_noise` from the cells' per-query ``errors`` (without them, or
    when a contender's errors do not cover the seeds its cell averages, a row is not
    marked); ``block``: the moving-block length in frames."""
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
                )
            )
        cells.extend(scene_cells)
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
            )
        )
    marked = mark_within_noise(_scene_major(cells, job_set), usable, block=block)
    return Summary(job_set, tuple(marked))


def _contender(cell: Cell) -> bool:
    """A cell that can be best: a result (not failed or missing), a finite median, and for
    Average every scene."""
    if cell.status not in ("done", "partial") or not math.isfinite(cell.median_translation_m):
        return False
    return cell.scene != AVERAGE or cell.scenes_done == cell.scenes


def mark_within_noise(
    cells: Sequence[Cell], errors: CellErrors, *, block: int = DEFAULT_BLOCK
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
    for row in ordered_unique(c.scene for c in out):
        contenders = [i for i, c in enumerate(out) if c.scene == row and _contender(c)]
        if len(contenders) < 2:
            continue
        best = min(
            contenders,
            key=lambda i: (out[i].median_translation_m, out[i].median_rotation_deg, i),
        )
        differences = {}
        for i in contenders:
            if i == best:
                continue
            a, b = out[best].localizer, out[i].localizer
            if row == AVERAGE:
                pairs = [(errors.get((s, a)), errors.get((s, b))) for s in scenes]
                missing = any(x is None or y is None for x, y in pairs)
                found = None if missing else average_paired_difference(pairs, block=block)
            elif (row, a) in errors and (row, b) in errors:
                found = paired_difference(errors[(row, a)], errors[(row, b)], block=block)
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
                    difference_to_best_m=found.difference_m,
                    difference_low_m=found.low_m,
                    difference_high_m=found.high_m,
                    difference_rotation_to_best_deg=found.rotation_difference_deg,
                    difference_rotation_low_deg=found.rotation_low_deg,
                    difference_rotation_high_deg=found.rotation_high_deg,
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

    ``difference_*`` and ``mark``: the paper table's cell (:class:`Cell`): the difference
    to the row's best and its paired bootstrap 95% intervals, translation (m) and
    rotation (°); nan (and no mark) for the best cell, cells not compared, or without a
    :class:`Summary`. ``seed_medians``: (seed, median translation m, median rotation °)
    of each successful seed in seed order (Average: the mean over scenes, for the seeds
    with a result in every scene).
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
    difference_to_best_m: float = math.nan
    difference_low_m: float = math.nan
    difference_high_m: float = math.nan
    difference_rotation_to_best_deg: float = math.nan
    difference_rotation_low_deg: float = math.nan
    difference_rotation_high_deg: float = math.nan
    mark: str = ""
    seed_medians: tuple[tuple[int, float, float], ...] = ()


_DIFFERENCE_FIELDS = (
    "difference_to_best_m",
    "difference_low_m",
    "difference_high_m",
    "difference_rotation_to_best_deg",
    "difference_rotation_low_deg",
    "difference_rotation_high_deg",
    "mark",
)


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
        columns = [f.name for f in dataclasses.fields(DetailRow) if f.name not in nested]
        at = columns.index("median_time_ms")
        columns[at:at] = [t.key for t in self.thresholds]
        columns += [c for seed in self.job_set.seeds for c in seed_median_columns(seed)]
        records = []
        for row in self.rows:
            record = {k: getattr(row, k) for k in columns if hasattr(row, k)}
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
    (default: :func:`recall_thresholds`, the three defaults); ``summary``
    (:func:`summarize` of the same job set) gives each row's difference to the best."""
    thresholds = tuple(thresholds) if thresholds is not None else recall_thresholds()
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
        compared = {k: getattr(cell, k) for k in _DIFFERENCE_FIELDS} if cell else {}
        per_seed = tuple((seed, *seed_medians[seed]) for seed in sorted(seed_medians))
        return DetailRow(
            **identity.fields(), **plain, recall=recall, **compared, seed_medians=per_seed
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
