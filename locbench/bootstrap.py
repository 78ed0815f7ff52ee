"""Bootstrap resampling, the suite's one implementation. Pure numpy, no I/O.

:func:`block_indices` draws moving-block bootstrap indices of queries in test order,
blocks kept within each test sequence; blocks of one frame are the i.i.d. bootstrap.
:func:`seed_indices` and :func:`resampled_seed_means` are the upper level of the
hierarchical bootstrap (a cell's training seeds drawn with replacement).
:func:`percentile_interval` reads the percentile interval off the replicates and
:func:`two_sided_p_value` the p-value of "no difference". Users:
:func:`locbench.metrics.bootstrap_median_ci` (a job's median, i.i.d.: blocks of one frame
over all its queries) and :mod:`locbench.run_statistics` (paired differences of medians,
moving blocks within each sequence).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np


def sequence_bounds(sequences: Sequence[str]) -> np.ndarray:
    """(K + 1,) the start of each of the K test sequences of ``sequences`` (runs of equal
    labels, in test order), then N."""
    labels = np.asarray(sequences, dtype=object)
    breaks = np.flatnonzero(labels[1:] != labels[:-1]) + 1
    return np.r_[0, breaks, len(labels)].astype(np.int64) if len(labels) else np.zeros(1, int)


def block_indices(
    sequences: Sequence[str],
    block: int | Sequence[int],
    resamples: int,
    rng: np.random.Generator,
) -> np.ndarray:
    """Moving-block bootstrap indices (resamples, N) of N queries in test order.

    Within each test sequence (a run of equal labels in ``sequences``, length n) the
    replicate concatenates ceil(n / L) blocks of L = min(block, n) consecutive frames,
    each starting uniformly at one of the n - L + 1 positions, cut to n; so every
    replicate keeps each sequence's size and never joins frames of two sequences.
    ``block``: one length for every sequence, or one per sequence in test order.
    With ``block`` 1 and one sequence this is ``rng.integers(0, N, (resamples, N))``,
    the i.i.d. bootstrap, draw for draw. No queries give (resamples, 0) indices (and draw
    nothing): each replicate of nothing is empty too.
    """
    n_total = len(sequences)
    if n_total == 0:
        return np.zeros((resamples, 0), dtype=np.int64)
    bounds = sequence_bounds(sequences)
    lengths = [block] * (len(bounds) - 1) if np.isscalar(block) else [int(b) for b in block]
    if len(lengths) != len(bounds) - 1:
        raise ValueError(f"{len(lengths)} block lengths for {len(bounds) - 1} sequences")
    if min(lengths) < 1:
        raise ValueError(f"block length must be >= 1, got {min(lengths)}")
    parts = []
    for start, stop, wanted in zip(bounds[:-1], bounds[1:], lengths, strict=True):
        n = int(stop - start)
        length = min(wanted, n)
        count = -(-n // length)
        starts = rng.integers(0, n - length + 1, size=(resamples, count))
        if length > 1:
            starts = (starts[:, :, None] + np.arange(length)).reshape(resamples, -1)[:, :n]
        parts.append(starts + start if start else starts)
    return parts[0] if len(parts) == 1 else np.hstack(parts)


def resample_counts(idx: np.ndarray, n: int) -> np.ndarray:
    """(R, n) int32: how often replicate r of ``idx`` (R, M) draws each of ``n`` queries.

    Computed once per set of draws, it serves every row that :func:`resampled_medians`
    takes the medians of (both cells, both metrics, every seed)."""
    resamples = idx.shape[0]
    flat = np.asarray(idx, dtype=np.int64) + np.arange(resamples, dtype=np.int64)[:, None] * n
    return np.bincount(flat.ravel(), minlength=resamples * n).reshape(resamples, n).astype(np.int32)


def resampled_medians(
    values: np.ndarray, idx: np.ndarray, counts: np.ndarray | None = None
) -> np.ndarray:
    """(R,) the median of each replicate ``values[idx[r]]``: ``np.median(values[idx],
    axis=1)``, value for value, without sorting the (R, M) resample.

    Args:
        values: (N,) per-query values; inf allowed (a NaN gives numpy's NaN medians).
        idx: (R, M) query indices of the replicates.
        counts: ``resample_counts(idx, N)`` when already computed.

    A replicate's median is read off its counts: with the values sorted once, the running
    count of drawn queries along them finds the order statistics M // 2 (and M // 2 - 1
    for even M, averaged as np.median averages them), the same numbers np.median's
    partition picks.
    """
    values = np.asarray(values, dtype=np.float64)
    m = idx.shape[1]
    if m == 0 or np.isnan(values).any():
        return np.median(values[idx], axis=1)
    if counts is None:
        counts = resample_counts(idx, len(values))
    order = np.argsort(values, kind="stable")
    ranked = values[order]
    wanted = (m // 2,) if m % 2 else (m // 2 - 1, m // 2)
    found = _order_statistics(counts, order, wanted)
    high = ranked[found[-1]]
    if m % 2:
        return high
    return np.mean(np.stack([ranked[found[0]], high]), axis=0)


def _order_statistics(
    counts: np.ndarray, order: np.ndarray, ranks: tuple[int, ...]
) -> list[np.ndarray]:
    """Per rank k of ``ranks`` (0-based, in a replicate's sorted draws), the (R,) position
    in ``order`` (the values' sorted order) of each replicate's k-th smallest draw.

    The running counts are summed over a window of sorted positions around the middle
    (where a replicate's median falls: the values' own median, give or take the
    resampling's spread), the counts below it in one sum; a replicate whose rank falls
    outside the window is counted over every position instead, so the answer is exact.
    """
    n = len(order)
    half = max(64, n // 8)
    lo, hi = max(0, n // 2 - half), min(n, n // 2 + half)
    below = counts[:, order[:lo]].sum(axis=1) if lo else np.zeros(len(counts), np.int64)
    running = np.cumsum(counts[:, order[lo:hi]], axis=1) + below[:, None]
    out = []
    for k in ranks:
        position = lo + np.count_nonzero(running <= k, axis=1)
        outside = np.flatnonzero((below > k) | (running[:, -1] <= k))
        if len(outside):  # the whole sorted range for those replicates
            full = np.cumsum(counts[np.ix_(outside, order)], axis=1)
            position[outside] = np.count_nonzero(full <= k, axis=1)
        out.append(position)
    return out


def percentile_interval(replicates: np.ndarray, level: float) -> tuple[float, float]:
    """The percentile bootstrap interval (low, high) of coverage ``level`` of (R,) replicates.

    Its ends are order statistics of the replicates (``inverted_cdf``): interpolating
    between an inf replicate and its neighbour would give nan.
    """
    alpha = (1 - level) / 2
    low, high = np.quantile(replicates, [alpha, 1 - alpha], method="inverted_cdf")
    return float(low), float(high)


def seed_indices(seeds: int, resamples: int, rng: np.random.Generator) -> np.ndarray:
    """Bootstrap draws (resamples, seeds) of ``seeds`` seeds with replacement, one row per
    replicate: the upper level of a hierarchical bootstrap."""
    if seeds < 1:
        raise ValueError(f"need at least one seed, got {seeds}")
    return rng.integers(0, seeds, size=(resamples, seeds))


def resampled_seed_means(values: np.ndarray, draws: np.ndarray) -> np.ndarray:
    """Per replicate, the mean over the drawn seeds of a per-seed statistic, (R,).

    Args:
        values: (S, R) the statistic of each seed in each replicate (e.g. its median
            over that replicate's queries).
        draws: (R, S) seed draws from :func:`seed_indices`.

    The deviations of the drawn mean from the mean over all S seeds are scaled by
    sqrt(S / (S - 1)): the plain bootstrap variance of a mean of S draws is (S - 1) / S
    of the unbiased one, s^2 / S, a third too small at S = 3 (Davison & Hinkley 1997,
    *Bootstrap Methods and their Application*, sections 2.4 and 3.8). A replicate with
    an infinite value is left unscaled (inf - inf has no deviation).
    """
    n_seeds = values.shape[0]
    every = values.mean(axis=0)
    if n_seeds == 1:
        return every
    drawn = np.take_along_axis(values, draws.T, axis=0).mean(axis=0)
    scale = np.sqrt(n_seeds / (n_seeds - 1))
    with np.errstate(invalid="ignore"):
        scaled = every + scale * (drawn - every)
    return np.where(np.isfinite(every) & np.isfinite(drawn), scaled, drawn)


def two_sided_p_value(replicates: np.ndarray) -> float:
    """The two-sided bootstrap p-value of "the difference is 0": twice the smaller share of
    (R,) replicates at or below 0 and at or above 0, at most 1.

    It agrees with :func:`percentile_interval` (both read the same replicate ranks): the
    interval of level 1 - alpha excludes 0 when p < alpha, and only when p <= alpha."""
    count = len(replicates)
    if not count:
        return 1.0
    below = int(np.count_nonzero(replicates <= 0.0))
    above = int(np.count_nonzero(replicates >= 0.0))
    return min(1.0, 2.0 * min(below, above) / count)


def _autocovariances(x: np.ndarray, lags: int) -> np.ndarray:
    """(lags + 1,) the biased sample autocovariances of ``x`` about its mean."""
    centred = x - x.mean()
    n = len(x)
    return np.array([centred[: n - k] @ centred[k:] / n for k in range(lags + 1)])


def _flat_top(t: np.ndarray) -> np.ndarray:
    """The trapezoidal flat-top lag window of Politis & Romano (1995)."""
    t = np.abs(t)
    return np.where(t <= 0.5, 1.0, np.where(t <= 1.0, 2.0 * (1.0 - t), 0.0))


def correlation_length(series: Sequence[np.ndarray]) -> float:
    """G / g of a stationary series seen as several independent stretches, frames.

    g = sum_k lambda(k / M) R(k) is the long-run variance and G = sum_k lambda(k / M)
    |k| R(k), R the autocovariances pooled over the stretches (each about its own mean,
    weighted by its length), lambda the flat-top window and M = 2 m, m the smallest lag
    after which K_N = max(5, sqrt(log10 N)) autocorrelations in a row are below
    2 sqrt(log10 N / N): the spectral estimates of Politis & White (2004, Econometric
    Reviews 23:53; corrected by Patton, Politis & White 2009, 28:372). For an AR(1)
    series of correlation r it is 2 r / (1 - r^2); 0 for an i.i.d. series, for a
    constant one and for stretches too short to tell (fewer than 3 frames).
    """
    parts = [np.asarray(s, dtype=np.float64) for s in series if len(s)]
    if not parts or min(len(s) for s in parts) < 3:
        return 0.0
    n_total = sum(len(s) for s in parts)
    n_min = min(len(s) for s in parts)
    k_n = max(5, math.ceil(math.sqrt(math.log10(n_total))))
    m_max = math.ceil(math.sqrt(n_min)) + k_n
    lags = min(n_min - 1, 2 * m_max + k_n)
    pooled = sum(len(s) * _autocovariances(s, lags) for s in parts) / n_total
    if not pooled[0] > 0:
        return 0.0
    rho = np.abs(pooled / pooled[0])
    bound = 2.0 * math.sqrt(math.log10(n_total) / n_total)
    m = next((m for m in range(lags - k_n + 1) if np.all(rho[m + 1 : m + 1 + k_n] < bound)), m_max)
    window = min(2 * max(m, 1), m_max, lags)
    k = np.arange(-window, window + 1)
    weights = _flat_top(k / window) * pooled[np.abs(k)]
    g, big_g = float(weights.sum()), float((weights * np.abs(k)).sum())
    return big_g / g if g > 0 and big_g > 0 else 0.0
