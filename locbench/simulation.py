"""The paired rule checked by simulation: simulated tables whose truth is known. Pure numpy.

Simulates pairs of cells (per-seed offsets, log-normal per-query errors correlated
along each sequence) and decides each comparison by
:func:`locbench.run_statistics.decide`, beside the queries-only rule.
:func:`seeds_for_power` reads the committed power table (``power.csv`` beside this
module, written by ``locbench bench statistics --write-power-table``). The model and
the rates: docs/methods/paired-rule.md, "The paired rule, checked by simulation".
"""

from __future__ import annotations

import csv
import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from locbench.bootstrap import percentile_interval
from locbench.run_statistics import (
    DEFAULT_BLOCK,
    LEVEL,
    Block,
    QueryErrors,
    decide,
    holm,
    pair_replicates,
)

POWER_TABLE = Path(__file__).with_name("power.csv")
POWER_COLUMNS = ("ratio", "seeds", "power", "stderr", "tables")


@dataclass(frozen=True)
class Conditions:
    """What a simulated table is made of (lengths in metres).

    Attributes:
        sequences, frames: test sequences per cell and frames per sequence.
        rho: AR(1) correlation of consecutive frames.
        median_m, scale_m, sigma: mu and m, sigma of the per-query error above.
        shared: w, the part of the per-query log-error variance that all seeds and both
            cells share (the test sample).
        seed_sigma_m: sigma_s, the spread of the training runs' offsets.
        block, resamples, level: the rule's moving-block length (frames, or chosen from
            the data: ``auto``), replicates and level.
    """

    sequences: int = 3
    frames: int = 67
    rho: float = 0.9
    median_m: float = 2.0
    scale_m: float = 0.5
    sigma: float = 0.8
    shared: float = 0.5
    seed_sigma_m: float = 1.0
    block: Block = DEFAULT_BLOCK
    resamples: int = 1000
    level: float = LEVEL

    @property
    def queries(self) -> int:
        return self.sequences * self.frames


@dataclass(frozen=True)
class Rate:
    """A fraction of ``n`` simulated tables and its Monte Carlo standard error."""

    rate: float
    stderr: float
    n: int

    @classmethod
    def of(cls, hits: Sequence[bool]) -> Rate:
        n = len(hits)
        p = float(np.mean(hits)) if n else math.nan
        return cls(p, math.sqrt(p * (1 - p) / n) if n else math.nan, n)


def _ar1(rng: np.random.Generator, shape: tuple[int, ...], frames: int, rho: float):
    """Unit-variance AR(1) series (*shape, frames), stationary from the first frame."""
    eps = rng.standard_normal((*shape, frames))
    out = np.empty_like(eps)
    out[..., 0] = eps[..., 0]
    innovation = math.sqrt(1 - rho**2)
    for t in range(1, frames):
        out[..., t] = rho * out[..., t - 1] + innovation * eps[..., t]
    return out


def simulate_pair(
    conditions: Conditions, seeds: tuple[int, int], shift_m: float, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray, tuple[str, ...]]:
    """Two cells' errors, (S_a, N) and (S_b, N) metres, and the (N,) sequence labels; cell
    b is worse by ``shift_m`` on every query."""
    c = conditions
    shared = _ar1(rng, (c.sequences,), c.frames, c.rho).reshape(-1)
    cells = []
    for n_seeds, shift in zip(seeds, (0.0, shift_m), strict=True):
        own = _ar1(rng, (n_seeds, c.sequences), c.frames, c.rho).reshape(n_seeds, -1)
        z = math.sqrt(c.shared) * shared + math.sqrt(1 - c.shared) * own
        offsets = c.seed_sigma_m * rng.standard_normal((n_seeds, 1))
        cells.append(c.median_m + shift + offsets + c.scale_m * np.exp(c.sigma * z))
    labels = tuple(f"s{k}" for k in range(c.sequences) for _ in range(c.frames))
    return cells[0], cells[1], labels


@dataclass(frozen=True)
class Verdict:
    """One simulated comparison: whether each rule separates (today's; the hierarchical
    replicates' percentile interval without the Welch widening; the rule), and the rule's
    p-value."""

    today: bool
    unwidened: bool
    new: bool
    p_value: float


def _cell(errors: np.ndarray, labels: tuple[str, ...]) -> QueryErrors:
    """A simulated cell as the rule reads one (rotation errors 0: translation decides)."""
    queries = tuple(f"q{i}" for i in range(len(labels)))
    seeds = tuple(range(len(errors)))
    return QueryErrors(queries, labels, seeds, errors, np.zeros_like(errors))


def compare(
    conditions: Conditions, seeds: tuple[int, int], shift_m: float, rng: np.random.Generator
) -> Verdict:
    """One simulated table's comparison of cell b against cell a by the rules, the
    replicates drawn as the tables draw them (:func:`locbench.run_statistics.pair_replicates`)
    from a stream of ``rng``'s."""
    a, b, labels = simulate_pair(conditions, seeds, shift_m, rng)
    stream = tuple(int(x) for x in rng.integers(0, 2**62, 2))
    found, _ = pair_replicates(
        _cell(a, labels), _cell(b, labels), conditions.block, conditions.resamples, stream
    )
    low, high = percentile_interval(found.query_replicates, conditions.level)
    plain_low, plain_high = percentile_interval(found.replicates, conditions.level)
    decision = decide(found, conditions.level)
    return Verdict(
        today=not (low <= 0.0 <= high),
        unwidened=not (plain_low <= 0.0 <= plain_high),
        new=not (decision.low <= 0.0 <= decision.high),
        p_value=decision.p_value,
    )


def _verdicts(
    conditions: Conditions, seeds: int, shift_m: float, tables: int, seed: int, case: int
) -> list[Verdict]:
    return [
        compare(conditions, (seeds, seeds), shift_m, np.random.default_rng([seed, case, t]))
        for t in range(tables)
    ]


@dataclass(frozen=True)
class FalseSeparation:
    """Both rules' false separation rates for two cells of one distribution."""

    seeds: int
    seed_sigma_m: float
    today: Rate
    unwidened: Rate
    new: Rate


def false_separation(
    conditions: Conditions, seeds: int, tables: int, seed: int = 0
) -> FalseSeparation:
    """How often each rule separates two cells of ``seeds`` seeds each that have the
    same distribution, over ``tables`` simulated tables."""
    case = 1000 + seeds + int(round(conditions.seed_sigma_m * 1000)) * 100
    verdicts = _verdicts(conditions, seeds, 0.0, tables, seed, case)
    return FalseSeparation(
        seeds,
        conditions.seed_sigma_m,
        Rate.of([v.today for v in verdicts]),
        Rate.of([v.unwidened for v in verdicts]),
        Rate.of([v.new for v in verdicts]),
    )


@dataclass(frozen=True)
class Power:
    """The rule's power when cell b is worse by ``ratio`` sigma_s on every query."""

    ratio: float
    seeds: int
    power: Rate


def power(conditions: Conditions, seeds: int, ratio: float, tables: int, seed: int = 0) -> Power:
    """How often the rule separates cells that differ by ``ratio`` * sigma_s."""
    case = 2000 + seeds + int(round(ratio * 100)) * 100
    shift = ratio * conditions.seed_sigma_m
    verdicts = _verdicts(conditions, seeds, shift, tables, seed, case)
    return Power(ratio, seeds, Rate.of([v.new for v in verdicts]))


ONE_SEED_RHOS = (0.0, 0.5, 0.9, 0.97)  # frame-to-frame correlations of the one-seed grid
ONE_SEED_FRAMES = (30, 67, 300)  # frames per test walk of the one-seed grid
POWER_SDS = 2.0  # the one-seed power's difference, in query-noise standard deviations
FORMER_BLOCK = 10  # the block length the rule used for every table before it chose one


def query_noise_sd(conditions: Conditions, draws: int = 1000, seed: int = 0) -> float:
    """The standard deviation, metres, of the difference of two one-seed cells' medians
    of one distribution without training noise: the query noise a one-seed table sees."""
    c = dataclasses.replace(conditions, seed_sigma_m=0.0)
    differences = []
    for k in range(draws):
        a, b, _ = simulate_pair(c, (1, 1), 0.0, np.random.default_rng([seed, 4000, k]))
        differences.append(float(np.median(b) - np.median(a)))
    return float(np.std(differences, ddof=1))


@dataclass(frozen=True)
class OneSeed:
    """One-seed cells without training noise at one (rho, frames): the rule's false
    separation, that of moving blocks of :data:`FORMER_BLOCK` frames, and the rule's power
    when cell b is worse by :data:`POWER_SDS` query-noise standard deviations."""

    rho: float
    frames: int
    query_sd_m: float
    false: Rate
    false_former: Rate
    power: Rate


def one_seed(conditions: Conditions, tables: int, seed: int = 0) -> OneSeed:
    """:class:`OneSeed` at ``conditions``' rho and frames (its sigma_s set to 0)."""
    c = dataclasses.replace(conditions, seed_sigma_m=0.0)
    former = dataclasses.replace(c, block=FORMER_BLOCK)
    sd = query_noise_sd(c, draws=max(100, 2 * tables), seed=seed)
    case = 5000 + int(round(c.rho * 100)) * 1000 + c.frames
    rules = [
        _verdicts(c, 1, 0.0, tables, seed, case),
        _verdicts(former, 1, 0.0, tables, seed, case),
        _verdicts(c, 1, POWER_SDS * sd, tables, seed, case + 1),
    ]
    false, false_former, power = (Rate.of([v.new for v in r]) for r in rules)
    return OneSeed(c.rho, c.frames, sd, false, false_former, power)


@dataclass(frozen=True)
class FamilyRate:
    """A study's family-wise false-finding rate under the null: the share of simulated
    studies with at least one separated comparison, without and with Holm."""

    comparisons: int
    seeds: int
    without_holm: Rate
    with_holm: Rate


def family_rate(
    conditions: Conditions, seeds: int, comparisons: int, studies: int, seed: int = 0
) -> FamilyRate:
    """A study of ``comparisons`` independent null comparisons (every pair of cells of one
    distribution), ``studies`` times; seq-length: 2 localizers x 4 T x 2 windowings = 16."""
    without, with_holm = [], []
    for study in range(studies):
        rng = np.random.default_rng([seed, 3000 + comparisons, study])
        verdicts = [compare(conditions, (seeds, seeds), 0.0, rng) for _ in range(comparisons)]
        without.append(any(v.new for v in verdicts))
        alpha = 1 - conditions.level
        with_holm.append(any(holm([v.p_value for v in verdicts], alpha)))
    return FamilyRate(comparisons, seeds, Rate.of(without), Rate.of(with_holm))


def write_power_table(rows: Sequence[Power], path: Path = POWER_TABLE) -> None:
    """The power table as CSV (:data:`POWER_COLUMNS`), read by :func:`seeds_for_power`."""
    with open(path, "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(POWER_COLUMNS)
        for row in rows:
            p = row.power
            writer.writerow([row.ratio, row.seeds, f"{p.rate:.4f}", f"{p.stderr:.4f}", p.n])


def read_power_table(path: Path = POWER_TABLE) -> list[Power]:
    """The rows :func:`write_power_table` wrote."""
    with open(path, newline="") as f:
        return [
            Power(
                float(r["ratio"]),
                int(r["seeds"]),
                Rate(float(r["power"]), float(r["stderr"]), int(r["tables"])),
            )
            for r in csv.DictReader(f)
        ]


def seeds_for_power(
    seed_spread_m: float, difference_m: float, power: float = 0.8, path: Path = POWER_TABLE
) -> int | None:
    """The fewest seeds per cell whose simulated power reaches ``power`` for a difference
    of ``difference_m`` between cells whose seeds' medians spread by ``seed_spread_m``
    (their standard deviation); None when no seed count in the table does.

    The table was simulated with :class:`Conditions`' defaults (sigma_s 1 m, query noise
    of the medians far smaller), so the measured spread stands for sigma_s; with query
    noise as large, more seeds are needed. The table is read at the largest tabulated
    ratio difference / spread not above the
    asked one (a smaller difference needs at least as many seeds); a ratio below the
    table's smallest gives None, and so does an unknown spread (nan or 0 with a nonzero
    difference gives the largest ratio).
    """
    if not (seed_spread_m >= 0 and math.isfinite(difference_m)):
        return None
    ratio = math.inf if seed_spread_m == 0 else abs(difference_m) / seed_spread_m
    rows = read_power_table(path)
    below = [r.ratio for r in rows if r.ratio <= ratio]
    if not below:
        return None
    at = max(below)
    enough = [r.seeds for r in rows if r.ratio == at and r.power.rate >= power]
    return min(enough) if enough else None
